"""The giant model, loaded through ``load_official`` with the fixture's name-seeded weights,
reproduces the released implementation's forward passes (float32, relative error <= 1e-4).

The reference is tests/fixtures/official_forward_reduced.npz (tests/fixtures/make_reduced_forward.py
made it from the full recording): the inputs are regenerated from their seeds and checked against the
recorded ones' SHA-256; the small outputs are whole, and of each larger one 4096 fixed entries and the
full tensor's norm are kept. For a whole output the bound is on ||a - b|| / ||b|| as before; for a
sampled one it is on that ratio over the kept entries (an estimate of the full one) and on
| ||a|| - ||b|| | / ||b|| over the full tensor (at most the full ratio: the triangle inequality).

Heavy: builds the 1.38 B-parameter model once (about 6 GB, a minute on 2 cores)."""

from __future__ import annotations

import math
import zlib

import numpy as np
import pytest
import torch

from model.checkpoint import load_official

from .conftest import state_dict_listing
from .fixtures.make_reduced_forward import CASES, OUTPUTS, REDUCED, images_digest, reference_images

TOLERANCE = 1e-4
SHARED_NORM = "head.scratch.output_conv2_aux.{}.2.{}"


def fixture_value(name: str, shape: tuple[int, ...]) -> torch.Tensor:
    """The fixture's weight rule (tests/fixtures/README.md): a function of the released name."""
    g = torch.Generator().manual_seed(zlib.crc32(name.encode()))
    x = torch.randn(shape, generator=g, dtype=torch.float32)
    if name in ("cam_dec.fc_fov.0.bias",):
        return 1.0 + 0.02 * x
    if name == "assign_head.scratch.output_conv2.2.weight":
        return x
    if name in ("twist_decoder.regression_head_v.0.weight", "twist_decoder.regression_head_w.0.weight"):
        return 0.5 * x
    if name.endswith(".gamma"):
        return 0.1 + 0.01 * x
    if name.endswith(".weight") and len(shape) == 1:
        return 1.0 + 0.02 * x
    return 0.02 * x


def released_state_dict() -> dict[str, torch.Tensor]:
    state = {}
    for name, shape in state_dict_listing("official_state_dict.tsv").items():
        for i in (1, 2, 3):  # the aux blocks share one LayerNorm: values from the .0.2 name
            for kind in ("weight", "bias"):
                if name == SHARED_NORM.format(i, kind):
                    name_src = SHARED_NORM.format(0, kind)
                    break
            else:
                continue
            break
        else:
            name_src = name
        state[name] = fixture_value(name_src, shape)
    return state


def rel_errs(ours: torch.Tensor, ref, name: str) -> dict[str, float]:
    """{what: relative error} of one output against the reduced reference (module docstring)."""
    if name in ref:  # kept whole
        ref_t = torch.from_numpy(ref[name]).double()
        ours = ours.detach().double().reshape(ref_t.shape)
        return {"": float(torch.linalg.vector_norm(ours - ref_t) / torch.linalg.vector_norm(ref_t))}
    flat = ours.detach().double().reshape(tuple(ref[f"{name}.shape"].tolist())).reshape(-1)
    values = torch.from_numpy(ref[f"{name}.values"]).double()
    picked = flat[torch.from_numpy(ref[f"{name}.index"]).long()]
    norm = float(ref[f"{name}.norm"])
    return {"": float(torch.linalg.vector_norm(picked - values) / torch.linalg.vector_norm(values)),
            " (norm)": abs(float(torch.linalg.vector_norm(flat)) - norm) / norm}


def outputs(model, images: torch.Tensor) -> dict[str, torch.Tensor]:
    """The forward pass's outputs under the recording's names (make_reduced_forward.OUTPUTS)."""
    pred = model(images, return_intermediates=True)
    mine = {
        "depth": pred.depth, "depth_conf": pred.depth_conf, "pose_enc": pred.pose_enc,
        "cam2world": pred.cam2world[0], "intrinsics": pred.intrinsics[0], "points": pred.points[0],
        "weights": pred.weights[0], "assign_logits0": pred.base_logits, "twists_raw": pred.twists_raw,
        "tracks": pred.tracks[0],
        "motion_tokens_last": pred.intermediates["motion_tokens"][-1],
        "trunk_layer0_patch": pred.intermediates["trunk_features"][0],
    }
    assert sorted(mine) == sorted(OUTPUTS)
    return mine


@pytest.fixture(scope="module")
def results():
    torch.manual_seed(0)
    ref = np.load(REDUCED, allow_pickle=False)
    model = load_official(released_state_dict(), "giant").eval()
    out = {}
    with torch.inference_mode():
        for case in CASES:
            images = reference_images(case)
            assert images_digest(images.numpy()) == str(ref[f"{case}_images_sha256"]), f"{case}: not the recorded input"
            mine = outputs(model, images)
            out[case] = {k + what: err for k, v in mine.items() for what, err in rel_errs(v, ref, f"{case}_{k}").items()}
            out[case]["sparsity"] = float((mine["weights"] == 0).float().mean())
    print("\nrelative errors vs the released implementation:")
    for case, errs in out.items():
        print(case, {k: f"{v:.2e}" for k, v in errs.items()})
    return out


@pytest.mark.parametrize("case", ["a", "b"])
def test_matches_released_forward(results, case):
    errs = results[case]
    assert 0.3 < errs["sparsity"] < 0.6  # sparsemax gives exact zeros (~40 % in the fixture)
    failed = {k: v for k, v in errs.items() if k != "sparsity" and (not math.isfinite(v) or v > TOLERANCE)}
    assert not failed, f"relative errors above {TOLERANCE}: {failed}"
