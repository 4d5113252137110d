"""Inference efficiency (paper Table 5): time per sample, TFLOPs and peak GPU memory of SM4RT and
SM4RT (Adaptive), bf16, at the paper's input size and frame count, averaged over Kubric-Rigid.

Table 5: "measured under the same input resolution and frame number on BF16 precision averaged
over the 147 samples of the Kubric evaluation set" on one RTX 5880 (48 GB). Kubric frames are
square, so at the model's 518 px long side the input is 24 x 518 x 518 (``frames``, ``size``).

* Inputs: the Kubric-Rigid videos (``source=kubric_rigid``: ``conf/benchmark/kubric_rigid.yaml``'s
  reader and selection with ``benchmark.root``, first ``frames`` frames, resized to ``size``), or
  random frames of that size (``source=random``: content-independent timing of the plain row only;
  HDBSCAN's cost depends on the content, so the Adaptive row then is labelled as such).
* Time per sample (CUDA): wall time of one forward (``SM4RT``) and of forward + adaptive grouping
  (HDBSCAN on the weights, ``model.grouping``) + recomposition of the tracks (``SM4RT (Adaptive)``),
  under bf16 autocast, CUDA-synchronised, after ``warmup`` untimed runs; mean over the videos.
  Input upload and output download are excluded.
* Peak memory: ``torch.cuda.max_memory_allocated`` per sample (torch allocator; the CUDA context
  itself is not included), the maximum over the videos, in GB (1e9 bytes) and GiB.
* TFLOPs: ``torch.utils.flop_counter.FlopCounterMode`` on the meta device, the method of
  ``perf/model_flops.py`` (RESULTS-model.md); SM4RT (Adaptive) adds the recomposition's
  torch ops; HDBSCAN (scikit-learn / cuML, not torch) is not counted by this method: stated.
* Recorded with every number: device name, torch / CUDA / cuDNN versions, the model config and
  checkpoint hash, the input size.

Without a GPU: FLOPs are still counted, a tiny model is timed on the CPU so the path is tested
(labelled: not a Table 5 number), ``results.json`` says "no GPU", and the command exits 2.
"""

from __future__ import annotations

import datetime as _dt
import platform
import resource
import time
from pathlib import Path

import numpy as np

from .core import Benchmark, RunContext, checkpoint_info, plain, project_commit, to_json, write_text

ROWS = ("SM4RT", "SM4RT (Adaptive)")
EXIT_NO_GPU = 2


def software_versions() -> dict:
    import torch

    v = {"python": platform.python_version(), "torch": torch.__version__, "cuda": torch.version.cuda,
         "cudnn": torch.backends.cudnn.version() if torch.backends.cudnn.is_available() else None,
         "numpy": np.__version__, "platform": platform.platform()}
    try:
        import sklearn

        v["scikit-learn"] = sklearn.__version__
    except ImportError:  # pragma: no cover
        pass
    try:
        import cuml  # noqa: F401

        v["cuml"] = cuml.__version__
    except ImportError:
        v["cuml"] = None
    return v


def count_flops(model_cfg, frames: int, height: int, width: int) -> dict:
    """FLOPs of one forward and of the Adaptive row's extra torch ops, on the meta device."""
    import torch
    from torch.utils.flop_counter import FlopCounterMode

    from model import SM4RT, dense_motion

    with torch.device("meta"):
        model = SM4RT.from_config(model_cfg).eval()
    images = torch.rand(1, frames, 3, height, width, device="meta")
    counter = FlopCounterMode(display=False)
    with torch.no_grad(), counter:
        out = model(images)
    forward = counter.get_total_flops()
    extra = FlopCounterMode(display=False)
    with torch.no_grad(), extra:  # the grouped weights have the weights' shape: recomposition cost
        dense_motion.tracks(out.weights, out.twists, out.points0, recenter_compose=not model.cfg.official_inference)
    return {"SM4RT": forward, "SM4RT (Adaptive)": forward + extra.get_total_flops(),
            "method": "torch.utils.flop_counter.FlopCounterMode, meta device (perf/model_flops.py); "
                      "Adaptive = forward + track recomposition; HDBSCAN (not torch) not counted"}


def _frames_for(bench: "Efficiency", model, n: int, frames: int, size) -> list[tuple[str, np.ndarray]]:
    """(name, uint8 (S, H, W, 3) at ``size``) per input video; ``model`` (an Inference whose
    long_side is the long side of ``size``) resizes them as the predict half does."""
    h, w = size
    if bench.cfg["source"] == "random":
        rng = np.random.default_rng(int(bench.cfg["seed"]))
        return [(f"random_{i}", rng.integers(0, 256, (frames, h, w, 3), dtype=np.uint8)) for i in range(n)]
    from omegaconf import OmegaConf

    from .kubric_rigid import KubricRigid

    kcfg = OmegaConf.load(Path(__file__).resolve().parents[2] / "conf/benchmark/kubric_rigid.yaml")
    kcfg.root, kcfg.num_videos, kcfg.frames = str(bench.root), n, frames
    kcfg.source = bench.cfg["kubric_source"]
    kub = KubricRigid(kcfg)
    out = []
    for v in kub.videos():
        rgb = kub.sample(v)["rgb"]
        if rgb.shape[1:3] != (h, w):
            rgb = model.resize(rgb)
        if rgb.shape[1:3] != (h, w):
            raise SystemExit(f"efficiency: {v.name} resizes to {rgb.shape[1:3]}, not the configured size {h}x{w}")
        out.append((v.name, rgb))
    return out


def measure(model, frames_list, grouping: dict, warmup: int, cuda: bool, seed: int = 0) -> dict:
    """Per row: mean / per-video time (s), peak memory (bytes; CUDA allocator, or process max RSS on CPU)."""
    import torch

    from model import dense_motion
    from model.grouping import adaptive_grouping

    dev = model.device
    rows = {r: {"times": [], "peak": 0} for r in ROWS}

    def sync():
        if cuda:
            torch.cuda.synchronize(dev)

    def run(x, adaptive: bool):
        with torch.inference_mode(), model.autocast():
            out = model.model(x)
        if adaptive:
            res = adaptive_grouping(out.weights, eps=grouping["eps"], min_samples=grouping["min_samples"],
                                    min_cluster_size=grouping["min_cluster_size"],
                                    revert_threshold=grouping["revert_threshold"], backend=grouping["backend"],
                                    fit_points=grouping["fit_points"], seed=seed)
            with torch.inference_mode():
                dense_motion.tracks(res.weights, out.twists, out.points0, recenter_compose=not model.model.cfg.official_inference)
        return out

    for k, (_, rgb) in enumerate(frames_list):
        x = torch.from_numpy(np.ascontiguousarray(rgb)).to(dev).permute(0, 3, 1, 2).float().div(255)[None]
        for row in ROWS:
            adaptive = row != "SM4RT"
            if k == 0:
                for _ in range(warmup):
                    run(x, adaptive)
            sync()
            if cuda:
                torch.cuda.reset_peak_memory_stats(dev)
            t0 = time.perf_counter()
            run(x, adaptive)
            sync()
            rows[row]["times"].append(time.perf_counter() - t0)
            peak = torch.cuda.max_memory_allocated(dev) if cuda else resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
            rows[row]["peak"] = max(rows[row]["peak"], int(peak))
    return {r: {"time_s_per_sample": float(np.mean(v["times"])), "times_s": [float(t) for t in v["times"]],
                "peak_memory_bytes": v["peak"], "peak_memory_gb": v["peak"] / 1e9, "peak_memory_gib": v["peak"] / 2**30}
            for r, v in rows.items()}


class Efficiency(Benchmark):
    def videos(self):
        return []

    def protocol(self) -> dict:
        c = self.cfg
        return {"frames": int(c["frames"]), "size": list(c["size"]), "precision": "bf16 autocast (CUDA)",
                "source": c["source"], "num_videos": c["num_videos"], "warmup": int(c["warmup"]),
                "time": "CUDA-synchronised wall time of the forward (SM4RT) / forward + HDBSCAN grouping + "
                        "recomposition (Adaptive); upload/download excluded; mean over videos",
                "memory": "torch.cuda.max_memory_allocated per sample, max over videos",
                "flops": "FlopCounterMode on meta (perf/model_flops.py); HDBSCAN not counted"}

    def run(self, ctx: RunContext) -> dict:
        import torch

        from .inference import Inference

        if ctx.ckpt is None:
            raise SystemExit("efficiency: pass ckpt=<checkpoint> (or ckpt=none for random weights: time and memory "
                             "do not depend on the weights, the Adaptive row's HDBSCAN does)")
        c = self.cfg
        frames, (h, w) = int(c["frames"]), (int(c["size"][0]), int(c["size"][1]))
        out_dir = Path(ctx.out)
        ck = checkpoint_info(ctx.ckpt)
        want_cuda = ctx.device in ("auto", "cuda") or str(ctx.device).startswith("cuda")
        cuda = want_cuda and torch.cuda.is_available()
        from common.cli import is_none

        if cuda or not is_none(ctx.ckpt):  # a checkpoint carries its config; ckpt=none on CPU needs no weights
            # long side of `size` (518): Kubric frames of another size are resized to it as the predict half does
            model = Inference.load(ctx.ckpt, ctx.model, ctx.device if cuda else "cpu", ctx.seed, long_side=max(h, w))
            model_cfg = model.model.cfg
        else:
            model_cfg = ctx.model
        flops = count_flops(model_cfg, frames, h, w)
        results = {"benchmark": self.name, "protocol": self.protocol(), "checkpoint": ck,
                   "model": str(getattr(model_cfg, "name", ctx.model)), "software": software_versions(),
                   "device": torch.cuda.get_device_name(model.device) if cuda else f"CPU ({platform.processor() or platform.machine()})",
                   "flops": {r: flops[r] for r in ROWS}, "tflops": {r: flops[r] / 1e12 for r in ROWS},
                   "flops_method": flops["method"], "commit": project_commit(),
                   "date": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
                   "paper": plain(c.get("paper"))}
        g = plain(c["grouping"])
        if cuda:
            inputs = _frames_for(self, model, int(c["num_videos"]), frames, (h, w))
            timing = measure(model, inputs, g, int(c["warmup"]), cuda=True, seed=ctx.seed)
            results.update(timing=timing, videos={"expected": int(c["num_videos"]), "measured": len(inputs)},
                           incomplete=len(inputs) < int(c["num_videos"]), gpu=True)
            code = 1 if results["incomplete"] else 0
        else:
            # the path on a tiny model and a small clip: proves the code runs, is no Table 5 number
            tiny = Inference.load("none", "tiny", "cpu", ctx.seed, long_side=None)  # random frames at its size, not resized
            t = c["cpu_path_test"]
            rng = np.random.default_rng(int(c["seed"]))
            clip = [("random_tiny", rng.integers(0, 256, (int(t["frames"]), int(t["size"][0]), int(t["size"][1]), 3),
                                                 dtype=np.uint8))]
            tg = dict(g, min_samples=int(t["min_samples"]), min_cluster_size=int(t["min_cluster_size"]))
            results.update(timing=None, gpu=False, incomplete=True,
                           reason="no GPU: time per sample and peak GPU memory are not measured (nothing faked)",
                           cpu_path_test={"label": "tiny model, random weights, CPU, not a Table 5 number",
                                          "frames": int(t["frames"]), "size": list(t["size"]),
                                          "tflops": {r: v / 1e12 for r, v in count_flops("tiny", int(t["frames"]),
                                                     int(t["size"][0]), int(t["size"][1])).items() if r in ROWS},
                                          **measure(tiny, clip, tg, 0, cuda=False, seed=ctx.seed)})
            code = EXIT_NO_GPU
        write_text(out_dir / "results.json", to_json(results))
        write_text(out_dir / "results.md", self.table(results))
        print(self.table(results), flush=True)
        if code:
            # core.exit_code knows 0/1 only: leave with this benchmark's own status (2 = no GPU)
            raise SystemExit(code)
        return results

    def table(self, results: dict) -> str:
        paper = results.get("paper") or {}
        lines = [f"# {paper.get('table', 'Table 5 (inference efficiency)')}", "",
                 f"Device: {results['device']}; software: " + ", ".join(f"{k} {v}" for k, v in results["software"].items()),
                 f"Model: {results['model']}; input {results['protocol']['frames']} x "
                 f"{results['protocol']['size'][0]} x {results['protocol']['size'][1]}, bf16; "
                 f"FLOPs: {results['flops_method']}", ""]
        if not results["gpu"]:
            lines += [f"**{results['reason']}**", ""]
        lines += ["| Method | Time (s/sample) | TFLOPs | Memory (GB) |", "|---|---|---|---|"]
        for r in ROWS:
            t = (results.get("timing") or {}).get(r)
            lines.append(f"| {r} (this run) | {t['time_s_per_sample']:.2f} | {results['tflops'][r]:.2f} | "
                         f"{t['peak_memory_gb']:.2f} |" if t else f"| {r} (this run) | no GPU | {results['tflops'][r]:.2f} | no GPU |")
        for name, v in (paper.get("rows") or {}).items():
            lines.append(f"| {name} (paper, {paper.get('device', '')}) | {v['time']:.2f} | {v['tflops']:.2f} | {v['memory_gb']:.2f} |")
        if results.get("cpu_path_test"):
            p = results["cpu_path_test"]
            lines += ["", f"CPU path test ({p['label']}; {p['frames']} x {p['size'][0]} x {p['size'][1]}): " + "; ".join(
                f"{r} {p[r]['time_s_per_sample']:.3f} s, {p['tflops'][r]:.4f} TFLOP, process max RSS {p[r]['peak_memory_gib']:.2f} GiB"
                for r in ROWS)]
        if results.get("incomplete") and results.get("gpu"):
            lines += ["", f"**INCOMPLETE: {results['videos']['measured']} of {results['videos']['expected']} videos measured.**"]
        return "\n".join(lines) + "\n"
