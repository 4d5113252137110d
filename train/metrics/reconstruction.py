"""Point-cloud reconstruction metrics as DA3Bench's ``evaluate_3d_reconstruction`` defines them
(``DA3:src/depth_anything_3/bench/utils.py`` @ 2c21ea8; thresholds from ``utils/constants.py``).

* optional voxel down-sampling of both clouds (Open3D ``voxel_down_sample``: the mean of the points
  in each voxel of a grid whose origin is the cloud's minimum corner minus half a voxel);
* accuracy = mean distance from each predicted point to its nearest GT point, completeness = mean
  distance from each GT point to its nearest predicted point (KD-tree), overall (the "Chamfer"
  of DA3's tables) = (acc + comp) / 2;
* precision / recall = fraction of those distances **< threshold** (strict), F-score = their
  harmonic mean (0 when both are 0); an empty cloud gives inf distances and 0 scores.

Per-dataset threshold / down-sampling voxel (``DATASET_THRESHOLDS``): HiRoom and 7Scenes 0.05 m /
4/512 m, ETH3D 0.25 m / 5 x 4/512 m, ScanNet++ 0.05 m / 0.02 m. DTU's Chamfer uses the MVSNet
ObsMask / Plane protocol instead, which is not implemented here.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from ._array import as_numpy

DATASET_THRESHOLDS = {  # (F-score threshold in metres, down-sampling voxel in metres)
    "hiroom": (0.05, 4.0 / 512.0),
    "7scenes": (0.05, 4.0 / 512.0),
    "eth3d": (0.05 * 5, 4.0 / 512.0 * 5),
    "scannetpp": (0.05, 0.02),
}


def voxel_down_sample(points, voxel: float) -> np.ndarray:
    """Mean of the points in each occupied voxel (Open3D's grid: origin = min bound - voxel / 2)."""
    p = as_numpy(points, np.float64).reshape(-1, 3)
    if p.size == 0 or voxel is None or voxel <= 0:
        return p
    origin = p.min(axis=0) - 0.5 * voxel
    idx = np.floor((p - origin) / voxel).astype(np.int64)
    _, inv, counts = np.unique(idx, axis=0, return_inverse=True, return_counts=True)
    sums = np.zeros((counts.size, 3))
    np.add.at(sums, inv.reshape(-1), p)
    return sums / counts[:, None]


def reconstruction_metrics(pred_points, gt_points, threshold: float = 0.05, down_sample: float | None = None) -> dict:
    """acc, comp, overall (Chamfer), precision, recall, fscore of a predicted cloud against the GT."""
    pred = voxel_down_sample(pred_points, down_sample) if down_sample else as_numpy(pred_points, np.float64).reshape(-1, 3)
    gt = voxel_down_sample(gt_points, down_sample) if down_sample else as_numpy(gt_points, np.float64).reshape(-1, 3)
    if len(pred) == 0 or len(gt) == 0:
        inf = float("inf")
        return {"acc": inf, "comp": inf, "overall": inf, "precision": 0.0, "recall": 0.0, "fscore": 0.0,
                "num_pred": len(pred), "num_gt": len(gt)}
    d_pred = cKDTree(gt).query(pred)[0]  # accuracy: predicted -> nearest GT
    d_gt = cKDTree(pred).query(gt)[0]  # completeness: GT -> nearest predicted
    acc, comp = float(d_pred.mean()), float(d_gt.mean())
    prec, rec = float(np.mean(d_pred < threshold)), float(np.mean(d_gt < threshold))
    f = 2 * prec * rec / (prec + rec) if prec + rec > 0 else 0.0
    return {"acc": acc, "comp": comp, "overall": (acc + comp) / 2, "precision": prec, "recall": rec, "fscore": f,
            "num_pred": len(pred), "num_gt": len(gt)}
