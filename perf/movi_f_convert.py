"""MOVi-F records per second decoded AND converted into shards, with 1 and 2 Ray workers.

    python perf/movi_f_convert.py [--repeat 8]

Builds a TFDS folder whose validation shard holds the test fixture's genuine record
(tests/fixtures/movi_f_tfds) repeated `--repeat` times (128x128, 24 frames), then runs the real job
(`dataset=movi_f`, default 518x518 output, one record per task). Ray start-up is excluded (a warm-up run first).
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
from tests.fixtures.movi_f_record import write_movi_f_tfds  # noqa: E402


def config(root, out, workers):
    return job_config("movi_f", root, config="128x128", version=None, splits=["validation"],
                      job={"output_dir": str(out), "num_workers": workers, "progress": False,
                           "resolution": {"long_side": 518}, "shard": {"max_samples": 1},
                           "ray": {"object_store_memory": 300 * 2**20}})


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--repeat", type=int, default=8)
    args = parser.parse_args()
    tmp = Path(tempfile.mkdtemp())
    root = write_movi_f_tfds(tmp / "tfds", copies=args.repeat)
    n = args.repeat
    for workers in (1, 2):
        ray.init(address="local", num_cpus=workers, include_dashboard=False, object_store_memory=300 * 2**20,
                 log_to_driver=False)
        warm = config(root, tmp / f"warm{workers}", workers)
        warm["limit"] = workers
        run_job(warm)
        start = time.perf_counter()
        result = run_job(config(root, tmp / f"out{workers}", workers))
        elapsed = time.perf_counter() - start
        ray.shutdown()
        assert result.failed == 0 and result.count("written") == n
        print(f"{workers} worker(s): {n} records decoded + converted in {elapsed:.1f} s = {n / elapsed:.2f} records/s")
    print(f"machine: {platform.machine()}, {os.cpu_count()} CPUs, load average {os.getloadavg()[0]:.2f}")


if __name__ == "__main__":
    main()
