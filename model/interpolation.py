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

Also here: the SE(3) logarithm (``log_rt``/``log``) and a time-unwrapped log of a transform
sequence (``log_sequence``), to turn ground-truth per-instance transforms into twist sequences,
and ``compare_interpolation`` used by the test and ``benchmarks/interpolation_rigid.py``.
"""

from __future__ import annotations

import math

import numpy as np
import torch

from . import dense_motion

METHODS = ("linear", "cubic")


# --------------------------------------------------------------------------- SE(3) logarithm


def _so3_log(rot: torch.Tensor) -> torch.Tensor:
    """Rotation vectors (angle in [0, pi]) of rotation matrices (..., 3, 3), float64."""
    from scipy.spatial.transform import Rotation

    flat = rot.detach().cpu().numpy().reshape(-1, 3, 3)
    vec = Rotation.from_matrix(flat).as_rotvec()  # robust near 0 and pi
    return torch.as_tensor(vec, dtype=rot.dtype, device=rot.device).reshape(*rot.shape[:-2], 3)


def _v_inverse_apply(phi: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
    """``V(phi)^-1 t`` with ``V^-1 = I - Phi/2 + D Phi^2``, ``D = (1 - theta sin / (2 (1 - cos))) / theta^2``."""
    theta2 = (phi * phi).sum(-1, keepdim=True)
    small = theta2 < 1e-4
    th2 = torch.where(small, torch.ones_like(theta2), theta2)
    th = torch.sqrt(th2)
    d_large = (1 - th * torch.sin(th) / (2 * (1 - torch.cos(th)))) / th2
    d_small = 1 / 12 + theta2 / 720 + theta2 * theta2 / 30240  # Taylor series of D
    d = torch.where(small, d_small, d_large)
    pt = torch.linalg.cross(phi, t)
    return t - 0.5 * pt + d * torch.linalg.cross(phi, pt)


def log_rt(rot: torch.Tensor, trans: torch.Tensor, phi: torch.Tensor | None = None) -> torch.Tensor:
    """Twist ``[rho, phi]`` with ``Exp(xi) = [R, t]``; ``phi`` may be given (an unwrapped angle)."""
    phi = _so3_log(rot) if phi is None else phi
    return torch.cat((_v_inverse_apply(phi, trans), phi), dim=-1)


def log(transform: torch.Tensor) -> torch.Tensor:
    """SE(3) logarithm of (..., 4, 4) rigid transforms -> (..., 6) twists, rotation angle <= pi."""
    return log_rt(transform[..., :3, :3], transform[..., :3, 3])


def unwrap_rotvecs(phi: torch.Tensor, dim: int = -2) -> torch.Tensor:
    """Rotation vectors along a time axis made continuous: at each step the equivalent vector
    ``phi (1 + 2 pi k / |phi|)`` closest to the previous one (angles may then exceed pi), so a
    body spinning past pi keeps a monotone twist sequence instead of jumping to -pi."""
    phi = phi.movedim(dim, 0).clone()
    for t in range(1, phi.shape[0]):
        cur, prev = phi[t], phi[t - 1]
        theta = cur.norm(dim=-1, keepdim=True)
        axis = cur / theta.clamp_min(1e-12)
        best, best_d = cur, (cur - prev).norm(dim=-1, keepdim=True)
        for k in (-2, -1, 1, 2):
            cand = axis * (theta + 2 * math.pi * k)
            d = (cand - prev).norm(dim=-1, keepdim=True)
            take = d < best_d
            best, best_d = torch.where(take, cand, best), torch.where(take, d, best_d)
        phi[t] = torch.where(theta > 1e-12, best, cur)
    return phi.movedim(0, dim)


def log_sequence(transforms: torch.Tensor, time_dim: int = 0) -> torch.Tensor:
    """Twist sequences of transform sequences (..., 4, 4) with time along ``time_dim``: the SE(3)
    log per frame with the rotation vector unwrapped over time (see ``unwrap_rotvecs``)."""
    transforms = torch.as_tensor(transforms, dtype=torch.float64)
    rot, trans = transforms[..., :3, :3], transforms[..., :3, 3]
    phi = unwrap_rotvecs(_so3_log(rot), dim=time_dim)
    return log_rt(rot, trans, phi)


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


# --------------------------------------------------------------------------- comparison


def compare_interpolation(points0, labels, instance_se3, anchor_times, query_times,
                          method: str = "linear", background_label: int = 0) -> dict:
    """Base-space vs track-space motion of a rigid scene, scored against the truth.

    ``points0`` (n, 3) frame-0 points, ``labels`` (n,) instance ids indexing ``instance_se3``
    (S, K+1, 4, 4) (frame-0 -> frame t, integer frames). Anchors and queries are frame indices
    (queries may be fractional only if they are not scored against truth, so they must be
    integers here). Base space uses the per-instance twist sequences ``log_sequence`` of the
    truth at the anchors, one-hot weights; track space the true positions at the anchors.

    Returns ``{"base": {...}, "track": {...}}`` each with ``vm_fg`` (VM of the foreground
    segments over the query frames, ``train.metrics.von_mises_video``, reference = frame 0;
    ``vm_fg_sum`` / ``vm_fg_weight`` to pool videos exactly), ``vm_fg_max`` (worst
    segment-frame), ``epe_fg`` (mean distance of the foreground points to their true positions
    over the query frames; ``epe_fg_count`` point-frames).
    """
    from train.metrics import von_mises, von_mises_video

    p0 = torch.as_tensor(np.asarray(points0), dtype=torch.float64)
    lab = np.asarray(labels).astype(np.int64).reshape(-1)
    se3_gt = torch.as_tensor(np.asarray(instance_se3), dtype=torch.float64)
    at = np.asarray(anchor_times, np.int64)
    qt = np.asarray(query_times, np.int64)
    k1 = se3_gt.shape[1]
    onehot = torch.nn.functional.one_hot(torch.as_tensor(lab), k1).double()

    def carry(frames):
        tr = se3_gt[frames][:, lab]  # (F, n, 4, 4)
        return (tr[..., :3, :3] @ p0[None, :, :, None])[..., 0] + tr[..., :3, 3]

    truth = carry(qt)  # (Q, n, 3)
    twists = log_sequence(se3_gt, time_dim=0)  # (S, K+1, 6), unwrapped over all frames
    base = base_space_tracks(onehot[None], twists[at][None], p0[None], at, qt, method)[0]
    track = track_space_tracks(carry(at)[None], at, qt, method)[0]

    fg = lab != background_label
    result = {}
    for name, pred in (("base", base), ("track", track)):
        seq = torch.cat((p0[None], pred)).numpy()  # frame 0 is the reference
        vm = von_mises_video(seq, lab, background_label=background_label)
        worst = 0.0
        for k in np.unique(lab):
            if k == background_label:
                continue
            idx = np.flatnonzero(lab == k)
            worst = max(worst, float(np.max(von_mises(seq[0, idx], seq[1:, idx]))))
        err = (pred - truth).norm(dim=-1)[:, torch.as_tensor(fg)]
        result[name] = {"vm_fg": vm["fg_dynamic"]["value"], "vm_fg_max": worst,
                        "vm_fg_sum": vm["fg_dynamic"]["sum"], "vm_fg_weight": vm["fg_dynamic"]["weight"],
                        "segments": vm["fg_dynamic"]["segments"],
                        "epe_fg": float(err.mean()) if err.numel() else float("nan"),
                        "epe_fg_count": int(err.numel())}
    return result
