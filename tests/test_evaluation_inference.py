"""The benchmarks' model interface (evaluation/benchmarks/inference.py): its long side comes from
each benchmark's conf/benchmark/ node, its resize multiple from the model config, no second default."""
from __future__ import annotations

import dataclasses
import inspect
from types import SimpleNamespace

import numpy as np
import pytest

from evaluation import evaluate
from evaluation.benchmarks.inference import Inference
from evaluation.benchmarks.registry import BENCHMARK_CONF

# Each benchmark's predict-half long side as it resolved while Inference still had a code default of
# 518 (issue 29): the runner passed each node's `long_side`, all 518; efficiency, which has none, got
# the default and resizes to its `size` (518 x 518), whose long side it now passes.
LONG_SIDE_BEFORE = {"da3bench": 518, "efficiency": 518, "kubric_rigid": 518, "pose_trajectory": 518,
                    "tapvid3d": 518, "video_depth": 518, "worldtrack": 518}


def test_every_benchmark_resolves_the_long_side_it_had(tmp_path):
    assert {p.stem for p in BENCHMARK_CONF.glob("*.yaml")} == set(LONG_SIDE_BEFORE)  # a new one is added here
    for name, before in LONG_SIDE_BEFORE.items():
        node = evaluate.benchmark_config([f"benchmark={name}", f"benchmark.root={tmp_path}"]).benchmark
        resolved = max(int(v) for v in node.size) if name == "efficiency" else int(node.long_side)
        assert resolved == before, name


def test_the_long_side_is_declared_without_a_default():
    field = {f.name: f for f in dataclasses.fields(Inference)}["long_side"]
    assert field.default is dataclasses.MISSING and field.default_factory is dataclasses.MISSING
    params = inspect.signature(Inference.load).parameters
    for name in ("model_cfg", "device", "seed", "long_side"):
        assert params[name].default is inspect.Parameter.empty, name
    with pytest.raises(TypeError, match="long_side"):
        Inference(model=None, device="cpu", info={})


def test_resize_takes_the_patch_size_from_the_model_config():
    frames = np.zeros((2, 60, 90, 3), np.uint8)

    def infer(patch: int, long_side):
        return Inference(SimpleNamespace(cfg=SimpleNamespace(patch_size=patch)), "cpu", {}, long_side=long_side)

    assert infer(14, 56).resize(frames).shape == (2, 42, 56, 3)  # 60x90 -> long side 56, short 37.3 -> 3 patches
    assert infer(8, 56).resize(frames).shape == (2, 40, 56, 3)   # the same video in patches of 8: 5 x 7
    with pytest.raises(ValueError, match="long_side=None"):
        infer(14, None).resize(frames)  # clips fed at the model's size (shards) are not resized
