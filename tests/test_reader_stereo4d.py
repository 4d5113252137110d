"""Stereo4D reader: released npz + rectified left video -> windowed sparse-track samples."""
import json

import numpy as np
import pytest

from common import geometry as geo
from pipeline.job import run_job

from . import fake_datasets as fd
from . import readers_common as rc
from .conftest import SIZE, dataset_section

HW = (SIZE, SIZE)
K = fd.stereo4d_intrinsics(HW)


YAML = dataset_section("stereo4d", None)  # conf/dataset/stereo4d.yaml (the paper's filter)


def config(root, out, **dataset):
    # min_track_length 1: the expectations below keep every track observed at a window's first frame
    return rc.config(root, out, "stereo4d", {"window": {"window_length": 4},
                                             "filters": {"min_valid_points": 10, "min_track_length": 1}}, **dataset)


def report(out):
    return rc.report(out, "stereo4d")


def samples(out):
    return rc.samples(out, "stereo4d")


@pytest.fixture(scope="module")
def gapped(tmp_path_factory):
    """One 8-frame clip whose tracks have gaps (observed = visible minus a random third)."""
    root = tmp_path_factory.mktemp("s4d")
    scene = fd.make_scene(num_frames=8, hw=HW, K=K, seed=5)
    observed = scene.vis & (np.random.default_rng(1).random(scene.vis.shape) > 0.3)
    fd.write_stereo4d(root, "vidA_130030030", scene, split="train", observed=observed)
    out = tmp_path_factory.mktemp("s4d_out")
    result = run_job(config(root, out), None)
    return scene, observed, result, samples(out)


def test_tracks_land_on_the_analytic_pixels_and_sparse_depth(gapped):
    scene, observed, result, got = gapped
    assert result.failed == 0 and sorted(got) == ["stereo4d_train_vidA_130030030_000", "stereo4d_train_vidA_130030030_004"]
    for s in got.values():
        start = s["meta"]["window"]["start"]
        frames = np.arange(start, start + 4)
        obs = observed[frames]
        expected = obs[0]  # observed at the window's first frame (visible tracks are in the image)
        assert s["meta"]["motion"] == "sparse_tracks" and s["meta"]["depth_kind"] == "sparse"
        np.testing.assert_array_equal(s["cam2world"][0], np.eye(4, dtype=np.float32))
        # Ragged decoding: valid exactly where the track was observed, and nowhere else.
        np.testing.assert_array_equal(s["track_valid"], obs[:, expected])
        np.testing.assert_array_equal(s["track_vis"], obs[:, expected])
        # Reprojection with the stored cameras lands on the generator's pixels (pose direction, 60 deg FoV,
        # half-pixel principal point all matter here).
        truth_uv = scene.uv[frames][:, expected]
        np.testing.assert_allclose(s["track_uv"], truth_uv[0], atol=2e-3)
        for t in range(4):
            uv, z = geo.world_to_pixels(s["track_xyz"][t].astype(np.float64), s["cam2world"][t].astype(np.float64),
                                        s["intrinsics"][t].astype(np.float64))
            ok = s["track_valid"][t]
            np.testing.assert_allclose(uv[ok], truth_uv[t][ok], atol=2e-3)
            # Sparse depth: at each observed track's pixel, the nearest observed point's z (usually its own).
            col, row = np.round(uv[ok]).astype(int).T
            d = s["depth"][t][row, col]
            assert (d > 0).all() and (d <= z[ok] * (1 + 2e-4)).all() and np.mean(np.isclose(d, z[ok], rtol=2e-4)) > 0.9
        # Scale: the mean distance of the window's valid observations (the sparse depth's points, stored
        # tracks or not) is 1; world_from_source maps the source world onto the sample's.
        wfs = np.array(s["meta"]["world_from_source"])
        assert np.linalg.norm(geo.apply_se3(wfs, scene.xyz[frames][obs]), axis=-1).mean() == pytest.approx(1, abs=1e-6)
        src = scene.xyz[frames][:, expected]
        np.testing.assert_allclose(geo.apply_se3(wfs, src)[s["track_valid"]], s["track_xyz"][s["track_valid"]], atol=1e-5)
        np.testing.assert_allclose(s["intrinsics"][0], K, atol=1e-4)
        assert s["intrinsics"][0][0, 2] == pytest.approx(SIZE / 2 - 0.5)
        assert s["meta"]["source_frame_ids"][0] == 130030030 + start * 33367


def test_flipped_pose_direction_is_caught(tmp_path):
    """A file holding world-to-camera instead of camera2world must not reproject onto the pixels."""
    scene = fd.make_scene(num_frames=4, hw=HW, K=K, seed=5)
    wrong = geo.invert_se3(scene.c2w)[:, :3, :].astype(np.float32)
    fd.write_stereo4d(tmp_path, "flip_1", scene, camera2world=wrong)
    run_job(config(tmp_path, tmp_path / "out", filters={"min_valid_points": 0}), None)
    rep = report(tmp_path / "out")["flip_1"]
    assert rep["status"] == "written"  # some points still land in front of the wrong first camera
    s = next(iter(samples(tmp_path / "out").values()))
    seen = scene.uv[0][scene.vis[0]]
    # Fewer tracks survive (153 of 337 with this seed), and they are not where the scene's points
    # are seen: the median distance to the nearest true frame-0 pixel is ~3.8 px (0 when right).
    assert 0 < s["track_uv"].shape[0] < 0.75 * len(seen)
    nearest = np.linalg.norm(s["track_uv"][:, None, :] - seen[None], axis=-1).min(axis=1)
    assert np.median(nearest) > 2.0


def test_frames_folder_gives_exact_rgb(tmp_path):
    scene = fd.make_scene(num_frames=4, hw=HW, K=K, seed=2)
    fd.write_stereo4d(tmp_path, "frm_0", scene, video="frames")
    run_job(config(tmp_path, tmp_path / "out"), None)
    s = samples(tmp_path / "out")["stereo4d_train_frm_0_000"]
    err = np.abs(s["rgb"].astype(int) - scene.rgb).mean()  # JPEG in the shard is the only loss
    assert err < 4.0 < np.abs(s["rgb"].astype(int) - scene.rgb[..., ::-1]).mean()  # channel order kept
    assert s["meta"]["source"]["video"] == "frm_0-left_rectified"


def _density_scene(root, name, counts, frames=8):
    """Wall-only tracks; at each window's first frame exactly `counts[w]` tracks are observed."""
    scene = fd.make_scene(num_frames=frames, hw=HW, K=K, n_wall=14000, n_patch=0, seed=9)
    observed = scene.vis.copy()
    for w, count in enumerate(counts):
        idx = np.flatnonzero(observed[4 * w])
        assert idx.size >= count
        observed[4 * w, idx[count:]] = False
    fd.write_stereo4d(root, name, scene, observed=observed)


def test_window_level_density_filter_just_above_and_below_the_threshold(tmp_path):
    """The window-level option: each window's first frame needs more than 10 000 tracks."""
    _density_scene(tmp_path, "dense_0", [10001, 10000])
    _density_scene(tmp_path, "sparse_0", [10000, 9999])
    cfg = config(tmp_path, tmp_path / "out")
    cfg["dataset"]["min_valid_points"] = YAML["min_valid_points"]  # conf/dataset/stereo4d.yaml's: more than 10 000 ...
    cfg["dataset"]["density_level"] = "window"  # ... here counted per window (flat spelling)
    run_job(cfg, None)
    rep = report(tmp_path / "out")
    assert rep["dense_0"]["status"] == "written" and rep["dense_0"]["samples"] == 1
    assert rep["sparse_0"]["status"] == "filtered"
    assert "all 2 windows filtered" in rep["sparse_0"]["reason"]
    assert "10000 valid points" in rep["sparse_0"]["reason"] and "min_valid_points 10000" in rep["sparse_0"]["reason"]
    s = samples(tmp_path / "out")["stereo4d_train_dense_0_000"]
    assert s["track_uv"].shape == (10001, 2) and s["track_xyz"].shape == (4, 10001, 3)
    summary = s["meta"]["scene_windows"]
    assert summary["total"] == 2 and summary["written"] == 1 and summary["filtered"] == 1
    (only,) = summary["filtered_windows"]
    assert only["window"] == 1 and only["start"] == 4 and only["valid_points"] == 10000
    assert "<= min_valid_points 10000" in only["reason"]
    # report.json: per scene and in the totals, window-level counts; no scene-level count was taken.
    assert rep["dense_0"]["counts"] == {
        "density_level": "window", "min_valid_points": 10000, "scene_valid_points": None, "windows": 2,
        "windows_written": 1, "windows_filtered_density": 1, "windows_filtered_motion": 0, "scene_filtered": False}
    assert rep["sparse_0"]["counts"]["windows_filtered_density"] == 2
    totals = json.loads((tmp_path / "out" / "stereo4d" / "report.json").read_text())["totals"]["filter_counts"]
    assert totals == {"scenes": 2, "scenes_filtered_scene_level": 0, "windows": 4, "windows_written": 1,
                      "windows_filtered_density": 3, "windows_filtered_motion": 0}


def _scene_density_scene(root, name, total):
    """`total` wall tracks observed in the clip, half of them only in frames 0-3 and half only in
    frames 4-7, so no single frame sees more than ~total/2 of them."""
    scene = fd.make_scene(num_frames=8, hw=HW, K=K, n_wall=18000, n_patch=0, seed=9)
    always = np.flatnonzero(scene.vis.all(0))
    assert always.size >= total
    chosen = always[:total]
    observed = np.zeros_like(scene.vis)
    observed[:4, chosen[: total // 2]] = True
    observed[4:, chosen[total // 2:]] = True
    fd.write_stereo4d(root, name, scene, observed=observed)


def test_scene_level_density_filter_is_the_default(tmp_path):
    """The paper: more than 10 K valid points per scene. Windows whose first frames see only about
    half of that pass (any window with tracks does), a scene of exactly 10 000 is filtered."""
    _scene_density_scene(tmp_path, "over_0", 10001)
    _scene_density_scene(tmp_path, "at_0", 10000)
    cfg = config(tmp_path, tmp_path / "out")
    cfg["dataset"]["min_valid_points"] = YAML["min_valid_points"]  # conf/dataset/stereo4d.yaml's: more than 10 000,
    assert cfg["dataset"]["density_level"] == "scene"  # counted per scene
    run_job(cfg, None)
    rep = report(tmp_path / "out")
    assert rep["over_0"]["status"] == "written" and rep["over_0"]["samples"] == 2
    assert rep["over_0"]["counts"] == {
        "density_level": "scene", "min_valid_points": 10000, "scene_valid_points": 10001, "windows": 2,
        "windows_written": 2, "windows_filtered_density": 0, "windows_filtered_motion": 0, "scene_filtered": False}
    got = samples(tmp_path / "out")
    assert got["stereo4d_train_over_0_000"]["track_uv"].shape == (5000, 2)
    assert got["stereo4d_train_over_0_004"]["track_uv"].shape == (5001, 2)
    assert got["stereo4d_train_over_0_000"]["meta"]["filter_counts"]["scene_valid_points"] == 10001
    assert rep["at_0"]["status"] == "filtered"
    assert "10000 valid points in the scene" in rep["at_0"]["reason"] and "min_valid_points 10000" in rep["at_0"]["reason"]
    assert rep["at_0"]["counts"]["scene_valid_points"] == 10000 and rep["at_0"]["counts"]["scene_filtered"] is True
    totals = json.loads((tmp_path / "out" / "stereo4d" / "report.json").read_text())["totals"]["filter_counts"]
    assert totals == {"scenes": 2, "scenes_filtered_scene_level": 1, "windows": 2, "windows_written": 2,
                      "windows_filtered_density": 0, "windows_filtered_motion": 0}
    # The same files under the window-level option: no window's first frame has 10 000 tracks.
    cfg["dataset"]["density_level"] = "window"
    run_job(dict(cfg, output_dir=str(tmp_path / "out_w")), None)
    rep = report(tmp_path / "out_w")
    assert rep["over_0"]["status"] == rep["at_0"]["status"] == "filtered"
    assert "all 2 windows filtered" in rep["over_0"]["reason"]
    assert rep["over_0"]["counts"]["windows_filtered_density"] == 2


def test_scene_count_needs_the_track_inside_the_image(tmp_path):
    """A track observed only behind the camera or outside the image is not a valid point."""
    import dataclasses

    scene = fd.make_scene(num_frames=4, hw=HW, K=K, n_wall=400, n_patch=0, seed=3)
    inside = scene.vis.all(0)
    observed = np.zeros_like(scene.vis)
    observed[:, inside] = True
    xyz = scene.xyz.copy()
    behind, off = np.flatnonzero(~inside)[:10], np.flatnonzero(~inside)[10:20]
    assert off.size == 10
    xyz[0, behind] = geo.apply_se3(scene.c2w[0], np.array([[0.1, 0.0, -1.0]]))  # behind camera 0
    xyz[0, off] = geo.apply_se3(scene.c2w[0], np.array([[5.0, 0.0, 1.0]]))  # in front, far right of the image
    observed[:, np.r_[behind, off]] = False
    observed[0, np.r_[behind, off]] = True
    fd.write_stereo4d(tmp_path, "edge_0", dataclasses.replace(scene, xyz=xyz), observed=observed)
    run_job(config(tmp_path, tmp_path / "out", filters={"min_valid_points": 0}), None)
    counts = report(tmp_path / "out")["edge_0"]["counts"]
    assert counts["scene_valid_points"] == int(inside.sum())


def _npz_path(root, name):
    return root / "npz" / f"{name}.npz"


def _rewrite(root, name, **changes):
    path = _npz_path(root, name)
    with np.load(path) as d:
        arrays = {k: d[k] for k in d.files}
    for k, v in changes.items():
        if v is None:
            arrays.pop(k)
        else:
            arrays[k] = v(arrays[k]) if callable(v) else v
    np.savez(path, **arrays)


def test_bad_input_is_reported_per_scene(tmp_path):
    scene = fd.make_scene(num_frames=8, hw=HW, K=K, seed=5)
    for name in ("good_0", "nokey_0", "shape_0", "nan_0", "trunc_0", "short_0", "novideo_0", "ragged_0"):
        fd.write_stereo4d(tmp_path, name, scene, video_frames=5 if name == "short_0" else None)
    _rewrite(tmp_path, "nokey_0", track_lengths=None)
    _rewrite(tmp_path, "shape_0", camera2world=lambda a: np.concatenate([a, a[:, :1]], 1))
    _rewrite(tmp_path, "nan_0", camera2world=lambda a: np.where(np.arange(a.size).reshape(a.shape) == 7, np.nan, a))
    _rewrite(tmp_path, "ragged_0", track_lengths=lambda a: a + 1)
    p = _npz_path(tmp_path, "trunc_0")
    p.write_bytes(p.read_bytes()[:300])
    (tmp_path / "processed" / "novideo_0" / "novideo_0-left_rectified.mp4").unlink()
    result = run_job(config(tmp_path, tmp_path / "out"), None)
    rep = report(tmp_path / "out")
    assert rep["good_0"]["status"] == "written" and rep["good_0"]["samples"] == 2
    reasons = {k: v["reason"] for k, v in rep.items() if k != "good_0"}
    assert all(rep[k]["status"] == "failed" for k in reasons) and result.failed == 7
    assert "missing key(s) ['track_lengths']" in reasons["nokey_0"]
    assert "camera2world has shape (8, 4, 4), expected (8, 3, 4)" in reasons["shape_0"]
    assert "camera2world has 1 non-finite values" in reasons["nan_0"]
    assert "unreadable npz" in reasons["trunc_0"]
    assert "has 5 frames but the npz has 8 timestamps" in reasons["short_0"]
    assert "no rectified left video" in reasons["novideo_0"]
    assert "track_lengths sum to" in reasons["ragged_0"]
    assert "traceback" not in json.dumps(rep)  # every one is a SceneError, not a crash
    assert sorted(samples(tmp_path / "out")) == ["stereo4d_train_good_0_000", "stereo4d_train_good_0_004"]
