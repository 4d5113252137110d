"""A miniature TAPVid-3D release in the released files' own format, for the benchmark tests.

Per video one ``.npz`` under ``<root>/<subset>/`` as tapnet's generation scripts write it
(``np.savez`` of ``images_jpeg_bytes`` = a list of JPEG byte strings, stored by numpy as a ``|S``
array, ``queries_xyt`` (N, 3) as (x, y, t), ``tracks_XYZ`` (T, N, 3) in each frame's camera,
``visibility`` (T, N) bool, ``fx_fy_cx_cy`` (4,), ``extrinsics_w2c`` (T, 4, 4) for adt/drivetrack).
Points project inside the image, so the ground truth is consistent with its intrinsics.
"""
from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np


def write_video(path: Path, seed: int, t: int = 6, n: int = 20, h: int = 48, w: int = 64,
                extrinsics: bool = True) -> dict:
    rng = np.random.default_rng(seed)
    fx_fy_cx_cy = np.array([60.0, 60.0, w / 2, h / 2])
    z = rng.uniform(2.0, 6.0, (t, n, 1))
    u = rng.uniform(0, w, (t, n, 1))
    v = rng.uniform(0, h, (t, n, 1))
    tracks = np.concatenate([(u - w / 2) * z / 60.0, (v - h / 2) * z / 60.0, z], -1).astype(np.float32)
    vis = rng.random((t, n)) > 0.25
    qt = rng.integers(0, t, n)
    vis[qt, np.arange(n)] = True
    queries = np.stack([u[qt, np.arange(n), 0], v[qt, np.arange(n), 0], qt], 1).astype(np.float32)
    frames = [rng.integers(0, 255, (h, w, 3), dtype=np.uint8) for _ in range(t)]
    jpegs = [cv2.imencode(".jpg", f)[1].tobytes() for f in frames]
    arrays = dict(images_jpeg_bytes=jpegs, queries_xyt=queries, tracks_XYZ=tracks, visibility=vis,
                  fx_fy_cx_cy=fx_fy_cx_cy)
    if extrinsics:
        arrays["extrinsics_w2c"] = np.tile(np.eye(4, dtype=np.float32), (t, 1, 1))
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "wb") as fh:
        np.savez(fh, **arrays)
    return {"tracks_XYZ": tracks, "visibility": vis, "queries_xyt": queries, "fx_fy_cx_cy": fx_fy_cx_cy,
            "image_hw": (h, w)}


def write_release(root: Path, videos: dict[str, list[str]], **kw) -> dict:
    """``videos`` = {subset: [file names]} -> {(subset, file name): ground-truth arrays}."""
    out = {}
    for s_i, (subset, names) in enumerate(videos.items()):
        for i, name in enumerate(names):
            out[(subset, name)] = write_video(Path(root) / subset / name, seed=100 * s_i + i,
                                              extrinsics=subset != "pstudio", **kw)
    return out


def write_predictions(pred_dir: Path, gt: dict, transform=None) -> None:
    """The reference evaluator's prediction layout: ``<pred_dir>/<subset>/<same name>.npz``."""
    for (subset, name), g in gt.items():
        tracks, vis = g["tracks_XYZ"], g["visibility"]
        if transform is not None:
            tracks, vis = transform(subset, name, tracks, vis)
        p = Path(pred_dir) / subset / name
        p.parent.mkdir(parents=True, exist_ok=True)
        np.savez(p, tracks_XYZ=tracks, visibility=vis)
