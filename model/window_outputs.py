"""Windowed inference run and written: each window through the network, stitched
(``model.windows``), its frames written as it finishes, never the whole video's outputs in memory.

``FrameArrays`` keeps one ``.npy`` file per array in a scratch folder and appends each window's
frame block to it (plain file writes; the first axis is the frame). ``write_npz`` then streams
those files, and small in-memory arrays, into one ``predictions.npz`` (a zip of ``.npy`` members,
stored, the layout ``np.savez`` writes, read back by ``np.load``) a few MiB at a time; ``open``
gives read-only memory maps of the finished files for the exporters.
"""

from __future__ import annotations

import shutil
import zipfile
from contextlib import contextmanager
from pathlib import Path
from typing import Callable, Mapping

import numpy as np

CHUNK_BYTES = 1 << 24


class FrameArrays:
    def __init__(self, folder: Path, frames: int):
        self.folder = Path(folder)
        self.folder.mkdir(parents=True, exist_ok=True)
        self.frames = int(frames)
        self._files: dict = {}
        self._written: dict[str, int] = {}

    def append(self, block: Mapping[str, np.ndarray]) -> None:
        for key, arr in block.items():
            arr = np.ascontiguousarray(arr)
            if key not in self._files:
                f = open(self.folder / f"{key}.npy", "wb")
                header = {"descr": np.lib.format.dtype_to_descr(arr.dtype), "fortran_order": False,
                          "shape": (self.frames, *arr.shape[1:])}
                np.lib.format.write_array_header_1_0(f, header)
                self._files[key], self._written[key] = (f, arr.dtype, arr.shape[1:]), 0
            f, dtype, tail = self._files[key]
            if arr.dtype != dtype or arr.shape[1:] != tail:
                raise ValueError(f"{key}: block {arr.dtype} {arr.shape} does not continue {dtype} (N, *{tail})")
            f.write(arr.tobytes())
            self._written[key] += arr.shape[0]

    def close(self) -> list[Path]:
        for key, (f, _, _) in self._files.items():
            f.close()
            if self._written[key] != self.frames:
                raise ValueError(f"{key}: {self._written[key]} frames written of {self.frames}")
        return self.paths()

    def paths(self) -> list[Path]:
        return [self.folder / f"{k}.npy" for k in self._files]

    def open(self) -> dict[str, np.ndarray]:
        return {k: np.load(self.folder / f"{k}.npy", mmap_mode="r") for k in self._files}

    def remove(self) -> None:
        shutil.rmtree(self.folder, ignore_errors=True)


def write_npz(path: Path, files: list[Path], arrays: Mapping[str, np.ndarray | Path]) -> None:
    """``predictions.npz`` from finished ``.npy`` files (streamed) and in-memory arrays, in that
    order; a ``Path`` among ``arrays`` is a finished ``.npy`` streamed in its place (the key names
    the member)."""
    tmp = Path(path).with_suffix(".tmp.npz")
    with zipfile.ZipFile(tmp, "w", compression=zipfile.ZIP_STORED, allowZip64=True) as zf:
        for p in files:
            with open(p, "rb") as src, zf.open(p.name, "w", force_zip64=True) as dst:
                shutil.copyfileobj(src, dst, CHUNK_BYTES)
        for key, arr in arrays.items():
            with zf.open(f"{key}.npy", "w", force_zip64=True) as dst:
                if isinstance(arr, Path):
                    with open(arr, "rb") as src:
                        shutil.copyfileobj(src, dst, CHUNK_BYTES)
                else:
                    np.lib.format.write_array(dst, np.asanyarray(arr), allow_pickle=False)
    tmp.replace(path)


# ----------------------------------------------------------------------------- running the windows

# the model's outputs a window is stitched from (model.sm4rt.SM4RTOutput, first batch element)
WINDOW_KEYS = ("depth", "depth_conf", "cam2world", "intrinsics", "points", "points0", "weights", "twists",
               "twists_raw", "tracks")


def network_forward(model, images: np.ndarray, device, autocast=None, intrinsics: np.ndarray | None = None
                    ) -> Callable[[int, int], dict]:
    """``forward(a, b)``: one pass of ``model`` on frames [a, b) of ``images`` (uint8 (S,H,W,3)),
    float32 numpy arrays of ``WINDOW_KEYS``; ``autocast`` a context factory (benchmarks: bf16 on
    CUDA); known ``intrinsics`` (S,3,3) replace the predicted ones (``model.intrinsics``). The
    window's forward peak memory is kept in ``forward.peaks`` (``forward_peak``)."""
    import contextlib

    import torch

    from .intrinsics import reconcile

    def forward(a: int, b: int) -> dict:
        x = torch.from_numpy(np.ascontiguousarray(images[a:b])).to(device).permute(0, 3, 1, 2).float().div(255)[None]
        with forward_peak(device) as peak, torch.inference_mode(), (autocast or contextlib.nullcontext)():
            out = model(x)
            if intrinsics is not None:
                info = reconcile(out, torch.from_numpy(intrinsics[a:b]), model.cfg.official_inference)
                forward.intrinsics_info = forward.intrinsics_info if a else info  # window 0's ratios
            if device.type == "cuda":
                torch.cuda.synchronize()
        forward.peaks.append(peak["bytes"])
        return {k: out[k][0].float().cpu().numpy() for k in WINDOW_KEYS}

    forward.peaks = []
    forward.intrinsics_info = {"source": "predicted"}
    return forward


@contextmanager
def forward_peak(device):
    """Peak memory of the enclosed forward pass: on CUDA the allocator's peak above what was
    allocated before; on Linux CPU the growth of the resident high-water mark (``VmHWM``, reset
    through ``/proc/self/clear_refs``) over the resident size before; else None."""
    import torch

    res: dict = {"bytes": None}
    if device.type == "cuda":
        torch.cuda.synchronize(device)
        base = torch.cuda.memory_allocated(device)
        torch.cuda.reset_peak_memory_stats(device)
        yield res
        res["bytes"] = int(torch.cuda.max_memory_allocated(device) - base)
        return
    try:
        Path("/proc/self/clear_refs").write_text("5")
        base = _status_kib("VmRSS")
    except OSError:
        yield res
        return
    yield res
    res["bytes"] = int((_status_kib("VmHWM") - base) * 1024)


def _status_kib(field: str) -> int:
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith(field + ":"):
            return int(line.split()[1])
    raise OSError(f"no {field} in /proc/self/status")


def stitch_to_disk(forward, stitcher, folder: Path, frames: int) -> tuple[FrameArrays, dict]:
    """Run every window, append each one's owned frames to ``folder``; (the arrays, the window
    arrays for the npz)."""
    from .windows import run_windows

    store = FrameArrays(folder, frames)
    for _, block in run_windows(forward, stitcher.ranges, stitcher):
        store.append(block)
        peaks = getattr(forward, "peaks", None)
        if peaks:
            stitcher.records[-1].forward_peak_bytes = peaks[-1]
    store.close()
    return store, stitcher.window_arrays()


def stitch_in_memory(forward, stitcher) -> dict[str, np.ndarray]:
    """The same for clips small enough to hold (benchmark videos): whole-video arrays in memory."""
    from .windows import run_windows

    blocks = [blk for _, blk in run_windows(forward, stitcher.ranges, stitcher)]
    out = {k: np.concatenate([b[k] for b in blocks]) for k in blocks[0]}
    out["weights"], out["points0"] = stitcher.records[0].weights, stitcher.points0
    return out
