"""Stage III as the paper's final-stage ablation (`final_stage=all|rigid|nonrigid|geometry`), on the
built-in Kubric sample (dense rigid) and Stereo4D track shards converted from files in the release's
layout (tests/fake_datasets.py)."""
import json
import math

import numpy as np
import pytest

from pipeline.job import run_job

from . import fake_datasets as fd
from .conftest import SIZE, dataset_section, job_config
from .train_support import sample_shards, smoke_config

GEO = {"depth", "camera", "scale"}
BASE = {"entropy", "pseudo"}


@pytest.fixture(scope="module")
def root(tmp_path_factory):
    """<root>/kubric (the sample) and <root>/stereo4d/train (two 8-frame clips, one window each)."""
    sample = sample_shards(tmp_path_factory)
    root = tmp_path_factory.mktemp("mixed_shards")
    (root / "kubric").symlink_to(sample / "kubric", target_is_directory=True)
    raw = tmp_path_factory.mktemp("s4d_raw")
    k = fd.stereo4d_intrinsics((SIZE, SIZE))
    for i in range(2):
        fd.write_stereo4d(raw, f"clip{i}_1", fd.make_scene(num_frames=8, hw=(SIZE, SIZE), K=k, seed=10 + i), split="train")
    cfg = job_config(raw, root)
    cfg["dataset"] = dataset_section("stereo4d", raw, {"window_length": 8, "min_valid_points": 0})
    assert run_job(cfg, None).failed == 0
    return root


def _run(root, run_dir, *overrides):
    from train.run import main_plain

    cfg = smoke_config(root, run_dir, "stage=III", "validation.enabled=false", "trainer.threads=2",
                       "trainer.tensorboard=false", "++curriculum.overrides.III.datasets={kubric: 1.0, stereo4d: 1.0}",
                       *overrides)
    main_plain(cfg)
    return cfg["stages"][0], [json.loads(line) for line in (run_dir / "metrics.jsonl").read_text().splitlines()]


def _terms(records):
    return set().union(*(r["terms"] for r in records))


@pytest.mark.slow  # ~25 CPU-s
def test_all_has_every_term_of_the_stage_finite_and_counts_tracks(root, tmp_path):
    stage, records = _run(root, tmp_path / "run", "++curriculum.overrides.III.episodes_per_epoch=6",
                          "data.max_tracks=null")
    assert stage["final_stage"] == "all" and stage["freeze"] == []
    assert _terms(records) == GEO | BASE | {"singular", "sparse"}
    for r in records:
        assert all(math.isfinite(r[t]) for t in r["terms"]) and math.isfinite(r["loss"]) and not r["skipped"]
        # A track clip's step has the sparse term and its surviving track count (no cap: all of them).
        assert ("sparse" in r["terms"]) == ("track_counts" in r)
        assert ("singular" in r["terms"]) != ("track_counts" in r)  # batch size 1: one kind per step
    counts = [n for r in records for n in r.get("track_counts", [])]
    assert counts and max(counts) > 256 and min(counts) > 0  # above the smoke data's cap of 256: nothing capped


@pytest.mark.parametrize("setting, terms, frozen", [
    ("rigid", GEO | BASE | {"singular"}, []),
    ("nonrigid", GEO | BASE | {"sparse"}, []),
    ("geometry", GEO, ["motion_encoder", "base_head", "motion_head"]),
])
def test_final_stage_switches_terms_as_the_ablation_describes(root, tmp_path, setting, terms, frozen):
    """On the same mixed data (both kinds of clip in the run): "Rigid" adds only the singularity loss,
    "Non-Rigid" only the point loss of the track clips, "geometry" no motion term at all."""
    stage, records = _run(root, tmp_path / "run", f"final_stage={setting}", "data.batch_size=2",
                          "++curriculum.overrides.III.episodes_per_epoch=4")
    assert stage["final_stage"] == setting and stage["freeze"] == frozen
    assert _terms(records) == terms
    assert any("track_counts" in r for r in records)  # track clips were there, supervised or not
    assert all(math.isfinite(r[t]) for r in records for t in r["terms"])


def test_paper_settings_choose_their_data():
    """The paper config's rows: Rigid on rigid motion data, Non-Rigid on the track sets, All on both,
    every row with the static sets (depth and camera fine-tuning)."""
    static = {"arkitscenes", "hypersim", "scannetpp", "vkitti2", "waymo"}
    tracks = {"stereo4d", "pointodyssey", "dynamic_replica"}
    from train import config as train_config

    got = {}
    for setting in ("all", "rigid", "nonrigid", "geometry"):
        st = train_config.load_stage("III", final_stage=setting)
        assert "settings" not in st and st["final_stage"] == setting
        got[setting] = (set(st["datasets"]), st["loss"])
    assert got["all"][0] == got["geometry"][0] == static | tracks | {"kubric"}
    assert got["rigid"][0] == static | {"kubric"} and got["nonrigid"][0] == static | tracks
    assert got["rigid"][1]["sparse"] == 0 < got["rigid"][1]["singular"]
    assert got["nonrigid"][1]["singular"] == 0 < got["nonrigid"][1]["sparse"]
    assert got["all"][1]["singular"] > 0 and got["all"][1]["sparse"] > 0 and got["all"][1]["lambda_geo"] == 5.0
    with pytest.raises(ValueError, match="final_stage=mixed is not a setting of stage III .*all, rigid, nonrigid, geometry"):
        train_config.load_stage("III", final_stage="mixed")
    assert np.isclose(got["geometry"][1]["lambda_geo"], 5.0) and got["geometry"][1]["sparse"] == 0 == got["geometry"][1]["singular"]
