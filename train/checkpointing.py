"""Training checkpoints: atomic, keep the last k, loaded without unpickling anything but tensors.

`run_dir/checkpoints/step-00000123.pt` holds one entry per component, each its `state_dict()`
under its key (`save(folder, step, {"model": model, "optimizer": opt, ...})`): the trainer writes
model, optimizer, train_state (train.state.TrainState: step, stage, counters, epoch data errors),
data_position (train.data.DataPosition), schedule (the stage's, for the reader) and rng
(`RngState`). `stage-<name>.safetensors` is a stage's final model (model.checkpoint format), the
starting point of the next stage.

Checkpoints written before the components (the same FORMAT, with step, stage, counters and the
data position's epoch errors as top-level keys) are read into the component layout by
`from_flat_layout`, so such a run resumes.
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


class RngState:
    """The process's torch / python / numpy (and CUDA) random state as a checkpoint component."""

    def state_dict(self) -> dict:
        return rng_state()

    def load_state_dict(self, state: dict) -> None:
        set_rng_state(state)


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


def save(folder: Path, step: int, components: dict, keep_last: int) -> Path:
    """`step-<step>.pt` with each component's `state_dict()` under its key; keeps the newest
    `keep_last` (0: all)."""
    if "format" in components or "path" in components:
        raise ValueError("'format' and 'path' are not component names")
    path = Path(folder) / f"step-{step:08d}.pt"
    atomic_torch_save({"format": FORMAT, **{key: c.state_dict() for key, c in components.items()}}, path)
    for old in list_checkpoints(folder)[:-keep_last] if keep_last > 0 else []:
        old.unlink(missing_ok=True)
    return path


def load_latest(folder: Path, map_location="cpu") -> dict | None:
    """The newest readable checkpoint (weights_only: tensors and plain containers only)."""
    for path in reversed(list_checkpoints(folder)):
        state = torch.load(path, map_location=map_location, weights_only=True)
        if state.get("format") != FORMAT:
            raise ValueError(f"{path} is not a {FORMAT} checkpoint")
        if "train_state" not in state:
            state = from_flat_layout(state)
        state["path"] = str(path)
        return state
    return None


FLAT_TRAIN_STATE = ("step", "stage_index", "stage", "stage_step", "stage_done", "counters")


def from_flat_layout(state: dict) -> dict:
    """A checkpoint of the layout before components (train_state's fields at the top level, the
    epoch's data errors inside data_position, possibly absent: unknown) as components."""
    missing = [k for k in (*FLAT_TRAIN_STATE, "data_position", "model", "optimizer", "rng") if k not in state]
    if missing:
        raise ValueError(f"checkpoint has neither train_state nor the flat layout's keys {missing}")
    position = dict(state["data_position"])
    train_state = {k: state[k] for k in FLAT_TRAIN_STATE}
    train_state["epoch_data_errors"] = position.pop("epoch_data_errors", None)
    out = {k: v for k, v in state.items() if k not in FLAT_TRAIN_STATE and k != "epoch"}
    return {**out, "train_state": train_state, "data_position": position}


def save_stage_model(model, path: Path, stage: str) -> None:
    """A stage's final weights, written atomically in model.checkpoint's safetensors format."""
    from model import checkpoint as model_ckpt

    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}.safetensors")
    model_ckpt.save(model, tmp, metadata={"stage": stage})
    os.replace(tmp, path)
