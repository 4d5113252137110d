"""The smoke curriculum's data: the built-in sample converted to shards at a small resolution."""
from __future__ import annotations

from pathlib import Path

from pipeline.shards import shard_paths


def ensure_sample_shards(root: str | Path, sample: dict) -> Path:
    """Make <root>/<dataset>/{train,validation}/*.tar from the built-in sample unless present."""
    root = Path(root)
    name = sample.get("dataset", "kubric")
    if shard_paths(root / name / "train") if (root / name / "train").exists() else []:
        return root
    from pipeline.job import run_job
    from pipeline.sample_data import ensure_builtin_sample

    raw = ensure_builtin_sample(name, {"dir": str(root / "raw" / name), "splits": dict(sample["splits"]),
                                       "seed": sample.get("seed", 0), "num_frames": sample.get("num_frames", 24),
                                       "height": sample.get("raw_size", 128), "width": sample.get("raw_size", 128)})
    cfg = {"output_dir": str(root), "num_workers": 0, "limit": None, "progress": False,
           "resolution": {"long_side": int(sample["long_side"]), "multiple": 14},
           "shard": {"max_samples": 2, "jpeg_quality": 95},
           "ray": {"address": None, "cpus_per_task": 1, "max_retries": 3, "object_store_memory": None},
           "dataset": {"name": name, "root": str(raw), "splits": None, "alignment": {}}}
    result = run_job(cfg)
    if result.failed:
        raise RuntimeError(f"making the sample shards failed for {result.failed} scenes (see {result.out_dir})")
    return root
