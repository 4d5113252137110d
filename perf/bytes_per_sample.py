"""Bytes per Kubric sample: this project's shard sample vs the layout the released SM4RT code reads.

    python perf/bytes_per_sample.py [--scenes 2]

The released layout (official-sm4rt.md §3.1) per 24-frame scene: 24 PNG frames, a float32 dense
world-point tensor (1,S,H,W,3) saved with torch.save, and a static-mask PNG. Ours: the shard
sample (JPEG frames, log-coded 16-bit depth PNGs, cameras, frame-0 instance map and per-instance
SE(3)), which holds the same tracks exactly (`dense_tracks`) plus depth and cameras. Both are
measured for the same generated scenes at Kubric's 512x512 (ours resized to 518x518).
"""
from __future__ import annotations

import argparse
import io
import tempfile
from pathlib import Path

import numpy as np
import torch

from pipeline import shards
from common.image_files import encode_image
from pipeline.sources import job_config
from pipeline.sources.kubric import KubricOptions, convert_kubric_scene, read_scene_folder
from pipeline.synthetic import make_scene, write_scene


def released_layout_bytes(raw_rgb: np.ndarray, sample: dict) -> int:
    """The released files for one scene at the raw resolution (512x512 for MOVi-F)."""
    s, h, w = raw_rgb.shape[:3]
    # Dense world points of every frame-0 pixel, float32 (1,S,H,W,3), as torch.save writes them.
    # The values are this sample's tracks resampled to the raw grid; torch.save does not compress.
    tracks = shards.dense_tracks(sample).astype(np.float32)
    rows = np.linspace(0, tracks.shape[1] - 1, h).round().astype(int)
    cols = np.linspace(0, tracks.shape[2] - 1, w).round().astype(int)
    buf = io.BytesIO()
    torch.save(torch.from_numpy(np.ascontiguousarray(tracks[:, rows][:, :, cols]))[None], buf)
    frames = sum(len(encode_image(f, ".png")) for f in raw_rgb)
    static = (shards.moving_mask(sample) == 0)[rows][:, cols]
    mask = len(encode_image(static.astype(np.uint8) * 255, ".png"))
    return len(buf.getvalue()) + frames + mask


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--scenes", type=int, default=2)
    args = parser.parse_args()
    tmp = Path(tempfile.mkdtemp())
    ours, theirs = [], []
    job = job_config("kubric", tmp)  # conf/preprocess.yaml's resolution, conf/dataset/kubric.yaml's checks
    options = KubricOptions.from_config({**job["dataset"], "resolution": job["resolution"]})
    for i in range(args.scenes):
        folder = write_scene(make_scene(200 + i, height=512, width=512), tmp / f"{i:05d}")
        scene = read_scene_folder(folder, f"{i:05d}", "train")
        sample = convert_kubric_scene(scene, options)
        encoded = shards.encode_sample(sample, job["shard"]["jpeg_quality"])
        size = sum(len(v) for k, v in encoded.items() if k != "__key__")
        parts = {"rgb": 0, "depth": 0, "other": 0}
        for k, v in encoded.items():
            if k != "__key__":
                parts[k.split(".")[0] if k.split(".")[0] in parts else "other"] += len(v)
        decoded = shards.decode_sample(encoded)
        ours.append(size)
        theirs.append(released_layout_bytes(scene.rgb, decoded))
        print(f"scene {i}: ours {size / 1e6:.2f} MB (rgb {parts['rgb'] / 1e6:.2f}, depth {parts['depth'] / 1e6:.2f}, "
              f"rest {parts['other'] / 1e3:.1f} kB); released layout {theirs[-1] / 1e6:.1f} MB")
    print(f"mean: ours {np.mean(ours) / 1e6:.2f} MB, released {np.mean(theirs) / 1e6:.1f} MB, "
          f"ratio {np.mean(theirs) / np.mean(ours):.1f}x smaller")


if __name__ == "__main__":
    main()
