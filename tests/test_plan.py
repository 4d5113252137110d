"""The memory plan (model/memory_plan.py, train/plan.py): fake tensors give the peak a real run of
the same code gives (within 5 %), and the commands refuse a run that does not fit before it starts."""
from __future__ import annotations

import dataclasses
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

from model import memory_plan as mp
from train import plan

from .train_support import sample_shards

ROOT = Path(__file__).resolve().parent.parent
TOLERANCE = 0.05  # the bar: simulated peak within 5 % of the real run's


@pytest.fixture(autouse=True, scope="module")
def plan_cache(tmp_path_factory):
    """One plan cache for the module: a configuration two tests plan is simulated once."""
    with pytest.MonkeyPatch.context() as mpatch:
        mpatch.setenv("SM4RT_PLAN_CACHE", str(tmp_path_factory.mktemp("plan-cache")))
        yield


def model_node(name: str) -> dict:
    return yaml.safe_load((ROOT / "conf" / "model" / f"{name}.yaml").read_text())


def giant_cut() -> dict:
    """The giant's widths and heads with a trunk of 6 blocks (alternation, RoPE and QK-norm from
    block 2, the last four blocks as output layers, as the tiny model has them) and no
    released-only weights."""
    cfg = model_node("giant")
    cfg["keep_unused_released_weights"] = False
    cfg["trunk"].update(depth=6, alt_start=2, qknorm_start=2, rope_start=2, out_layers=[2, 3, 4, 5])
    return cfg


def train_cfg(stage: str, model: dict) -> dict:
    cfg = plan.compose_train(["curriculum=smoke", f"stage={stage}", "model=tiny", "trainer.threads=null"])
    return {**cfg, "model": model}


def close(fake: int, real: int) -> bool:
    return abs(fake - real) <= TOLERANCE * real


TINY_CLIP = (2, 28, 42)


@pytest.fixture(scope="module")
def tiny_iii(plan_cache) -> dict:
    """The tiny model's stage III (everything trains, bf16 regions) at 2 x 28 x 42, planned
    (fake tensors, through the plan cache) with and without activation checkpointing, and run for
    real with it."""
    cfg = train_cfg("III", model_node("tiny"))
    st = cfg["stages"][0]
    return {"on": plan.plan_stage(cfg, st, 1, True, TINY_CLIP)["rank"],
            "off": plan.plan_stage(cfg, st, 1, False, TINY_CLIP)["rank"],
            "real": plan.RankPlan.of(plan.simulate_stage(cfg, st, *TINY_CLIP, checkpointing=True, fake=False))}


@pytest.mark.slow
def test_fake_training_step_peak_equals_real_tiny(tiny_iii):
    fake, real = tiny_iii["on"], tiny_iii["real"]
    assert real.peak > 0 and real.optimizer > 0  # two steps: AdamW's states exist in the second
    assert close(fake.peak, real.peak), (fake, real)
    assert fake.flops == real.flops


@pytest.mark.slow
def test_fake_inference_peak_equals_real_giant_cut():
    cfg = giant_cut()
    fake = mp.inference_pass(cfg, 2, 56, 84, "bf16", fake=True)
    real = mp.inference_pass(cfg, 2, 56, 84, "bf16", fake=False)
    assert real.params > 2 ** 28  # giant widths: hundreds of MB of weights
    assert close(fake.peak, real.peak), (fake, real)


@pytest.mark.slow
def test_fake_training_step_peak_equals_real_giant_cut():
    cfg = train_cfg("I", giant_cut())  # stage I: frozen trunk, the giant motion modules train
    # fp32: CPU matmuls in bf16 at the giant's widths cost a minute here; the bf16 regions are
    # the tiny model's and the giant-cut inference test's
    cfg["trainer"] = {**cfg["trainer"], "bf16": False}
    st = cfg["stages"][0]
    fake = plan.simulate_stage(cfg, st, *TINY_CLIP, checkpointing=False, fake=True)
    real = plan.simulate_stage(cfg, st, *TINY_CLIP, checkpointing=False, fake=False)
    assert real.params > 2 ** 30 and real.optimizer > 2 ** 30  # giant widths: GBs of weights and AdamW state
    assert close(fake.peak, real.peak), (fake, real)


def test_activation_checkpointing_lowers_the_planned_activations(tiny_iii):
    on, off = tiny_iii["on"], tiny_iii["off"]
    assert on.activations < off.activations and on.peak < off.peak
    assert on.flops > off.flops  # the recomputed forward is counted


def test_stage_choice_and_trainer_override():
    cfg = plan.compose_train(["stage=III"])
    assert cfg["trainer"]["activation_checkpointing"] is None
    assert plan.stage_checkpointing(cfg, cfg["stages"][0]) is True
    forced = plan.compose_train(["stage=III", "trainer.activation_checkpointing=false"])
    assert plan.stage_checkpointing(forced, forced["stages"][0]) is False


def parallel_cfg(kind: str) -> dict:
    """The tiny model's stage I (trunk frozen and gathered, motion modules trained and reduced)
    under `kind`, as the CLI test below composes it too (one cached plan for both)."""
    return plan.compose_train(["curriculum=smoke", "stage=I", "model=tiny", "trainer.threads=null",
                               f"trainer.parallel={kind}"])


def _ranks_worker(rank, world, port, out):
    """One of two gloo CPU ranks: the step as the trainer runs it under DDP and under FSDP, on
    real tensors measured with the plan's tracker; DDP's own buckets; on rank 1, the plan made
    inside this process group (as the trainer's refusal under torchrun makes it)."""
    import torch
    import torch.distributed as dist

    from model import build_model
    from train import distributed, parallel
    from train.config import StageConfig
    from train.trainer import freeze_for_stage

    os.environ.update(RANK=str(rank), WORLD_SIZE=str(world), LOCAL_RANK=str(rank), MASTER_ADDR="127.0.0.1",
                      MASTER_PORT=str(port))
    torch.set_num_threads(1)
    distributed.setup("cpu")
    result = {}
    for kind in ("ddp", "fsdp"):
        cfg = parallel_cfg(kind)
        real = plan.simulate_stage(cfg, cfg["stages"][0], *TINY_CLIP, checkpointing=False, world=world, fake=False)
        result[kind] = dataclasses.asdict(real)
    cfg = parallel_cfg("ddp")
    model = build_model(cfg["model"])
    freeze_for_stage(model, StageConfig.from_node(cfg["stages"][0]))
    ddp = parallel.wrap_model(model, "ddp", torch.device("cpu"))
    result["ddp_buckets"] = [int(b) for b in ddp._get_ddp_logging_data()["bucket_sizes"].split(", ")]
    result["modelled_buckets"] = parallel.ddp_buckets(model)
    if rank == 1:
        cfg = parallel_cfg("fsdp")
        result["planned_fsdp"] = dataclasses.asdict(plan.simulate_stage(cfg, cfg["stages"][0], *TINY_CLIP,
                                                                        checkpointing=False, world=world))
        result["group_after"] = [dist.get_backend(), dist.get_world_size()]
    (out / f"rank{rank}.json").write_text(json.dumps(result))
    distributed.teardown()


@pytest.mark.slow
def test_planned_ddp_and_fsdp_ranks_equal_real_two_rank_runs(tmp_path):
    """The plan's rank of world=2 (FSDP: the trainer's fully_shard on fake tensors under a fake
    process group; DDP: the step unwrapped plus its modelled buckets) against two real gloo ranks
    of the same step, measured with the same tracker: peak and communication buffers within 5 %."""
    import socket

    import torch.distributed as dist
    import torch.multiprocessing as tmp

    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        port = sock.getsockname()[1]
    ranks = tmp.start_processes(_ranks_worker, args=(2, port, tmp_path), nprocs=2, join=False, start_method="spawn")
    planned = {}
    for kind in ("ddp", "fsdp"):  # meanwhile, here: no process group
        cfg = parallel_cfg(kind)
        planned[kind] = plan.plan_stage(cfg, cfg["stages"][0], 2, False, TINY_CLIP)["rank"]
    assert not dist.is_initialized()  # the fake process group is gone
    while not ranks.join():
        pass
    results = [json.loads((tmp_path / f"rank{r}.json").read_text()) for r in range(2)]
    for kind, rank in planned.items():
        for r in results:
            real = plan.RankPlan.of(mp.Measured(**r[kind]))
            assert close(rank.peak, real.peak), (kind, rank, real)
            assert rank.flops == real.flops
    for r in results:  # FSDP's gathered parameters and reduce-scatter buffers at the peak
        real = plan.RankPlan.of(mp.Measured(**r["fsdp"]))
        assert real.buffers > 0 and close(planned["fsdp"].buffers, real.buffers), (planned["fsdp"], real)
    # (A real DDP's buckets are in its peak, but filed as activations there: the tracker knows a
    # bucket by its all-reduce, and the buckets DDP rebuilds in the last step's forward are
    # all-reduced only after that step's peak. Their size is held to the reducer's below.)
    fsdp, ddp = planned["fsdp"], planned["ddp"]
    assert fsdp.params < 0.6 * ddp.params and fsdp.optimizer < 0.6 * ddp.optimizer  # sharded over 2 ranks
    # DDP's reducer, built for real: the buckets parallel.ddp_buckets predicts, one for one
    assert results[0]["ddp_buckets"] == results[0]["modelled_buckets"] and ddp.buffers == sum(results[0]["ddp_buckets"])
    # planned inside a gloo group of its own: in a fresh process, the same rank, the group untouched
    assert plan.RankPlan.of(mp.Measured(**results[1]["planned_fsdp"])) == fsdp
    assert results[1]["group_after"] == ["gloo", 2]


def test_check_fits_message_names_peak_memory_and_fix():
    with pytest.raises(mp.DoesNotFit) as exc:
        mp.check_fits(50 * mp.GIB, 48 * mp.GIB, "stage III", "trainer.activation_checkpointing=true",
                      {"context_gib": 1.5, "fragmentation": 0.1})
    text = str(exc.value)
    assert "50.0 GiB" in text and "48.0 GiB" in text and "activation_checkpointing=true" in text
    assert "\n" not in text
    mp.check_fits(40 * mp.GIB, 48 * mp.GIB, "stage III", None, {"context_gib": 1.5, "fragmentation": 0.1})


def test_check_training_refuses_and_passes(tiny_iii):
    cfg = train_cfg("III", model_node("tiny"))  # stage III with checkpointing at 2 x 28 x 42: tiny_iii's plan, cached
    cfg["data"] = {**cfg["data"], "clip_frames": [2, 2], "crop_sizes": [[28, 42]]}
    small = {**cfg, "plan": {"check": True, "gpu": "rtx5880", "memory_gib": 1.5}}  # all of it the headroom's context
    with pytest.raises(mp.DoesNotFit, match="stage III at its largest clip 2x28x42"):
        plan.check_training(small, "cpu")
    plan.check_training({**cfg, "plan": {"check": True, "gpu": "rtx5880", "memory_gib": None}}, "cpu")
    plan.check_training({**small, "plan": {**small["plan"], "check": False}}, "cpu")  # plan.check=false skips
    plan.check_training({**cfg, "plan": {"check": True, "gpu": None, "memory_gib": None}}, "cpu")  # CPU, no GPU named


def test_inference_plan_is_cached(tmp_path, monkeypatch):
    monkeypatch.setenv("SM4RT_PLAN_CACHE", str(tmp_path / "own-cache"))  # counted from empty
    cfg = model_node("tiny")
    first = mp.plan_inference(cfg, 2, 28, 42, "bf16")
    files = list(mp.cache_dir().glob("*.json"))
    assert len(files) == 1
    again = mp.plan_inference(cfg, 2, 28, 42, "bf16")
    assert again == first and list(mp.cache_dir().glob("*.json")) == files
    longer = mp.plan_inference(cfg, 8, 28, 42, "bf16")
    assert longer.peak_bytes > first.peak_bytes and len(list(mp.cache_dir().glob("*.json"))) == 2


def test_plan_cli_json(tmp_path, capsys):
    import torch.distributed as dist

    out = tmp_path / "plan.json"
    # FSDP on 2 ranks: fully_shard under a fake process group of 2, in this process, and gone after
    plan.main(["curriculum=smoke", "stage=I", "model=tiny", "trainer.parallel=fsdp", "world=2", "gpu=h100",
               "data.clip_frames=[2,2]", "data.crop_sizes=[[28,42]]", f"out={out}"])
    assert not dist.is_initialized()
    printed = capsys.readouterr().out
    assert "NVIDIA H100" in printed and "stage" in printed
    result = json.loads(out.read_text())
    assert set(result["per_rank_gib"]) == {"params", "grads", "optimizer", "activations", "buffers", "peak"}
    assert result["gpu"]["name"] == "h100" and result["fits"] is True and result["suggestion"] is None
    assert result["step_seconds"]["I"] > 0 and result["clips_per_second"]["I"] > 0 and result["hours"]["I"] > 0
    assert result["per_rank_gib"]["buffers"] > 0  # FSDP's gathered parameters and reduce-scatter buffers
    stage = result["stages"][0]
    assert stage["per_rank_gib"]["peak"] == result["per_rank_gib"]["peak"] and stage["activation_checkpointing"] is False


def test_plan_cli_refuses_unknown_gpu(capsys):
    with pytest.raises(SystemExit) as exc:
        plan.main(["model=tiny", "gpu=rtx9999"])
    assert exc.value.code == 2
    assert "unknown gpu 'rtx9999'" in capsys.readouterr().err


def test_gpu_table_has_the_cards_with_sources():
    table = mp.gpu_table()
    assert {"rtx5880", "a100_40", "a100_80", "h100", "h200"} <= set(table)
    assert table["rtx5880"]["memory_gib"] == 48 and table["h200"]["memory_gib"] == 141
    assert all(row["source"] and row["bf16_tflops"] > 0 for row in table.values())


def _frames_dir(path: Path) -> Path:
    from common.image_files import write_image

    path.mkdir()
    for i in range(2):
        write_image(path / f"{i:03d}.png", np.full((28, 42, 3), 40 * i, np.uint8))
    return path


def test_predict_refuses_in_one_line_and_runs_when_it_fits(tmp_path):
    frames = _frames_dir(tmp_path / "frames")
    base = [sys.executable, "-m", "model.predict", f"input={frames}", "ckpt=none", "model=tiny", "device=cpu",
            "long_side=42", "outputs.video=false", "outputs.ply=false", "outputs.mcap=false", "plan.gpu=rtx5880"]
    env = {**os.environ, "PYTHONPATH": str(ROOT), "SM4RT_PLAN_CACHE": str(tmp_path / "cache")}
    refused = subprocess.run(base + [f"out={tmp_path / 'a'}", "plan.memory_gib=1.5"], capture_output=True, text=True,
                             env=env, cwd=ROOT, timeout=300)
    assert refused.returncode == 2, refused.stderr
    errors = [line for line in refused.stderr.splitlines() if line.startswith("error:")]
    assert len(errors) == 1 and "does not fit" in errors[0] and "plan.check=false" in errors[0]
    assert not (tmp_path / "a" / "predictions.npz").exists()
    ok = subprocess.run(base + [f"out={tmp_path / 'b'}"], capture_output=True, text=True, env=env, cwd=ROOT, timeout=300)
    assert ok.returncode == 0, ok.stderr
    assert (tmp_path / "b" / "predictions.npz").exists()


def test_counted_flops_equal_torch_flop_counter():
    import torch
    from torch.utils.flop_counter import FlopCounterMode

    cfg = model_node("tiny")
    model = mp.build(cfg)
    model.eval()
    with FlopCounterMode(display=False) as counter, torch.inference_mode():
        model(torch.zeros(1, 2, 3, 28, 42))
    assert mp.inference_pass(cfg, 2, 28, 42, "fp32").flops == counter.get_total_flops() > 0


@pytest.mark.slow
def test_trainer_refuses_before_the_first_step(tmp_path, tmp_path_factory, tiny_iii):
    shards = sample_shards(tmp_path_factory)
    run_dir = tmp_path / "run"
    # real shards (the data root is checked first, issue 27), then the plan refuses before any step;
    # stage III at 2 x 28 x 42 is tiny_iii's configuration: the module's plan cache has it
    cmd = [sys.executable, "-m", "train.run", "curriculum=smoke", "stage=III", f"data.root={shards}", "data.sample=null",
           "data.clip_frames=[2,2]", "data.crop_sizes=[[28,42]]", f"run_dir={run_dir}",
           "plan.gpu=rtx5880", "plan.memory_gib=1.5", "validation.enabled=false", "trainer.tensorboard=false"]
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    refused = subprocess.run(cmd, capture_output=True, text=True, env=env, cwd=ROOT, timeout=300)
    assert refused.returncode == 2, refused.stderr
    lines = refused.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), refused.stderr  # one line, no traceback
    assert "stage III at its largest clip 2x28x42: planned peak" in lines[0]
    assert "does not fit this GPU's 1.5 GiB" in lines[0]
    assert not (run_dir / "checkpoints").exists() or not any((run_dir / "checkpoints").iterdir())


def test_evaluate_refuses_a_benchmark_video_that_does_not_fit(tmp_path, capsys):
    from evaluation import evaluate

    args = ["benchmark=kubric_rigid", f"benchmark.root={tmp_path}", "ckpt=none", "model=tiny", "device=cpu",
            f"out={tmp_path / 'out'}", "plan.gpu=rtx5880"]
    with pytest.raises(SystemExit) as exc:
        evaluate.main(args + ["plan.memory_gib=1.5"])
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert "train.evaluate benchmark=kubric_rigid: its largest video 24x518x518: planned peak" in err
    evaluate.check_benchmark_fits(evaluate.benchmark_config(args))  # 48 GB: the tiny model fits
