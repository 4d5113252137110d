"""Videos of any length: sliding windows through the unchanged network, stitched into one world.

Schedule (``schedule``): windows of ``W`` frames starting every ``W - O`` frames (``O`` = overlap);
the last window is moved back to end at the last frame, so every window has ``W`` frames and it
overlaps its predecessor by at least ``O``. Window ``k`` covers ``[a_k, b_k)`` and *owns* (writes)
the frames ``[a_k, a_{k+1})`` (the last one up to the end): the overlap frames of a window with its
successor are used for fitting and for the hand-over, and written by the successor.

Stitching: every window's outputs are in its own world (its first camera, its own scale). A Sim(3)
``S_k`` (window k -> window k-1) is fitted on the overlapping frames' predicted depth points, pixel
for pixel and frame for frame (``overlap_pairs``), weighted by the product of the two windows'
depth confidences, with one trimmed refit that drops the worst ``1 - inlier_fraction`` of the pairs
(occlusion edges, moving objects seen differently); ``G_k = G_{k-1} S_k`` (``compose``) maps window
k into window 0's world, which is the video's world. Cameras become ``[R_G R_c | s R_G t_c + t_G]``
(still rigid), depth is multiplied by ``s``, points mapped by ``G_k``.

Tracks of the frame-0 pixels (the rule, per track ``u``, at the first frame ``a_k`` of window k >= 1;
codes in ``track_carry`` (S, H, W) uint8, ``CARRY``):

* its position ``X(u, a_k)`` (from the windows before) is projected with frame ``a_k``'s stitched
  camera of window k-1. It is *visible* when it lands inside the image in front of the camera and
  its depth agrees with window k-1's stitched depth at that pixel within ``occlusion_tolerance``
  (relative; nearer is occluded, farther means it fell on a silhouette pixel of another surface).
  A visible track is *handed over* to the pixel ``p`` it lands on: from ``a_k`` on it moves with
  window k's motion of ``p``, ``X(u, t) = G_k Exp(Xi_p(t)) Exp(-Xi_p(a_k)) G_k^-1 X(u, a_k)``
  with ``Xi_p = sum_i w_k(p, i) xi_k(i, .)`` (code 1, ``handed``). It is moved by p's motion rather
  than replaced by p's own track, so it does not jump by the two windows' depth difference.
* a track that is not visible keeps the window that last took it (its "owner" j, its pixel's
  weights) and is carried by that window's base twists: inside j's frames as predicted (code 2,
  ``owner``), past them by base-space extrapolation of j's twists (``model.interpolation``, linear:
  each base continues its last segment, constant velocity in se(3); code 3, ``extrapolated``), until
  a later window's first frame sees it again.
* window 0's frames are window 0's own tracks (code 0, ``predicted``).

Memory: one window's input frames (``model.frames.WindowedImages``), forward pass and outputs at a
time, plus the per-track state (owner, weights, anchor point: H x W x (N + 4) numbers). Whole-video arrays go to disk as the windows finish
(``model.window_outputs``), never all in memory.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable, Iterator

import numpy as np
import torch

from common.geometry import umeyama

from . import se3
from .interpolation import interpolate_twists

CARRY = {"predicted": 0, "handed": 1, "owner": 2, "extrapolated": 3}
MODES = ("fixed", "auto", "none")
# pairs used for one Sim(3) fit: enough for a well-posed weighted fit, few enough to be fast
MAX_FIT_PAIRS = 50_000


# ----------------------------------------------------------------------------- the schedule


def schedule(frames: int, window: int, overlap: int) -> list[tuple[int, int]]:
    """Frame ranges ``[a, b)`` of the windows over ``frames`` frames (module doc); one range when
    the video fits one window."""
    frames, window, overlap = int(frames), int(window), int(overlap)
    if window < 2 or not 1 <= overlap < window:
        raise ValueError(f"window.frames={window}, window.overlap={overlap}: need frames >= 2 and "
                         "1 <= overlap < frames")
    if frames <= window:
        return [(0, frames)]
    step = window - overlap
    starts = list(range(0, frames - window, step))
    if starts[-1] + window < frames:
        starts.append(frames - window)
    return [(a, a + window) for a in starts]


def choose_window(frames: int, overlap: int, fits: Callable[[int], bool]) -> int | None:
    """``window=auto``: None (one pass) when ``fits(frames)``; else the largest window length that
    fits (memory grows with the frame count, so ``fits`` is monotone: bisection)."""
    if fits(int(frames)):
        return None
    lo, hi = overlap + 1, int(frames) - 1  # lo: the smallest window that can stitch
    if not fits(lo):
        raise ValueError(f"not even a window of {lo} frames (overlap {overlap} + 1) fits this device; "
                         "pass a smaller long_side or window.overlap")
    while lo < hi:
        mid = (lo + hi + 1) // 2
        lo, hi = (mid, hi) if fits(mid) else (lo, mid - 1)
    return lo


def device_fits(plan_cfg: dict, model_cfg: dict, height: int, width: int, device,
                precision: str) -> Callable[[int], bool] | None:
    """``window=auto``'s predicate: whether n frames fit the GPU that the memory plan checks against
    (``plan.gpu`` / ``plan.memory_gib``, else the visible one) with conf/plan.yaml's headroom, the
    same rule as the refusal (``model.memory_plan.check_inference``); None where there is no GPU to
    plan for (a CPU run with none named: one pass)."""
    from . import memory_plan  # lazy: only window=auto plans

    if plan_cfg["gpu"] is None and plan_cfg["memory_gib"] is None and getattr(device, "type", str(device)) != "cuda":
        return None
    gpu = memory_plan.gpu_for(plan_cfg["gpu"], plan_cfg["memory_gib"])
    capacity = memory_plan.usable_bytes(int(float(gpu["memory_gib"]) * memory_plan.GIB))
    return lambda n: memory_plan.plan_inference(model_cfg, n, height, width, precision).peak_bytes <= capacity


def plan_windows(window_cfg: dict, frames: int, fits: Callable[[], Callable[[int], bool] | None]) -> dict:
    """``window:`` of the config -> ``{"mode", "frames", "overlap", "ranges", "windowed"}``.
    ``fits`` is called (only for ``auto``) to get the device predicate (None: one pass)."""
    mode = str(window_cfg["mode"])
    if mode not in MODES:
        raise ValueError(f"window.mode={mode}: choose from {', '.join(MODES)} (or window=auto|none)")
    overlap = int(window_cfg["overlap"])
    length = window_cfg.get("frames")
    if mode == "none":
        length = None
    elif mode == "auto":
        pred = fits()
        length = None if pred is None else choose_window(frames, overlap, pred)
    ranges = [(0, int(frames))] if length is None else schedule(frames, int(length), overlap)
    return {"mode": mode, "frames": None if length is None else int(length), "overlap": overlap,
            "ranges": ranges, "windowed": len(ranges) > 1}


# ----------------------------------------------------------------------------- Sim(3) between windows


def overlap_pairs(prev: tuple[int, int], cur: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    """Local frame indices (in ``prev``, in ``cur``) of the video frames both windows cover."""
    frames = np.arange(cur[0], prev[1])
    return frames - prev[0], frames - cur[0]


def fit_sim3(src: np.ndarray, dst: np.ndarray, weights: np.ndarray, inlier_fraction: float) -> tuple[np.ndarray, float]:
    """Weighted Sim(3) (4x4, ``dst ~ s R src + t``) with one trimmed refit; (matrix, rms residual)."""
    first = umeyama(src, dst, with_scale=True, weights=weights)
    res = np.linalg.norm(dst - (first.scale * src @ first.rotation.T + first.translation), axis=1)
    keep = res <= np.quantile(res, inlier_fraction)
    if keep.sum() < 3:
        return first.matrix(), first.rms_residual
    fit = umeyama(src[keep], dst[keep], with_scale=True, weights=weights[keep])
    return fit.matrix(), fit.rms_residual


def compose(g_prev: np.ndarray, s_rel: np.ndarray) -> np.ndarray:
    """World of window k -> video world: ``G_k = G_{k-1} S_k``."""
    return g_prev @ s_rel


def sim3_parts(g: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
    """(scale, rotation, translation) of a 4x4 similarity."""
    s = float(np.cbrt(np.linalg.det(g[:3, :3])))
    return s, g[:3, :3] / s, g[:3, 3]


def map_cameras(g: np.ndarray, cam2world: np.ndarray) -> np.ndarray:
    """Rigid cam2world (..., 4, 4) of a window's world -> the video world (rigid, scaled centre)."""
    s, r, t = sim3_parts(g)
    out = cam2world.copy()
    out[..., :3, :3] = r @ cam2world[..., :3, :3]
    out[..., :3, 3] = s * cam2world[..., :3, 3] @ r.T + t
    return out


def map_points(g: np.ndarray, points: np.ndarray) -> np.ndarray:
    return (points @ g[:3, :3].T + g[:3, 3]).astype(np.float32)


def unmap_points(g: np.ndarray, points: np.ndarray) -> np.ndarray:
    s, r, t = sim3_parts(g)
    return ((points - t) @ r / s).astype(np.float32)


# ----------------------------------------------------------------------------- track hand-over


def handover_pixels(x: np.ndarray, cam2world: np.ndarray, intrinsics: np.ndarray, depth: np.ndarray,
                    tolerance: float) -> tuple[np.ndarray, np.ndarray]:
    """World points (M, 3) seen by a camera with its depth map (H, W): (visible (M,), flat pixel
    index (M,)) of the pixel each lands on (nearest pixel centre; -1 where not visible)."""
    h, w = depth.shape
    cam = (x - cam2world[:3, 3]) @ cam2world[:3, :3]
    z = cam[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        u = np.rint(intrinsics[0, 0] * cam[:, 0] / z + intrinsics[0, 2])
        v = np.rint(intrinsics[1, 1] * cam[:, 1] / z + intrinsics[1, 2])
    inside = np.isfinite(u) & np.isfinite(v) & (z > 0) & (u >= 0) & (u < w) & (v >= 0) & (v < h)
    idx = np.where(inside, v * w + u, 0).astype(np.int64)
    d = depth.reshape(-1)[idx]
    # the depth must agree both ways: nearer is occluded, farther is a silhouette pixel of the
    # surface behind (a track handed to it would take the wrong body's motion)
    visible = inside & (d > 0) & (np.abs(z - d) <= tolerance * d)
    return visible, np.where(visible, idx, -1)


def carry(weights: np.ndarray, twists: torch.Tensor, anchor: np.ndarray) -> np.ndarray:
    """``Exp(w . xi(t)) Exp(-w . xi(t0)) anchor`` for per-point weights (M, N), twists (T+1, N, 6)
    whose first row is at the anchor time t0, anchor points (M, 3) -> (T, M, 3)."""
    w = torch.from_numpy(np.ascontiguousarray(weights, np.float64))
    blended = torch.einsum("mn,tnc->tmc", w, twists.double())  # (T+1, M, 6), one product
    p = torch.from_numpy(np.ascontiguousarray(anchor, np.float64))
    src = se3.transform_points(-blended[0], p)
    return se3.transform_points(blended[1:], src[None]).float().numpy()


def window_twists_at(twists: np.ndarray, local_times: np.ndarray) -> torch.Tensor:
    """A window's base twists (W, N, 6) at local times: inside the window by index, past its end by
    base-space linear extrapolation (``model.interpolation``) through the twists of its middle and
    last frames: the mean se(3) velocity over the second half of the window, which a noisy last
    step would otherwise set (its noise then grows linearly with the distance extrapolated)."""
    tw = torch.from_numpy(np.asarray(twists, np.float64))
    n = tw.shape[0]
    t = np.asarray(local_times)
    out = torch.empty((t.size, *tw.shape[1:]), dtype=tw.dtype)
    inside = (t >= 0) & (t < n)
    out[torch.from_numpy(inside)] = tw[torch.from_numpy(t[inside].astype(np.int64))]
    if (~inside).any():
        anchors = [(n - 1) // 2, n - 1] if n > 1 else [0, 1]
        vals = tw[anchors] if n > 1 else torch.stack([tw[0], tw[0]])
        out[torch.from_numpy(~inside)] = interpolate_twists(vals[None], anchors, t[~inside], "linear")[0]
    return out


# ----------------------------------------------------------------------------- the stitcher


@dataclass
class WindowRecord:
    frames: tuple[int, int]
    sim3: np.ndarray  # window world -> video world
    sim3_relative: np.ndarray  # window world -> previous window's world
    fit_rms: float | None  # of the relative fit, in the previous window's units
    handed: float | None  # fraction of the tracks handed over at this window's first frame
    weights: np.ndarray  # (H, W, N)
    twists: np.ndarray  # (W, N, 6)
    forward_peak_bytes: int | None = None


@dataclass
class Stitcher:
    """Feed window outputs in order (``add``); each call yields the frame block it owns, mapped
    into the video world. Window outputs: numpy ``depth, depth_conf (W,H,W), cam2world (W,4,4),
    intrinsics (W,3,3), points (W,H,W,3), points0 (H,W,3), weights (H,W,N), twists, twists_raw
    (W,N,6), tracks (W,H,W,3)``, as the model gives them for one clip."""

    ranges: list[tuple[int, int]]
    occlusion_tolerance: float = 0.03
    inlier_fraction: float = 0.8
    seed: int = 0
    records: list[WindowRecord] = field(default_factory=list)

    def __post_init__(self):
        self._prev = None  # the previous window's outputs (its overlap frames are fitted on)
        self._owner = self._weights = self._anchor = None  # per-track state
        self._x_next = self._view_next = None  # tracks and the camera / depth at the next start
        self.points0 = None  # the video's frame-0 points, from window 0

    def add(self, out: dict) -> dict:
        k = len(self.records)
        a, b = self.ranges[k]
        nxt = self.ranges[k + 1][0] if k + 1 < len(self.ranges) else b
        if k == 0:
            g, rel, rms = np.eye(4), np.eye(4), None
        else:
            rel, rms = self._fit(self.ranges[k - 1], (a, b), self._prev, out)
            g = compose(self.records[-1].sim3, rel)
        s = sim3_parts(g)[0]
        own = slice(0, nxt - a) if k + 1 < len(self.ranges) else slice(0, b - a)
        block = {"cam2world": map_cameras(g, out["cam2world"][own]).astype(np.float32),
                 "intrinsics": out["intrinsics"][own].astype(np.float32),
                 "depth": (s * out["depth"][own]).astype(np.float32),
                 "depth_conf": out["depth_conf"][own].astype(np.float32),
                 "points": map_points(g, out["points"][own]),
                 "twists": out["twists"][own].astype(np.float32),
                 "twists_raw": out["twists_raw"][own].astype(np.float32)}
        handed = None
        if k == 0:
            block["tracks"] = out["tracks"][own].astype(np.float32)
            block["track_carry"] = np.full(block["tracks"].shape[:3], CARRY["predicted"], np.uint8)
            h, w = out["points0"].shape[:2]
            self._owner = np.zeros(h * w, np.int32)
            self._weights = out["weights"].reshape(h * w, -1).astype(np.float32)
            self._anchor = out["points0"].reshape(-1, 3).astype(np.float32)
            self.points0 = out["points0"]  # window 0's world is the video's
            self.records.append(WindowRecord((a, b), g, rel, rms, handed, out["weights"], out["twists"]))
            if k + 1 < len(self.ranges):
                self._x_next = out["tracks"][nxt - a].reshape(-1, 3).astype(np.float32)
        else:
            handed = self._handover(out, g)
            self.records.append(WindowRecord((a, b), g, rel, rms, handed, out["weights"], out["twists"]))
            block["tracks"], block["track_carry"] = self._tracks(a, nxt if k + 1 < len(self.ranges) else b,
                                                                 k + 1 < len(self.ranges), out)
        if k + 1 < len(self.ranges):
            t = nxt - a
            self._view_next = (map_cameras(g, out["cam2world"][t]), out["intrinsics"][t], s * out["depth"][t])
        self._prev = out
        return block

    def _fit(self, prev_range, cur_range, prev, cur) -> tuple[np.ndarray, float]:
        ip, ic = overlap_pairs(prev_range, cur_range)
        src = cur["points"][ic].reshape(-1, 3)
        dst = prev["points"][ip].reshape(-1, 3)
        wts = (cur["depth_conf"][ic] * prev["depth_conf"][ip]).reshape(-1)
        ok = np.isfinite(src).all(1) & np.isfinite(dst).all(1) & np.isfinite(wts) & (wts > 0) \
            & (cur["depth"][ic].reshape(-1) > 0) & (prev["depth"][ip].reshape(-1) > 0)
        idx = np.flatnonzero(ok)
        if idx.size < 3:
            raise ValueError(f"windows {prev_range} and {cur_range}: fewer than 3 valid overlapping points "
                             "to fit their Sim(3); pass a larger window.overlap")
        if idx.size > MAX_FIT_PAIRS:
            idx = np.sort(np.random.default_rng(self.seed).choice(idx, MAX_FIT_PAIRS, replace=False))
        return fit_sim3(src[idx].astype(np.float64), dst[idx].astype(np.float64), wts[idx].astype(np.float64),
                        self.inlier_fraction)

    def _handover(self, out: dict, g: np.ndarray) -> float:
        """At this window's first frame: visible tracks change owner to this window (module doc)."""
        k = len(self.records)
        cam, intr, depth = self._view_next
        visible, pix = handover_pixels(self._x_next, cam, intr, depth, self.occlusion_tolerance)
        n = out["weights"].shape[-1]
        self._owner[visible] = k
        self._weights[visible] = out["weights"].reshape(-1, n)[pix[visible]]
        self._anchor[visible] = unmap_points(g, self._x_next[visible])
        return float(visible.mean())

    def _tracks(self, a: int, stop: int, more: bool, out: dict) -> tuple[np.ndarray, np.ndarray]:
        """Frames [a, stop) of every track (and frame ``stop`` kept for the next hand-over)."""
        k = len(self.records) - 1
        times = np.arange(a, stop + 1 if more else stop)
        hw = self._owner.shape[0]
        x = np.empty((times.size, hw, 3), np.float32)
        code = np.empty((times.size, hw), np.uint8)
        for j in np.unique(self._owner):
            sel = np.flatnonzero(self._owner == j)
            rec = self.records[j]
            aj, bj = rec.frames
            local = np.concatenate([[0], times - aj])
            moved = carry(self._weights[sel], window_twists_at(rec.twists, local), self._anchor[sel])
            x[:, sel] = map_points(rec.sim3, moved)
            if j == k:
                code[:, sel] = CARRY["handed"]
            else:
                code[:, sel] = np.where(times[:, None] < bj, CARRY["owner"], CARRY["extrapolated"])
        h, w = out["points0"].shape[:2]
        if more:
            self._x_next = x[-1]
            x, code = x[:-1], code[:-1]
        return x.reshape(-1, h, w, 3), code.reshape(-1, h, w)

    def window_arrays(self) -> dict[str, np.ndarray]:
        """The per-window outputs (``window_*``) for predictions.npz."""
        r = self.records
        return {"window_frames": np.array([x.frames for x in r], np.int64),
                "window_sim3": np.stack([x.sim3 for x in r]).astype(np.float64),
                "window_sim3_relative": np.stack([x.sim3_relative for x in r]).astype(np.float64),
                "window_fit_rms": np.array([np.nan if x.fit_rms is None else x.fit_rms for x in r]),
                "window_handed": np.array([np.nan if x.handed is None else x.handed for x in r]),
                "window_weights": np.stack([x.weights for x in r]).astype(np.float32),
                "window_twists": np.stack([x.twists for x in r]).astype(np.float32)}

    def summary(self) -> list[dict]:
        return [{"frames": list(x.frames), "scale": sim3_parts(x.sim3)[0],
                 "fit_rms": x.fit_rms, "handed_fraction": x.handed,
                 "forward_peak_bytes": x.forward_peak_bytes} for x in self.records]


def run_windows(forward: Callable[[int, int], dict], ranges: list[tuple[int, int]], stitcher: Stitcher
                ) -> Iterator[tuple[int, dict]]:
    """Each window through ``forward(a, b)`` (one pass of the network on frames [a, b)) and the
    stitcher; yields (first frame, block of owned frames) as each window finishes."""
    for a, b in ranges:
        block = stitcher.add(forward(a, b))
        yield a, block
