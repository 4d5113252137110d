"""ARKitScenes: the raw release (lowres_wide + lowres_depth) and CUT3R's preprocessed package.

Layouts under `dataset.root` (`dataset.layout`); a first-level `Training`/`Validation`/`Test`
folder gives the split:
- `raw` (apple/ARKitScenes DATA.md): `<split>/<video_id>/lowres_wide/<video_id>_<ts>.png`,
  `lowres_depth/<video_id>_<ts>.png`, `lowres_wide_intrinsics/<video_id>_<ts>.pincam` (one line
  `width height fx fy cx cy`), `lowres_wide.traj` (lines `ts rx ry rz tx ty tz`, axis-angle in
  radians and metres), and `<root>/metadata.csv` with `video_id` and `sky_direction` columns;
- `preprocessed` (CUT3R): `<split>/<video_id>/vga_wide/<name>.jpg`, `lowres_depth/<name>.png` and
  `scene_metadata.npz` (or `new_scene_metadata.npz`) with `images`, `trajectories` (N,4,4)
  camera-to-world and `intrinsics` (N,6) = `[w, h, fx, fy, cx, cy]`, already rotated upright.

Conventions converted here, once: depth PNGs are uint16 millimetres (/1000 -> m, 0 = invalid);
a `.traj` pose is world-to-camera (CUT3R's `r_w_to_p`) and is inverted; the principal point is
taken as OpenCV pixel centres.

Frames between poses. `lowres_wide` runs at up to 60 fps while `lowres_wide.traj` is sampled at
10 Hz (Apple's maintainers, ARKitScenes issues), so most frames fall between two poses.
`dataset.pose_sync: interpolate` (default) evaluates the trajectory at each frame's timestamp
(`geometry.interpolate_poses`: slerp of the rotation, linear camera centre) and drops the frames
before the first or after the last pose (never extrapolated) or inside a gap longer than
`max_pose_gap_s` (tracking lost); `nearest` keeps only frames within `pose_tolerance_frames` frame
periods (median spacing of the frame timestamps) of a pose and gives them that pose. Either way
each drop is counted, and the counts are in the sample meta and in report.json (`report`).

Missing files per frame: Apple's release does not have every file for every frame. A frame
without its `lowres_depth` twin or without any `.pincam` is skipped and counted; a `.pincam`
named 1 ms off its frame is matched, as Apple's own loader does (threedod/benchmark_scripts/utils/
tenFpsDataLoader.py looks up `<ts>`, then `<ts - 0.001>`, `<ts + 0.001>`). A file that exists but
is broken fails the video with its name.

Upright turn. `metadata.csv`'s `sky_direction` is wrong for a share of videos (rerun's ARKitScenes
example and CUT3R derive it from the poses instead), so by default (`sky_from: poses`) it is
derived from the cameras: the trajectory's world is z-up, gravity (0, 0, -1) seen from the raw
camera points along +y (Up: as is), +x (Left: 90 deg clockwise), -y (Down: 180) or -x (Right: 90
deg counter-clockwise); the metadata's value is recorded next to it (`sky_direction_metadata`,
`sky_disagrees`). `sky_from: metadata` uses the csv (with `default_sky` for videos it lacks).
Intrinsics and poses are turned with the pixels (`conversions.rotate_upright`).
"""
from __future__ import annotations

import csv
import re
from pathlib import Path
from typing import Iterator

import numpy as np
from scipy.spatial.transform import Rotation

from common import geometry as geo

from ..shards import Sample
from ..static_windows import StaticOptions, iter_static_samples
from ..windows import TrackScene
from .base import SceneError, SceneRef, in_order, marked_scene_folders, require_folder, sanitise_key
from .conversions import first_image_hw, image_loaders, millimetre_png, read_scene_metadata, rotate_upright

SPLITS = {"Training": "train", "Validation": "validation", "Test": "test"}
SKY_TURNS_CW = {"Up": 0, "Left": 1, "Down": 2, "Right": 3}


def read_traj(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """(timestamps (N,), world-to-camera (N,4,4)) of a .traj file."""
    try:
        rows = np.array([[float(x) for x in ln.replace(",", " ").split()]
                         for ln in path.read_text().splitlines() if ln.strip()], np.float64)
    except (OSError, ValueError, UnicodeDecodeError) as exc:
        raise SceneError(f"{path.name}: unreadable ({exc})") from exc
    if rows.ndim != 2 or rows.shape[0] == 0 or rows.shape[1] != 7:
        raise SceneError(f"{path.name}: expected lines of 7 numbers (ts, axis-angle, translation), got {rows.shape}")
    return rows[:, 0], geo.se3(Rotation.from_rotvec(rows[:, 1:4]).as_matrix(), rows[:, 4:7])


def read_pincam(path: Path) -> tuple[tuple[int, int], np.ndarray]:
    try:
        w, h, fx, fy, cx, cy = (float(x) for x in path.read_text().split())
    except (OSError, ValueError) as exc:
        raise SceneError(f"{path.name}: expected 'width height fx fy cx cy' ({exc})") from exc
    return (int(h), int(w)), np.array([[fx, 0, cx], [0, fy, cy], [0, 0, 1.0]])


def read_sky_directions(root: Path) -> dict[str, str]:
    path = root / "metadata.csv"
    if not path.exists():
        return {}
    with open(path, newline="") as f:
        return {row["video_id"]: row.get("sky_direction", "Up") for row in csv.DictReader(f) if "video_id" in row}


# Gravity seen from the raw camera -> the sky direction of its image (see the module docstring).
GRAVITY_SKY = {(1, 1): "Up", (0, 1): "Left", (1, -1): "Down", (0, -1): "Right"}  # (axis, sign)
WORLD_DOWN = np.array([0.0, 0.0, -1.0])  # the .traj world is z-up


def sky_from_poses(c2w: np.ndarray, min_in_plane: float = 0.3) -> str | None:
    """The sky direction of raw frames from their camera-to-world poses, or None when gravity is
    mostly along the optical axis (a camera looking straight up or down)."""
    g = np.einsum("nji,j->ni", c2w[:, :3, :3], WORLD_DOWN).mean(0)  # R^T down, averaged
    if np.hypot(g[0], g[1]) < min_in_plane:
        return None
    axis = int(abs(g[1]) >= abs(g[0]))
    return GRAVITY_SKY[(axis, int(np.sign(g[axis])))]


def find_pincam(folder: Path, video: str, ts: str) -> tuple[Path | None, bool]:
    """The frame's .pincam, or one named 1 ms off (Apple's tenFpsDataLoader.py does the same);
    (path or None, whether it was off)."""
    exact = folder / f"{video}_{ts}.pincam"
    if exact.exists():
        return exact, False
    for off in (-0.001, 0.001):
        near = folder / f"{video}_{float(ts) + off:.3f}.pincam"
        if near.exists():
            return near, True
    return None, False


POSE_SYNC = ("interpolate", "nearest")
SKY_FROM = ("poses", "metadata")


class ARKitScenesSource:
    """`dataset=arkitscenes`."""

    name = "arkitscenes"

    def __init__(self, root: str | Path, options: StaticOptions, *, layout: str, splits: list[str] | None,
                 pose_sync: str, pose_tolerance_frames: float, max_pose_gap_s: float, sky_from: str,
                 default_sky: str | None):
        if layout not in ("raw", "preprocessed"):
            raise ValueError(f"dataset.layout must be raw or preprocessed, got {layout!r}")
        if pose_sync not in POSE_SYNC:
            raise ValueError(f"dataset.pose_sync must be one of {POSE_SYNC}, got {pose_sync!r}")
        if sky_from not in SKY_FROM:
            raise ValueError(f"dataset.sky_from must be one of {SKY_FROM}, got {sky_from!r}")
        if not pose_tolerance_frames > 0 or not max_pose_gap_s > 0:
            raise ValueError("dataset.pose_tolerance_frames and dataset.max_pose_gap_s must be positive")
        self.root, self.options, self.layout, self.splits = Path(root), options, layout, splits
        self.pose_sync, self.tolerance_frames, self.max_gap = pose_sync, float(pose_tolerance_frames), float(max_pose_gap_s)
        self.sky_from, self.default_sky = sky_from, default_sky
        self.moved = "interpolated" if pose_sync == "interpolate" else "nearest_pose"  # report key

    def list_scenes(self) -> list[SceneRef]:
        require_folder(self.root)
        marker = "lowres_wide" if self.layout == "raw" else "vga_wide"
        refs = []
        for split_dir, folder in marked_scene_folders(self.root, marker):
            video = folder.parent
            split = SPLITS.get(split_dir, split_dir.lower()) if split_dir else "train"
            refs.append(SceneRef(sanitise_key(video.name), split, str(video)))
        return in_order(refs, self.splits)

    def read_scene(self, ref: SceneRef) -> TrackScene:
        video = Path(ref.location)
        return self._raw(ref, video) if self.layout == "raw" else self._preprocessed(ref, video)

    def frame_poses(self, traj_ts: np.ndarray, traj_c2w: np.ndarray, frame_ts: np.ndarray):
        """(poses (F,4,4), kept (F,), at a pose (F,)) of frames at `frame_ts` under `pose_sync`."""
        period = float(np.median(np.diff(frame_ts)))
        nearest = np.abs(frame_ts[:, None] - traj_ts[None]).argmin(1)
        at_pose = np.abs(traj_ts[nearest] - frame_ts) <= 1e-6
        if self.pose_sync == "nearest":
            kept = np.abs(traj_ts[nearest] - frame_ts) <= self.tolerance_frames * period
            return traj_c2w[nearest], kept, at_pose
        poses, kept = geo.interpolate_poses(traj_ts, traj_c2w, frame_ts, max_gap=self.max_gap)
        return poses, kept, at_pose & kept

    def _raw(self, ref: SceneRef, video: Path) -> TrackScene:
        traj_path = video / "lowres_wide.traj"
        if not traj_path.exists():
            raise SceneError("lowres_wide.traj is missing")
        traj_ts, traj_w2c = read_traj(traj_path)
        traj_ts, first = np.unique(traj_ts, return_index=True)  # sorted; a repeated timestamp keeps its first pose
        traj_c2w = geo.invert_se3(traj_w2c[first])  # .traj is world-to-camera
        regex = re.compile(rf"^{re.escape(video.name)}_(\d+(?:\.\d+)?)\.png$")
        stamped = sorted((float(m.group(1)), m.group(1), p)
                         for p in (video / "lowres_wide").iterdir() if (m := regex.match(p.name)))
        if len(stamped) < 2:
            raise SceneError(f"lowres_wide/ has {len(stamped)} {video.name}_<timestamp>.png frame(s), need 2")
        frame_ts = np.array([t for t, _, _ in stamped])
        poses, kept, at_pose = self.frame_poses(traj_ts, traj_c2w, frame_ts)
        counts = {"frames": len(stamped), "pose_sync": self.pose_sync, "at_pose": 0, self.moved: 0,
                  "dropped_without_pose": int((~kept).sum()), "missing_depth": 0, "missing_intrinsics": 0,
                  "intrinsics_1ms_off": 0}
        rgb_files, depth_files, ks, c2w, stamps = [], [], [], [], []
        hw = None
        for i, (ts, ts_name, rgb) in enumerate(stamped):
            if not kept[i]:
                continue
            depth = video / "lowres_depth" / rgb.name
            pincam, off = find_pincam(video / "lowres_wide_intrinsics", video.name, ts_name)
            if not depth.exists() or pincam is None:
                counts["missing_depth" if not depth.exists() else "missing_intrinsics"] += 1
                continue
            counts["intrinsics_1ms_off"] += off
            size, k = read_pincam(pincam)
            hw = hw or size
            if size != hw:
                raise SceneError(f"{pincam.name}: size {size[1]}x{size[0]}, the first frame's is {hw[1]}x{hw[0]}")
            counts["at_pose" if at_pose[i] else self.moved] += 1
            ks.append(k)
            c2w.append(poses[i])
            rgb_files.append(rgb)
            depth_files.append(depth)
            stamps.append(ts)
        counts["kept"] = len(stamps)
        if not stamps:
            raise SceneError(f"no frame of {len(stamped)} has a pose and its files ({counts})")
        if first_image_hw(rgb_files[0]) != hw:
            raise SceneError(f"{rgb_files[0].name} is not the {hw[1]}x{hw[0]} its .pincam says")
        c2w = np.stack(c2w)
        sky_meta = read_sky_directions(self.root).get(video.name)
        derived = sky_from_poses(c2w)
        sky = derived if self.sky_from == "poses" else (sky_meta or self.default_sky)
        if sky is None and self.sky_from == "poses":
            sky = sky_meta or self.default_sky  # gravity along the optical axis: the csv decides
        if sky not in SKY_TURNS_CW:
            raise SceneError(f"sky_direction {sky!r} for video {video.name} (sky_from={self.sky_from}; poses say "
                             f"{derived!r}, metadata.csv {sky_meta!r}), expected one of {sorted(SKY_TURNS_CW)}; "
                             "set dataset.default_sky to read videos without one")
        counts.update(sky_direction=sky, sky_from_poses=derived, sky_direction_metadata=sky_meta,
                      sky_disagrees=bool(sky_meta is not None and derived is not None and sky_meta != derived))
        turns = SKY_TURNS_CW[sky]
        k, c2w, up_hw = rotate_upright(np.stack(ks), c2w, hw, turns)
        load_rgb, load_depth = image_loaders(rgb_files, depth_files, millimetre_png, quarter_turns_cw=turns)
        return TrackScene(dataset=self.name, scene_id=ref.scene_id, split=ref.split, num_frames=len(stamps),
                          source_hw=up_hw, intrinsics=k, cam2world=c2w, load_rgb=load_rgb, load_depth=load_depth,
                          frame_ids=stamps, extra_meta={"report": counts, "source": {
                              "layout": "raw", "video_id": video.name, "sky_direction": sky,
                              "sky_from": self.sky_from, "quarter_turns_cw": turns}})

    def _preprocessed(self, ref: SceneRef, video: Path) -> TrackScene:
        meta, meta_name = read_scene_metadata(video, (6,))
        order = np.argsort([str(x) for x in meta["images"]], kind="stable")
        rgb_files, depth_files = [], []
        for i in order:
            stem = Path(str(meta["images"][i])).stem
            rgb, depth = video / "vga_wide" / f"{stem}.jpg", video / "lowres_depth" / f"{stem}.png"
            if not rgb.exists() or not depth.exists():
                raise SceneError(f"{meta_name} lists {stem} but vga_wide/{stem}.jpg or lowres_depth/{stem}.png is missing")
            rgb_files.append(rgb)
            depth_files.append(depth)
        intr = meta["intrinsics"][order].astype(np.float64)
        k = np.zeros((len(order), 3, 3))
        k[:, 0, 0], k[:, 1, 1], k[:, 0, 2], k[:, 1, 2], k[:, 2, 2] = intr[:, 2], intr[:, 3], intr[:, 4], intr[:, 5], 1
        hw = first_image_hw(rgb_files[0])
        if (int(intr[0, 1]), int(intr[0, 0])) != hw:
            raise SceneError(f"intrinsics say {int(intr[0, 0])}x{int(intr[0, 1])}, {rgb_files[0].name} is {hw[1]}x{hw[0]}")
        load_rgb, load_depth = image_loaders(rgb_files, depth_files, millimetre_png)
        return TrackScene(dataset=self.name, scene_id=ref.scene_id, split=ref.split, num_frames=len(order),
                          source_hw=hw, intrinsics=k, cam2world=meta["trajectories"][order].astype(np.float64),
                          load_rgb=load_rgb, load_depth=load_depth, frame_ids=[p.stem for p in rgb_files],
                          extra_meta={"source": {"layout": "preprocessed", "metadata": meta_name,
                                                 "video_id": video.name}})

    def convert(self, ref: SceneRef) -> Iterator[Sample]:
        yield from iter_static_samples(self.read_scene(ref), self.options)
