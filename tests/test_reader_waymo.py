"""Waymo reader (CUT3R layout): sparse LiDAR z in EXR, OpenCV or Waymo-axes cam2world, one sequence per camera."""

import numpy as np
import pytest

from pipeline.sources.waymo import ExrError, read_exr, sparse_depth_exr
from pipeline.static_windows import reprojection_agreement

from . import fake_datasets as fd
from . import readers_common as rc

HW = (60, 160)  # resized to 42 x 112
N = 4


def run(root, out, **dataset):
    return rc.run(rc.config(root, out, "waymo", {"window": {"window_length": N, "min_window_frames": 2}}, **dataset))


@pytest.fixture(scope="module")
def scene():
    return fd.make_rigid_scene(N, HW, seed=2, world_rotation=fd.LEVEL_CAMERA)  # Waymo: z-up world


@pytest.mark.parametrize("compression", [0, 2, 3])
def test_exr_decoder_reads_what_the_file_holds(tmp_path, compression):
    depth = np.where(np.random.default_rng(0).random((37, 23)) < 0.5, 0, np.linspace(0.5, 80, 37 * 23).reshape(37, 23))
    depth[3, 4] = np.inf
    fd.write_exr(tmp_path / "d.exr", depth.astype(np.float32), compression=compression)
    got = read_exr(tmp_path / "d.exr")
    np.testing.assert_array_equal(got, depth.astype(np.float32))
    clean = sparse_depth_exr(tmp_path / "d.exr")
    assert clean[3, 4] == 0 and (clean >= 0).all()  # non-finite -> 0 (no return)


def test_sparse_depth_and_both_pose_axes(scene, tmp_path):
    fd.write_waymo_preprocessed(tmp_path / "d" / "segment-1", scene, cam=1)
    fd.write_waymo_preprocessed(tmp_path / "d" / "segment-1", scene, cam=2)
    fd.write_waymo_preprocessed(tmp_path / "w" / "segment-1", scene, cam=1, waymo_axes=True)
    result, _, got = run(tmp_path / "d", tmp_path / "out")
    _, _, got_w = run(tmp_path / "w", tmp_path / "out_w", pose_axes="waymo")
    assert result.failed == 0 and sorted(got) == ["segment-1_cam1", "segment-1_cam2"]
    s = got["segment-1_cam1"]
    assert s["meta"]["depth_kind"] == "sparse" and s["meta"]["motion"] == "none"
    frac, n = reprojection_agreement(s["depth"].astype(np.float64), s["intrinsics"].astype(np.float64),
                                     s["cam2world"].astype(np.float64), 0, 1, 0.03)
    assert n > 300 and frac > 0.8  # the rest: the moving car
    np.testing.assert_allclose(got_w["segment-1_cam1"]["cam2world"], s["cam2world"], atol=1e-5)
    np.testing.assert_allclose(got_w["segment-1_cam1"]["depth"], s["depth"], rtol=1e-5)


def test_waymo_axes_read_as_opencv_fail_and_bad_files_are_reported(scene, tmp_path):
    root = tmp_path / "d"
    fd.write_waymo_preprocessed(root / "good", scene)
    fd.write_waymo_preprocessed(root / "axes", scene, waymo_axes=True)  # forgot the axes conversion
    seq = fd.write_waymo_preprocessed(root / "trunc", scene)
    p = seq / "00002_1.exr"
    p.write_bytes(p.read_bytes()[:-50])
    seq = fd.write_waymo_preprocessed(root / "piz", scene)
    b = bytearray((seq / "00000_1.exr").read_bytes())
    i = b.index(b"compression\0compression\0") + 28
    b[i] = 4  # PIZ
    (seq / "00000_1.exr").write_bytes(bytes(b))
    result, rep, got = run(root, tmp_path / "out")
    assert list(got) == ["good_cam1"] and result.failed == 3
    assert "camera axes" in rep["axes_cam1"]["reason"]
    assert "00002_1.exr" in rep["trunc_cam1"]["reason"]
    assert "compression 4 not supported" in rep["piz_cam1"]["reason"]
    with pytest.raises(ExrError, match="not an OpenEXR"):
        (tmp_path / "x.exr").write_bytes(b"\0" * 64)
        read_exr(tmp_path / "x.exr")


def test_side_camera_with_unconverted_axes_fails_the_gravity_guard(tmp_path):
    side = fd.make_rigid_scene(N, HW, seed=2, world_rotation=np.array([[1.0, 0, 0], [0, 0, 1.0], [0, -1.0, 0]]))
    fd.write_waymo_preprocessed(tmp_path / "d" / "seg", side, cam=4)
    fd.write_waymo_preprocessed(tmp_path / "d" / "segaxes", side, cam=4, waymo_axes=True)
    result, rep, got = run(tmp_path / "d", tmp_path / "out")
    assert list(got) == ["seg_cam4"] and result.failed == 1
    assert "from the world's down" in rep["segaxes_cam4"]["reason"]
    assert got["seg_cam4"]["meta"]["multiview_check"]["scene"]["gravity"]["median_deg"] < 1.0
