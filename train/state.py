"""The trainer's own state as a checkpoint component (`state_dict` / `load_state_dict`, like
the model, the optimiser, the loader's `DataPosition` and the random state)."""
from __future__ import annotations

from dataclasses import dataclass, field


@dataclass
class TrainState:
    """Where the run is: the global optimiser step, the stage (its position in the run's stages,
    its name, its own step, whether it is finished), the run's counters and the data errors of
    the current epoch so far (None: unknown, a checkpoint from before they were counted)."""

    step: int = 0
    stage_index: int = 0
    stage: str = ""
    stage_step: int = 0
    stage_done: bool = False
    counters: dict = field(default_factory=lambda: {"nan_skips": 0, "data_errors": 0})
    epoch_data_errors: int | None = 0

    def state_dict(self) -> dict:
        return {"step": self.step, "stage_index": self.stage_index, "stage": self.stage,
                "stage_step": self.stage_step, "stage_done": self.stage_done,
                "counters": dict(self.counters), "epoch_data_errors": self.epoch_data_errors}

    def load_state_dict(self, state: dict) -> None:
        self.step, self.stage_index = int(state["step"]), int(state["stage_index"])
        self.stage, self.stage_step = str(state["stage"]), int(state["stage_step"])
        self.stage_done, self.counters = bool(state["stage_done"]), dict(state["counters"])
        errors = state["epoch_data_errors"]
        self.epoch_data_errors = None if errors is None else int(errors)
