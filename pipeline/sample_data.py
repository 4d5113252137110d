"""Making the built-in sample on first use (raw scenes in the dataset's own format)."""
from __future__ import annotations

import json
from pathlib import Path

from .synthetic import write_sample_dataset

GENERATORS = {"kubric": write_sample_dataset}


def ensure_builtin_sample(name: str, sample_cfg: dict) -> Path:
    """Write the built-in sample of `name` to sample_cfg["dir"] unless it is there already."""
    if name not in GENERATORS:
        raise SystemExit(f"dataset={name} has no built-in sample: set dataset.root=<the dataset as released>")
    root = Path(sample_cfg["dir"])
    params = {k: v for k, v in sample_cfg.items() if k != "dir"}
    marker = root / "SAMPLE.json"
    if marker.exists() and json.loads(marker.read_text()) == params:
        return root
    splits = params.get("splits", {"train": 4})
    for offset, (split, count) in enumerate(sorted(splits.items())):
        write_sample_dataset(root / split, num_scenes=count, seed=params.get("seed", 0) + 1000 * offset,
                             num_frames=params.get("num_frames", 24), height=params.get("height", 128),
                             width=params.get("width", 128))
    marker.write_text(json.dumps(params))
    return root
