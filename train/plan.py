"""`python -m train.plan [any train.run override] [gpu=rtx5880] [world=8] [out=plan.json]`
`python -m train.plan mode=infer frames=300 height=294 width=518 [model=giant] [gpu=h100]`
`python -m train.plan benchmark=tapvid3d [gpu=h100]`

Sizes a training run (each stage of the curriculum at its largest clip) or an inference pass on
fake tensors (model/memory_plan.py): the project's own model, loss (train/objective.py) and
AdamW step (train/optim.py), two optimiser steps so the second has AdamW's states (the steady
state), per rank. Prints a table; `out=PATH` writes the JSON (gpu, per_rank_gib, fits,
step_seconds, clips_per_second, hours, suggestion).

Simulated: the model's forward/backward with the stage's frozen modules, activation
checkpointing and bf16 regions, the targets and losses of a dense-motion clip (Kubric, in every
stage of the paper's curriculum, the clip kind with per-pixel targets), gradient clipping and the
optimiser step, wrapped by the trainer's own train.parallel.wrap_model: FSDP (`fully_shard`) runs
on the fake tensors under torch's fake process group of `world` ranks, this process as rank 0, so
the rank's shards, gathered parameters and all-gather/reduce-scatter buffers are measured.
Modelled, not simulated: DDP's gradient buckets (train.parallel.ddp_buckets, from DDP's own
settings as the trainer builds it: DDP cannot be built on fake tensors, see there). Step time =
counted FLOPs / (the GPU's dense bf16 peak x conf/plan.yaml `mfu`); communication is assumed
hidden behind compute.
"""
from __future__ import annotations

import contextlib
import dataclasses
import json
import sys
from pathlib import Path
from typing import Any, Sequence

import numpy as np
import torch

from model import memory_plan as mp
from model.memory_plan import GIB, Measured
from common import cli

from . import config as train_config
from . import objective, optim, parallel, targets

PLAN_KEYS = ("gpu", "world", "mode", "frames", "height", "width", "benchmark", "out", "precision")


# ---------------------------------------------------------------------------------- one stage


def largest_clip(data_cfg: dict) -> tuple[int, int, int]:
    """The largest clip a stage's loader cuts: most frames, largest crop (frames, height, width)."""
    frames = max(int(f) for f in data_cfg["clip_frames"])
    h, w = max((tuple(int(v) for v in s) for s in data_cfg["crop_sizes"]), key=lambda s: s[0] * s[1])
    return frames, h, w


def stage_checkpointing(cfg: dict, stage: dict) -> bool:
    """`trainer.activation_checkpointing` when set (true/false), else the stage's choice."""
    forced = cfg["trainer"]["activation_checkpointing"]
    return bool(stage["activation_checkpointing"] if forced is None else forced)


def dense_clip_targets(frames: int, height: int, width: int, instances: int = 2) -> dict:
    """Real targets (train/targets.py) of one dense-rigid clip of this size: their shapes and dtypes
    are what the simulated step allocates on the GPU."""
    from .clips import collate

    eye = lambda n, *lead: np.broadcast_to(np.eye(n, dtype=np.float32), (*lead, n, n)).copy()  # noqa: E731
    clip = {"images": np.zeros((frames, height, width, 3), np.uint8), "depth": np.ones((frames, height, width), np.float32),
            "intrinsics": eye(3, frames), "cam2world": eye(4, frames), "jitter": np.ones(4, np.float32),
            "motion": targets.DENSE, "scale": 1.0, "instance_map": np.zeros((height, width), np.int64),
            "instance_se3": eye(4, frames, instances)}
    batch = {k: torch.from_numpy(np.asarray(v)) for k, v in collate([clip], frames, height, width, None).items()}
    return targets.prepare(batch, "cpu", jitter=False)


def _on_device(tg: dict, batch: int, mode, device: str = "cpu") -> dict:
    """The targets as the step allocates them (inside the tracker), `batch` clips: fake storage
    under `mode`; the per-clip flags stay real constants (the loss branches on them)."""
    from torch._subclasses.fake_tensor import unset_fake_temporarily

    with unset_fake_temporarily():
        real = {k: v.expand(batch, *v.shape[1:]).contiguous() if v.dim() else v for k, v in tg.items()}
    out = {}
    for k, v in real.items():
        if mode is None:
            out[k] = v.to(device, copy=True)
        elif v.dtype == torch.bool and v.dim() == 1:
            out[k] = mode.fake_tensor_converter.from_real_tensor(mode, v, make_constant=True)
        else:
            out[k] = torch.empty(v.shape, dtype=v.dtype)
    return out


def simulate_stage(cfg: dict, stage: dict, frames: int, height: int, width: int, checkpointing: bool,
                   world: int = 1, fake: bool = True, steps: int = 2, device: str = "cpu") -> Measured:
    """`steps` optimiser steps of `stage` (a resolved stage node) on one rank of `world` at this
    clip size, wrapped as the trainer wraps it (train/parallel.py, `trainer.parallel`); the peak
    by category over all of them (the second has AdamW's states: the steady state) and the FLOPs
    of one step.

    Fake (the plan): FSDP runs for real on fake tensors under torch's fake process group of
    `world` ranks (this process as rank 0: fake_group); DDP cannot be built on fake tensors, so
    its buckets are modelled from DDP's own settings (parallel.ddp_buckets) and the step runs
    unwrapped. Real (fake=False, the tests' and perf/plan_vs_gpu.py's reference): the wrapping
    uses the process group this process is in, of size `world` (none: world=1); `device`: where
    the real run happens."""
    import torch.distributed as dist

    parallel_ = str(cfg["trainer"]["parallel"])
    grouped = dist.is_available() and dist.is_initialized()
    group = dist.get_world_size() if grouped else 1
    if not fake and group != world:
        raise ValueError(f"a real run of world={world} needs a process group of that size (this process: {group})")
    if fake and parallel_ == "fsdp" and world > 1:
        if grouped:
            # The caller has its own process group (the trainer's refusal under torchrun): a fake
            # one of `world` ranks cannot be made beside it, and swapping the caller's out would
            # be unsafe for its other threads; a fresh interpreter has none.
            return _in_fresh_process(cfg, stage, frames, height, width, checkpointing, world, steps)
        with fake_group(world):
            return _simulate(cfg, stage, frames, height, width, checkpointing, True, steps, device)
    return _simulate(cfg, stage, frames, height, width, checkpointing, fake, steps, device,
                     modelled_ddp=fake and parallel_ == "ddp" and world > 1)


@contextlib.contextmanager
def fake_group(world: int):
    """This process as rank 0 of `world` under torch's fake process group (the "fake" backend of
    torch.testing._internal.distributed.fake_pg, built into c10d: collectives return at once, which
    on fake tensors is all they need to do), torn down after."""
    import torch.distributed as dist

    dist.init_process_group("fake", rank=0, world_size=world)
    try:
        yield
    finally:
        dist.destroy_process_group()


def _in_fresh_process(cfg: dict, stage: dict, frames: int, height: int, width: int, checkpointing: bool,
                      world: int, steps: int) -> Measured:
    """simulate_stage (fake) in a spawned interpreter, which has no process group."""
    import multiprocessing

    with multiprocessing.get_context("spawn").Pool(1) as pool:
        return pool.apply(simulate_stage, (cfg, stage, frames, height, width, checkpointing, world),
                          {"fake": True, "steps": steps})


def _simulate(cfg: dict, stage: dict, frames: int, height: int, width: int, checkpointing: bool, fake: bool,
              steps: int, device: str, modelled_ddp: bool = False) -> Measured:
    """The step as Trainer.run_stage / train_step run it, under the tracker from the model's
    build on (wrapping and optimizer included: what FSDP and DDP allocate is counted)."""
    from .trainer import freeze_for_stage, uses_scene_heads

    st = train_config.StageConfig.from_node(stage)
    tcfg = cfg["trainer"]
    batch, accumulation = int(cfg["data"]["batch_size"]), int(tcfg["accumulation"])
    mcfg = dict(cfg["model"])
    mcfg["activation_checkpointing"] = checkpointing
    precision = "bf16" if (bool(tcfg["bf16"]) and mcfg["bf16_autocast"]) else "fp32"
    tg_real = dense_clip_targets(frames, height, width)
    weights = st.loss
    scene_heads = uses_scene_heads(st)
    find_unused = bool(tcfg["find_unused_parameters"])
    with mp.simulation(fake) as mode:
        model = mp.build(mcfg, mode, device)
        mp.emulate_gpu_autocast(model, precision)
        frozen = freeze_for_stage(model, st)
        buckets = sum(parallel.ddp_buckets(model, find_unused)) if modelled_ddp else 0

        def run(tracker):
            net = model if modelled_ddp else parallel.wrap_model(model, str(tcfg["parallel"]), torch.device(device),
                                                                 find_unused)
            trainable = [p for p in model.parameters() if p.requires_grad]  # after wrapping: FSDP replaces them
            opt = optim.build_optimizer(model, st.lr_max, st.weight_decay, tuple(tcfg["betas"]))
            tracker.watch(opt)
            tracker.hold()  # after wrapping: FSDP's shards
            for _ in range(steps):
                optim.set_train_mode(model, frozen)
                opt.zero_grad(set_to_none=True)
                for i in range(accumulation):
                    tg = _on_device(tg_real, batch, mode, device)
                    images = torch.zeros(batch, frames, 3, height, width, device=device)
                    with parallel.grad_sync(net, last=i == accumulation - 1):
                        out = net(images, points0=tg["points0"] if st.points0 == "gt" else None, scene_heads=scene_heads)
                        loss, _ = objective.compute(out, tg, weights)
                        (loss / accumulation).backward()
                    # no `del`: as in Trainer.train_step, the outputs, loss and targets of the last
                    # micro-batch stay alive through the gradient clipping and the optimiser step
                parallel.clip_grad_norm(trainable, float(tcfg["grad_clip"]))
                opt.step()

        m = mp.measure(run, model, mode, comm_bytes=buckets)
    m.flops //= steps
    return m


# ---------------------------------------------------------------------------------- per rank


@dataclasses.dataclass
class RankPlan:
    params: int
    grads: int
    optimizer: int
    activations: int
    buffers: int
    peak: int
    flops: int

    @classmethod
    def of(cls, m: Measured) -> "RankPlan":
        """The simulated rank's peak: activations with the backward's temporaries, buffers the
        module buffers and the communication buffers."""
        return cls(m.params, m.grads, m.optimizer, m.activations + m.temp, m.buffers + m.comm, m.peak, m.flops)

    def gib(self) -> dict:
        return {k: round(getattr(self, k) / GIB, 4) for k in ("params", "grads", "optimizer", "activations", "buffers", "peak")}


# ---------------------------------------------------------------------------------- the run


def plan_stage(cfg: dict, stage: dict, world: int, checkpointing: bool | None = None,
               clip: tuple[int, int, int] | None = None) -> dict:
    """One stage's per-rank plan at its largest clip (cached per configuration)."""
    ac = stage_checkpointing(cfg, stage) if checkpointing is None else checkpointing
    frames, h, w = clip or largest_clip(cfg["data"])
    parallel = str(cfg["trainer"]["parallel"])
    sim_key = {"kind": "train", "model": cfg["model"], "stage": stage, "clip": [frames, h, w], "ac": ac,
               "trainer": {k: cfg["trainer"][k] for k in ("accumulation", "bf16", "betas", "grad_clip", "parallel",
                                                          "find_unused_parameters")},
               "batch": cfg["data"]["batch_size"], "world": world}
    m = Measured(**mp.cached(sim_key, lambda: dataclasses.asdict(simulate_stage(cfg, stage, frames, h, w, ac, world))))
    rank = RankPlan.of(m)
    return {"stage": stage["name"], "clip": [frames, h, w], "activation_checkpointing": ac, "parallel": parallel,
            "rank": rank}


def timing(cfg: dict, stage: dict, rank: RankPlan, gpu: dict, world: int, mfu: float) -> dict:
    """Step time from the counted FLOPs, clips/s and the stage's hours on `world` GPUs."""
    from .trainer import plan as schedule

    batch, acc = int(cfg["data"]["batch_size"]), int(cfg["trainer"]["accumulation"])
    if not gpu.get("bf16_tflops"):
        return {"step_seconds": None, "clips_per_second": None, "hours": None, "steps": None}
    step = rank.flops * acc / (float(gpu["bf16_tflops"]) * 1e12 * mfu)
    try:
        steps = schedule([stage], world, batch, acc)[0].total_steps
    except ValueError as exc:
        raise cli.UsageError(f"{exc}; pass a smaller world=N") from None
    return {"step_seconds": step, "clips_per_second": world * batch * acc / step, "hours": steps * step / 3600,
            "steps": steps}


def suggestion(cfg: dict, stage: dict, entry: dict, gpu: dict, world: int, headroom: dict) -> str | None:
    """The cheapest change that fits, in this order: activation checkpointing, FSDP, both, a larger GPU."""
    if mp.fits(entry["rank"].peak, gpu, headroom):
        return None
    tries = []
    if not entry["activation_checkpointing"]:
        tries.append(("trainer.activation_checkpointing=true", True, entry["parallel"]))
    if world > 1 and entry["parallel"] != "fsdp":
        tries.append(("trainer.parallel=fsdp", entry["activation_checkpointing"], "fsdp"))
        if not entry["activation_checkpointing"]:
            tries.append(("trainer.activation_checkpointing=true trainer.parallel=fsdp", True, "fsdp"))
    for text, ac, parallel in tries:
        alt = plan_stage({**cfg, "trainer": {**cfg["trainer"], "parallel": parallel}}, stage, world, ac, entry["clip"])
        if mp.fits(alt["rank"].peak, gpu, headroom):
            return f"{text} (planned peak {mp.size_text(alt['rank'].peak)})"
    table = mp.gpu_table()
    bigger = [n for n in sorted(table, key=lambda n: table[n]["memory_gib"]) if mp.fits(entry["rank"].peak, table[n], headroom)]
    if bigger:
        return f"gpu={bigger[0]} ({table[bigger[0]]['memory_gib']} GiB)"
    return "a smaller clip (data.clip_frames / data.crop_sizes)"


def plan_training(cfg: dict, gpu: dict, world: int) -> dict:
    """Every stage of the resolved config `cfg` on `world` GPUs of kind `gpu`: the plan's JSON."""
    settings = mp.plan_settings()
    headroom, mfu = settings["headroom"], float(settings["mfu"])
    stages, hours = [], {}
    for stage in cfg["stages"]:
        entry = plan_stage(cfg, stage, world)
        t = timing(cfg, stage, entry["rank"], gpu, world, mfu)
        stages.append({"stage": entry["stage"], "clip": entry["clip"], "activation_checkpointing": entry["activation_checkpointing"],
                       "parallel": entry["parallel"], "per_rank_gib": entry["rank"].gib(),
                       "fits": mp.fits(entry["rank"].peak, gpu, headroom), "flops_per_step": entry["rank"].flops * int(cfg["trainer"]["accumulation"]),
                       **t, "suggestion": suggestion(cfg, stage, entry, gpu, world, headroom)})
        hours[entry["stage"]] = t["hours"]
    worst = max(stages, key=lambda s: s["per_rank_gib"]["peak"])
    total = None if any(h is None for h in hours.values()) else sum(hours.values())
    return {"gpu": {k: gpu[k] for k in ("name", "label", "memory_gib", "bf16_tflops", "source")}, "world": world,
            "mfu": mfu, "headroom": headroom, "usable_gib": round(mp.usable_bytes(int(float(gpu["memory_gib"]) * GIB), headroom) / GIB, 2),
            "per_rank_gib": worst["per_rank_gib"], "fits": all(s["fits"] for s in stages),
            "step_seconds": {s["stage"]: s["step_seconds"] for s in stages},
            "clips_per_second": {s["stage"]: s["clips_per_second"] for s in stages},
            "hours": {**hours, "total": total}, "suggestion": next((f"stage {s['stage']}: {s['suggestion']}" for s in stages if s["suggestion"]), None),
            "stages": stages}


def plan_infer(model_cfg: dict, frames: int, height: int, width: int, precision: str, gpu: dict) -> dict:
    p = mp.plan_inference(model_cfg, frames, height, width, precision)
    headroom = mp.plan_settings()["headroom"]
    ok = mp.fits(p.peak_bytes, gpu, headroom)
    seconds = None if not gpu.get("bf16_tflops") else p.flops / (float(gpu["bf16_tflops"]) * 1e12 * float(mp.plan_settings()["mfu"]))
    return {"gpu": {k: gpu[k] for k in ("name", "label", "memory_gib", "bf16_tflops", "source")}, "mode": "infer",
            "clip": [frames, height, width], "precision": precision,
            "per_rank_gib": {"params": round(p.params_bytes / GIB, 4), "grads": 0.0, "optimizer": 0.0,
                             "activations": round(p.activations_bytes / GIB, 4), "buffers": round(p.buffers_bytes / GIB, 4),
                             "peak": round(p.peak_bytes / GIB, 4)},
            "fits": ok, "flops": p.flops, "step_seconds": seconds, "clips_per_second": None if not seconds else 1 / seconds,
            "hours": None, "headroom": headroom,
            "suggestion": None if ok else mp.larger_gpu_or_fewer_frames(p.peak_bytes, frames, headroom)}


# ---------------------------------------------------------------------------------- checks


def check_training(cfg: dict, device) -> None:
    """The trainer's refusal: every stage of `cfg` at its largest clip must fit the visible GPU (or
    `plan.gpu`/`plan.memory_gib`), else DoesNotFit naming the planned peak and the setting that
    fits. Skipped with `plan.check=false`, and on a CPU run when no GPU is named."""
    pc = cfg["plan"]
    gpu = mp.check_gpu(pc, device)
    if gpu is None:
        return
    import torch.distributed as dist

    world = dist.get_world_size() if dist.is_available() and dist.is_initialized() else 1
    headroom = mp.plan_settings()["headroom"]
    for stage in cfg["stages"]:
        entry = plan_stage(cfg, stage, world)
        if not mp.fits(entry["rank"].peak, gpu, headroom):
            f, h, w = entry["clip"]
            mp.check_fits(entry["rank"].peak, int(float(gpu["memory_gib"]) * GIB),
                          f"stage {stage['name']} at its largest clip {f}x{h}x{w}",
                          suggestion(cfg, stage, entry, gpu, world, headroom), headroom)


# ---------------------------------------------------------------------------------- CLI


def table(result: dict) -> str:
    g = result["gpu"]
    lines = [f"gpu: {g['label']} ({g['memory_gib']} GiB, {g['bf16_tflops']} dense bf16 TFLOPS)"]
    cols = ("params", "grads", "optimizer", "activations", "buffers", "peak")
    head = f"{'stage':<8}{'clip':<14}{'ckpt':<6}" + "".join(f"{c:>12}" for c in cols) + f"{'fits':>6}{'step s':>9}{'clips/s':>11}{'hours':>9}"
    lines.append(head)
    rows = result.get("stages") or [{"stage": "infer", "clip": result["clip"], "activation_checkpointing": False,
                                     "per_rank_gib": result["per_rank_gib"], "fits": result["fits"],
                                     "step_seconds": result["step_seconds"], "clips_per_second": result["clips_per_second"],
                                     "hours": None}]
    fmt = lambda v, p: "-" if v is None else f"{v:.{p}f}"  # noqa: E731
    for s in rows:
        lines.append(f"{s['stage']:<8}{'x'.join(map(str, s['clip'])):<14}{'on' if s['activation_checkpointing'] else 'off':<6}"
                     + "".join(f"{s['per_rank_gib'][c]:>12.2f}" for c in cols)
                     + f"{'yes' if s['fits'] else 'NO':>6}{fmt(s['step_seconds'], 2):>9}{fmt(s['clips_per_second'], 2):>11}"
                     + f"{fmt(s['hours'], 1):>9}")
    if result.get("hours", {}) and result["hours"].get("total") is not None:
        lines.append(f"curriculum: {result['hours']['total']:.1f} h on {result['world']} GPUs "
                     f"(step time at MFU {result['mfu']}, largest clip: an upper bound)")
    lines.append(f"per-rank GiB; fits = peak <= memory - {result['headroom']['context_gib']} GiB "
                 f"context, less {result['headroom']['fragmentation']:.0%} fragmentation")
    if result["suggestion"]:
        lines.append(f"suggestion: {result['suggestion']}")
    return "\n".join(lines)


def split_args(argv: Sequence[str]) -> tuple[dict, list[str]]:
    """The plan's own key=value arguments (PLAN_KEYS) and the trainer's overrides."""
    own, rest = {}, []
    for a in argv:
        key, eq, value = a.partition("=")
        (own.__setitem__(key, value) if eq and key in PLAN_KEYS else rest.append(a))
    return own, rest


def compose_train(overrides: list[str]) -> dict:
    """conf/train.yaml with the trainer's overrides, resolved as train.run resolves it."""
    from hydra import compose, initialize_config_dir
    from hydra.core.global_hydra import GlobalHydra

    cli.check_overrides("train", overrides)
    GlobalHydra.instance().clear()
    try:
        with initialize_config_dir(config_dir=str(cli.CONF_DIR), version_base="1.3"):
            return train_config.resolve(compose("train", overrides=list(overrides)))
    finally:
        GlobalHydra.instance().clear()


@cli.reporting
def run(argv: Sequence[str]) -> dict:
    own, overrides = split_args(argv)
    gpu = mp.gpu_for(own.get("gpu"))
    # the command's own arguments; what is not given comes from conf/plan.yaml (world, mode)
    own = {**{k: mp.plan_settings()[k] for k in ("world", "mode")}, **own}
    world = int(own["world"])
    if own["mode"] not in ("train", "infer") and "benchmark" not in own:
        raise cli.UsageError(f"mode={own['mode']}; choose mode=train or mode=infer")
    if own["mode"] == "infer" or "benchmark" in own:
        cfg = compose_train(overrides)
        if "benchmark" in own:
            table_ = mp.plan_settings()["benchmarks"]
            if own["benchmark"] not in table_:
                raise cli.UsageError(f"benchmark={own['benchmark']}: no planned video; choose from {', '.join(sorted(table_))} "
                                     "(conf/plan.yaml) or pass mode=infer frames=N height=H width=W")
            frames, (height, width) = int(table_[own["benchmark"]]["frames"]), table_[own["benchmark"]]["size"]
        else:
            missing = [k for k in ("frames", "height", "width") if k not in own]
            if missing:
                raise cli.UsageError(f"mode=infer needs {' '.join(k + '=N' for k in missing)}")
            frames, height, width = (int(own[k]) for k in ("frames", "height", "width"))
        precision = own.get("precision", "bf16" if cfg["model"]["bf16_autocast"] else "fp32")
        result = plan_infer(cfg["model"], frames, int(height), int(width), precision, gpu)
    else:
        result = plan_training(compose_train(overrides), gpu, world)
    print(table(result), flush=True)
    if own.get("out"):
        Path(own["out"]).parent.mkdir(parents=True, exist_ok=True)
        Path(own["out"]).write_text(json.dumps(_jsonable(result), indent=2))
    return result


def _jsonable(x: Any):
    if isinstance(x, dict):
        return {k: _jsonable(v) for k, v in x.items() if k != "rank"}
    if isinstance(x, list):
        return [_jsonable(v) for v in x]
    return x


def main(argv: Sequence[str] | None = None) -> dict:
    argv = list(sys.argv[1:] if argv is None else argv)
    if any(a in ("-h", "--help") for a in argv):
        print(__doc__)
        raise SystemExit(0)
    return run(argv)


if __name__ == "__main__":
    main()
