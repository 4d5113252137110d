"""Checkpoint loading and parameter counts: released layout, DA3 layout, own safetensors."""

from __future__ import annotations

import pytest
import torch

from model import SM4RT, ModelConfig
from model.checkpoint import CheckpointError, load, load_da3, load_official, save, to_ours

from .conftest import state_dict_listing

RELEASED_TOTAL = 1_376_983_897
RAY_BRANCH = 14_574_684  # head.scratch.*_aux.*, shared LayerNorm counted once
ADAPTER_0 = 2_360_832  # motion_base_decoder.feature_adapters.0


def meta_state(shapes: dict[str, tuple[int, ...]]) -> dict[str, torch.Tensor]:
    return {k: torch.empty(s, device="meta") for k, s in shapes.items()}


def giant(**overrides) -> SM4RT:
    cfg = ModelConfig.named("giant").to_dict()
    cfg.update(overrides)
    with torch.device("meta"):
        return SM4RT.from_config(cfg)


def count(module: torch.nn.Module) -> int:
    return sum(p.numel() for p in module.parameters())


def test_giant_parameter_count_is_released():
    model = giant()
    assert count(model) == RELEASED_TOTAL
    motion = sum(count(getattr(model, m)) for m in SM4RT.MOTION_MODULES)
    assert motion == 171_470_098  # "about 171 M motion-specific" (0.17 B)
    lean = giant(keep_unused_released_weights=False)
    assert count(lean) == RELEASED_TOTAL - RAY_BRANCH - ADAPTER_0
    # Nothing held only for checkpoints can train.
    frozen = {n for n, p in model.named_parameters() if not p.requires_grad}
    assert frozen and all("_aux" in n or "feature_adapters.0" in n for n in frozen)


def test_every_released_tensor_maps_with_its_shape():
    released = state_dict_listing("official_state_dict.tsv")
    own = {k: tuple(v.shape) for k, v in giant().state_dict().items()}
    assert {to_ours(k): s for k, s in released.items()} == own


@pytest.mark.parametrize("keep", [True, False])
def test_load_official_accounts_for_every_key(keep):
    state = meta_state(state_dict_listing("official_state_dict.tsv"))
    state = {"module." + k: v for k, v in state.items()}  # DDP prefix and wrapper are accepted
    cfg = {**ModelConfig.named("giant").to_dict(), "keep_unused_released_weights": keep}
    model = load_official({"model": state}, cfg, device="meta")
    assert count(model) == RELEASED_TOTAL - (0 if keep else RAY_BRANCH + ADAPTER_0)


def test_load_official_names_missing_and_unexpected_keys():
    state = meta_state(state_dict_listing("official_state_dict.tsv"))
    del state["motion_base_decoder.blocks.2.ls1.gamma"]
    with pytest.raises(CheckpointError, match=r"motion_base_decoder\.blocks\.2\.ls1\.gamma"):
        load_official(state, "giant", device="meta")
    state = meta_state(state_dict_listing("official_state_dict.tsv"))
    state["twist_decoder.extra.weight"] = torch.empty(3, device="meta")
    with pytest.raises(CheckpointError, match=r"twist_decoder\.extra\.weight"):
        load_official(state, "giant", device="meta")
    state = meta_state(state_dict_listing("official_state_dict.tsv"))
    state["cam_dec.fc_t.weight"] = torch.empty(4, 3072, device="meta")
    with pytest.raises(CheckpointError, match=r"camera_head\.fc_t\.weight"):
        load_official(state, "giant", device="meta")


def test_da3_giant_layout_loads_and_reports_new():
    state = meta_state(state_dict_listing("da3_giant_state_dict.tsv"))
    model = giant(keep_unused_released_weights=False)
    report = load_da3(state, model)
    # 847 shared tensors, of which the 100 of the ray branch are not held by a lean model.
    assert len(report.loaded) == 747
    assert sum(k.startswith(("cam_enc.", "gs_head.")) for k in report.dropped) == 130
    assert sum("_aux" in k for k in report.dropped) == 100
    full = giant()
    assert len(load_da3(state, full).loaded) == 847
    new_top = {k.split(".")[0] for k in report.new}
    assert new_top == {"trunk", "motion_encoder", "base_head", "motion_head"}
    assert [k for k in report.new if k.startswith("trunk.")] == ["trunk.time_token"]
    assert "left new" in report.summary()


def tiny_da3_state(model: SM4RT) -> dict[str, torch.Tensor]:
    """A DA3-style file for the tiny layout: hub prefix, DA3-only modules, no SM4RT modules."""
    back = {"trunk.": "backbone.pretrained.", "depth_head.": "head.", "camera_head.": "cam_dec."}
    state = {}
    for key, value in model.state_dict().items():
        for ours, theirs in back.items():
            if key.startswith(ours) and key != "trunk.time_token":
                state["model." + theirs + key[len(ours):]] = torch.randn_like(value)
    state["model.cam_enc.proj.weight"] = torch.randn(3, 3)
    state["model.gs_head.out.bias"] = torch.randn(3)
    return state


def test_load_da3_copies_values_from_safetensors_and_torch(tmp_path):
    from safetensors.torch import save_file

    torch.manual_seed(0)
    model = SM4RT.from_config("tiny")
    state = tiny_da3_state(model)
    before = model.motion_encoder.motion_token.detach().clone()
    save_file(state, str(tmp_path / "da3.safetensors"))
    torch.save({"model": state}, tmp_path / "da3.pt")
    for name in ("da3.safetensors", "da3.pt"):
        report = load_da3(tmp_path / name, model)
        assert torch.equal(model.trunk.blocks[3].attn.qkv.weight, state["model.backbone.pretrained.blocks.3.attn.qkv.weight"])
        assert torch.equal(model.camera_head.fc_t.bias, state["model.cam_dec.fc_t.bias"])
        assert torch.equal(model.motion_encoder.motion_token, before)
        assert sorted(report.dropped) == ["cam_enc.proj.weight", "gs_head.out.bias"]
        assert "trunk.time_token" in report.new


def test_torch_files_are_not_unpickled(tmp_path):
    class Payload:
        def __reduce__(self):
            return (print, ("unpickled!",))

    torch.save({"model": {"x": Payload()}}, tmp_path / "bad.pt")
    with pytest.raises(Exception, match="(?i)weights_only|unsupported|global"):
        load_da3(tmp_path / "bad.pt", SM4RT.from_config("tiny"))


@pytest.mark.parametrize("keep", [False, True])
def test_own_save_load_round_trip(tmp_path, keep):
    torch.manual_seed(1)
    cfg = {**ModelConfig.named("tiny").to_dict(), "keep_unused_released_weights": keep}
    model = SM4RT.from_config(cfg).eval()
    path = tmp_path / "ckpt.safetensors"
    save(model, path, metadata={"step": "12"})
    again = load(path).eval()
    assert again.cfg == model.cfg
    for (k, a), (k2, b) in zip(model.state_dict().items(), again.state_dict().items()):
        assert k == k2 and torch.equal(a, b), k
    images = torch.rand(1, 2, 3, 28, 28)
    with torch.no_grad():
        assert torch.equal(model(images).tracks, again(images).tracks)
    into = SM4RT.from_config(cfg)
    load(path, model=into)
    assert torch.equal(into.motion_head.regression_head_w[0].weight, model.motion_head.regression_head_w[0].weight)
    with pytest.raises(CheckpointError, match="not an SM4RT platform checkpoint"):
        from safetensors.torch import save_file
        save_file({"x": torch.zeros(1)}, str(tmp_path / "other.safetensors"))
        load(tmp_path / "other.safetensors")
