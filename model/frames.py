"""The frames a video model runs on: read from a folder of images or a video, resized like the release.

Frames are the sorted image files of a folder (or one image), or the frames of a video (OpenCV),
RGB uint8. ``resize_frames`` is the released inference's resizing: the size is taken from the
first frame, the long side becomes ``long_side`` (518) and the short side the nearest multiple of
the model's patch size (``patch_size`` of conf/model/, 14; at least one patch), aspect kept,
Lanczos resampling (Pillow).

Long videos are read lazily: ``open_frames`` learns what a run needs up front (the frame count,
names, fps, the first frame that sizes the resizing) without keeping frames, and
``WindowedImages`` decodes and resizes them window by window, holding one window's resized frames
(its overlap included) at a time. ``read_frames`` is the eager read (every frame in a list).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Iterator

import numpy as np

from common.cli import UsageError
from common.image_files import ImageReadError, read_rgb

IMAGE_EXTS = (".png", ".jpg", ".jpeg", ".bmp", ".webp", ".tif", ".tiff")
VIDEO_EXTS = (".mp4", ".avi", ".mov", ".mkv", ".webm", ".m4v", ".gif")


class FrameReadError(UsageError, ValueError):
    """The input's frames cannot be read (a command reports it in one line, ``common.cli``)."""


def _read_image(path: Path) -> np.ndarray:
    try:
        return read_rgb(path)
    except ImageReadError as exc:
        raise FrameReadError(f"{exc}; fix or remove that frame") from None


@dataclass
class FrameSource:
    """An input's frames, known without decoding them all: ``names`` (one per frame kept after
    ``stride`` / ``max_frames``), ``fps`` (of the kept frames; None for images), ``first`` (the
    first kept frame, RGB); ``frames()`` decodes them in order, each once."""

    path: Path
    names: list[str]
    fps: float | None
    first: np.ndarray
    files: list[Path] | None  # image files; None for a video
    stride: int

    def __len__(self) -> int:
        return len(self.names)

    def frames(self) -> Iterator[np.ndarray]:
        if self.files is not None:  # a folder (or one image): read by index
            for p in self.files:
                yield _read_image(p)
            return
        import cv2

        cap = _open_video(self.path)
        try:
            kept, i = 0, 0
            while kept < len(self.names):
                ok, bgr = cap.read()
                if not ok:
                    raise FrameReadError(f"{self.path}: frame {i} cannot be decoded although the counting pass read "
                                     f"{len(self.names)} frames (stride {self.stride}); the video is damaged or "
                                     "changed while read: re-encode it (e.g. ffmpeg -i in.mp4 out.mp4)")
                if i % self.stride == 0:
                    yield cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
                    kept += 1
                i += 1
        finally:
            cap.release()


def _open_video(path: Path):
    import cv2

    cap = cv2.VideoCapture(str(path))
    if not cap.isOpened():
        raise FrameReadError(f"{path} cannot be opened as a video (damaged, truncated or not a video); "
                             "pass a readable video or a folder of frames")
    return cap


def open_frames(source: str | Path, max_frames: int | None = None, stride: int = 1) -> FrameSource:
    """The frames of an image folder (sorted names), one image or a video, not yet decoded (only
    the first). A video's count comes from a counting pass that decodes without keeping frames
    (``grab``), as ``CAP_PROP_FRAME_COUNT`` is unreliable for some containers."""
    src = Path(source)
    stride = max(1, int(stride))
    limit = int(max_frames) if max_frames else None
    if src.is_dir():
        files = sorted(p for p in src.iterdir() if p.suffix.lower() in IMAGE_EXTS)[::stride][:limit]
    elif src.is_file() and src.suffix.lower() in IMAGE_EXTS:
        files = [src]
    elif src.is_file():
        return _open_video_source(src, limit, stride)
    else:
        raise FrameReadError(f"input {src} is neither a folder of frames nor a video file")
    if not files:
        raise FrameReadError(f"no frames found in {src}; pass a folder of {'/'.join(IMAGE_EXTS)} files or a video")
    return FrameSource(src, [p.name for p in files], None, _read_image(files[0]), files, stride)


def _open_video_source(src: Path, limit: int | None, stride: int) -> FrameSource:
    import cv2

    cap = _open_video(src)
    try:
        fps = float(cap.get(cv2.CAP_PROP_FPS)) or None
        ok, bgr = cap.read()
        if not ok:
            raise FrameReadError(f"no frames can be decoded from the video {src}; pass a readable video")
        first = cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
        # the eager read keeps frames 0, stride, 2 stride, ... up to max_frames: no need to look further
        last = None if limit is None else (limit - 1) * stride
        n = 1
        while (last is None or n <= last) and cap.grab():
            n += 1
    finally:
        cap.release()
    names = [f"{src.name}#{i}" for i in range(0, n, stride)][:limit]
    return FrameSource(src, names, fps / stride if fps else None, first, None, stride)


def read_frames(source: str | Path, max_frames: int | None = None, stride: int = 1) -> tuple[list[np.ndarray], list[str], float | None]:
    """RGB uint8 frames of an image folder (sorted names) or a video, all in memory; (frames, names, fps)."""
    src = open_frames(source, max_frames, stride)
    return list(src.frames()), src.names, src.fps


def target_hw(first_hw: tuple[int, int], long_side: int, multiple: int) -> tuple[int, int]:
    """The released size: long side ``long_side`` rounded to a multiple of ``multiple`` (like 518),
    short side the nearest multiple (at least one), aspect kept."""
    from common.geometry import target_size

    long_side = int(round(long_side / multiple)) * multiple
    return target_size(int(first_hw[0]), int(first_hw[1]), long_side, multiple)


def resize_frame(frame: np.ndarray, hw: tuple[int, int]) -> np.ndarray:
    """One frame to (H, W), Lanczos (Pillow), uint8."""
    from PIL import Image

    return np.asarray(Image.fromarray(frame).resize((hw[1], hw[0]), Image.Resampling.LANCZOS))


def resize_frames(frames: list[np.ndarray], long_side: int, multiple: int) -> np.ndarray:
    """The released resizing: size from the first frame, long side ``long_side``, short side the
    nearest multiple of ``multiple`` (the model's patch size; at least one), Lanczos. Returns
    (S, H, W, 3) uint8."""
    hw = target_hw(frames[0].shape[:2], long_side, multiple)
    return np.stack([resize_frame(f, hw) for f in frames])


class WindowedImages:
    """The resized frames of a ``FrameSource`` as ``images[a:b]`` for windows in order (``a`` never
    decreasing): frames before ``a`` are let go, frames up to ``b`` decoded and resized (each once,
    and passed to ``keep`` as it is, so the caller can write it to disk). ``shape`` is the whole
    video's (S, H, W, 3); at most one window's resized frames are held."""

    def __init__(self, source: FrameSource, long_side: int, multiple: int,
                 keep: Callable[[np.ndarray], None] | None = None):
        self.hw = target_hw(source.first.shape[:2], long_side, multiple)
        self.shape = (len(source), *self.hw, 3)
        self._frames = source.frames()
        self._keep = keep
        self._start, self._held = 0, []  # the held frames are [start, start + len(held))
        self.peak_held = 0

    def __len__(self) -> int:
        return self.shape[0]

    def __getitem__(self, window: slice) -> np.ndarray:
        ok = isinstance(window, slice) and window.step in (None, 1)
        a, b = (window.start or 0, self.shape[0] if window.stop is None else window.stop) if ok else (0, 0)
        if not ok or not 0 <= a < b <= self.shape[0]:
            raise IndexError(f"WindowedImages reads windows [a:b] within {self.shape[0]} frames, got {window}")
        if a < self._start:
            raise IndexError(f"frames are read forward only: [{a}:{b}] starts before frame {self._start}, let go")
        drop = min(a - self._start, len(self._held))
        del self._held[:drop]
        self._start += drop
        while self._start + len(self._held) < b:
            img = resize_frame(next(self._frames), self.hw)
            if self._keep is not None:
                self._keep(img)
            if self._start + len(self._held) < a:  # a gap between windows: written, not held
                self._start += 1
            else:
                self._held.append(img)
            self.peak_held = max(self.peak_held, len(self._held))
        return np.stack(self._held[a - self._start: b - self._start])

    def finish(self) -> None:
        """Read (and ``keep``) any frames after the last window; there are none with ``schedule``."""
        self._held = []
        for f in self._frames:
            if self._keep is not None:
                self._keep(resize_frame(f, self.hw))
