"""What the reader tests share: the job config for one reader, running it, and reading back its
report (by scene) and its samples (by key). Each reader test binds its reader's name and settings:

    def config(root, out, **dataset):
        return rc.config(root, out, "stereo4d", {"window": {"window_length": 4}}, **dataset)
"""
from __future__ import annotations

import json
from pathlib import Path

from pipeline import shards
from pipeline.job import run_job

from .conftest import dataset_section, job_config, merged


def config(root, out, name: str, settings: dict | None = None, **dataset) -> dict:
    """The job config whose dataset section is conf/dataset/<name>.yaml with `settings`, then
    `dataset`, on top (see conftest.dataset_section): a test overrides only what it is about."""
    cfg = job_config(root, out)
    cfg["dataset"] = dataset_section(name, root, merged(settings or {}, dataset))
    return cfg


def report(out, name: str, by_split: bool = False) -> dict:
    """{scene: entry} of the job's report.json, or {(split, scene): entry} with by_split."""
    scenes = json.loads((Path(out) / name / "report.json").read_text())["scenes"]
    return {((s["split"], s["scene"]) if by_split else s["scene"]): s for s in scenes}


def samples(out, name: str, by_scene_id: bool = False) -> dict:
    """{__key__: sample} of the written shards, or {meta.scene_id: sample} with by_scene_id."""
    return {(s["meta"]["scene_id"] if by_scene_id else s["__key__"]): s
            for s in shards.iter_samples(Path(out) / name)}


def run(cfg: dict, by_scene_id: bool = True):
    """(job result, report, samples) of one job."""
    name, out = cfg["dataset"]["name"], cfg["output_dir"]
    result = run_job(cfg, None)
    return result, report(out, name), samples(out, name, by_scene_id=by_scene_id)
