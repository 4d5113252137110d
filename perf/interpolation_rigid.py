"""Base-space vs track-space interpolation / extrapolation on generated rigid scenes (paper §3.2).

    python -m perf.interpolation_rigid [--scenes 5 --frames 24 --long-side 112] [--write]

Scenes: the built-in sample generator (pipeline.synthetic: boxes and spheres, dynamic ones with
constant-velocity translation plus a spin of 0.05-0.15 rad/frame about their centre, moving
camera), converted to dense_rigid shards by the pipeline job, so the points, instance map and
per-instance SE(3) are exactly what the trainer and evaluation read. For every sample:
frame-0 points of all pixels, GT instance ids as segments, twist sequences = the unwrapped SE(3)
log of each instance's frame-0 -> frame-t transform, one-hot weights. Reported: the von Mises
score VM^fg (evaluation.metrics.von_mises_video, reference frame 0, point-frame weighted over the
queried frames, pooled over scenes), the worst segment-frame VM, and the EPE to the true
positions (sample units: mean point distance 1).
"""
from __future__ import annotations

import argparse
import datetime
import platform
import tempfile
import time
from pathlib import Path

import numpy as np

from pipeline import shards, synthetic
from pipeline.job import run_job
from pipeline.sources import job_config
from train.interpolation_check import compare_interpolation

SETTINGS = (
    ("interpolation, anchors every 2nd frame", lambda s: list(range(0, s, 2)), lambda s: list(range(1, s - 1, 2))),
    ("interpolation, anchors every 4th frame", lambda s: list(range(0, s, 4)),
     lambda s: [t for t in range(s - s % 4 if s % 4 else s - 3) if t % 4]),
    ("extrapolation, first half -> second half", lambda s: list(range(s // 2)), lambda s: list(range(s // 2, s))),
    ("extrapolation, all but the last 4 -> last 4", lambda s: list(range(s - 4)), lambda s: list(range(s - 4, s))),
)


def make_samples(root: Path, scenes: int, frames: int, long_side: int) -> list[dict]:
    synthetic.write_sample_dataset(root / "raw" / "validation", num_scenes=scenes, seed=100, num_frames=frames,
                                   height=128, width=128)
    cfg = job_config("kubric", root / "raw", job={"output_dir": str(root / "shards"), "num_workers": 0, "progress": False,
                                                  "resolution": {"long_side": long_side}, "shard": {"max_samples": 8},
                                                  "ray": {"max_retries": 0}})
    result = run_job(cfg)
    if result.failed:
        raise RuntimeError(f"{result.failed} scenes failed")
    return list(shards.iter_samples(root / "shards" / "kubric"))


def pooled(rows: list[dict], space: str, key: str) -> float:
    """Exact pooling over scenes: VM by its point-frame sums, EPE by point-frame counts."""
    if key == "vm_fg_max":
        return max(r[space][key] for r in rows)
    if key == "vm_fg":
        return sum(r[space]["vm_fg_sum"] for r in rows) / sum(r[space]["vm_fg_weight"] for r in rows)
    n = np.array([r[space]["epe_fg_count"] for r in rows], np.float64)
    return float(np.sum(n * np.array([r[space]["epe_fg"] for r in rows])) / np.sum(n))


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--scenes", type=int, default=5)
    ap.add_argument("--frames", type=int, default=24)
    ap.add_argument("--long-side", type=int, default=112)
    ap.add_argument("--write", action="store_true")
    args = ap.parse_args()
    start = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        samples = make_samples(Path(tmp), args.scenes, args.frames, args.long_side)
    lines = []
    for method in ("linear", "cubic"):
        for name, anchors_of, queries_of in SETTINGS:
            rows = []
            for sample in samples:
                s = sample["depth"].shape[0]
                p0 = shards.frame0_points(sample).reshape(-1, 3)
                lab = sample["instance_map"].reshape(-1)
                ok = np.isfinite(p0).all(axis=1)
                rows.append(compare_interpolation(p0[ok], lab[ok], sample["instance_se3"], anchors_of(s), queries_of(s),
                                                  method))
            lines.append(f"| {method} | {name} | {pooled(rows, 'base', 'vm_fg'):.2e} | {pooled(rows, 'base', 'vm_fg_max'):.2e} "
                         f"| {pooled(rows, 'track', 'vm_fg'):.4f} | {pooled(rows, 'track', 'vm_fg_max'):.4f} "
                         f"| {pooled(rows, 'base', 'epe_fg'):.2e} | {pooled(rows, 'track', 'epe_fg'):.2e} |")
    elapsed = time.perf_counter() - start
    h = samples[0]["depth"].shape[1:]
    text = "\n".join([
        "# Interpolation and extrapolation in base space vs track space",
        "",
        f"_{datetime.date.today()} — {platform.processor() or platform.machine()}, CPU; {elapsed:.0f} s_",
        "",
        f"`python -m perf.interpolation_rigid --scenes {args.scenes} --frames {args.frames} "
        f"--long-side {args.long_side} --write`: {len(samples)} generated rigid scenes "
        f"(built-in sample generator, seed 100), {args.frames} frames, {h[0]}x{h[1]} px, converted to dense_rigid "
        "shards by the pipeline job; all frame-0 pixels, GT instances as segments.",
        "",
        "Base space: per-instance twist sequences (unwrapped SE(3) log of the GT motion) interpolated in se(3), "
        "one-hot weights, Exp per point (`model.interpolation.base_space_tracks`). Track space: each point's "
        "position interpolated on its own (`track_space_tracks`). VM^fg = `evaluation.metrics.von_mises_video` "
        "dynamic foreground score over the queried frames (reference frame 0, weighted by segment points and "
        "frames, pooled over scenes); max = the worst segment-frame; EPE^fg = mean distance of the object "
        "points (static objects included) to their true positions (scene units: mean point distance 1).",
        "",
        "| method | setting | base VM^fg | base VM max | track VM^fg | track VM max | base EPE^fg | track EPE^fg |",
        "|---|---|---:|---:|---:|---:|---:|---:|",
        *lines,
        "",
        "Base-space results stay rigid to round-off (VM^fg ~ 1e-15, worst ~ 1e-14) in every setting; track-space "
        "results deform, the more the larger the rotation between anchors and the further the extrapolation "
        "(cubic extrapolation over 12 frames blows up). Rigidity is not accuracy: the generated objects spin about "
        "their own centre while translating, which is not a constant screw, so a twist sequence interpolated "
        "linearly (or cubically) in time follows a slightly different path; here its position error is 1.2-1.7x "
        "the track-space one, while its shape stays exact. For a constant screw (the known-answer test in "
        "tests/test_interpolation.py) base space is exact in position too.",
        "",
    ])
    print(text)
    if args.write:
        Path(__file__).with_name("RESULTS-interpolation.md").write_text(text)


if __name__ == "__main__":
    main()
