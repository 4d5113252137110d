"""Geometry conventions and algorithms, on hand-computed cases."""
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from common import geometry as geo


def test_quaternion_order_is_w_first():
    # 90 degrees about +z written (w, x, y, z): x axis goes to y.
    q = [np.cos(np.pi / 4), 0.0, 0.0, np.sin(np.pi / 4)]
    r = geo.quat_wxyz_to_matrix(np.array(q))
    np.testing.assert_allclose(r @ [1, 0, 0], [0, 1, 0], atol=1e-12)
    # Read as (x, y, z, w) the same numbers would be a rotation about a tilted axis.
    assert not np.allclose(Rotation.from_quat(q).as_matrix(), r)
    np.testing.assert_allclose(geo.matrix_to_quat_wxyz(r), q, atol=1e-12)


def test_blender_to_opencv_axes():
    # A Blender camera at the origin with identity rotation looks along -z with +y up;
    # in OpenCV terms a point in front (world -z) has positive z, a point above has negative y.
    c2w_cv = np.eye(4) @ geo.GL_TO_CV
    w2c = geo.invert_se3(c2w_cv)
    np.testing.assert_allclose(geo.apply_se3(w2c, np.array([0.0, 0, -2])), [0, 0, 2])
    np.testing.assert_allclose(geo.apply_se3(w2c, np.array([0.0, 1, -2])), [0, -1, 2])
    np.testing.assert_allclose(geo.apply_se3(w2c, np.array([1.0, 0, -2])), [1, 0, 2])


def test_principal_point_is_half_pixel_left_of_raster_centre():
    k = geo.intrinsics_from_focal(35, 32, 512, 256)
    assert k[0, 0] == pytest.approx(560.0) and k[1, 1] == pytest.approx(560.0)
    assert (k[0, 2], k[1, 2]) == (255.5, 127.5)


def test_ray_distance_to_planar_depth():
    k = np.array([[100.0, 0, 1.5], [0, 100.0, 1.5], [0, 0, 1]])
    ray = np.full((4, 4), 10.0)
    z = geo.ray_distance_to_planar(ray, k)
    # pixel (u=0, v=3): ray (-1.5/100, 1.5/100, 1)
    expected = 10.0 / np.sqrt(1 + 0.015**2 + 0.015**2)
    assert z[3, 0] == pytest.approx(expected, rel=1e-6)
    assert (z <= 10.0).all()


def test_unproject_project_round_trip():
    k = np.array([[80.0, 0, 31.5], [0, 90.0, 23.5], [0, 0, 1]])
    depth = np.random.default_rng(0).uniform(1, 5, size=(48, 64))
    pts = geo.unproject(depth, k)
    uv, z = geo.project(pts, k)
    np.testing.assert_allclose(uv, geo.pixel_grid(48, 64), atol=1e-9)
    np.testing.assert_allclose(z, depth)


@pytest.mark.parametrize("with_scale", [False, True])
def test_umeyama_recovers_a_known_transform(with_scale):
    rng = np.random.default_rng(1)
    src = rng.normal(size=(200, 3))
    rot = Rotation.from_rotvec([0.3, -1.2, 0.7]).as_matrix()
    scale = 2.5 if with_scale else 1.0
    dst = scale * src @ rot.T + [1.0, -2.0, 3.0]
    fit = geo.umeyama(src, dst, with_scale=with_scale)
    np.testing.assert_allclose(fit.rotation, rot, atol=1e-10)
    np.testing.assert_allclose(fit.translation, [1, -2, 3], atol=1e-10)
    assert fit.scale == pytest.approx(scale)
    assert fit.rms_residual < 1e-10


def test_umeyama_never_returns_a_reflection():
    rng = np.random.default_rng(2)
    src = rng.normal(size=(50, 3))
    dst = src * [1, 1, -1]  # a mirror image: the best proper rotation is not the mirror
    fit = geo.umeyama(src, dst)
    assert np.linalg.det(fit.rotation) == pytest.approx(1.0)


def test_first_frame_alignment_ignores_a_few_outliers():
    rng = np.random.default_rng(3)
    world = rng.uniform(-1, 1, size=(500, 3))
    w2c = geo.se3(Rotation.from_rotvec([0.1, 0.2, -0.3]).as_matrix(), [0.5, 0.1, 4.0])
    cam = geo.apply_se3(w2c, world)
    cam[:20] += rng.normal(scale=0.5, size=(20, 3))  # edge pixels with a neighbour's depth
    fit = geo.fit_first_frame_alignment(world, cam)
    np.testing.assert_allclose(fit.world_to_camera, w2c, atol=1e-9)
    assert fit.rms_residual < 1e-9 < fit.rms_residual_all
    rot_deg, trans = geo.pose_disagreement(fit.world_to_camera, geo.invert_se3(w2c))
    assert rot_deg < 1e-6 and trans < 1e-9


def test_resize_map_updates_intrinsics_exactly():
    k = geo.intrinsics_from_focal(35, 32, 128, 96)
    pm = geo.resize_map((96, 128), geo.target_size(96, 128, 518, 14))
    k2 = pm.apply_to_intrinsics(k)
    point = np.array([0.3, -0.2, 2.0])
    uv, _ = geo.project(point, k)
    uv2, _ = geo.project(point, k2)
    np.testing.assert_allclose(uv2, pm.to_sample(uv), atol=1e-9)
    np.testing.assert_allclose(pm.to_source(uv2), uv, atol=1e-9)
    # The images' outer edges map onto each other: -0.5 -> -0.5 and W - 0.5 -> W' - 0.5.
    np.testing.assert_allclose(pm.to_sample(np.array([-0.5, -0.5])), [-0.5, -0.5], atol=1e-12)
    np.testing.assert_allclose(pm.to_sample(np.array([127.5, 95.5])), [518 - 0.5, 392 - 0.5], atol=1e-9)


def test_target_size_keeps_aspect_in_multiples_of_14():
    assert geo.target_size(512, 512, 518, 14) == (518, 518)
    assert geo.target_size(480, 640, 518, 14) == (392, 518)
    assert geo.target_size(1280, 720, 518, 14) == (518, 294)
    with pytest.raises(ValueError):
        geo.target_size(10, 10, 500, 14)


def test_resize_nearest_never_blends_ids():
    ids = np.zeros((4, 4), np.int64)
    ids[:, 2:] = 7
    pm = geo.resize_map((4, 4), (10, 10))
    out = geo.resize_nearest(ids, pm, (10, 10))
    assert set(np.unique(out)) == {0, 7}
    assert (out[:, :5] == 0).all() and (out[:, 5:] == 7).all()
    stack = np.stack([ids, ids * 2])
    np.testing.assert_array_equal(geo.resize_nearest(stack, pm, (10, 10), row_axis=1)[1], out * 2)


def test_scale_normalisation_gives_mean_one():
    rng = np.random.default_rng(4)
    depth = rng.uniform(2, 9, size=(3, 20, 30))
    depth[0, :5] = 0  # invalid pixels do not count
    k = np.repeat(geo.intrinsics_from_focal(35, 32, 30, 20)[None], 3, 0)
    c2w = geo.se3(Rotation.from_rotvec(rng.normal(size=(3, 3)) * 0.2).as_matrix(), rng.normal(size=(3, 3)))
    s = geo.normalise_depth_scene(depth, k, c2w)
    c2w_n = c2w.copy()
    c2w_n[:, :3, 3] /= s
    pts = geo.depth_points_in_world(depth / s, k, c2w_n)
    assert geo.mean_point_distance(pts, depth > 0) == pytest.approx(1.0, rel=1e-6)  # float32 per-pixel terms


def test_scale_normalisation_equals_the_brute_force_mean_distance():
    """The separable per-frame form equals unprojecting every valid pixel and averaging its
    distance, with skewed and per-frame intrinsics, zero, negative and NaN depth."""
    rng = np.random.default_rng(1)
    s, h, w = 3, 17, 23
    depth = rng.uniform(0.5, 4, (s, h, w)).astype(np.float32)
    depth[0, :3] = 0
    depth[1, 2, :5] = -1
    depth[2, 4, 4] = np.nan
    k = np.stack([np.array([[30.0 + i, 0.7, 11.3], [0, 28, 8.1], [0, 0, 1]]) for i in range(s)])
    c2w = geo.se3(Rotation.from_rotvec(rng.normal(size=(s, 3))).as_matrix(), 2 * rng.normal(size=(s, 3)))
    dist = []
    for z, kk, pose in zip(depth, k, c2w):
        points = z[..., None].astype(np.float64) * geo.camera_rays(kk, h, w) @ pose[:3, :3].T + pose[:3, 3]
        dist.append(np.linalg.norm(points, axis=-1)[z > 0])
    assert geo.normalise_depth_scene(depth, k, c2w) == pytest.approx(np.concatenate(dist).mean(), rel=1e-7)


def test_interpolate_poses_slerps_rotation_lerps_centre_and_never_extrapolates():
    times = np.array([0.0, 0.1, 0.2, 0.9])
    rot = Rotation.from_euler("z", [[0], [10], [30], [40]], degrees=True).as_matrix()
    poses = geo.se3(rot, [[0, 0, 0], [1, 0, 0], [1, 2, 0], [0, 0, 0]])
    got, valid = geo.interpolate_poses(times, poses, np.array([-0.01, 0.025, 0.1, 0.15, 0.2, 0.5, 0.95]),
                                       max_gap=0.5)
    np.testing.assert_array_equal(valid, [False, True, True, True, True, False, False])
    np.testing.assert_allclose(got[1, :3, :3], Rotation.from_euler("z", 2.5, degrees=True).as_matrix(), atol=1e-12)
    np.testing.assert_allclose(got[3, :3, :3], Rotation.from_euler("z", 20, degrees=True).as_matrix(), atol=1e-12)
    np.testing.assert_allclose(got[3, :3, 3], [1, 1, 0], atol=1e-12)
    np.testing.assert_allclose(got[[2, 4]], poses[[1, 2]], atol=1e-12)
    np.testing.assert_allclose(got[0], np.eye(4))  # invalid: identity, not the first pose


@pytest.mark.parametrize("camera_form,motion_form", [("divide", "rigid"), ("similarity", "similarity")])
def test_sample_world_anchors_scales_and_conjugates(camera_form, motion_form):
    rng = np.random.default_rng(4)
    s = 4
    c2w = geo.se3(Rotation.from_rotvec(rng.normal(size=(s, 3))).as_matrix(), 3 * rng.normal(size=(s, 3)))
    moving = geo.se3(Rotation.from_rotvec(0.2 * rng.normal(size=(s, 3))).as_matrix(), rng.normal(size=(s, 3)))
    moving[0] = np.eye(4)
    motions = np.stack([np.tile(np.eye(4), (s, 1, 1)), moving, np.tile(np.eye(4), (s, 1, 1))], axis=1)
    anchor = geo.invert_se3(c2w[0])
    seen = []
    world = geo.sample_world(anchor, c2w, lambda rel: seen.append(rel.copy()) or 2.5, motions,
                             camera_form=camera_form, motion_form=motion_form)
    np.testing.assert_allclose(seen[0], anchor @ c2w, atol=1e-12)  # the scale is measured re-anchored, unscaled
    assert world.scale == 2.5
    np.testing.assert_allclose(world.cam2world[0], np.eye(4), atol=1e-12)
    np.testing.assert_allclose(world.cam2world[:, :3, :3], seen[0][:, :3, :3], atol=1e-12)  # rotations unscaled
    np.testing.assert_allclose(world.cam2world[:, :3, 3], seen[0][:, :3, 3] / 2.5, atol=1e-12)
    # A source point p moved by T lands where the sample-world motion takes W p: T' W p = W T p.
    w = world.world_from_source
    np.testing.assert_allclose(w, geo.scale_transform(2.5) @ anchor, atol=0)
    p = rng.normal(size=3)
    for t in range(s):
        np.testing.assert_allclose(geo.apply_se3(world.instance_se3[t, 1], geo.apply_se3(w, p)),
                                   geo.apply_se3(w, geo.apply_se3(moving[t], p)), atol=1e-12)
    np.testing.assert_array_equal(world.instance_se3[:, 0], np.tile(np.eye(4), (s, 1, 1)))
    assert geo.moving_instances(world.instance_se3) == [True, False]


def test_sample_world_camera_anchor_and_exact_first_camera():
    c2w = geo.se3(Rotation.from_rotvec([[0.3, -0.2, 0.1], [0.1, 0.4, 0.2]]).as_matrix(), [[1.0, 2, 3], [2, 0, 1]])
    other = geo.se3(Rotation.from_rotvec([0.0, 0.01, 0.0]).as_matrix(), [0.01, 0, 0]) @ geo.invert_se3(c2w[0])
    world = geo.sample_world(other, c2w, lambda rel: 1.0, camera_anchor=geo.invert_se3(c2w[0]), exact_first=True)
    np.testing.assert_array_equal(world.cam2world[0], np.eye(4))
    np.testing.assert_allclose(world.cam2world[1], geo.invert_se3(c2w[0]) @ c2w[1], atol=1e-12)
    np.testing.assert_allclose(world.world_from_source, other, atol=0)  # the world follows `anchor`
