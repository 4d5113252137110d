"""dataset=rosbag on bags written by rosbags' own writers (ROS 2 MCAP, ROS 2 SQLite, ROS 1), known answers.

The camera path goes map -> odom -> base_link -> camera_link -> camera_color_optical_frame (see
tests/ros_bags.py): TF at 30 Hz stamped 5 ms after each image, so every pose is interpolated.
"""
import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from common import geometry as geo
from pipeline import shards
from pipeline.job import run_job
from pipeline.sources.base import SceneError

from . import readers_common as rc
from . import ros_bags as rb
from .conftest import reader

KINDS = ["mcap", "sqlite3", "ros1"]


def bag_path(tmp_path, name, kind):
    return tmp_path / (f"{name}.bag" if kind == "ros1" else name)


def source(root, chunk_windows=None, window=4, **recording):
    return reader("rosbag", root, window_length=window, min_window_frames=2, chunk_windows=chunk_windows, **recording)


def scene_of(path, **kw):
    src = source(path, **kw)
    (ref,) = src.list_scenes()
    return src.read_scene(ref)


def config(root, out, **dataset):
    return rc.config(root, out, "rosbag", {"window": {"window_length": 4, "min_window_frames": 2}, "chunk_windows": None},
                     **dataset)


def report(out):
    return {s["scene"]: s for s in json.loads((Path(out) / "rosbag" / "report.json").read_text())["scenes"]}


@pytest.mark.parametrize("kind", KINDS)
def test_poses_through_the_tf_tree_intrinsics_and_depth_units(tmp_path, kind):
    path = rb.write_bag(bag_path(tmp_path, "rec", kind), rb.BagSpec(frames=10), kind)
    scene = scene_of(path)
    stamps = np.asarray(scene.frame_ids)
    np.testing.assert_array_equal(stamps, rb.T0 + np.arange(10) * rb.PERIOD)
    # map is the tree's root; each pose is slerp/lerp of odom -> base_link at the image stamp, chained
    # with the static map -> odom, base_link -> camera_link and the REP 103 -> 105 optical rotation.
    np.testing.assert_allclose(scene.cam2world, rb.camera_pose(stamps), atol=1e-9)
    np.testing.assert_array_equal(scene.intrinsics, np.repeat(rb.K[None], 10, 0))
    depth = scene.load_depth(np.arange(10))
    np.testing.assert_allclose(depth, np.stack([rb.depth_map(i) for i in range(10)]), atol=1e-6)  # mm -> m
    np.testing.assert_array_equal(scene.load_rgb(np.arange(3)), np.stack([rb.rgb_image(i) for i in range(3)]))
    src = scene.extra_meta["source"]
    assert src["world_frame"] == "map" and src["camera_frame"] == "camera_color_optical_frame"
    assert src["topics"]["image"] == "/camera/color/image_raw"
    assert src["topics"]["camera_info"] == "/camera/color/camera_info"
    assert src["topics"]["depth"] == "/camera/aligned_depth_to_color/image_raw"
    assert src["images_without_pose"] == 0 and src["images_without_depth"] == 0


def test_a_folder_of_bags_with_split_folders(tmp_path):
    for split in ("train", "val"):
        (tmp_path / split).mkdir()
    rb.write_bag(tmp_path / "val" / "walk", rb.BagSpec(frames=3, depth=None), "mcap")
    rb.write_bag(tmp_path / "train" / "drive.bag", rb.BagSpec(frames=3, depth=None), "ros1")
    rb.write_bag(tmp_path / "train" / "arm", rb.BagSpec(frames=3, depth=None), "sqlite3")
    rb.write_bag(tmp_path / "loose", rb.BagSpec(frames=3, depth=None), "mcap")
    refs = source(tmp_path).list_scenes()
    assert sorted((r.split, r.scene_id) for r in refs) == [("train", "arm"), ("train", "drive"), ("train", "loose"),
                                                           ("val", "walk")]
    assert [r.scene_id for r in reader("rosbag", tmp_path, splits=["val"]).list_scenes()] == ["walk"]


def test_bare_mcap_file_and_world_frame_override(tmp_path):
    bag = rb.write_bag(tmp_path / "rec", rb.BagSpec(frames=6), "mcap")
    bare = tmp_path / "bare.mcap"
    shutil.copy(rb.bare_mcap(bag), bare)
    scene = scene_of(bare, world_frame="odom")
    np.testing.assert_allclose(scene.cam2world, rb.camera_pose(scene.frame_ids, world="odom"), atol=1e-9)
    assert scene.extra_meta["source"]["world_frame"] == "odom"


@pytest.mark.parametrize("encoding", ["rgb8", "bgr8", "rgba8", "bgra8", "mono8", "png", "jpeg"])
def test_image_encodings(tmp_path, encoding):
    path = rb.write_bag(tmp_path / "rec", rb.BagSpec(frames=3, image=encoding, depth=None), "mcap")
    rgb = scene_of(path).load_rgb(np.arange(3)).astype(int)
    want = np.stack([rb.rgb_image(i) for i in range(3)]).astype(int)
    if encoding == "mono8":
        want = np.repeat(want[..., :1], 3, -1)
    err = np.abs(rgb - want).mean()
    assert err < (3.0 if encoding == "jpeg" else 1e-9)
    if encoding != "mono8":
        assert np.abs(rgb - want[..., ::-1]).mean() > 20  # channel order pinned


def test_unsupported_compressed_format_is_refused(tmp_path):
    path = rb.write_bag(tmp_path / "rec", rb.BagSpec(frames=2, image="jpeg", compressed_format="h264", depth=None),
                        "mcap")
    with pytest.raises(SceneError, match="CompressedImage format 'h264' is not supported"):
        scene_of(path)
    spelling = "bgr8; jpeg compressed bgr8"  # image_transport's own
    ok = rb.write_bag(tmp_path / "ok", rb.BagSpec(frames=2, image="jpeg", compressed_format=spelling, depth=None), "mcap")
    assert scene_of(ok).load_rgb(np.arange(1)).shape == (1,) + rb.HW + (3,)


@pytest.mark.parametrize("depth", ["32FC1", "compressedDepth"])
def test_depth_encodings_in_metres(tmp_path, depth):
    path = rb.write_bag(tmp_path / "rec", rb.BagSpec(frames=3, depth=depth), "sqlite3")
    got = scene_of(path).load_depth(np.arange(3))
    np.testing.assert_allclose(got, np.stack([rb.depth_map(i) for i in range(3)]), atol=1e-5)


def test_depth_of_another_camera_is_refused(tmp_path):
    path = rb.write_bag(tmp_path / "rec", rb.BagSpec(frames=3, depth_frame="camera_depth_optical_frame"), "mcap")
    with pytest.raises(SceneError, match="is in frame 'camera_depth_optical_frame'.*registered to the colour camera"):
        scene_of(path)
    assert scene_of(path, topics={"depth": "none"}).load_depth is None


def test_optical_frame_reached_only_through_a_body_frame(tmp_path):
    """Images stamped in camera_link (x forward, REP 103) and no optical frame in the tree:
    camera_axes=body converts once, and gives the same cameras as the tree with the optical frame."""
    path = rb.write_bag(tmp_path / "rec", rb.BagSpec(frames=5, image_frame="camera_link", optical_in_tree=False,
                                                    depth=None), "mcap")
    stamps = rb.T0 + np.arange(5) * rb.PERIOD
    body = scene_of(path, camera_axes="body")
    np.testing.assert_allclose(body.cam2world, rb.camera_pose(stamps), atol=1e-9)
    as_optical = scene_of(path)  # the body frame read as if it were optical: a different camera
    assert np.abs(as_optical.cam2world[:, :3, :3] - body.cam2world[:, :3, :3]).max() > 0.5


@pytest.mark.parametrize("pose_type", ["geometry_msgs/msg/PoseStamped", "nav_msgs/msg/Odometry"])
def test_pose_topics_without_tf(tmp_path, pose_type):
    path = rb.write_bag(tmp_path / "rec.bag", rb.BagSpec(frames=5, tf=False, depth=None, pose_topic="/camera/pose",
                                                        pose_type=pose_type), "ros1")
    scene = scene_of(path)
    np.testing.assert_allclose(scene.cam2world, rb.camera_pose(scene.frame_ids), atol=1e-9)
    assert scene.extra_meta["source"]["topics"]["pose"] == "/camera/pose"


def test_tf_gap_drops_and_counts_frames(tmp_path):
    # TF samples after images 5 and 6 are missing: images 5 and 6 are more than 20 ms from any sample.
    path = rb.write_bag(tmp_path / "rec", rb.BagSpec(frames=10, tf_skip=(5,)), "mcap")
    scene = scene_of(path)
    want = rb.T0 + np.array([0, 1, 2, 3, 4, 7, 8, 9]) * rb.PERIOD
    np.testing.assert_array_equal(scene.frame_ids, want)
    np.testing.assert_allclose(scene.cam2world, rb.camera_pose(want), atol=1e-9)
    src = scene.extra_meta["source"]
    assert src["dropped"] == {"outside_tf_range": 0, "tf_gap": 2} and src["images_without_pose"] == 2


def test_images_after_the_last_transform_are_dropped_not_extrapolated(tmp_path):
    spec = rb.BagSpec(frames=8, tf_offset_ns=-5_000_000, depth=None)  # the last image is 5 ms after the last TF
    scene = scene_of(rb.write_bag(tmp_path / "rec", spec, "mcap"))
    assert scene.num_frames == 7 and scene.extra_meta["source"]["dropped"]["outside_tf_range"] == 1


def test_topic_discovery_ambiguous_then_overridden(tmp_path):
    spec = rb.BagSpec(frames=4, depth=None, extra_image_topics=("/camera/infra1/image_rect_raw",))
    path = rb.write_bag(tmp_path / "rec", spec, "mcap")
    src = source(path)
    (ref,) = src.list_scenes()
    with pytest.raises(Exception) as err:
        src.read_scene(ref)
    msg = str(err.value)
    assert "ambiguous image topics" in msg and "dataset.topics.image=<topic>" in msg
    assert "/camera/color/image_raw (Image rgb8, 4 msgs)" in msg and "/camera/infra1/image_rect_raw" in msg
    assert "camera_info: /camera/color/camera_info (CameraInfo, 4 msgs)" in msg and "/tf (TFMessage" in msg
    scene = scene_of(path, topics={"image": "/camera/color/image_raw"})
    assert scene.num_frames == 4


def test_undistortion_with_opencv(tmp_path):
    """plumb_bob with strong radial distortion, undistort=true: each pixel of the output shows the ray
    that K gives it, i.e. the recorded image sampled where the distortion model (cv2.projectPoints) puts
    that ray. The test pattern is linear in u and v, so bilinear sampling is exact away from its wraps."""
    import cv2

    d = np.array([-0.3, 0.1, 0.001, -0.002, 0.0])
    path = rb.write_bag(tmp_path / "rec", rb.BagSpec(frames=1, depth=None, distortion=tuple(d)), "mcap")
    plain = scene_of(path)
    assert plain.extra_meta["source"]["calibration"]["D"] == pytest.approx(d.tolist())
    np.testing.assert_array_equal(plain.load_rgb(np.arange(1))[0], rb.rgb_image(0))  # recorded, not undone
    und = scene_of(path, undistort=True)
    np.testing.assert_allclose(und.intrinsics[0], rb.K)  # P = [K | 0]
    out = und.load_rgb(np.arange(1))[0].astype(float)
    h, w = rb.HW
    vv, uu = np.mgrid[8:h - 8, 8:w - 8]
    rays = np.stack([uu.ravel(), vv.ravel(), np.ones(uu.size)], 1) @ np.linalg.inv(rb.K).T
    src, _ = cv2.projectPoints(rays, np.zeros(3), np.zeros(3), rb.K, d)
    src = src.reshape(uu.shape + (2,)).astype(np.float32)
    want = cv2.remap(rb.rgb_image(0).astype(np.float32), src[..., 0], src[..., 1], cv2.INTER_LINEAR)
    err = np.abs(out[8:h - 8, 8:w - 8] - want)[..., 1]  # the green ramp (3 per row) does not wrap
    moved = np.abs(rb.rgb_image(0)[8:h - 8, 8:w - 8, 1].astype(float) - want[..., 1])
    assert np.percentile(err, 90) < 0.6
    assert np.percentile(moved, 90) > 3  # not undone, a tenth of the pixels would be off by more than a row


def test_job_bad_input_each_reported_the_rest_completes(tmp_path):
    root = tmp_path / "bags"
    root.mkdir()
    rb.write_bag(root / "good", rb.BagSpec(frames=8), "mcap")
    rb.write_bag(root / "good1.bag", rb.BagSpec(frames=8), "ros1")
    cut = rb.write_bag(tmp_path / "cut_src", rb.BagSpec(frames=8), "mcap")
    data = rb.bare_mcap(cut).read_bytes()
    (root / "truncated.mcap").write_bytes(data[: len(data) // 2])
    rb.write_bag(root / "yuv", rb.BagSpec(frames=4, image="yuv422", depth=None), "mcap")
    rb.write_bag(root / "noinfo", rb.BagSpec(frames=4, camera_info=False), "sqlite3")
    rb.write_bag(root / "nopath", rb.BagSpec(frames=4, image_frame="camera2_optical_frame"), "mcap")
    rb.write_bag(root / "backwards", rb.BagSpec(frames=6, backwards_at=2), "mcap")
    # TF only 100 ms before and 300 ms after the first image: every image lies in a gap of 400 ms
    rb.write_bag(root / "late", rb.BagSpec(frames=6, tf_times=(rb.T0 - 100_000_000, rb.T0 + 300_000_000)), "mcap")
    rb.write_bag(root / "gap", rb.BagSpec(frames=8, tf_skip=(5,)), "mcap")  # 2 frames dropped, the rest written
    result = run_job(config(root, tmp_path / "out", world_frame="map", sync_tolerance_ms=20.0), None)
    rep = report(tmp_path / "out")
    assert rep["good"]["status"] == "written" and rep["good1"]["status"] == "written"
    reasons = {k: v.get("reason", "") for k, v in rep.items()}
    assert rep["truncated"]["status"] == "failed" and "truncated.mcap: unreadable bag" in reasons["truncated"]
    assert "image encoding 'yuv422' is not supported" in reasons["yuv"]
    assert "no camera calibration" in reasons["noinfo"]
    assert "no transform path to the camera frame 'camera2_optical_frame'" in reasons["nopath"]
    assert "image (/camera/color/image_raw) timestamps go backwards: message 3" in reasons["backwards"]
    assert "within 20.0 ms without extrapolation" in reasons["late"] and "6 in a gap" in reasons["late"]
    assert rep["gap"]["status"] == "written" and rep["gap"]["report"] == {
        "images": 8, "images_without_pose": 2, "dropped": {"outside_tf_range": 0, "tf_gap": 2},
        "images_without_depth": 0}
    assert result.failed == 6 and not any("traceback" in v for v in rep.values())
    keys = sorted(s["__key__"] for s in shards.iter_samples(tmp_path / "out" / "rosbag"))
    assert keys == ["rosbag_train_gap_000", "rosbag_train_good1_000", "rosbag_train_good1_004",
                    "rosbag_train_good_000", "rosbag_train_good_004"]


@pytest.mark.parametrize("kind", ["sqlite3", "ros1"])
def test_truncated_bags_are_reported(tmp_path, kind):
    path = rb.write_bag(bag_path(tmp_path, "cut", kind), rb.BagSpec(frames=4), kind)
    target = path if kind == "ros1" else next(path.glob("*.db3"))
    data = target.read_bytes()
    target.write_bytes(data[: len(data) // 2])
    src = source(path)
    (ref,) = src.list_scenes()
    with pytest.raises(SceneError, match="unreadable bag .*(damaged|malformed)"):
        src.read_scene(ref)


@pytest.mark.parametrize("kind", KINDS)
def test_time_chunks_keep_every_frame_its_pose_and_depth(tmp_path, kind):
    path = rb.write_bag(bag_path(tmp_path, "rgbd", kind), rb.BagSpec(frames=12), kind)
    src = source(path, chunk_windows=1)
    refs = src.list_scenes()
    assert [r.scene_id for r in refs] == ["rgbd-00000", "rgbd-00001", "rgbd-00002"]
    scenes = [src.read_scene(r) for r in refs]
    stamps = np.concatenate([sc.frame_ids for sc in scenes])
    np.testing.assert_array_equal(stamps, rb.T0 + np.arange(12) * rb.PERIOD)
    np.testing.assert_allclose(np.concatenate([sc.cam2world for sc in scenes]), rb.camera_pose(stamps), atol=1e-9)
    depth = np.concatenate([sc.load_depth(np.arange(sc.num_frames)) for sc in scenes])
    np.testing.assert_allclose(depth, np.stack([rb.depth_map(i) for i in range(12)]), atol=1e-6)
    assert all(sc.extra_meta["source"]["images_without_depth"] == 0 for sc in scenes)


@pytest.mark.parametrize("chunk_windows", [None, 1])
def test_mounts_sent_once_on_tf_hold(tmp_path, chunk_windows):
    path = rb.write_bag(tmp_path / "once.bag", rb.BagSpec(frames=12, depth=None, static_topic="/tf"), "ros1")
    rb.assert_chunks_follow_the_camera_path(source(path, chunk_windows=chunk_windows), 12, chunk_windows)


def test_long_bag_in_time_chunks_with_ray_and_resume(tmp_path, ray_local):
    """24 frames, windows of 4, one window per chunk: 6 scenes converted by parallel tasks; a rerun resumes."""
    path = rb.write_bag(tmp_path / "long", rb.BagSpec(frames=24, depth=None), "sqlite3")
    cfg = config(path, tmp_path / "out", chunk_windows=1)
    cfg.update(num_workers=2)
    result = run_job(cfg, None)
    rep = report(tmp_path / "out")
    assert sorted(rep) == [f"long-{i:05d}" for i in range(6)] and result.failed == 0
    got = {s["meta"]["scene_id"]: s for s in shards.iter_samples(tmp_path / "out" / "rosbag")}
    assert len(got) == 6
    for i in range(6):
        s = got[f"long-{i:05d}"]
        stamps = np.asarray(s["meta"]["source_frame_ids"])
        np.testing.assert_array_equal(stamps, rb.T0 + (4 * i + np.arange(4)) * rb.PERIOD)
        rel = geo.invert_se3(rb.camera_pose(stamps[:1]))[0][None] @ rb.camera_pose(stamps)
        np.testing.assert_allclose(s["cam2world"][:, :3, :3], rel[:, :3, :3], atol=1e-5)
        np.testing.assert_allclose(s["cam2world"][:, :3, 3], rel[:, :3, 3], atol=1e-5)  # no depth: scale 1
    again = run_job(cfg, None)
    assert again.reused_groups == 3 and [e["status"] for e in again.scenes] == ["written"] * 6
