"""Virtual KITTI 2 reader: raw (cm depth + sky, world-to-camera text, pose.txt + instance PNGs) and CUT3R layout."""
import shutil

import numpy as np
import pytest

from common import geometry as geo
from pipeline import shards
from pipeline.job import run_job
from pipeline.sources.vkitti2 import depth_from_png
from pipeline.static_windows import plan_strided_windows, reprojection_agreement
from pipeline.windows import plan_windows

from . import fake_datasets as fd
from . import readers_common as rc
from .conftest import reader

HW = (60, 160)  # resized to 42 x 112
N = 6


def config(root, out, **dataset):
    return rc.config(root, out, "vkitti2", {"layout": "raw", "window": {"window_length": N, "min_window_frames": 2}},
                     **dataset)


def report(out):
    return rc.report(out, "vkitti2")


def samples(out):
    return rc.samples(out, "vkitti2", by_scene_id=True)


def rig():
    return {0: fd.make_rigid_scene(N, HW), 1: fd.make_rigid_scene(N, HW, camera_offset=(0.53, 0, 0))}


@pytest.fixture(scope="module")
def converted(tmp_path_factory):
    root = tmp_path_factory.mktemp("vk")
    cams = rig()
    fd.write_vkitti2_raw(root / "Scene01" / "clone", cams)
    out = tmp_path_factory.mktemp("vk_out")
    result = run_job(config(root, out), None)
    return cams, result, samples(out), root


def similarity(meta):
    return np.asarray(meta["world_from_source"], np.float64)


def test_depth_cameras_and_sky_agree_with_the_scene(converted):
    cams, result, got, _ = converted
    assert result.failed == 0 and sorted(got) == ["Scene01_clone_Camera_0", "Scene01_clone_Camera_1"]
    for cam, s in (("0", got["Scene01_clone_Camera_0"]), ("1", got["Scene01_clone_Camera_1"])):
        sc = cams[int(cam)]
        meta = s["meta"]
        assert s["rgb"].shape == (N, 42, 112, 3) and meta["motion"] == "dense_rigid"
        np.testing.assert_array_equal(s["cam2world"][0], np.eye(4, dtype=np.float32))
        pm = geo.PixelMap(**{k: meta["pixel_map"][k] for k in ("sx", "sy", "ox", "oy")})
        truth = geo.resize_nearest(sc.depth, pm, (42, 112), row_axis=1)
        np.testing.assert_array_equal(s["depth"] == 0, truth == 0)  # sky (65535) and only sky is invalid
        metric = s["depth"] * meta["scale_factor"]
        np.testing.assert_allclose(metric[truth > 0], truth[truth > 0], rtol=2e-3, atol=6e-3)  # 1 cm codes
        # Stored cameras = the scene's, re-anchored to the first camera and scaled.
        w = similarity(meta)
        expect = w[None] @ sc.c2w
        expect[:, :3, :3] *= meta["scale_factor"]
        np.testing.assert_allclose(s["cam2world"], expect, atol=2e-5)
        # Two frames' depth meets in the world: static pixels of frame 0 land on frame 5's static depth.
        static = s["instance_map"] == 0
        static_last = geo.resize_nearest(sc.instance[N - 1], pm, (42, 112)) == 0
        frac, n = reprojection_agreement(s["depth"].astype(np.float64), s["intrinsics"].astype(np.float64),
                                         s["cam2world"].astype(np.float64), 0, N - 1, 0.03, static,
                                         target_mask=static_last)
        assert n > 1000 and frac > 0.95  # the rest: board edges after the nearest resize


def test_dense_rigid_motion_is_the_boards_and_lands_on_later_depth(converted):
    cams, _, got, _ = converted
    s = got["Scene01_clone_Camera_0"]
    sc = cams[0]
    meta = s["meta"]
    pm = geo.PixelMap(**{k: meta["pixel_map"][k] for k in ("sx", "sy", "ox", "oy")})
    np.testing.assert_array_equal(s["instance_map"], geo.resize_nearest(sc.instance[0], pm, (42, 112)))
    assert s["instance_se3"].shape == (N, 2, 4, 4) and meta["instances"][0]["track_id"] == 4
    w = similarity(meta)
    for t in range(N):
        np.testing.assert_allclose(s["instance_se3"][t, 1], w @ sc.motion(t) @ np.linalg.inv(w), atol=1e-4)
    tracks = shards.dense_tracks(s)  # (S,H,W,3)
    board = (s["instance_map"] == 1) & (s["depth"][0] > 0)
    uv, z = geo.world_to_pixels(tracks[N - 1][board], s["cam2world"][N - 1].astype(np.float64),
                                s["intrinsics"][N - 1].astype(np.float64))
    col, row = np.round(uv).astype(int).T
    inside = (col >= 0) & (col < 112) & (row >= 0) & (row < 42)
    d = s["depth"][N - 1][row[inside], col[inside]]
    assert inside.mean() > 0.8 and (np.abs(d - z[inside]) < 0.01 * z[inside]).mean() > 0.9
    assert meta["rigid_check"]["agreement"] > 0.9


def test_depth_code_units_and_sky():
    codes = np.array([0, 1, 100, 12345, 65534, 65535], np.uint16)
    np.testing.assert_allclose(depth_from_png(codes, 655.0), [0, 0.01, 1.0, 123.45, 0, 0], rtol=1e-6)
    np.testing.assert_allclose(depth_from_png(codes, 1000.0)[4], 655.34, rtol=1e-6)


def test_preprocessed_layout_gives_the_raw_samples(converted, tmp_path):
    cams, _, got, _ = converted
    fd.write_vkitti2_preprocessed(tmp_path / "vk" / "Scene01" / "clone" / "Camera_0", cams[0])
    result = run_job(config(tmp_path / "vk", tmp_path / "out", layout="preprocessed"), None)
    pre = samples(tmp_path / "out")
    assert result.failed == 0 and list(pre) == ["Scene01_clone_Camera_0"]
    a, b = pre["Scene01_clone_Camera_0"], got["Scene01_clone_Camera_0"]
    assert a["meta"]["motion"] == "none"
    np.testing.assert_allclose(a["depth"], b["depth"], rtol=1e-3)
    np.testing.assert_allclose(a["cam2world"], b["cam2world"], atol=1e-5)


def test_bad_and_flipped_input_fails_per_scene(converted, tmp_path):
    cams, _, _, root = converted
    base = tmp_path / "vk"
    shutil.copytree(root / "Scene01" / "clone", base / "Scene01" / "clone")
    # Scene02: extrinsic.txt holds camera-to-world (the flipped pose direction).
    flipped = {c: sc.c2w for c, sc in cams.items()}
    fd.write_vkitti2_raw(base / "Scene02" / "clone", cams, extrinsic_override=flipped)
    # Scene03: pose.txt's yaw sign flipped (object pose convention).
    v3 = fd.write_vkitti2_raw(base / "Scene03" / "clone", cams)
    lines = (v3 / "pose.txt").read_text().splitlines()
    header = lines[0].split()
    ry = header.index("rotation_camera_space_y")
    rows = [ln.split() for ln in lines[1:]]
    for r in rows:
        r[ry] = str(-float(r[ry]))
    (v3 / "pose.txt").write_text("\n".join([lines[0]] + [" ".join(r) for r in rows]) + "\n")
    # Scene04: a truncated depth PNG in Camera_0; Camera_1 lacks extrinsic rows.
    v4 = fd.write_vkitti2_raw(base / "Scene04" / "clone", cams)
    p = v4 / "frames" / "depth" / "Camera_0" / "depth_00003.png"
    p.write_bytes(p.read_bytes()[:40])
    ext = (v4 / "extrinsic.txt").read_text().splitlines()
    (v4 / "extrinsic.txt").write_text("\n".join([ln for ln in ext if not ln.startswith("2 1 ")]) + "\n")
    result = run_job(config(base, tmp_path / "out"), None)
    rep = report(tmp_path / "out")
    assert len(rep) == 8 and result.count("written") == 2
    assert rep["Scene01_clone_Camera_0"]["status"] == rep["Scene01_clone_Camera_1"]["status"] == "written"
    for cam in (0, 1):
        assert "pose direction" in rep[f"Scene02_clone_Camera_{cam}"]["reason"]
        assert "object pose convention" in rep[f"Scene03_clone_Camera_{cam}"]["reason"]
    assert "depth_00003.png" in rep["Scene04_clone_Camera_0"]["reason"]
    assert "no camera 1 row for frame(s) [2]" in rep["Scene04_clone_Camera_1"]["reason"]
    assert all(rep[k]["status"] == "failed" for k in rep if not k.startswith("Scene01"))


def test_stride_ranges_plan_windows_inside_the_sequence():
    opts = reader("vkitti2", window={"window_length": 4, "frame_stride": 2}).options
    fixed = plan_strided_windows(20, opts, "a")
    assert [(list(f), s) for f, s in fixed] == [(list(f), 2) for f in plan_windows(20, opts.window)]
    ranged = reader("vkitti2", window={"window_length": 4, "frame_stride": [1, 3]}).options
    plan = plan_strided_windows(40, ranged, "scene")
    again = plan_strided_windows(40, ranged, "scene")  # deterministic per scene key
    assert len(again) == len(plan) and all(np.array_equal(a[0], b[0]) and a[1] == b[1] for a, b in zip(plan, again))
    strides = {s for _, s in plan}
    assert strides <= {1, 2, 3} and len(strides) > 1
    for frames, s in plan:
        assert len(frames) == 4 and frames[-1] < 40 and (np.diff(frames) == s).all()
    assert all(a[0][-1] < b[0][0] for a, b in zip(plan, plan[1:]))  # no overlap without window_stride
    with pytest.raises(ValueError, match="frame_stride"):
        reader("vkitti2", window={"frame_stride": [3, 1]})
