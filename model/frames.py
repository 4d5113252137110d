"""The frames a video model runs on: read from a folder of images or a video, resized like the release.

Frames are the sorted image files of a folder (or one image), or the frames of a video (OpenCV),
RGB uint8. ``resize_frames`` is the released inference's resizing: the size is taken from the
first frame, the long side becomes ``long_side`` (518) and the short side the nearest multiple of
the model's patch size (``patch_size`` of conf/model/, 14; at least one patch), aspect kept,
Lanczos resampling (Pillow).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from common.image_files import read_rgb

IMAGE_EXTS = (".png", ".jpg", ".jpeg", ".bmp", ".webp", ".tif", ".tiff")
VIDEO_EXTS = (".mp4", ".avi", ".mov", ".mkv", ".webm", ".m4v", ".gif")


def read_frames(source: str | Path, max_frames: int | None = None, stride: int = 1) -> tuple[list[np.ndarray], list[str], float | None]:
    """RGB uint8 frames of an image folder (sorted names) or a video; (frames, names, fps)."""
    import cv2

    src = Path(source)
    stride = max(1, int(stride))
    fps = None
    if src.is_dir():
        files = sorted(p for p in src.iterdir() if p.suffix.lower() in IMAGE_EXTS)[::stride]
        if max_frames:
            files = files[: int(max_frames)]
        frames, names = [], []
        frames, names = [read_rgb(p) for p in files], [p.name for p in files]  # ImageReadError: a ValueError
    elif src.is_file() and src.suffix.lower() in IMAGE_EXTS:
        frames, names = [read_rgb(src)], [src.name]
    elif src.is_file():
        cap = cv2.VideoCapture(str(src))
        if not cap.isOpened():
            raise ValueError(f"{src} cannot be opened as a video")
        fps = float(cap.get(cv2.CAP_PROP_FPS)) or None
        frames, names, i = [], [], 0
        while True:
            ok, bgr = cap.read()
            if not ok or (max_frames and len(frames) >= int(max_frames)):
                break
            if i % stride == 0:
                frames.append(cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB))
                names.append(f"{src.name}#{i}")
            i += 1
        cap.release()
        if fps:
            fps /= stride
    else:
        raise FileNotFoundError(f"input {src} is neither a folder of frames nor a video file")
    if not frames:
        raise ValueError(f"no frames found in {src}")
    return frames, names, fps


def resize_frames(frames: list[np.ndarray], long_side: int, multiple: int) -> np.ndarray:
    """The released resizing: size from the first frame, long side ``long_side``, short side the
    nearest multiple of ``multiple`` (the model's patch size; at least one), Lanczos. Returns
    (S, H, W, 3) uint8."""
    from PIL import Image

    from common.geometry import target_size

    h0, w0 = frames[0].shape[:2]
    long_side = int(round(long_side / multiple)) * multiple  # a multiple of the patch, like 518
    th, tw = target_size(h0, w0, long_side, multiple)
    return np.stack([np.asarray(Image.fromarray(f).resize((tw, th), Image.Resampling.LANCZOS)) for f in frames])
