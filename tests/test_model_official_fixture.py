"""The giant model, loaded through ``load_official`` with the fixture's name-seeded weights,
reproduces the released implementation's forward passes (float32, relative error <= 1e-4).

Heavy: builds the 1.38 B-parameter model once (about 6 GB, a minute on 2 cores)."""

from __future__ import annotations

import math
import zlib
from pathlib import Path

import numpy as np
import pytest
import torch

from model.checkpoint import load_official

from .conftest import SHARED_REFERENCE

REF = SHARED_REFERENCE
FIXTURE = REF / "fixtures" / "official_forward.npz"
TOLERANCE = 1e-4
SHARED_NORM = "head.scratch.output_conv2_aux.{}.2.{}"


def fixture_value(name: str, shape: tuple[int, ...]) -> torch.Tensor:
    """The fixture's weight rule (official-fixture.md): a function of the released name."""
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
    for line in (REF / "official_state_dict.tsv").read_text().splitlines()[1:]:
        name, shape, _ = line.split("\t")
        shape = tuple(int(v) for v in shape.strip("()").split(",") if v.strip())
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


def rel_err(ours: torch.Tensor, ref: np.ndarray) -> float:
    ref_t = torch.from_numpy(ref.astype(np.float32))
    ours = ours.detach().float().reshape(ref_t.shape)
    return float(torch.linalg.vector_norm(ours - ref_t) / torch.linalg.vector_norm(ref_t))


@pytest.fixture(scope="module")
def results():
    torch.manual_seed(0)
    ref = np.load(FIXTURE, allow_pickle=False)
    model = load_official(released_state_dict(), "giant").eval()
    out = {}
    with torch.inference_mode():
        for case in ("a", "b"):
            images = torch.from_numpy(ref[f"{case}_images"])
            pred = model(images, return_intermediates=True)
            mine = {
                "depth": pred.depth, "depth_conf": pred.depth_conf, "pose_enc": pred.pose_enc,
                "cam2world": pred.cam2world[0], "intrinsics": pred.intrinsics[0], "points": pred.points[0],
                "weights": pred.weights[0], "assign_logits0": pred.base_logits, "twists_raw": pred.twists_raw,
                "tracks": pred.tracks[0],
                "motion_tokens_last": pred.intermediates["motion_tokens"][-1],
                "trunk_layer0_patch": pred.intermediates["trunk_features"][0],
            }
            out[case] = {k: rel_err(v, ref[f"{case}_{k}"]) for k, v in mine.items()}
            out[case]["sparsity"] = float((pred.weights == 0).float().mean())
    print("\nrelative errors vs the released implementation:")
    for case, errs in out.items():
        print(case, {k: f"{v:.2e}" for k, v in errs.items()})
    return out


KEYS = ["depth", "depth_conf", "pose_enc", "cam2world", "intrinsics", "points", "weights",
        "assign_logits0", "twists_raw", "tracks", "motion_tokens_last", "trunk_layer0_patch"]


@pytest.mark.parametrize("case", ["a", "b"])
def test_matches_released_forward(results, case):
    errs = results[case]
    assert 0.3 < errs["sparsity"] < 0.6  # sparsemax gives exact zeros (~40 % in the fixture)
    failed = {k: errs[k] for k in KEYS if not math.isfinite(errs[k]) or errs[k] > TOLERANCE}
    assert not failed, f"relative errors above {TOLERANCE}: {failed}"
