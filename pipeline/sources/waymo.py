"""`dataset=waymo`: Waymo Open as released, or as DUSt3R/CUT3R's preprocess_waymo.py writes it.

`dataset.layout`: `v1` (`segment-*.tfrecord` Frame protos, waymo_v1.py), `v2` (the Perception v2
parquet components, waymo_v2.py), both with the LiDAR depth of waymo_lidar.py and the scene assembly
of waymo_scene.py; `preprocessed` (below); `auto` picks the one whose files are under the root
(tfrecords: v1; `<split>/camera_image/*.parquet`: v2; else preprocessed). Each camera of a segment is
one sequence (`<segment>_cam<k>`); `<root>/<split>/...` gives the split, else `train`. The cameras of
a v1/v2 segment are one task's (`shared_input`), read in one pass over the segment's files
(`convert_together`: each range image decoded once per frame, not once per camera); each is still
its own scene, report entry and failure.

Preprocessed layout under `dataset.root` (what SM4RT's depth_waymo.py reads): `<seq>/<frame:05d>_<cam>.jpg`,
`<frame:05d>_<cam>.exr` (float32 sparse LiDAR z in metres, 0 = no return) and `<frame:05d>_<cam>.npz`
{intrinsics (3,3), cam2world (4,4), distortion}. Each camera of a segment is one sequence
(`<seq>_cam<cam>`); `<root>/<split>/<seq>/` gives a split, else `train`.

Conventions converted here, once: CUT3R's `cam2world = car_to_world @ cam_to_car @ inv(axes)`
is already OpenCV (`pose_axes: opencv`); `pose_axes: waymo` reads poses still in Waymo's camera
frame (x forward, y left, z up) and converts them with `c2w @ inv(AXES)`, AXES = [[0,-1,0],[0,0,-1],
[1,0,0]] taking Waymo camera coordinates to OpenCV ones. Waymo's world is z up, so besides the
multi-view depth check every sequence passes the gravity guard (`static_windows.check_gravity`:
the OpenCV camera's y axis points down): poses left in the x-forward frame have a horizontal y
axis, which a side camera's depth alone cannot show. Depth is sparse: non-finite and
non-positive values become 0, and samples say `depth_kind: sparse`. The EXR files are read by the
small scanline decoder below (OpenCV's EXR codec is often built without OpenEXR, as it is here):
uncompressed, ZIPS and ZIP scanline files with HALF or FLOAT channels, which is what
`cv2.imwrite` writes for a float32 depth map.
"""
from __future__ import annotations

import re
import struct
import zlib
from itertools import groupby
from pathlib import Path
from typing import Iterator

import numpy as np

from ..shards import Sample
from ..static_windows import StaticOptions, iter_static_samples
from ..windows import TrackScene
from . import waymo_lidar, waymo_scene, waymo_v1, waymo_v2
from .base import SceneError, SceneRef, in_order, require_folder, sanitise_key
from .conversions import first_image_hw, image_loaders, load_npz

AXES = waymo_lidar.AXES
LAYOUTS = ("v1", "v2", "preprocessed", "auto")
FRAME = re.compile(r"^(\d+)_(\d+)\.jpg$")
WORLD_DOWN = np.array([0.0, 0.0, -1.0])  # Waymo's world (and vehicle) frame is z up: the gravity guard
EXR_MAGIC = 20000630
EXR_LINES = {0: 1, 2: 1, 3: 16}  # compression -> scanlines per chunk (NO, ZIPS, ZIP)
EXR_TYPES = {1: np.dtype("<f2"), 2: np.dtype("<f4"), 0: np.dtype("<u4")}


class ExrError(ValueError):
    pass


def _cstr(data: bytes, pos: int) -> tuple[str, int]:
    end = data.index(b"\0", pos)
    return data[pos:end].decode("latin-1"), end + 1


def read_exr(path: str | Path) -> np.ndarray:
    """(H,W) float32 of a single-part scanline EXR's depth channel (Z, Y, R or the only one)."""
    path = Path(path)
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise ExrError(f"{path.name}: {exc.strerror or exc}") from exc
    try:
        magic, version = struct.unpack_from("<ii", data, 0)
        if magic != EXR_MAGIC:
            raise ExrError(f"{path.name}: not an OpenEXR file")
        if version & 0x1A00:  # tiled (0x200), deep (0x800) or multi-part (0x1000)
            raise ExrError(f"{path.name}: tiled, deep or multi-part EXR is not supported")
        pos, attrs = 8, {}
        while data[pos] != 0:
            name, pos = _cstr(data, pos)
            kind, pos = _cstr(data, pos)
            (size,) = struct.unpack_from("<i", data, pos)
            attrs[name] = (kind, data[pos + 4: pos + 4 + size])
            pos += 4 + size
        pos += 1
        channels, cpos, raw = [], 0, attrs["channels"][1]
        while raw[cpos] != 0:
            cname, cpos = _cstr(raw, cpos)
            ptype, _, _, xs, ys = struct.unpack_from("<iB3sii", raw, cpos)
            cpos += 16
            if (xs, ys) != (1, 1):
                raise ExrError(f"{path.name}: subsampled channel {cname}")
            channels.append((cname, EXR_TYPES[ptype]))
        compression = attrs["compression"][1][0]
        x0, y0, x1, y1 = struct.unpack("<iiii", attrs["dataWindow"][1])
    except (struct.error, IndexError, KeyError, ValueError) as exc:
        if isinstance(exc, ExrError):
            raise
        raise ExrError(f"{path.name}: malformed EXR header ({exc})") from exc
    if compression not in EXR_LINES:
        raise ExrError(f"{path.name}: EXR compression {compression} not supported (only none, ZIPS, ZIP)")
    w, h = x1 - x0 + 1, y1 - y0 + 1
    per_chunk = EXR_LINES[compression]
    chunks = (h + per_chunk - 1) // per_chunk
    offsets = np.frombuffer(data, "<u8", chunks, pos)
    line_bytes = sum(w * dt.itemsize for _, dt in channels)
    planes = {name: np.empty((h, w), dt) for name, dt in channels}
    try:
        for off in offsets:
            y, size = struct.unpack_from("<ii", data, int(off))
            block = data[int(off) + 8: int(off) + 8 + size]
            rows = min(per_chunk, y1 - y + 1)
            expect = rows * line_bytes
            if compression and size < expect:  # stored raw when compression would not shrink it
                block = _unzip(block)
            if len(block) != expect:
                raise ExrError(f"{path.name}: chunk at line {y} has {len(block)} bytes, expected {expect}")
            buf = np.frombuffer(block, np.uint8).reshape(rows, line_bytes)
            col = 0
            for name, dt in channels:  # per line: each channel's row, channels in name order
                n = w * dt.itemsize
                planes[name][y - y0: y - y0 + rows] = buf[:, col:col + n].copy().view(dt).reshape(rows, w)
                col += n
    except (struct.error, zlib.error, ValueError) as exc:
        if isinstance(exc, ExrError):
            raise
        raise ExrError(f"{path.name}: truncated or corrupt EXR data ({exc})") from exc
    name = next((c for c in ("Z", "Y", "R") if c in planes), channels[0][0])
    return planes[name].astype(np.float32)


def _unzip(block: bytes) -> bytes:
    """OpenEXR's ZIP: zlib, then undo the byte predictor and the even/odd byte split."""
    t = np.frombuffer(zlib.decompress(block), np.uint8).astype(np.int64)
    t = (np.cumsum(np.r_[t[:1], t[1:] - 128]) & 0xFF).astype(np.uint8)
    half = (t.size + 1) // 2
    out = np.empty_like(t)
    out[0::2], out[1::2] = t[:half], t[half:]
    return out.tobytes()


def sparse_depth_exr(path) -> np.ndarray:
    try:
        depth = read_exr(path)
    except ExrError as exc:
        raise SceneError(str(exc)) from exc
    return np.where(np.isfinite(depth) & (depth > 0), depth, 0.0).astype(np.float32)


class WaymoSource:
    """`dataset=waymo`."""

    name = "waymo"

    def __init__(self, root: str | Path, options: StaticOptions, *, layout: str, splits: list[str] | None,
                 cameras: list[int], pose_axes: str):
        if layout not in LAYOUTS:
            raise ValueError(f"dataset.layout must be one of {', '.join(LAYOUTS)}, got {layout!r}")
        if pose_axes not in ("opencv", "waymo"):
            raise ValueError(f"dataset.pose_axes must be opencv or waymo, got {pose_axes!r}")
        self.root, self.options, self.splits, self.layout = Path(root), options, splits, layout
        self.cameras, self.pose_axes = tuple(int(c) for c in cameras), pose_axes
        self._detected: str | None = None

    def detect_layout(self) -> str:
        """`auto`: v1 where tfrecords are, v2 where parquet components are, else preprocessed."""
        if self.layout != "auto":
            return self.layout
        if self._detected is None:  # asked once per scene ref (shared_input): the root is looked at once
            if next(self.root.glob("*.tfrecord"), None) or next(self.root.glob("*/*.tfrecord"), None):
                self._detected = "v1"
            elif next(self.root.glob("*/camera_image/*.parquet"), None):
                self._detected = "v2"
            else:
                self._detected = "preprocessed"
        return self._detected

    def list_scenes(self) -> list[SceneRef]:
        require_folder(self.root)
        layout = self.detect_layout()
        if layout == "v1":  # <root>/[<split>/]segment-*.tfrecord
            refs = [SceneRef(sanitise_key(f"{p.stem}_cam{cam}"), self._split(p.parent), str(p), {"camera": cam})
                    for p in sorted(self.root.glob("*.tfrecord")) + sorted(self.root.glob("*/*.tfrecord"))
                    for cam in self.cameras]
        elif layout == "v2":  # <root>/<split>/<component>/<segment>.parquet
            refs = [SceneRef(sanitise_key(f"{p.stem}_cam{cam}"), p.parent.parent.name, str(p.parent.parent),
                             {"camera": cam, "segment": p.stem})
                    for p in sorted(self.root.glob("*/camera_image/*.parquet")) for cam in self.cameras]
        else:
            refs = self._preprocessed_scenes()
        return in_order(refs, self.splits)

    def _split(self, folder: Path) -> str:
        return folder.name if folder != self.root else "train"

    def _preprocessed_scenes(self) -> list[SceneRef]:
        refs = []
        seqs = {p.parent for p in self.root.glob("*/*.jpg")} | {p.parent for p in self.root.glob("*/*/*.jpg")}
        for seq in sorted(seqs):
            cams = sorted({int(m.group(2)) for p in seq.iterdir() if (m := FRAME.match(p.name))})
            rel = seq.relative_to(self.root).parts
            split = rel[0] if len(rel) > 1 else "train"
            for cam in cams:
                if cam in self.cameras:
                    refs.append(SceneRef(sanitise_key(f"{seq.name}_cam{cam}"), split, str(seq)))
        return refs

    def shared_input(self, ref: SceneRef) -> str | None:
        """The segment a release camera scene is read from: its cameras are converted in one task,
        from one pass over the segment (`convert_together`). CUT3R's layout: nothing shared."""
        if self.detect_layout() not in ("v1", "v2"):
            return None
        return f"{ref.location}:{ref.extra.get('segment', '')}"

    def convert_together(self, refs: list[SceneRef]) -> Iterator[tuple[SceneRef, Iterator[Sample]]]:
        """Each ref with its samples, in order. The cameras of a segment share one pass over its
        files (the LiDAR decoded once per frame), run when the first of them is converted; a
        broken segment fails each of them with its reason, a broken camera only itself."""
        for key, run in groupby(refs, self.shared_input):
            run = list(run)
            segment = _SegmentPass(self, run) if key is not None else None
            for ref in run:
                yield ref, self._samples(ref, segment)

    def _samples(self, ref: SceneRef, segment: "_SegmentPass | None") -> Iterator[Sample]:
        scene = segment.scene(ref) if segment is not None else self.read_scene(ref)
        yield from iter_static_samples(scene, self.options, world_down=WORLD_DOWN)

    def read_scene(self, ref: SceneRef) -> TrackScene:
        if self.detect_layout() in ("v1", "v2"):
            return _SegmentPass(self, [ref]).scene(ref)
        return self._preprocessed(ref)

    def _preprocessed(self, ref: SceneRef) -> TrackScene:
        seq = Path(ref.location)
        cam = _camera(ref)
        frames = sorted((int(m.group(1)), p) for p in seq.iterdir()
                        if (m := FRAME.match(p.name)) and int(m.group(2)) == cam)
        rgb_files, depth_files, ks, poses = [], [], [], []
        for _, rgb in frames:
            exr, npz = rgb.with_suffix(".exr"), rgb.with_suffix(".npz")
            if not exr.exists() or not npz.exists():
                raise SceneError(f"{rgb.name}: {exr.name} or {npz.name} is missing")
            data = load_npz(npz)
            if "intrinsics" not in data or "cam2world" not in data:
                raise SceneError(f"{npz.name}: needs intrinsics and cam2world, has {sorted(data)}")
            pose = np.asarray(data["cam2world"], np.float64).reshape(4, 4)
            poses.append(pose @ np.linalg.inv(AXES) if self.pose_axes == "waymo" else pose)
            ks.append(np.asarray(data["intrinsics"], np.float64).reshape(3, 3))
            rgb_files.append(rgb)
            depth_files.append(exr)
        load_rgb, load_depth = image_loaders(rgb_files, depth_files, sparse_depth_exr)
        return TrackScene(dataset=self.name, scene_id=ref.scene_id, split=ref.split, num_frames=len(frames),
                          source_hw=first_image_hw(rgb_files[0]), intrinsics=np.stack(ks), cam2world=np.stack(poses),
                          load_rgb=load_rgb, load_depth=load_depth, frame_ids=[f for f, _ in frames],
                          extra_meta={"depth_kind": "sparse", "source": {"layout": "preprocessed",
                                                                         "pose_axes": self.pose_axes,
                                                                         "segment": seq.name, "camera": cam}})

    def convert(self, ref: SceneRef) -> Iterator[Sample]:
        yield from self._samples(ref, None)


def _camera(ref: SceneRef) -> int:
    return int(ref.scene_id.rsplit("_cam", 1)[1])


class _SegmentPass:
    """The camera scenes of one release segment (v1 file, or v2 split folder and segment name), read
    in one pass when the first of them is asked for; each camera's builder is handed out once."""

    def __init__(self, source: WaymoSource, refs: list[SceneRef]):
        self.source, self.layout, self.ref = source, source.detect_layout(), refs[0]
        self.cameras = [_camera(r) for r in refs]
        self.cameras_of: waymo_scene.SegmentCameras | None = None
        self.failure: Exception | None = None

    def _read(self) -> waymo_scene.SegmentCameras:
        location = Path(self.ref.location)
        if self.layout == "v1":
            return waymo_v1.read_segment(location, self.cameras)
        segment = self.ref.extra.get("segment") or self.ref.scene_id.rsplit("_cam", 1)[0]
        return waymo_v2.read_segment(location, segment, self.cameras)

    def scene(self, ref: SceneRef) -> TrackScene:
        if self.cameras_of is None and self.failure is None:
            try:
                self.cameras_of = self._read()
            except (waymo_lidar.WaymoError, OSError) as exc:
                self.failure = SceneError(str(exc))
            except Exception as exc:  # a reader bug: each camera's scene fails with it (job.run_group)
                self.failure = exc
        if self.failure is not None:
            raise self.failure
        return self.cameras_of.take(_camera(ref)).scene(self.source.name, ref, self.layout)
