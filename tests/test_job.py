"""The conversion job: report, bad input, determinism, resume after interruption, worker death."""
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from pipeline import shards
from pipeline.job import run_job

from .conftest import job_config

ROOT = Path(__file__).resolve().parent.parent


def manifest(out):
    return json.loads((Path(out) / "kubric" / "manifest.json").read_text())


def report(out):
    return {s["scene"]: s for s in json.loads((Path(out) / "kubric" / "report.json").read_text())["scenes"]}


def test_every_scene_is_written_and_accounted_for(raw_root, tmp_path):
    result = run_job(job_config(raw_root, tmp_path))
    assert result.failed == 0
    m = manifest(tmp_path)
    assert m["totals"]["scenes"] == 3 and m["totals"]["written"] == 3 and m["totals"]["samples"] == 3
    assert m["splits"] == {"train": {"shards": 1, "samples": 2}, "validation": {"shards": 1, "samples": 1}}
    for shard in m["shards"]:
        assert (tmp_path / shard["path"]).stat().st_size == shard["bytes"] and len(shard["sha256"]) == 64
    keys = [s["__key__"] for s in shards.iter_samples(tmp_path / "kubric")]
    assert sorted(keys) == ["kubric_train_00010_000", "kubric_train_00011_000", "kubric_validation_00012_000"]
    assert "." not in "".join(keys)


def _break_truncated_png(d):
    p = d / "rgba_00002.png"
    p.write_bytes(p.read_bytes()[:200])


def _break_missing_metadata(d):
    (d / "metadata.json").unlink()


def _break_malformed_metadata(d):
    (d / "metadata.json").write_text('{"camera": {"focal_length": 35,')


def _break_nan_depth(d):
    import tifffile

    depth = tifffile.imread(d / "depth_00001.tiff")
    depth[3, 4] = np.nan
    tifffile.imwrite(d / "depth_00001.tiff", depth)


def _break_frame_count(d):
    (d / "segmentation_00005.png").unlink()


def _break_tiff(d):
    (d / "depth_00000.tiff").write_bytes(b"II*\x00garbage")


BROKEN = {
    "truncated_png": (_break_truncated_png, "rgba_00002.png: cannot be decoded"),
    "missing_metadata": (_break_missing_metadata, "metadata.json is missing"),
    "malformed_metadata": (_break_malformed_metadata, "metadata.json is malformed"),
    "nan_depth": (_break_nan_depth, "depth_00001.tiff has 1 non-finite values"),
    "frame_count": (_break_frame_count, "segmentation_*.png: frame(s) [5] missing"),
    "unreadable_tiff": (_break_tiff, "depth_00000.tiff: unreadable TIFF"),
}


def test_bad_input_gets_a_specific_reason_and_the_rest_completes(raw_root, tmp_path):
    root = tmp_path / "raw"
    good = raw_root / "train" / "00010"
    shutil.copytree(good, root / "train" / "00000_good")
    for name, (breaker, _) in BROKEN.items():
        shutil.copytree(good, root / "train" / name)
        breaker(root / "train" / name)
    result = run_job(job_config(root, tmp_path / "out"))
    rep = report(tmp_path / "out")
    assert rep["00000_good"]["status"] == "written"
    for name, (_, reason) in BROKEN.items():
        assert rep[name]["status"] == "failed", name
        assert reason in rep[name]["reason"], (name, rep[name]["reason"])
    assert result.failed == len(BROKEN)
    assert manifest(tmp_path / "out")["totals"]["samples"] == 1
    assert len(list((tmp_path / "out" / "kubric").rglob("*.tar"))) == 1  # no empty shards
    assert not list((tmp_path / "out").rglob("*.tmp*"))


def test_frame_count_mismatch_between_files_is_named(raw_root, tmp_path):
    d = tmp_path / "raw" / "s"
    shutil.copytree(raw_root / "train" / "00010", d)
    (d / "object_coordinates_00007.png").unlink()
    run_job(job_config(tmp_path / "raw", tmp_path / "out"))
    assert "frame count mismatch" in report(tmp_path / "out")["s"]["reason"]
    assert "7 object_coordinates" in report(tmp_path / "out")["s"]["reason"]


def test_rerun_is_deterministic_and_reuses_finished_groups(raw_root, tmp_path):
    run_job(job_config(raw_root, tmp_path / "a"))
    run_job(job_config(raw_root, tmp_path / "b"))
    sums = lambda out: [(s["path"], s["sha256"]) for s in manifest(out)["shards"]]
    assert sums(tmp_path / "a") == sums(tmp_path / "b")
    again = run_job(job_config(raw_root, tmp_path / "a"))
    assert again.reused_groups == 2 and sums(tmp_path / "a") == sums(tmp_path / "b")
    # A changed conversion setting invalidates the finished groups.
    changed = run_job(job_config(raw_root, tmp_path / "a", **{"shard.jpeg_quality": 80}))
    assert changed.reused_groups == 0


def _preprocess(*overrides, env=None):
    return subprocess.run([sys.executable, "-m", "pipeline.preprocess", *overrides], cwd=ROOT,
                          capture_output=True, text=True, env={**os.environ, "RAY_AUTH_MODE": "disabled", **(env or {})},
                          timeout=300)


def test_interrupted_job_resumes_to_the_same_output(raw_root, tmp_path):
    common = [f"dataset.root={raw_root}", "resolution.long_side=112", "shard.max_samples=1", "num_workers=0",
              "progress=false"]
    ref = _preprocess(*common, f"output_dir={tmp_path / 'ref'}")
    assert ref.returncode == 0, ref.stderr
    crash = ["+dataset.source_class=tests.fault_sources:CrashOnce", "+dataset.crash_scene=00011",
             f"+dataset.crash_marker={tmp_path / 'crashed'}"]
    first = _preprocess(*common, *crash, f"output_dir={tmp_path / 'run'}")
    assert first.returncode == 17 and (tmp_path / "crashed").exists()  # the driver died mid-job
    assert not (tmp_path / "run" / "kubric" / "manifest.json").exists()
    second = _preprocess(*common, *crash, f"output_dir={tmp_path / 'run'}")
    assert second.returncode == 0, second.stderr
    assert "1 groups were already complete" in second.stdout
    strip = lambda out: [(s["path"], s["sha256"], s["samples"]) for s in manifest(out)["shards"]]
    assert strip(tmp_path / "run") == strip(tmp_path / "ref")


def test_ray_retries_a_task_whose_worker_died(raw_root, tmp_path, ray_local):
    cfg = job_config(raw_root, tmp_path / "out", num_workers=2)
    cfg["dataset"].update(source_class="tests.fault_sources:CrashOnce", crash_scene="00012",
                          crash_marker=str(tmp_path / "crashed"))
    result = run_job(cfg)
    assert (tmp_path / "crashed").exists()  # the worker was killed once ...
    assert result.failed == 0 and manifest(tmp_path / "out")["totals"]["written"] == 3  # ... and nothing was lost
    ref = run_job(job_config(raw_root, tmp_path / "serial"))
    assert [s["sha256"] for s in result.shards] == [s["sha256"] for s in ref.shards]


def test_exit_status_reports_failures(raw_root, tmp_path):
    root = tmp_path / "raw"
    shutil.copytree(raw_root / "train" / "00010", root / "ok")
    shutil.copytree(raw_root / "train" / "00010", root / "bad")
    (root / "bad" / "metadata.json").unlink()
    proc = _preprocess(f"dataset.root={root}", f"output_dir={tmp_path / 'out'}", "num_workers=0",
                       "resolution.long_side=112", "progress=false")
    assert proc.returncode == 1
    assert "failed: train/bad: metadata.json is missing" in proc.stdout


def test_groups_take_whole_runs_of_a_shared_input():
    """Scenes read from one input (a Waymo segment's cameras) go to one task; runs of one scene
    cut into exactly `scenes_per_group`, as before runs existed."""
    from pipeline.job import plan_groups
    from pipeline.sources.base import SceneRef

    def refs(names, split="train"):
        return [SceneRef(n, split, n) for n in names]

    singles = [[r] for r in refs("abcde")]
    assert [[r.scene_id for r in g.scenes] for g in plan_groups(singles, 2, {})] == [["a", "b"], ["c", "d"], ["e"]]
    runs = [refs(["s1_cam1", "s1_cam2", "s1_cam3"]), refs(["s2_cam1", "s2_cam2"]), refs(["s3_cam1"]),
            refs(["v_cam1"], "val")]
    groups = plan_groups(runs, 4, {})
    assert [(g.name, [r.scene_id for r in g.scenes]) for g in groups] == [
        ("train-000000", ["s1_cam1", "s1_cam2", "s1_cam3"]), ("train-000001", ["s2_cam1", "s2_cam2", "s3_cam1"]),
        ("val-000000", ["v_cam1"])]
    assert [len(g.scenes) for g in plan_groups(runs[:1], 2, {})] == [3]  # a longer run: a group of its own
