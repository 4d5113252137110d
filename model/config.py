"""Model configuration: dataclasses filled from a plain dict (a YAML file of ``conf/model/``).

``ModelConfig.from_dict`` rejects unknown keys so a typo in a config fails loudly.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

CONF_DIR = Path(__file__).resolve().parent.parent / "conf" / "model"


@dataclass
class TrunkConfig:
    embed_dim: int = 1536
    depth: int = 40
    num_heads: int = 24
    mlp_ratio: float = 4.0
    ffn: str = "swiglu"  # "swiglu" (DINOv2-giant) or "mlp"
    alt_start: int = 13  # first block with camera/time tokens; odd blocks from here are global
    qknorm_start: int = 13
    rope_start: int = 13
    rope_base: float = 100.0
    out_layers: list[int] = field(default_factory=lambda: [19, 27, 33, 39])
    pos_embed_grid: int = 37  # learned position embedding is pos_embed_grid^2 (+1 class slot)
    layerscale_init: float = 1.0


@dataclass
class DPTConfig:
    features: int = 256
    out_channels: list[int] = field(default_factory=lambda: [256, 512, 1024, 1024])
    frames_per_chunk: int = 8  # frames per pass through the head (memory only; same result)


@dataclass
class MotionEncoderConfig:
    num_heads: int = 16
    mlp_ratio: float = 4.0
    layerscale_init: float = 0.01
    rope_base: float = 100.0


@dataclass
class MotionHeadConfig:
    hidden: list[int] = field(default_factory=lambda: [1536, 512, 256])


@dataclass
class ModelConfig:
    name: str = "giant"
    patch_size: int = 14
    num_bases: int = 10
    num_reserved_tokens: int = 5
    # True: the released inference (unnormalised [0,1] input, twists re-centred by subtraction at
    # eval, P0 = predicted frame-0 points in the predicted world). False: the paper formulation.
    official_inference: bool = True
    bf16_autocast: bool = True  # trunk + motion encoder on CUDA; heads and SE(3) stay float32
    activation_checkpointing: bool = False
    # Hold the released tensors whose results are never used (depth-head ray branch,
    # feature_adapters.0), frozen and never run, so checkpoints round-trip and the parameter
    # count equals the released model's. They cost memory, no compute.
    keep_unused_released_weights: bool = False
    # From-scratch training aids (the giant/released model keeps the defaults, which change nothing):
    # "identity" zero-initialises the last layer of the base head (logits 0: sparsemax starts
    # uniform over all bases, every base inside its support) and of the motion head (twists 0:
    # the initial motion is the identity, the static baseline); "default" keeps PyTorch's init.
    motion_init: str = "default"
    # Base 0's twist is held at 0 (a fixed static base: the paper's pseudo-background made
    # explicit), so background pixels assigned to it move exactly not at all.
    static_base: bool = False
    # Gradient of the base assignment in training: "sparsemax" (exact) or "softmax" (straight-through:
    # the forward value stays sparsemax, the backward pass uses softmax's Jacobian, which is never
    # zero, so a pixel outside a base's support can still move to it). Eval is always sparsemax.
    assignment_grad: str = "sparsemax"
    trunk: TrunkConfig = field(default_factory=TrunkConfig)
    depth_head: DPTConfig = field(default_factory=DPTConfig)
    motion_encoder: MotionEncoderConfig = field(default_factory=MotionEncoderConfig)
    base_head: DPTConfig = field(default_factory=lambda: DPTConfig(frames_per_chunk=1))
    motion_head: MotionHeadConfig = field(default_factory=MotionHeadConfig)

    @classmethod
    def from_dict(cls, cfg: Mapping[str, Any]) -> "ModelConfig":
        return _build(cls, cfg)

    @classmethod
    def from_yaml(cls, path: str | Path) -> "ModelConfig":
        import yaml

        with open(path) as f:
            return cls.from_dict(yaml.safe_load(f))

    @classmethod
    def named(cls, name: str) -> "ModelConfig":
        """A config of ``conf/model/`` by name, e.g. ``"giant"`` or ``"tiny"``."""
        return cls.from_yaml(CONF_DIR / f"{name}.yaml")

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


def _build(cls, cfg: Mapping[str, Any]):
    if not isinstance(cfg, Mapping):
        raise TypeError(f"{cls.__name__} expects a mapping, got {type(cfg).__name__}")
    fields = {f.name: f for f in dataclasses.fields(cls)}
    unknown = sorted(set(cfg) - set(fields))
    if unknown:
        raise KeyError(f"unknown {cls.__name__} keys: {unknown}")
    kwargs = {}
    for key, value in cfg.items():
        sub = _SUBCONFIGS.get((cls, key))
        if sub is not None:
            kwargs[key] = _build(sub, value)
        elif isinstance(value, (list, tuple)) or type(value).__name__ == "ListConfig":
            kwargs[key] = list(value)
        else:
            kwargs[key] = value
    return cls(**kwargs)


_SUBCONFIGS = {
    (ModelConfig, "trunk"): TrunkConfig,
    (ModelConfig, "depth_head"): DPTConfig,
    (ModelConfig, "motion_encoder"): MotionEncoderConfig,
    (ModelConfig, "base_head"): DPTConfig,
    (ModelConfig, "motion_head"): MotionHeadConfig,
}
