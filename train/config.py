"""Hydra config -> the trainer's plain dict: the curriculum's stages resolved from conf/stage/."""
from __future__ import annotations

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
    overrides = cur.get("overrides") or {}
    names = list(cur["stages"])
    final = plain.get("final_stage")
    stages = [load_stage(n, overrides.get(n), final_stage=final) for n in names]
    for i, st in enumerate(stages):
        if st.get("init") is None:
            st["init"] = plain.get("init", "scratch") if i == 0 else "previous"
    selected = plain.get("stage")
    if selected is not None:
        only = str(selected["name"])
        if only not in names:
            raise ValueError(f"stage={only} is not in curriculum {cur['name']} ({names})")
        idx = names.index(only)
        st = load_stage(only, overrides.get(only), base=selected, final_stage=final)
        if st.get("init") is None:
            st["init"] = "previous" if idx else plain.get("init", "scratch")
        if st["init"] == "previous":
            # A single stage continues from the previous stage's export in run_dir if present.
            prev = Path(plain["run_dir"]) / "checkpoints" / f"stage-{names[idx - 1]}.safetensors" if idx else None
            st["init"] = str(prev) if prev is not None and prev.exists() else plain.get("init", "scratch")
        stages = [st]
    plain["stages"] = stages
    return plain
