"""Robot recordings (ROS bags, Foxglove MCAP) -> TrackScene: the part every recording reader shares.

A recording reader (`rosbag.py`, `mcap.py`) decodes its own messages into a `RecordingData`: the
colour images and depth images (stamp, frame id, a lazy decoder), the camera calibration, and every
transform it found in a `TfTree`. `recording_scene` then does the rest the same way for all of them:

- the camera's pose in the world frame is the chain world -> ... -> camera frame through the tree
  (each child frame has one parent, as in ROS TF; transforms are the pose of the child in the parent);
  a dynamic edge is interpolated at the image stamp (lerp / slerp) between the two samples that bracket
  it, when the nearer of them lies within `sync_tolerance_ms` (so a gap of more than twice the
  tolerance drops the frames in its middle); static edges hold at all times, and so does an edge sent
  only once in the whole recording (a fixed mount; readers find those before cutting time chunks); a
  frame whose pose would need extrapolation (outside an edge's time range) or lies in such a gap is
  dropped and counted;
- the world frame is `world_frame` or, unset, the root of the camera's tree;
- `camera_axes`: the image frame is an optical frame (x right, y down, z forward, REP 105: what
  sensor_msgs and Foxglove specify) or, `body`, a ROS body frame (x forward, y left, z up, REP 103),
  converted here, once, to the OpenCV camera of the samples;
- depth on its own topic is matched to each colour image by nearest stamp within the tolerance;
- calibration K / D / R / P: used as recorded, or with `undistort` the images (and depth, nearest)
  are undistorted with OpenCV (`plumb_bob`, `rational_polynomial`, `equidistant`) onto P's intrinsics.

Long recordings are cut by time into chunks of `chunk_windows` windows (`plan_chunks`); each chunk
is one scene of the job, so chunks convert in parallel Ray tasks and a rerun resumes per chunk, and
a reader only holds one chunk's messages in memory.

The parts with a job of their own: tf_tree.py (the transform tree), calibration.py (calibration and
undistortion), time_chunks.py (the chunks and their margins).
"""
from __future__ import annotations

from dataclasses import dataclass, field, fields
from typing import Callable

import numpy as np

from common import geometry as geo
from common.cli import ConfigError, typed

from ..windows import TrackScene
from .base import SceneError, SceneFiltered
from .calibration import Calibration, undistorter
from .tf_tree import TfTree

# The pose of a REP 105 optical frame in its REP 103 body frame: optical x = -body y, optical
# y = -body z, optical z = body x (the usual camera_link -> camera_optical_frame static transform).
BODY_FROM_OPTICAL = geo.se3(np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]]), np.zeros(3))


@dataclass
class RecordingOptions:
    """Settings shared by the recording readers (`dataset.*`; values: conf/dataset/mcap.yaml and
    rosbag.yaml, their one place)."""

    world_frame: str | None  # None: the root of the camera's transform tree
    camera_frame: str | None  # None: the images' frame id (then the calibration's)
    camera_axes: str  # optical (REP 105, sensor_msgs / Foxglove) | body (REP 103)
    sync_tolerance_ms: float
    depth_scale: float  # 16-bit depth units -> metres
    undistort: bool
    chunk_windows: int | None  # windows per chunk (one job scene); None: a recording is one scene
    default_split: str

    @classmethod
    def config_keys(cls) -> set[str]:
        """The dataset keys `from_config` reads."""
        return {f.name for f in fields(cls)}

    @classmethod
    def from_config(cls, ds: dict, where: str = "dataset") -> "RecordingOptions":
        return typed(cls, {k: ds[k] for k in cls.config_keys() if k in ds}, where)

    def __post_init__(self):
        if self.camera_axes not in ("optical", "body"):
            raise ConfigError(f"camera_axes must be optical or body, got {self.camera_axes!r}")

    @property
    def tol_ns(self) -> int:
        return int(round(self.sync_tolerance_ms * 1e6))


def topic_settings(ds: dict, roles: list[str], where: str) -> dict:
    """`dataset.topics.<role>` as `<role>_topic` values: every role given (null: none / discovered),
    no other; else a ConfigError naming the keys and `where` (the YAML file)."""
    topics = dict(ds.get("topics") or {})
    unknown, missing = sorted(set(topics) - set(roles)), [r for r in roles if r not in topics]
    if unknown or missing:
        raise ConfigError(f"{where}: dataset.topics needs exactly {', '.join(roles)}; "
                          f"unknown {unknown or 'none'}, missing {missing or 'none'}")
    return {f"{role}_topic": topics[role] for role in roles}


# --------------------------------------------------------------------------- decoding helpers

RAW_ENCODINGS = {"rgb8": (np.uint8, 3), "bgr8": (np.uint8, 3), "rgba8": (np.uint8, 4), "bgra8": (np.uint8, 4),
                 "mono8": (np.uint8, 1), "8UC1": (np.uint8, 1), "mono16": (np.uint16, 1), "16UC1": (np.uint16, 1),
                 "32FC1": (np.float32, 1)}


def decode_raw_image(width: int, height: int, encoding: str, step: int, data: bytes, what: str,
                     big_endian: bool = False) -> np.ndarray:
    """A raw image buffer (sensor_msgs/Image, foxglove.RawImage) as RGB(A) / mono / depth array."""
    if encoding not in RAW_ENCODINGS:
        raise SceneError(f"{what}: image encoding {encoding!r} is not supported (known: {sorted(RAW_ENCODINGS)})")
    dtype, ch = RAW_ENCODINGS[encoding]
    dt = np.dtype(dtype).newbyteorder(">" if big_endian else "<")
    w, h = int(width), int(height)
    row = w * ch * dt.itemsize
    step = int(step) or row
    data = bytes(data)
    if w <= 0 or h <= 0 or step < row or len(data) < step * (h - 1) + row:
        raise SceneError(f"{what}: {w}x{h} {encoding} image with step {step} needs more than its {len(data)} bytes")
    rows = np.frombuffer(data[: step * h].ljust(step * h, b"\0"), np.uint8).reshape(h, step)[:, :row]
    image = np.ascontiguousarray(rows).view(dt).reshape(h, w, ch).astype(dt.newbyteorder("="))
    if encoding.startswith("bgr"):
        image = image[..., [2, 1, 0] + ([3] if ch == 4 else [])]
    return image[..., 0] if ch == 1 else image


@dataclass
class Frame:
    """One image message: its stamp (ns), frame id, and how to decode it (bytes held until then)."""

    stamp: int
    frame_id: str
    decode: Callable[[], np.ndarray]


@dataclass
class RecordingData:
    """What a recording reader found in (one time range of) a recording."""

    name: str
    images: list[Frame]
    calibration: Calibration | None
    tf: TfTree
    depth: list[Frame] | None = None  # None: no depth topic
    topics: dict = field(default_factory=dict)  # role -> topic, for meta
    calibration_topic: str = ""


# --------------------------------------------------------------------------- recording -> scene


def _nearest(stamps: np.ndarray, t: np.ndarray, tol_ns: int) -> np.ndarray:
    """Index of the nearest stamp within tol for each t, -1 where none."""
    if stamps.size == 0:
        return np.full(t.size, -1)
    b = np.clip(np.searchsorted(stamps, t), 0, stamps.size - 1)
    a = np.clip(b - 1, 0, stamps.size - 1)
    best = np.where(np.abs(stamps[a] - t) <= np.abs(stamps[b] - t), a, b)
    return np.where(np.abs(stamps[best] - t) <= tol_ns, best, -1)


def check_monotonic(stamps: list[int], what: str) -> None:
    s = np.asarray(stamps, np.int64)
    back = np.flatnonzero(s[1:] < s[:-1])
    if back.size:
        i = int(back[0]) + 1
        raise SceneError(f"{what} timestamps go backwards: message {i} at {s[i]} ns after {s[i - 1]} ns "
                         f"({back.size} times)")


def recording_scene(data: RecordingData, dataset: str, scene_id: str, split: str, opts: RecordingOptions,
                    extra: dict | None = None, chunked: bool = False) -> TrackScene:
    images = data.images
    if not images:
        raise SceneError(f"no messages on the image topic {data.topics.get('image')}")
    check_monotonic([f.stamp for f in images], f"image ({data.topics.get('image')})")
    cal = data.calibration
    if cal is None:
        raise SceneError(f"no camera calibration on {data.calibration_topic or 'any topic'}: intrinsics are required")
    camera_frame = opts.camera_frame or images[0].frame_id or cal.frame_id
    if not camera_frame:
        raise SceneError("the images have no frame id; set dataset.camera_frame")
    if len(data.tf) == 0:
        raise SceneError(f"no camera poses: no transforms or pose messages ({data.topics.get('pose')})")
    if camera_frame not in data.tf.frames():
        raise SceneError(f"no transform path to the camera frame {camera_frame!r}: it is not in the transform tree "
                         f"({data.tf.describe()}); set dataset.camera_frame or add the transforms")
    world = opts.world_frame or data.tf.root(camera_frame)
    stamps = np.asarray([f.stamp for f in images], np.int64)
    poses, ok, drops = data.tf.lookup(world, camera_frame, stamps, opts.tol_ns)
    if opts.camera_axes == "body":
        poses = poses @ BODY_FROM_OPTICAL
    keep = np.flatnonzero(ok)
    if keep.size == 0:
        # A time chunk of a longer recording: its neighbours carry on, this one is reported filtered.
        raise (SceneFiltered if chunked else SceneError)(
            f"none of {len(images)} images has a pose {world} -> {camera_frame} within {opts.sync_tolerance_ms} ms "
            f"without extrapolation ({drops['outside_tf_range']} outside the transforms' time range, "
            f"{drops['tf_gap']} in a gap)")
    frames = [images[i] for i in keep]

    first = frames[0].decode()
    hw = first.shape[:2]
    if cal.width and cal.height and (cal.height, cal.width) != hw:
        raise SceneError(f"calibration is for {cal.width}x{cal.height}, images are {hw[1]}x{hw[0]}")
    und = undistorter(cal, hw, opts.undistort)
    k = und.k if und is not None else cal.k
    c2w = poses[keep] @ und.camera_from_rectified if und is not None else poses[keep]

    depth_index = None
    if data.depth is not None:
        check_monotonic([f.stamp for f in data.depth], f"depth ({data.topics.get('depth')})")
        other = {f.frame_id for f in data.depth if f.frame_id and f.frame_id != camera_frame}
        if other and not opts.camera_frame:  # depth of another camera would need its own K and pose
            raise SceneError(f"depth on {data.topics.get('depth')} is in frame {sorted(other)[0]!r}, the images in "
                             f"{camera_frame!r}: use the depth registered to the colour camera "
                             "(e.g. aligned_depth_to_color) or dataset.topics.depth=none")
        depth_index = _nearest(np.asarray([f.stamp for f in data.depth], np.int64), stamps[keep], opts.tol_ns)

    def load_rgb(idx):
        out = []
        for i in idx:
            image = frames[i].decode()
            if image.ndim == 2:
                image = np.repeat(image[..., None], 3, -1)
            if image.shape[:2] != hw or image.dtype != np.uint8:
                raise SceneError(f"image {i}: {image.shape} {image.dtype}, image 0 is {hw} uint8")
            image = np.ascontiguousarray(image[..., :3])
            out.append(und.rgb(image) if und is not None else image)
        return np.stack(out)

    def load_depth(idx):
        out = np.zeros((len(idx),) + hw, np.float32)
        for n, i in enumerate(idx):
            d = int(depth_index[i])
            if d < 0:
                continue
            raw = data.depth[d].decode()
            if raw.shape != hw:
                raise SceneError(f"depth {d} is {raw.shape}, images are {hw}")
            if raw.dtype == np.uint16:
                z = raw.astype(np.float32) * np.float32(opts.depth_scale)
            elif raw.dtype == np.float32:
                z = raw
            else:
                raise SceneError(f"depth {d} is {raw.dtype}; 16-bit units or 32-bit float metres expected")
            z = np.where(np.isfinite(z) & (z > 0), z, 0.0).astype(np.float32)
            out[n] = und.depth(z) if und is not None else z
        return out

    n = len(frames)
    source = {"recording": data.name, "topics": data.topics, "camera_frame": camera_frame, "world_frame": world,
              "camera_axes": opts.camera_axes, "calibration": cal.meta(), "undistorted": und is not None,
              "images": len(images), "images_without_pose": len(images) - n, "dropped": drops,
              "images_without_depth": int((depth_index < 0).sum()) if depth_index is not None else None,
              **(extra or {})}
    return TrackScene(dataset=dataset, scene_id=scene_id, split=split, num_frames=n, source_hw=hw,
                      intrinsics=np.repeat(k[None], n, 0), cam2world=c2w, load_rgb=load_rgb,
                      load_depth=load_depth if data.depth is not None else None, load_tracks=None,
                      frame_ids=[int(f.stamp) for f in frames],
                      extra_meta={"source": source, "report": {
                          k: source[k] for k in ("images", "images_without_pose", "dropped", "images_without_depth")}})


