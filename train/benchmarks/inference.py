"""Checkpoint -> model on a device, and one forward pass on a clip, for the benchmarks' predict half.

Loading is ``model.checkpoint.load_model``'s (every checkpoint kind it accepts; ``none`` = random
weights of ``model=`` for smoke tests, announced loudly). On CUDA the forward pass runs under
bf16 autocast (the model keeps its float32 heads, see ``model.sm4rt``); on CPU in float32, which
is what tiny models in tests use. Frames are resized as ``model.predict`` does (long side
``long_side``, short side a multiple of 14, Lanczos), so a benchmark prediction and
``python -m model.predict`` see the same input.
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
    long_side: int = 518

    @classmethod
    def load(cls, ckpt, model_cfg="giant", device="auto", seed: int = 0, local_rank: int = 0,
             long_side: int = 518) -> "Inference":
        from model.checkpoint import load_model
        from pipeline.cli import resolve_device

        dev = resolve_device(device)
        if dev.type == "cuda" and dev.index is None:
            dev = torch.device(f"cuda:{local_rank % torch.cuda.device_count()}")
        model, info = load_model(ckpt, model_cfg, dev, seed)
        return cls(model, dev, info, long_side)

    def autocast(self):
        if self.device.type == "cuda":
            return torch.autocast("cuda", dtype=torch.bfloat16)
        return contextlib.nullcontext()

    def resize(self, frames) -> np.ndarray:
        """uint8 (S, H, W, 3) frames -> the model's input size (``model.frames.resize_frames``)."""
        from model.frames import resize_frames

        return resize_frames(list(frames), self.long_side)

    def forward(self, images: np.ndarray, keys=OUTPUT_KEYS, raw: bool = False):
        """``images`` uint8 (S, H, W, 3) at the model's input size -> float32 numpy arrays of the
        first (only) batch element: depth (S,H,W), cam2world (S,4,4), intrinsics (S,3,3) at the
        input size, points / tracks (S,H,W,3) in the world (= frame-0 camera), points0 (H,W,3),
        weights (H,W,N), twists (S,N,6). ``raw=True`` also returns the model output (torch), for
        post-processing such as adaptive grouping."""
        x = torch.from_numpy(np.ascontiguousarray(images)).to(self.device).permute(0, 3, 1, 2).float().div(255)[None]
        with torch.inference_mode(), self.autocast():
            out = self.model(x)
        arrays = {k: out[k][0].float().cpu().numpy() for k in keys if k in out.keys()}
        return (arrays, out) if raw else arrays
