"""Waymo Open Perception v1 (`dataset.layout: v1`): `segment-*.tfrecord` files of
`waymo.open_dataset.Frame` messages, read without TensorFlow or the waymo-open-dataset package.

Records come from this project's TFRecord reader (tfrecord.py: CRCs checked; a bad record is
reported and the next one read). The messages are parsed with a schema declared here from the field
numbers of the published `src/waymo_open_dataset/dataset.proto` (waymo-research/waymo-open-dataset),
built at import with `descriptor_pb2` in a private pool (no protoc, no generated file, no clash with
the package's own registration). Only the fields this reader needs are declared; the rest of a Frame
(labels, map features, ...) is skipped by protobuf as unknown fields. Enums are declared as int32
(the same varint on the wire), so a value the schema does not list still parses.

Calibrations and images are looked up by name, never by position (their order in a record varies).
Range images, camera projections and the TOP lidar's per-pixel pose are zlib-compressed serialized
`MatrixFloat` / `MatrixInt32` messages (dataset.proto RangeImage).
"""
from __future__ import annotations

import zlib
from pathlib import Path
from typing import Iterator

import numpy as np
from google.protobuf import descriptor_pb2, descriptor_pool, message, message_factory

from . import tfrecord
from . import waymo_lidar as wl
from .waymo_scene import SegmentCameras

PACKAGE = "sm4rt.waymo_v1"
# message -> (field, number, type, repeated, message type); numbers as in dataset.proto.
SCHEMA = {
    "MatrixShape": [("dims", 1, "int32", True, None)],
    "MatrixFloat": [("data", 1, "float", True, None), ("shape", 2, "message", False, "MatrixShape")],
    # The same bytes seen with `data` as one length-delimited field: a packed repeated float is one
    # such field of little-endian float32s (dataset.proto: [packed = true]), read with np.frombuffer.
    # Turning upb's repeated container into numpy costs ~0.4 s per TOP range image (64x2650x4).
    "MatrixFloatPacked": [("data", 1, "bytes", False, None), ("shape", 2, "message", False, "MatrixShape")],
    "MatrixInt32": [("data", 1, "int32", True, None), ("shape", 2, "message", False, "MatrixShape")],
    "Transform": [("transform", 1, "double", True, None)],
    "Velocity": [("v_x", 1, "float", False, None), ("v_y", 2, "float", False, None), ("v_z", 3, "float", False, None),
                 ("w_x", 4, "double", False, None), ("w_y", 5, "double", False, None), ("w_z", 6, "double", False, None)],
    "CameraCalibration": [("name", 1, "int32", False, None), ("intrinsic", 2, "double", True, None),
                          ("extrinsic", 3, "message", False, "Transform"), ("width", 4, "int32", False, None),
                          ("height", 5, "int32", False, None), ("rolling_shutter_direction", 6, "int32", False, None)],
    "LaserCalibration": [("name", 1, "int32", False, None), ("beam_inclinations", 2, "double", True, None),
                         ("beam_inclination_min", 3, "double", False, None),
                         ("beam_inclination_max", 4, "double", False, None),
                         ("extrinsic", 5, "message", False, "Transform")],
    "Context": [("name", 1, "string", False, None), ("camera_calibrations", 2, "message", True, "CameraCalibration"),
                ("laser_calibrations", 3, "message", True, "LaserCalibration")],
    "RangeImage": [("range_image_compressed", 2, "bytes", False, None),
                   ("camera_projection_compressed", 3, "bytes", False, None),
                   ("range_image_pose_compressed", 4, "bytes", False, None)],
    "CameraImage": [("name", 1, "int32", False, None), ("image", 2, "bytes", False, None),
                    ("pose", 3, "message", False, "Transform"), ("velocity", 4, "message", False, "Velocity"),
                    ("pose_timestamp", 5, "double", False, None), ("shutter", 6, "double", False, None),
                    ("camera_trigger_time", 7, "double", False, None),
                    ("camera_readout_done_time", 8, "double", False, None)],
    "Laser": [("name", 1, "int32", False, None), ("ri_return1", 2, "message", False, "RangeImage"),
              ("ri_return2", 3, "message", False, "RangeImage")],
    "Frame": [("context", 1, "message", False, "Context"), ("timestamp_micros", 2, "int64", False, None),
              ("pose", 3, "message", False, "Transform"), ("images", 4, "message", True, "CameraImage"),
              ("lasers", 5, "message", True, "Laser")],
}


def _build_classes() -> dict[str, type]:
    fdp = descriptor_pb2.FileDescriptorProto(name="sm4rt/waymo_dataset.proto", package=PACKAGE, syntax="proto2")
    F = descriptor_pb2.FieldDescriptorProto
    types = {"int32": F.TYPE_INT32, "int64": F.TYPE_INT64, "float": F.TYPE_FLOAT, "double": F.TYPE_DOUBLE,
             "string": F.TYPE_STRING, "bytes": F.TYPE_BYTES, "message": F.TYPE_MESSAGE}
    for name, fields in SCHEMA.items():
        msg = fdp.message_type.add(name=name)
        for fname, number, ftype, repeated, type_name in fields:
            fld = msg.field.add(name=fname, number=number, type=types[ftype],
                                label=F.LABEL_REPEATED if repeated else F.LABEL_OPTIONAL)
            if type_name:
                fld.type_name = f".{PACKAGE}.{type_name}"
            if fname == "data" and name in ("MatrixFloat", "MatrixInt32"):
                fld.options.packed = True  # dataset.proto: [packed = true]
    pool = descriptor_pool.DescriptorPool()
    pool.Add(fdp)
    return {name: message_factory.GetMessageClass(pool.FindMessageTypeByName(f"{PACKAGE}.{name}")) for name in SCHEMA}


CLASSES = _build_classes()
Frame = CLASSES["Frame"]
MatrixFloat, MatrixFloatPacked, MatrixInt32 = CLASSES["MatrixFloat"], CLASSES["MatrixFloatPacked"], CLASSES["MatrixInt32"]


def matrix(compressed: bytes, what: str) -> np.ndarray:
    """A zlib-compressed serialized MatrixFloat as an array of its `shape.dims` (row-major)."""
    try:
        raw = zlib.decompress(compressed)
        m = MatrixFloatPacked.FromString(raw)
    except (zlib.error, message.DecodeError) as exc:
        raise wl.WaymoError(f"{what}: not a zlib-compressed MatrixFloat ({exc})") from None
    dims = tuple(m.shape.dims)
    if len(m.data) == 4 * int(np.prod(dims or (0,))):
        data = np.frombuffer(m.data, "<f4")
    else:  # written unpacked or in several packed runs: protobuf's own (slow) repeated field
        data = np.array(MatrixFloat.FromString(raw).data, np.float32)
    if not dims or int(np.prod(dims)) != data.size:
        raise wl.WaymoError(f"{what}: {data.size} values for shape {dims}")
    return data.reshape(dims)


def matrix_int32(compressed: bytes, what: str) -> np.ndarray:
    """A zlib-compressed serialized MatrixInt32 (camera projections: packed varints, so protobuf's
    own repeated field, read once per scene for the projection check)."""
    try:
        m = MatrixInt32.FromString(zlib.decompress(compressed))
    except (zlib.error, message.DecodeError) as exc:
        raise wl.WaymoError(f"{what}: not a zlib-compressed MatrixInt32 ({exc})") from None
    dims, data = tuple(m.shape.dims), np.array(m.data, np.int32)
    if not dims or int(np.prod(dims)) != data.size:
        raise wl.WaymoError(f"{what}: {data.size} values for shape {dims}")
    return data.reshape(dims)


def segment_of(context, name: str) -> wl.Segment:
    cams = {}
    for c in context.camera_calibrations:
        if len(c.intrinsic) != 9:
            raise wl.WaymoError(f"camera {c.name}: {len(c.intrinsic)} intrinsic values, expected 9")
        cams[c.name] = wl.CameraCalibration(c.name, np.array(c.intrinsic, np.float64),
                                            wl.transform(c.extrinsic.transform, f"camera {c.name} extrinsic"),
                                            c.width, c.height, c.rolling_shutter_direction)
    lasers = {c.name: wl.LaserCalibration(c.name, wl.transform(c.extrinsic.transform, f"laser {c.name} extrinsic"),
                                          np.array(c.beam_inclinations, np.float64) if len(c.beam_inclinations) else None,
                                          c.beam_inclination_min, c.beam_inclination_max)
              for c in context.laser_calibrations}
    return wl.Segment(context.name or name, cams, lasers)


def shot_of(image) -> wl.CameraShot:
    v = image.velocity
    return wl.CameraShot(image.name, image.image, wl.transform(image.pose.transform, f"camera {image.name} pose"),
                         np.array([v.v_x, v.v_y, v.v_z, v.w_x, v.w_y, v.w_z], np.float64), image.pose_timestamp,
                         image.shutter, image.camera_trigger_time, image.camera_readout_done_time)


def scans_of(frame) -> Iterator[wl.LaserScan]:
    for laser in frame.lasers:
        returns = [matrix(r.range_image_compressed, f"laser {laser.name} return {i + 1}")
                   for i, r in enumerate((laser.ri_return1, laser.ri_return2)) if r.range_image_compressed]
        pose = None
        if laser.name == wl.LASER_TOP and laser.ri_return1.range_image_pose_compressed:
            pose = matrix(laser.ri_return1.range_image_pose_compressed, "TOP range image pose")
        yield wl.LaserScan(laser.name, returns, pose)


def read_segment(path: Path, cameras: list[int]) -> SegmentCameras:
    """The wanted cameras of one segment file, every record read and every range image decoded once."""
    seg, early = None, []  # early: bad records before the first Frame (which gives the calibrations)
    for rec in tfrecord.iter_records(path, errors="report"):
        try:
            if rec.error is not None:
                raise wl.WaymoError(str(rec.error))
            frame = Frame.FromString(rec.data)
        except (wl.WaymoError, message.DecodeError) as exc:
            reason = str(exc) if rec.error is not None else f"{path}, record {rec.index}: not a Frame ({exc})"
            if seg is None:
                early.append(reason)
            else:
                seg.drop(None, "unreadable_record", reason)
            continue
        if seg is None:
            if not frame.context.camera_calibrations:
                raise wl.WaymoError(f"{path.name}: record {rec.index} has no camera calibrations in its context")
            seg = SegmentCameras(segment_of(frame.context, path.stem), cameras)
            for reason in early:
                seg.drop(None, "unreadable_record", reason)
        if not seg.builders:
            break  # every wanted camera has failed already (no calibration)
        ts = int(frame.timestamp_micros)
        try:
            pose = wl.transform(frame.pose.transform, "frame pose") if len(frame.pose.transform) else None
        except wl.WaymoError as exc:
            seg.drop(ts, "bad_pose", str(exc))
            continue
        kept = []
        for cam, builder in seg.builders.items():
            try:
                shot = next((shot_of(im) for im in frame.images if im.name == cam), None)  # by name, not position
            except wl.WaymoError as exc:
                builder.drop(ts, "bad_pose", str(exc))
                continue
            if builder.add_frame(ts, pose, shot):
                kept.append(builder)
        if not kept:
            continue
        try:
            scans = list(scans_of(frame))
        except wl.WaymoError as exc:
            for builder in kept:
                builder.drop(ts, "bad_lidar", str(exc))
            continue
        checking = [b for b in kept if b.wants_projection_check(ts)]
        for scan, laser in zip(scans, frame.lasers):
            seg.add_scan(ts, scan)
            if checking and laser.ri_return1.camera_projection_compressed:
                try:
                    cp = matrix_int32(laser.ri_return1.camera_projection_compressed, f"laser {laser.name} projection")
                except wl.WaymoError as exc:
                    for builder in checking:
                        builder.projection = {"error": str(exc)}
                    continue
                first = wl.LaserScan(scan.name, scan.returns[:1], scan.pixel_pose)
                for builder in checking:
                    builder.check_projection(ts, first, [cp])
    if seg is None:
        raise wl.WaymoError(f"{path.name}: no readable Frame record" + (f" ({early[0]})" if early else ""))
    return seg
