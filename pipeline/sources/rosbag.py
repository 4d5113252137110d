"""ROS 2 bags (MCAP or SQLite `.db3` storage) and ROS 1 `.bag` files, read with `rosbags` (no ROS install).

A recording is a ROS 2 bag folder (with `metadata.yaml`), a bare `.mcap` / `.db3` file, or a ROS 1
`.bag`; `dataset.root` is one recording or a folder of them (`[<split>/]<recording>`). Messages:
- colour: `sensor_msgs/Image` (rgb8, bgr8, rgba8, bgra8, mono8) or `sensor_msgs/CompressedImage`
  (jpeg, png);
- depth (optional, its own topic, matched by stamp): `Image` 16UC1 / mono16 (times `depth_scale`,
  default millimetres) or 32FC1 (metres), or `CompressedImage` `compressedDepth` (PNG);
- `sensor_msgs/CameraInfo`: K, distortion model and D, R, P (undistorted with `undistort=true`);
- poses: the transform tree of `tf2_msgs/TFMessage` on /tf and /tf_static, and/or a pose topic
  (`geometry_msgs/PoseStamped`, `PoseWithCovarianceStamped`, `nav_msgs/Odometry`): each message is
  the pose of `pose_frame` (default: Odometry's child frame, else the camera frame) in its header frame,
  an edge of the same tree (see recording.py for the chain, interpolation and drops).
Stamps are the header stamps. With no topics configured the reader picks them from the bag when
unambiguous, else the recording fails with the list of candidates and the override to pass.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Iterator

import numpy as np

from common.cli import ConfigError
from common.image_files import decode_image

from ..shards import Sample
from ..windows import WindowOptions, iter_window_samples
from .base import SceneError, SceneRef, sanitise_key
from .calibration import Calibration
from .recording import Frame, RecordingData, RecordingOptions, decode_raw_image, recording_scene, topic_settings
from .tf_tree import TfTree, pose_matrix
from .time_chunks import DEPTH_MARGIN_NS, TF_MARGIN_NS, chunk_refs, in_chunk, parse_location, plan_chunks

IMAGE, COMPRESSED, INFO = "sensor_msgs/msg/Image", "sensor_msgs/msg/CompressedImage", "sensor_msgs/msg/CameraInfo"
TF = "tf2_msgs/msg/TFMessage"
POSE_TYPES = ("geometry_msgs/msg/PoseStamped", "geometry_msgs/msg/PoseWithCovarianceStamped", "nav_msgs/msg/Odometry")
DEPTH_ENCODINGS = ("16UC1", "mono16", "32FC1")
BAG_SUFFIXES = (".bag", ".mcap", ".db3")


@dataclass
class RosbagOptions:
    """`dataset.topics.<name>`, `tf_topics`, `pose_frame` (values: conf/dataset/rosbag.yaml, their one place)."""

    image_topic: str | None  # None: discovered
    camera_info_topic: str | None
    depth_topic: str | None  # None: discovered (the one depth topic, if any); "none": no depth
    pose_topic: str | None  # None: the TF tree (tf_topics), else the one pose topic
    tf_topics: tuple
    pose_frame: str | None

    TOPICS = ("image", "camera_info", "depth", "pose")

    @classmethod
    def config_keys(cls) -> set[str]:
        """The dataset keys `from_config` reads."""
        return {"topics", "tf_topics", "pose_frame"}

    @classmethod
    def from_config(cls, ds: dict, where: str = "dataset") -> "RosbagOptions":
        values = topic_settings(ds, list(cls.TOPICS), where)
        for key in ("tf_topics", "pose_frame"):
            if key not in ds:
                raise ConfigError(f"{where}: missing key dataset.{key} (set it in the YAML under conf/)")
        if not isinstance(ds["tf_topics"], (list, tuple)):
            raise ConfigError(f"{where}: dataset.tf_topics must be a list of topics ([] for none), got {ds['tf_topics']!r}")
        return cls(**values, tf_topics=tuple(ds["tf_topics"]), pose_frame=ds["pose_frame"] or None)


def _stamp(header) -> int:
    return int(header.stamp.sec) * 1_000_000_000 + int(header.stamp.nanosec)


def _field(msg, *names):
    for n in names:  # ROS 2 spells CameraInfo's matrices k, d, r, p; ROS 1 K, D, R, P
        if hasattr(msg, n):
            return getattr(msg, n)
    return None


def _xyz(v) -> list[float]:
    return [float(v.x), float(v.y), float(v.z)]


def _quat(q) -> list[float]:
    return [float(q.x), float(q.y), float(q.z), float(q.w)]


def decode_ros_image(msg, msgtype: str, what: str) -> np.ndarray:
    if msgtype == IMAGE:
        return decode_raw_image(msg.width, msg.height, msg.encoding, msg.step, msg.data.tobytes(), what,
                                big_endian=bool(msg.is_bigendian))
    fmt = str(msg.format)
    data = msg.data.tobytes()
    if "compresseddepth" in fmt.lower():
        return _decode_compressed_depth(fmt, data, what)
    kind = fmt.split(";")[-1].strip().split(" ")[0].lower() if fmt else ""
    if kind and kind not in ("jpeg", "jpg", "png"):
        raise SceneError(f"{what}: CompressedImage format {fmt!r} is not supported (jpeg, png, compressedDepth)")
    return decode_image(data, what)


def _decode_compressed_depth(fmt: str, data: bytes, what: str) -> np.ndarray:
    """image_transport's compressedDepth: a 12-byte header (format, depth quantisation a, b), then a PNG.

    16UC1 is the PNG as it is; 32FC1 is stored as quantised inverse depth, z = a / (v - b)."""
    encoding = fmt.split(";")[0].strip()
    if "png" not in fmt.lower():
        raise SceneError(f"{what}: compressedDepth format {fmt!r} is not supported (png only)")
    png = data[12:] if data[12:20] == b"\x89PNG\r\n\x1a\n" else data
    raw = decode_image(png, what)
    if raw.dtype != np.uint16 or raw.ndim != 2:
        raise SceneError(f"{what}: compressedDepth PNG is {raw.dtype} {raw.shape}, 16-bit mono expected")
    if encoding == "32FC1":
        a, b = np.frombuffer(data[4:12], "<f4")
        with np.errstate(divide="ignore"):
            z = np.where(raw > 0, a / (raw.astype(np.float32) - b), 0.0)
        return z.astype(np.float32)
    return raw


# --------------------------------------------------------------------------- opening a bag


def _open(path: Path):
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    store = Stores.ROS1_NOETIC if path.suffix == ".bag" else Stores.ROS2_HUMBLE
    return AnyReader([path], default_typestore=get_typestore(store))


def _unreadable(path: Path, exc: Exception) -> SceneError:
    return SceneError(f"{path.name}: unreadable bag ({type(exc).__name__}: {exc})")


def _first(reader, conns, start=None, stop=None):
    """(connection, message, bag time) of the first message, or None (rosbags reads lazily: cheap)."""
    for conn, t, raw in reader.messages(connections=conns, start=start, stop=stop):
        return conn, reader.deserialize(raw, conn.msgtype), t
    return None


@dataclass
class Topics:
    image: str
    image_type: str
    camera_info: str | None
    depth: str | None
    depth_type: str | None
    pose: str | None
    tf: list
    listing: str
    counts: dict
    image_start: int | None = None  # bag time of the first image


def discover(reader, o: RosbagOptions) -> Topics:
    """The topics to read: configured ones, else the unambiguous candidates; SceneError lists them."""
    info = reader.topics
    kinds = {t: i.msgtype for t, i in info.items()}
    counts = {t: int(i.msgcount) for t, i in info.items()}
    images, depths, starts = [], [], {}
    for topic, typ in sorted(kinds.items()):
        if typ not in (IMAGE, COMPRESSED):
            continue
        first = _first(reader, info[topic].connections) if counts[topic] else None
        tag = "" if first is None else (first[1].encoding if typ == IMAGE else first[1].format)
        is_depth = (tag in DEPTH_ENCODINGS) if typ == IMAGE else ("compresseddepth" in tag.lower())
        starts[topic] = None if first is None else first[2]
        (depths if is_depth else images).append((topic, tag))
    infos = [t for t, k in sorted(kinds.items()) if k == INFO]
    poses = [t for t, k in sorted(kinds.items()) if k in POSE_TYPES]
    tfs = [t for t in o.tf_topics if kinds.get(t) == TF]

    def line(name, items):
        if not items:
            return f"{name}: none"
        return f"{name}: " + ", ".join(f"{t} ({kinds[t].split('/')[-1]}{' ' + tag if tag else ''}, {counts[t]} msgs)"
                                       for t, tag in items)

    listing = "; ".join([line("image", images), line("camera_info", [(t, "") for t in infos]),
                         line("depth", depths), line("pose", [(t, "") for t in tfs + poses])])

    def pick(role, configured, candidates, required=True):
        if configured:
            if configured not in kinds:
                raise SceneError(f"dataset.topics.{role}={configured} is not in the bag; {listing}")
            return configured
        if len(candidates) == 1:
            return candidates[0]
        if not candidates and not required:
            return None
        what = "no" if not candidates else "ambiguous"
        raise SceneError(f"{what} {role} topics; {listing}; pass dataset.topics.{role}=<topic>")

    image = pick("image", o.image_topic, [t for t, _ in images])
    if o.camera_info_topic:
        camera_info = pick("camera_info", o.camera_info_topic, infos)
    else:  # the camera info beside the image topic (…/color/image_raw[/compressed] -> …/color/camera_info)
        near = [t for t in infos if image.startswith(t.rsplit("/", 1)[0] + "/")]
        deepest = max((t.count("/") for t in near), default=0)
        near = [t for t in near if t.count("/") == deepest]
        camera_info = pick("camera_info", None, near or infos, required=False)
    if o.depth_topic == "none":
        depth = None
    else:
        depth = pick("depth", o.depth_topic, [t for t, _ in depths], required=False)
    pose = pick("pose", o.pose_topic, poses) if (o.pose_topic or not tfs) else None
    return Topics(image, kinds[image], camera_info, depth, kinds.get(depth) if depth else None, pose, tfs, listing,
                  {t: counts[t] for t in [image, camera_info, depth, pose, *tfs] if t}, starts.get(image))


# --------------------------------------------------------------------------- the source


class RosbagSource:
    """`dataset=rosbag`."""

    name = "rosbag"

    def __init__(self, root: str | Path, options: WindowOptions, recording: RecordingOptions,
                 rosbag_options: RosbagOptions, *, splits: list[str] | None):
        self.root = Path(root)
        self.options = options
        self.rec = recording
        self.ros = rosbag_options
        self.splits = splits

    @staticmethod
    def _is_bag(path: Path) -> bool:
        return (path.is_dir() and (path / "metadata.yaml").exists()) or (path.is_file() and path.suffix in BAG_SUFFIXES)

    def recordings(self) -> list[tuple[str, Path]]:
        if self._is_bag(self.root):
            return [(self.rec.default_split, self.root)]
        if not self.root.is_dir():
            raise FileNotFoundError(f"dataset root {self.root} is neither a bag nor a folder of bags")
        out = []
        for entry in sorted(self.root.iterdir()):
            if self._is_bag(entry):
                out.append((self.rec.default_split, entry))
            elif entry.is_dir():
                out.extend((entry.name, sub) for sub in sorted(entry.iterdir()) if self._is_bag(sub))
        return [(s, p) for s, p in out if not self.splits or s in self.splits]

    def list_scenes(self) -> list[SceneRef]:
        refs = []
        for split, path in self.recordings():
            key = sanitise_key(path.stem if path.is_file() else path.name)
            try:
                with _open(path) as reader:
                    topics = discover(reader, self.ros)
                    start = topics.image_start if topics.image_start is not None else reader.start_time
                    chunks = plan_chunks(start, reader.end_time, topics.counts[topics.image], self.options,
                                         self.rec.chunk_windows)
                    held = _held_transforms(reader, topics) if len(chunks) > 1 else None
            except Exception:  # noqa: BLE001 - convert() reads it again and reports why, per recording
                refs.append(SceneRef(key, split, str(path)))
                continue
            refs.extend(chunk_refs(key, split, str(path), chunks, {"held_transforms": held} if held else None))
        return refs

    def read(self, path: Path, chunk: tuple[int, int] | None, held: list | None = None) -> RecordingData:
        o, ro = self.rec, self.ros
        try:
            with _open(path) as reader:
                topics = discover(reader, ro)
                conns = {t: i.connections for t, i in reader.topics.items()}
                tree = TfTree(held)  # /tf edges sent once in the bag (found by list_scenes)
                deser = reader.deserialize
                pose_msgs = []

                def add_tf(msg, static):
                    for parent, child, t, matrix in _transforms(msg):
                        tree.add(parent, child, t, matrix, static)

                static_topics = [t for t in topics.tf if t.endswith("_static")]
                static_conns = [c for t in static_topics for c in conns[t]]
                # (no connections would mean every message to rosbags)
                for conn, _, raw in reader.messages(connections=static_conns) if static_conns else ():
                    add_tf(deser(raw, conn.msgtype), True)
                lo, hi = (None, None) if chunk is None else chunk
                calibration = None
                if topics.camera_info:
                    info = conns[topics.camera_info]
                    first = _first(reader, info, lo, hi) or _first(reader, info)  # the chunk's, else the bag's first
                    if first is not None:
                        m = first[1]
                        calibration = Calibration.from_fields(
                            _field(m, "k", "K"), _field(m, "d", "D"), _field(m, "r", "R"), _field(m, "p", "P"),
                            m.distortion_model, m.width, m.height, m.header.frame_id,
                            f"CameraInfo on {topics.camera_info}")
                dynamic = [t for t in topics.tf if t not in static_topics] + ([topics.pose] if topics.pose else [])
                wanted = [topics.image] + ([topics.depth] if topics.depth else []) + dynamic
                margin_lo = None if lo is None else lo - TF_MARGIN_NS
                margin_hi = None if hi is None else hi + TF_MARGIN_NS
                images, depth = [], [] if topics.depth else None
                for conn, t, raw in reader.messages(connections=[c for w in wanted for c in conns[w]],
                                                    start=margin_lo, stop=margin_hi):
                    topic = conn.topic
                    if topic == topics.image:
                        if in_chunk(t, chunk):
                            msg = deser(raw, conn.msgtype)
                            images.append(Frame(_stamp(msg.header), msg.header.frame_id,
                                                _decoder(msg, conn.msgtype, f"{topic} image {len(images)}")))
                    elif topic == topics.depth:
                        if not in_chunk(t, chunk, DEPTH_MARGIN_NS + o.tol_ns):
                            continue
                        msg = deser(raw, conn.msgtype)
                        depth.append(Frame(_stamp(msg.header), msg.header.frame_id,
                                           _decoder(msg, conn.msgtype, f"{topic} depth {len(depth)}")))
                    elif conn.msgtype == TF:
                        add_tf(deser(raw, conn.msgtype), False)
                    else:
                        pose_msgs.append((conn.msgtype, deser(raw, conn.msgtype)))
        except SceneError:
            raise
        except Exception as exc:  # rosbags' reader / deserialiser errors, sqlite, struct errors of a cut file
            raise _unreadable(path, exc) from exc
        image_frame = images[0].frame_id if images else ""
        camera = o.camera_frame or image_frame or (calibration.frame_id if calibration else "")
        for msgtype, msg in pose_msgs:
            pose = msg.pose.pose if msgtype != POSE_TYPES[0] else msg.pose
            child = ro.pose_frame or (msg.child_frame_id if msgtype == POSE_TYPES[2] else camera)
            tree.add(msg.header.frame_id, child, _stamp(msg.header),
                     pose_matrix(_xyz(pose.position), _quat(pose.orientation), f"pose on {topics.pose}"))
        if chunk is None:
            tree.hold_single_samples()
        return RecordingData(name=path.name, images=images, calibration=calibration, tf=tree, depth=depth,
                             topics={"image": topics.image, "camera_info": topics.camera_info, "depth": topics.depth,
                                     "pose": topics.pose or topics.tf, "counts": topics.counts},
                             calibration_topic=topics.camera_info or "")

    def read_scene(self, ref: SceneRef):
        path, chunk = parse_location(ref.location)
        data = self.read(Path(path), chunk, ref.extra.get("held_transforms"))
        extra = {"time_range_ns": list(chunk)} if chunk else {}
        return recording_scene(data, self.name, ref.scene_id, ref.split, self.rec, extra, chunked=chunk is not None)

    def convert(self, ref: SceneRef) -> Iterator[Sample]:
        yield from iter_window_samples(self.read_scene(ref), self.options)


def _transforms(msg):
    """(parent, child, stamp, 4x4) of a tf2_msgs/TFMessage."""
    for tf in msg.transforms:
        parent, child = tf.header.frame_id, tf.child_frame_id
        tr = tf.transform
        yield parent, child, _stamp(tf.header), pose_matrix(_xyz(tr.translation), _quat(tr.rotation),
                                                            f"transform {parent} -> {child}")


def _held_transforms(reader, topics: Topics) -> list | None:
    """/tf edges sent once in the whole bag (fixed mounts), for its time chunks: one pass over /tf."""
    conns = [c for t in topics.tf if not t.endswith("_static") for c in reader.topics[t].connections]
    if not conns:
        return None
    tree = TfTree()
    for conn, _, raw in reader.messages(connections=conns):
        for parent, child, t, matrix in _transforms(reader.deserialize(raw, conn.msgtype)):
            tree.add(parent, child, t, matrix)
    return tree.single_sample_edges()


def _decoder(msg, msgtype: str, what: str):
    return lambda: decode_ros_image(msg, msgtype, what)
