"""MCAP recordings (robots, phones): camera images, calibration, camera poses, optional depth.

One `.mcap` file is one scene (`<root>/*.mcap` or `<root>/<split>/*.mcap`, or root is one file).
Topics are configured (`dataset.topics`). Messages use the Foxglove schemas, protobuf-encoded
(decoded from the FileDescriptorSet the recording carries, with the `protobuf` runtime only) or
JSON-encoded (bytes as base64):
- images: `foxglove.CompressedImage` (jpeg/png/webp) or `foxglove.RawImage` (rgb8, bgr8, rgba8,
  bgra8, mono8);
- calibration: `foxglove.CameraCalibration`, K row-major in pixels; Foxglove's camera frame is the
  optical frame (x right, y down, z forward), i.e. OpenCV's, and K is taken as OpenCV pixel
  centres; K[0] == 0 (uncalibrated) is an error; distortion is recorded in meta, not undone;
- poses: `foxglove.FrameTransform(s)` with parent = `world_frame` and child = the camera frame (the
  pose of the child in the parent, i.e. cam2world; rotation quaternion in x, y, z, w order), or
  `foxglove.PoseInFrame` (the camera's pose in `frame_id`);
- depth (optional): RawImage 16UC1/mono16 (times `depth_scale`, default millimetres) or 32FC1
  (metres), or a 16-bit PNG CompressedImage.
Frames are the image messages; each is matched to the nearest pose (and depth) by message
timestamp within `sync_tolerance_ms`. Images without a pose are dropped and counted in meta.
ROS 2 (cdr) recordings need `mcap-ros2-support`, which this reader does not use; they are
reported as such. Recordings have no tracks: samples carry motion "none".
"""
from __future__ import annotations

import base64
import json
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Iterator

import numpy as np
from scipy.spatial.transform import Rotation

from .. import geometry as geo
from ..image_files import decode_image
from ..shards import Sample
from ..windows import TrackScene, WindowOptions, iter_window_samples
from .base import SceneError, SceneRef, sanitise_key


@dataclass
class McapOptions:
    image_topic: str = "/camera/image"
    calibration_topic: str = "/camera/calibration"
    pose_topic: str = "/tf"
    depth_topic: str | None = None
    world_frame: str = "world"
    camera_frame: str | None = None  # None: the images' frame_id
    sync_tolerance_ms: float = 20.0
    depth_scale: float = 0.001  # 16-bit depth units -> metres
    default_split: str = "train"

    @classmethod
    def config_keys(cls) -> set[str]:
        """The dataset keys `from_config` reads: `topics.<name>` and the flat settings."""
        return {"topics"} | {f.name for f in fields(cls) if not f.name.endswith("_topic")}

    @classmethod
    def from_config(cls, ds: dict) -> "McapOptions":
        topics = ds.get("topics") or {}
        values = {f"{k}_topic": v for k, v in topics.items()}
        values.update({k: ds[k] for k in cls.config_keys() - {"topics"} if k in ds})
        return cls(**values)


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
        image = decode_image(_bytes(msg.get("data", b"")), what)
    elif schema_name.endswith("RawImage"):
        w, h, enc = int(msg.get("width", 0)), int(msg.get("height", 0)), msg.get("encoding", "")
        dtypes = {"rgb8": (np.uint8, 3), "bgr8": (np.uint8, 3), "rgba8": (np.uint8, 4), "bgra8": (np.uint8, 4),
                  "mono8": (np.uint8, 1), "8UC1": (np.uint8, 1), "mono16": ("<u2", 1), "16UC1": ("<u2", 1),
                  "32FC1": ("<f4", 1)}
        if enc not in dtypes:
            raise SceneError(f"{what}: RawImage encoding {enc!r} is not supported")
        dtype, ch = dtypes[enc]
        row = w * ch * np.dtype(dtype).itemsize
        step = int(msg.get("step", 0)) or row
        data = _bytes(msg.get("data", b""))
        if w <= 0 or h <= 0 or step < row or len(data) < step * (h - 1) + row:
            raise SceneError(f"{what}: RawImage {w}x{h} {enc} with step {step} needs more than its {len(data)} bytes")
        rows = np.frombuffer(data[: step * h].ljust(step * h, b"\0"), np.uint8).reshape(h, step)[:, :row]
        image = np.ascontiguousarray(rows).view(dtype).reshape(h, w, ch).squeeze(-1) if ch == 1 else \
            np.ascontiguousarray(rows).view(dtype).reshape(h, w, ch)
        if enc.startswith("bgr"):
            image = image[..., [2, 1, 0] + ([3] if ch == 4 else [])]
        image = image.astype(np.dtype(dtype).newbyteorder("="))
    else:
        raise SceneError(f"{what}: schema {schema_name} is not an image (CompressedImage or RawImage)")
    return image


def _pose(translation: dict, rotation: dict) -> np.ndarray:
    q = [rotation.get(k, 0.0) for k in ("x", "y", "z", "w")]
    if not np.isfinite(q).all() or np.linalg.norm(q) < 1e-9:
        raise SceneError(f"pose has an invalid quaternion {q}")
    t = [translation.get(k, 0.0) for k in ("x", "y", "z")]
    return geo.se3(Rotation.from_quat(q).as_matrix(), t)  # scipy's default order is (x, y, z, w)


def _nearest(stamps: np.ndarray, t: int, tol_ns: float) -> int | None:
    if stamps.size == 0:
        return None
    i = int(np.searchsorted(stamps, t))
    best = min((j for j in (i - 1, i) if 0 <= j < stamps.size), key=lambda j: abs(int(stamps[j]) - t))
    return best if abs(int(stamps[best]) - t) <= tol_ns else None


# --------------------------------------------------------------------------- the source


class McapSource:
    """`dataset=mcap`."""

    name = "mcap"
    window_defaults = {"alignment": {"mode": "pose"}}  # the recorded poses are used as they are

    def __init__(self, root: str | Path, options: WindowOptions, mcap_options: McapOptions,
                 splits: list[str] | None = None):
        self.root = Path(root)
        self.options = options
        self.mcap = mcap_options
        self.splits = splits

    def list_scenes(self) -> list[SceneRef]:
        if self.root.is_file():
            return [SceneRef(sanitise_key(self.root.stem), self.mcap.default_split, str(self.root))]
        if not self.root.is_dir():
            raise FileNotFoundError(f"dataset root {self.root} is neither a folder nor an .mcap file")
        refs = []
        for path in sorted(self.root.glob("*.mcap")) + sorted(self.root.glob("*/*.mcap")):
            rel = path.relative_to(self.root).parts
            split = rel[0] if len(rel) > 1 else self.mcap.default_split
            refs.append(SceneRef(sanitise_key(path.stem), split, str(path)))
        return [r for r in refs if not self.splits or r.split in self.splits]

    def _read(self, path: Path) -> dict[str, list]:
        """Messages of the configured topics as (stamp_ns, schema name, plain dict), per topic."""
        from mcap.exceptions import McapError
        from mcap.reader import make_reader

        o = self.mcap
        topics = [t for t in (o.image_topic, o.calibration_topic, o.pose_topic, o.depth_topic) if t]
        out: dict[str, list] = {t: [] for t in topics}
        decoder = _ProtobufDecoder()
        try:
            with open(path, "rb") as f:
                reader = make_reader(f)
                for schema, channel, message in reader.iter_messages(topics=topics, log_time_order=True):
                    enc = channel.message_encoding
                    if enc == "protobuf":
                        msg = _plain(decoder.decode(schema, message.data))
                    elif enc == "json":
                        msg = json.loads(message.data)
                    elif enc == "cdr":
                        raise SceneError(f"topic {channel.topic} is ROS 2 (cdr); install mcap-ros2-support to read it "
                                         "(this reader decodes protobuf and JSON Foxglove messages)")
                    else:
                        raise SceneError(f"topic {channel.topic}: message encoding {enc!r} is not supported")
                    name = schema.name if schema is not None else ""
                    out[channel.topic].append((_stamp_ns(msg, message.log_time), name, msg))
        except SceneError:
            raise
        except (McapError, OSError, ValueError, EOFError, KeyError) as exc:
            raise SceneError(f"{path.name}: unreadable MCAP ({type(exc).__name__}: {exc})") from exc
        except Exception as exc:  # protobuf's DecodeError and struct errors of a truncated record
            raise SceneError(f"{path.name}: undecodable message ({type(exc).__name__}: {exc})") from exc
        return out

    def read_scene(self, ref: SceneRef) -> TrackScene:
        o = self.mcap
        path = Path(ref.location)
        topics = self._read(path)
        images = topics[o.image_topic]
        if not images:
            raise SceneError(f"no messages on the image topic {o.image_topic}")
        calibs = [m for _, s, m in topics[o.calibration_topic] if s.endswith("CameraCalibration")]
        if not calibs:
            raise SceneError(f"no CameraCalibration on {o.calibration_topic}: intrinsics are required")
        cal = calibs[0]
        k = np.asarray(cal.get("K", []), np.float64)
        if k.size != 9 or not np.isfinite(k).all() or k[0] == 0:
            raise SceneError(f"CameraCalibration K is {k.tolist()} (uncalibrated or malformed)")
        k = k.reshape(3, 3)
        camera_frame = o.camera_frame or images[0][2].get("frame_id") or cal.get("frame_id")

        pose_stamps, poses = [], []
        for stamp, schema, msg in topics[o.pose_topic]:
            if schema.endswith("FrameTransforms") or schema.endswith("FrameTransform"):
                for tf in msg.get("transforms", [msg]) if schema.endswith("FrameTransforms") else [msg]:
                    if tf.get("parent_frame_id") == o.world_frame and tf.get("child_frame_id") == camera_frame:
                        pose_stamps.append(_stamp_ns(tf, stamp))
                        poses.append(_pose(tf.get("translation", {}), tf.get("rotation", {})))
            elif schema.endswith("PoseInFrame"):
                if msg.get("frame_id", o.world_frame) == o.world_frame:
                    pose_stamps.append(stamp)
                    p = msg.get("pose", {})
                    poses.append(_pose(p.get("position", {}), p.get("orientation", {})))
        if not poses:
            raise SceneError(f"no camera poses: no {o.world_frame} -> {camera_frame} FrameTransform or PoseInFrame "
                             f"on {o.pose_topic}")
        order = np.argsort(pose_stamps, kind="stable")
        pose_stamps, poses = np.asarray(pose_stamps, np.int64)[order], np.stack(poses)[order]
        depth_msgs = sorted(topics.get(o.depth_topic, []) if o.depth_topic else [], key=lambda m: m[0])
        depth_stamps = np.asarray([m[0] for m in depth_msgs], np.int64)
        tol = o.sync_tolerance_ms * 1e6

        frames, unmatched, no_depth = [], 0, 0
        for stamp, schema, msg in sorted(images, key=lambda m: m[0]):
            j = _nearest(pose_stamps, stamp, tol)
            if j is None:
                unmatched += 1
                continue
            d = _nearest(depth_stamps, stamp, tol) if o.depth_topic else None
            no_depth += int(o.depth_topic is not None and d is None)
            frames.append((stamp, schema, msg, poses[j], d))
        if not frames:
            raise SceneError(f"none of {len(images)} images has a pose within {o.sync_tolerance_ms} ms")
        first = decode_image_message(frames[0][2], frames[0][1], "image 0")
        hw = first.shape[:2]
        if cal.get("width") and cal.get("height") and (int(cal["height"]), int(cal["width"])) != hw:
            raise SceneError(f"calibration is for {cal['width']}x{cal['height']}, images are {hw[1]}x{hw[0]}")

        def load_rgb(idx):
            out = []
            for i in idx:
                image = decode_image_message(frames[i][2], frames[i][1], f"image {i}")
                if image.ndim == 2:
                    image = np.repeat(image[..., None], 3, -1)
                if image.shape[:2] != hw or image.dtype != np.uint8:
                    raise SceneError(f"image {i}: {image.shape} {image.dtype}, image 0 is {hw} uint8")
                out.append(image[..., :3])
            return np.stack(out)

        def load_depth(idx):
            out = np.zeros((len(idx),) + hw, np.float32)
            for n, i in enumerate(idx):
                d = frames[i][4]
                if d is None:
                    continue
                _, schema, msg = depth_msgs[d]
                raw = decode_image_message(msg, schema, f"depth {d}")
                if raw.shape != hw:
                    raise SceneError(f"depth {d} is {raw.shape}, images are {hw}")
                z = raw.astype(np.float32) * (np.float32(o.depth_scale) if raw.dtype == np.uint16 else 1.0)
                out[n] = np.where(np.isfinite(z) & (z > 0), z, 0.0)
            return out

        n = len(frames)
        extra = {"source": {"file": path.name, "camera_frame": camera_frame, "world_frame": o.world_frame,
                            "distortion_model": cal.get("distortion_model"), "distortion": list(cal.get("D", [])),
                            "images": len(images), "images_without_pose": unmatched,
                            "images_without_depth": no_depth}}
        return TrackScene(dataset=self.name, scene_id=ref.scene_id, split=ref.split, num_frames=n, source_hw=hw,
                          intrinsics=np.repeat(k[None], n, 0), cam2world=np.stack([f[3] for f in frames]),
                          load_rgb=load_rgb, load_depth=load_depth if o.depth_topic else None, load_tracks=None,
                          frame_ids=[int(f[0]) for f in frames], extra_meta=extra)

    def convert(self, ref: SceneRef) -> Iterator[Sample]:
        yield from iter_window_samples(self.read_scene(ref), self.options)
