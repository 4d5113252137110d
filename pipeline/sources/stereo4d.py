"""Stereo4D as released: per-clip `.npz` annotations plus the rectified left-eye video.

Layout under `dataset.root` (the official `rectify.py` defaults):
  npz/<name>.npz or npz/<split>/<name>.npz
  processed/<name>/<name>-left_rectified.mp4   (or a folder `<name>-left_rectified/` of frame images)

Conventions converted here, once: `camera2world` (T,3,4) is already OpenCV camera-to-world of the
rectified left camera (padded to 4x4); intrinsics come from the 60 deg horizontal FoV and the
video's own size, fx = fy = W/2 / tan(hfov/2), with jaxcam's principal point (W/2, H/2) moved
half a pixel to OpenCV pixel centres (W/2 - 0.5, H/2 - 0.5). Tracks are the ragged encoding
(`track_lengths` per track, then `track_indices` / `track_coordinates` per observation, world
metres); a track is valid and visible exactly where it was observed. No depth is released: the
samples carry the sparse depth the tracks give (`meta["depth_kind"] = "sparse"`).
"""
from __future__ import annotations

from pathlib import Path
from typing import Iterator

import cv2
import numpy as np

from common.image_files import ImageReadError, read_image

from ..shards import Sample
from ..windows import TrackScene, TrackWindow, WindowOptions, iter_window_samples
from .base import SceneError, SceneRef
from . import conversions
from .video import VideoFrames

REQUIRED = ("timestamps", "camera2world", "track_lengths", "track_indices", "track_coordinates")
FRAME_SUFFIXES = (".png", ".jpg", ".jpeg")


def load_npz(path: Path) -> dict[str, np.ndarray]:
    """The clip's arrays, checked for the keys, shapes and values the conversion relies on."""
    arrays = conversions.load_npz(path)
    missing = [k for k in REQUIRED if k not in arrays]
    if missing:
        raise SceneError(f"{path.name}: missing key(s) {missing}")
    t = arrays["timestamps"].shape[0] if arrays["timestamps"].ndim == 1 else -1
    if t <= 0:
        raise SceneError(f"timestamps has shape {arrays['timestamps'].shape}, expected (T,) with T > 0")
    if arrays["camera2world"].shape != (t, 3, 4):
        raise SceneError(f"camera2world has shape {arrays['camera2world'].shape}, expected ({t}, 3, 4)")
    lengths, indices, coords = (arrays[k] for k in ("track_lengths", "track_indices", "track_coordinates"))
    if lengths.ndim != 1 or indices.ndim != 1 or coords.ndim != 2 or coords.shape[1] != 3:
        raise SceneError(f"ragged tracks have shapes {lengths.shape}, {indices.shape}, {coords.shape}; "
                         "expected (N,), (L,), (L,3)")
    if (lengths < 0).any() or int(lengths.sum()) != indices.shape[0] or indices.shape[0] != coords.shape[0]:
        raise SceneError(f"track_lengths sum to {int(lengths.sum())} but there are {indices.shape[0]} indices "
                         f"and {coords.shape[0]} coordinates")
    if indices.size and (indices.min() < 0 or indices.max() >= t):
        raise SceneError(f"track_indices range {int(indices.min())}..{int(indices.max())} outside 0..{t - 1}")
    for key in ("camera2world", "track_coordinates", "timestamps"):
        bad = ~np.isfinite(arrays[key].astype(np.float64))
        if bad.any():
            raise SceneError(f"{key} has {int(bad.sum())} non-finite values")
    if t > 1 and (np.diff(arrays["timestamps"].astype(np.float64)) <= 0).any():
        raise SceneError("timestamps are not strictly increasing")
    return arrays


class RaggedTracks:
    """Per-window dense tracks from the ragged encoding, without densifying the whole clip."""

    def __init__(self, arrays: dict, num_frames: int):
        lengths = arrays["track_lengths"].astype(np.int64)
        self.track_of = np.repeat(np.arange(lengths.size), lengths)
        self.frame_of = arrays["track_indices"].astype(np.int64)
        self.coords = arrays["track_coordinates"].astype(np.float64)
        self.num_frames = num_frames

    def __call__(self, frames: np.ndarray) -> TrackWindow:
        row = np.full(self.num_frames, -1)
        row[frames] = np.arange(len(frames))
        obs = row[self.frame_of] >= 0
        tracks, inverse = np.unique(self.track_of[obs], return_inverse=True)  # tracks seen in this window
        xyz = np.zeros((len(frames), tracks.size, 3))
        observed = np.zeros((len(frames), tracks.size), bool)
        xyz[row[self.frame_of[obs]], inverse] = self.coords[obs]
        observed[row[self.frame_of[obs]], inverse] = True
        return TrackWindow(xyz=xyz, valid=observed, vis=observed.copy(), ids=tracks)


class Stereo4DSource:
    """`dataset=stereo4d`."""

    name = "stereo4d"

    def __init__(self, root: str | Path, options: WindowOptions, *, splits: list[str] | None, hfov_deg: float,
                 default_split: str):
        self.root = Path(root)
        self.options = options
        self.splits = splits
        self.hfov_deg = hfov_deg
        self.default_split = default_split

    def list_scenes(self) -> list[SceneRef]:
        npz_root = self.root / "npz"
        if not npz_root.is_dir():
            raise FileNotFoundError(f"{npz_root} is not a folder (expected npz/<name>.npz or npz/<split>/<name>.npz)")
        refs = []
        for path in sorted(npz_root.rglob("*.npz")):
            rel = path.relative_to(npz_root).parts
            split = rel[0] if len(rel) > 1 else self.default_split
            refs.append(SceneRef(path.stem, split, str(path)))
        return [r for r in refs if not self.splits or r.split in self.splits]

    def video_path(self, name: str) -> Path:
        folder = self.root / "processed" / name
        mp4 = folder / f"{name}-left_rectified.mp4"
        frames = folder / f"{name}-left_rectified"
        if mp4.exists():
            return mp4
        if frames.is_dir():
            return frames
        raise SceneError(f"no rectified left video: neither {mp4.relative_to(self.root)} nor "
                         f"{frames.relative_to(self.root)}/ exists (run rectify.py)")

    def read_scene(self, ref: SceneRef) -> tuple[TrackScene, VideoFrames]:
        arrays = load_npz(Path(ref.location))
        t = arrays["timestamps"].shape[0]
        video = VideoFrames(self.video_path(ref.scene_id), t)
        h, w = video.hw
        f = w * 0.5 / np.tan(np.radians(self.hfov_deg) / 2)
        k = np.array([[f, 0.0, w / 2 - 0.5], [0.0, f, h / 2 - 0.5], [0.0, 0.0, 1.0]])
        c2w = np.tile(np.eye(4), (t, 1, 1))
        c2w[:, :3, :] = arrays["camera2world"].astype(np.float64)
        extra = {"depth_kind": "sparse", "source": {
            "video_id": str(arrays["video_id"]) if "video_id" in arrays else None,
            "hfov_deg": self.hfov_deg, "video": video.path.name,
            "fov_bounds": arrays["fov_bounds"].tolist() if "fov_bounds" in arrays else None}}
        scene = TrackScene(dataset=self.name, scene_id=ref.scene_id, split=ref.split, num_frames=t,
                           source_hw=(h, w), intrinsics=np.repeat(k[None], t, 0), cam2world=c2w,
                           load_rgb=video, load_depth=None, load_tracks=RaggedTracks(arrays, t),
                           frame_ids=[int(x) for x in arrays["timestamps"]], extra_meta=extra)
        return scene, video

    def convert(self, ref: SceneRef) -> Iterator[Sample]:
        scene, video = self.read_scene(ref)
        try:
            yield from iter_window_samples(scene, self.options)
        finally:
            video.close()
