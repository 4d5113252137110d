"""Training checkpoints: atomic, keep the last k, loaded without unpickling anything but tensors.

`run_dir/checkpoints/step-00000123.pt` holds model, optimiser, schedule, step, epoch, stage,
data-stream position, counters and random state; `stage-<name>.safetensors` is a stage's final
model (model.checkpoint format), the starting point of the next stage.
"""
from __future__ import annotations

import os
import random
import re
from pathlib import Path

import numpy as np
import torch

FORMAT = "sm4rt-train/1"
_STEP = re.compile(r"^step-(\d{8})\.pt$")


def rng_state() -> dict:
    np_state = np.random.get_state()
    out = {"torch": torch.get_rng_state(), "python": random.getstate(),
           "numpy": {"keys": torch.from_numpy(np_state[1].astype(np.int64)), "pos": int(np_state[2]),
                     "has_gauss": int(np_state[3]), "gauss": float(np_state[4])}}
    if torch.cuda.is_available():
        out["cuda"] = torch.cuda.get_rng_state_all()
    return out


def set_rng_state(state: dict) -> None:
    torch.set_rng_state(state["torch"])
    py = state["python"]
    random.setstate((py[0], tuple(py[1]), py[2]))
    n = state["numpy"]
    np.random.set_state(("MT19937", n["keys"].numpy().astype(np.uint32), n["pos"], n["has_gauss"], n["gauss"]))
    if "cuda" in state and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(state["cuda"])


def atomic_torch_save(obj, path: Path) -> None:
    """Write to a temporary file in the same folder, fsync, then rename over the target."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    with open(tmp, "wb") as f:
        torch.save(obj, f)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def list_checkpoints(folder: Path) -> list[Path]:
    folder = Path(folder)
    if not folder.is_dir():
        return []
    return sorted(p for p in folder.iterdir() if _STEP.match(p.name))


def save(folder: Path, step: int, state: dict, keep_last: int) -> Path:
    path = Path(folder) / f"step-{step:08d}.pt"
    atomic_torch_save({"format": FORMAT, **state, "rng": rng_state()}, path)
    for old in list_checkpoints(folder)[:-keep_last] if keep_last > 0 else []:
        old.unlink(missing_ok=True)
    return path


def load_latest(folder: Path, map_location="cpu") -> dict | None:
    """The newest readable checkpoint (weights_only: tensors and plain containers only)."""
    for path in reversed(list_checkpoints(folder)):
        state = torch.load(path, map_location=map_location, weights_only=True)
        if state.get("format") != FORMAT:
            raise ValueError(f"{path} is not a {FORMAT} checkpoint")
        state["path"] = str(path)
        return state
    return None


def save_stage_model(model, path: Path, stage: str) -> None:
    """A stage's final weights, written atomically in model.checkpoint's safetensors format."""
    from model import checkpoint as model_ckpt

    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}.safetensors")
    model_ckpt.save(model, tmp, metadata={"stage": stage})
    os.replace(tmp, path)
