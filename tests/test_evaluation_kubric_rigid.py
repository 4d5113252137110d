"""Kubric-Rigid benchmark (Table 4): both sources (dense-rigid shards, the genuine MOVi-F TFDS
fixture), oracle / scaled / noised predictions, foreground-object-scale alignment, the predict
half with both rows, bad input."""
from __future__ import annotations

import json

import numpy as np
import pytest
from omegaconf import OmegaConf

from pipeline import shards as shard_io
from pipeline.job import run_job
from tests.conftest import FRAMES, job_config
from evaluation import evaluate
from evaluation.benchmarks import kubric_rigid as kr
from evaluation.benchmarks.core import REPO_ROOT, load_npz, write_npz


@pytest.fixture(scope="module")
def shard_dir(raw_root, tmp_path_factory):
    out = tmp_path_factory.mktemp("kr_shards")
    result = run_job(job_config(raw_root, out, **{"dataset.splits": ["validation", "train"]}))
    assert not result.failed
    return out / "kubric"


def _args(root, out, *extra):
    return ["benchmark=kubric_rigid", f"benchmark.root={root}", "benchmark.source=shards", f"benchmark.frames={FRAMES}",
            "benchmark.num_tracks=300", f"out={out}", "benchmark.workers=1", *extra]


def _bench(**over):
    cfg = OmegaConf.load(REPO_ROOT / "conf/benchmark/kubric_rigid.yaml")
    for k, v in over.items():
        OmegaConf.update(cfg, k, v)
    return kr.KubricRigid(cfg)


def _oracle(sample, scale=1.0):
    s, h, w = sample["depth"].shape
    c2w = sample["cam2world"].astype(np.float64).copy()
    c2w[:, :3, 3] *= scale  # the whole world scaled: same images, scaled depth, tracks and camera path
    tracks = np.nan_to_num(shard_io.dense_tracks(sample)) * scale
    return {"tracks": tracks.astype(np.float32), "depth": sample["depth"] * scale, "cam2world": c2w,
            "intrinsics": sample["intrinsics"]}


def _write_oracles(bench, pred_dir, fn):
    for v in bench.videos():
        sample = bench.sample(v)
        write_npz(pred_dir / bench.prediction_path(v), fn(sample))


def test_selection_is_the_first_rigid_videos_in_order(shard_dir):
    bench = _bench(root=str(shard_dir), source="shards", frames=FRAMES, num_videos=None)
    videos = bench.videos()
    assert len(videos) == 3 and all(v.subset == "validation" for v in videos)
    keys = [s["__key__"] for p in shard_io.shard_paths(str(shard_dir)) for s in shard_io.iter_samples(p)]
    assert [v.name for v in videos] == keys  # sorted shard paths, samples in order
    assert [v.name for v in _bench(root=str(shard_dir), source="shards", frames=FRAMES, num_videos=2).videos()] == keys[:2]
    assert _bench(root=str(shard_dir), source="shards", frames=FRAMES + 1).videos() == []  # too short: not selected


def test_oracle_scores_the_floor_and_foreground_scale_undoes_a_scaled_world(shard_dir, tmp_path):
    bench = _bench(root=str(shard_dir), source="shards", frames=FRAMES)
    _write_oracles(bench, tmp_path / "exact", _oracle)
    _write_oracles(bench, tmp_path / "scaled", lambda s: _oracle(s, 2.5))
    res = evaluate.main(_args(shard_dir, tmp_path / "o1", f"predictions={tmp_path / 'exact'}"))
    row = res["metrics"]["fg_median"]["SM4RT"]
    assert set(res["metrics"]["fg_median"]) == {"SM4RT"}  # no tracks_adaptive in these files
    assert row["average_jaccard"] == pytest.approx(1.0) and row["average_pts_within_thresh"] == pytest.approx(1.0)
    assert row["fg_dynamic"] == pytest.approx(row["fg_dynamic_gt"], abs=1e-6)  # float32 files
    assert row["fg_initial"] < 1e-6 and row["videos"] == 3 and row["vm_detail"]["fg_dynamic"]["segments"] > 0
    scaled = evaluate.main(_args(shard_dir, tmp_path / "o2", f"predictions={tmp_path / 'scaled'}"))
    assert scaled["metrics"]["fg_median"]["SM4RT"]["average_jaccard"] == pytest.approx(1.0)
    unaligned = evaluate.main(_args(shard_dir, tmp_path / "o3", f"predictions={tmp_path / 'scaled'}",
                                    "benchmark.alignment=none"))
    assert unaligned["metrics"]["none"]["SM4RT"]["average_jaccard"] < 0.5
    assert unaligned["protocol"]["alignment"] == "none"
    assert unaligned["protocol"]["alignment_label"] == "no scale alignment"
    md = (tmp_path / "o1" / "results.md").read_text()
    assert "foreground-object scale" in md and "| ground truth (noise floor) |" in md and "84.37" in md


def test_noised_predictions_score_what_the_metric_functions_give(shard_dir, tmp_path):
    bench = _bench(root=str(shard_dir), source="shards", frames=FRAMES, num_tracks=300)
    rng = np.random.default_rng(1)
    preds = {}

    def noisy(sample):
        p = _oracle(sample)
        p["tracks"] = (p["tracks"] + rng.normal(0, 0.01, p["tracks"].shape)).astype(np.float32)
        p["tracks_adaptive"] = p["tracks"] * 0.9
        preds[sample["__key__"]] = p
        return p

    _write_oracles(bench, tmp_path / "pred", noisy)
    for alignment in ("fg_median", "median"):
        res = evaluate.main(_args(shard_dir, tmp_path / alignment, f"predictions={tmp_path / 'pred'}",
                                  f"benchmark.alignment={alignment}"))
        for row, key in (("SM4RT", "tracks"), ("SM4RT (Adaptive)", "tracks_adaptive")):
            per = []
            for v in bench.videos():
                p = load_npz(tmp_path / "pred" / bench.prediction_path(v))
                per.append(kr.score_video({**p, "tracks": p[key]}, bench.sample(v), num_tracks=300, scaling=alignment))
            agg = kr.aggregate(per)
            want = json.loads(json.dumps({**agg.pop("vm"), **agg}))
            got = json.loads((tmp_path / alignment / "results.json").read_text())["metrics"][alignment][row]
            assert got == want
        assert 0.0 < res["metrics"][alignment]["SM4RT"]["average_jaccard"] < 1.0


def test_movi_f_source_on_the_genuine_tfds_fixture(tmp_path, movi_f_root):
    bench = _bench(root=str(movi_f_root), source="movi_f", movi_f_config="128x128",
                   **{"resolution.long_side": 126})
    videos = bench.videos()
    assert [v.subset for v in videos] == ["validation"] and len(videos) == 1  # the fixture's one validation record
    sample = bench.sample(videos[0])
    assert sample["rgb"].shape == (24, 126, 126, 3) and sample["meta"]["source"]["video_name"] == "900"
    _write_oracles(bench, tmp_path / "pred", _oracle)
    res = evaluate.main(["benchmark=kubric_rigid", f"benchmark.root={movi_f_root}", "benchmark.movi_f_config=128x128",
                         "benchmark.resolution.long_side=126", "benchmark.num_tracks=300", f"out={tmp_path / 'out'}",
                         f"predictions={tmp_path / 'pred'}", "benchmark.workers=1"])
    assert res["videos"]["expected"] == res["videos"]["scored"] == 1
    assert res["metrics"]["fg_median"]["SM4RT"]["average_jaccard"] == pytest.approx(1.0)


def test_predict_half_writes_both_rows(shard_dir, tmp_path):
    res = evaluate.main(_args(shard_dir, tmp_path / "out", "ckpt=none", "model=tiny", "device=cpu",
                              "benchmark.num_videos=1", "benchmark.grouping.min_cluster_size=200",
                              "benchmark.grouping.min_samples=10"))
    assert set(res["metrics"]["fg_median"]) == {"SM4RT", "SM4RT (Adaptive)"} and not res["incomplete"]
    (f,) = (tmp_path / "out" / "predictions" / "validation").glob("*.npz")
    arrays = load_npz(f)
    assert arrays["tracks"].shape == arrays["tracks_adaptive"].shape == (FRAMES, 112, 112, 3)
    assert arrays["cam2world"].shape == (FRAMES, 4, 4) and int(arrays["grouping_clusters"]) >= 1
    line = json.loads((tmp_path / "out" / "per_video.jsonl").read_text().splitlines()[0])
    assert line["grouping"]["backend"].startswith("sklearn") and line["status"] == "scored"


def test_wrong_shape_prediction_is_reported(shard_dir, tmp_path):
    bench = _bench(root=str(shard_dir), source="shards", frames=FRAMES)
    _write_oracles(bench, tmp_path / "pred", lambda s: {k: v[:, ::2] if k != "cam2world" and k != "intrinsics" else v
                                                        for k, v in _oracle(s).items()})
    res = evaluate.main(_args(shard_dir, tmp_path / "out", f"predictions={tmp_path / 'pred'}"))
    assert res["incomplete"] and res["videos"]["scored"] == 0
    assert all("the ground truth is (S, H, W)" in f["reason"] for f in res["videos"]["failed"])
