"""Time and peak memory of DA3Bench's unposed fusion (``train.benchmarks.da3bench.fuse_unposed``)
as the number of views grows: the views are streamed into a voxel-mean grid, so the peak should
follow the occupied voxels and one view's pixels, not the number of views.

    python -m benchmarks.da3bench_fusion_memory [--views 4 16] [--hw 768 1024] [--voxel-subset scannetpp]

Each run is a fresh process: ``--views`` fronto-parallel cameras 2 cm apart look at the plane
z = 3 m (constant depth at a quarter of ``--hw``, the model resolution), fused at ``--hw`` with the
voxel of ``--voxel-subset``; reported: seconds, peak RSS before / after, fused points, and the bytes
the whole stack of back-projected points (views x H x W x 3 float64) would need.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys

CHILD = r"""
import json, resource, sys, time
import numpy as np
from train.benchmarks.da3bench import fuse_unposed
n, h, w, subset = int(sys.argv[1]), int(sys.argv[2]), int(sys.argv[3]), sys.argv[4]
c2w = np.tile(np.eye(4), (n, 1, 1))
c2w[:, 0, 3] = 0.02 * np.arange(n)
c2w[:, 1, 3] = 0.02 * (np.arange(n) % 3)
k = np.array([[w / 4, 0, w / 8], [0, w / 4, h / 8], [0, 0, 1]])
depth = np.full((n, h // 4, w // 4), 3.0, np.float32)
before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
t0 = time.perf_counter()
pts, scale = fuse_unposed(subset, (((h, w), None, None) for _ in range(n)), depth, np.tile(k, (n, 1, 1)), c2w, c2w)
print(json.dumps({"views": n, "hw": [h, w], "seconds": round(time.perf_counter() - t0, 2),
                  "rss_before_mib": round(before / 1024), "rss_peak_mib": round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024),
                  "fused_points": len(pts), "all_views_points_mib": round(n * h * w * 24 / 2**20)}))
"""


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--views", type=int, nargs="+", default=[4, 16])
    ap.add_argument("--hw", type=int, nargs=2, default=[768, 1024])
    ap.add_argument("--voxel-subset", default="scannetpp")
    a = ap.parse_args()
    for n in a.views:
        out = subprocess.run([sys.executable, "-c", CHILD, str(n), *map(str, a.hw), a.voxel_subset],
                             check=True, capture_output=True, text=True)
        print(out.stdout.strip(), flush=True)


if __name__ == "__main__":
    main()
