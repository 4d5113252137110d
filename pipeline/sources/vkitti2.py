"""Virtual KITTI 2: depth and cameras, and dense rigid motion of the cars from their poses.

Layouts under `dataset.root` (`dataset.layout`):
- `raw` (the release's tars extracted into one root):
  `SceneXX/<variation>/frames/rgb/Camera_{0,1}/rgb_%05d.jpg`, `frames/depth/Camera_{0,1}/depth_%05d.png`,
  and beside `frames/`: `extrinsic.txt`, `intrinsic.txt` (and for motion `pose.txt` plus
  `frames/instanceSegmentation/Camera_{0,1}/instancegt_%05d.png`);
- `preprocessed` (CUT3R's package): `SceneXX/<variation>/Camera_{0,1}/%05d_rgb.jpg`, `%05d_depth.png`,
  `%05d_cam.npz {camera_intrinsics, camera_pose}`.
Each camera of each variation is one sequence (`SceneXX_<variation>_Camera_N`).

Conventions converted here, once:
- depth PNGs are uint16 centimetres (/100 -> m); 65535 (655.35 m) is sky and 0 is no value, both
  become 0 (invalid), as does anything at or above `max_depth_m`;
- `extrinsic.txt` rows are `frame cameraID` + a row-major 4x4 world-to-camera (OpenCV axes),
  inverted to cam2world; `intrinsic.txt` rows are `frame cameraID fx fy cx cy` in pixels with
  the image centre at ((W-1)/2, (H-1)/2) (KITTI's 620.5 for W = 1242), taken as OpenCV pixel
  centres; the preprocessed `camera_pose` is already cam2world;
- `pose.txt` (columns read by header name) gives each object's pose in the camera of its row:
  translation `camera_space_{X,Y,Z}` and rotations `rotation_camera_space_{y,x,z}` (KITTI's ry about
  the camera y axis, then pitch and roll), composed as object-to-camera `T · Ry · Rx · Rz`
  (UNCONFIRMED for pitch/roll, which are near zero for cars; every window's motion is checked
  against the depth of later frames, so a wrong convention fails the scene). Object-to-world is
  `cam2world(t) · object-to-camera(t)`, and an instance's motion frame 0 -> t is
  `O(t) · O(0)^-1`, independent of where the object's origin sits. Instance PNG values are
  trackID + 1 (0 = background), palette indices or grey values.
"""
from __future__ import annotations

import re
from pathlib import Path
from typing import Iterator

import numpy as np
from PIL import Image

from common import geometry as geo
from common.cli import ConfigError
from common.image_files import ImageReadError, read_image

from ..shards import Sample
from ..static_windows import RigidMotion, StaticOptions, iter_static_samples
from ..windows import TrackScene
from .base import SceneError, SceneRef, require_folder, sanitise_key
from .conversions import image_loaders, load_npz

SKY_CODE = 65535
CM_PER_M = 100.0
POSE_COLUMNS = ("frame", "cameraID", "trackID", "camera_space_X", "camera_space_Y", "camera_space_Z",
                "rotation_camera_space_y", "rotation_camera_space_x", "rotation_camera_space_z")
STILL_TOLERANCE = 2e-3  # motions closer to identity than this (m, rad) are text round-off of a parked car


def depth_from_png(codes: np.ndarray, max_depth_m: float) -> np.ndarray:
    """uint16 centimetres -> metres; sky (65535), 0 and anything beyond max_depth_m -> 0."""
    z = codes.astype(np.float32) / np.float32(CM_PER_M)
    return np.where((codes > 0) & (codes < SKY_CODE) & (z < max_depth_m), z, 0.0).astype(np.float32)


def _numbered(folder: Path, prefix: str, suffix: str) -> dict[int, Path]:
    if not folder.is_dir():
        raise SceneError(f"{folder.name}/ is missing")
    regex = re.compile(rf"^{re.escape(prefix)}(\d+){re.escape(suffix)}$")
    return {int(m.group(1)): p for p in folder.iterdir() if (m := regex.match(p.name))}


def read_table(path: Path, min_columns: int) -> tuple[list[str], np.ndarray]:
    """A VKITTI2 text file: a header row of names, then rows of numbers."""
    try:
        lines = [ln.split() for ln in path.read_text().splitlines() if ln.strip()]
    except (OSError, UnicodeDecodeError) as exc:
        raise SceneError(f"{path.name}: unreadable ({exc})") from exc
    if not lines:
        raise SceneError(f"{path.name}: empty")
    header, rows = lines[0], lines[1:]
    try:
        values = np.array([[float(x) for x in row] for row in rows], np.float64)
    except ValueError as exc:
        raise SceneError(f"{path.name}: non-numeric value ({exc})") from exc
    if values.ndim != 2 or values.shape[0] == 0 or values.shape[1] < min_columns:
        raise SceneError(f"{path.name}: expected rows of at least {min_columns} numbers, got shape {values.shape}")
    return header, values


def per_frame(values: np.ndarray, camera: int, width: int, name: str) -> dict[int, np.ndarray]:
    rows = values[values[:, 1] == camera]
    if rows.shape[1] != width + 2:
        raise SceneError(f"{name}: rows have {rows.shape[1]} values, expected {width + 2}")
    return {int(r[0]): r[2:] for r in rows}


def read_instance_png(path: Path) -> np.ndarray:
    """Instance ids of a VKITTI2 instancegt PNG (palette indices or grey values)."""
    try:
        with Image.open(path) as im:
            if im.mode not in ("P", "L", "I", "I;16"):
                raise SceneError(f"{path.name}: instance PNG of mode {im.mode}, expected palette or grey")
            return np.array(im).astype(np.int64)
    except (OSError, SyntaxError) as exc:
        raise SceneError(f"{path.name}: {exc}") from exc


def object_to_camera(row: dict) -> np.ndarray:
    ry, rx, rz = row["rotation_camera_space_y"], row["rotation_camera_space_x"], row["rotation_camera_space_z"]
    rot = geo.Rotation.from_euler("YXZ", [ry, rx, rz]).as_matrix()  # intrinsic Y, X, Z = Ry @ Rx @ Rz
    return geo.se3(rot, [row["camera_space_X"], row["camera_space_Y"], row["camera_space_Z"]])


class VKitti2Source:
    """`dataset=vkitti2`."""

    name = "vkitti2"

    def __init__(self, root: str | Path, options: StaticOptions, *, layout: str, split: str,
                 splits: list[str] | None, cameras: list[int], variations: list[str] | None, rigid_motion: str,
                 max_depth_m: float):
        if layout not in ("raw", "preprocessed"):
            raise ValueError(f"dataset.layout must be raw or preprocessed, got {layout!r}")
        if rigid_motion not in ("auto", "off", "require"):
            raise ValueError(f"dataset.rigid_motion must be auto, off or require, got {rigid_motion!r}")
        if rigid_motion != "off" and options.rigid is None:
            raise ConfigError(f"dataset.rigid_motion={rigid_motion} needs the rigid_check: section "
                              "(conf/dataset/vkitti2.yaml)")
        self.root, self.options, self.layout = Path(root), options, layout
        self.split, self.splits = split, splits
        self.cameras = tuple(int(c) for c in cameras)
        self.variations = variations
        self.rigid_motion, self.max_depth_m = rigid_motion, float(max_depth_m)

    def list_scenes(self) -> list[SceneRef]:
        require_folder(self.root)
        pattern = "*/*/frames/rgb/Camera_*" if self.layout == "raw" else "*/*/Camera_*"
        refs = []
        for cam_dir in sorted(self.root.glob(pattern)):
            m = re.fullmatch(r"Camera_(\d+)", cam_dir.name)
            variation_dir = cam_dir.parents[2] if self.layout == "raw" else cam_dir.parent
            if not m or int(m.group(1)) not in self.cameras or not cam_dir.is_dir():
                continue
            if self.variations and variation_dir.name not in self.variations:
                continue
            scene_id = sanitise_key(f"{variation_dir.parent.name}_{variation_dir.name}_{cam_dir.name}")
            refs.append(SceneRef(scene_id, self.split, str(variation_dir), extra={"camera": int(m.group(1))}))
        return [r for r in refs if not self.splits or r.split in self.splits]

    # ----------------------------------------------------------------- reading

    def read_scene(self, ref: SceneRef) -> tuple[TrackScene, object]:
        var_dir = Path(ref.location)
        cam = int(re.search(r"Camera_(\d+)$", ref.scene_id).group(1))
        if self.layout == "raw":
            return self._read_raw(ref, var_dir, cam)
        return self._read_preprocessed(ref, var_dir, cam), None

    def _frames(self, rgb: dict[int, Path], depth: dict[int, Path]) -> list[int]:
        if not rgb:
            raise SceneError("no RGB frames")
        frames = sorted(rgb)
        missing = sorted(set(frames) - set(depth))
        if missing:
            raise SceneError(f"depth missing for frame(s) {missing[:5]}")
        return frames

    def _loaders(self, rgb_files: list[Path], depth_files: list[Path]):
        max_depth = self.max_depth_m
        return image_loaders(rgb_files, depth_files,
                             lambda path: depth_from_png(read_image(path, np.uint16, 1), max_depth))

    def _first_hw(self, path: Path) -> tuple[int, int]:
        try:
            return read_image(path, np.uint8, 3).shape[:2]
        except ImageReadError as exc:
            raise SceneError(str(exc)) from exc

    def _read_raw(self, ref: SceneRef, var_dir: Path, cam: int):
        frames_dir = var_dir / "frames"
        rgb = _numbered(frames_dir / "rgb" / f"Camera_{cam}", "rgb_", ".jpg")
        depth = _numbered(frames_dir / "depth" / f"Camera_{cam}", "depth_", ".png")
        frames = self._frames(rgb, depth)
        for name in ("extrinsic.txt", "intrinsic.txt"):
            if not (var_dir / name).exists():
                raise SceneError(f"{name} is missing")
        _, ext = read_table(var_dir / "extrinsic.txt", 18)
        _, intr = read_table(var_dir / "intrinsic.txt", 6)
        ext_by_frame = per_frame(ext, cam, 16, "extrinsic.txt")
        intr_by_frame = per_frame(intr, cam, 4, "intrinsic.txt")
        missing = [f for f in frames if f not in ext_by_frame or f not in intr_by_frame]
        if missing:
            raise SceneError(f"extrinsic.txt/intrinsic.txt have no camera {cam} row for frame(s) {missing[:5]}")
        w2c = np.stack([ext_by_frame[f].reshape(4, 4) for f in frames])
        if not np.allclose(w2c[:, 3], [0, 0, 0, 1], atol=1e-6):
            raise SceneError("extrinsic.txt: a 4x4 whose last row is not 0 0 0 1")
        c2w = geo.invert_se3(w2c)  # extrinsic.txt is world-to-camera
        fx, fy, cx, cy = np.stack([intr_by_frame[f] for f in frames]).T
        k = np.zeros((len(frames), 3, 3))
        k[:, 0, 0], k[:, 1, 1], k[:, 0, 2], k[:, 1, 2], k[:, 2, 2] = fx, fy, cx, cy, 1.0
        load_rgb, load_depth = self._loaders([rgb[f] for f in frames], [depth[f] for f in frames])
        scene = TrackScene(dataset=self.name, scene_id=ref.scene_id, split=ref.split, num_frames=len(frames),
                           source_hw=self._first_hw(rgb[frames[0]]), intrinsics=k, cam2world=c2w,
                           load_rgb=load_rgb, load_depth=load_depth, frame_ids=frames,
                           extra_meta={"source": {"layout": "raw", "scene": var_dir.parent.name,
                                                  "variation": var_dir.name, "camera": cam}})
        return scene, self._rigid(var_dir, cam, frames, c2w)

    def _read_preprocessed(self, ref: SceneRef, var_dir: Path, cam: int) -> TrackScene:
        seq = var_dir / f"Camera_{cam}"
        rgb = _numbered(seq, "", "_rgb.jpg")
        depth = _numbered(seq, "", "_depth.png")
        frames = self._frames(rgb, depth)
        ks, poses = [], []
        for f in frames:
            path = seq / f"{f:05d}_cam.npz"
            if not path.exists():
                raise SceneError(f"{path.name} is missing")
            data = load_npz(path)
            if "camera_intrinsics" not in data or "camera_pose" not in data:
                raise SceneError(f"{path.name}: needs camera_intrinsics and camera_pose, has {sorted(data)}")
            ks.append(np.asarray(data["camera_intrinsics"], np.float64).reshape(3, 3))
            poses.append(np.asarray(data["camera_pose"], np.float64).reshape(4, 4))  # already cam2world
        load_rgb, load_depth = self._loaders([rgb[f] for f in frames], [depth[f] for f in frames])
        return TrackScene(dataset=self.name, scene_id=ref.scene_id, split=ref.split, num_frames=len(frames),
                          source_hw=self._first_hw(rgb[frames[0]]), intrinsics=np.stack(ks),
                          cam2world=np.stack(poses), load_rgb=load_rgb, load_depth=load_depth, frame_ids=frames,
                          extra_meta={"source": {"layout": "preprocessed", "scene": var_dir.parent.name,
                                                 "variation": var_dir.name, "camera": cam}})

    # ----------------------------------------------------------------- rigid motion

    def _rigid(self, var_dir: Path, cam: int, frames: list[int], c2w: np.ndarray):
        pose_path = var_dir / "pose.txt"
        inst_dir = var_dir / "frames" / "instanceSegmentation" / f"Camera_{cam}"
        present = pose_path.exists() and inst_dir.is_dir()
        if self.rigid_motion == "off" or (not present and self.rigid_motion == "auto"):
            return None
        if not present:
            raise SceneError(f"rigid_motion=require but {'pose.txt' if not pose_path.exists() else inst_dir.name + '/'}"
                             " is missing")
        header, values = read_table(pose_path, len(POSE_COLUMNS))
        missing = [c for c in POSE_COLUMNS if c not in header]
        if missing or len(header) != values.shape[1]:
            raise SceneError(f"pose.txt: header lacks {missing} or does not match the rows ({len(header)} names, "
                             f"{values.shape[1]} values)")
        col = {name: header.index(name) for name in POSE_COLUMNS}
        frame_pos = {f: i for i, f in enumerate(frames)}
        world_pose: dict[int, dict[int, np.ndarray]] = {}  # trackID -> frame position -> object-to-world
        for row in values[values[:, col["cameraID"]] == cam]:
            pos = frame_pos.get(int(row[col["frame"]]))
            if pos is None:
                continue
            obj = object_to_camera({name: row[i] for name, i in col.items()})
            world_pose.setdefault(int(row[col["trackID"]]), {})[pos] = c2w[pos] @ obj
        inst_files = _numbered(inst_dir, "instancegt_", ".png")

        def rigid(window: np.ndarray) -> RigidMotion:
            f0 = frames[int(window[0])]
            if f0 not in inst_files:
                raise SceneError(f"instancegt_{f0:05d}.png is missing")
            raw = read_instance_png(inst_files[f0])
            track_ids = [int(v) - 1 for v in np.unique(raw) if v > 0]
            ids = np.zeros(raw.shape, np.int64)
            motions = [np.tile(np.eye(4), (len(window), 1, 1))]
            infos = []
            for track in track_ids:
                poses = world_pose.get(track, {})
                ids[raw == track + 1] = len(infos) + 1
                if int(window[0]) not in poses:
                    raise SceneError(f"instance {track} is in instancegt_{f0:05d}.png but pose.txt has no camera "
                                     f"{cam} pose for it at frame {f0}")
                known = sorted(p for p in poses if p in set(int(w) for w in window))
                o0_inv = geo.invert_se3(poses[int(window[0])])
                held = []
                m = np.empty((len(window), 4, 4))
                for t, pos in enumerate(window):
                    pos = int(pos)
                    if pos not in poses:  # out of view: hold the nearest known pose, flagged in meta
                        held.append(frames[pos])
                        pos = min(known, key=lambda p: abs(p - pos))
                    m[t] = poses[pos] @ o0_inv
                rot = np.array([geo.rotation_angle_deg(x[:3, :3]) for x in m])
                if np.abs(m[:, :3, 3]).max() < STILL_TOLERANCE and np.radians(rot).max() < STILL_TOLERANCE:
                    m[:] = np.eye(4)
                motions.append(m)
                infos.append({"track_id": track, "held_frames": held})
            return RigidMotion(ids, np.stack(motions, axis=1), infos)

        return rigid

    def convert(self, ref: SceneRef) -> Iterator[Sample]:
        scene, rigid = self.read_scene(ref)
        yield from iter_static_samples(scene, self.options, rigid)
