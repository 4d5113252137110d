"""Evaluate a checkpoint on held-out dense-rigid shards, Kubric-Rigid-Eval style (paper Table 4).

    python -m train.evaluate ckpt=<checkpoint | none> [model=giant|tiny] [data=<shards: folder, .tar>]
                             [out=outputs/evaluate] [grouping.enabled=true] [frames=24] [max_samples=N] ...

``key=value`` overrides of ``conf/evaluate.yaml`` (same checkpoint rules as ``model.predict``:
platform ``.safetensors``, trainer ``step-*.pt``, a run folder, the released ``sm4rt.pt``, or
``none`` = random ``model=`` weights for smoke tests, announced loudly). ``data=null`` evaluates
the built-in sample's validation shards (made under ``sample.root`` on first use).

Per video (a ``dense_rigid`` shard sample; the clip is its first ``frames`` frames), the model
runs on the RGB in [0, 1] (eval mode, P0 = predicted frame-0 points) and is scored with
``train.metrics``:

* **VM** (``von_mises_video``): segments = GT frame-0 instance ids (0 = static background);
  dynamic foreground VM^fg without / with depth-edge filtering (edges of the predicted frame-0
  depth), background VM^bg, initial VM^fg (GT frame-0 points vs predicted ones at object-wise
  scale); pooled over videos by point-frame weights (``aggregate_von_mises``). The same dynamic
  scores of the GT tracks are the noise floor (row "ground truth").
* **AJ, APD, OA** (``tapvid3d``, TAPVid-3D protocol, ``scaling`` = median by default):
  ``num_tracks`` frame-0 pixels with valid depth (fixed random draw), world tracks mapped into each
  frame's camera (GT tracks with the GT cameras, predicted ones with the predicted cameras).
  Visibility is not stored for dense rigid shards, so it is derived by a depth test: a point is
  visible at t when it projects inside the image in front of the camera and its depth is at most
  ``(1 + occlusion_tolerance)`` times the depth map there (GT depth for GT, predicted depth for
  the prediction). Intrinsics at 256 px short side (``metric_intrinsics``).
* **Track EPE / APD_3D** (``worldtrack``, global median-scale alignment, all frames).
* **Depth** AbsRel, delta<1.25 (``video_depth``, per-sequence median alignment).
* **Pose** AUC@3 / AUC@30 (``pose_auc``).

With ``grouping.enabled`` a second row, "(adaptive)", re-scores the tracks after adaptive
grouping of the weights (``model.grouping``), as Table 4's "SM4RT (Adaptive)".
Outputs: ``<out>/evaluation.json`` (config, checkpoint, per-video and aggregate numbers) and
``<out>/evaluation.md`` (the tables).
"""

from __future__ import annotations

import json
import os
import sys
import time
from pathlib import Path
from typing import Sequence

import numpy as np
import torch

from pipeline import shards as shard_io

from .metrics import aggregate_von_mises, metric_intrinsics, pose_auc, tapvid3d, video_depth, von_mises_video, world_to_camera, worldtrack

VM_KEYS = ("fg_dynamic", "fg_dynamic_edge_filtered", "bg_dynamic", "fg_initial")


def visibility(cam_tracks: np.ndarray, depth: np.ndarray, intrinsics: np.ndarray, tol: float) -> np.ndarray:
    """(t, n) bool: in the image, in front, and not behind the depth map by more than ``tol``."""
    t, h, w = depth.shape
    z = cam_tracks[..., 2]
    zs = np.where(z > 1e-9, z, 1e-9)
    u = intrinsics[:, None, 0, 0] * cam_tracks[..., 0] / zs + intrinsics[:, None, 0, 2]
    v = intrinsics[:, None, 1, 1] * cam_tracks[..., 1] / zs + intrinsics[:, None, 1, 2]
    ui, vi = np.round(u).astype(np.int64), np.round(v).astype(np.int64)
    inside = np.isfinite(z) & (z > 1e-9) & (ui >= 0) & (ui < w) & (vi >= 0) & (vi < h)
    d = depth[np.arange(t)[:, None], np.clip(vi, 0, h - 1), np.clip(ui, 0, w - 1)]
    return inside & (d > 0) & (z <= d * (1 + tol))


def score_video(pred: dict, sample: dict, num_tracks: int = 2048, occlusion_tolerance: float = 0.03,
                scaling: str = "median", seed: int = 0) -> dict:
    """All numbers of one video. ``pred``: numpy ``tracks`` (S,H,W,3), ``depth`` (S,H,W),
    ``cam2world`` (S,4,4), ``intrinsics`` (S,3,3); ``sample``: a decoded dense_rigid sample
    (already cut to the same S frames)."""
    s, h, w = sample["depth"].shape
    gt = shard_io.dense_tracks(sample).reshape(s, h * w, 3)
    labels = sample["instance_map"].reshape(-1)
    valid0 = np.isfinite(gt[0]).all(axis=1) & (sample["depth"][0].reshape(-1) > 0)
    gt_filled = np.where(np.isfinite(gt), gt, 0.0)
    tracks = pred["tracks"].reshape(s, h * w, 3).astype(np.float64)
    vm = von_mises_video(tracks, labels, gt_tracks=gt_filled, valid=np.broadcast_to(valid0, (s, h * w)),
                         image_hw=(h, w))

    rng = np.random.default_rng(seed)
    cand = np.flatnonzero(valid0)
    idx = np.sort(rng.choice(cand, min(num_tracks, cand.size), replace=False))
    gt_cam = world_to_camera(gt[:, idx], sample["cam2world"].astype(np.float64))
    pr_cam = world_to_camera(tracks[:, idx], pred["cam2world"].astype(np.float64))
    gt_vis = visibility(gt_cam, sample["depth"].astype(np.float64), sample["intrinsics"].astype(np.float64),
                        occlusion_tolerance)
    gt_vis[0] = True  # the queries: frame-0 pixels, visible by construction
    pr_vis = visibility(pr_cam, pred["depth"].astype(np.float64), pred["intrinsics"].astype(np.float64),
                        occlusion_tolerance)
    k0 = sample["intrinsics"][0]
    intr = metric_intrinsics([k0[0, 0], k0[1, 1], k0[0, 2], k0[1, 2]], (h, w))
    queries = np.stack([np.zeros(idx.size), idx // w, idx % w], axis=1).astype(np.float64)
    tv = tapvid3d(~gt_vis, gt_cam, ~pr_vis, pr_cam, intr, scaling=scaling, query_points=queries, order="t n")
    wt = worldtrack(gt[:, idx], tracks[:, idx], alignment="global", num_frames=None)
    dep = video_depth(pred["depth"], sample["depth"], alignment="median")
    pose = pose_auc(pred["cam2world"], sample["cam2world"]) if s > 1 else {}
    return {
        "key": sample.get("__key__"), "frames": int(s), "tracks": int(idx.size),
        "vm": vm,
        "tapvid3d": {k: float(v) for k, v in tv.items()},
        "worldtrack": {k: wt[k] for k in ("epe", "apd", "epe_dynamic", "apd_dynamic", "num_dynamic", "scale", "label")},
        "depth": {k: dep[k] for k in ("abs_rel", "delta_1")},
        "pose": {k: pose[k] for k in ("auc@3", "auc@30")} if pose else {},
    }


def _mean(rows, section, key):
    vals = [r[section][key] for r in rows if key in r[section] and np.isfinite(r[section][key])]
    return float(np.mean(vals)) if vals else float("nan")


def aggregate(rows: list[dict]) -> dict:
    vm = aggregate_von_mises([r["vm"] for r in rows])
    out = {"videos": len(rows), "vm": {k: v["value"] for k, v in vm.items()},
           "vm_detail": vm,
           "average_jaccard": _mean(rows, "tapvid3d", "average_jaccard"),
           "average_pts_within_thresh": _mean(rows, "tapvid3d", "average_pts_within_thresh"),
           "occlusion_accuracy": _mean(rows, "tapvid3d", "occlusion_accuracy"),
           "epe": _mean(rows, "worldtrack", "epe"), "apd_3d": _mean(rows, "worldtrack", "apd"),
           "epe_dynamic": _mean(rows, "worldtrack", "epe_dynamic"),
           "abs_rel": _mean(rows, "depth", "abs_rel"), "delta_1": _mean(rows, "depth", "delta_1"),
           "auc@3": _mean(rows, "pose", "auc@3"), "auc@30": _mean(rows, "pose", "auc@30")}
    return out


def _f(x, digits=4, scale=1.0):
    return "N/A" if x is None or not np.isfinite(x) else f"{x * scale:.{digits}f}"


def markdown(results: dict, title: str) -> str:
    """Tables laid out like the paper's Table 4 (+ tracking/depth/pose details)."""
    lines = [f"# {title}", "",
             f"{results['videos']} videos, {results['config_summary']}", "",
             "## Entity deformation and dense tracking (Table 4 layout)", "",
             "| Model | VM^fg dynamic (↓) raw / edge-filtered | VM^bg dynamic (↓) | VM^fg initial (↓) | AJ (↑) | APD (↑) |",
             "|---|---|---|---|---|---|"]
    for name, agg in results["rows"].items():
        vm = agg["vm"]
        lines.append(f"| {name} | {_f(vm.get('fg_dynamic'))} / {_f(vm.get('fg_dynamic_edge_filtered'))} "
                     f"| {_f(vm.get('bg_dynamic'))} | {_f(vm.get('fg_initial'))} "
                     f"| {_f(agg['average_jaccard'], 2, 100)} | {_f(agg['average_pts_within_thresh'], 2, 100)} |")
    gt = results["rows"][next(iter(results["rows"]))]["vm"]
    notes = []
    for name, agg in results["rows"].items():
        d = agg["vm_detail"]
        notes.append(f"{name}: " + ", ".join(f"{k} {d[k]['segments']} scored / {d[k]['skipped']} skipped"
                                             for k in VM_KEYS if k in d))
    lines.append(f"| ground truth (noise floor) | {_f(gt.get('fg_dynamic_gt'))} / N/A | {_f(gt.get('bg_dynamic_gt'))} "
                 "| 0 | 100.00 | 100.00 |")
    lines += ["", "VM segments (skipped = fewer than 4 points or reference points not spanning 3D, "
              "e.g. a flat predicted depth): " + "; ".join(notes) + "."]
    lines += ["", "## Tracking, depth and pose", "",
              "| Model | OA (↑) | EPE (↓) | EPE dyn (↓) | APD_3D (↑) | AbsRel (↓) | δ<1.25 (↑) | AUC@3 (↑) | AUC@30 (↑) |",
              "|---|---|---|---|---|---|---|---|---|"]
    for name, agg in results["rows"].items():
        lines.append(f"| {name} | {_f(agg['occlusion_accuracy'], 2, 100)} | {_f(agg['epe'])} | {_f(agg['epe_dynamic'])} "
                     f"| {_f(agg['apd_3d'], 2, 100)} | {_f(agg['abs_rel'])} | {_f(agg['delta_1'], 2, 100)} "
                     f"| {_f(agg['auc@3'], 2, 100)} | {_f(agg['auc@30'], 2, 100)} |")
    lines += ["", "VM: von Mises equivalent Green-Lagrange strain (paper App. A; choices in train/metrics/deformation.py). "
              "AJ / APD / OA: TAPVid-3D (3D-AJ, APD, occlusion accuracy; %), depth-test visibility. EPE / APD_3D: "
              "WorldTrack with global median scale. Depth: median-aligned per video. AUC in %.", ""]
    if results.get("random_weights"):
        lines.insert(1, "\n**RANDOM WEIGHTS (ckpt=none): these numbers are meaningless, smoke test only.**\n")
    return "\n".join(lines)


def evaluate(cfg: dict) -> dict:
    from model import dense_motion
    from model.predict import load_model, resolve_device

    t0 = time.perf_counter()
    data = cfg["data"]
    if data is None or str(data).lower() in ("none", "null", ""):
        from .sample_shards import ensure_sample_shards

        smp = cfg["sample"]
        ensure_sample_shards(smp["root"], smp)
        data = str(Path(smp["root"]) / smp["dataset"] / "validation")
    paths = shard_io.shard_paths(data)
    if not paths:
        raise SystemExit(f"no shards (.tar) found at {data}")
    device = resolve_device(cfg["device"])
    model, ckpt_info = load_model(cfg["ckpt"], cfg["model"], device, int(cfg["seed"]))
    g = cfg["grouping"]
    rows = {"model": []}
    if g["enabled"]:
        rows["model (adaptive)"] = []
    skipped = []
    for i, sample in enumerate(shard_io.iter_samples(paths)):
        if cfg["max_samples"] is not None and i >= int(cfg["max_samples"]):
            break
        if sample["meta"]["motion"] != "dense_rigid":
            skipped.append({"key": sample["__key__"], "reason": f"motion {sample['meta']['motion']}"})
            continue
        s = sample["depth"].shape[0] if cfg["frames"] is None else min(int(cfg["frames"]), sample["depth"].shape[0])
        for k in ("rgb", "depth", "intrinsics", "cam2world", "instance_se3"):
            sample[k] = sample[k][:s]
        images = torch.from_numpy(sample["rgb"]).to(device).permute(0, 3, 1, 2).float().div(255)[None]
        with torch.inference_mode():
            out = model(images)
        base = {k: out[k][0].float().cpu().numpy() for k in ("depth", "cam2world", "intrinsics", "tracks")}
        kw = dict(num_tracks=int(cfg["num_tracks"]), occlusion_tolerance=float(cfg["occlusion_tolerance"]),
                  scaling=cfg["scaling"], seed=int(cfg["seed"]))
        rows["model"].append(score_video(base, sample, **kw))
        if g["enabled"]:
            from model.grouping import adaptive_grouping

            res = adaptive_grouping(out.weights, eps=g["eps"], min_samples=g["min_samples"],
                                    min_cluster_size=g["min_cluster_size"], revert_threshold=g["revert_threshold"],
                                    backend=g["backend"], fit_points=g["fit_points"], seed=int(cfg["seed"]))
            with torch.inference_mode():
                tr = dense_motion.tracks(res.weights, out.twists, out.points0,
                                         recenter_compose=not model.cfg.official_inference)
            row = score_video({**base, "tracks": tr[0].float().cpu().numpy()}, sample, **kw)
            row["grouping"] = {"clusters": res.num_clusters[0], "noise_fraction": res.noise_fraction[0],
                               "backend": res.backend}
            rows["model (adaptive)"].append(row)
        print(f"[{i}] {sample['__key__']}: VM^fg {rows['model'][-1]['vm']['fg_dynamic']['value']:.4f}, "
              f"AJ {rows['model'][-1]['tapvid3d']['average_jaccard']:.3f}", flush=True)
    if not rows["model"]:
        raise SystemExit(f"no dense_rigid samples in {data}")
    results = {
        "checkpoint": ckpt_info, "random_weights": ckpt_info["random_weights"], "data": str(data),
        "shards": paths, "device": str(device), "videos": len(rows["model"]), "skipped": skipped,
        "rows": {name: aggregate(r) for name, r in rows.items()},
        "per_video": rows, "config": cfg,
        "config_summary": (f"first {cfg['frames'] or 'all'} frames, {cfg['num_tracks']} TAPVid-3D tracks per video, "
                           f"scaling={cfg['scaling']}, checkpoint {ckpt_info['kind']} ({ckpt_info['path']})"),
        "seconds": round(time.perf_counter() - t0, 2),
    }
    out_dir = Path(cfg["out"])
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / "evaluation.json").write_text(json.dumps(results, indent=2, default=float))
    md = markdown(results, "Kubric-Rigid-Eval style evaluation")
    (out_dir / "evaluation.md").write_text(md)
    print(md)
    if ckpt_info["random_weights"]:
        print("WARNING: ckpt=none, the model has RANDOM WEIGHTS; the numbers above are meaningless.",
              file=sys.stderr, flush=True)
    print(f"wrote {out_dir / 'evaluation.json'} and {out_dir / 'evaluation.md'}", flush=True)
    return results


BENCHMARK_CONF = Path(__file__).resolve().parent.parent / "conf" / "benchmark"


def benchmark_config(argv: Sequence[str]):
    """``conf/evaluate.yaml`` with ``conf/benchmark/<name>.yaml`` under ``benchmark`` and the other
    ``key=value`` overrides (``benchmark.<switch>=...`` included) merged on top; struct mode, so a
    misspelt switch is an error. ``ckpt`` is optional here (``predictions=`` instead)."""
    from omegaconf import OmegaConf

    from model.predict import CONF_DIR

    names = [a.split("=", 1)[1] for a in argv if a.startswith("benchmark=")]
    rest = [a for a in argv if not a.startswith("benchmark=")]
    name = names[-1]
    path = BENCHMARK_CONF / f"{name}.yaml"
    if not path.exists():
        known = sorted(p.stem for p in BENCHMARK_CONF.glob("*.yaml"))
        raise SystemExit(f"unknown benchmark {name!r}; conf/benchmark/ has {known}")
    base = OmegaConf.load(CONF_DIR / "evaluate.yaml")
    base.ckpt = None
    base.benchmark = OmegaConf.load(path)
    OmegaConf.set_struct(base, True)
    bad = [a for a in rest if "=" not in a]
    if bad:
        raise SystemExit(f"arguments must be key=value, got {bad} (see conf/evaluate.yaml, {path.name})")
    try:
        cfg = OmegaConf.merge(base, OmegaConf.from_dotlist(rest))
    except Exception as exc:  # omegaconf's ConfigKeyError etc.
        raise SystemExit(f"bad override: {exc}") from None
    missing = sorted(OmegaConf.missing_keys(cfg))
    if missing:
        raise SystemExit(f"missing required value(s): {', '.join(k + '=...' for k in missing)}")
    OmegaConf.resolve(cfg)
    return cfg


def run_benchmark(cfg) -> dict | None:
    """``benchmark=<name>``: the benchmark layer (train/benchmarks/core.py)."""
    from .benchmarks.core import RunContext, load_benchmark

    ckpt = None if cfg.ckpt is None else str(cfg.ckpt)  # "none" = random weights (smoke tests)
    if ckpt is None and cfg.predictions is None:
        raise SystemExit(f"benchmark={cfg.benchmark.name}: pass ckpt=<checkpoint> (predict and score) "
                         "or predictions=<dir> (score stored predictions)")
    bench = load_benchmark(cfg.benchmark)
    ctx = RunContext(out=Path(cfg.out), ckpt=None if ckpt is None else str(ckpt),
                     predictions=None if cfg.predictions is None else Path(str(cfg.predictions)),
                     model=cfg.model, device=str(cfg.device), seed=int(cfg.seed),
                     workers=cfg.benchmark.get("workers"), rank=int(os.environ.get("RANK", "0")),
                     world_size=int(os.environ.get("WORLD_SIZE", "1")), extra=cfg)
    return bench.run(ctx)


def main(argv: Sequence[str] | None = None) -> dict | None:
    from model.predict import load_config

    argv = list(sys.argv[1:] if argv is None else argv)
    if any(a in ("-h", "--help") for a in argv):
        print(__doc__)
        raise SystemExit(0)
    if any(a.startswith("benchmark=") for a in argv):
        return run_benchmark(benchmark_config(argv))
    return evaluate(load_config("evaluate", argv))


if __name__ == "__main__":
    from .benchmarks.core import exit_code

    _res = main()
    sys.exit(exit_code(_res) if _res is not None and "benchmark" in _res else 0)
