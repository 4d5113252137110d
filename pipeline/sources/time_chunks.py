"""Long recordings cut by time into chunks of about `chunk_windows` windows: each chunk is one scene
of the job (`<key>-00012`, location `<path>@<start>-<stop>`), read with these margins."""
from __future__ import annotations

from ..windows import WindowPlan
from .base import SceneRef

# Transforms are read this far beyond a chunk's time range (by recording time), so that the samples
# bracketing its first and last image stamps are there even when transforms arrive late.
TF_MARGIN_NS = 1_000_000_000
# Depth is kept this far (plus the sync tolerance) beyond a chunk: colour and depth arrive with
# similar delays, and more would only hold depth images that no image of the chunk can match.
DEPTH_MARGIN_NS = 250_000_000


def plan_chunks(start_ns: int, end_ns: int, num_images: int, window: WindowPlan,
                chunk_windows: int | None) -> list[tuple[int, int]]:
    """[start, stop) time ranges of about `chunk_windows` windows of images each (by the mean rate)."""
    if chunk_windows is None or window.window_length is None or num_images < 2 or end_ns <= start_ns:
        return [(int(start_ns), int(end_ns) + 1)]
    period = (end_ns - start_ns) / (num_images - 1)
    frames = chunk_windows * (window.window_stride or window.window_length * window.frame_stride)
    frames = max(frames, (window.window_length - 1) * window.frame_stride + 1)
    length = max(int(round(frames * period)), 1)
    # Boundaries half a period before an image: stamp jitter does not move an image across them.
    first = int(start_ns) - int(period // 2)
    starts = list(range(first, int(end_ns) + 1, length))
    return [(s, min(s + length, int(end_ns) + 1)) for s in starts]


def in_chunk(t: int, chunk: tuple[int, int] | None, margin_ns: int = 0) -> bool:
    return chunk is None or chunk[0] - margin_ns <= t < chunk[1] + margin_ns


def chunk_location(path: str, chunk: tuple[int, int] | None) -> str:
    return path if chunk is None else f"{path}@{chunk[0]}-{chunk[1]}"


def chunk_refs(key: str, split: str, path: str, chunks: list[tuple[int, int]], extra: dict | None = None
               ) -> list[SceneRef]:
    """The job's scenes of one recording: itself, or one per time chunk (`<key>-00012`)."""
    if len(chunks) <= 1:
        return [SceneRef(key, split, path)]
    return [SceneRef(f"{key}-{i:05d}", split, chunk_location(path, c), dict(extra or {})) for i, c in enumerate(chunks)]


def parse_location(location: str) -> tuple[str, tuple[int, int] | None]:
    path, sep, rng = location.rpartition("@")
    if sep and "-" in rng:
        a, _, b = rng.partition("-")
        if a.isdigit() and b.isdigit():
            return path, (int(a), int(b))
    return location, None
