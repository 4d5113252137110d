"""Scenes per second of the Kubric conversion with 1 and 2 Ray workers (parallel efficiency).

    python perf/preprocess_throughput.py [--scenes 8] [--long-side 518]

Scenes are built-in-sample scenes (24 frames, 128x128 raw) converted at the default sample
resolution; each scene is its own task (shard.max_samples=1). Ray start-up is excluded (one
warm-up scene first); the time is the wall time of the job.
"""
from __future__ import annotations

import argparse
import os
import platform
import tempfile
import time
from pathlib import Path

os.environ.setdefault("RAY_AUTH_MODE", "disabled")

import ray  # noqa: E402

from pipeline.job import run_job  # noqa: E402

from pipeline.sources import job_config  # noqa: E402
from pipeline.synthetic import write_sample_dataset  # noqa: E402


def config(root, out, workers, long_side):
    return job_config("kubric", root, job={"output_dir": str(out), "num_workers": workers, "progress": False,
                                           "resolution": {"long_side": long_side}, "shard": {"max_samples": 1},
                                           "ray": {"object_store_memory": 300 * 2**20}})


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--scenes", type=int, default=8)
    parser.add_argument("--long-side", type=int, default=518)
    args = parser.parse_args()
    tmp = Path(tempfile.mkdtemp())
    write_sample_dataset(tmp / "raw" / "train", num_scenes=args.scenes, seed=100)
    write_sample_dataset(tmp / "warm" / "train", num_scenes=1, seed=999)
    rates = {}
    for workers in (1, 2):
        ray.init(address="local", num_cpus=workers, include_dashboard=False, object_store_memory=300 * 2**20, log_to_driver=False)
        run_job(config(tmp / "warm", tmp / f"warm{workers}", workers, args.long_side))
        start = time.perf_counter()
        result = run_job(config(tmp / "raw", tmp / f"out{workers}", workers, args.long_side))
        elapsed = time.perf_counter() - start
        ray.shutdown()
        assert result.failed == 0
        rates[workers] = args.scenes / elapsed
        print(f"{workers} worker(s): {args.scenes} scenes in {elapsed:.1f} s = {rates[workers]:.2f} scenes/s")
    print(f"parallel efficiency with 2 workers: {rates[2] / (2 * rates[1]):.0%}")
    print(f"machine: {platform.machine()}, {os.cpu_count()} CPUs, load average {os.getloadavg()[0]:.2f}")


if __name__ == "__main__":
    main()
