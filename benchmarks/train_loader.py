"""Loader throughput: clips/s per worker at 24 frames of 294x518, and scaling with workers,
against a per-file loader that reads the same scenes the way the released code does.

    python -m benchmarks.train_loader [--out DIR] [--clips 24] [--workers 0 1 2]

Data: the built-in sample generated at 518x518 (5 scenes, 24 frames), converted to shards at
long side 518. The per-file baseline writes each scene as the released Kubric layout
(`frames/000..023.png`, `static.png`, a dense float32 world-point tensor (1,24,518,518,3) as .npy
instead of .pt -- same bytes, no pickle) and reads it like `kubric_motion.py`: PIL open + RGB +
Lanczos resize to 518x518 + ToTensor per frame, the world points loaded whole, nearest-resized,
scaled, and turned into per-frame displacements. Ours decodes the shard window (JPEG + 16-bit
depth PNGs), picks the clip, crops 294x518, re-anchors and re-normalises; dense targets are then
built on the training device (not counted here: they are GPU work).
"""
from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
import torch

from pipeline.job import run_job
from pipeline.shards import dense_tracks, iter_samples
from pipeline.synthetic import write_sample_dataset
from train.data import build_loader

SIZE = 518


def make_data(out: Path) -> tuple[Path, Path]:
    shards, files = out / "shards", out / "perfile"
    if not (shards / "kubric" / "train").exists():
        raw = out / "raw"
        write_sample_dataset(raw / "train", num_scenes=5, seed=0, num_frames=24, height=SIZE, width=SIZE)
        run_job({"output_dir": str(shards), "num_workers": 0, "limit": None, "progress": False,
                 "resolution": {"long_side": SIZE, "multiple": 14}, "shard": {"max_samples": 8, "jpeg_quality": 95},
                 "ray": {"address": None, "cpus_per_task": 1, "max_retries": 3, "object_store_memory": None},
                 "dataset": {"name": "kubric", "root": str(raw), "splits": None, "alignment": {}}})
    if not files.exists():
        from PIL import Image

        for sample in iter_samples(shards / "kubric" / "train"):
            seq = files / sample["__key__"]
            (seq / "frames").mkdir(parents=True)
            for t, frame in enumerate(sample["rgb"]):
                Image.fromarray(frame).save(seq / "frames" / f"{t:03d}.png")
            static = (sample["instance_map"] == 0).astype(np.uint8) * 255
            Image.fromarray(static).save(seq / "static.png")
            tracks = np.nan_to_num(dense_tracks(sample)).astype(np.float32)[None]
            np.save(seq / "world_pts.npy", tracks)
            (seq / "scale.txt").write_text("1.0")
    return shards, files


def released_style_clip(seq: Path) -> dict:
    """One clip read as kubric_motion.py does (24 PNGs + the dense world-point tensor)."""
    from PIL import Image

    imgs = []
    for t in range(24):
        im = Image.open(seq / "frames" / f"{t:03d}.png").convert("RGB").resize((SIZE, SIZE), Image.LANCZOS)
        imgs.append(torch.from_numpy(np.asarray(im, np.float32) / 255.0).permute(2, 0, 1))
    pts = torch.from_numpy(np.load(seq / "world_pts.npy", allow_pickle=False))[0]
    pts = torch.nn.functional.interpolate(pts.permute(0, 3, 1, 2), size=(SIZE, SIZE), mode="nearest-exact")
    pts = pts.permute(0, 2, 3, 1) / float((seq / "scale.txt").read_text())
    disp = pts - pts[:1]
    seg = np.asarray(Image.open(seq / "static.png").convert("L").resize((SIZE, SIZE), Image.NEAREST)) != 0
    return {"img": torch.stack(imgs), "world_pt": pts[0], "disp": disp, "background": torch.from_numpy(seg)}


def time_perfile(files: Path, clips: int) -> float:
    seqs = sorted(p for p in files.iterdir() if p.is_dir())
    released_style_clip(seqs[0])  # warm the page cache like the shards get warmed
    t0 = time.perf_counter()
    for i in range(clips):
        released_style_clip(seqs[i % len(seqs)])
    return clips / (time.perf_counter() - t0)


def time_ours(shards: Path, clips: int, workers: int) -> float:
    loader = build_loader(shards=shards / "kubric" / "train", clip_frames=(24, 24), crop_sizes=[(294, 518)],
                          batch_size=1, num_workers=workers, seed=0, batches_per_epoch=clips + max(workers, 1) * 2,
                          shuffle_buffer=2, stride_max=1)
    loader.set_position(0, 0)
    it = iter(loader)
    for _ in range(max(workers, 1) * 2):  # worker start-up and first shard opens are not throughput
        next(it)
    t0 = time.perf_counter()
    for _ in range(clips):
        next(it)
    return clips / (time.perf_counter() - t0)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--out", type=Path, default=Path("outputs/bench_loader"))
    ap.add_argument("--clips", type=int, default=24)
    ap.add_argument("--workers", type=int, nargs="+", default=[0, 1, 2])
    args = ap.parse_args()
    torch.set_num_threads(1)
    shards, files = make_data(args.out)
    res = {"perfile_clips_per_s": time_perfile(files, max(4, args.clips // 4))}
    for w in args.workers:
        res[f"ours_workers{w}_clips_per_s"] = time_ours(shards, args.clips, w)
    print(json.dumps(res, indent=1))


if __name__ == "__main__":
    main()
