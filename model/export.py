"""Predictions as files for people and viewers: a video of frames and PLY point clouds.

(The Foxglove scene is ``model/export_mcap.py``.)
"""

from __future__ import annotations

import sys
import itertools
from pathlib import Path
from typing import Callable, Iterable, Sequence

import numpy as np


def write_video(frames: Sequence[np.ndarray] | Callable[[], Iterable[np.ndarray]], path_stem: Path, fps: float,
                kind: str = "mp4") -> Path:
    """MP4 (OpenCV mp4v) or GIF (Pillow); falls back to GIF when the MP4 writer cannot open.
    ``frames``: a list, or a function drawing them one at a time (called again for the GIF
    fallback): an MP4 is then written frame by frame (a GIF is assembled whole by Pillow)."""
    import cv2

    draw = frames if callable(frames) else (lambda: frames)
    frames = iter(draw())
    first = next(frames)
    frames = itertools.chain([first], frames)
    if kind == "mp4":
        path = path_stem.with_suffix(".mp4")
        h, w = first.shape[:2]
        writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), float(fps), (w, h))
        if writer.isOpened():
            for f in frames:
                writer.write(cv2.cvtColor(f, cv2.COLOR_RGB2BGR))
            writer.release()
            if path.exists() and path.stat().st_size > 0:
                return path
            frames = iter(draw())  # the frames were used up by the failed writer
        writer.release()
        print(f"warning: the MP4 writer could not write {path}; writing a GIF instead", file=sys.stderr)
    from PIL import Image

    path = path_stem.with_suffix(".gif")
    imgs = (Image.fromarray(f) for f in frames)
    next(imgs).save(path, save_all=True, append_images=imgs, duration=int(round(1000 / fps)), loop=0)
    return path


def write_ply(path: Path, points: np.ndarray, colors: np.ndarray) -> int:
    """Binary little-endian PLY with float xyz and uchar rgb; non-finite points are dropped."""
    ok = np.isfinite(points).all(axis=1)
    rec = np.empty(int(ok.sum()), dtype=[("x", "<f4"), ("y", "<f4"), ("z", "<f4"),
                                         ("red", "u1"), ("green", "u1"), ("blue", "u1")])
    rec["x"], rec["y"], rec["z"] = points[ok, 0], points[ok, 1], points[ok, 2]
    rec["red"], rec["green"], rec["blue"] = colors[ok, 0], colors[ok, 1], colors[ok, 2]
    header = ("ply\nformat binary_little_endian 1.0\ncomment SM4RT tracked frame-0 points\n"
              f"element vertex {rec.size}\nproperty float x\nproperty float y\nproperty float z\n"
              "property uchar red\nproperty uchar green\nproperty uchar blue\nend_header\n")
    with open(path, "wb") as f:
        f.write(header.encode("ascii"))
        f.write(rec.tobytes())
    return int(rec.size)
