"""Waymo Open Perception v2 (`dataset.layout: v2`): `<root>/<split>/<component>/<segment>.parquet`,
read with pyarrow (no pandas, no waymo-open-dataset package).

Components and column names as the release's schemas name them
(waymo-research/waymo-open-dataset `src/waymo_open_dataset/v2/perception/{base,camera_image,context,
lidar,pose}.py` and `v2/column_types.py`: a component's fields are `[<Component>].<field>.<sub>`,
keys `key.<name>`; a Transform is 16 values of a row-major 4x4, published as float64 and in some
files as float32 (`fixed_size_list<float>[16]`); camera and laser names are int8 enums, accepted as
their enum names too):

- `camera_calibration`: `[CameraCalibrationComponent].intrinsic.{f_u,f_v,c_u,c_v,k1,k2,p1,p2,k3}`,
  `.extrinsic.transform` (camera -> vehicle), `.width`, `.height`, `.rolling_shutter_direction`;
- `lidar_calibration`: `[LiDARCalibrationComponent].extrinsic.transform`,
  `.beam_inclination.{min,max,values}`;
- `vehicle_pose`: `[VehiclePoseComponent].world_from_vehicle.transform` (the v1 Frame.pose);
- `camera_image`: `[CameraImageComponent].image` (JPEG), `.pose.transform`,
  `.velocity.linear_velocity.{x,y,z}`, `.velocity.angular_velocity.{x,y,z}`, `.pose_timestamp`,
  `.rolling_shutter_params.{shutter,camera_trigger_time,camera_readout_done_time}`;
- `lidar`: `[LiDARComponent].range_image_return{1,2}.{values,shape}` (uncompressed, [H,W,4]);
- `lidar_pose` (TOP only): `[LiDARPoseComponent].range_image_return1.{values,shape}` ([H,W,6]).

- `lidar_camera_projection` (optional here): `[LiDARCameraProjectionComponent].range_image_return1.
  {values,shape}` ([H,W,6]), the release's own projection of each return into the cameras. The
  depth comes from this reader's projection (waymo_lidar.py), as for v1; the release's is compared
  with it on the first frame (a calibration or convention error fails the scene).

Memory: camera images and LiDAR are streamed in record batches; only the wanted cameras' JPEG bytes
and each frame's sparse depth are kept. The TOP pixel poses are joined to the scans by timestamp from a
second stream, holding only rows that arrive before their scan (both files are written in frame order).
"""
from __future__ import annotations

from pathlib import Path
from typing import Iterator

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from . import waymo_lidar as wl
from .waymo_scene import SegmentCameras

COMPONENTS = ("camera_image", "camera_calibration", "lidar", "lidar_calibration", "lidar_pose", "vehicle_pose")
SEGMENT, TIMESTAMP, CAMERA, LASER = "key.segment_context_name", "key.frame_timestamp_micros", "key.camera_name", "key.laser_name"
CAM_CAL, LASER_CAL = "[CameraCalibrationComponent]", "[LiDARCalibrationComponent]"
IMAGE, LIDAR, LIDAR_POSE = "[CameraImageComponent]", "[LiDARComponent]", "[LiDARPoseComponent]"
PROJECTION = "[LiDARCameraProjectionComponent]"
VEHICLE_POSE = "[VehiclePoseComponent].world_from_vehicle.transform"
INTRINSIC = ("f_u", "f_v", "c_u", "c_v", "k1", "k2", "p1", "p2", "k3")
BATCH_ROWS = 8  # camera / lidar rows decoded at a time
BUFFER_BYTES = 1 << 20


def component_path(split_dir: Path, component: str, segment: str) -> Path:
    path = split_dir / component / f"{segment}.parquet"
    if not path.is_file():
        raise wl.WaymoError(f"component {component}: {path} is missing (a v2 segment needs {', '.join(COMPONENTS)})")
    return path


def _file(path: Path) -> pq.ParquetFile:
    try:
        # buffered page reads: a batch costs its pages, not its row group's whole column chunks
        # (a segment's lidar file is one or a few row groups of ~1 GB uncompressed)
        return pq.ParquetFile(path, buffer_size=BUFFER_BYTES, pre_buffer=False)
    except (OSError, pa.ArrowException) as exc:
        raise wl.WaymoError(f"{path.parent.name}/{path.name}: unreadable parquet ({exc})") from None


def _columns(pf: pq.ParquetFile, path: Path, wanted: list[str], optional: tuple[str, ...] = ()) -> list[str]:
    have = set(pf.schema_arrow.names)
    missing = [c for c in wanted if c not in have and c not in optional]
    if missing:
        raise wl.WaymoError(f"{path.parent.name}/{path.name}: missing column(s) {missing}")
    return [c for c in wanted if c in have]


def read_table(path: Path, wanted: list[str], optional: tuple[str, ...] = ()) -> dict[str, list]:
    pf = _file(path)
    cols = _columns(pf, path, wanted, optional)
    try:
        return pf.read(columns=cols).to_pydict()
    except (OSError, pa.ArrowException) as exc:
        raise wl.WaymoError(f"{path.parent.name}/{path.name}: unreadable parquet ({exc})") from None


def _value(column: pa.Array, i: int):
    """Row i of a column: None when null, a numpy array for a list (range images: never a Python
    list of a million floats), else the Python value."""
    scalar = column[i]
    if not scalar.is_valid:
        return None
    if pa.types.is_list(column.type) or pa.types.is_fixed_size_list(column.type) or pa.types.is_large_list(column.type):
        return scalar.values.to_numpy(zero_copy_only=False)
    return scalar.as_py()


def iter_rows(path: Path, wanted: list[str], optional: tuple[str, ...] = ()) -> Iterator[dict]:
    """The rows of a component file, `BATCH_ROWS` decoded at a time."""
    pf = _file(path)
    cols = _columns(pf, path, wanted, optional)
    try:
        for batch in pf.iter_batches(batch_size=BATCH_ROWS, columns=cols):
            columns = [batch.column(c) for c in cols]
            for i in range(batch.num_rows):
                yield {c: _value(col, i) for c, col in zip(cols, columns)}
    except (OSError, pa.ArrowException) as exc:
        raise wl.WaymoError(f"{path.parent.name}/{path.name}: unreadable parquet ({exc})") from None


def segment_of(split_dir: Path, segment: str) -> wl.Segment:
    cam = read_table(component_path(split_dir, "camera_calibration", segment),
                     [CAMERA] + [f"{CAM_CAL}.intrinsic.{k}" for k in INTRINSIC] +
                     [f"{CAM_CAL}.{k}" for k in ("extrinsic.transform", "width", "height", "rolling_shutter_direction")])
    cams = {}
    for i, raw in enumerate(cam[CAMERA]):
        name = wl.enum_value(raw, wl.CAMERA_NAMES, "camera")
        cams[name] = wl.CameraCalibration(
            name, np.array([cam[f"{CAM_CAL}.intrinsic.{k}"][i] for k in INTRINSIC], np.float64),
            wl.transform(cam[f"{CAM_CAL}.extrinsic.transform"][i], f"camera {name} extrinsic"),
            int(cam[f"{CAM_CAL}.width"][i]), int(cam[f"{CAM_CAL}.height"][i]),
            int(cam[f"{CAM_CAL}.rolling_shutter_direction"][i] or 0))
    values = f"{LASER_CAL}.beam_inclination.values"
    las = read_table(component_path(split_dir, "lidar_calibration", segment),
                     [LASER, f"{LASER_CAL}.extrinsic.transform", f"{LASER_CAL}.beam_inclination.min",
                      f"{LASER_CAL}.beam_inclination.max", values], optional=(values,))
    lasers = {}
    for i, raw in enumerate(las[LASER]):
        name = wl.enum_value(raw, wl.LASER_NAMES, "laser")
        listed = las.get(values, [None] * len(las[LASER]))[i]
        lasers[name] = wl.LaserCalibration(
            name, wl.transform(las[f"{LASER_CAL}.extrinsic.transform"][i], f"laser {name} extrinsic"),
            np.array(listed, np.float64) if listed is not None and len(listed) else None,
            float(las[f"{LASER_CAL}.beam_inclination.min"][i]), float(las[f"{LASER_CAL}.beam_inclination.max"][i]))
    return wl.Segment(segment, cams, lasers)


def _range_image(row: dict, prefix: str, what: str) -> np.ndarray | None:
    values, shape = row.get(f"{prefix}.values"), row.get(f"{prefix}.shape")
    if values is None:
        return None
    arr = np.asarray(values, np.float32)
    if shape is None or len(shape) != 3 or int(np.prod(shape)) != arr.size:  # [H, W, channels]
        raise wl.WaymoError(f"{what}: {arr.size} values for shape {shape}")
    return arr.reshape([int(s) for s in shape])


class _PixelPoses:
    """TOP pixel poses by timestamp, pulled from the lidar_pose stream as scans ask for them."""

    def __init__(self, path: Path):
        prefix = f"{LIDAR_POSE}.range_image_return1"
        self.rows = iter_rows(path, [TIMESTAMP, LASER, f"{prefix}.values", f"{prefix}.shape"])
        self.pending: dict[int, dict] = {}

    def get(self, ts: int) -> dict | None:
        while ts not in self.pending:
            row = next(self.rows, None)
            if row is None:
                return None
            if wl.enum_value(row[LASER], wl.LASER_NAMES, "laser") == wl.LASER_TOP:
                self.pending[int(row[TIMESTAMP])] = row
        return self.pending.pop(ts)


def read_segment(split_dir: Path, segment: str, cameras: list[int]) -> SegmentCameras:
    """The wanted cameras of one segment, each component file read and each range image decoded once."""
    seg = SegmentCameras(segment_of(split_dir, segment), cameras)
    if not seg.builders:
        return seg  # every wanted camera has failed already (no calibration)
    vp = read_table(component_path(split_dir, "vehicle_pose", segment), [TIMESTAMP, VEHICLE_POSE])
    frame_poses = dict(zip((int(t) for t in vp[TIMESTAMP]), vp[VEHICLE_POSE]))
    rs = f"{IMAGE}.rolling_shutter_params"
    image_cols = [TIMESTAMP, CAMERA, f"{IMAGE}.image", f"{IMAGE}.pose.transform", f"{IMAGE}.pose_timestamp",
                  *(f"{IMAGE}.velocity.linear_velocity.{a}" for a in "xyz"),
                  *(f"{IMAGE}.velocity.angular_velocity.{a}" for a in "xyz"),
                  f"{rs}.shutter", f"{rs}.camera_trigger_time", f"{rs}.camera_readout_done_time"]
    shots: dict[int, dict[int, wl.CameraShot]] = {cam: {} for cam in seg.builders}
    bad: dict[int, set[int]] = {cam: set() for cam in seg.builders}
    for row in iter_rows(component_path(split_dir, "camera_image", segment), image_cols):
        ts = int(row[TIMESTAMP])
        camera = wl.enum_value(row[CAMERA], wl.CAMERA_NAMES, "camera")
        for builder in seg.builders.values():
            if builder.camera != camera:
                builder.frames_seen.add(ts)
        if camera not in seg.builders:
            continue
        try:
            shots[camera][ts] = wl.CameraShot(
                camera, row[f"{IMAGE}.image"], wl.transform(row[f"{IMAGE}.pose.transform"], "camera image pose"),
                np.array([row[f"{IMAGE}.velocity.linear_velocity.{a}"] for a in "xyz"]
                         + [row[f"{IMAGE}.velocity.angular_velocity.{a}"] for a in "xyz"], np.float64),
                float(row[f"{IMAGE}.pose_timestamp"]), float(row[f"{rs}.shutter"]),
                float(row[f"{rs}.camera_trigger_time"]), float(row[f"{rs}.camera_readout_done_time"]))
        except (wl.WaymoError, TypeError) as exc:  # TypeError: a null field
            seg.builders[camera].drop(ts, "bad_image", f"camera_image row: {exc}")
            bad[camera].add(ts)
    for cam, builder in seg.builders.items():
        for ts in sorted((set(frame_poses) | set(shots[cam]) | builder.frames_seen) - bad[cam]):
            pose = frame_poses.get(ts)
            try:
                pose = None if pose is None else wl.transform(pose, "vehicle pose")
            except wl.WaymoError as exc:
                builder.drop(ts, "bad_pose", str(exc))
                continue
            builder.add_frame(ts, pose, shots[cam].get(ts))
    del shots  # the kept frames' shots are the builders' now
    projections = _release_projections(split_dir, segment, seg)
    poses = _PixelPoses(component_path(split_dir, "lidar_pose", segment))
    r1, r2 = f"{LIDAR}.range_image_return1", f"{LIDAR}.range_image_return2"
    for row in iter_rows(component_path(split_dir, "lidar", segment),
                         [TIMESTAMP, LASER, f"{r1}.values", f"{r1}.shape", f"{r2}.values", f"{r2}.shape"],
                         optional=(f"{r2}.values", f"{r2}.shape")):
        ts = int(row[TIMESTAMP])
        kept = seg.keeping(ts)
        if not kept:
            continue
        try:
            name = wl.enum_value(row[LASER], wl.LASER_NAMES, "laser")
            returns = [ri for i, p in enumerate((r1, r2))
                       if (ri := _range_image(row, p, f"laser {name} return {i + 1}")) is not None]
            pixel_pose = None
            if name == wl.LASER_TOP:
                pose_row = poses.get(ts)
                if pose_row is None:
                    raise wl.WaymoError("no lidar_pose row for the TOP laser")
                pixel_pose = _range_image(pose_row, f"{LIDAR_POSE}.range_image_return1", "TOP range image pose")
        except wl.WaymoError as exc:
            for builder in kept:
                builder.drop(ts, "bad_lidar", str(exc))
            continue
        seg.add_scan(ts, wl.LaserScan(name, returns, pixel_pose))
        if name in projections.get(ts, {}):
            first = wl.LaserScan(name, returns[:1], pixel_pose)
            for builder in kept:
                if builder.wants_projection_check(ts):
                    builder.check_projection(ts, first, [projections[ts][name]])
    return seg


def _release_projections(split_dir: Path, segment: str, seg: SegmentCameras) -> dict[int, dict[int, np.ndarray]]:
    """Each camera's first kept frame's `lidar_camera_projection` rows (first returns), by frame and
    laser (one row holds every camera's projection); {} when the component is not among the files
    (it is optional here: only the projection check reads it)."""
    path = split_dir / "lidar_camera_projection" / f"{segment}.parquet"
    if not path.is_file():
        return {}
    firsts: dict[int, list] = {}
    for builder in seg.builders.values():
        if builder.shots:
            builder.projection_frame = min(builder.shots)
            firsts.setdefault(builder.projection_frame, []).append(builder)
    if not firsts:
        return {}
    prefix = f"{PROJECTION}.range_image_return1"
    out: dict[int, dict[int, np.ndarray]] = {}
    for row in iter_rows(path, [TIMESTAMP, LASER, f"{prefix}.values", f"{prefix}.shape"]):
        ts = int(row[TIMESTAMP])
        if ts in firsts:
            try:
                laser = wl.enum_value(row[LASER], wl.LASER_NAMES, "laser")
                out.setdefault(ts, {})[laser] = _range_image(row, prefix, "camera projection")
            except wl.WaymoError as exc:
                for builder in firsts.pop(ts):
                    builder.projection = {"error": str(exc)}
                out.pop(ts, None)
        elif set(out) >= set(firsts):  # written in frame order: the frames' rows are behind us
            break
    return out
