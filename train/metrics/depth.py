"""Video depth metrics: AbsRel and delta < 1.25 with one alignment per sequence.

Protocol (``reference/metrics.md`` §3, MonST3R ``dust3r/depth_eval.py``, CUT3R
``eval/video_depth``):

* the prediction is resized to the GT resolution with cv2 INTER_CUBIC;
* valid pixels: ``gt > 0`` and ``gt < max_depth`` (no cap when None); all frames of a sequence
  are stacked, so one alignment is fitted per sequence;
* alignments: ``median`` (s = median g / median p), ``scale`` (CUT3R/4RC: L1 IRLS, 10
  iterations, s >= 1e-3), ``scale&shift`` (MonST3R "lad2": Adam on sum |s p + t - g|,
  lr 1e-4, <= 1000 steps, stop when |delta loss| < 1e-6, start s = median ratio, t = 0; an
  *unconverged* fit by design, reproduced step by step), ``lstsq`` (least-squares scale and
  shift), ``none`` / ``metric``;
* optional clip of the aligned prediction (Sintel: 70);
* AbsRel = mean |p - g| / g; delta_k = fraction with max(p/g, g/p) < 1.25^k (strict) after
  p >= 1e-5; aggregation over sequences weighted by valid pixels.

Dataset presets (:data:`DATASET_CAPS`): sintel max 70 + clip 70, bonn max 70, kitti none.
"""

from __future__ import annotations

from typing import Mapping, Sequence

import numpy as np

from ._array import as_numpy

ALIGNMENTS = ("median", "scale", "scale&shift", "lstsq", "none", "metric")
DATASET_CAPS = {
    "sintel": {"max_depth": 70.0, "post_clip_max": 70.0},
    "bonn": {"max_depth": 70.0, "post_clip_max": None},
    "kitti": {"max_depth": None, "post_clip_max": None},
    "nyu": {"max_depth": None, "post_clip_max": None},
}


def _resize_to(pred: np.ndarray, hw) -> np.ndarray:
    import cv2

    if pred.shape[-2:] == tuple(hw):
        return pred
    h, w = hw
    return np.stack([cv2.resize(f.astype(np.float32), (w, h), interpolation=cv2.INTER_CUBIC) for f in pred]).astype(
        np.float64
    )


def lad_adam(pred, gt, s_init: float, t_init: float = 0.0, lr: float = 1e-4, max_iters: int = 1000, tol: float = 1e-6):
    """MonST3R's scale&shift: torch-Adam (betas 0.9/0.999, eps 1e-8) steps on sum |s p + t - g|.

    Written out in numpy so it needs no torch; the stopping rule compares the loss before each
    step with the previous one, as the reference loop does.
    """
    params = np.array([s_init, t_init], dtype=np.float64)
    m = np.zeros(2)
    v = np.zeros(2)
    b1, b2, eps = 0.9, 0.999, 1e-8
    prev = None
    for step in range(1, max_iters + 1):
        r = params[0] * pred + params[1] - gt
        loss = np.sum(np.abs(r))
        sg = np.sign(r)  # d|r|/dr, 0 at r = 0 like torch
        grad = np.array([np.sum(sg * pred), np.sum(sg)])
        m = b1 * m + (1 - b1) * grad
        v = b2 * v + (1 - b2) * grad * grad
        m_hat = m / (1 - b1**step)
        v_hat = v / (1 - b2**step)
        params = params - lr * m_hat / (np.sqrt(v_hat) + eps)
        if prev is not None and abs(prev - loss) < tol:
            break
        prev = loss
    return float(params[0]), float(params[1])


def irls_scale(pred, gt, iterations: int = 10) -> float:
    """CUT3R/4RC scale: start at mean(g)/mean(p), then L1 IRLS (Weiszfeld), clamp at 1e-3."""
    s = np.mean(gt) / np.mean(pred)
    for _ in range(iterations):
        w = 1.0 / (np.abs(s * pred - gt) + 1e-8)
        s = np.sum(w * pred * gt) / np.sum(w * pred * pred)
    return float(max(s, 1e-3))


def align_depth(pred: np.ndarray, gt: np.ndarray, alignment: str):
    """Return (s, t) such that ``s * pred + t`` is the aligned prediction (1-D valid pixels)."""
    if alignment == "median":
        return float(np.median(gt) / np.median(pred)), 0.0
    if alignment == "scale":
        return irls_scale(pred, gt), 0.0
    if alignment == "scale&shift":
        return lad_adam(pred, gt, s_init=float(np.median(gt) / np.median(pred)))
    if alignment == "lstsq":
        a = np.stack([pred, np.ones_like(pred)], axis=1)
        (s, t), *_ = np.linalg.lstsq(a, gt, rcond=None)
        return float(s), float(t)
    if alignment in ("none", "metric"):
        return 1.0, 0.0
    raise ValueError(f"unknown alignment {alignment!r}; choose from {ALIGNMENTS}")


def video_depth(
    pred,
    gt,
    alignment: str = "median",
    max_depth: float | None = None,
    *,
    dataset: str | None = None,
    post_clip_max: float | None = None,
    mask=None,
) -> dict:
    """Depth metrics of one sequence, (t, h, w) or (h, w) arrays (planar depth).

    ``dataset`` ('sintel', 'bonn', 'kitti', 'nyu') sets ``max_depth`` and ``post_clip_max``
    from :data:`DATASET_CAPS` (explicit arguments win). ``mask`` (same shape as gt) further
    restricts the valid pixels. Returns ``abs_rel``, ``delta_1`` (delta < 1.25), ``delta_2``,
    ``delta_3``, ``sq_rel``, ``rmse``, ``log_rmse``, ``valid_pixels``, ``scale``, ``shift``,
    ``alignment``. With no valid pixel every metric is NaN and ``valid_pixels`` 0.
    """
    if dataset is not None:
        caps = DATASET_CAPS[dataset.lower()]
        max_depth = caps["max_depth"] if max_depth is None else max_depth
        post_clip_max = caps["post_clip_max"] if post_clip_max is None else post_clip_max
    g = as_numpy(gt, np.float64)
    p = as_numpy(pred, np.float64)
    if g.ndim == 1:  # a plain vector of pixels (hand checks)
        g, p = g[None, None], p[None, None]
    elif g.ndim == 2:
        g, p = g[None], p[None]
    p = _resize_to(p.reshape((-1,) + p.shape[-2:]), g.shape[-2:])
    valid = g > 0
    if max_depth is not None:
        valid &= g < max_depth
    if mask is not None:
        valid &= as_numpy(mask).astype(bool).reshape(valid.shape)
    gv, pv = g[valid], p[valid]
    nan = float("nan")
    if gv.size == 0:
        keys = ("abs_rel", "sq_rel", "rmse", "log_rmse", "delta_1", "delta_2", "delta_3", "scale", "shift")
        return {**{k: nan for k in keys}, "valid_pixels": 0, "alignment": alignment}
    s, t = align_depth(pv, gv, alignment)
    pa = s * pv + t
    if post_clip_max is not None:
        pa = np.minimum(pa, post_clip_max)
    err = pa - gv
    pc = np.maximum(pa, 1e-5)
    ratio = np.maximum(pc / gv, gv / pc)
    return {
        "abs_rel": float(np.mean(np.abs(err) / gv)),
        "sq_rel": float(np.mean(err**2 / gv)),
        "rmse": float(np.sqrt(np.mean(err**2))),
        "log_rmse": float(np.sqrt(np.mean((np.log(pc) - np.log(gv)) ** 2))),
        "delta_1": float(np.mean(ratio < 1.25)),
        "delta_2": float(np.mean(ratio < 1.25**2)),
        "delta_3": float(np.mean(ratio < 1.25**3)),
        "valid_pixels": int(gv.size),
        "scale": s,
        "shift": t,
        "alignment": alignment,
    }


def aggregate_video_depth(per_sequence: Sequence[Mapping]) -> dict:
    """Average per-sequence metrics weighted by valid pixels (a dataset-wide pixel mean)."""
    seqs = [s for s in per_sequence if s["valid_pixels"] > 0]
    if not seqs:
        raise ValueError("no sequence has valid pixels")
    w = np.array([s["valid_pixels"] for s in seqs], np.float64)
    keys = ("abs_rel", "sq_rel", "rmse", "log_rmse", "delta_1", "delta_2", "delta_3")
    out = {k: float(np.average([s[k] for s in seqs], weights=w)) for k in keys}
    out["valid_pixels"] = int(w.sum())
    out["num_sequences"] = len(seqs)
    return out
