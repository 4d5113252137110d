"""Pictures of a training step for TensorBoard: the assignment map and tracks drawn on a frame.

Pure functions on numpy arrays (``assignment_map``, ``grid_pixels``, ``project``, ``draw_tracks``,
``render``) plus ``snapshot``, which takes what a training step already computed (model outputs and
``train.targets.prepare`` targets), keeps the first clip only and moves the few arrays needed to
the CPU. Conventions are the project's: OpenCV camera axes, ``cam2world`` per frame with
world = frame-0 camera, pixel centres at integer coordinates, RGB images.
"""
from __future__ import annotations

import colorsys

import cv2
import numpy as np

# Fixed, distinct RGB colours per motion base (Tableau 10, then its light variants).
PALETTE = np.array([
    (31, 119, 180), (255, 127, 14), (44, 160, 44), (214, 39, 40), (148, 103, 189),
    (140, 86, 75), (227, 119, 194), (127, 127, 127), (188, 189, 34), (23, 190, 207),
    (174, 199, 232), (255, 187, 120), (152, 223, 138), (255, 152, 150), (197, 176, 213),
    (196, 156, 148), (247, 182, 210), (199, 199, 199), (219, 219, 141), (158, 218, 229),
], np.uint8)
PRED_COLOUR = (255, 48, 48)   # predicted tracks: red
GT_COLOUR = (48, 255, 48)     # ground-truth tracks: green


def base_colours(n: int) -> np.ndarray:
    """(n, 3) uint8 RGB, the same colour for base i whatever n (golden-angle hues past 20)."""
    if n <= len(PALETTE):
        return PALETTE[:n].copy()
    extra = [colorsys.hsv_to_rgb((i * 0.618033988749895) % 1.0, 0.75, 0.95) for i in range(n - len(PALETTE))]
    return np.concatenate([PALETTE, (np.array(extra) * 255).round().astype(np.uint8)])


def to_uint8(image: np.ndarray) -> np.ndarray:
    """(H, W, 3) float in [0, 1] or uint8 -> contiguous uint8."""
    image = np.asarray(image)
    if image.dtype != np.uint8:
        image = (np.clip(np.nan_to_num(image.astype(np.float32)), 0.0, 1.0) * 255.0).round().astype(np.uint8)
    return np.ascontiguousarray(image)


def assignment_map(image: np.ndarray, weights: np.ndarray, num_bases: int | None = None,
                   alpha: float = 0.5) -> np.ndarray:
    """Argmax base per pixel, each base its ``base_colours`` colour, blended over ``image``.

    ``weights``: (H, W, N) assignment weights, or (H, W) integer labels already argmaxed (then
    ``num_bases`` fixes the palette). Returns (H, W, 3) uint8 RGB."""
    weights = np.asarray(weights)
    if weights.ndim == 3:
        num_bases = weights.shape[-1]
        labels = np.argmax(np.nan_to_num(weights.astype(np.float32), nan=-np.inf), axis=-1)
    else:
        labels = weights.astype(np.int64)
        num_bases = int(num_bases if num_bases is not None else labels.max() + 1)
    colours = base_colours(num_bases)[np.clip(labels, 0, num_bases - 1)].astype(np.float32)
    out = (1.0 - alpha) * to_uint8(image).astype(np.float32) + alpha * colours
    return out.round().clip(0, 255).astype(np.uint8)


def grid_pixels(valid: np.ndarray, num: int = 64) -> tuple[np.ndarray, np.ndarray]:
    """Rows and columns of a regular grid of about ``num`` pixels, only those where ``valid``."""
    h, w = valid.shape
    side = max(1, int(round(np.sqrt(num))))
    rows = np.linspace(0, h - 1, side + 2)[1:-1].round().astype(np.int64)
    cols = np.linspace(0, w - 1, side + 2)[1:-1].round().astype(np.int64)
    r, c = (a.reshape(-1) for a in np.meshgrid(rows, cols, indexing="ij"))
    keep = np.asarray(valid, bool)[r, c]
    return r[keep], c[keep]


def project(points: np.ndarray, intrinsics: np.ndarray, cam2world: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """World points (S, n, 3) seen by camera t at frame t -> pixels (S, n, 2) (u, v) and depth z (S, n).

    ``intrinsics`` (S, 3, 3) in pixels, ``cam2world`` (S, 4, 4), OpenCV axes."""
    p = np.asarray(points, np.float64)
    world2cam = np.linalg.inv(np.asarray(cam2world, np.float64))
    cam = np.einsum("sij,snj->sni", world2cam[:, :3, :3], p) + world2cam[:, None, :3, 3]
    k = np.asarray(intrinsics, np.float64)
    z = cam[..., 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        u = k[:, None, 0, 0] * cam[..., 0] / z + k[:, None, 0, 2]
        v = k[:, None, 1, 1] * cam[..., 1] / z + k[:, None, 1, 2]
    return np.stack((u, v), axis=-1), z


def draw_tracks(image: np.ndarray, tracks: list[tuple[np.ndarray, np.ndarray, tuple[int, int, int]]],
                scale: int = 1, min_depth: float = 1e-6) -> np.ndarray:
    """Polylines of pixel trajectories on ``image`` (H, W, 3), upscaled ``scale`` times (nearest).

    ``tracks``: (uv (S, n, 2), z (S, n), RGB colour) sets, drawn in order; a trajectory is cut where
    a point is behind the camera or not finite. A dot marks each trajectory's last point."""
    img = to_uint8(image)
    if scale > 1:
        img = cv2.resize(img, (img.shape[1] * scale, img.shape[0] * scale), interpolation=cv2.INTER_NEAREST)
    img = img.copy() if img is image else np.ascontiguousarray(img)  # never draw on the caller's array
    shift = 4  # sub-pixel coordinates for cv2
    limit = 8 * max(img.shape)  # far outside: clipped, never an int overflow
    for uv, z, colour in tracks:
        uv, z = np.asarray(uv, np.float64), np.asarray(z, np.float64)
        ok = np.isfinite(uv).all(-1) & np.isfinite(z) & (z > min_depth)
        # pixel centre u of the original image sits at u * scale + (scale - 1) / 2 after upscaling
        pix = np.clip(uv * scale + (scale - 1) / 2.0, -limit, limit)
        fixed = np.round(pix * (1 << shift)).astype(np.int32)
        colour = tuple(int(c) for c in colour)
        for n in range(uv.shape[1]):
            runs, run = [], []
            for t in range(uv.shape[0]):
                if ok[t, n]:
                    run.append(fixed[t, n])
                elif run:
                    runs.append(run)
                    run = []
            if run:
                runs.append(run)
            for r in runs:
                if len(r) > 1:
                    cv2.polylines(img, [np.array(r, np.int32).reshape(-1, 1, 2)], False, colour, 1, cv2.LINE_AA, shift)
            if ok[-1, n]:
                cv2.circle(img, tuple(int(x) for x in fixed[-1, n]), 2 << shift, colour, -1, cv2.LINE_AA, shift)
    return img


def render(snap: dict, min_side: int = 256) -> dict[str, np.ndarray]:
    """``snapshot`` -> {"assignment": (H, W, 3), "tracks": (sH, sW, 3)} uint8 RGB images.

    Tracks: predicted (red) and, for dense clips, ground truth (green) trajectories of the grid
    pixels, projected into each frame t with the GT camera of frame t, drawn on the last frame,
    which is upscaled so that its long side is at least ``min_side``."""
    h, w = snap["image_last"].shape[:2]
    scale = max(1, int(np.ceil(min_side / max(h, w))))
    sets = []
    if snap.get("gt") is not None:
        sets.append((*project(snap["gt"], snap["intrinsics"], snap["cam2world"]), GT_COLOUR))
    sets.append((*project(snap["pred"], snap["intrinsics"], snap["cam2world"]), PRED_COLOUR))
    return {"assignment": assignment_map(snap["image0"], snap["labels"], snap["num_bases"]),
            "tracks": draw_tracks(snap["image_last"], sets, scale=scale)}


def snapshot(out, tg: dict, num_points: int = 64, clip: int = 0) -> dict:
    """The arrays ``render`` needs, for clip ``clip`` of a step's outputs ``out`` and targets ``tg``
    (no forward pass; detached, on the CPU). Grid pixels are taken where frame-0 depth is valid."""
    import torch

    with torch.no_grad():
        images = tg["images"][clip]  # (S, 3, H, W) in [0, 1]
        valid0 = tg["valid"][clip, 0].cpu().numpy()
        rows, cols = grid_pixels(valid0, num_points)
        r, c = torch.as_tensor(rows, device=images.device), torch.as_tensor(cols, device=images.device)
        weights = out["weights"][clip]
        dense = "tracks" in tg and bool(tg["has_dense"][clip])
        return {
            "image0": images[0].permute(1, 2, 0).float().cpu().numpy(),
            "image_last": images[-1].permute(1, 2, 0).float().cpu().numpy(),
            "labels": weights.detach().float().nan_to_num(nan=-float("inf")).argmax(-1).cpu().numpy(),
            "num_bases": int(weights.shape[-1]),
            "pred": out["tracks"][clip][:, r, c].detach().float().cpu().numpy(),
            "gt": tg["tracks"][clip][:, r, c].float().cpu().numpy() if dense else None,
            "intrinsics": tg["intrinsics"][clip].float().cpu().numpy(),
            "cam2world": tg["cam2world"][clip].float().cpu().numpy(),
        }
