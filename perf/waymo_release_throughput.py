"""dataset=waymo as released (v1 tfrecords, v2 parquet): seconds and peak memory per segment.

    python perf/waymo_release_throughput.py [--frames 10] [--cameras 5] [--window FRAMES] [--long-side 518]

One segment at the release's sizes is generated in the release's bytes (tests/waymo_release.py):
five 1920x1280 cameras (the release's side cameras are 1920x886: a slight overestimate), the TOP
lidar's 64x2650 range images with their per-pixel pose and four 200x600 short-range lasers, two
returns each. The conversion of the segment's first `--cameras` camera scenes (`dataset.cameras`;
windows of `--window` frames, default all) runs in a fresh subprocess (in-process job,
num_workers=0: one core, what one Ray task does) that reports its seconds and its peak RSS above the
RSS after imports. A release segment has about 198 frames; the per-frame cost measured here scales
the sizing in docs/cluster.md ("Sizing on paper").
"""
from __future__ import annotations

import argparse
import datetime
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402

HW = (1280, 1920)


def segment(frames: int):
    from scipy.spatial.transform import Rotation

    from tests import waymo_release as wr

    f = 2055.0  # about the release's FRONT camera
    cams = [wr.Camera(n, np.array([f, f, 960.0, 640.0, 0.04, -0.3, 0.0005, -0.0003, 0.0]),
                      wr.se3(Rotation.from_euler("z", yaw).as_matrix(), [1.5, 0.0, 2.1]))
            for n, yaw in ((1, 0.0), (2, 0.8), (3, -0.8), (4, 1.6), (5, -1.6))]
    top = wr.Laser(1, wr.se3(Rotation.from_euler("z", 0.02).as_matrix(), [1.43, 0.0, 2.18]), 2650,
                   wr.uniform(-0.31, 0.04, 64), listed=False, lo=-0.31, hi=0.04)
    short = [wr.Laser(n, wr.se3(Rotation.from_euler("z", yaw).as_matrix(), pos), 600,
                      np.linspace(-1.5, 0.5, 200), listed=True)
             for n, yaw, pos in ((2, 0.0, [4.1, 0, 0.7]), (3, 1.57, [3.2, 1.0, 0.9]), (4, -1.57, [3.2, -1.0, 0.9]),
                                 (5, 3.14, [-1.0, 0, 0.9]))]
    return wr.make_segment(frames, cameras=cams, lasers=[top] + short, hw=HW)


def config(root: Path, out: Path, long_side: int, frames: int, cameras: int) -> dict:
    """`frames`: the window length; `cameras`: cameras 1..cameras of the segment."""
    from pipeline.sources import job_config

    return job_config("waymo", root, layout="auto", cameras=list(range(1, cameras + 1)), window={"window_length": frames, "min_window_frames": 2, "frame_stride": 1},
                      job={"output_dir": str(out), "num_workers": 0, "progress": False,
                           "resolution": {"long_side": long_side}, "shard": {"max_samples": 1},
                           "ray": {"max_retries": 1, "object_store_memory": 200 * 2**20}})


def child(args) -> None:
    import cv2  # noqa: F401 - imports (webdataset pulls in torch) are not part of the conversion
    import pyarrow.parquet  # noqa: F401
    import webdataset  # noqa: F401

    from pipeline.job import run_job

    baseline = _status_mb("VmRSS")
    start = time.perf_counter()
    result = run_job(config(Path(args.root), Path(args.out), args.long_side, args.window or args.frames, args.cameras),
                     None)
    seconds = time.perf_counter() - start
    print(json.dumps({"seconds": seconds, "written": result.count("written"), "failed": result.failed,
                      "shard_bytes": sum(p["bytes"] for p in result.shards),
                      "reasons": [s.get("reason") for s in result.scenes if s.get("reason")],
                      "peak_rss_mb": _status_mb("VmHWM"), "baseline_rss_mb": baseline}))


def _status_mb(field: str) -> float:
    """VmRSS (now) or VmHWM (peak) of this process. Not ru_maxrss: Linux keeps that across exec,
    so a child would report its parent's peak (here the generated segment's)."""
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith(field + ":"):
            return int(line.split()[1]) / 1024
    return float("nan")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--frames", type=int, default=10)
    ap.add_argument("--cameras", type=int, default=5, choices=range(1, 6), help="camera scenes of the segment (1-5)")
    ap.add_argument("--window", type=int, default=None)
    ap.add_argument("--long-side", type=int, default=518)
    ap.add_argument("--child", action="store_true")
    ap.add_argument("--root")
    ap.add_argument("--out")
    args = ap.parse_args()
    if args.child:
        return child(args)
    from tests import waymo_release as wr

    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        start = time.perf_counter()
        seg = segment(args.frames)
        v1 = wr.write_v1(Path(tmp) / "v1" / "training" / "segment-a.tfrecord", seg)
        v2 = wr.write_v2(Path(tmp) / "v2" / "training", seg)
        print(f"generated {args.frames} frames in {time.perf_counter() - start:.0f} s: v1 {v1.stat().st_size / 2**20:.0f} MB, "
              f"v2 {sum(p.stat().st_size for p in v2.rglob('*.parquet')) / 2**20:.0f} MB", flush=True)
        del seg
        for layout in ("v1", "v2"):
            out = subprocess.run([sys.executable, __file__, "--child", "--root", str(Path(tmp) / layout),
                                  "--out", str(Path(tmp) / f"out_{layout}"), "--frames", str(args.frames),
                                  "--long-side", str(args.long_side), "--cameras", str(args.cameras),
                                  *(["--window", str(args.window)] if args.window else [])], capture_output=True, text=True,
                                 env={**os.environ, "PYTHONPATH": str(ROOT)})
            if out.returncode:
                raise SystemExit(out.stderr[-3000:])
            r = json.loads(out.stdout.strip().splitlines()[-1])
            rows.append((layout, r))
            print(layout, r, flush=True)
    n, f = args.cameras, args.frames
    print(f"\nmachine: {platform.processor() or platform.machine()}, {os.cpu_count()} CPUs, python "
          f"{platform.python_version()}; date {datetime.date.today()}; {n} camera scene(s) of one segment, {f} frames, "
          f"windows of {args.window or f}, long side {args.long_side}")
    print("| layout | cameras | frames | s per segment | s per camera scene | s per segment frame (all cameras) "
          "| s per camera frame | peak RSS MB | above imports MB | shard MB |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for layout, r in rows:
        s = r["seconds"]
        print(f"| {layout} | {n} | {f} | {s:.1f} | {s / n:.1f} | {s / f:.2f} | {s / (n * f):.2f} | "
              f"{r['peak_rss_mb']:.0f} | {r['peak_rss_mb'] - r['baseline_rss_mb']:.0f} | {r['shard_bytes'] / 2**20:.2f} |")


if __name__ == "__main__":
    main()
