"""Checkpoint -> model on a device, and one forward pass on a clip, for the benchmarks' predict half.

Loading is ``model.checkpoint.load_model``'s (every checkpoint kind it accepts; ``none`` = random
weights of ``model=`` for smoke tests, announced loudly). On CUDA the forward pass runs under
bf16 autocast (the model keeps its float32 heads, see ``model.sm4rt``); on CPU in float32, which
is what tiny models in tests use. Frames are resized as ``model.predict`` does (long side
``long_side``, the benchmark's ``long_side`` of conf/benchmark/; short side a multiple of the
model's patch size, Lanczos), so a benchmark prediction and ``python -m model.predict`` see the
same input.
"""

from __future__ import annotations

import contextlib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

OUTPUT_KEYS = ("depth", "cam2world", "intrinsics", "points", "points0", "tracks", "weights", "twists")


def resolve_checkpoint(ckpt: Any) -> Path | None:
    """The file ``load_model`` would read for ``ckpt=`` (``model.checkpoint.resolve_checkpoint``);
    None for ``none`` (random weights). A missing one ends the run with that message."""
    from model.checkpoint import CheckpointNotFoundError
    from model.checkpoint import resolve_checkpoint as resolve

    try:
        return resolve(ckpt)
    except CheckpointNotFoundError as exc:
        raise SystemExit(str(exc)) from None


@dataclass
class Inference:
    model: torch.nn.Module
    device: torch.device
    info: dict
    long_side: int | None  # resize's long side (a benchmark's `long_side`); None: clips come at the model's size (shards)
    window: dict | None = None  # the benchmark's ``window:`` (model.windows.plan_windows); None: one pass
    last_window: dict | None = None  # the plan of the last forward call when it ran windowed, else None
    plan: dict | None = None  # the command's ``plan:`` (gpu, memory_gib) that window=auto plans against; None: the visible GPU

    @classmethod
    def load(cls, ckpt, model_cfg, device, seed: int, *, long_side: int | None, local_rank: int = 0,
             window: dict | None = None, plan: dict | None = None) -> "Inference":
        from model.checkpoint import load_model
        from common.cli import resolve_device

        dev = resolve_device(device)
        if dev.type == "cuda" and dev.index is None:
            dev = torch.device(f"cuda:{local_rank % torch.cuda.device_count()}")
        model, info = load_model(ckpt, model_cfg, dev, seed)
        return cls(model, dev, info, long_side, None if window is None else dict(window),
                   plan=None if plan is None else dict(plan))

    def autocast(self):
        if self.device.type == "cuda":
            return torch.autocast("cuda", dtype=torch.bfloat16)
        return contextlib.nullcontext()

    @property
    def precision(self) -> str:
        """What the forward pass runs in on a GPU (the memory plan's ``precision``)."""
        from model.memory_plan import precision

        return precision(self.model.cfg)

    def resize(self, frames) -> np.ndarray:
        """uint8 (S, H, W, 3) frames -> the model's input size (``model.frames.resize_frames``)."""
        from model.frames import resize_frames

        if self.long_side is None:
            raise ValueError("this Inference was made for clips at the model's input size (long_side=None); "
                             "pass the benchmark's long_side to resize frames")
        return resize_frames(list(frames), self.long_side, self.model.cfg.patch_size)

    def forward(self, images: np.ndarray, keys=OUTPUT_KEYS, raw: bool = False):
        """``images`` uint8 (S, H, W, 3) at the model's input size -> float32 numpy arrays of the
        first (only) batch element: depth (S,H,W), cam2world (S,4,4), intrinsics (S,3,3) at the
        input size, points / tracks (S,H,W,3) in the world (= frame-0 camera), points0 (H,W,3),
        weights (H,W,N), twists (S,N,6). ``raw=True`` also returns the model output (torch), for
        post-processing such as adaptive grouping.

        With a ``window`` that windows this clip (``model.windows``), the windows are stitched into
        the same whole-clip arrays (in memory: benchmark clips are short) and ``last_window`` says
        so; ``raw`` then has no single model output and is refused."""
        self.last_window = None
        if self.window is not None:
            arrays = self._windowed(images, keys, raw)
            if arrays is not None:
                return arrays
        x = torch.from_numpy(np.ascontiguousarray(images)).to(self.device).permute(0, 3, 1, 2).float().div(255)[None]
        with torch.inference_mode(), self.autocast():
            out = self.model(x)
        arrays = {k: out[k][0].float().cpu().numpy() for k in keys if k in out.keys()}
        return (arrays, out) if raw else arrays

    def _windowed(self, images: np.ndarray, keys, raw: bool):
        from dataclasses import asdict

        from model.window_outputs import network_forward, stitch_in_memory
        from model.windows import Stitcher, device_fits, plan_windows

        s, h, w = images.shape[:3]
        gpu = self.plan or {"gpu": None, "memory_gib": None}
        plan = plan_windows(self.window, s,
                            lambda: device_fits(gpu, asdict(self.model.cfg), h, w, self.device, self.precision))
        if not plan["windowed"]:
            return None
        if raw:
            raise ValueError(f"window: {plan['frames']} frames of {s}: this benchmark needs the model's raw "
                             "output of one pass (adaptive grouping); pass benchmark.window=none")
        st = Stitcher(plan["ranges"], float(self.window["occlusion_tolerance"]),
                      float(self.window["inlier_fraction"]))
        out = stitch_in_memory(network_forward(self.model, images, self.device, self.autocast), st)
        self.last_window = {k: v for k, v in plan.items()}
        return {k: out[k].astype(np.float32) for k in keys if k in out}
