"""Scenes per second of the stage III readers (VKITTI2 raw with dense rigid motion, ScanNet++,
ARKitScenes raw, HyperSim, Waymo) with 1 and 2 Ray workers.

    python perf/readers_static_throughput.py [--scenes 4] [--frames 24] [--long-side 518] [--readers ...]

Scenes are generated in each dataset's own bytes (tests/fake_datasets.py) at release-like sizes:
VKITTI2 375x1242, ScanNet++ (CUT3R) 584x876, ARKitScenes lowres 192x256 (rotated sensor frames),
HyperSim 768x1024, Waymo (CUT3R) 341x512. One window per scene (window_length = frames), each
scene its own task (shard.max_samples = 1). Ray start-up is excluded (a warm-up run first).
"""
from __future__ import annotations

import argparse
import datetime
import os
import platform
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("RAY_AUTH_MODE", "disabled")
sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import ray  # noqa: E402

from pipeline.job import run_job  # noqa: E402

from pipeline.sources import job_config  # noqa: E402
from tests import fake_datasets as fd  # noqa: E402

SIZES = {"vkitti2": (375, 1242), "scannetpp": (584, 876), "arkitscenes": (256, 192), "hypersim": (768, 1024),
         "waymo": (341, 512)}


def write(reader: str, root: Path, i: int, frames: int) -> None:
    hw = SIZES[reader]
    static = reader in ("scannetpp", "arkitscenes", "hypersim")
    sc = fd.make_rigid_scene(frames, hw, seed=i, with_object=not static, sky=not static)
    if reader == "vkitti2":
        fd.write_vkitti2_raw(root / f"Scene{i:02d}" / "clone", {0: sc})
    elif reader == "scannetpp":
        fd.write_scannetpp(root / f"scene{i:02d}", sc)
    elif reader == "arkitscenes":
        fd.write_arkitscenes_raw(root, "Training", f"4000{i:04d}", sc, sky="Left")
    elif reader == "hypersim":
        fd.write_hypersim_preprocessed(root / f"ai_001_{i:03d}" / "cam_00", sc)
    else:
        fd.write_waymo_preprocessed(root / f"segment-{i:02d}", sc)


def config(reader: str, root: Path, out: Path, workers: int, frames: int, long_side: int) -> dict:
    return job_config(reader, root, layout="raw" if reader in ("vkitti2", "arkitscenes") else "preprocessed",
                      window={"window_length": frames, "min_window_frames": 2, "frame_stride": 1},
                      job={"output_dir": str(out), "num_workers": workers, "progress": False,
                           "resolution": {"long_side": long_side}, "shard": {"max_samples": 1},
                           "ray": {"max_retries": 1, "object_store_memory": 200 * 2**20}})


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--scenes", type=int, default=4)
    ap.add_argument("--frames", type=int, default=24)
    ap.add_argument("--long-side", type=int, default=518)
    ap.add_argument("--readers", nargs="*", default=list(SIZES))
    args = ap.parse_args()
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for reader in args.readers:
            root = Path(tmp) / reader
            for i in range(args.scenes):
                write(reader, root, i, args.frames)
            for workers in (1, 2):
                ray.init(address="local", num_cpus=workers, include_dashboard=False, log_to_driver=False,
                         object_store_memory=200 * 2**20,
                         runtime_env={"env_vars": {"PYTHONPATH": str(Path(__file__).resolve().parent.parent)}})
                run_job(config(reader, root, Path(tmp) / "warm", workers, args.frames, args.long_side))  # warm-up
                start = time.perf_counter()
                result = run_job(config(reader, root, Path(tmp) / f"out{workers}", workers, args.frames,
                                        args.long_side))
                seconds = time.perf_counter() - start
                ray.shutdown()
                motion = "dense_rigid" if reader == "vkitti2" else "none"
                rows.append((reader, workers, args.scenes / seconds, result.count("written"), seconds, motion))
                print(f"{reader:12s} workers={workers} {args.scenes / seconds:6.2f} scenes/s "
                      f"({result.count('written')}/{args.scenes} written, {seconds:.1f} s)", flush=True)
    print(f"\nmachine: {platform.processor() or platform.machine()}, {os.cpu_count()} CPUs, python "
          f"{platform.python_version()}; date {datetime.date.today()}; {args.scenes} scenes x {args.frames} frames, "
          f"long side {args.long_side}")
    print("| reader | source size | motion | workers | scenes/s | written |")
    print("|---|---|---|---|---|---|")
    for reader, workers, rate, written, _, motion in rows:
        print(f"| {reader} | {SIZES[reader][0]}x{SIZES[reader][1]} | {motion} | {workers} | {rate:.2f} | {written} |")


if __name__ == "__main__":
    main()
