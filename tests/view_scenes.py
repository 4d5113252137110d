"""Generated 4D scenes for the viewer and export tests: a Kubric-format scene (conftest's
``scene_dir``) as a shard, and as a ``model.predict`` output whose "predictions" are that
scene's ground truth (depth, cameras, dense rigid tracks; weights one-hot on the instance, groups
= instances), so every answer is known."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from pipeline import shards
from common.geometry import depth_points_in_world
from pipeline.sources.kubric import convert_kubric_scene, read_scene_folder

from .conftest import JPEG_QUALITY, reader


def write_shard(scene_dir: Path, path: Path, size: int) -> dict:
    """The scene as a one-sample shard at ``path``; returns the decoded sample."""
    import webdataset as wds

    sample = convert_kubric_scene(read_scene_folder(scene_dir, "00003", "train"), reader("kubric", long_side=size).options)
    path.parent.mkdir(parents=True, exist_ok=True)
    with wds.TarWriter(str(path)) as writer:
        writer.write(shards.encode_sample(sample, JPEG_QUALITY))
    return next(shards.iter_samples(path))


def write_predictions(sample: dict, out_dir: Path) -> dict:
    """``out_dir/predictions.npz`` with the sample's ground truth under predict's names."""
    s, h, w = sample["rgb"].shape[:3]
    inst = sample["instance_map"]
    weights = np.eye(int(inst.max()) + 1, dtype=np.float32)[inst]
    arrays = {"images": sample["rgb"], "depth": sample["depth"], "cam2world": sample["cam2world"],
              "intrinsics": sample["intrinsics"],
              "points": depth_points_in_world(sample["depth"], sample["intrinsics"], sample["cam2world"]).astype(np.float32),
              "tracks": shards.dense_tracks(sample).astype(np.float32), "weights": weights, "labels": inst,
              "fps": np.float64(12.0)}
    out_dir.mkdir(parents=True, exist_ok=True)
    np.savez(out_dir / "predictions.npz", **arrays)
    return arrays
