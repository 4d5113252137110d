"""HyperSim reader (CUT3R layout): planar or ray-distance npy depth, NaN = no hit, c2w poses."""
import json
from pathlib import Path

import numpy as np
import pytest

from pipeline import geometry as geo
from pipeline import shards
from pipeline.job import run_job
from pipeline.static_windows import reprojection_agreement

from . import fake_datasets as fd
from .conftest import job_config

HW = (84, 112)
N = 4


def run(root, out, **dataset):
    cfg = job_config(root, out)
    cfg["dataset"] = {"name": "hypersim", "root": str(root), "window": {"window_length": N, "min_window_frames": 2},
                      **dataset}
    result = run_job(cfg, None)
    rep = {s["scene"]: s for s in json.loads((Path(out) / "hypersim" / "report.json").read_text())["scenes"]}
    return result, rep, {s["meta"]["scene_id"]: s for s in shards.iter_samples(Path(out) / "hypersim")}


@pytest.fixture(scope="module")
def scene():
    return fd.make_rigid_scene(N, HW, with_object=False, sky=True)  # "sky" = no geometry hit (NaN)


@pytest.mark.parametrize("kind", ["planar", "ray"])
def test_depth_kinds_meet_in_the_world(scene, tmp_path, kind):
    fd.write_hypersim_preprocessed(tmp_path / "d" / "ai_001_001" / "cam_00", scene, ray=kind == "ray")
    result, _, got = run(tmp_path / "d", tmp_path / "out", depth_kind=kind)
    s = got["ai_001_001_cam_00"]
    assert result.failed == 0 and s["meta"]["source"]["depth_kind"] == kind
    np.testing.assert_array_equal(s["depth"] == 0, scene.depth == 0)  # NaN -> 0
    np.testing.assert_allclose(s["depth"] * s["meta"]["scale_factor"], scene.depth, rtol=2e-4, atol=1e-5)
    frac, n = reprojection_agreement(s["depth"].astype(np.float64), s["intrinsics"].astype(np.float64),
                                     s["cam2world"].astype(np.float64), 0, N - 1, 0.03)
    assert n > 3000 and frac > 0.97


def test_ray_depth_read_as_planar_is_off_axis_wrong(scene, tmp_path):
    fd.write_hypersim_preprocessed(tmp_path / "d" / "ai_001_001" / "cam_00", scene, ray=True)
    _, _, got = run(tmp_path / "d", tmp_path / "out", depth_kind="planar")
    s = got["ai_001_001_cam_00"]
    ratio = s["depth"][0] * s["meta"]["scale_factor"] / np.where(scene.depth[0] > 0, scene.depth[0], 1)
    assert ratio[scene.depth[0] > 0].max() > 1.1  # corners: the ray norm, kept only by depth_kind=ray


def test_bad_input_is_reported_per_scene(scene, tmp_path):
    root = tmp_path / "d"
    fd.write_hypersim_preprocessed(root / "ai_001_001" / "cam_00", scene)
    fd.write_hypersim_preprocessed(root / "ai_001_001" / "cam_01", scene, poses=scene.c2w @ geo.GL_TO_CV)  # GL axes
    c = fd.write_hypersim_preprocessed(root / "ai_001_002" / "cam_00", scene)
    np.save(c / "000002_depth.npy", np.zeros((3, 4), np.int32))
    c = fd.write_hypersim_preprocessed(root / "ai_001_003" / "cam_00", scene)
    np.savez(c / "000001_cam.npz", intrinsics=scene.K)
    result, rep, got = run(root, tmp_path / "out")
    assert list(got) == ["ai_001_001_cam_00"] and result.failed == 3
    assert "camera axes" in rep["ai_001_001_cam_01"]["reason"]
    assert "000002_depth.npy: expected an (H,W) float depth map" in rep["ai_001_002_cam_00"]["reason"]
    assert "000001_cam.npz: needs intrinsics and pose" in rep["ai_001_003_cam_00"]["reason"]
