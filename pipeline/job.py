"""The conversion job: scenes -> groups -> Ray tasks -> atomic shards, manifest and report.

Scenes are listed in a stable order and cut, per split, into groups of `shard.max_samples`
scenes (never splitting the scenes a reader reads from one input, e.g. a Waymo segment's cameras:
they go to one task, which decodes the input once, `plan_groups`); group g of split s always writes `<dataset>-<s>-<g:06d>-<part:03d>.tar`, so a rerun
gives the same shards. Each group is one Ray task (retried when its worker dies) that converts its
scenes one by one, streams samples into a temporary tar, renames it into place and then writes a
small state file. A rerun skips groups whose state file matches the configuration, which makes an
interrupted job resume, and finishes with the same output as an uninterrupted one.
"""
from __future__ import annotations

import hashlib
import json
import os
import platform
import sys
import time
import traceback
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

from .shards import SCHEMA_VERSION, encode_sample
from .sources import build_source
from .sources.base import SceneError, SceneFiltered, SceneRef, convert_scenes, shared_input_runs

STATE_DIR = ".state"


@dataclass
class Group:
    split: str
    index: int
    scenes: list[SceneRef]
    fingerprint: str = ""

    @property
    def name(self) -> str:
        return f"{self.split}-{self.index:06d}"


@dataclass
class JobResult:
    out_dir: Path
    scenes: list[dict] = field(default_factory=list)
    shards: list[dict] = field(default_factory=list)
    reused_groups: int = 0

    def count(self, status: str) -> int:
        return sum(1 for s in self.scenes if s["status"] == status)

    @property
    def failed(self) -> int:
        return self.count("failed")


# --------------------------------------------------------------------------- planning


def _fingerprint(job_cfg: dict, group_scenes: list[SceneRef]) -> str:
    """What determines a group's output: the conversion settings and its scenes."""
    payload = json.dumps({"cfg": job_cfg, "scenes": [(r.split, r.scene_id, r.location) for r in group_scenes],
                          "schema": SCHEMA_VERSION}, sort_keys=True, default=str)
    return hashlib.sha256(payload.encode()).hexdigest()[:16]


def conversion_settings(cfg: dict) -> dict:
    """The parts of the config that change the bytes written (not workers, Ray, paths, limit)."""
    return {"dataset": {k: v for k, v in cfg["dataset"].items() if k not in ("sample_dir",)},
            "resolution": cfg["resolution"], "shard": cfg["shard"]}


def plan_groups(runs: list[list[SceneRef]], scenes_per_group: int, settings: dict) -> list[Group]:
    """`runs`: the refs in their stable order, cut into runs that one task converts together (the
    scenes of one shared input, `base.shared_input_runs`). A group takes whole runs while it holds
    at most `scenes_per_group` scenes (a longer run is a group of its own); runs of one scene give
    groups of exactly `scenes_per_group`."""
    groups: list[Group] = []
    for split in sorted({r.split for run in runs for r in run}):
        chunks: list[list[SceneRef]] = []
        for run in runs:
            if run[0].split != split:
                continue
            if not chunks or (chunks[-1] and len(chunks[-1]) + len(run) > scenes_per_group):
                chunks.append([])
            chunks[-1].extend(run)
        groups.extend(Group(split, i, chunk, _fingerprint(settings, chunk)) for i, chunk in enumerate(chunks))
    return groups


# --------------------------------------------------------------------------- one group (runs in a Ray task)


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


class _AtomicShardWriter:
    """Tar parts of one group, each written under a temporary name and renamed when complete."""

    def __init__(self, split_dir: Path, prefix: str, max_samples: int):
        self.split_dir, self.prefix, self.max_samples = split_dir, prefix, max_samples
        self.parts: list[dict] = []
        self._writer = None
        self._count = 0

    def write(self, encoded: dict) -> str:
        import webdataset as wds

        if self._writer is None or self._count >= self.max_samples:
            self._close()
            name = f"{self.prefix}-{len(self.parts):03d}.tar"
            self._tmp = self.split_dir / f".{name}.tmp{os.getpid()}"
            self._final = self.split_dir / name
            self._file = open(self._tmp, "wb")
            self._writer = wds.TarWriter(self._file, mtime=0.0)  # fixed mtime: byte-identical reruns
            self._count = 0
        self._writer.write(encoded)
        self._count += 1
        return self._final.name

    def _close(self) -> None:
        if self._writer is None:
            return
        self._writer.close()
        self._file.close()
        os.replace(self._tmp, self._final)
        self.parts.append({"path": str(self._final.relative_to(self.split_dir.parent.parent)),
                           "samples": self._count, "bytes": self._final.stat().st_size,
                           "sha256": _sha256(self._final)})
        self._writer = None

    def close(self) -> list[dict]:
        self._close()
        return self.parts


def run_group(cfg: dict, group: Group, out_dir: str) -> dict:
    """Convert the scenes of one group into its shards; every scene gets a report entry."""
    import cv2

    # A task owns `cpus_per_task` cores; OpenCV's own thread pool would otherwise take them all
    # and oversubscribe the machine when tasks run side by side.
    cv2.setNumThreads(int(cfg["ray"]["cpus_per_task"]))
    source = build_source(cfg)
    dataset_dir = Path(out_dir) / source.name
    split_dir = dataset_dir / group.split
    split_dir.mkdir(parents=True, exist_ok=True)
    prefix = f"{source.name}-{group.split}-{group.index:06d}"
    for stale in split_dir.glob(f"{prefix}-*.tar"):  # left by an earlier run with other settings
        stale.unlink()
    writer = _AtomicShardWriter(split_dir, prefix, cfg["shard"]["max_samples"])
    entries = []
    # One iterator per scene; scenes sharing an input (a Waymo segment's cameras) are decoded when
    # the first of them is read, so that scene's seconds include the shared decoding.
    for ref, scene_samples in convert_scenes(source, group.scenes):
        entry = {"split": ref.split, "scene": ref.scene_id, "location": ref.location}
        start = time.perf_counter()
        try:
            encoded, report, counts = [], None, None
            for sample in scene_samples:
                encoded.append(encode_sample(sample, cfg["shard"]["jpeg_quality"]))
                report = report or sample.meta.get("report")  # a reader's per-scene counts (frames dropped, ...)
                counts = sample.meta.get("filter_counts", counts)  # the window filters' counts
            sample = scene_samples = None  # the last window's arrays are not kept while the next scene converts
            if report:
                entry["report"] = report
            if not encoded:
                raise SceneFiltered("the scene produced no samples")
            shards = sorted({writer.write(e) for e in encoded})
            entry.update(status="written", samples=len(encoded), shards=shards)
            if counts is not None:
                entry["counts"] = counts
        except SceneFiltered as exc:
            entry.update(status="filtered", reason=str(exc))
            if exc.counts is not None:
                entry["counts"] = exc.counts
        except SceneError as exc:
            entry.update(status="failed", reason=str(exc))
        except Exception as exc:  # a reader bug must not stop the job; the report keeps the trace
            entry.update(status="failed", reason=f"{type(exc).__name__}: {exc}",
                         traceback=traceback.format_exc(limit=5))
        entry["seconds"] = round(time.perf_counter() - start, 3)
        entries.append(entry)
    parts = writer.close()
    state = {"fingerprint": group.fingerprint, "scenes": entries, "shards": parts}
    state_dir = dataset_dir / STATE_DIR
    state_dir.mkdir(exist_ok=True)
    tmp = state_dir / f".{group.name}.json.tmp{os.getpid()}"
    tmp.write_text(json.dumps(state, indent=1))
    os.replace(tmp, state_dir / f"{group.name}.json")
    return state


def _load_state(dataset_dir: Path, group: Group) -> dict | None:
    path = dataset_dir / STATE_DIR / f"{group.name}.json"
    try:
        state = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError):
        return None
    if state.get("fingerprint") != group.fingerprint:
        return None
    if not all((dataset_dir.parent / p["path"]).exists() for p in state["shards"]):
        return None
    return state


# --------------------------------------------------------------------------- executors


def _run_serial(cfg, groups, out_dir, on_done):
    for g in groups:
        on_done(g, run_group(cfg, g, out_dir))


def _run_ray(cfg, groups, out_dir, on_done):
    import ray

    ray_cfg = cfg["ray"]
    if not ray.is_initialized():
        address = ray_cfg["address"]
        kwargs = {"include_dashboard": False, "log_to_driver": bool(ray_cfg["log_to_driver"])}
        if not address:  # a local cluster sized by num_workers
            kwargs["num_cpus"] = cfg["num_workers"] * ray_cfg["cpus_per_task"]
            if ray_cfg["object_store_memory"]:
                kwargs["object_store_memory"] = int(ray_cfg["object_store_memory"])
            # Local workers import this checkout even when it is not installed. On a cluster the
            # code comes with `ray job submit --working-dir` or the image, and a runtime_env
            # here would replace the job's.
            project_root = str(Path(__file__).resolve().parent.parent)
            kwargs["runtime_env"] = {"env_vars": {"PYTHONPATH": os.pathsep.join(
                [project_root] + [p for p in os.environ.get("PYTHONPATH", "").split(os.pathsep) if p])}}
        # "local" always starts a fresh local Ray (None would join any `ray start` cluster on this host).
        ray.init(address=address or "local", **kwargs)
    task = ray.remote(num_cpus=ray_cfg["cpus_per_task"], max_retries=int(ray_cfg["max_retries"]))(run_group)
    pending = {task.remote(cfg, g, out_dir): g for g in groups}
    while pending:
        done, _ = ray.wait(list(pending), num_returns=1)
        for ref in done:
            group = pending.pop(ref)
            try:
                state = ray.get(ref)
            except Exception as exc:  # the task died more often than max_retries allows
                reason = f"conversion task failed after retries: {type(exc).__name__}: {str(exc).splitlines()[0]}"
                state = {"scenes": [{"split": r.split, "scene": r.scene_id, "location": r.location,
                                     "status": "failed", "reason": reason} for r in group.scenes], "shards": []}
            on_done(group, state)


# --------------------------------------------------------------------------- the job


def versions() -> dict:
    import numpy
    import webdataset

    out = {"python": platform.python_version(), "numpy": numpy.__version__, "webdataset": webdataset.__version__,
           "schema_version": SCHEMA_VERSION}
    try:
        import ray

        out["ray"] = ray.__version__
    except ImportError:
        pass
    return out


def run_job(cfg: dict, progress: Callable | None = None) -> JobResult:
    """Run the conversion described by a plain-dict config (see conf/preprocess.yaml)."""
    source = build_source(cfg)
    out_dir = Path(cfg["output_dir"]).resolve()
    dataset_dir = out_dir / source.name
    refs = source.list_scenes()
    if cfg.get("limit"):
        refs = refs[: int(cfg["limit"])]
    settings = conversion_settings(cfg)
    groups = plan_groups(shared_input_runs(source, refs), cfg["shard"]["max_samples"], settings)
    result = JobResult(dataset_dir)
    states: dict[str, dict] = {}
    todo = []
    for g in groups:
        state = _load_state(dataset_dir, g)
        if state is None:
            todo.append(g)
        else:
            states[g.name] = state
            result.reused_groups += 1
    bar = progress(total=len(refs), initial=sum(len(g.scenes) for g in groups if g.name in states)) if progress else None

    def on_done(group: Group, state: dict) -> None:
        states[group.name] = state
        if bar is not None:
            bar.update(len(group.scenes))

    if todo:
        if cfg["num_workers"] <= 0:
            _run_serial(cfg, todo, str(out_dir), on_done)
        else:
            _run_ray(cfg, todo, str(out_dir), on_done)
    if bar is not None:
        bar.close()
    for g in groups:  # deterministic order, whatever order the tasks finished in
        result.scenes.extend(states[g.name]["scenes"])
        result.shards.extend(dict(p, split=g.split) for p in states[g.name]["shards"])
    _write_outputs(cfg, result)
    return result


def filter_totals(scenes: list[dict]) -> dict:
    """The density and motion filters' numbers over the scenes that report them (windows.py
    `filter_counts`): scenes filtered at scene level, windows written, windows filtered by the
    window-level density test and by the motion test, each counted separately."""
    counted = [s["counts"] for s in scenes if s.get("counts")]
    if not counted:
        return {}
    out = {"scenes": len(counted), "scenes_filtered_scene_level": sum(bool(c.get("scene_filtered")) for c in counted)}
    for key in ("windows", "windows_written", "windows_filtered_density", "windows_filtered_motion"):
        out[key] = sum(int(c.get(key) or 0) for c in counted if not c.get("scene_filtered"))
    return out


def _write_outputs(cfg: dict, result: JobResult) -> None:
    result.out_dir.mkdir(parents=True, exist_ok=True)
    totals = {"scenes": len(result.scenes), "written": result.count("written"),
              "filtered": result.count("filtered"), "failed": result.count("failed"),
              "samples": sum(p["samples"] for p in result.shards), "shards": len(result.shards),
              "bytes": sum(p["bytes"] for p in result.shards)}
    filters = filter_totals(result.scenes)
    if filters:
        totals["filter_counts"] = filters
    per_split: dict[str, dict] = {}
    for p in result.shards:
        s = per_split.setdefault(p["split"], {"shards": 0, "samples": 0})
        s["shards"] += 1
        s["samples"] += p["samples"]
    manifest = {"schema_version": SCHEMA_VERSION, "dataset": cfg["dataset"]["name"], "config": cfg,
                "versions": versions(), "command": " ".join(sys.argv), "shards": result.shards,
                "splits": per_split, "totals": totals}
    report = {"totals": totals, "scenes": result.scenes}
    for name, payload in (("manifest.json", manifest), ("report.json", report)):
        tmp = result.out_dir / f".{name}.tmp{os.getpid()}"
        tmp.write_text(json.dumps(payload, indent=1, default=str))
        os.replace(tmp, result.out_dir / name)
