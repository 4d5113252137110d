"""ARKitScenes reader: raw (rotated sensor frames, world-to-camera .traj, .pincam, mm depth) and CUT3R layout."""
import json
from pathlib import Path

import numpy as np
import pytest

from pipeline import geometry as geo
from pipeline import shards
from pipeline.job import run_job
from pipeline.static_windows import reprojection_agreement, rotate_image, rotate_upright

from . import fake_datasets as fd
from .conftest import job_config

HW = (84, 112)  # upright; the sensor frames are 112 x 84 portrait-turned
N = 5


def run(root, out, **dataset):
    cfg = job_config(root, out)
    cfg["dataset"] = {"name": "arkitscenes", "root": str(root), "layout": "raw",
                      "window": {"window_length": N, "min_window_frames": 2}, **dataset}
    result = run_job(cfg, None)
    rep = {s["scene"]: s for s in json.loads((Path(out) / "arkitscenes" / "report.json").read_text())["scenes"]}
    return result, rep, {s["meta"]["scene_id"]: s for s in shards.iter_samples(Path(out) / "arkitscenes")}


@pytest.fixture(scope="module")
def upright():
    return fd.make_rigid_scene(N, HW, with_object=False, sky=False,
                               K=np.array([[80.0, 0, 54.3], [0, 81.0, 42.1], [0, 0, 1]]))


def check_upright(s, sc):
    np.testing.assert_allclose(s["intrinsics"][0], sc.K, atol=1e-4)
    np.testing.assert_allclose(s["depth"] * s["meta"]["scale_factor"], sc.depth, atol=6e-4)
    frac, n = reprojection_agreement(s["depth"].astype(np.float64), s["intrinsics"].astype(np.float64),
                                     s["cam2world"].astype(np.float64), 0, N - 1, 0.03)
    assert n > 3000 and frac > 0.97
    w = np.asarray(s["meta"]["world_from_source"])
    expect = w[None] @ sc.c2w
    expect[:, :3, :3] *= s["meta"]["scale_factor"]
    np.testing.assert_allclose(s["cam2world"], expect, atol=2e-5)


def test_raw_rotated_frames_come_out_upright(upright, tmp_path):
    fd.write_arkitscenes_raw(tmp_path / "raw", "Training", "41069021", upright, sky="Left")
    result, rep, got = run(tmp_path / "raw", tmp_path / "out")
    assert result.failed == 0 and list(got) == ["41069021"]
    s = got["41069021"]
    assert s["rgb"].shape == (N, 84, 112, 3) and s["meta"]["split"] == "train"
    assert s["meta"]["source"]["sky_direction"] == "Left" and s["meta"]["source"]["quarter_turns_cw"] == 1
    check_upright(s, upright)
    assert np.abs(s["rgb"].astype(int) - upright.rgb).mean() < 4  # JPEG only: the pixels are upright too


def test_rotation_helpers_agree_with_the_pixels(upright):
    k_raw, c2w_raw, rgb_raw, depth_raw = fd.arkit_raw_from_upright(upright)
    k, c2w, hw = rotate_upright(k_raw, c2w_raw, depth_raw.shape[1:], 1)
    assert hw == HW
    np.testing.assert_allclose(k, upright.K, atol=1e-9)
    np.testing.assert_allclose(c2w, upright.c2w, atol=1e-9)
    np.testing.assert_array_equal(rotate_image(depth_raw[0], 1), upright.depth[0])
    # Four quarter turns are the identity; a half turn maps the principal point through the centre.
    k4, c4, _ = rotate_upright(k_raw, c2w_raw, depth_raw.shape[1:], 4)
    np.testing.assert_allclose(k4, k_raw) and np.testing.assert_allclose(c4, c2w_raw)
    k2, _, _ = rotate_upright(upright.K, upright.c2w[0], HW, 2)
    np.testing.assert_allclose(k2[:2, 2], [HW[1] - 1 - upright.K[0, 2], HW[0] - 1 - upright.K[1, 2]])


def test_preprocessed_layout(upright, tmp_path):
    fd.write_arkitscenes_preprocessed(tmp_path / "pre" / "Test" / "42445781", upright)
    result, _, got = run(tmp_path / "pre", tmp_path / "out", layout="preprocessed")
    assert result.failed == 0 and got["42445781"]["meta"]["split"] == "test"
    check_upright(got["42445781"], upright)


def test_bad_and_flipped_input_fails_per_scene(upright, tmp_path):
    root = tmp_path / "raw"
    fd.write_arkitscenes_raw(root, "Training", "good", upright)
    fd.write_arkitscenes_raw(root, "Training", "c2wtraj", upright, traj_c2w=True)  # pose direction flipped
    v = fd.write_arkitscenes_raw(root, "Training", "badpincam", upright)
    next((v / "lowres_wide_intrinsics").iterdir()).write_text("256 192 nan\n")
    v = fd.write_arkitscenes_raw(root, "Training", "nosky", upright)
    (root / "metadata.csv").write_text("\n".join(ln for ln in (root / "metadata.csv").read_text().splitlines()
                                                 if not ln.startswith("nosky")) + "\n")
    result, rep, got = run(root, tmp_path / "out")
    assert list(got) == ["good"] and result.failed == 3
    assert "pose direction" in rep["c2wtraj"]["reason"]
    assert "expected 'width height fx fy cx cy'" in rep["badpincam"]["reason"]
    assert "sky_direction None" in rep["nosky"]["reason"]
