"""Interpolation and extrapolation of motion in base (twist) space vs track space (paper §3.2).

Base space: each motion base's twist sequence ``xi_i(t)`` is interpolated in time in the Lie
algebra (piecewise linear or a natural cubic spline through the anchor frames; beyond the last
anchor the end piece is continued), then blended per pixel with the time-shared weights and
exponentiated: ``p(u, t) = Exp(sum_i w_ui xi_i(t)) p(u, 0)``. Every point of one base (one-hot or
any constant weight vector) gets one SE(3) at every queried time, so a rigid entity stays
exactly rigid: the von Mises score of its points is 0 up to round-off, whatever the accuracy.

Track space (the parameter-free baseline, e.g. TraceAnything's linear tangent interpolation):
each point's 3D position is interpolated on its own. A rotating body's chords shrink: between
anchors 2w apart the midpoint of rotation by angle w about an axis is ``cos(w) R(w) p`` in the
plane, ``F = R diag(cos w, cos w, 1)``, VM = ``sin^2(w) / 3``; linear extrapolation by one
anchor step gives ``F = R' diag(k, k, 1)`` with ``k^2 = 5 - 4 cos 2w``, VM = ``8 sin^2(w) / 3``.
The two agree for pure translation.

The SE(3) logarithm that turns ground-truth transforms into twist sequences is ``model.se3.log`` /
``log_sequence``; the comparison against the truth (von Mises, EPE) is
``train.interpolation_check.compare_interpolation``.
"""

from __future__ import annotations

import numpy as np
import torch

from . import dense_motion

METHODS = ("linear", "cubic")


# --------------------------------------------------------------------------- interpolation in time


def interpolate_time(values: torch.Tensor, anchor_times, query_times, method: str = "linear",
                     dim: int = 1) -> torch.Tensor:
    """Values known at ``anchor_times`` (along ``dim``) evaluated at ``query_times``.

    ``linear``: piecewise linear, extrapolated with the first / last segment (constant
    velocity). ``cubic``: natural cubic spline (scipy), extrapolated with its end polynomials.
    Times may be fractional; anchors must be strictly increasing."""
    if method not in METHODS:
        raise ValueError(f"unknown method {method!r}: {METHODS}")
    at = np.asarray(anchor_times, np.float64).reshape(-1)
    qt = np.asarray(query_times, np.float64).reshape(-1)
    if at.size < 2 or np.any(np.diff(at) <= 0):
        raise ValueError("need at least two strictly increasing anchor times")
    if values.shape[dim] != at.size:
        raise ValueError(f"values have {values.shape[dim]} anchors along dim {dim}, times {at.size}")
    if method == "cubic":
        from scipy.interpolate import CubicSpline

        arr = values.detach().cpu().double().numpy()
        out = CubicSpline(at, arr, axis=dim, bc_type="natural", extrapolate=True)(qt)
        return torch.as_tensor(out, dtype=values.dtype, device=values.device)
    seg = np.clip(np.searchsorted(at, qt, side="right") - 1, 0, at.size - 2)
    alpha = (qt - at[seg]) / (at[seg + 1] - at[seg])
    v = values.movedim(dim, 0)
    lo, hi = v[torch.as_tensor(seg)], v[torch.as_tensor(seg + 1)]
    a = torch.as_tensor(alpha, dtype=values.dtype, device=values.device).reshape(-1, *([1] * (v.dim() - 1)))
    return (lo + a * (hi - lo)).movedim(0, dim)


def interpolate_twists(anchor_twists: torch.Tensor, anchor_times, query_times, method: str = "linear"):
    """Base-space interpolation: anchor twists (B, K, N, 6) -> (B, Q, N, 6), per base, in se(3)."""
    return interpolate_time(anchor_twists, anchor_times, query_times, method, dim=1)


def base_space_tracks(weights: torch.Tensor, anchor_twists: torch.Tensor, points0: torch.Tensor,
                      anchor_times, query_times, method: str = "linear",
                      recenter_compose: bool = False) -> torch.Tensor:
    """Tracks at ``query_times`` from twists interpolated in base space.

    ``weights`` (B, H, W, N) or (B, P, N); ``anchor_twists`` (B, K, N, 6) at ``anchor_times``;
    ``points0`` (B, H, W, 3) or (B, P, 3). Returns (B, Q, H, W, 3) or (B, Q, P, 3).
    ``recenter_compose`` (the paper's eval re-centring, ``T_t T_0^-1``) uses the interpolated
    twists at time 0 as ``T_0``."""
    flat = weights.dim() == 3
    if flat:
        weights, points0 = weights[:, None], points0[:, None]
    qt = np.asarray(query_times, np.float64).reshape(-1)
    times = np.concatenate([[0.0], qt]) if recenter_compose else qt
    twists = interpolate_twists(anchor_twists, anchor_times, times, method).to(weights.dtype)
    out = dense_motion.tracks(weights, twists, points0, recenter_compose=recenter_compose)
    out = out[:, 1:] if recenter_compose else out
    return out[:, :, 0] if flat else out


def track_space_tracks(anchor_tracks: torch.Tensor, anchor_times, query_times, method: str = "linear"):
    """Track-space baseline: every point's position (B, K, ..., 3) interpolated on its own."""
    return interpolate_time(anchor_tracks, anchor_times, query_times, method, dim=1)
