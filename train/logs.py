"""Run logs of rank 0: metrics.jsonl (one object per optimiser step), val.jsonl, a console line,
and TensorBoard scalars and images (train/visualise.py) under run_dir/tensorboard."""
from __future__ import annotations

import json
import math
import time
from pathlib import Path


def _clean(value):
    if isinstance(value, float) and not math.isfinite(value):
        return None  # JSON has no NaN/inf
    if isinstance(value, dict):
        return {k: _clean(v) for k, v in value.items()}
    return value


def truncate_after(path: Path, step: int) -> None:
    """Keep the lines of steps <= `step` (a resumed run rewrites what came after its checkpoint)."""
    if not path.exists():
        return
    keep = [line for line in path.read_text().splitlines() if line and json.loads(line).get("step", 0) <= step]
    path.write_text("".join(line + "\n" for line in keep))


class RunLog:
    def __init__(self, run_dir: Path, enabled: bool, resume_step: int, tensorboard: bool = True):
        self.enabled = enabled
        self.metrics = Path(run_dir) / "metrics.jsonl"
        self.val = Path(run_dir) / "val.jsonl"
        self.tb = None
        self.t0 = time.time()
        self.first_step = resume_step
        if not enabled:
            return
        Path(run_dir).mkdir(parents=True, exist_ok=True)
        for p in (self.metrics, self.val):
            truncate_after(p, resume_step)
        if tensorboard:
            try:
                from torch.utils.tensorboard import SummaryWriter

                # purge_step: a resumed run hides the events an earlier run wrote after its checkpoint step
                self.tb = SummaryWriter(str(Path(run_dir) / "tensorboard"), purge_step=resume_step + 1 if resume_step else None)
            except ImportError:
                self.tb = None

    def step(self, record: dict, total_steps: int, console: bool) -> None:
        if not self.enabled:
            return
        with open(self.metrics, "a") as f:
            f.write(json.dumps(_clean(record), sort_keys=True) + "\n")
        if self.tb is not None:
            for k, v in record.items():
                if isinstance(v, (int, float)) and k != "step":
                    self.tb.add_scalar(f"train/{k}", v, record["step"])
        if console:
            done = record["step"] - self.first_step
            rate = done / max(time.time() - self.t0, 1e-9)
            eta = (total_steps - record["step"]) / max(rate, 1e-9)
            terms = " ".join(f"{k} {record[k]:.4g}" for k in record.get("terms", []) if record.get(k) is not None)
            print(f"[{record['stage']}] step {record['step']}/{total_steps} ep {record['epoch']:.2f} "
                  f"loss {record['loss'] if record['loss'] is not None else float('nan'):.5g} {terms} "
                  f"lr {record['lr']:.2e} {rate:.2f} it/s ETA {eta / 60:.1f} min"
                  + (" SKIPPED (non-finite)" if record.get("skipped") else ""), flush=True)

    @property
    def images_enabled(self) -> bool:
        return self.tb is not None

    def images(self, step: int, snap: dict) -> None:
        """TensorBoard images of a ``visualise.snapshot``: images/assignment, images/tracks."""
        if self.tb is None:
            return
        from .visualise import render

        for name, image in render(snap).items():
            self.tb.add_image(f"images/{name}", image, step, dataformats="HWC")

    def validation(self, record: dict) -> None:
        if not self.enabled:
            return
        with open(self.val, "a") as f:
            f.write(json.dumps(_clean(record), sort_keys=True) + "\n")
        if self.tb is not None:
            for k, v in record.items():
                if isinstance(v, (int, float)) and k != "step":
                    self.tb.add_scalar(f"val/{k}", v, record["step"])
        print(f"[{record['stage']}] validation at step {record['step']}: "
              + " ".join(f"{k} {v:.4g}" for k, v in record.items() if isinstance(v, float)), flush=True)

    def close(self) -> None:
        if self.tb is not None:
            self.tb.close()
