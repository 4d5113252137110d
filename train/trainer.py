"""The training loop: stages of a curriculum, DDP, accumulation, NaN guard, checkpoints, resume.

Steps are counted globally over the curriculum; a stage's length is its epochs times its steps per
epoch (episodes_per_epoch / (world * batch * accumulation)) and never depends on
`trainer.max_steps`, which only says where this invocation stops. So a run stopped at step k
and restarted with a larger max_steps follows the same schedule and data as one run straight
through, and on CPU reproduces its losses exactly.
"""
from __future__ import annotations

import contextlib
import logging
import math
import time
import warnings
from dataclasses import dataclass
from pathlib import Path

import torch
from torch.nn.parallel import DistributedDataParallel as DDP

from model import build_model
from model import checkpoint as model_ckpt

from . import checkpointing, objective, optim, start, targets, visualise
from .data import build_loader
from .distributed import Dist
from .logs import RunLog
from .validate import evaluate, val_batches

log = logging.getLogger(__name__)
TERMS = ("depth", "camera", "scale", "dense_fg", "dense_bg", "sparse", "entropy", "pseudo", "singular")


class NonFiniteError(RuntimeError):
    """Too many consecutive optimiser steps had a non-finite loss or gradient."""


@dataclass
class StagePlan:
    index: int
    name: str
    cfg: dict
    steps_per_epoch: int
    total_steps: int
    first_step: int  # global step at which the stage starts


def uses_scene_heads(stage_cfg: dict) -> bool:
    """Whether a stage runs the depth and camera heads in training: P0 from predicted depth, or a
    geometry term with a non-zero configured weight. Otherwise (stages I, II) they are skipped."""
    return stage_cfg.get("points0", "gt") != "gt" or objective.needs_scene_heads(stage_cfg["loss"])


def plan(stages: list[dict], world: int, batch_size: int, accumulation: int) -> list[StagePlan]:
    out, first = [], 0
    per_step = world * batch_size * accumulation
    for i, st in enumerate(stages):
        spe = st["episodes_per_epoch"] // per_step
        if spe < 1:
            raise ValueError(f"stage {st['name']}: {st['episodes_per_epoch']} episodes per epoch is fewer than "
                             f"the {per_step} clips of one optimiser step (world x batch x accumulation)")
        total = max(1, int(round(st["epochs"] * spe)))
        out.append(StagePlan(i, st["name"], st, spe, total, first))
        first += total
    return out


class Trainer:
    def __init__(self, cfg: dict, dist: Dist):
        self.cfg = cfg
        self.t = cfg["trainer"]
        self.dist = dist
        self.run_dir = Path(cfg["run_dir"])
        self.ckpt_dir = self.run_dir / "checkpoints"
        self.plans = plan(cfg["stages"], dist.world_size, cfg["data"]["batch_size"], self.t["accumulation"])
        self.total_steps = self.plans[-1].first_step + self.plans[-1].total_steps
        self.max_steps = self.total_steps if self.t.get("max_steps") is None else min(int(self.t["max_steps"]), self.total_steps)
        self.counters = {"nan_skips": 0, "data_errors": 0}
        # Data errors (all ranks) in the current epoch so far; None: unknown (an older checkpoint).
        self.epoch_data_errors: int | None = 0
        self.stage: StagePlan | None = None
        self.frozen: list[str] = []
        self.step_hook = None  # tests: called as hook(trainer, model, batches, info) after each step
        self.image_due, self.image_snapshot = False, None  # TensorBoard images of this step (rank 0)

    # ------------------------------------------------------------------ setup per stage

    def build_stage_model(self, st: StagePlan, resume: dict | None):
        torch.manual_seed(int(self.t["seed"]) * 1000 + st.index)
        mcfg = dict(self.cfg["model"])
        mcfg["bf16_autocast"] = bool(self.t.get("bf16", True)) and mcfg.get("bf16_autocast", True)
        mcfg["activation_checkpointing"] = bool(self.t.get("activation_checkpointing", False))
        model = build_model(mcfg)
        if resume is not None:
            model.load_state_dict(resume["model"])
        else:
            self.initialise(model, st)
        frozen = optim.freeze(model, st.cfg.get("freeze", []))
        if not uses_scene_heads(st.cfg):
            # Never run in this stage (train_step): frozen, so DDP and AdamW see no gradient-less weights.
            frozen += [n for n in optim.freeze(model, ["depth_head", "camera_head"]) if n not in frozen]
        return model.to(self.dist.device), frozen

    def initialise(self, model, st: StagePlan) -> None:
        """Stage start: the previous stage's final model, or the configured weights (model only)."""
        init = start.resolve_init(self.cfg, st.cfg.get("init"))
        if init == "previous" and st.index > 0:
            path = self.ckpt_dir / f"stage-{self.plans[st.index - 1].name}.safetensors"
            model_ckpt.load(path, model)
            log.info("stage %s starts from %s", st.name, path)
        elif init.startswith("da3:"):
            report = start.load_da3_reported(init[4:], model, self.run_dir, self.dist.is_main)
            if not self.cfg.get("allow_random_frozen", False):
                # What the file actually filled (a file without, say, the camera head leaves it random).
                keys = [n for n, _ in model.named_parameters()]
                start.check_frozen_random([p.cfg for p in self.plans[st.index:]],
                                          start.random_after_init(init, keys, report.loaded), model,
                                          self.cfg.get("frozen_random_allowed") or ())
        elif init.startswith("official:"):
            model.load_state_dict(model_ckpt.load_official(init[9:], model.cfg).state_dict())
        elif init.endswith(".safetensors"):
            model_ckpt.load(init, model)
        elif init not in ("scratch", "previous"):
            raise ValueError(f"stage {st.name}: unknown init {init!r} (scratch, previous, da3:PATH, "
                             "official:PATH, PATH.safetensors)")

    def build_loader(self, st: StagePlan):
        d = self.cfg["data"]
        mix = st.cfg["datasets"]
        shards = {name: str(Path(d["root"]) / name / d.get("train_split", "train")) for name in mix}
        return build_loader(
            shards=shards, weights=dict(mix), clip_frames=tuple(d["clip_frames"]), stride_max=d["stride_max"],
            crop_sizes=[tuple(x) for x in d["crop_sizes"]], zoom=tuple(d["zoom"]), jitter=dict(d["jitter"]),
            max_tracks=d["max_tracks"], batch_size=d["batch_size"], num_workers=d["num_workers"],
            seed=int(self.t["seed"]) * 1000 + st.index, rank=self.dist.rank, world_size=self.dist.world_size,
            batches_per_epoch=st.steps_per_epoch * self.t["accumulation"], shuffle_buffer=d["shuffle_buffer"],
            clips_per_window=int(d.get("clips_per_window", 1)), worker_mode=d.get("worker_mode", "process"))

    # ------------------------------------------------------------------ run

    def run(self) -> dict:
        resume = checkpointing.load_latest(self.ckpt_dir) if self.t.get("resume", True) else None
        start_stage, resume_stage_state, step = 0, None, 0
        if resume is not None:
            idx = int(resume["stage_index"])
            if idx >= len(self.plans) or self.plans[idx].name != resume["stage"]:
                raise ValueError(f"{resume['path']} belongs to stage {resume['stage']} at position {idx}, which this "
                                 f"run's stages {[p.name for p in self.plans]} do not have; use another run_dir")
            pos = resume["data_position"]
            lanes = max(1, self.cfg["data"]["num_workers"])
            if (pos["lanes"], pos["world_size"]) != (lanes, self.dist.world_size) and self.dist.is_main:
                warnings.warn(f"resuming with {lanes} loader workers x {self.dist.world_size} ranks, the checkpoint "
                              f"had {pos['lanes']} x {pos['world_size']}: training continues, but the data stream "
                              "(and so the losses) will differ from an uninterrupted run", stacklevel=2)
            step = int(resume["step"])
            self.counters = dict(resume["counters"])
            self.epoch_data_errors = pos.get("epoch_data_errors")
            start_stage = resume["stage_index"] + (1 if resume["stage_done"] else 0)
            resume_stage_state = None if resume["stage_done"] else resume
            if self.dist.is_main:
                print(f"resuming from {resume['path']} (step {step}, stage {resume['stage']})", flush=True)
        if resume is None:  # a fresh run: refuse random frozen modules before any data or step
            start.check_start(self.cfg, [p.cfg for p in self.plans])
        self.log = RunLog(self.run_dir, self.dist.is_main, step, self.t.get("tensorboard", True))
        torch.autograd.set_detect_anomaly(bool(self.t.get("detect_anomaly", False)))
        if resume is not None:
            checkpointing.set_rng_state(resume["rng"])
        try:
            for st in self.plans[start_stage:]:
                if step >= self.max_steps:
                    break
                step = self.run_stage(st, resume_stage_state, step)
                resume_stage_state = None
        finally:
            self.log.close()
        return {"step": step, "total_steps": self.total_steps, **self.counters}

    def run_stage(self, st: StagePlan, resume: dict | None, step: int) -> int:
        model, frozen = self.build_stage_model(st, resume)
        self.stage, self.frozen = st, frozen
        trainable = [p for p in model.parameters() if p.requires_grad]
        net = model
        if self.dist.enabled:
            net = DDP(model, device_ids=[self.dist.device.index] if self.dist.device.type == "cuda" else None,
                      find_unused_parameters=bool(self.t.get("find_unused_parameters", False)))
        opt = optim.build_optimizer(model, st.cfg["lr_max"], st.cfg["weight_decay"], tuple(self.t["betas"]))
        if resume is not None:
            opt.load_state_dict(resume["optimizer"])
        loader = self.build_loader(st)
        local = step - st.first_step
        if self.dist.is_main:
            print(f"stage {st.name}: {st.total_steps} steps ({st.steps_per_epoch}/epoch), frozen {frozen}, "
                  f"{sum(p.numel() for p in trainable)} trainable parameters", flush=True)
        accum = self.t["accumulation"]
        consecutive = 0
        while local < st.total_steps and step < self.max_steps:
            epoch = local // st.steps_per_epoch
            start = (local % st.steps_per_epoch) * accum
            if start == 0:
                self.epoch_data_errors = 0
            # Mid-epoch restart: the skipped batches are replayed without decoding if none failed.
            loader.set_position(epoch, start, decode_replay=self.epoch_data_errors != 0)
            batches = iter(loader)
            while local < st.total_steps and step < self.max_steps and (local // st.steps_per_epoch) == epoch:
                t0 = time.time()
                micro = [next(batches) for _ in range(accum)]
                optim.set_train_mode(model, frozen)
                lr = optim.learning_rate(local, st.steps_per_epoch, st.cfg["epochs"], st.cfg["lr_max"],
                                         st.cfg["lr_min"], st.cfg["warmup_epochs"])
                for g in opt.param_groups:
                    g["lr"] = lr
                weights = objective.ramped(st.cfg["loss"], st.cfg.get("loss_ramp"), local / st.steps_per_epoch)
                image_every = int(self.t.get("image_every", 0) or 0)
                self.image_due = self.log.images_enabled and image_every > 0 and (step + 1) % image_every == 0
                info = self.train_step(net, model, opt, trainable, micro, st, weights)
                consecutive = 0 if not info["skipped"] else consecutive + 1
                if consecutive > int(self.t["max_nan_skips"]):
                    raise NonFiniteError(
                        f"stage {st.name}: {consecutive} consecutive steps had a non-finite loss or gradient "
                        f"(last at global step {step + 1}); stopping. Lower the lr, check the data "
                        "(data_errors in metrics.jsonl) or enable trainer.detect_anomaly to find the op.")
                local += 1
                step += 1
                if self.step_hook is not None:
                    self.step_hook(self, model, micro, info)
                self.record(st, step, local, lr, info, time.time() - t0)
                if self.image_snapshot is not None:
                    self.log.images(step, self.image_snapshot)
                    self.image_snapshot = None
                done = local >= st.total_steps
                if done or step >= self.max_steps or step % int(self.t["checkpoint_every"]) == 0:
                    self.checkpoint(model, opt, st, step, local, done)
                if self.should_validate(step, done):
                    self.validate(model, st, step)
                    optim.set_train_mode(model, frozen)
        return step

    def train_step(self, net, model, opt, trainable, micro, st: StagePlan, loss_weights: dict | None = None) -> dict:
        """Forward/backward over the micro-batches, then one optimiser step unless any rank saw a
        non-finite loss or gradient (then the gradients are dropped on every rank alike)."""
        opt.zero_grad(set_to_none=True)
        device = self.dist.device
        sums = torch.zeros(len(TERMS) + 1, device=device, dtype=torch.float64)
        present = torch.zeros(len(TERMS) + 1, device=device, dtype=torch.float64)
        finite, errors = True, 0
        gt_points0 = st.cfg.get("points0", "gt") == "gt"
        weights = st.cfg["loss"] if loss_weights is None else loss_weights
        scene_heads = uses_scene_heads(st.cfg)
        track_counts: list[int] = []  # per track clip of this rank: tracks surviving its visibility filter
        for i, batch in enumerate(micro):
            errors += int(batch["errors"])
            if "track_count" in batch:
                track_counts += [int(n) for n, m in zip(batch["track_count"], batch["motion"]) if int(m) == targets.SPARSE]
            tg = targets.prepare(batch, device, jitter=bool(self.cfg["data"]["jitter"].get("enabled", True)))
            sync = contextlib.nullcontext() if (i == len(micro) - 1 or not self.dist.enabled) else net.no_sync()
            with sync:
                out = net(tg["images"], points0=tg["points0"] if gt_points0 else None, scene_heads=scene_heads)
                loss, terms = objective.compute(out, tg, weights)
                if i == 0 and self.image_due:  # first clip of the step, outputs already computed
                    self.image_snapshot = visualise.snapshot(out, tg)
                finite &= bool(torch.isfinite(loss))
                (loss / len(micro)).backward()
            sums[0] += loss.detach().double()
            present[0] += 1
            for j, name in enumerate(TERMS, start=1):
                if name in terms:
                    sums[j] += terms[name].detach().double()
                    present[j] += 1
        grad_norm = torch.nn.utils.clip_grad_norm_(trainable, float(self.t["grad_clip"]))
        finite &= bool(torch.isfinite(grad_norm))
        ok = self.dist.all_true(finite)
        if ok:
            opt.step()
        else:
            opt.zero_grad(set_to_none=True)
            self.counters["nan_skips"] += 1
        if self.dist.enabled:
            torch.distributed.all_reduce(sums)
            torch.distributed.all_reduce(present)
        errors = int(self.dist.sum(errors))
        self.counters["data_errors"] += errors
        if self.epoch_data_errors is not None:
            self.epoch_data_errors += errors
        means = (sums / present.clamp(min=1)).tolist()
        info = {"skipped": not ok, "loss": means[0], "grad_norm": float(grad_norm), "data_errors_step": errors}
        if track_counts:
            info["track_counts"] = track_counts
        info.update({name: means[j] for j, name in enumerate(TERMS, start=1) if present[j] > 0})
        return info

    # ------------------------------------------------------------------ outputs

    def record(self, st: StagePlan, step: int, local: int, lr: float, info: dict, seconds: float) -> None:
        clips = self.dist.world_size * self.cfg["data"]["batch_size"] * self.t["accumulation"]
        terms = [k for k in TERMS if k in info]
        rec = {"step": step, "stage": st.name, "stage_step": local, "epoch": local / st.steps_per_epoch,
               "lr": lr, "terms": terms, "seconds": seconds, "clips_per_s": clips / max(seconds, 1e-9),
               **self.counters, **info}
        if info["skipped"]:
            rec["loss"] = None if not math.isfinite(info["loss"]) else info["loss"]
        every = int(self.t.get("log_every", 1))
        self.log.step(rec, self.max_steps, console=(step % every == 0 or step == self.max_steps))

    def checkpoint(self, model, opt, st: StagePlan, step: int, local: int, done: bool) -> None:
        if self.dist.is_main:
            if done:
                checkpointing.save_stage_model(model, self.ckpt_dir / f"stage-{st.name}.safetensors", st.name)
            state = {"model": model.state_dict(), "optimizer": opt.state_dict(), "step": step,
                     "stage_index": st.index, "stage": st.name, "stage_step": local, "stage_done": done,
                     "epoch": local // st.steps_per_epoch,
                     "data_position": {"epoch": local // st.steps_per_epoch,
                                       "batch": (local % st.steps_per_epoch) * self.t["accumulation"],
                                       "lanes": max(1, self.cfg["data"]["num_workers"]),
                                       "world_size": self.dist.world_size,
                                       "epoch_data_errors": self.epoch_data_errors},
                     "schedule": {"steps_per_epoch": st.steps_per_epoch, "total_steps": st.total_steps,
                                  "epochs": float(st.cfg["epochs"])},
                     "counters": dict(self.counters)}
            checkpointing.save(self.ckpt_dir, step, state, int(self.t["keep_last"]))
        self.dist.barrier()

    def should_validate(self, step: int, stage_done: bool) -> bool:
        v = self.cfg.get("validation") or {}
        if not v.get("enabled", False):
            return False
        every = int(v.get("every", 0))
        return stage_done or (every > 0 and step % every == 0)

    def validate(self, model, st: StagePlan, step: int) -> None:
        v = self.cfg["validation"]
        if self.dist.is_main:
            shards = [str(Path(self.cfg["data"]["root"]) / name / v.get("split", "validation")) for name in st.cfg["datasets"]]
            shards = [s for s in shards if Path(s).exists()]
            if shards:
                batches = val_batches(shards, int(v["num_clips"]), int(v["frames"]), *v["size"])
                metrics = evaluate(model, batches, self.dist.device)
                self.log.validation({"step": step, "stage": st.name, **metrics})
        self.dist.barrier()
