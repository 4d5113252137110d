"""A newcomer's usual mistakes with the README's commands end in ONE line on stderr
(``error: ...``, what was wrong and what to pass instead), exit status 2, before any heavy work:
no Ray, no built-in sample, no model, no output folder. Each runs the real command line."""
from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from model.checkpoint import CheckpointNotFoundError, load_model, resolve_checkpoint
from model.predict import main as predict_main
from common import cli

from .fixtures.movi_f_record import MOVI_F_DIR

ROOT = Path(__file__).resolve().parent.parent
no_cuda = pytest.mark.skipif(torch.cuda.is_available(), reason="this machine has a CUDA GPU")


def one_line_error(args, env=None, cwd=ROOT) -> str:
    proc = subprocess.run(args, cwd=cwd, capture_output=True, text=True, timeout=120,
                          env={**os.environ, "PYTHONPATH": str(ROOT), **(env or {})})
    lines = [line for line in proc.stderr.splitlines() if line.strip()]
    assert proc.returncode == 2, (proc.returncode, proc.stdout[-2000:], proc.stderr[-2000:])
    assert len(lines) == 1 and lines[0].startswith("error: "), proc.stderr[-3000:]
    assert proc.stdout.strip() == "", proc.stdout[-2000:]  # nothing started before the error
    return lines[0]


def preprocess(tmp_path, *overrides):
    line = one_line_error([sys.executable, "-m", "pipeline.preprocess", f"output_dir={tmp_path / 'out'}", *overrides])
    assert not (tmp_path / "out" / "builtin_sample").exists() and not list((tmp_path).glob("out/*/*.json"))
    return line


def test_preprocess_wrong_root(tmp_path):
    line = preprocess(tmp_path, f"dataset.root={tmp_path / 'kubric_raw'}")
    assert line == (f"error: dataset.root={tmp_path / 'kubric_raw'} does not exist; pass dataset.root=<the folder "
                    f"of kubric as released, see README 'Data layout'> or leave dataset.root unset for the built-in sample")


def test_preprocess_unknown_key(tmp_path):
    line = preprocess(tmp_path, "dataset.rot=/data")
    assert line.startswith("error: unknown key 'dataset.rot'; did you mean dataset.root")
    assert "(keys of dataset: dataset.alignment, dataset.name, dataset.root," in line


def in_process_error(capsys, fn, *args) -> str:
    """The same one line from the helper itself (fast: no new interpreter)."""
    with pytest.raises(SystemExit) as exc:
        fn(*args)
    assert exc.value.code == 2
    lines = [line for line in capsys.readouterr().err.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: "), lines
    return lines[0]


def test_overrides_checked_for_every_hydra_command(capsys):
    check = cli.check_overrides
    assert in_process_error(capsys, check, "preprocess", ["num_worker=4"]).startswith(
        "error: unknown key 'num_worker'; did you mean num_workers? (top-level keys: dataset, limit, num_workers,")
    assert in_process_error(capsys, check, "preprocess", ["dataset=movi_f", "dataset.confg=128x128"]).startswith(
        "error: unknown key 'dataset.confg'; did you mean dataset.config")  # the keys of the chosen dataset
    assert in_process_error(capsys, check, "train", ["curriculum=smoke", "trainer.max_step=3"]).startswith(
        "error: unknown key 'trainer.max_step'; did you mean trainer.max_steps")
    assert in_process_error(capsys, check, "train", ["curriculum=smok"]) == (
        "error: unknown curriculum 'smok'; did you mean smoke? (choices: curriculum=paper, curriculum=smoke)")
    assert in_process_error(capsys, check, "train", ["stage=IV"]).startswith("error: unknown stage 'IV'; ")
    assert in_process_error(capsys, check, "preprocess", ["limit=["]).startswith(
        "error: cannot read the override 'limit=[': ")
    # valid command lines pass, Hydra's own flags and hydra.* overrides are left to Hydra
    check("train", ["curriculum=smoke", "stage=II", "model=tiny", "trainer.max_steps=3", "+extra.key=1"])
    check("preprocess", ["dataset=movi_f", "dataset.config=128x128", "hydra.run.dir=/tmp/x"])
    check("preprocess", ["--cfg", "job", "no_such_key=1"])
    assert capsys.readouterr().err == ""


def test_preprocess_dataset_typo_lists_the_choices(tmp_path):
    line = preprocess(tmp_path, "dataset=kubirc")
    assert line.startswith("error: unknown dataset 'kubirc'; did you mean kubric? (choices: dataset=arkitscenes, ")
    assert "dataset=movi_f" in line and "dataset=stereo4d" in line


def test_preprocess_movi_f_missing_config(tmp_path, movi_f_root):
    data_dir = movi_f_root / MOVI_F_DIR
    for config in ("128x128", "256x256"):
        shutil.copytree(data_dir, tmp_path / "tfds" / "movi_f" / config / "1.0.0")
    line = preprocess(tmp_path, "dataset=movi_f", f"dataset.root={tmp_path / 'tfds'}", "dataset.config=512x512")
    assert line == (f"error: configuration '512x512' not found in {tmp_path / 'tfds' / 'movi_f'}, which holds "
                    f"128x128, 256x256; pass dataset.config=128x128, dataset.config=256x256")


@no_cuda
def test_train_cuda_on_a_cpu_machine(tmp_path):
    line = one_line_error([sys.executable, "-m", "train.run", "curriculum=smoke", "trainer.device=cuda",
                           f"run_dir={tmp_path / 'run'}"])
    assert line.startswith("error: trainer.device=cuda, but torch ") and line.endswith(
        "sees no CUDA GPU on this machine; pass trainer.device=cpu (or trainer.device=auto: the GPU when there is one)")
    assert not (tmp_path / "run" / "checkpoints").exists()


def train(tmp_path, *overrides) -> str:
    """`python -m train.run model=tiny trainer.max_steps=1 ...` (Hydra's folders under tmp_path)."""
    line = one_line_error([sys.executable, "-m", "train.run", "model=tiny", "trainer.max_steps=1",
                           f"run_dir={tmp_path / 'run'}", f"hydra.run.dir={tmp_path / 'hydra'}", *overrides])
    assert not (tmp_path / "run" / "checkpoints").exists() and not (tmp_path / "run" / "metrics.jsonl").exists()
    return line


def test_train_missing_shards(tmp_path):
    """The issue-27 newcomer's command: the missing shards are named, not a traceback about DA3."""
    line = train(tmp_path, "data.root=/nonexistent/shards")
    assert line == ("error: data.root=/nonexistent/shards does not exist; pass data.root=<the output_dir of "
                    "python -m pipeline.preprocess> (<dataset>/<split>/*.tar under it)")


@pytest.fixture(scope="module")
def train_shards(tmp_path_factory):
    from .train_support import sample_shards

    return sample_shards(tmp_path_factory)


def test_train_random_frozen_modules(tmp_path, train_shards):
    """The paper's default start (init=da3) without its weights file: one line, exit 2."""
    line = train(tmp_path, f"data.root={train_shards}")
    assert line.startswith("error: init=da3 (the paper's start: DA3-Giant trunk, depth and camera heads) needs the "
                           "weights file: pass da3_weights=/path/da3-giant.safetensors")


@pytest.mark.parametrize("kind", ["empty data root", "missing DA3 file"])
def test_train_other_refusals_in_a_fresh_interpreter(kind, tmp_path, train_shards):
    if kind == "empty data root":
        (tmp_path / "empty").mkdir()
        line = train(tmp_path, f"data.root={tmp_path / 'empty'}")
        assert line.startswith(f"error: data.root={tmp_path / 'empty'} has no shards of kubric (")
    else:
        line = train(tmp_path, f"data.root={train_shards}", f"da3_weights={tmp_path / 'da3.safetensors'}")
        assert line.startswith(f"error: da3_weights={tmp_path / 'da3.safetensors'} does not exist; pass the DA3-Giant")


def hydra_train_error(capsys, monkeypatch, tmp_path, *overrides, guard=("build_model", "load_latest")) -> str:
    """The same refusals through train.run's Hydra entry in this process (fast). What `guard`
    names fails the test if the run reaches it before the refusal: building the model (also on
    the meta device), looking for a checkpoint to resume; loading DA3 weights always does."""
    from hydra.core.global_hydra import GlobalHydra

    from train import run, start, trainer

    def reached(*args, **kwargs):
        raise AssertionError("loaded before the refusal")

    places = {"build_model": [(start, "build_model"), (trainer, "build_model")],
              "load_latest": [(trainer.checkpointing, "load_latest")]}
    with monkeypatch.context() as patch:
        for module, name in [(start.model_ckpt, "load_da3")] + [p for g in guard for p in places[g]]:
            patch.setattr(module, name, reached)
        patch.setattr(sys, "argv", ["train.run", "model=tiny", "trainer.max_steps=1", f"run_dir={tmp_path / 'run'}",
                                    f"hydra.run.dir={tmp_path / 'hydra'}", *overrides])
        GlobalHydra.instance().clear()
        return in_process_error(capsys, run.main)


def test_train_refusals_come_before_anything_is_loaded(tmp_path, capsys, monkeypatch, train_shards):
    (tmp_path / "empty").mkdir()
    line = hydra_train_error(capsys, monkeypatch, tmp_path, f"data.root={tmp_path / 'empty'}")
    assert line.startswith(f"error: data.root={tmp_path / 'empty'} has no shards of kubric "
                           f"({tmp_path / 'empty' / 'kubric' / 'train'}/*.tar, split data.train_split=train); "
                           f"convert them with python -m pipeline.preprocess dataset=kubric output_dir=")
    line = hydra_train_error(capsys, monkeypatch, tmp_path, "data.root=/nonexistent/shards", "init=scratch")
    assert line.startswith("error: data.root=/nonexistent/shards does not exist")  # the data first
    # The starting weights are checked after the data and the look for a checkpoint (a resumed run
    # does not start from them), before the model is built.
    line = hydra_train_error(capsys, monkeypatch, tmp_path, f"data.root={train_shards}",
                             f"da3_weights={tmp_path / 'da3.safetensors'}", guard=["build_model"])
    assert line.startswith(f"error: da3_weights={tmp_path / 'da3.safetensors'} does not exist; pass the DA3-Giant file")
    line = hydra_train_error(capsys, monkeypatch, tmp_path, f"data.root={train_shards}",
                             f"init={tmp_path / 'stage-I.safetensors'}", guard=["build_model"])
    assert line.startswith(f"error: init={tmp_path / 'stage-I.safetensors'}: {tmp_path / 'stage-I.safetensors'} "
                           "does not exist; pass an existing file: init=da3")


def test_train_random_frozen_and_any_usage_error_end_in_one_line(tmp_path, capsys, monkeypatch, train_shards):
    from train import trainer

    line = hydra_train_error(capsys, monkeypatch, tmp_path, f"data.root={train_shards}", "init=scratch", guard=[])
    assert line.startswith("error: stage I freezes ['trunk', 'depth_head', 'camera_head'] (freeze patterns")

    def refuse(self):  # e.g. the memory plan's refusal (train.plan), raised where the trainer checks it
        raise cli.UsageError("the plan does not fit: 90 GiB per rank on an 80 GiB GPU;\n pass trainer.x=...")

    monkeypatch.setattr(trainer.Trainer, "run", refuse)
    line = hydra_train_error(capsys, monkeypatch, tmp_path, f"data.root={train_shards}", guard=[])
    assert line == "error: the plan does not fit: 90 GiB per rank on an 80 GiB GPU; pass trainer.x=..."


def predict(tmp_path, *overrides):
    frames = tmp_path / "frames"
    frames.mkdir(exist_ok=True)
    line = one_line_error([sys.executable, "-m", "model.predict", f"input={frames}", f"out={tmp_path / 'pred'}",
                           *overrides])
    assert not (tmp_path / "pred").exists()
    return line


@no_cuda
def test_predict_cuda_on_a_cpu_machine(tmp_path):
    line = predict(tmp_path, "ckpt=none", "device=cuda")
    assert line.startswith("error: device=cuda, but torch ") and line.endswith("; pass device=cpu (or device=auto: "
                                                                              "the GPU when there is one)")


def test_predict_missing_checkpoint(tmp_path):
    line = predict(tmp_path, f"ckpt={tmp_path / 'sm4rt.pt'}")
    assert line == (f"error: checkpoint ckpt={tmp_path / 'sm4rt.pt'} does not exist; pass ckpt=<a .safetensors "
                    f"file, a trainer step-*.pt, a run folder, the released sm4rt.pt, or ckpt=none (random weights)>")


def test_checkpoint_resolution(tmp_path):
    """model.checkpoint.resolve_checkpoint is the one check (load_model uses it too)."""
    (tmp_path / "run" / "checkpoints").mkdir(parents=True)
    with pytest.raises(CheckpointNotFoundError, match=r"no stage-\*.safetensors or step-\*.pt in .*run or .*run/checkpoints; pass ckpt=<"):
        load_model(tmp_path / "run")
    with pytest.raises(FileNotFoundError, match="does not exist"):  # still a FileNotFoundError for callers
        load_model(tmp_path / "run" / "step-00000001.pt")
    step = tmp_path / "run" / "checkpoints" / "step-00000001.pt"
    step.write_bytes(b"")
    assert resolve_checkpoint(tmp_path / "run") == step
    assert resolve_checkpoint("none") is None
    from evaluation.benchmarks import inference  # the benchmarks' predict half: the same check, then exit

    assert inference.resolve_checkpoint(tmp_path / "run") == step
    with pytest.raises(SystemExit, match=r"checkpoint ckpt=.*x.pt does not exist; pass ckpt=<"):
        inference.resolve_checkpoint(tmp_path / "x.pt")


def test_evaluate_shares_the_checkpoint_check(tmp_path):
    """train.evaluate resolves ckpt= the same way, before it makes the built-in validation shards."""
    line = one_line_error([sys.executable, "-m", "train.evaluate", f"ckpt={tmp_path / 'x.safetensors'}",
                           f"sample.root={tmp_path / 'shards'}", f"out={tmp_path / 'eval'}"])
    assert line.startswith(f"error: checkpoint ckpt={tmp_path / 'x.safetensors'} does not exist; pass ckpt=<")
    assert not (tmp_path / "shards").exists() and not (tmp_path / "eval").exists()


def test_evaluate_refusals_of_the_benchmark_layer_end_in_one_line(tmp_path):
    """The benchmark layer refuses with SystemExit("message"): at the command it is the same
    `error:` line and exit status 2 as every other refusal (issue 27), not a bare line and 1."""
    line = one_line_error([sys.executable, "-m", "train.evaluate", "benchmark=nope", f"out={tmp_path / 'eval'}"])
    assert line.startswith("error: unknown benchmark 'nope'; conf/benchmark/ has [") and "'tapvid3d'" in line
    assert not (tmp_path / "eval").exists()


def test_predict_and_evaluate_options(tmp_path, capsys):
    (tmp_path / "frames").mkdir()
    line = in_process_error(capsys, predict_main, [f"input={tmp_path / 'frames'}", "ckpt=none", "devce=cpu"])
    assert line.startswith("error: unknown key 'devce'; did you mean device? (top-level keys: ckpt, device,")
    line = in_process_error(capsys, predict_main, [f"input={tmp_path / 'clip.mp4'}", "ckpt=none"])
    assert line == f"error: input={tmp_path / 'clip.mp4'} does not exist; pass input=<a folder of frames or a video file>"
    line = in_process_error(capsys, predict_main, ["ckpt=none"])
    assert line == "error: missing required value(s): input=... (see conf/predict.yaml)"
    line = in_process_error(capsys, cli.load_config, "evaluate", ["ckpt=none", "grouping.eps=0.01", "num_track=5"])
    assert line.startswith("error: unknown key 'num_track'; did you mean num_tracks?")
    if not torch.cuda.is_available():
        line = in_process_error(capsys, cli.load_config, "evaluate", ["ckpt=none", "device=cuda:0"])
        assert line.startswith("error: device=cuda:0, but torch ") and line.endswith(
            "; pass device=cpu (or device=auto: the GPU when there is one)")


def _fake_torchrun(tmp_path) -> dict:
    """A `torchrun` on PATH that records being called: the launcher must stop before it."""
    bin_dir = tmp_path / "bin"
    bin_dir.mkdir()
    (bin_dir / "torchrun").write_text(f"#!/bin/sh\necho \"$@\" > {tmp_path / 'called'}\n")
    (bin_dir / "torchrun").chmod(0o755)
    return {"PATH": f"{bin_dir}:{os.environ['PATH']}"}


@pytest.mark.parametrize("env, expected", [
    ({"NNODES": "2"}, "error: NNODES=2 needs a rendezvous: pass RDZV_ENDPOINT=host:port (the first node, the same "
                      "on every node, e.g. RDZV_ENDPOINT=node0:29500), or NNODES=1 for one machine"),
    ({"NNODES": "2", "RDZV_ENDPOINT": "node0"}, "error: RDZV_ENDPOINT=node0 is not host:port; pass e.g. "
                                                "RDZV_ENDPOINT=node0:29500"),
    ({"NNODES": "two"}, "error: NNODES=two is not a node count; pass NNODES=1 (one machine) or NNODES=N"),
])
def test_torchrun_launcher_without_rendezvous(tmp_path, env, expected):
    env = {**_fake_torchrun(tmp_path), "RDZV_ENDPOINT": "", **env}
    assert one_line_error(["bash", str(ROOT / "infra" / "torchrun_train.sh"), "curriculum=smoke"], env=env) == expected
    assert not (tmp_path / "called").exists()
    # with the rendezvous given, the same launcher reaches torchrun
    good = {**os.environ, "NNODES": "2", "RDZV_ENDPOINT": "node0:29500", "PATH": env["PATH"]}
    subprocess.run(["bash", str(ROOT / "infra" / "torchrun_train.sh"), "curriculum=smoke"], check=True, env=good)
    assert "--nnodes=2 --nproc-per-node=8 --rdzv-backend=c10d --rdzv-endpoint=node0:29500" in (tmp_path / "called").read_text()


def test_train_settings_that_cannot_be_end_in_one_line(tmp_path, capsys, monkeypatch, train_shards):
    """A value outside its choices or a misspelt key of a typed config (common.cli.ConfigError) is
    a usage mistake too: one line, no traceback through Hydra, before anything is loaded."""
    line = hydra_train_error(capsys, monkeypatch, tmp_path, f"data.root={train_shards}", "trainer.parallel=bogus")
    assert line == "error: trainer.parallel='bogus' is not one of ddp, fsdp"
    line = hydra_train_error(capsys, monkeypatch, tmp_path, f"data.root={train_shards}", "+trainer.chekpoint_every=3")
    assert line.startswith("error: trainer: unknown key(s) chekpoint_every (valid: seed, max_steps,")
    line = hydra_train_error(capsys, monkeypatch, tmp_path, f"data.root={train_shards}", "final_stage=mixed")
    assert line == "error: final_stage=mixed is not a setting of stage III (settings: all, rigid, nonrigid, geometry)"
