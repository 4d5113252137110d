"""Evaluate a checkpoint: on a public benchmark (``benchmark=``), or on held-out dense-rigid shards.

    python -m train.evaluate benchmark=<name> benchmark.root=<release as downloaded>
                             [ckpt=<checkpoint> | predictions=<dir>] [benchmark.split=...]
                             [benchmark.subsets=[...]] [benchmark.<protocol switch>=...] out=<dir>

loads ``conf/benchmark/<name>.yaml`` under ``benchmark`` and runs the benchmark layer
(``evaluation/benchmarks/``: predict half with ``ckpt=``, score half on ``predictions=`` or the
predicted files; ``out/results.json``, ``results.md``, ``per_video.jsonl``; exit status 1 when
any video is not scored). Without ``benchmark=``, the shard evaluation below (the functions of
``evaluation/benchmarks/kubric_rigid.py``; ``benchmark=kubric_rigid benchmark.source=shards`` scores
the same shards on Table 4's protocol):

    python -m train.evaluate ckpt=<checkpoint | none> [model=giant|tiny] [data=<shards: folder, .tar>]
                             [out=outputs/evaluate] [grouping.enabled=true] [frames=24] [max_samples=N] ...

``key=value`` overrides of ``conf/evaluate.yaml`` (same checkpoint rules as ``model.predict``,
``model.checkpoint.load_model``: platform ``.safetensors``, trainer ``step-*.pt``, a run folder,
the released ``sm4rt.pt``, or ``none`` = random ``model=`` weights for smoke tests, announced
loudly). ``data=null`` evaluates the built-in sample's validation shards (made under
``sample.root`` on first use). Before the first clip, on a GPU (or the one ``plan.gpu`` /
``plan.memory_gib`` names), the largest clip the run will feed (from the shards' ``meta.json``)
is planned and one that does not fit is refused in one line (``check_shard_clips_fit``;
``plan.check=false`` skips).

Per video (a ``dense_rigid`` shard sample; the clip is its first ``frames`` frames), the model
runs on the RGB in [0, 1] (eval mode, P0 = predicted frame-0 points) and is scored with
``evaluation.metrics``:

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
* **Track EPE / APD_3D** (``worldtrack``, global median-scale alignment, all frames; EPE dyn is the
  mean over videos with moving tracks). Not comparable with the WorldTrack table
  (``benchmark=worldtrack``: first 64 frames, queries visible in frame 0, St4RTrack's divisor).
* **Depth** AbsRel, delta<1.25 (``video_depth``, per-sequence median alignment).
* **Pose** AUC@3 / AUC@30 (``pose_auc``).

With ``grouping.enabled`` a second row, "(adaptive)", re-scores the tracks after adaptive
grouping of the weights (``model.grouping``), as Table 4's "SM4RT (Adaptive)".
Outputs: ``<out>/evaluation.json`` (config, checkpoint, per-video and aggregate numbers) and
``<out>/evaluation.md`` (the tables).
"""

from __future__ import annotations

import itertools
import json
import sys
import time
from pathlib import Path
from typing import Iterable, Iterator, Sequence


from common import cli
from common.cli import is_none, launcher_ranks
from pipeline import shards as shard_io

from .benchmarks.kubric_rigid import VM_KEYS, aggregate, markdown, predict_arrays, score_video  # noqa: F401 (API)
from .benchmarks.tracks import depth_test_visibility as visibility  # noqa: F401 (the former name)


def evaluate(cfg: dict) -> dict:
    from model.checkpoint import load_model
    from common.cli import resolve_device

    from .benchmarks.inference import Inference

    t0 = time.perf_counter()
    data = cfg["data"]
    if is_none(data):
        from pipeline.sample_shards import ensure_sample_shards

        smp = cfg["sample"]
        ensure_sample_shards(smp["root"], {k: v for k, v in smp.items() if k != "root"})
        data = str(Path(smp["root"]) / smp["dataset"] / "validation")
    paths = shard_io.shard_paths(data)
    if not paths:
        raise SystemExit(f"no shards (.tar) found at {data}")
    device = resolve_device(cfg["device"])
    model, ckpt_info = load_model(cfg["ckpt"], cfg["model"], device, int(cfg["seed"]))
    # the shards' clips are fed as stored (the pipeline wrote them at the model's input size): no resize
    infer = Inference(model, device, ckpt_info, long_side=None)
    check_shard_clips_fit(cfg, paths, infer)
    g = cfg["grouping"]
    rows = {"model": []}
    if g["enabled"]:
        rows["model (adaptive)"] = []
    skipped = []
    for i, sample in enumerate(evaluated(shard_io.iter_samples(paths), cfg)):
        s = clip_frames(sample["meta"], cfg)
        if s is None:
            skipped.append({"key": sample["__key__"], "reason": f"motion {sample['meta']['motion']}"})
            continue
        for k in ("rgb", "depth", "intrinsics", "cam2world", "instance_se3"):
            sample[k] = sample[k][:s]
        arrays = predict_arrays(infer, sample, g if g["enabled"] else None, int(cfg["seed"]))
        base = {k: arrays[k] for k in ("depth", "cam2world", "intrinsics", "tracks")}
        kw = dict(num_tracks=int(cfg["num_tracks"]), occlusion_tolerance=float(cfg["occlusion_tolerance"]),
                  scaling=cfg["scaling"], seed=int(cfg["seed"]))
        rows["model"].append(score_video(base, sample, **kw))
        if g["enabled"]:
            row = score_video({**base, "tracks": arrays["tracks_adaptive"]}, sample, **kw)
            row["grouping"] = {"clusters": int(arrays["grouping_clusters"]),
                               "noise_fraction": float(arrays["grouping_noise_fraction"]),
                               "backend": str(arrays["grouping_backend"])}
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


def evaluated(samples: Iterable, cfg: dict) -> Iterator:
    """The samples (decoded, or their metas) the shard evaluation reads: the first `max_samples`."""
    return itertools.islice(samples, None if cfg["max_samples"] is None else int(cfg["max_samples"]))


def clip_frames(meta: dict, cfg: dict) -> int | None:
    """Frames of the clip fed for a sample (its first `frames`); None: not scored (not dense_rigid)."""
    if meta["motion"] != "dense_rigid":
        return None
    return int(meta["num_frames"]) if cfg["frames"] is None else min(int(cfg["frames"]), int(meta["num_frames"]))


def largest_clips(metas: Iterable[dict], cfg: dict) -> list[tuple[int, int, int]]:
    """The (frames, height, width) of the clips the shard evaluation feeds that no other clip
    exceeds in every dimension (one size for shards of one conversion), largest first. The clips
    are the samples' own frames at their stored size, so the shards' metas (`num_frames`, `height`,
    `width`) give them exactly."""
    sizes = {(f, int(m["height"]), int(m["width"])) for m in evaluated(metas, cfg)
             if (f := clip_frames(m, cfg)) is not None}
    top = [a for a in sizes if not any(b != a and all(x <= y for x, y in zip(a, b)) for b in sizes)]
    return sorted(top, key=lambda c: c[0] * c[1] * c[2], reverse=True)


def check_shard_clips_fit(cfg: dict, paths: list[str], infer) -> None:
    """Before the first forward pass: each largest clip of the shards (read from their headers,
    `pipeline.shards.iter_metas`) must fit the GPU of `plan:` (model.memory_plan.check_inference,
    as model.predict and benchmark= check); one `error:` line otherwise."""
    from model import memory_plan

    if memory_plan.check_gpu(cfg["plan"], infer.device) is None:
        return  # plan.check=false, or a CPU run with no GPU named: no headers read
    for frames, height, width in largest_clips(shard_io.iter_metas(paths), cfg):
        cli.reporting(memory_plan.check_inference)(
            cfg["plan"], infer.device, infer.model.cfg, frames, height, width, infer.precision,
            "train.evaluate: the largest clip of the shards", fewer="frames=N")


def benchmark_config(argv: Sequence[str]):
    """``conf/evaluate.yaml`` with ``conf/benchmark/<name>.yaml`` under ``benchmark`` and the other
    ``key=value`` overrides (``benchmark.<switch>=...`` included) merged on top; struct mode, so a
    misspelt switch is an error. ``ckpt`` is optional here (``predictions=`` instead)."""
    from omegaconf import OmegaConf

    from common.cli import CONF_DIR, mode_shorthand

    from .benchmarks.registry import BENCHMARK_CONF, benchmark_node

    names = [a.split("=", 1)[1] for a in argv if a.startswith("benchmark=")]
    rest = [a for a in argv if not a.startswith("benchmark=")]
    name = names[-1]
    path = BENCHMARK_CONF / f"{name}.yaml"
    base = OmegaConf.load(CONF_DIR / "evaluate.yaml")
    base.ckpt = None
    base.benchmark = benchmark_node(name)
    OmegaConf.set_struct(base, True)
    bad = [a for a in rest if "=" not in a]
    if bad:
        raise SystemExit(f"arguments must be key=value, got {bad} (see conf/evaluate.yaml, {path.name})")
    rest = mode_shorthand(base, rest)  # benchmark.window=auto -> benchmark.window.mode=auto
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
    """``benchmark=<name>``: the benchmark layer (evaluation/benchmarks/runner.py)."""
    from .benchmarks.registry import load_benchmark
    from .benchmarks.runner import RunContext

    ckpt = None if cfg.ckpt is None else str(cfg.ckpt)  # "none" = random weights (smoke tests)
    if ckpt is None and cfg.predictions is None:
        raise SystemExit(f"benchmark={cfg.benchmark.name}: pass ckpt=<checkpoint> (predict and score) "
                         "or predictions=<dir> (score stored predictions)")
    if ckpt is not None:
        check_benchmark_fits(cfg)
    bench = load_benchmark(cfg.benchmark)
    ranks = launcher_ranks()
    ctx = RunContext(out=Path(cfg.out), ckpt=None if ckpt is None else str(ckpt),
                     predictions=None if cfg.predictions is None else Path(str(cfg.predictions)),
                     model=cfg.model, device=str(cfg.device), seed=int(cfg.seed),
                     workers=cfg.benchmark.get("workers"), rank=ranks.rank,
                     world_size=ranks.world_size, extra=cfg)
    return bench.run(ctx)


def check_benchmark_fits(cfg) -> None:
    """Before the predict half: the benchmark's largest video (conf/plan.yaml `benchmarks`) must fit
    the GPU (`plan:` of conf/evaluate.yaml); one `error:` line otherwise. With `benchmark.window`
    the forward pass is a window (fixed frames), or whatever fits (auto: nothing to refuse)."""
    from model import memory_plan
    from model.config import ModelConfig

    videos = memory_plan.plan_settings()["benchmarks"]
    name = str(cfg.benchmark.name)
    window = cfg.benchmark.get("window")
    mode = None if window is None else str(window.mode)
    if not cfg.plan.check or name not in videos or mode == "auto":
        return
    model = str(cfg.model)
    mcfg = ModelConfig.from_yaml(model) if model.endswith((".yaml", ".yml")) else ModelConfig.named(model)
    (height, width), frames = videos[name]["size"], int(videos[name]["frames"])
    what = f"train.evaluate benchmark={name}: its largest video"
    if mode == "fixed" and window.frames is not None and int(window.frames) < frames:
        frames, what = int(window.frames), f"train.evaluate benchmark={name}: a window of its largest video"
    cli.reporting(memory_plan.check_inference)(
        dict(cfg.plan), cli.resolve_device(str(cfg.device)), mcfg, frames, int(height), int(width),
        memory_plan.precision(mcfg), what)


def main(argv: Sequence[str] | None = None) -> dict | None:
    from model.checkpoint import resolve_checkpoint
    from common.cli import load_config

    argv = list(sys.argv[1:] if argv is None else argv)
    if any(a in ("-h", "--help") for a in argv):
        print(__doc__)
        raise SystemExit(0)
    if any(a.startswith("benchmark=") for a in argv):
        return run_benchmark(benchmark_config(argv))
    return evaluate(load_config("evaluate", argv, checks={"ckpt": resolve_checkpoint}))


def command(argv: Sequence[str] | None = None) -> int:
    """The command's exit status: a benchmark's (1 when any video is not scored), else 0."""
    from .benchmarks.runner import exit_code

    res = cli.command(main)(argv)
    return exit_code(res) if res is not None and "benchmark" in res else 0


if __name__ == "__main__":
    sys.exit(command())
