"""HyperSim reader (CUT3R layout): planar or ray-distance npy depth, NaN = no hit, c2w poses."""

import numpy as np
import pytest

from common import geometry as geo
from pipeline.static_windows import reprojection_agreement

from . import fake_datasets as fd
from . import readers_common as rc
from .conftest import reader

HW = (84, 112)
N = 4


def run(root, out, **dataset):
    return rc.run(rc.config(root, out, "hypersim", {"window": {"window_length": N, "min_window_frames": 2}}, **dataset))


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


# --------------------------------------------------------------------------- the raw release (HDF5)

from pipeline.sources.hypersim_raw import pinhole, tonemap  # noqa: E402


def raw_scenes(root):
    src = reader("hypersim", root, layout="raw")
    return src, {r.scene_id: r for r in src.list_scenes()}


@pytest.mark.parametrize("m", [fd.HYPERSIM_M_STANDARD, fd.HYPERSIM_M_TILT_SHIFT], ids=["standard", "tilt_shift"])
def test_raw_depth_intrinsics_and_cameras_against_analytic_truth(tmp_path, m):
    truth = fd.write_hypersim_raw(tmp_path, "ai_001_001", "cam_00", m, hw=HW)
    fd.write_hypersim_camera_table(tmp_path, {"ai_001_001": (HW, m)})
    src, refs = raw_scenes(tmp_path)
    scene = src.read_scene(refs["ai_001_001_cam_00"])
    assert scene.source_hw == HW and scene.frame_ids == [0, 1, 2, 3]
    depth = scene.load_depth(np.arange(4)).astype(np.float64)
    assert depth[0][0, 0] == 0  # NaN: nothing hit
    h, w = HW
    uv = geo.pixel_grid(h, w)
    for t in range(4):
        k, c2w = scene.intrinsics[t], scene.cam2world[t]
        np.testing.assert_allclose(c2w[:3, :3] @ c2w[:3, :3].T, np.eye(3), atol=1e-12)
        np.testing.assert_allclose(c2w[:3, 3], truth.centre_m[t], atol=1e-9)
        # Each pixel centre's analytic hit point projects exactly onto that pixel through K and the pose ...
        pix, z = geo.world_to_pixels(truth.hit_m[t], c2w, k)
        np.testing.assert_allclose(pix, uv, atol=1e-6)
        # ... and the stored planar depth is its z (float16 metres: 2^-11 relative)
        valid = depth[t] > 0
        np.testing.assert_allclose(depth[t][valid], z[valid], rtol=1.2e-3)
    if m is fd.HYPERSIM_M_STANDARD:  # an unshifted camera: principal point W/2 - 0.5, the notebook's fov
        np.testing.assert_allclose(scene.intrinsics[0], [[w / (2 * m[0, 0]), 0, w / 2 - 0.5],
                                                         [0, h / (2 * m[1, 1]), h / 2 - 0.5], [0, 0, 1]], atol=1e-9)
        assert scene.extra_meta["source"]["pinhole_rotation_deg"] < 1e-6
    else:  # tilt-shift: off-centre principal point and a turned camera, no rectification
        assert abs(scene.intrinsics[0, 0, 2] - (w / 2 - 0.5)) > 2 and abs(scene.intrinsics[0, 1, 2] - (h / 2 - 0.5)) > 2
        assert scene.extra_meta["source"]["pinhole_rotation_deg"] > 0.1


def test_pinhole_of_the_notebook_mapping_is_exact():
    hw = (768, 1024)
    k, q = pinhole(fd.HYPERSIM_M_TILT_SHIFT, hw)
    cc, rr = np.meshgrid([0, 511, 1023], [0, 400, 767])
    uv1 = np.stack([-1 + (2 * cc + 1) / 1024, 1 - (2 * rr + 1) / 768, np.ones_like(cc, float)], -1)
    rays_cv = uv1 @ fd.HYPERSIM_M_TILT_SHIFT.T @ geo.GL_TO_CV[:3, :3].T
    p = rays_cv @ q.T @ k.T
    np.testing.assert_allclose(p[..., :2] / p[..., 2:], np.stack([cc, rr], -1), atol=1e-8)
    assert (p[..., 2] > 0).all() and np.linalg.det(q) == pytest.approx(1.0)


def test_raw_scene_through_the_job_with_missing_frames_and_bad_files(tmp_path):
    root = tmp_path / "hs"
    table = {}
    for name in ("ai_001_001", "ai_001_002", "ai_002_001", "ai_003_001"):
        fd.write_hypersim_raw(root, name, "cam_00", fd.HYPERSIM_M_STANDARD, hw=HW)
        table[name] = (HW, fd.HYPERSIM_M_STANDARD)
    fd.write_hypersim_raw(root, "ai_001_002", "cam_01", fd.HYPERSIM_M_TILT_SHIFT, hw=HW)  # a second trajectory
    table["ai_002_001"] = ((HW[0] * 2, HW[1] * 2), fd.HYPERSIM_M_STANDARD)  # the table's size is not the files'
    del table["ai_003_001"]
    fd.write_hypersim_camera_table(root, table)
    (root / "ai_001_001" / "images" / "scene_cam_00_final_preview" / "frame.0002.tonemap.jpg").unlink()
    depth = root / "ai_001_002" / "images" / "scene_cam_01_geometry_hdf5" / "frame.0001.depth_meters.hdf5"
    depth.write_bytes(depth.read_bytes()[:600])  # truncated
    result, rep, got = run(root, tmp_path / "out", layout="raw")
    assert sorted(got) == ["ai_001_001_cam_00", "ai_001_002_cam_00"] and result.failed == 3
    s = got["ai_001_001_cam_00"]
    assert s["meta"]["source_frame_ids"] == [0, 1, 3]  # HyperSim's frame ids, frame 2 skipped
    assert rep["ai_001_001_cam_00"]["report"] == {"frames": 4, "missing_rgb": 1, "missing_depth": 0,
                                                  "without_keyframe": 0, "kept": 3}
    assert "frame.0001.depth_meters.hdf5" in rep["ai_001_002_cam_01"]["reason"]
    assert "camera table says 224x168" in rep["ai_002_001_cam_00"]["reason"]
    assert "ai_003_001 is not in" in rep["ai_003_001_cam_00"]["reason"]


def test_raw_colour_hdf5_is_tone_mapped_like_the_release_tool(tmp_path):
    fd.write_hypersim_raw(tmp_path, "ai_001_001", "cam_00", fd.HYPERSIM_M_STANDARD, hw=HW, color_hdf5=True)
    fd.write_hypersim_camera_table(tmp_path, {"ai_001_001": (HW, fd.HYPERSIM_M_STANDARD)})
    src = reader("hypersim", tmp_path, layout="raw", rgb="color_hdf5")
    (ref,) = src.list_scenes()
    rgb = src.read_scene(ref).load_rgb(np.array([0]))[0].astype(np.float64)
    import h5py

    with h5py.File(tmp_path / "ai_001_001/images/scene_cam_00_final_hdf5/frame.0000.color.hdf5", "r") as f:
        colour = f["dataset"][()].astype(np.float64)
    # scene_generate_images_tonemap.py: scale = 0.8^2.2 / p90(0.3 R + 0.59 G + 0.11 B), out = clip((scale c)^(1/2.2))
    scale = 0.8 ** 2.2 / np.percentile(0.3 * colour[..., 0] + 0.59 * colour[..., 1] + 0.11 * colour[..., 2], 90)
    np.testing.assert_allclose(rgb, np.round(255 * np.clip((scale * colour) ** (1 / 2.2), 0, 1)), atol=1.0)
    assert tonemap(np.zeros((2, 2, 3))).max() == 0  # black stays black (scale 0)
