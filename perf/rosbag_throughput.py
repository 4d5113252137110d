"""dataset=rosbag: frames/s converted from a ROS 2 bag, and peak memory against recording length.

    python perf/rosbag_throughput.py [--windows 10] [--window 48] [--long-side 518] [--storage mcap]

The bag is written by rosbags' own writer (tests/ros_bags.py): 640x480 sensor_msgs/CompressedImage
JPEG at 30 Hz, CameraInfo, TF at 30 Hz through map -> odom -> base_link -> camera_link -> optical
frame (/tf + /tf_static), no depth. Each conversion runs in a fresh subprocess (in-process job,
num_workers=0, so the number is one core's) that reports frames/s and its peak RSS; the same is
done for a bag of one window and for one `--windows` times longer, which shows whether memory
follows the recording's length (it should not: one time chunk = one window is read at a time),
also as the tracemalloc peak of Python-visible allocations (numpy's included).
Then the long bag is read and decoded alone (no windows or shards: the reader's own cost), and
converted with 2 Ray workers (chunks in parallel tasks, after a warm-up job that starts Ray and
both workers; the RSS there is the driver's).
"""
from __future__ import annotations

import argparse
import datetime
import json
import os
import platform
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("RAY_AUTH_MODE", "disabled")
ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402

HW = (480, 640)
K = np.array([[525.0, 0, 319.5], [0, 525.0, 239.5], [0, 0, 1]])


def write(path: Path, frames: int, storage: str) -> Path:
    from tests import ros_bags as rb

    return rb.write_bag(path, rb.BagSpec(frames=frames, image="jpeg", depth=None, hw=HW, k=K), storage)


def config(root: Path, out: Path, workers: int, window: int, long_side: int) -> dict:
    """`pipeline.preprocess dataset=rosbag` (conf/dataset/rosbag.yaml) with the benchmark's sizes."""
    from pipeline.sources import job_config

    cfg = job_config("rosbag", root, window_length=window, min_window_frames=12, chunk_windows=1)
    cfg.update(output_dir=str(out), num_workers=workers, limit=None, progress=False,
               resolution={"long_side": long_side, "multiple": 14}, shard={"max_samples": 1, "jpeg_quality": 95})
    cfg["ray"].update(object_store_memory=300 * 2**20)
    return cfg


def child(args) -> None:
    """One conversion; prints a JSON line with frames, seconds and peak RSS."""
    import cv2  # noqa: F401 - imports (webdataset pulls in torch) are not part of the conversion
    import webdataset  # noqa: F401
    from rosbags.typesys import Stores, get_typestore

    from pipeline.job import run_job

    get_typestore(Stores.ROS2_HUMBLE)  # rosbags builds its typestore once per process (about 1 s)
    baseline_mb = _rss_mb()
    cfg = config(Path(args.bag), Path(args.out), args.workers, args.window, args.long_side)
    if args.reader_only:  # read, sync and decode every frame, no windows or shards
        from pipeline.sources import build_source

        source = build_source(cfg)
        start = time.perf_counter()
        frames = 0
        for ref in source.list_scenes():
            scene = source.read_scene(ref)
            for a in range(0, scene.num_frames, args.window):
                frames += len(scene.load_rgb(np.arange(a, min(a + args.window, scene.num_frames))))
        print(json.dumps({"frames": frames, "seconds": time.perf_counter() - start, "failed": 0,
                          "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
                          "baseline_rss_mb": baseline_mb, "scenes": 0}))
        return
    if args.warmup:  # start Ray and its workers (and their imports) on another bag first
        run_job(config(Path(args.warmup), Path(args.out) / "warmup", args.workers, args.window, args.long_side), None)
        baseline_mb = _rss_mb()
    if args.traced:  # Python-visible allocations (numpy registers its buffers with tracemalloc)
        import tracemalloc

        tracemalloc.start()
    start = time.perf_counter()
    result = run_job(cfg, None)
    seconds = time.perf_counter() - start
    traced_mb = tracemalloc.get_traced_memory()[1] / 2**20 if args.traced else None
    frames = sum(s.get("samples", 0) for s in result.scenes) * args.window
    rss_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(json.dumps({"frames": frames, "seconds": seconds, "failed": result.failed, "peak_rss_mb": rss_mb,
                      "baseline_rss_mb": baseline_mb, "scenes": len(result.scenes), "traced_peak_mb": traced_mb}))


def _rss_mb() -> float:
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    return float("nan")


def run_child(bag: Path, out: Path, workers: int, args, reader_only: bool = False, warmup: Path | None = None,
              traced: bool = False) -> dict:
    cmd = [sys.executable, __file__, "--child", "--bag", str(bag), "--out", str(out), "--workers", str(workers),
           "--window", str(args.window), "--long-side", str(args.long_side)]
    cmd += (["--reader-only"] if reader_only else []) + (["--warmup", str(warmup)] if warmup else [])
    cmd += ["--traced"] if traced else []
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    line = subprocess.run(cmd, check=True, capture_output=True, text=True, env=env).stdout.strip().splitlines()[-1]
    return json.loads(line)


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("--windows", type=int, default=10)
    p.add_argument("--window", type=int, default=48)
    p.add_argument("--long-side", type=int, default=518)
    p.add_argument("--storage", default="mcap", choices=["mcap", "sqlite3"])
    p.add_argument("--child", action="store_true")
    p.add_argument("--bag")
    p.add_argument("--out")
    p.add_argument("--workers", type=int, default=0)
    p.add_argument("--reader-only", action="store_true")
    p.add_argument("--warmup")
    p.add_argument("--traced", action="store_true")
    args = p.parse_args()
    if args.child:
        return child(args)
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        for n_windows in (1, args.windows):
            frames = n_windows * args.window
            t = time.perf_counter()
            bag = write(tmp / f"bag{n_windows}", frames, args.storage)
            size = sum(f.stat().st_size for f in bag.rglob("*") if f.is_file())
            written = time.perf_counter() - t
            r = run_child(bag, tmp / f"out{n_windows}", 0, args)
            rows.append({"windows": n_windows, "frames_in_bag": frames, "bag_mb": size / 2**20, "workers": 1,
                         **r, "write_s": written})
            print(rows[-1], flush=True)
        r = run_child(tmp / f"bag{args.windows}", tmp / "out_read", 0, args, reader_only=True)
        rows.append({"windows": args.windows, "frames_in_bag": args.windows * args.window, "workers": "1, reader only",
                     "bag_mb": rows[-1]["bag_mb"], **r})
        print(rows[-1], flush=True)
        traced = {n: run_child(tmp / f"bag{n}", tmp / f"out_traced{n}", 0, args, traced=True)["traced_peak_mb"]
                  for n in (1, args.windows)}
        print("traced peak (MB):", traced, flush=True)
        warm = write(tmp / "warmup", 2 * args.window, args.storage)  # two chunks: both workers start
        r = run_child(tmp / f"bag{args.windows}", tmp / "out_ray", 2, args, warmup=warm)
        rows.append({"windows": args.windows, "frames_in_bag": args.windows * args.window, "workers": 2,
                     "bag_mb": rows[-1]["bag_mb"], **r})  # RSS: the driver's; each Ray worker reads one chunk
        print(rows[-1], flush=True)
    print(f"\n{datetime.date.today()} {platform.machine()} {os.cpu_count()} CPUs, {platform.python_version()}, "
          f"storage {args.storage}, long side {args.long_side}, window {args.window}")
    print("| bag | bag size (MB) | frames written | workers | frames/s | peak RSS (MB) | RSS after imports (MB) | "
          "growth (MB) |\n|---|---|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['windows']} window(s) | {r.get('bag_mb', float('nan')):.1f} | {r['frames']} | {r['workers']} | "
              f"{r['frames'] / r['seconds']:.1f} | {r['peak_rss_mb']:.0f} | {r['baseline_rss_mb']:.0f} | "
              f"{r['peak_rss_mb'] - r['baseline_rss_mb']:.0f} |")
    print(f"\ntracemalloc peak of the conversion, 1 window: {traced[1]:.1f} MB, {args.windows} windows: "
          f"{traced[args.windows]:.1f} MB")


if __name__ == "__main__":
    main()
