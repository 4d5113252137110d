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
a `.traj` pose is world-to-camera (CUT3R's `r_w_to_p`) and is inverted; each frame takes the
trajectory sample nearest its timestamp (within `max_time_offset_s`, else the frame is dropped and
counted in meta); raw frames are turned upright from `sky_direction` (Up: as is, Left: 90 deg
clockwise, Down: 180, Right: 90 deg counter-clockwise), with intrinsics and poses turned with them
(`static_windows.rotate_upright`); the principal point is taken as OpenCV pixel centres.
"""
from __future__ import annotations

import csv
import re
from pathlib import Path
from typing import Iterator

import numpy as np
from scipy.spatial.transform import Rotation

from .. import geometry as geo
from ..shards import Sample
from ..static_windows import (StaticOptions, first_image_hw, image_loaders, iter_static_samples,
                              read_scene_metadata,
                              millimetre_png, rotate_upright)
from ..windows import TrackScene
from .base import SceneError, SceneRef, sanitise_key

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


class ARKitScenesSource:
    """`dataset=arkitscenes`."""

    name = "arkitscenes"

    def __init__(self, root: str | Path, options: StaticOptions, layout: str = "raw",
                 splits: list[str] | None = None, max_time_offset_s: float = 0.05, default_sky: str | None = None):
        if layout not in ("raw", "preprocessed"):
            raise ValueError(f"dataset.layout must be raw or preprocessed, got {layout!r}")
        self.root, self.options, self.layout, self.splits = Path(root), options, layout, splits
        self.max_offset = float(max_time_offset_s)
        self.default_sky = default_sky

    def list_scenes(self) -> list[SceneRef]:
        if not self.root.is_dir():
            raise FileNotFoundError(f"dataset root {self.root} is not a folder")
        marker = "lowres_wide" if self.layout == "raw" else "vga_wide"
        refs = []
        for folder in sorted(self.root.glob(f"*/{marker}")) + sorted(self.root.glob(f"*/*/{marker}")):
            video = folder.parent
            rel = video.relative_to(self.root).parts
            split = SPLITS.get(rel[0], rel[0].lower()) if len(rel) > 1 else "train"
            refs.append(SceneRef(sanitise_key(video.name), split, str(video)))
        refs.sort(key=lambda r: (r.split, r.scene_id))
        return [r for r in refs if not self.splits or r.split in self.splits]

    def read_scene(self, ref: SceneRef) -> TrackScene:
        video = Path(ref.location)
        return self._raw(ref, video) if self.layout == "raw" else self._preprocessed(ref, video)

    def _raw(self, ref: SceneRef, video: Path) -> TrackScene:
        sky = read_sky_directions(self.root).get(video.name, self.default_sky)
        if sky not in SKY_TURNS_CW:
            raise SceneError(f"sky_direction {sky!r} for video {video.name} (metadata.csv), expected one of "
                             f"{sorted(SKY_TURNS_CW)}; set dataset.default_sky to read videos without one")
        turns = SKY_TURNS_CW[sky]
        traj_path = video / "lowres_wide.traj"
        if not traj_path.exists():
            raise SceneError("lowres_wide.traj is missing")
        traj_ts, traj_w2c = read_traj(traj_path)
        regex = re.compile(rf"^{re.escape(video.name)}_(\d+(?:\.\d+)?)\.png$")
        stamped = sorted((float(m.group(1)), p) for p in (video / "lowres_wide").iterdir() if (m := regex.match(p.name)))
        if not stamped:
            raise SceneError(f"lowres_wide/ has no {video.name}_<timestamp>.png frames")
        rgb_files, depth_files, ks, poses, stamps, dropped = [], [], [], [], [], []
        hw = None
        for ts, rgb in stamped:
            nearest = int(np.argmin(np.abs(traj_ts - ts)))
            if abs(traj_ts[nearest] - ts) > self.max_offset:
                dropped.append(ts)
                continue
            depth = video / "lowres_depth" / rgb.name
            pincam = video / "lowres_wide_intrinsics" / (rgb.stem + ".pincam")
            if not depth.exists() or not pincam.exists():
                raise SceneError(f"{rgb.name}: lowres_depth/{rgb.name} or lowres_wide_intrinsics/{pincam.name} missing")
            size, k = read_pincam(pincam)
            hw = hw or size
            if size != hw:
                raise SceneError(f"{pincam.name}: size {size[1]}x{size[0]}, the first frame's is {hw[1]}x{hw[0]}")
            ks.append(k)
            poses.append(geo.invert_se3(traj_w2c[nearest]))  # .traj is world-to-camera
            rgb_files.append(rgb)
            depth_files.append(depth)
            stamps.append(ts)
        if len(stamps) < max(2, len(stamped) // 2):
            raise SceneError(f"only {len(stamps)} of {len(stamped)} frames have a trajectory sample within "
                             f"{self.max_offset} s")
        if first_image_hw(rgb_files[0]) != hw:
            raise SceneError(f"{rgb_files[0].name} is not the {hw[1]}x{hw[0]} its .pincam says")
        k, c2w, up_hw = rotate_upright(np.stack(ks), np.stack(poses), hw, turns)
        load_rgb, load_depth = image_loaders(rgb_files, depth_files, millimetre_png, quarter_turns_cw=turns)
        return TrackScene(dataset=self.name, scene_id=ref.scene_id, split=ref.split, num_frames=len(stamps),
                          source_hw=up_hw, intrinsics=k, cam2world=c2w, load_rgb=load_rgb, load_depth=load_depth,
                          frame_ids=stamps, extra_meta={"source": {
                              "layout": "raw", "video_id": video.name, "sky_direction": sky,
                              "quarter_turns_cw": turns, "frames_without_pose": len(dropped)}})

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
