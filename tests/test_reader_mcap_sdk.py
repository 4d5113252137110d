"""dataset=mcap on recordings written by the Foxglove SDK (foxglove-sdk, protobuf): FrameTransform chains.

The same analytic camera path as the ROS bags (tests/ros_bags.py), sent as FrameTransforms: a
static map -> odom, base_link -> camera_link and camera_link -> optical frame on /tf_static, the
dynamic odom -> base_link on /tf at 30 Hz, 5 ms after each image; depth as a 16UC1 RawImage in mm.
"""
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from pipeline.sources.recording import BODY_FROM_OPTICAL

from . import ros_bags as rb
from .conftest import reader

foxglove = pytest.importorskip("foxglove")


def _ts(t):
    from foxglove.messages import Timestamp

    return Timestamp(sec=int(t // 1_000_000_000), nsec=int(t % 1_000_000_000))


def _tf(t, parent, child, m):
    from foxglove.messages import FrameTransform, Quaternion, Vector3

    q = Rotation.from_matrix(m[:3, :3]).as_quat()
    return FrameTransform(timestamp=_ts(t), parent_frame_id=parent, child_frame_id=child,
                          translation=Vector3(x=m[0, 3], y=m[1, 3], z=m[2, 3]),
                          rotation=Quaternion(x=q[0], y=q[1], z=q[2], w=q[3]))


def write_sdk_mcap(path, frames=8, calibration=True, jpeg=False, tf_frames=None, static_topic="/tf_static"):
    import cv2
    from foxglove.channels import (CameraCalibrationChannel, CompressedImageChannel, FrameTransformsChannel,
                                   RawImageChannel)
    from foxglove.messages import CameraCalibration, CompressedImage, FrameTransforms, RawImage

    ctx = foxglove.Context()
    h, w = rb.HW
    frame = "camera_color_optical_frame"
    with foxglove.open_mcap(str(path), context=ctx) as _:
        image = CompressedImageChannel("/camera/image", context=ctx)
        cal = CameraCalibrationChannel("/camera/calibration", context=ctx)
        tf = FrameTransformsChannel("/tf", context=ctx)
        static = tf if static_topic == "/tf" else FrameTransformsChannel(static_topic, context=ctx)
        depth = RawImageChannel("/camera/depth", context=ctx)
        static.log(FrameTransforms(transforms=[_tf(rb.T0, "map", "odom", rb.MAP_FROM_ODOM),
                                               _tf(rb.T0, "base_link", "camera_link", rb.BASE_FROM_CAMLINK),
                                               _tf(rb.T0, "camera_link", frame, BODY_FROM_OPTICAL)]), log_time=rb.T0)
        first = rb.T0 - rb.PERIOD + 5_000_000
        tf.log(FrameTransforms(transforms=[_tf(first, "odom", "base_link", rb.odom_from_base(first)[0])]),
               log_time=rb.T0)
        for i in range(frames):
            t = rb.T0 + i * rb.PERIOD
            log = t + 1_000_000
            if calibration:
                cal.log(CameraCalibration(timestamp=_ts(t), frame_id=frame, width=w, height=h,
                                          distortion_model="plumb_bob", D=[0.0] * 5, K=rb.K.ravel().tolist(),
                                          R=np.eye(3).ravel().tolist(), P=np.c_[rb.K, np.zeros(3)].ravel().tolist()),
                        log_time=log)
            ext = ".jpg" if jpeg else ".png"
            data = cv2.imencode(ext, rb.rgb_image(i)[..., ::-1])[1].tobytes()
            image.log(CompressedImage(timestamp=_ts(t), frame_id=frame, data=data, format=ext[1:]), log_time=log)
            mm = np.round(rb.depth_map(i) * 1000).astype("<u2")
            depth.log(RawImage(timestamp=_ts(t), frame_id=frame, width=w, height=h, encoding="16UC1", step=2 * w,
                               data=mm.tobytes()), log_time=log)
            tt = t + 5_000_000
            if tf_frames is not None and i >= tf_frames:
                continue  # the transforms stop: later images would need extrapolation
            tf.log(FrameTransforms(transforms=[_tf(tt, "odom", "base_link", rb.odom_from_base(tt)[0])]),
                   log_time=log + 5_000_000)
    return path


def source(root, **recording):
    return reader("mcap", root, window_length=4, min_window_frames=2, topics={"depth": "/camera/depth"}, **recording)


def test_frame_transform_chain_intrinsics_and_depth(tmp_path):
    path = write_sdk_mcap(tmp_path / "sdk.mcap")
    src = source(path, chunk_windows=None)
    (ref,) = src.list_scenes()
    scene = src.read_scene(ref)
    stamps = np.asarray(scene.frame_ids)
    np.testing.assert_array_equal(stamps, rb.T0 + np.arange(8) * rb.PERIOD)
    np.testing.assert_allclose(scene.cam2world, rb.camera_pose(stamps), atol=1e-9)  # map is the root
    np.testing.assert_array_equal(scene.intrinsics[0], rb.K)
    np.testing.assert_allclose(scene.load_depth(np.arange(8)), np.stack([rb.depth_map(i) for i in range(8)]), atol=1e-6)
    np.testing.assert_array_equal(scene.load_rgb(np.arange(2)), np.stack([rb.rgb_image(i) for i in range(2)]))
    assert scene.extra_meta["source"]["world_frame"] == "map"
    odom = source(path, chunk_windows=None, world_frame="odom").read_scene(ref)
    np.testing.assert_allclose(odom.cam2world, rb.camera_pose(stamps, world="odom"), atol=1e-9)


def test_images_past_the_last_transform_are_dropped_and_counted(tmp_path):
    path = write_sdk_mcap(tmp_path / "sdk.mcap", frames=8, tf_frames=5)  # last sample 5 ms after image 4
    src = source(path, chunk_windows=None)
    scene = src.read_scene(src.list_scenes()[0])
    np.testing.assert_array_equal(scene.frame_ids, rb.T0 + np.arange(5) * rb.PERIOD)
    assert scene.extra_meta["source"]["dropped"] == {"outside_tf_range": 3, "tf_gap": 0}
    assert scene.extra_meta["report"]["images_without_pose"] == 3


@pytest.mark.parametrize("chunk_windows", [None, 1])
def test_fixed_transforms_sent_once_on_tf_hold(tmp_path, chunk_windows):
    """Foxglove has no /tf_static convention: the mounts are sent once, on /tf, at the start."""
    path = write_sdk_mcap(tmp_path / "once.mcap", frames=12, static_topic="/tf")
    rb.assert_chunks_follow_the_camera_path(source(path, chunk_windows=chunk_windows), 12, chunk_windows)


def test_time_chunks_of_an_sdk_recording(tmp_path):
    path = write_sdk_mcap(tmp_path / "sdk.mcap", frames=12)
    src = source(path, chunk_windows=1)
    refs = src.list_scenes()
    assert [r.scene_id for r in refs] == ["sdk-00000", "sdk-00001", "sdk-00002"]
    got = [src.read_scene(r).frame_ids for r in refs]
    np.testing.assert_array_equal(np.concatenate(got), rb.T0 + np.arange(12) * rb.PERIOD)


def test_ros2_bag_as_mcap_points_to_the_rosbag_reader(tmp_path):
    bag = rb.write_bag(tmp_path / "ros2", rb.BagSpec(frames=3), "mcap")
    src = reader("mcap", rb.bare_mcap(bag), window_length=4, min_window_frames=2, chunk_windows=None,
                 topics={"image": "/camera/color/image_raw", "calibration": "/camera/color/camera_info"})
    (ref,) = src.list_scenes()
    with pytest.raises(Exception, match="is a ROS 2 \\(cdr\\) message .*read it with dataset=rosbag"):
        src.read_scene(ref)
