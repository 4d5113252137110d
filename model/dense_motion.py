"""Dense motion from the Structure-of-Motion: ``p(u, t) = Exp(sum_i w(u, i) xi(i, t)) p(u, 0)``.

``tracks`` applies each pixel's blended twist to its point directly (``se3.transform_points``),
a frame chunk at a time, so the per-pixel state is a few 3-vectors rather than a 4x4 matrix.
``dense_se3`` materialises the per-pixel transforms for losses that need them.
"""

from __future__ import annotations

import torch
from torch.utils.checkpoint import checkpoint

from . import se3

# Recompute the chunks in the backward pass only from this many pixel-frames (B*S*H*W) on: each
# keeps about ten 3-vectors (120 bytes) for autograd, so 2**21 of them hold ~250 MB. A training
# clip of 24 frames at 294x518 (3.7 M) is recomputed; small clips skip the second forward pass
# (with AdamW's foreach update, 178 -> 170 ms per learning-benchmark step, RESULTS-train.md §2).
RECOMPUTE_MIN_PIXEL_FRAMES = 2 ** 21


def blend_twists(weights: torch.Tensor, twists: torch.Tensor) -> torch.Tensor:
    """weights (B, H, W, N), twists (B, S, N, 6) -> dense twists (B, S, H, W, 6)."""
    return torch.einsum("bhwn,bsnc->bshwc", weights, twists)


def recenter_subtract(twists: torch.Tensor) -> torch.Tensor:
    """The released inference's re-centring: ``xi_t - xi_0`` in the Lie algebra (frame 0 -> 0)."""
    return twists - twists[:, :1]


def tracks(weights: torch.Tensor, twists: torch.Tensor, points0: torch.Tensor,
           frames_per_chunk: int = 4, recenter_compose: bool = False,
           recompute: bool | None = None) -> torch.Tensor:
    """Frame-0 points (B, H, W, 3) carried to every frame -> (B, S, H, W, 3).

    ``recenter_compose`` applies ``T_t(u) T_0(u)^-1`` per pixel (exact group re-centring: frame 0
    maps to itself) instead of ``T_t(u)``. ``recompute`` (under autograd): recompute each chunk in
    the backward pass instead of keeping its intermediates; None decides by size
    (``RECOMPUTE_MIN_PIXEL_FRAMES``). Either way the values and gradients are the same."""
    b, s = twists.shape[:2]
    src = points0
    if recenter_compose:
        # T_0^-1 p = Exp(-Xi_0) p: the inverse of an exponential is the exponential of -xi.
        src = se3.transform_points(-blend_twists(weights, twists[:, :1])[:, 0], points0)
    if recompute is None:
        recompute = b * s * points0.shape[1:-1].numel() >= RECOMPUTE_MIN_PIXEL_FRAMES
    recompute = recompute and torch.is_grad_enabled() and any(t.requires_grad for t in (weights, twists, src))
    out = points0.new_empty(b, s, *points0.shape[1:])
    for start in range(0, s, frames_per_chunk):
        chunk = twists[:, start:start + frames_per_chunk]
        if recompute:
            moved = checkpoint(_move, weights, chunk, src, use_reentrant=False)
        else:
            moved = _move(weights, chunk, src)
        out[:, start:start + chunk.shape[1]] = moved
    return out


def _move(weights: torch.Tensor, twists: torch.Tensor, points0: torch.Tensor) -> torch.Tensor:
    return se3.transform_points(blend_twists(weights, twists), points0[:, None])


def dense_se3(weights: torch.Tensor, twists: torch.Tensor) -> torch.Tensor:
    """Per-pixel, per-frame transforms (B, S, H, W, 4, 4). Memory-heavy: use only where needed."""
    return se3.exp(blend_twists(weights, twists))
