"""Waymo Open as released (v1 tfrecords, v2 parquet): a generated segment in the release's own bytes,
with every LiDAR return a known world point (tests/waymo_release.py)."""

import json

import numpy as np
import pytest

from pipeline.sources import tfrecord, waymo_lidar as wl, waymo_v1, waymo_v2
from pipeline.sources.base import SceneRef

from . import readers_common as rc
from . import waymo_release as wr
from .conftest import reader

N = 4


@pytest.fixture(scope="module")
def seg():
    return wr.make_segment(N)


def run(root, out, **dataset):
    return rc.run(rc.config(root, out, "waymo", {"window": {"window_length": N, "min_window_frames": 2},
                                                 "cameras": [1, 2]}, **dataset))


def _depths(builder, seg):
    return [builder.depth[f["ts"]].dense(wr.HW) for f in seg.frames]


@pytest.mark.parametrize("cam", [0, 1])
def test_every_lidar_return_lands_at_its_known_pixel_and_depth(seg, tmp_path, cam):
    """Both returns of both lasers (TOP with its per-pixel pose, FRONT with listed inclinations),
    against OpenCV's own projection (k1 k2 p1 p2 k3) of the known points, nearest per pixel."""
    path = wr.write_v1(tmp_path / "segment-a.tfrecord", seg)
    builder = waymo_v1.read_segment(path, [wr.CAMERAS[cam].name]).take(wr.CAMERAS[cam].name)
    assert not builder.dropped and len(builder.shots) == N
    for i, got in enumerate(_depths(builder, seg)):
        want = wr.expected_depth(seg, i, wr.CAMERAS[cam])
        assert (want > 0).sum() > 200
        np.testing.assert_array_equal(got > 0, want > 0)
        np.testing.assert_allclose(got, want, rtol=1e-5)


def test_v2_components_give_the_v1_depth_with_float32_transforms_and_string_names(seg, tmp_path):
    v1 = _depths(waymo_v1.read_segment(wr.write_v1(tmp_path / "segment-a.tfrecord", seg), [1]).take(1), seg)
    for i, kw in enumerate([{}, {"float32_transforms": True, "string_names": True}]):
        split = wr.write_v2(tmp_path / f"v2_{i}" / "training", seg, **kw)
        builder = waymo_v2.read_segment(split, seg.name, [1]).take(1)
        assert not builder.dropped
        for a, b in zip(_depths(builder, seg), v1):
            np.testing.assert_array_equal(a > 0, b > 0)
            np.testing.assert_allclose(a, b, rtol=1e-5 if i == 0 else 2e-4)  # float32 poses: ~1e-4 m at 1 km


def test_images_and_calibrations_are_found_by_name_not_position(seg, tmp_path):
    a = waymo_v1.read_segment(wr.write_v1(tmp_path / "segment-a.tfrecord", seg), [2]).take(2)
    b = waymo_v1.read_segment(wr.write_v1(tmp_path / "segment-b.tfrecord", seg, image_order=[2, 1]), [2]).take(2)
    for x, y in zip(_depths(a, seg), _depths(b, seg)):
        np.testing.assert_array_equal(x, y)
    assert [s[1].jpeg for s in a.shots.values()] == [seg.frames[i]["images"][2]["jpeg"] for i in range(N)]


def test_same_segment_as_v1_v2_and_cut3r_layout_gives_the_same_shards(seg, tmp_path):
    """v1 and v2: identical samples. CUT3R's layout: the same cameras and images; intrinsics 0.5 px
    apart (CUT3R keeps the release's edge-convention c_u, c_v as OpenCV's); depth from the first
    return at the rounded pixel with the last point written winning, so it agrees where both have
    a point at a pixel, within the depth change of one pixel's shift (here < 3 %)."""
    wr.write_v1(tmp_path / "v1" / "training" / "segment-a.tfrecord", seg)
    wr.write_v2(tmp_path / "v2" / "training", seg)
    for cam in wr.CAMERAS:
        wr.write_cut3r(tmp_path / "cut3r" / "training" / "segment-a", seg, cam)
    results = {}
    for name in ("v1", "v2", "cut3r"):  # at the source size: the comparison is not blurred by a resize
        cfg = rc.config(tmp_path / name, tmp_path / f"out_{name}", "waymo",
                        {"window": {"window_length": N, "min_window_frames": 2}, "cameras": [1, 2]})
        cfg["resolution"]["long_side"] = wr.HW[1]
        results[name] = rc.run(cfg)
    for name, (result, rep, got) in results.items():
        assert result.failed == 0 and len(got) == 2, (name, rep)
        if name != "cut3r":  # the release's own projection, compared on the first frame: integer pixels
            check = rep[next(iter(rep))]["report"]["release_projection"]
            assert check["points"] > 200 and 0.3 < check["median_px"] < 0.9 and check["p90_px"] < 1.5, check
    for cam in (1, 2):
        a = results["v1"][2][f"segment-a_cam{cam}"]
        b = results["v2"][2][f"{seg.name}_cam{cam}"]
        c = results["cut3r"][2][f"segment-a_cam{cam}"]
        assert a["meta"]["source"]["layout"] == "v1" and b["meta"]["source"]["layout"] == "v2"
        for key in ("cam2world", "intrinsics", "depth"):
            np.testing.assert_array_equal(a[key], b[key])
        np.testing.assert_array_equal(a["rgb"], b["rgb"])
        # each layout's own depth sets its scale factor: poses agree in metres
        np.testing.assert_allclose(a["cam2world"][:, :3, :3], c["cam2world"][:, :3, :3], atol=1e-5)
        np.testing.assert_allclose(a["cam2world"][:, :3, 3] * a["meta"]["scale_factor"],
                                   c["cam2world"][:, :3, 3] * c["meta"]["scale_factor"], atol=1e-4)
        k_diff = c["intrinsics"][:, :2, 2] - a["intrinsics"][:, :2, 2]
        sx = a["intrinsics"][0, 0, 0] / wr.CAMERAS[cam - 1].intrinsic[0]  # the resize's scale
        np.testing.assert_allclose(k_diff, 0.5 * sx, atol=1e-4)
        np.testing.assert_allclose(a["intrinsics"][:, [0, 1], [0, 1]], c["intrinsics"][:, [0, 1], [0, 1]], rtol=1e-6)
        assert np.abs(a["rgb"].astype(int) - c["rgb"].astype(int)).mean() < 3  # JPEG re-encoded by CUT3R
        da, dc = a["depth"] * a["meta"]["scale_factor"], c["depth"] * c["meta"]["scale_factor"]  # metres
        # rounding vs flooring the projection moves a point by up to a pixel: each CUT3R point is
        # compared with the closest of ours within one pixel
        valid = dc > 0
        best = np.full(dc.shape, np.inf)
        assert da.shape[1:] == wr.HW
        pad = np.pad(np.where(da > 0, da, np.nan), ((0, 0), (1, 1), (1, 1)), constant_values=np.nan)
        for dy in range(3):
            for dx in range(3):
                near = pad[:, dy:dy + dc.shape[1], dx:dx + dc.shape[2]]
                best = np.fmin(best, np.abs(near - dc) / np.where(valid, dc, 1.0))
        rel = best[valid]
        assert np.median(rel) < 0.005 and np.quantile(rel, 0.95) < 0.03, np.quantile(rel, [0.5, 0.95])
        assert (a["depth"] > 0).sum() > (c["depth"] > 0).sum()  # the second returns CUT3R leaves out


def test_broken_frames_are_reported_and_the_rest_written(seg, tmp_path):
    root = tmp_path / "v1" / "training"
    path = wr.write_v1(root / "segment-a.tfrecord", seg)
    index = tfrecord.index_records(path)
    data = bytearray(path.read_bytes())
    for k in (0, 1):  # frames 0 and 1: bad data CRCs (frame 0 is also where the calibrations would come from)
        off, length = index[k]
        data[off + 12 + length // 2] ^= 0xFF
    path.write_bytes(bytes(data))
    frames = [wr.frame_bytes(seg, i) for i in range(N)]
    frames[2] = frames[2].replace(seg.frames[2]["images"][1]["jpeg"][:400], b"\0" * 400)  # frame 2: camera 1 JPEG broken
    tfrecord.write_records(root / "segment-b.tfrecord", frames)
    (root / "segment-c.tfrecord").write_bytes(b"\1" * 40)  # not a tfrecord at all
    result, rep, got = run(tmp_path / "v1", tmp_path / "out", cameras=[1])
    assert sorted(got) == ["segment-a_cam1", "segment-b_cam1"]
    a, b = rep["segment-a_cam1"]["report"], rep["segment-b_cam1"]["report"]
    assert a["frames"] == N and a["kept"] == N - 2 and a["dropped"] == {"unreadable_record": 2}
    assert "data CRC mismatch" in a["errors"][0] and "record 0" in a["errors"][0]
    assert b["kept"] == N - 1 and b["dropped"] == {"bad_image": 1} and "frame " in b["errors"][0]
    assert got["segment-a_cam1"]["meta"]["source_frame_ids"] == [seg.frames[i]["ts"] for i in (2, 3)]
    assert rep["segment-c_cam1"]["status"] == "failed" and "segment-c" in rep["segment-c_cam1"]["reason"]


def test_calibration_that_disagrees_with_the_release_projection_fails(seg, tmp_path):
    """c_u 4 px off in the calibration (the release's projections made with the right one): the
    images, depth and poses are all self-consistent, only the release's own projection tells."""
    (tmp_path / "d").mkdir()
    tfrecord.write_records(tmp_path / "d" / "segment-a.tfrecord", [wr.frame_bytes(seg, i, intrinsic_shift=4.0)
                                                                   for i in range(N)])
    wr.write_v1(tmp_path / "ok" / "segment-a.tfrecord", seg, projections=False)  # no projections: not checked
    result, rep, got = run(tmp_path / "d", tmp_path / "out", cameras=[1])
    assert result.failed == 1 and "from the release's own camera projection" in rep["segment-a_cam1"]["reason"]
    result, rep, got = run(tmp_path / "ok", tmp_path / "out_ok", cameras=[1])
    assert result.failed == 0 and rep["segment-a_cam1"]["report"]["release_projection"]["points"] == 0


def test_v2_missing_rows_and_files_are_reported(seg, tmp_path):
    import pyarrow.parquet as pq

    split = wr.write_v2(tmp_path / "v2" / "training", seg)
    p = split / "camera_image" / f"{seg.name}.parquet"
    t = pq.read_table(p)
    keep = [not (ts == seg.frames[3]["ts"] and c == 1) for ts, c in
            zip(t["key.frame_timestamp_micros"].to_pylist(), t["key.camera_name"].to_pylist())]
    pq.write_table(t.filter(keep), p)
    other = wr.make_segment(2, name="20000000000000000000_000_000_020_000")
    wr.write_v2(split, other)
    (split / "lidar_pose" / f"{other.name}.parquet").unlink()
    result, rep, got = run(tmp_path / "v2", tmp_path / "out", cameras=[1])
    assert list(got) == [f"{seg.name}_cam1"]
    r = rep[f"{seg.name}_cam1"]["report"]
    assert r["kept"] == N - 1 and r["dropped"] == {"missing_image": 1}
    failed = rep[f"{other.name}_cam1"]
    assert failed["status"] == "failed" and "lidar_pose" in failed["reason"] and "missing" in failed["reason"]


def test_layout_auto_finds_each_layout_and_a_bad_layout_is_refused(seg, tmp_path):
    wr.write_v1(tmp_path / "v1" / "segment-a.tfrecord", seg)
    wr.write_v2(tmp_path / "v2" / "validation", seg)
    wr.write_cut3r(tmp_path / "cut3r" / "segment-a", seg, wr.CAMERAS[0])
    for name, layout in (("v1", "v1"), ("v2", "v2"), ("cut3r", "preprocessed")):
        src = reader("waymo", tmp_path / name, layout="auto", cameras=[1])
        assert src.detect_layout() == layout
        refs = src.list_scenes()
        assert len(refs) == 1 and refs[0].scene_id.endswith("_cam1")
    assert reader("waymo", tmp_path / "v2", layout="auto").list_scenes()[0].split == "validation"
    with pytest.raises(ValueError, match="v1, v2, preprocessed, auto"):
        reader("waymo", tmp_path, layout="tfrecord")


@pytest.mark.slow  # a Ray cluster start (~30 s on 2 shared cores)
def test_job_resumes_and_runs_on_ray(seg, tmp_path):
    wr.write_v1(tmp_path / "d" / "segment-a.tfrecord", seg)
    cfg = rc.config(tmp_path / "d", tmp_path / "out", "waymo", {"window": {"window_length": N}, "cameras": [1, 2]})
    first, _, got = rc.run(cfg)
    again, _, got_again = rc.run(cfg)
    assert first.count("written") == 2 and again.reused_groups == len({s["shards"][0] for s in first.scenes}) > 0
    assert sorted(got) == sorted(got_again)
    cfg_ray = dict(cfg, num_workers=1, output_dir=str(tmp_path / "out_ray"))
    on_ray, _, got_ray = rc.run(cfg_ray)
    assert on_ray.count("written") == 2
    for key, s in got.items():
        np.testing.assert_array_equal(s["depth"], got_ray[key]["depth"])
    manifest = json.loads((tmp_path / "out_ray" / "waymo" / "manifest.json").read_text())
    assert manifest["totals"]["written"] == 2


# --------------------------------------------------------------------------- the camera model alone


def test_nearest_point_wins_a_pixel():
    d = wl.FrameDepth()
    d.add(np.array([5, 7, 5]), np.array([9.0, 3.0, 4.0]))
    d.add(np.array([7, 5]), np.array([8.0, 6.0]))
    np.testing.assert_array_equal(d.dense((2, 5)).ravel()[[5, 7]], [4.0, 3.0])


@pytest.mark.parametrize("direction", [1, 2, 3, 4])
def test_rolling_shutter_point_is_seen_when_its_row_is_read(direction):
    """A static point projected by the rolling-shutter model lands at the pixel that the camera,
    posed at that pixel's own read-out time (camera_model.cc GetPixelTimestamp), projects it to."""
    calib = wl.CameraCalibration(1, np.array([500.0, 500.0, 320.0, 240.0, 0, 0, 0, 0, 0]),
                                 wr.se3(np.eye(3), [1.5, 0, 2.0]), 640, 480, direction)
    shot = wl.CameraShot(1, b"", wr.vehicle_pose(1.0), np.array([15.0, 0.5, 0.0, 0.0, 0.0, 0.3]), 1.0,
                         0.004, 0.98, 1.03)
    motion = wl.CameraMotion.of(calib, shot)
    rng = np.random.default_rng(0)
    world = wr.vehicle_pose(1.0) @ np.c_[rng.uniform(8, 30, 200), rng.uniform(-8, 8, 200), rng.uniform(-2, 5, 200),
                                         np.ones(200)].T
    u, v, z, ok = wl.project(world[:3].T, calib, motion)
    assert ok.sum() > 100
    readout = shot.readout_done_time - shot.trigger_time - shot.shutter
    pos = {1: v, 2: u, 3: calib.height - v, 4: calib.width - u}[direction]
    size = calib.height if direction in (1, 3) else calib.width
    t_pixel = shot.trigger_time + 0.5 * shot.shutter + readout / size * pos - shot.pose_timestamp
    for i in np.flatnonzero(ok)[:50]:
        cam = motion.world_to_camera(world[:3, i][None], t_pixel[i])[0]
        np.testing.assert_allclose([320 - 500 * cam[1] / cam[0], 240 - 500 * cam[2] / cam[0]], [u[i], v[i]], atol=1e-3)
        assert abs(cam[0] - z[i]) < 1e-6
    static = wl.CameraMotion.of(calib, wl.CameraShot(1, b"", shot.pose, np.zeros(6), 1.0, 0.004, 0.98, 1.03))
    u0, v0, _, _ = wl.project(world[:3].T, calib, static)
    assert np.abs(np.r_[u - u0, v - v0][np.r_[ok, ok]]).max() > 1.0  # the motion matters at 15 m/s


def test_stored_pose_is_the_camera_at_its_principal_point_time():
    calib = wl.CameraCalibration(1, np.array([500.0, 500.0, 320.0, 240.0, 0, 0, 0, 0, 0]), np.eye(4), 640, 480, 1)
    shot = wl.CameraShot(1, b"", np.eye(4), np.array([10.0, 0, 0, 0, 0, 0]), 1.0, 0.0, 0.98, 1.02)
    motion = wl.CameraMotion.of(calib, shot)
    # TOP_TO_BOTTOM: the centre row (v = 240 of 480) is read at 0.98 + 0.04 / 2 = 1.00 s, the pose time
    assert abs(motion.centre_time()) < 1e-12
    late = wl.CameraMotion.of(calib, wl.CameraShot(1, b"", np.eye(4), np.array([10.0, 0, 0, 0, 0, 0]), 0.99, 0.0,
                                                   0.98, 1.02))
    np.testing.assert_allclose(late.cam2world(late.centre_time())[:3, 3], [0.1, 0, 0], atol=1e-12)


def test_scene_ref_of_unknown_camera_fails_with_its_reason(seg, tmp_path):
    wr.write_v1(tmp_path / "segment-a.tfrecord", seg)
    src = reader("waymo", tmp_path, layout="v1", cameras=[3])
    from pipeline.sources.base import SceneError

    with pytest.raises(SceneError, match="no calibration for camera 3"):
        src.read_scene(SceneRef("segment-a_cam3", "train", str(tmp_path / "segment-a.tfrecord")))


# --------------------------------------------------------------------------- a segment's cameras in one pass


def _members(out) -> dict[str, bytes]:
    """{member name: bytes} of every shard of a job (which tar holds a sample aside)."""
    import tarfile

    got = {}
    for tar in sorted((out / "waymo").rglob("*.tar")):
        with tarfile.open(tar) as t:
            got.update({m.name: t.extractfile(m).read() for m in t.getmembers()})
    return got


@pytest.mark.parametrize("layout", ["v1", "v2"])
def test_cameras_of_a_segment_share_one_lidar_decode_and_give_the_bytes_of_each_alone(seg, tmp_path, monkeypatch,
                                                                                     layout):
    """Both cameras in one task: each range image becomes points once per frame (not once per
    camera), and every shard member is the byte-for-byte one of that camera converted alone."""
    if layout == "v1":
        wr.write_v1(tmp_path / "d" / "training" / "segment-a.tfrecord", seg)
    else:
        wr.write_v2(tmp_path / "d" / "training", seg)
    decoded = []
    to_points = wl.range_image_points

    def counted(scan, *args, with_index=False):
        if not with_index:  # with_index: the release-projection check's first returns of one frame per camera
            decoded.append(scan.name)
        return to_points(scan, *args, with_index=with_index)

    monkeypatch.setattr(wl, "range_image_points", counted)
    both, rep, _ = run(tmp_path / "d", tmp_path / "both", cameras=[1, 2])
    assert both.count("written") == 2 and sorted(decoded) == sorted([las.name for las in wr.LASERS] * N)
    assert len({tuple(s["shards"]) for s in both.scenes}) == 1  # one task
    joint = _members(tmp_path / "both")
    alone = {}
    for cam in (1, 2):
        run(tmp_path / "d", tmp_path / f"cam{cam}", cameras=[cam])
        alone.update(_members(tmp_path / f"cam{cam}"))
    assert len(joint) > 10 and joint.keys() == alone.keys()
    for name in joint:
        assert joint[name] == alone[name], name


def test_a_broken_camera_fails_alone_and_a_broken_segment_fails_each_camera(seg, tmp_path):
    """Camera 3 has no calibration: only its scene fails; a file that is no tfrecord fails all
    three of its scenes, each with the reason. A rerun reuses every task's output."""
    root = tmp_path / "d" / "training"
    wr.write_v1(root / "segment-a.tfrecord", seg)
    (root / "segment-c.tfrecord").write_bytes(b"\1" * 40)
    result, rep, got = run(tmp_path / "d", tmp_path / "out", cameras=[1, 2, 3])
    assert sorted(got) == ["segment-a_cam1", "segment-a_cam2"]
    assert [s["scene"] for s in result.scenes] == [f"segment-{s}_cam{c}" for s in "ac" for c in (1, 2, 3)]
    assert rep["segment-a_cam3"]["status"] == "failed" and "no calibration for camera 3" in rep["segment-a_cam3"]["reason"]
    for cam in (1, 2, 3):
        assert rep[f"segment-c_cam{cam}"]["status"] == "failed"
        assert "segment-c.tfrecord: no readable Frame record" in rep[f"segment-c_cam{cam}"]["reason"]
    again, rep_again, _ = run(tmp_path / "d", tmp_path / "out", cameras=[1, 2, 3])
    assert again.reused_groups == 2  # a group per segment (3 scenes each, shard.max_samples 2)
    assert [{k: v for k, v in s.items() if k != "seconds"} for s in again.scenes] == \
        [{k: v for k, v in s.items() if k != "seconds"} for s in result.scenes]
