"""train.evaluate end to end on small dense-rigid shards; the scoring on a perfect prediction."""
from __future__ import annotations

import json

import numpy as np
import pytest

from pipeline import shards as shard_io
from pipeline.job import run_job
from tests.conftest import job_config
from evaluation import evaluate


@pytest.fixture(scope="module")
def shard_dir(raw_root, tmp_path_factory):
    out = tmp_path_factory.mktemp("eval_shards")
    result = run_job(job_config(raw_root, out, **{"dataset.splits": ["validation"]}))
    assert not result.failed
    return out / "kubric" / "validation"


def test_perfect_prediction_scores(shard_dir):
    sample = next(shard_io.iter_samples(shard_dir))
    s, h, w = sample["depth"].shape
    pred = {"tracks": shard_io.dense_tracks(sample), "depth": sample["depth"], "cam2world": sample["cam2world"],
            "intrinsics": sample["intrinsics"]}
    row = evaluate.score_video(pred, sample, num_tracks=500)
    assert row["tapvid3d"]["average_jaccard"] == pytest.approx(1.0)
    assert row["tapvid3d"]["occlusion_accuracy"] == pytest.approx(1.0)
    assert row["worldtrack"]["epe"] < 1e-9 and row["depth"]["abs_rel"] < 1e-9
    assert row["pose"]["auc@3"] == pytest.approx(1.0)
    vm = row["vm"]
    assert vm["fg_dynamic"]["value"] == pytest.approx(vm["fg_dynamic_gt"]["value"])
    assert vm["fg_dynamic"]["value"] < 1e-4 and vm["fg_initial"]["value"] < 1e-6
    assert vm["fg_dynamic"]["segments"] >= 1
    # A frozen prediction (every point stays at P0) keeps VM at the floor but loses tracking.
    still = dict(pred, tracks=np.broadcast_to(pred["tracks"][:1], pred["tracks"].shape))
    frozen = evaluate.score_video(still, sample, num_tracks=500)
    assert frozen["tapvid3d"]["average_jaccard"] < 0.99 and frozen["worldtrack"]["epe"] > 1e-3


def test_evaluate_command_with_a_tiny_random_model(shard_dir, tmp_path, monkeypatch):
    monkeypatch.setenv("SM4RT_PLAN_CACHE", str(tmp_path / "cache"))
    out = tmp_path / "ev"
    # plan.gpu: the memory plan checks the shards' clip against a 48 GB GPU first; it fits, the run goes on
    res = evaluate.main(["ckpt=none", "model=tiny", f"data={shard_dir}", f"out={out}", "num_tracks=256",
                         "device=cpu", "grouping.min_cluster_size=200", "grouping.min_samples=10", "plan.gpu=rtx5880"])
    data = json.loads((out / "evaluation.json").read_text())
    assert data["random_weights"] is True and data["videos"] == res["videos"] == 1
    assert set(data["rows"]) == {"model", "model (adaptive)"}
    for agg in data["rows"].values():
        assert set(evaluate.VM_KEYS) <= set(agg["vm"])
        for key in ("average_jaccard", "average_pts_within_thresh", "epe", "abs_rel", "auc@3", "auc@30"):
            assert np.isfinite(agg[key]), key
    md = (out / "evaluation.md").read_text()
    assert "RANDOM WEIGHTS" in md and "| model (adaptive) |" in md and "VM^fg dynamic" in md and "AJ (↑)" in md


# ------------------------------------------------------------------ the memory plan before the first clip


def test_the_shard_headers_give_the_metas_the_samples_decode(shard_dir):
    assert list(shard_io.iter_metas(shard_dir)) == [s["meta"] for s in shard_io.iter_samples(shard_dir)]


def _meta(motion, frames, height, width):
    return {"motion": motion, "num_frames": frames, "height": height, "width": width}


def test_the_planned_clips_are_the_ones_the_evaluation_feeds():
    metas = [_meta("dense_rigid", 24, 112, 112), _meta("sparse_tracks", 48, 224, 224),
             _meta("dense_rigid", 30, 56, 84), _meta("dense_rigid", 8, 112, 168)]

    def clips(frames, max_samples=None):
        return evaluate.largest_clips(iter(metas), {"frames": frames, "max_samples": max_samples})

    # first 24 frames: 24x56x84 is inside 24x112x112; the sparse-track sample is not scored
    assert clips(24) == [(24, 112, 112), (8, 112, 168)]
    assert clips(None) == [(24, 112, 112), (8, 112, 168), (30, 56, 84)]  # none holds another; most voxels first
    assert clips(4) == [(4, 112, 168)]
    assert clips(24, max_samples=2) == [(24, 112, 112)]


def _refusal_args(shard_dir, out):
    return ["ckpt=none", "model=tiny", f"data={shard_dir}", f"out={out}", "device=cpu", "plan.gpu=rtx5880",
            "plan.memory_gib=1.5"]


def test_a_clip_that_does_not_fit_is_refused_in_one_line(shard_dir, tmp_path, capsys, monkeypatch):
    monkeypatch.setenv("SM4RT_PLAN_CACHE", str(tmp_path / "cache"))
    meta = next(shard_io.iter_metas(shard_dir))
    clip = f"{min(24, meta['num_frames'])}x{meta['height']}x{meta['width']}"  # conf/evaluate.yaml frames: 24
    with pytest.raises(SystemExit) as exc:
        evaluate.command(_refusal_args(shard_dir, tmp_path / "ev"))
    assert exc.value.code == 2
    err = capsys.readouterr().err
    errors = [line for line in err.splitlines() if line.startswith("error:")]
    assert len(errors) == 1 and "Traceback" not in err, err
    assert f"train.evaluate: the largest clip of the shards {clip}: planned peak" in errors[0]
    assert "does not fit this GPU's 1.5 GiB" in errors[0] and "; gpu=" in errors[0]  # the GPU that holds it
    assert not (tmp_path / "ev" / "evaluation.json").exists()


def test_plan_check_false_skips_without_reading_the_shards(shard_dir, tmp_path, monkeypatch):
    from common.cli import load_config
    from evaluation.benchmarks.inference import Inference
    from model import build_model

    monkeypatch.setenv("SM4RT_PLAN_CACHE", str(tmp_path / "cache"))
    infer = Inference(build_model("tiny").eval(), "cpu", {}, long_side=None)
    paths = shard_io.shard_paths(shard_dir)
    small = load_config("evaluate", _refusal_args(shard_dir, tmp_path / "ev"))
    with pytest.raises(SystemExit):
        evaluate.check_shard_clips_fit(small, paths, infer)
    evaluate.check_shard_clips_fit({**small, "plan": {**small["plan"], "memory_gib": None}}, paths, infer)  # 48 GB
    monkeypatch.setattr(shard_io, "iter_metas", lambda *_: pytest.fail("read the shards with plan.check=false"))
    evaluate.check_shard_clips_fit({**small, "plan": {**small["plan"], "check": False}}, paths, infer)
    evaluate.check_shard_clips_fit({**small, "plan": {"check": True, "gpu": None, "memory_gib": None}}, paths, infer)
