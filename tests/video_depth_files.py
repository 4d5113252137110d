"""Writers of miniature video-depth releases in MonST3R's ``data/`` layout (the datasets' own bytes).

* Sintel ``.dpt``: little-endian float32 tag 202021.25, int32 width, int32 height, float32 depth;
* Bonn / KITTI: single-channel 16-bit PNG, depth * 5000 (Bonn) or * 256 (KITTI), 0 = invalid.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np


def write_dpt(path: Path, depth: np.ndarray) -> None:
    h, w = depth.shape
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(np.float32(202021.25).tobytes() + np.array([w, h], "<i4").tobytes()
                     + depth.astype("<f4").tobytes())


def write_png16(path: Path, depth: np.ndarray, factor: float) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    png = np.round(np.clip(depth, 0, None) * factor).astype(np.uint16)
    assert cv2.imwrite(str(path), png)


def write_sequence(root: Path, subset: str, name: str, depths, *, prepared: bool = True) -> list[Path]:
    """Write one sequence's GT frames; returns the files MonST3R's evaluation would read.

    Bonn: ``prepared`` writes ``depth_110`` (what prepare_bonn.py leaves); otherwise the raw
    ``depth/`` folder must hold >= 140 frames and frames [30:140] are the evaluated ones.
    KITTI: ``prepared`` writes ``groundtruth_depth_gathered``; otherwise the ``val`` annotation.
    """
    root = Path(root)
    out = []
    for i, d in enumerate(depths):
        if subset == "sintel":
            p = root / "sintel/training/depth" / name / f"frame_{i + 1:04d}.dpt"
            write_dpt(p, d)
        elif subset == "bonn":
            folder = "depth_110" if prepared else "depth"
            p = root / "bonn/rgbd_bonn_dataset" / f"rgbd_bonn_{name}" / folder / f"{1548266469.0 + i * 0.033:.6f}.png"
            write_png16(p, d, 5000.0)
        elif subset == "kitti":
            if prepared:
                p = root / "kitti/depth_selection/val_selection_cropped/groundtruth_depth_gathered" / name / f"{i + 5:010d}.png"
            else:
                drive = name[: -len("_02")]
                p = root / "kitti/val" / drive / "proj_depth/groundtruth/image_02" / f"{i + 5:010d}.png"
            write_png16(p, d, 256.0)
        else:
            raise ValueError(subset)
        out.append(p)
    return out


def quantised(depth: np.ndarray, subset: str) -> np.ndarray:
    """The depth a reader returns for ``depth`` after the PNG quantisation (0 -> -1)."""
    if subset == "sintel":
        return depth.astype(np.float32)
    f = 5000.0 if subset == "bonn" else 256.0
    q = np.round(np.clip(depth, 0, None) * f).astype(np.uint16).astype(np.float64) / f
    q[q == 0] = -1.0
    return q
