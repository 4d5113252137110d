"""The predicted scene for Foxglove: `scene.mcap` of a prediction (`model.predict`).

Topics: /camera/image (foxglove.CompressedImage, JPEG), /camera/calibration
(foxglove.CameraCalibration), /tf (foxglove.FrameTransform world -> camera, the pose of the camera
in the world, i.e. cam2world), /pred/points (foxglove.PointCloud, world) and /pred/tracks
(foxglove.SceneUpdate, track lines). One message builder (`scene_messages`, plain dicts in the
Foxglove field names) feeds two encodings:

- `json` (default): JSON messages with JSON schemas, written with the `mcap` package (bytes as
  base64, times as {sec, nsec}, enums as numbers: Foxglove's JSON conventions);
- `protobuf`: written by the Foxglove SDK (`foxglove-sdk`), each channel with the SDK's own
  published protobuf schema (a FileDescriptorSet), which is what Foxglove's own tools write.

Both are checked against the Foxglove schemas as published in `foxglove-sdk`: every message is
filled field by field into the SDK's protobuf message type (an unknown field or a wrong type
raises), and `schema_mismatches()` compares the JSON schemas written here with those descriptors.
"""
from __future__ import annotations

import base64
import functools
import json
from pathlib import Path
from typing import Iterator

import numpy as np

_TIME = {"type": "object", "properties": {"sec": {"type": "integer"}, "nsec": {"type": "integer"}}}
_VEC3 = {"type": "object", "properties": {k: {"type": "number"} for k in "xyz"}}
_QUAT = {"type": "object", "properties": {k: {"type": "number"} for k in "xyzw"}}
_POSE = {"type": "object", "properties": {"position": _VEC3, "orientation": _QUAT}}
_COLOR = {"type": "object", "properties": {k: {"type": "number"} for k in "rgba"}}
_B64 = {"type": "string", "contentEncoding": "base64"}


def _obj(title: str, props: dict) -> dict:
    return {"title": title, "type": "object", "properties": props}


# JSON schemas with the Foxglove message definitions' field names; Foxglove's panels key on the
# schema name. `schema_mismatches()` checks them against the SDK's published descriptors.
SCHEMAS = {
    "foxglove.CompressedImage": _obj("foxglove.CompressedImage", {
        "timestamp": _TIME, "frame_id": {"type": "string"}, "data": _B64, "format": {"type": "string"}}),
    "foxglove.CameraCalibration": _obj("foxglove.CameraCalibration", {
        "timestamp": _TIME, "frame_id": {"type": "string"}, "width": {"type": "integer"},
        "height": {"type": "integer"}, "distortion_model": {"type": "string"},
        **{k: {"type": "array", "items": {"type": "number"}} for k in ("D", "K", "R", "P")}}),
    "foxglove.FrameTransform": _obj("foxglove.FrameTransform", {
        "timestamp": _TIME, "parent_frame_id": {"type": "string"}, "child_frame_id": {"type": "string"},
        "translation": _VEC3, "rotation": _QUAT}),
    "foxglove.PointCloud": _obj("foxglove.PointCloud", {
        "timestamp": _TIME, "frame_id": {"type": "string"}, "pose": _POSE, "point_stride": {"type": "integer"},
        "fields": {"type": "array", "items": _obj("foxglove.PackedElementField", {
            "name": {"type": "string"}, "offset": {"type": "integer"}, "type": {"type": "integer"}})},
        "data": _B64}),
    "foxglove.SceneUpdate": _obj("foxglove.SceneUpdate", {
        "deletions": {"type": "array", "items": {"type": "object"}},
        "entities": {"type": "array", "items": _obj("foxglove.SceneEntity", {
            "timestamp": _TIME, "frame_id": {"type": "string"}, "id": {"type": "string"}, "lifetime": _TIME,
            "frame_locked": {"type": "boolean"},
            "lines": {"type": "array", "items": _obj("foxglove.LinePrimitive", {
                "type": {"type": "integer"}, "pose": _POSE, "thickness": {"type": "number"},
                "scale_invariant": {"type": "boolean"}, "points": {"type": "array", "items": _VEC3},
                "color": _COLOR, "colors": {"type": "array", "items": _COLOR},
                "indices": {"type": "array", "items": {"type": "integer"}}})}})}}),
}
TOPICS = {  # topic -> schema
    "/camera/image": "foxglove.CompressedImage",
    "/camera/calibration": "foxglove.CameraCalibration",
    "/tf": "foxglove.FrameTransform",
    "/pred/points": "foxglove.PointCloud",
    "/pred/tracks": "foxglove.SceneUpdate",
}
ENCODINGS = ("json", "protobuf")
FLOAT32, UINT8, LINE_LIST = 7, 1, 2  # foxglove NumericType / LinePrimitive.Type values
IDENTITY_POSE = {"position": {"x": 0.0, "y": 0.0, "z": 0.0}, "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}}


def _stamp(ns: int) -> dict:
    return {"sec": int(ns // 1_000_000_000), "nsec": int(ns % 1_000_000_000)}


# --------------------------------------------------------------------------- the messages


def scene_messages(images, cam2world, intrinsics, tracks, fps: float, track_indices: np.ndarray, *,
                   point_stride: int = 2, tail: int = 8, jpeg_quality: int = 90) -> Iterator[tuple[str, int, dict]]:
    """(topic, log time ns, message) in time order; messages are dicts with bytes as bytes.

    `track_indices`: the frame-0 pixels (flat indices) whose tracks are drawn as lines."""
    import cv2
    from scipy.spatial.transform import Rotation

    s, h, w = images.shape[:3]
    colors = images[0].reshape(-1, 3)
    flat = tracks.reshape(s, -1, 3).astype(np.float32)
    vv, uu = np.meshgrid(np.arange(0, h, point_stride), np.arange(0, w, point_stride), indexing="ij")
    cloud_idx = (vv * w + uu).reshape(-1)
    track_idx = np.asarray(track_indices, np.int64)
    track_rgba = [{"r": c[0] / 255, "g": c[1] / 255, "b": c[2] / 255, "a": 1.0} for c in colors[track_idx].tolist()]
    rec_dtype = np.dtype([("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("rgba", "u1", 4)])
    fields = [{"name": n, "offset": o, "type": ty} for n, o, ty in
              (("x", 0, FLOAT32), ("y", 4, FLOAT32), ("z", 8, FLOAT32), ("red", 12, UINT8),
               ("green", 13, UINT8), ("blue", 14, UINT8), ("alpha", 15, UINT8))]
    for t in range(s):
        ns = int(round(t * 1e9 / fps))
        stamp = _stamp(ns)
        ok, jpg = cv2.imencode(".jpg", cv2.cvtColor(images[t], cv2.COLOR_RGB2BGR),
                               [cv2.IMWRITE_JPEG_QUALITY, int(jpeg_quality)])
        if not ok:
            raise RuntimeError(f"JPEG encoding of frame {t} failed")
        yield "/camera/image", ns, {"timestamp": stamp, "frame_id": "camera", "format": "jpeg", "data": jpg.tobytes()}
        k = intrinsics[t].astype(np.float64)
        yield "/camera/calibration", ns, {
            "timestamp": stamp, "frame_id": "camera", "width": int(w), "height": int(h),
            "distortion_model": "plumb_bob", "D": [0.0] * 5, "K": k.reshape(-1).tolist(),
            "R": np.eye(3).reshape(-1).tolist(),
            "P": [k[0, 0], 0.0, k[0, 2], 0.0, 0.0, k[1, 1], k[1, 2], 0.0, 0.0, 0.0, 1.0, 0.0]}
        # FrameTransform is the pose of the child (camera) in the parent (world): cam2world.
        qx, qy, qz, qw = Rotation.from_matrix(cam2world[t, :3, :3].astype(np.float64)).as_quat()
        tx, ty, tz = (float(v) for v in cam2world[t, :3, 3])
        yield "/tf", ns, {"timestamp": stamp, "parent_frame_id": "world", "child_frame_id": "camera",
                          "translation": {"x": tx, "y": ty, "z": tz},
                          "rotation": {"x": float(qx), "y": float(qy), "z": float(qz), "w": float(qw)}}
        pts = flat[t, cloud_idx]
        ok_pts = np.isfinite(pts).all(axis=1)
        rec = np.zeros(int(ok_pts.sum()), rec_dtype)
        rec["x"], rec["y"], rec["z"] = pts[ok_pts, 0], pts[ok_pts, 1], pts[ok_pts, 2]
        rec["rgba"][:, :3], rec["rgba"][:, 3] = colors[cloud_idx][ok_pts], 255
        yield "/pred/points", ns, {"timestamp": stamp, "frame_id": "world", "pose": IDENTITY_POSE,
                                   "point_stride": rec_dtype.itemsize, "fields": fields, "data": rec.tobytes()}
        seg_pts, seg_cols = [], []
        for a in range(max(0, t - tail), t):
            p, q = flat[a, track_idx], flat[a + 1, track_idx]
            for j in np.flatnonzero(np.isfinite(p).all(1) & np.isfinite(q).all(1)):
                seg_pts += [dict(zip("xyz", map(float, p[j]))), dict(zip("xyz", map(float, q[j])))]
                seg_cols += [track_rgba[j], track_rgba[j]]
        lines = [{"type": LINE_LIST, "pose": IDENTITY_POSE, "thickness": 2.0, "scale_invariant": True,
                  "points": seg_pts, "color": {"r": 1.0, "g": 1.0, "b": 1.0, "a": 1.0}, "colors": seg_cols,
                  "indices": []}] if seg_pts else []
        yield "/pred/tracks", ns, {"deletions": [], "entities": [{
            "timestamp": stamp, "frame_id": "world", "id": "tracks", "lifetime": {"sec": 0, "nsec": 0},
            "frame_locked": False, "lines": lines}]}


# --------------------------------------------------------------------------- the published schemas


@functools.lru_cache(maxsize=None)
def published_schema(name: str):
    """The SDK's schema of a Foxglove message type: (foxglove.Schema, protobuf message class)."""
    import foxglove.messages as fm
    from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

    schema = getattr(fm, name.split(".", 1)[1]).get_schema()
    fds = descriptor_pb2.FileDescriptorSet.FromString(schema.data)
    pool = descriptor_pool.DescriptorPool()
    added: set[str] = set()
    pending = list(fds.file)
    while pending:  # each file after its dependencies
        ready = [f for f in pending if set(f.dependency) <= added]
        if not ready:
            raise ValueError(f"{name}: unresolved protobuf dependencies in the SDK's schema")
        for f in ready:
            pool.Add(f)
            added.add(f.name)
            pending.remove(f)
    return schema, message_factory.GetMessageClass(pool.FindMessageTypeByName(name))


def fill(pb, msg: dict, where: str = ""):
    """Set a protobuf message from a Foxglove message dict; raises on a field or type the schema lacks."""
    desc = pb.DESCRIPTOR
    for key, value in msg.items():
        path = f"{where}.{key}" if where else key
        field = desc.fields_by_name.get(key)
        if field is None:
            raise ValueError(f"{desc.full_name} has no field {path!r} (fields: {sorted(desc.fields_by_name)})")
        repeated = field.is_repeated if hasattr(field, "is_repeated") else field.label == field.LABEL_REPEATED
        if field.message_type is not None:
            items = value if repeated else [value]
            if repeated and not isinstance(value, list):
                raise TypeError(f"{path}: a list expected")
            for n, item in enumerate(items):
                sub = getattr(pb, key).add() if repeated else getattr(pb, key)
                if field.message_type.full_name in ("google.protobuf.Timestamp", "google.protobuf.Duration"):
                    if set(item) - {"sec", "nsec"}:
                        raise ValueError(f"{path}: a time is {{sec, nsec}}, got {sorted(item)}")
                    sub.seconds, sub.nanos = int(item.get("sec", 0)), int(item.get("nsec", 0))
                elif not isinstance(item, dict):
                    raise TypeError(f"{path}: an object expected, got {type(item).__name__}")
                else:
                    fill(sub, item, f"{path}[{n}]" if repeated else path)
        elif repeated:
            getattr(pb, key).extend(value)  # protobuf type-checks each element
        else:
            setattr(pb, key, value)
    return pb


def from_json(msg, pb_desc):
    """A Foxglove JSON message back into field values: base64 strings of bytes fields decoded."""
    out = {}
    for key, value in msg.items():
        field = pb_desc.fields_by_name.get(key)
        if field is not None and field.type == field.TYPE_BYTES and isinstance(value, str):
            out[key] = base64.b64decode(value)
        elif field is not None and field.message_type is not None and field.message_type.full_name.startswith(
                "foxglove."):
            out[key] = [from_json(v, field.message_type) for v in value] if isinstance(value, list) else \
                from_json(value, field.message_type)
        else:
            out[key] = value
    return out


def check_json_message(data: bytes, schema_name: str) -> None:
    """Raise when a JSON-encoded message does not fit the published schema of its type."""
    _, cls = published_schema(schema_name)
    fill(cls(), from_json(json.loads(data), cls.DESCRIPTOR))


def _to_json(value):
    if isinstance(value, bytes):
        return base64.b64encode(value).decode()
    if isinstance(value, dict):
        return {k: _to_json(v) for k, v in value.items()}
    if isinstance(value, list):
        return [_to_json(v) for v in value]
    return value


_JSON_KIND = {"number": ("TYPE_DOUBLE", "TYPE_FLOAT"), "boolean": ("TYPE_BOOL",), "string": ("TYPE_STRING",),
              "integer": ("TYPE_INT32", "TYPE_INT64", "TYPE_UINT32", "TYPE_UINT64", "TYPE_FIXED32", "TYPE_FIXED64",
                          "TYPE_SINT32", "TYPE_SINT64", "TYPE_ENUM")}


def schema_mismatches() -> list[str]:
    """Where the JSON schemas written here differ from the SDK's published descriptors (empty: none)."""
    out = []

    def walk(props: dict, desc, where: str):
        for key, spec in props.items():
            field = desc.fields_by_name.get(key)
            path = f"{where}.{key}"
            if field is None:
                out.append(f"{path}: not a field of {desc.full_name}")
                continue
            repeated = field.is_repeated if hasattr(field, "is_repeated") else field.label == field.LABEL_REPEATED
            if (spec.get("type") == "array") != repeated:
                out.append(f"{path}: array in the JSON schema is {spec.get('type') == 'array'}, repeated is {repeated}")
                continue
            item = spec.get("items", {}) if repeated else spec
            type_name = _type_name(field)
            if field.message_type is not None:
                if field.message_type.full_name in ("google.protobuf.Timestamp", "google.protobuf.Duration"):
                    if set(item.get("properties", {})) != {"sec", "nsec"}:
                        out.append(f"{path}: a time must be {{sec, nsec}}")
                elif item.get("type") != "object":
                    out.append(f"{path}: {field.message_type.full_name} is an object")
                else:
                    walk(item.get("properties", {}), field.message_type, path)
            elif type_name == "TYPE_BYTES":
                if item != _B64:
                    out.append(f"{path}: bytes are a base64 string")
            elif type_name not in _JSON_KIND.get(item.get("type"), ()):
                out.append(f"{path}: JSON {item.get('type')} for {type_name}")

    for name, schema in SCHEMAS.items():
        _, cls = published_schema(name)
        walk(schema["properties"], cls.DESCRIPTOR, name)
    return out


def _type_name(field) -> str:
    from google.protobuf.descriptor import FieldDescriptor

    return next(k for k, v in vars(FieldDescriptor).items() if k.startswith("TYPE_") and v == field.type)


# --------------------------------------------------------------------------- writing


def write_scene_mcap(path: Path, images, cam2world, intrinsics, tracks, fps: float, track_indices: np.ndarray, *,
                     encoding: str = "json", point_stride: int = 2, tail: int = 8,
                     jpeg_quality: int = 90) -> dict[str, int]:
    """Write scene.mcap; returns messages written per topic."""
    if encoding not in ENCODINGS:
        raise ValueError(f"mcap.encoding must be one of {ENCODINGS}, got {encoding!r}")
    messages = scene_messages(images, cam2world, intrinsics, tracks, fps, track_indices, point_stride=point_stride,
                              tail=tail, jpeg_quality=jpeg_quality)
    counts = {t: 0 for t in TOPICS}
    if encoding == "protobuf":
        import foxglove

        classes = {topic: published_schema(name) for topic, name in TOPICS.items()}
        ctx = foxglove.Context()
        tmp = Path(path).with_name(f".{Path(path).name}.tmp")
        with foxglove.open_mcap(str(tmp), allow_overwrite=True, context=ctx):
            channels = {topic: foxglove.Channel(topic, schema=schema, message_encoding="protobuf", context=ctx)
                        for topic, (schema, _) in classes.items()}
            for topic, ns, msg in messages:
                channels[topic].log(fill(classes[topic][1](), msg).SerializeToString(), log_time=ns)
                counts[topic] += 1
        tmp.replace(path)
        return counts

    from mcap.well_known import MessageEncoding, SchemaEncoding
    from mcap.writer import CompressionType, Writer

    with open(path, "wb") as f:
        writer = Writer(f, compression=CompressionType.ZSTD)
        writer.start(profile="", library="sm4rt-platform model.predict")
        schema_ids = {name: writer.register_schema(name=name, encoding=SchemaEncoding.JSONSchema,
                                                   data=json.dumps(schema).encode())
                      for name, schema in SCHEMAS.items()}
        channels = {topic: writer.register_channel(topic=topic, message_encoding=MessageEncoding.JSON,
                                                   schema_id=schema_ids[schema]) for topic, schema in TOPICS.items()}
        for topic, ns, msg in messages:
            writer.add_message(channels[topic], log_time=ns, publish_time=ns, sequence=counts[topic],
                               data=json.dumps(_to_json(msg), separators=(",", ":")).encode())
            counts[topic] += 1
        writer.finish()
    return counts
