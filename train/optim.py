"""AdamW with weight decay on weights only, the warm-up + cosine schedule, freezing by pattern."""
from __future__ import annotations

import fnmatch
import math

import torch
from torch import nn


def frozen_modules(model: nn.Module, patterns) -> list[str]:
    """Names of the modules matching any fnmatch pattern (a match freezes the whole subtree)."""
    names = [n for n, _ in model.named_modules() if n and any(fnmatch.fnmatchcase(n, p) for p in patterns)]
    return [n for n in names if not any(n.startswith(o + ".") for o in names)]


def freeze(model: nn.Module, patterns) -> list[str]:
    """Set requires_grad=False under the matching modules; returns the frozen module names."""
    names = frozen_modules(model, patterns)
    for name in names:
        for p in model.get_submodule(name).parameters():
            p.requires_grad_(False)
    return names


def set_train_mode(model: nn.Module, frozen: list[str]) -> None:
    """Training mode for the model, eval mode for its frozen modules (as released)."""
    model.train()
    for name in frozen:
        model.get_submodule(name).eval()


def build_optimizer(model: nn.Module, lr: float, weight_decay: float, betas=(0.9, 0.95), eps: float = 1e-8):
    """AdamW over trainable parameters; decay on >= 2-D weights only, none on biases and 1-D
    parameters (norm scales, layer scales): the released parameter grouping."""
    decay, no_decay = [], []
    for name, p in model.named_parameters():
        if not p.requires_grad:
            continue
        (decay if p.ndim >= 2 and not name.endswith(".bias") else no_decay).append(p)
    if not decay and not no_decay:
        raise ValueError("no trainable parameters: every module is frozen")
    groups = [{"params": decay, "weight_decay": weight_decay}, {"params": no_decay, "weight_decay": 0.0}]
    # foreach: one batched update per group rather than a loop over tensors, also on CPU (torch
    # picks it by default only on CUDA); the values are the same.
    return torch.optim.AdamW([g for g in groups if g["params"]], lr=lr, betas=tuple(betas), eps=eps,
                             foreach=True)


def learning_rate(step: int, steps_per_epoch: int, epochs: float, lr_max: float, lr_min: float,
                  warmup_epochs: float) -> float:
    """lr for optimiser step `step` (0-based) at fractional epoch e = (step + 1) / steps_per_epoch:
    linear warm-up lr_max * e / warmup for e < warmup, then a half cosine from lr_max to lr_min
    ending at `epochs` (paper §4.1 and the released schedule)."""
    e = (step + 1) / steps_per_epoch
    if warmup_epochs > 0 and e < warmup_epochs:
        return lr_max * e / warmup_epochs
    span = max(epochs - warmup_epochs, 1e-12)
    progress = min(max((e - warmup_epochs) / span, 0.0), 1.0)
    return lr_min + (lr_max - lr_min) * 0.5 * (1 + math.cos(math.pi * progress))
