"""The cameras of one Waymo segment, from the release's own data (v1 or v2), each as a `windows.TrackScene`.

The layout readers (waymo_v1.py, waymo_v2.py) read a segment once for all the wanted cameras
(`SegmentCameras`): they hand each frame's camera images and vehicle pose to each camera's
`CameraSceneBuilder`, then each laser scan to `SegmentCameras.add_scan`, which turns its range
images into world points once and projects them into every camera that kept the frame right away
(waymo_lidar.py). A builder keeps only the sparse depth and the JPEG bytes per frame, so memory holds
one scan's points at a time plus the cameras' frames. A frame whose data is broken or missing is dropped with its
reason counted (the scene's `report` in report.json); the rest of the scene is written.

Conventions converted here, once: the camera pose at the time its principal point was exposed
(waymo_lidar.CameraMotion; for a global-shutter camera, the image's pose) becomes an OpenCV
cam2world (`waymo_lidar.opencv_cam2world`), the intrinsics OpenCV pixel centres
(`waymo_lidar.opencv_intrinsics`). The distortion (k1 k2 p1 p2 k3) stays in the images and the
LiDAR depth (both are the camera's real, distorted pixels); it is carried in the meta.
"""
from __future__ import annotations

import io
from collections import Counter

import numpy as np
from PIL import Image, UnidentifiedImageError

from common.image_files import ImageReadError, decode_image

from ..windows import TrackScene
from . import waymo_lidar as wl
from .base import SceneError, SceneRef

MAX_ERRORS = 5  # per-frame error messages kept in the report (all are counted)


class CameraSceneBuilder:
    def __init__(self, segment: wl.Segment, camera: int):
        if camera not in segment.cameras:
            raise SceneError(f"segment {segment.name} has no calibration for camera {camera} "
                             f"(has {sorted(segment.cameras)})")
        self.segment, self.camera, self.calib = segment, camera, segment.cameras[camera]
        self.shots: dict[int, tuple[np.ndarray, wl.CameraShot, wl.CameraMotion]] = {}
        self.depth: dict[int, wl.FrameDepth] = {}
        self.scans: Counter = Counter()
        self.dropped: Counter = Counter()
        self.errors: list[str] = []
        self.frames_seen: set[int] = set()
        self.unlocated = 0  # records too broken to give their timestamp
        self.projection: dict | None = None  # the release-projection check's result
        self.projection_frame: int | None = None
        self.distances: list[np.ndarray] = []

    def drop(self, ts: int | None, reason: str, message: str | None = None) -> None:
        """A frame (ts, or None when not even its timestamp could be read) that will not be written."""
        if ts is None:
            self.unlocated += 1
        else:
            self.frames_seen.add(ts)
            self.shots.pop(ts, None)
            self.depth.pop(ts, None)
        self.dropped[reason] += 1
        if message and len(self.errors) < MAX_ERRORS:
            self.errors.append(message if ts is None else f"frame {ts}: {message}")

    def add_frame(self, ts: int, frame_pose: np.ndarray | None, shot: wl.CameraShot | None) -> bool:
        self.frames_seen.add(ts)
        if shot is None:
            self.drop(ts, "missing_image", f"no image of camera {self.camera}")
            return False
        if frame_pose is None:
            self.drop(ts, "missing_vehicle_pose", "no vehicle pose")
            return False
        try:
            with Image.open(io.BytesIO(shot.jpeg)) as im:
                size = im.size
        except (UnidentifiedImageError, OSError) as exc:
            self.drop(ts, "bad_image", f"camera {self.camera} image is not a readable JPEG ({exc})")
            return False
        if size != (self.calib.width, self.calib.height):
            self.drop(ts, "bad_image", f"camera {self.camera} image is {size[0]}x{size[1]}, its calibration says "
                                       f"{self.calib.width}x{self.calib.height}")
            return False
        try:
            motion = wl.CameraMotion.of(self.calib, shot)
        except wl.WaymoError as exc:
            self.drop(ts, "bad_calibration", str(exc))
            return False
        self.shots[ts] = (frame_pose, shot, motion)
        self.depth[ts] = wl.FrameDepth()
        return True

    def add_points(self, ts: int, points: np.ndarray) -> None:
        """One laser scan of a kept frame, as world points (`SegmentCameras.add_scan`)."""
        found = wl.camera_depth(points, self.calib, self.shots[ts][2])
        self.depth[ts].add(found.pixels, found.depth)
        self.scans[ts] += 1

    def wants_projection_check(self, ts: int) -> bool:
        """The release's own LiDAR-to-camera projection (first returns) is compared with ours on one
        frame: the first kept one (decoding it costs about as much as the frame itself)."""
        if self.projection is not None or ts not in self.shots:
            return False
        if self.projection_frame is None:
            self.projection_frame = ts
        return ts == self.projection_frame

    def check_projection(self, ts: int, scan: wl.LaserScan, projections: list) -> None:
        if ts not in self.shots:
            return  # the frame was dropped by an earlier scan of it: no check (the note says so)
        frame_pose, _, motion = self.shots[ts]
        try:
            dist = wl.release_projection_distance(scan, self.segment.lasers[scan.name], frame_pose, projections,
                                                  self.calib, motion)
        except (wl.WaymoError, KeyError) as exc:
            self.projection = {"error": str(exc)}
            return
        self.distances.append(dist)

    def finish_projection_check(self) -> None:
        if self.projection is None and self.distances:
            dist = np.concatenate(self.distances)
            self.projection = ({"points": 0} if not dist.size else
                               {"frame": self.projection_frame, "points": int(dist.size),
                                "median_px": float(np.median(dist)), "p90_px": float(np.quantile(dist, 0.9))})

    def scene(self, dataset: str, ref: SceneRef, layout: str) -> TrackScene:
        self.finish_projection_check()
        check = self.projection or {"points": 0, "note": "no camera projection in the release files"}
        if check.get("median_px", 0.0) > wl.MAX_RELEASE_PROJECTION_PX:
            raise SceneError(f"camera {self.camera}: the LiDAR points projected here land a median "
                             f"{check['median_px']:.2f} px from the release's own camera projection (frame "
                             f"{check['frame']}, {check['points']} points; limit {wl.MAX_RELEASE_PROJECTION_PX} px): "
                             "calibration or camera-model conventions?")
        for ts in [t for t in self.shots if not self.scans[t]]:
            self.drop(ts, "without_lidar", "no laser scan")
        stamps = sorted(self.shots)
        report = {"frames": len(self.frames_seen) + self.unlocated, "kept": len(stamps),
                  "dropped": dict(sorted(self.dropped.items())), "errors": self.errors, "release_projection": check}
        if len(stamps) < 2:
            raise SceneError(f"camera {self.camera}: {len(stamps)} usable frame(s) ({report})")
        hw = (self.calib.height, self.calib.width)
        k = wl.opencv_intrinsics(self.calib)
        poses = np.stack([wl.opencv_cam2world(self.shots[t][2].cam2world(self.shots[t][2].centre_time())) for t in stamps])
        shots = [self.shots[t][1] for t in stamps]
        depth = [self.depth[t] for t in stamps]

        def load_rgb(idx):
            try:
                return np.stack([decode_image(shots[i].jpeg, f"frame {stamps[i]} camera {self.camera}") for i in idx])
            except (ImageReadError, ValueError) as exc:
                raise SceneError(f"rgb: {exc}") from exc

        def load_depth(idx):
            return np.stack([depth[i].dense(hw) for i in idx])

        return TrackScene(dataset=dataset, scene_id=ref.scene_id, split=ref.split, num_frames=len(stamps),
                          source_hw=hw, intrinsics=np.repeat(k[None], len(stamps), 0), cam2world=poses,
                          load_rgb=load_rgb, load_depth=load_depth, frame_ids=stamps,
                          extra_meta={"depth_kind": "sparse", "report": report, "source": {
                              "layout": layout, "segment": self.segment.name, "camera": self.camera,
                              "distortion_k1_k2_p1_p2_k3": [float(x) for x in self.calib.intrinsic[4:9]],
                              "rolling_shutter_direction": int(self.calib.rolling_shutter_direction),
                              "depth": "nearest LiDAR return per pixel (both returns, all lasers)"}})


class SegmentCameras:
    """The wanted cameras of one segment, fed by one pass over its frames. A camera the segment has
    no calibration for fails alone (`failed`: its reason); the others are built side by side."""

    def __init__(self, segment: wl.Segment, cameras: list[int]):
        self.segment = segment
        self.builders: dict[int, CameraSceneBuilder] = {}
        self.failed: dict[int, SceneError] = {}
        for cam in cameras:
            try:
                self.builders[cam] = CameraSceneBuilder(segment, cam)
            except SceneError as exc:
                self.failed[cam] = exc

    def drop(self, ts: int | None, reason: str, message: str | None = None) -> None:
        """A frame (or an unlocatable record) lost to every camera."""
        for builder in self.builders.values():
            builder.drop(ts, reason, message)

    def keeping(self, ts: int) -> list[CameraSceneBuilder]:
        return [b for b in self.builders.values() if ts in b.shots]

    def add_scan(self, ts: int, scan: wl.LaserScan) -> None:
        """The scan's range images become world points once (most of a frame's cost), then depth in
        every camera that kept the frame; a broken scan drops the frame in each of them."""
        builders = self.keeping(ts)
        if not builders:
            return  # the frame was dropped (or has no image of a wanted camera): already counted
        if scan.name not in self.segment.lasers:
            for b in builders:
                b.drop(ts, "bad_lidar", f"laser {scan.name} has no calibration")
            return
        frame_pose = builders[0].shots[ts][0]  # the frame's vehicle pose: the same in every camera
        try:
            points = wl.range_image_points(scan, self.segment.lasers[scan.name], frame_pose)
        except wl.WaymoError as exc:
            for b in builders:
                b.drop(ts, "bad_lidar", str(exc))
            return
        for b in builders:
            b.add_points(ts, points)

    def take(self, camera: int) -> CameraSceneBuilder:
        """A camera's builder, handed over once (its frames are then the caller's to free)."""
        if camera in self.failed:
            raise self.failed.pop(camera)
        return self.builders.pop(camera)
