"""Hydra config -> the trainer's plain dict: the curriculum's stages resolved from conf/stage/."""
from __future__ import annotations

import dataclasses
from pathlib import Path

from omegaconf import DictConfig, OmegaConf

STAGE_DIR = Path(__file__).resolve().parent.parent / "conf" / "stage"


SETTING_KEYS = ("datasets", "freeze", "loss")  # what a stage's `settings` entry replaces


def apply_setting(stage: dict, setting: str | None) -> dict:
    """A stage with `settings` (stage III: the paper's final-stage ablation rows) takes the
    datasets, freeze list and loss of `stage["final_stage"]`, else of `setting` (the run's
    `final_stage`); the chosen name stays in `final_stage`. Other stages are returned unchanged."""
    settings = stage.pop("settings", None)
    if not settings:
        return stage
    chosen = stage.get("final_stage") or setting or "all"
    if chosen not in settings:
        raise ValueError(f"final_stage={chosen} is not a setting of stage {stage['name']} "
                         f"(settings: {', '.join(settings)})")
    for key in SETTING_KEYS:
        if key in settings[chosen]:
            stage[key] = settings[chosen][key]
    stage["final_stage"] = chosen
    return stage


def load_stage(name: str, overrides: dict | None = None, base: dict | None = None,
               final_stage: str | None = None) -> dict:
    """conf/stage/<name>.yaml (or `base`, the stage Hydra selected) with its `final_stage`
    setting applied, then the curriculum overrides."""
    path = STAGE_DIR / f"{name}.yaml"
    if base is None and not path.exists():
        raise FileNotFoundError(f"no stage config {path} (stages: {sorted(p.stem for p in STAGE_DIR.glob('*.yaml'))})")
    overrides = dict(overrides or {})
    mix = overrides.pop("datasets", None)  # a mix replaces the stage's mix instead of adding to it
    source = OmegaConf.create(base) if base is not None else OmegaConf.load(path)
    plain = apply_setting(OmegaConf.to_container(source, resolve=True), final_stage)
    merged = OmegaConf.to_container(OmegaConf.merge(OmegaConf.create(plain), OmegaConf.create(overrides)), resolve=True)
    if mix is not None:
        merged["datasets"] = dict(mix)
    return merged


def resolve(cfg: DictConfig | dict) -> dict:
    """Plain dict with `stages` (list of stage dicts in run order) next to model/data/trainer."""
    plain = OmegaConf.to_container(cfg, resolve=True) if isinstance(cfg, DictConfig) else dict(cfg)
    plain.pop("hydra", None)
    cur = plain["curriculum"]
    overrides = cur["overrides"] or {}
    names = list(cur["stages"])
    final = plain["final_stage"]
    stages = [load_stage(n, overrides.get(n), final_stage=final) for n in names]
    for i, st in enumerate(stages):
        if st["init"] is None:
            st["init"] = plain["init"] if i == 0 else "previous"
    selected = plain.get("stage")
    if selected is not None:
        only = str(selected["name"])
        if only not in names:
            raise ValueError(f"stage={only} is not in curriculum {cur['name']} ({names})")
        idx = names.index(only)
        st = load_stage(only, overrides.get(only), base=selected, final_stage=final)
        if st["init"] is None:
            st["init"] = "previous" if idx else plain["init"]
        if st["init"] == "previous":
            # A single stage continues from the previous stage's export in run_dir if present.
            prev = Path(plain["run_dir"]) / "checkpoints" / f"stage-{names[idx - 1]}.safetensors" if idx else None
            st["init"] = str(prev) if prev is not None and prev.exists() else plain["init"]
        stages = [st]
    plain["stages"] = stages
    return plain


# ---------------------------------------------------------------------- typed component configs
# Each dataclass declares its component's fields and types; the values (the defaults) live only in
# the YAML under conf/ (conf/trainer/default.yaml, conf/data/*.yaml, conf/train.yaml `validation`).
# A key the dataclass does not declare, or a declared key the node lacks, is an error.


def typed(cls, node, where: str):
    """`cls(**node)` for a dataclass `cls`, refusing unknown and missing keys by name."""
    node = dict(node or {})
    names = [f.name for f in dataclasses.fields(cls)]
    unknown = sorted(set(node) - set(names))
    if unknown:
        raise ValueError(f"{where}: unknown key(s) {', '.join(unknown)} (valid: {', '.join(names)})")
    missing = [n for n in names if n not in node]
    if missing:
        raise ValueError(f"{where}: missing key(s) {', '.join(missing)} (set them in the YAML under conf/)")
    return cls(**node)


@dataclasses.dataclass(frozen=True)
class TrainerConfig:
    """`trainer:` (conf/trainer/default.yaml, where each field is described)."""

    seed: int
    max_steps: int | None
    device: str
    accumulation: int
    grad_clip: float
    betas: tuple
    bf16: bool
    activation_checkpointing: bool
    find_unused_parameters: bool
    checkpoint_every: int
    keep_last: int
    log_every: int
    max_nan_skips: int
    detect_anomaly: bool
    resume: bool
    tensorboard: bool
    image_every: int | None
    threads: int | None

    @classmethod
    def from_node(cls, node) -> "TrainerConfig":
        return typed(cls, node, "trainer")


@dataclasses.dataclass(frozen=True)
class DataConfig:
    """`data:` (conf/data/*.yaml): the shard root and split, the built-in sample to make, and the
    loader's clip settings (the fields of the same name in train.data.LoaderConfig)."""

    root: str
    train_split: str
    clip_frames: tuple
    stride_max: int
    crop_sizes: list
    zoom: tuple
    jitter: dict
    max_tracks: int | None
    batch_size: int
    num_workers: int
    shuffle_buffer: int
    clips_per_window: int
    worker_mode: str
    sample: dict | None

    @classmethod
    def from_node(cls, node) -> "DataConfig":
        return typed(cls, node, "data")

    def loader_fields(self) -> dict:
        """The fields train.data.LoaderConfig shares with this config, by name."""
        from .data import LoaderConfig

        shared = {f.name for f in dataclasses.fields(LoaderConfig)} & {f.name for f in dataclasses.fields(self)}
        return {name: getattr(self, name) for name in sorted(shared)}


@dataclasses.dataclass(frozen=True)
class ValidationConfig:
    """`validation:` (conf/train.yaml)."""

    enabled: bool
    every: int
    split: str
    num_clips: int
    frames: int
    size: tuple

    @classmethod
    def from_node(cls, node) -> "ValidationConfig":
        return typed(cls, node, "validation")
