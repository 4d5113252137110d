"""Foxglove-schema MCAP recordings (robots, phones): camera images, calibration, camera poses, optional depth.

One `.mcap` file is one recording (`<root>/*.mcap` or `<root>/<split>/*.mcap`, or root is one file),
cut into time chunks like every recording (see recording.py). Topics are configured
(`dataset.topics`). Messages use the Foxglove schemas, protobuf-encoded (decoded from the
FileDescriptorSet the recording carries, with the `protobuf` runtime only) or JSON-encoded (bytes as
base64):
- images: `foxglove.CompressedImage` (jpeg/png/webp) or `foxglove.RawImage` (rgb8, bgr8, rgba8,
  bgra8, mono8);
- calibration: `foxglove.CameraCalibration` (K, distortion model and D, R, P); Foxglove's camera
  frame is the optical frame (x right, y down, z forward), i.e. OpenCV's, and K is taken as OpenCV
  pixel centres;
- poses: `foxglove.FrameTransform(s)` on the pose topic (and `static_pose_topic`, default
  /tf_static, whose transforms hold at all times, as does an edge sent only once in the whole file: a
  fixed mount, Foxglove having no static-topic convention): every parent -> child edge goes into one
  transform tree, and the camera's pose is the chain world -> ... -> camera frame, resolved as for
  ROS bags (recording.py); or `foxglove.PoseInFrame` (the camera's pose in `frame_id`);
- depth (optional): RawImage 16UC1/mono16 (times `depth_scale`, default millimetres) or 32FC1
  (metres), or a 16-bit PNG CompressedImage.
ROS 2 bags stored as MCAP (cdr messages) are read by `dataset=rosbag`; this reader says so.
Recordings have no tracks: samples carry motion "none".
"""
from __future__ import annotations

import base64
import json
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Iterator

import numpy as np

from common.image_files import decode_image

from ..shards import Sample
from ..windows import WindowOptions, iter_window_samples
from .base import SceneError, SceneRef, sanitise_key
from .calibration import Calibration
from .recording import Frame, RecordingData, RecordingOptions, decode_raw_image, recording_scene, topic_settings
from .tf_tree import TfTree, pose_matrix
from .time_chunks import DEPTH_MARGIN_NS, TF_MARGIN_NS, chunk_refs, in_chunk, parse_location, plan_chunks



@dataclass
class McapOptions:
    """`dataset.topics.<name>` (values: conf/dataset/mcap.yaml, their one place)."""

    image_topic: str
    calibration_topic: str
    pose_topic: str
    static_pose_topic: str | None
    depth_topic: str | None

    @classmethod
    def config_keys(cls) -> set[str]:
        """The dataset keys `from_config` reads: `topics.<name>`."""
        return {"topics"}

    @classmethod
    def from_config(cls, ds: dict, where: str = "dataset") -> "McapOptions":
        return cls(**topic_settings(ds, [f.name[: -len("_topic")] for f in fields(cls)], where))


# --------------------------------------------------------------------------- decoding


class _ProtobufDecoder:
    """Message classes built from each schema's FileDescriptorSet (what mcap-protobuf-support does)."""

    def __init__(self):
        self._classes: dict[int, type] = {}

    def decode(self, schema, data: bytes):
        cls = self._classes.get(schema.id)
        if cls is None:
            from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

            fds = descriptor_pb2.FileDescriptorSet.FromString(schema.data)
            pool = descriptor_pool.DescriptorPool()
            pending = list(fds.file)
            while pending:  # add files after their dependencies, whatever order the set has
                added = [f for f in pending if all(pool_has(pool, d) for d in f.dependency)]
                if not added:
                    raise SceneError(f"schema {schema.name}: unresolved protobuf dependencies")
                for f in added:
                    pool.Add(f)
                    pending.remove(f)
            cls = message_factory.GetMessageClass(pool.FindMessageTypeByName(schema.name))
            self._classes[schema.id] = cls
        return cls.FromString(data)


def pool_has(pool, name: str) -> bool:
    try:
        pool.FindFileByName(name)
        return True
    except KeyError:
        return False


def _plain(msg):
    """A protobuf message as nested dicts/lists (bytes stay bytes, no base64 round trip)."""
    if hasattr(msg, "ListFields"):
        return {f.name: ([_plain(x) for x in v] if _repeated(f) else _plain(v)) for f, v in msg.ListFields()}
    return msg


def _repeated(field) -> bool:
    if hasattr(field, "is_repeated"):  # protobuf >= 6 (label is deprecated there, gone in 7)
        return bool(field.is_repeated)
    return field.label == field.LABEL_REPEATED


def _stamp_ns(msg: dict, log_time: int) -> int:
    ts = msg.get("timestamp")
    if not ts:
        return int(log_time)
    sec = ts.get("seconds", ts.get("sec", 0))
    nsec = ts.get("nanos", ts.get("nsec", 0))
    return int(sec) * 1_000_000_000 + int(nsec)


def _bytes(value) -> bytes:
    return base64.b64decode(value) if isinstance(value, str) else bytes(value)


def decode_image_message(msg: dict, schema_name: str, what: str) -> np.ndarray:
    if schema_name.endswith("CompressedImage"):
        return decode_image(_bytes(msg.get("data", b"")), what)
    if schema_name.endswith("RawImage"):
        return decode_raw_image(int(msg.get("width", 0)), int(msg.get("height", 0)), msg.get("encoding", ""),
                                int(msg.get("step", 0)), _bytes(msg.get("data", b"")), what)
    raise SceneError(f"{what}: schema {schema_name} is not an image (CompressedImage or RawImage)")


def _time_range(start, stop) -> dict:
    """[start, stop) for McapReader.iter_messages (mcap >= 1.3 renamed start_time / end_time)."""
    import inspect

    from mcap.reader import McapReader

    if "starting_at" in inspect.signature(McapReader.iter_messages).parameters:
        return {"starting_at": start, "ending_before": stop}
    return {"start_time": start, "end_time": stop}


def _xyz(v: dict) -> list[float]:
    return [v.get(k, 0.0) for k in ("x", "y", "z")]


def _quat(q: dict) -> list[float]:
    return [q.get(k, 0.0) for k in ("x", "y", "z", "w")]


def _frame_transforms(stamp: int, schema: str, msg: dict):
    """(parent, child, stamp, 4x4) of a FrameTransform(s) message (none for other schemas)."""
    if not (schema.endswith("FrameTransforms") or schema.endswith("FrameTransform")):
        return
    for tf in msg.get("transforms", []) if schema.endswith("FrameTransforms") else [msg]:
        parent, child = tf.get("parent_frame_id", ""), tf.get("child_frame_id", "")
        yield parent, child, _stamp_ns(tf, stamp), pose_matrix(
            _xyz(tf.get("translation", {})), _quat(tf.get("rotation", {})), f"FrameTransform {parent} -> {child}")


def _frame(stamp: int, schema: str, msg: dict, what: str) -> Frame:
    return Frame(stamp, msg.get("frame_id", ""), lambda: decode_image_message(msg, schema, what))


# --------------------------------------------------------------------------- the source


class McapSource:
    """`dataset=mcap`."""

    name = "mcap"

    def __init__(self, root: str | Path, options: WindowOptions, mcap_options: McapOptions,
                 recording: RecordingOptions, *, splits: list[str] | None):
        self.root = Path(root)
        self.options = options
        self.mcap = mcap_options
        self.rec = recording
        self.splits = splits

    def files(self) -> list[tuple[str, Path]]:
        if self.root.is_file():
            return [(self.rec.default_split, self.root)]
        if not self.root.is_dir():
            raise FileNotFoundError(f"dataset root {self.root} is neither a folder nor an .mcap file")
        out = []
        for path in sorted(self.root.glob("*.mcap")) + sorted(self.root.glob("*/*.mcap")):
            rel = path.relative_to(self.root).parts
            out.append((rel[0] if len(rel) > 1 else self.rec.default_split, path))
        return [(s, p) for s, p in out if not self.splits or s in self.splits]

    def _chunks(self, path: Path) -> list[tuple[int, int]]:
        """Time chunks from the summary's statistics; one chunk when the file has none (or is broken)."""
        from mcap.reader import make_reader

        try:
            with open(path, "rb") as f:
                summary = make_reader(f).get_summary()
        except Exception:  # noqa: BLE001 - read_scene reports an unreadable file
            return []
        if summary is None or summary.statistics is None:
            return []
        stats = summary.statistics
        ids = [c.id for c in summary.channels.values() if c.topic == self.mcap.image_topic]
        count = sum(stats.channel_message_counts.get(i, 0) for i in ids)
        return plan_chunks(stats.message_start_time, stats.message_end_time, count, self.options,
                           self.rec.chunk_windows)

    def list_scenes(self) -> list[SceneRef]:
        refs = []
        for split, path in self.files():
            key = sanitise_key(path.stem)
            chunks = self._chunks(path)
            held = self._held_transforms(path) if len(chunks) > 1 else None
            refs.extend(chunk_refs(key, split, str(path), chunks, {"held_transforms": held} if held else None))
        return refs

    def _held_transforms(self, path: Path) -> list | None:
        """Edges sent once in the whole file (fixed mounts), for its time chunks: one pass over the pose topic."""
        tree = TfTree()
        try:
            for _, stamp, _, schema, msg in self._messages(path, [self.mcap.pose_topic]):
                for parent, child, t, matrix in _frame_transforms(stamp, schema, msg):
                    tree.add(parent, child, t, matrix)
        except Exception:  # noqa: BLE001 - read_scene reports an unreadable file
            return None
        return tree.single_sample_edges()

    def _messages(self, path: Path, topics: list[str], start=None, stop=None):
        """(topic, stamp_ns, log time, schema name, plain dict) of the topics in log-time order."""
        from mcap.reader import make_reader

        decoder = _ProtobufDecoder()
        with open(path, "rb") as f:
            reader = make_reader(f)
            for schema, channel, message in reader.iter_messages(topics=topics, log_time_order=True,
                                                                 **_time_range(start, stop)):
                enc = channel.message_encoding
                if enc == "protobuf":
                    msg = _plain(decoder.decode(schema, message.data))
                elif enc == "json":
                    msg = json.loads(message.data)
                elif enc in ("cdr", "ros1"):
                    kind = "ROS 2 (cdr)" if enc == "cdr" else "ROS 1"
                    raise SceneError(f"topic {channel.topic} is a {kind} message ({schema.name if schema else '?'}): "
                                     "this is a ROS bag, read it with dataset=rosbag")
                else:
                    raise SceneError(f"topic {channel.topic}: message encoding {enc!r} is not supported")
                yield channel.topic, _stamp_ns(msg, message.log_time), message.log_time, \
                    (schema.name if schema is not None else ""), msg

    def read(self, path: Path, chunk: tuple[int, int] | None, held: list | None = None) -> RecordingData:
        from mcap.exceptions import McapError

        o = self.mcap
        lo, hi = chunk if chunk else (None, None)
        images, depth = [], ([] if o.depth_topic else None)
        tree = TfTree(held)  # edges sent once in the file (found by list_scenes)
        poses_in_frame = []
        calibration = None

        def add_transforms(stamp, schema, msg, static):
            for parent, child, t, matrix in _frame_transforms(stamp, schema, msg):
                tree.add(parent, child, t, matrix, static)
            if schema.endswith("PoseInFrame"):
                poses_in_frame.append((stamp, msg))

        try:
            if o.static_pose_topic:
                for _, stamp, _, schema, msg in self._messages(path, [o.static_pose_topic]):
                    add_transforms(stamp, schema, msg, True)
            for start, stop in ((lo, hi), (None, None)) if chunk else ((None, None),):
                for _, stamp, _, schema, msg in self._messages(path, [o.calibration_topic], start, stop):
                    if schema.endswith("CameraCalibration"):
                        calibration = Calibration.from_fields(msg.get("K"), msg.get("D"), msg.get("R"), msg.get("P"),
                                                              msg.get("distortion_model"), msg.get("width"),
                                                              msg.get("height"), msg.get("frame_id"),
                                                              f"CameraCalibration on {o.calibration_topic}")
                        break
                if calibration is not None:
                    break
            wanted = [t for t in (o.image_topic, o.pose_topic, o.depth_topic) if t]
            margin = (None if lo is None else lo - TF_MARGIN_NS, None if hi is None else hi + TF_MARGIN_NS)
            for topic, stamp, log_time, schema, msg in self._messages(path, wanted, *margin):
                if topic == o.image_topic:
                    if in_chunk(log_time, chunk):
                        images.append(_frame(stamp, schema, msg, f"image {len(images)}"))
                elif topic == o.depth_topic:
                    if not in_chunk(log_time, chunk, DEPTH_MARGIN_NS + self.rec.tol_ns):
                        continue
                    depth.append(_frame(stamp, schema, msg, f"depth {len(depth)}"))
                else:
                    add_transforms(stamp, schema, msg, False)
        except SceneError:
            raise
        except (McapError, OSError, ValueError, EOFError, KeyError) as exc:
            raise SceneError(f"{path.name}: unreadable MCAP ({type(exc).__name__}: {exc})") from exc
        except Exception as exc:  # protobuf's DecodeError and struct errors of a truncated record
            raise SceneError(f"{path.name}: undecodable message ({type(exc).__name__}: {exc})") from exc
        if calibration is None:
            raise SceneError(f"no CameraCalibration on {o.calibration_topic}: intrinsics are required")
        if chunk is None:
            tree.hold_single_samples()
        camera = self.rec.camera_frame or (images[0].frame_id if images else "") or calibration.frame_id
        for stamp, msg in poses_in_frame:  # the camera's pose in frame_id: an edge of the same tree
            p = msg.get("pose", {})
            tree.add(msg.get("frame_id") or self.rec.world_frame or "world", camera, stamp,
                     pose_matrix(_xyz(p.get("position", {})), _quat(p.get("orientation", {})), "PoseInFrame"))
        return RecordingData(name=path.name, images=images, calibration=calibration, tf=tree, depth=depth,
                             topics={"image": o.image_topic, "calibration": o.calibration_topic,
                                     "pose": o.pose_topic, "depth": o.depth_topic},
                             calibration_topic=o.calibration_topic)

    def read_scene(self, ref: SceneRef):
        path, chunk = parse_location(ref.location)
        data = self.read(Path(path), chunk, ref.extra.get("held_transforms"))
        extra = {"file": Path(path).name, **({"time_range_ns": list(chunk)} if chunk else {})}
        return recording_scene(data, self.name, ref.scene_id, ref.split, self.rec, extra, chunked=chunk is not None)

    def convert(self, ref: SceneRef) -> Iterator[Sample]:
        yield from iter_window_samples(self.read_scene(ref), self.options)
