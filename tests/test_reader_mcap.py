"""MCAP reader: Foxglove CompressedImage/RawImage, CameraCalibration, FrameTransform, timestamp sync."""
import json
from pathlib import Path

import numpy as np
import pytest

from common import geometry as geo
from pipeline import shards
from pipeline.job import run_job

from . import fake_datasets as fd
from . import readers_common as rc
from .conftest import SIZE

HW = (84, SIZE)


def config(root, out, **dataset):
    return rc.config(root, out, "mcap", {"window": {"window_length": 4, "min_window_frames": 2},
                                         "topics": {"depth": "/camera/depth"}, "chunk_windows": None}, **dataset)


def report(out):
    return {s["scene"]: s for s in json.loads((Path(out) / "mcap" / "report.json").read_text())["scenes"]}


def samples(out):
    return {s["__key__"]: s for s in shards.iter_samples(Path(out) / "mcap")}


@pytest.mark.parametrize("encoding", ["protobuf", "json"])
def test_cameras_depth_and_images_match_the_recording(tmp_path, encoding):
    scene = fd.make_scene(num_frames=8, hw=HW, seed=31)
    # poses stamped with the images (a transform is the pose at its own stamp: interpolated, not matched)
    fd.write_mcap(tmp_path / "rec_a.mcap", scene, encoding=encoding, extra_images=2, pose_jitter_ns=0)  # 2 trailing images, no pose
    result = run_job(config(tmp_path, tmp_path / "out"), None)
    assert result.failed == 0
    got = samples(tmp_path / "out")
    assert sorted(got) == ["mcap_train_rec_a_000", "mcap_train_rec_a_004"]
    for s in got.values():
        meta = s["meta"]
        start = meta["window"]["start"]
        frames = np.arange(start, start + 4)
        assert meta["motion"] == "none" and meta["depth_kind"] == "dense"
        assert meta["source"]["images_without_pose"] == 2 and meta["source"]["camera_frame"] == "cam_optical"
        np.testing.assert_allclose(s["intrinsics"][0], scene.K, atol=1e-4)
        # Relative cameras from x,y,z,w quaternions of the camera's pose in the world (scaled world).
        rel = geo.invert_se3(scene.c2w[start])[None] @ scene.c2w[frames]
        scale = meta["scale_factor"]
        np.testing.assert_allclose(s["cam2world"][:, :3, :3], rel[:, :3, :3], atol=1e-5)
        np.testing.assert_allclose(s["cam2world"][:, :3, 3] * scale, rel[:, :3, 3], atol=1e-4)
        np.testing.assert_array_equal(s["cam2world"][0], np.eye(4, dtype=np.float32))
        # Depth: 16UC1 millimetres -> metres -> the sample's units.
        np.testing.assert_allclose(s["depth"] * scale, scene.depth[frames], atol=1e-3, rtol=1e-3)
        err = np.abs(s["rgb"].astype(int) - scene.rgb[frames]).mean()  # JPEG in the shard
        assert err < 4.0 < np.abs(s["rgb"].astype(int) - scene.rgb[frames][..., ::-1]).mean()  # channel order kept
        pts = geo.depth_points_in_world(s["depth"], s["intrinsics"], s["cam2world"])[s["depth"] > 0]
        assert np.linalg.norm(pts, axis=-1).mean() == pytest.approx(1, abs=1e-4)


def test_the_reader_takes_the_quaternion_fields_by_name(tmp_path):
    """The reader on two recordings of one scene: quaternion fields x, y, z, w as Foxglove defines
    them give the analytic rotations; a writer that put w, x, y, z into those fields gives the
    rotations those numbers mean read as x, y, z, w, which are far from the analytic ones."""
    scene = fd.make_scene(num_frames=4, hw=HW, seed=31)
    # poses at the image stamps: the reader interpolates between transforms (slerp), exact only there
    fd.write_mcap(tmp_path / "right.mcap", scene, pose_jitter_ns=0)
    fd.write_mcap(tmp_path / "wrong.mcap", scene, quaternion_order="wxyz", pose_jitter_ns=0)
    assert run_job(config(tmp_path, tmp_path / "out"), None).failed == 0
    got = samples(tmp_path / "out")

    def relative(rotations):  # the sample world: camera 0's rotation is the identity
        return rotations[0].T[None] @ rotations

    truth = relative(scene.c2w[:, :3, :3])
    q = geo.Rotation.from_matrix(scene.c2w[:, :3, :3]).as_quat()  # x, y, z, w
    misread = relative(geo.Rotation.from_quat(q[:, [3, 0, 1, 2]]).as_matrix())  # w, x, y, z taken as x, y, z, w
    right, wrong = got["mcap_train_right_000"]["cam2world"][:, :3, :3], got["mcap_train_wrong_000"]["cam2world"][:, :3, :3]
    np.testing.assert_allclose(right, truth, atol=1e-5)
    np.testing.assert_allclose(wrong, misread, atol=1e-5)
    # Relative to camera 0 the misread pan is small, yet far beyond the tolerance above.
    degrees = np.degrees(geo.Rotation.from_matrix(wrong.transpose(0, 2, 1) @ truth).magnitude())
    assert degrees.max() > 1.0


def test_bad_input_is_reported_per_scene(tmp_path):
    scene = fd.make_scene(num_frames=4, hw=HW, seed=31)
    fd.write_mcap(tmp_path / "good.mcap", scene)
    fd.write_mcap(tmp_path / "nocal.mcap", scene, calibration=False)
    fd.write_mcap(tmp_path / "nopose.mcap", scene, poses=False)
    fd.write_mcap(tmp_path / "late.mcap", scene, pose_jitter_ns=15_000_000)  # 15 ms off (18 ms from the next image)
    p = fd.write_mcap(tmp_path / "trunc.mcap", scene)
    p.write_bytes(p.read_bytes()[: len(p.read_bytes()) // 2])
    run_job(config(tmp_path, tmp_path / "out", sync_tolerance_ms=10.0), None)
    rep = report(tmp_path / "out")
    assert rep["good"]["status"] == "written"
    assert rep["nocal"]["status"] == "failed" and "no CameraCalibration on /camera/calibration" in rep["nocal"]["reason"]
    assert rep["nopose"]["status"] == "failed" and "no camera poses" in rep["nopose"]["reason"]
    assert rep["late"]["status"] == "failed" and "has a pose world -> cam_optical within 10.0 ms" in rep["late"]["reason"]
    assert rep["trunc"]["status"] == "failed" and "trunc.mcap" in rep["trunc"]["reason"]
    assert not any("traceback" in v for v in rep.values())
    assert list(samples(tmp_path / "out")) == ["mcap_train_good_000"]
