"""The run's start: the paper curriculum refuses a random frozen trunk before any step, starts
from a DA3 file (a tiny-model-sized one in DA3's own key layout) and reports what it loaded."""
import json
import re

import pytest
import torch
from hydra import compose, initialize_config_dir

from model import SM4RT
from model import checkpoint as model_ckpt
from train import config as train_config
from train import distributed, start
from train.run import main_plain
from train.trainer import Trainer

from .conftest import state_dict_listing
from .train_support import CONF, sample_shards



@pytest.fixture(scope="module")
def root(tmp_path_factory):
    return sample_shards(tmp_path_factory)


def paper_config(root, run_dir, *overrides):
    """The paper curriculum (conf/curriculum/paper.yaml) with the tiny model on the sample shards,
    stage I cut to 2 steps; `init` and the rest as the paper's defaults unless overridden."""
    with initialize_config_dir(config_dir=CONF, version_base="1.3"):
        cfg = compose("train", overrides=[
            "model=tiny", "data=smoke", f"data.root={root}", f"run_dir={run_dir}", "validation.enabled=false",
            "trainer.threads=2", "trainer.log_every=1000", "trainer.tensorboard=false",
            "++curriculum.overrides.I.epochs=1", "++curriculum.overrides.I.episodes_per_epoch=2", *overrides])
    return train_config.resolve(cfg)


def write_tiny_da3(path, drop=(), seed=0):
    """A DA3 hub checkpoint for the tiny layout: every key is a key of DA3-Giant's own state dict
    (`model.backbone.pretrained.*`, `model.head.*`, `model.cam_dec.*`, plus DA3-only `cam_enc`
    / `gs_head` tensors and the depth head's ray branch), with the tiny model's shapes."""
    from safetensors.torch import save_file

    da3_keys = list(state_dict_listing("da3_giant_state_dict.tsv"))
    g = torch.Generator().manual_seed(seed)
    with torch.device("meta"):
        tiny = SM4RT.from_config("tiny")
    state = {}
    for key, value in tiny.state_dict().items():
        if key.startswith(start.DA3_PREFIXES) and key != "trunk.time_token":
            theirs = "model." + model_ckpt.to_released(key)
            if not theirs.startswith(tuple(f"model.{d}" for d in drop)):
                state[theirs] = torch.randn(value.shape, generator=g)
    extra = [k for k in da3_keys if k.startswith(("model.cam_enc.", "model.gs_head."))][:3]
    extra += [k for k in da3_keys if "refinenet1_aux" in k][:1]
    state.update({k: torch.randn(2, generator=g) for k in extra})
    # DA3's key names, nothing made up (block numbers aside: the tiny trunk has its QK-norm from block 2)
    assert {re.sub(r"blocks\.\d+\.", "blocks.N.", k) for k in state} <= {re.sub(r"blocks\.\d+\.", "blocks.N.", k) for k in da3_keys}
    save_file(state, str(path))
    return state


def test_paper_curriculum_refuses_a_random_frozen_trunk_before_any_step(root, tmp_path):
    cfg = paper_config(root, tmp_path / "run", "init=scratch")
    with pytest.raises(start.RandomFrozenError) as err:
        main_plain(cfg)
    msg = str(err.value)
    assert "stage I freezes ['trunk', 'depth_head', 'camera_head']" in msg
    assert "freeze patterns ['trunk', 'depth_head', 'camera_head']" in msg
    assert "init=da3 da3_weights=" in msg and "allow_random_frozen=true" in msg
    assert not (tmp_path / "run" / "metrics.jsonl").exists() and not (tmp_path / "run" / "checkpoints").exists()
    # the default start is DA3: without its file the message says which key to set
    with pytest.raises(start.RandomFrozenError, match="init=da3 .* needs the weights file: pass da3_weights="):
        main_plain(paper_config(root, tmp_path / "run"))
    # asked for explicitly, a random frozen start is allowed (the smoke curriculum does this)
    allowed = paper_config(root, tmp_path / "run", "init=scratch", "allow_random_frozen=true")
    start.check_start(allowed, allowed["stages"])  # no error


def test_paper_curriculum_starts_from_a_da3_file_and_reports_the_load(root, tmp_path):
    state = write_tiny_da3(tmp_path / "da3-tiny.safetensors")
    run = tmp_path / "run"
    cfg = paper_config(root, run, f"da3_weights={tmp_path / 'da3-tiny.safetensors'}", "trainer.max_steps=1")
    assert cfg["init"] == "da3"  # the paper's default start, nothing else passed
    summary = main_plain(cfg)
    assert summary["step"] == 1
    # The frozen trunk and heads hold the file's values after the step.
    model = SM4RT.from_config("tiny")
    model.load_state_dict(torch.load(sorted((run / "checkpoints").glob("step-*.pt"))[-1], weights_only=True)["model"])
    assert torch.equal(model.trunk.blocks[3].attn.qkv.weight, state["model.backbone.pretrained.blocks.3.attn.qkv.weight"])
    assert torch.equal(model.depth_head.scratch.output_conv1.weight, state["model.head.scratch.output_conv1.weight"])
    assert torch.equal(model.camera_head.fc_t.bias, state["model.cam_dec.fc_t.bias"])
    report = json.loads((run / "init_report.json").read_text())
    assert report["init"].startswith("da3:") and len(report["loaded"]) == len(state) - 4
    assert {k.split(".")[0] for k in report["left_at_init"]} == {"trunk", "motion_encoder", "base_head", "motion_head"}
    assert [k for k in report["left_at_init"] if k.startswith("trunk.")] == ["trunk.time_token"]
    assert report["left_at_init_groups"]["trunk.time_token"] == 1
    assert sorted(k.split(".")[0] for k in report["dropped_from_file"]) == ["cam_enc", "cam_enc", "cam_enc", "head"]


def test_a_da3_file_without_the_camera_head_is_refused_at_load(root, tmp_path):
    """The frozen camera head would stay random: the error comes from what the file filled."""
    write_tiny_da3(tmp_path / "da3-nocam.safetensors", drop=("cam_dec.",))
    cfg = paper_config(root, tmp_path / "run", f"init=da3:{tmp_path / 'da3-nocam.safetensors'}")
    with pytest.raises(start.RandomFrozenError, match=r"stage I freezes \['camera_head'\]"):
        Trainer(cfg, distributed.setup("cpu")).run()
    assert not (tmp_path / "run" / "metrics.jsonl").exists()


def test_a_stage_that_freezes_modules_no_earlier_stage_trained_is_refused(root, tmp_path):
    """stage=III final_stage=geometry alone from DA3: its frozen motion modules were never trained."""
    write_tiny_da3(tmp_path / "da3.safetensors")
    cfg = paper_config(root, tmp_path / "run", "stage=III", "final_stage=geometry",
                       f"init=da3:{tmp_path / 'da3.safetensors'}")
    with pytest.raises(start.RandomFrozenError, match=r"stage III freezes \['motion_encoder', 'base_head', 'motion_head'\]"):
        start.check_start(cfg, cfg["stages"])
    # The whole curriculum trains them in stages I and II first, and "all" freezes nothing.
    for final in ("geometry", "all"):
        cfg = paper_config(root, tmp_path / "run", f"final_stage={final}", f"init=da3:{tmp_path / 'da3.safetensors'}")
        start.check_start(cfg, cfg["stages"])
