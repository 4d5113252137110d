"""The raw Kubric reader against generated scenes whose motion is known analytically.

Every convention is pinned by a check that a flipped convention would break: tracks against the
analytic trajectories (quaternion order, pose direction, axes), projection of analytic points onto
their pixel (half-pixel offset), depth against the analytic planar z (ray vs planar), and scenes
written with a wrong convention must fail with a reason.
"""
import json
import shutil

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from common import geometry as geo
from pipeline import shards, synthetic
from pipeline.sources.base import SceneError
from pipeline.sources.kubric import convert_kubric_scene, read_scene_folder

from .conftest import JPEG_QUALITY, SIZE, reader

OPTS = reader("kubric", long_side=SIZE).options  # conf/dataset/kubric.yaml's checks, at the test size


@pytest.fixture(scope="module")
def decoded(scene_dir):
    sample = convert_kubric_scene(read_scene_folder(scene_dir, "00003", "train"), OPTS)
    return shards.decode_sample(shards.encode_sample(sample, JPEG_QUALITY))


@pytest.fixture(scope="module")
def truth(scene_spec):
    return [synthetic.render_frame(scene_spec, t) for t in range(scene_spec.num_frames)]


def to_sample_world(decoded, points):
    return geo.apply_se3(np.array(decoded["meta"]["world_from_source"]), points)


def test_sample_contract(decoded, scene_spec):
    s = scene_spec.num_frames
    assert decoded["rgb"].shape == (s, SIZE, SIZE, 3) and decoded["rgb"].dtype == np.uint8
    np.testing.assert_allclose(decoded["cam2world"][0], np.eye(4), atol=1e-7)
    assert decoded["meta"]["motion"] == "dense_rigid"
    assert decoded["instance_se3"].shape == (s, len(scene_spec.objects) + 1, 4, 4)
    np.testing.assert_allclose(decoded["instance_se3"][:, 0], np.broadcast_to(np.eye(4), (s, 4, 4)), atol=1e-7)
    pts = geo.depth_points_in_world(decoded["depth"], decoded["intrinsics"], decoded["cam2world"].astype(np.float64))
    assert geo.mean_point_distance(pts, decoded["depth"] > 0) == pytest.approx(1.0, rel=1e-4)


def test_alignment_is_recorded_and_tight(decoded):
    a = decoded["meta"]["alignment"]
    assert a["method"] == "procrustes" and a["num_points"] > 200
    assert a["rms_residual"] < 1e-4 and a["camera_rotation_disagreement_deg"] < 1e-2
    assert a["fitted_scale"] == pytest.approx(1.0, abs=1e-3)


def test_depth_is_planar_z_of_the_analytic_surface(decoded, scene_spec, truth):
    # Analytic planar z = distance along the camera's viewing axis (Blender -z), times 1/scale.
    for t in (0, scene_spec.num_frames - 1):
        cam_pos, rot = scene_spec.camera_positions[t], scene_spec.camera_rotations[t]
        z = -((truth[t]["points"] - cam_pos) @ rot)[..., 2] / decoded["meta"]["scale_factor"]
        np.testing.assert_allclose(decoded["depth"][t], z, rtol=2e-4)


def test_cameras_project_analytic_points_onto_their_pixels(decoded, scene_spec, truth):
    # Pins axes, pose direction and the half-pixel offset: pixel centres are at integers.
    grid = geo.pixel_grid(SIZE, SIZE)
    for t in (0, 3, scene_spec.num_frames - 1):
        world = to_sample_world(decoded, truth[t]["points"])
        uv, z = geo.world_to_pixels(world, decoded["cam2world"][t].astype(np.float64), decoded["intrinsics"][t])
        assert (z > 0).all()
        np.testing.assert_allclose(uv, grid, atol=2e-3)


def test_dense_tracks_follow_the_analytic_trajectories(decoded, scene_spec, truth):
    tracks = shards.dense_tracks(decoded)
    seg0 = truth[0]["segmentation"]
    np.testing.assert_array_equal(decoded["instance_map"], seg0)
    x0 = truth[0]["points"]
    for t in range(scene_spec.num_frames):
        expected = x0.copy()
        for k, obj in enumerate(scene_spec.objects):
            m = seg0 == k + 1
            motion = obj.poses()[t] @ np.linalg.inv(obj.poses()[0])
            expected[m] = x0[m] @ motion[:3, :3].T + motion[:3, 3]
        np.testing.assert_allclose(tracks[t], to_sample_world(decoded, expected), atol=2e-4)
    moving = [i["moving"] for i in decoded["meta"]["instances"]]
    assert moving == [o.is_dynamic for o in scene_spec.objects]


def test_dense_tracks_reproject_onto_later_depth_where_visible(decoded, scene_spec, truth):
    tracks = shards.dense_tracks(decoded)
    seg0 = truth[0]["segmentation"]
    t = scene_spec.num_frames - 1
    uv, z = geo.world_to_pixels(tracks[t], decoded["cam2world"][t].astype(np.float64), decoded["intrinsics"][t])
    # Bilinear depth at the projected position, where all four neighbours show the same instance.
    c0, r0 = np.floor(uv[..., 0]).astype(int), np.floor(uv[..., 1]).astype(int)
    inside = (c0 >= 0) & (c0 < SIZE - 1) & (r0 >= 0) & (r0 < SIZE - 1) & (z > 0)
    c0, r0 = np.clip(c0, 0, SIZE - 2), np.clip(r0, 0, SIZE - 2)
    fc, fr = uv[..., 0] - c0, uv[..., 1] - r0
    seg_t, depth_t = truth[t]["segmentation"], decoded["depth"][t]
    same = np.ones_like(inside)
    later_depth = np.zeros(z.shape)
    for dr, dc, wgt in ((0, 0, (1 - fr) * (1 - fc)), (0, 1, (1 - fr) * fc), (1, 0, fr * (1 - fc)), (1, 1, fr * fc)):
        same &= seg_t[r0 + dr, c0 + dc] == seg0
        later_depth += wgt * depth_t[r0 + dr, c0 + dc]
    visible = inside & same & (z < later_depth * 1.05)  # not hidden behind another part
    moving = np.isin(seg0, [k + 1 for k, o in enumerate(scene_spec.objects) if o.is_dynamic])
    assert (visible & moving).sum() > 100
    rel = np.abs(later_depth[visible] / z[visible] - 1)
    assert np.median(rel) < 1e-3 and np.quantile(rel, 0.9) < 3e-3


def _rewrite_metadata(src, dst, change):
    shutil.copytree(src, dst)
    meta = json.loads((dst / "metadata.json").read_text())
    change(meta)
    (dst / "metadata.json").write_text(json.dumps(meta))
    return dst


def _reorder_camera_quaternions(meta):  # written (x, y, z, w) instead of (w, x, y, z)
    meta["camera"]["quaternions"] = [q[1:] + q[:1] for q in meta["camera"]["quaternions"]]


def _world_to_camera_poses(meta):  # pose stored as world-to-camera
    rots = Rotation.from_quat(meta["camera"]["quaternions"], scalar_first=True)
    pos = np.array(meta["camera"]["positions"])
    meta["camera"]["quaternions"] = rots.inv().as_quat(scalar_first=True).tolist()
    meta["camera"]["positions"] = (-rots.inv().apply(pos)).tolist()


def _opencv_axes(meta):  # camera-to-world given in OpenCV axes instead of Blender's
    rots = Rotation.from_quat(meta["camera"]["quaternions"], scalar_first=True) * Rotation.from_euler("x", np.pi)
    meta["camera"]["quaternions"] = rots.as_quat(scalar_first=True).tolist()


def _reorder_instance_quaternions(meta):
    for inst in meta["instances"]:
        inst["quaternions"] = [q[1:] + q[:1] for q in inst["quaternions"]]


@pytest.mark.parametrize("change, reason", [
    (_reorder_camera_quaternions, "disagrees with the metadata camera"),
    (_world_to_camera_poses, "disagrees with the metadata camera"),
    (_opencv_axes, "disagrees with the metadata camera"),
    (_reorder_instance_quaternions, "disagree with bboxes_3d"),
])
def test_wrong_conventions_fail_the_scene(scene_dir, tmp_path, change, reason):
    bad = _rewrite_metadata(scene_dir, tmp_path / "bad", change)
    with pytest.raises(SceneError, match=reason):
        convert_kubric_scene(read_scene_folder(bad, "bad", "train"), OPTS)


def test_planar_depth_where_ray_distance_is_expected_fails(scene_dir, tmp_path):
    bad = tmp_path / "planar"
    shutil.copytree(scene_dir, bad)
    scene = read_scene_folder(bad, "planar", "train")
    k = geo.intrinsics_from_focal(scene.focal_length, scene.sensor_width, SIZE, SIZE)
    scene.ray_depth = np.stack([geo.ray_distance_to_planar(d, k) for d in scene.ray_depth])
    with pytest.raises(SceneError, match="Procrustes residual"):
        convert_kubric_scene(scene, OPTS)


def test_resizing_keeps_tracks_and_cameras_consistent(scene_dir):
    sample = convert_kubric_scene(read_scene_folder(scene_dir, "00003", "train"), reader("kubric").options)
    assert sample.rgb.shape[1:3] == (518, 518)
    pm = sample.meta["pixel_map"]
    assert pm["sx"] == pytest.approx(518 / SIZE) and pm["ox"] == pytest.approx((518 / SIZE - 1) / 2)
    d = shards.decode_sample(shards.encode_sample(sample, JPEG_QUALITY))
    tracks = shards.dense_tracks(d)
    # Frame-0 points project back onto their own pixel with frame 0's camera.
    uv, _ = geo.world_to_pixels(tracks[0], d["cam2world"][0].astype(np.float64), d["intrinsics"][0])
    np.testing.assert_allclose(uv, geo.pixel_grid(518, 518), atol=1e-3)
