"""Scene geometry encoder: DINOv2-style ViT (patch 14) with DA3 local/global alternating attention.

Blocks before ``alt_start`` are frame-local over ``[cls, patches]``. At ``alt_start`` the class
slot becomes a camera token (reference frame 0 and "other frames" variants) and a time token is
inserted after it, so every frame carries ``[camera, time, patches]``. From there odd blocks attend
globally over all frames of the clip and even blocks stay local; RoPE and QK-norm start at their
own configured blocks. Each configured output layer yields ``[local | global]`` features: the
latest local block's output and the current block's output, the latter through the final norm.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import nn
from torch.utils.checkpoint import checkpoint

from .config import TrunkConfig
from .layers import Block, RoPE2D

NUM_SPECIAL = 2  # camera token + time token from alt_start on


@dataclass
class TrunkOutput:
    features: list[torch.Tensor]  # per output layer (B, S, P, 2D): [local (raw) | global (normed)]
    camera_tokens: torch.Tensor  # (B, S, 2D) of the last output layer, raw


class PatchEmbed(nn.Module):
    def __init__(self, patch_size: int, dim: int):
        super().__init__()
        self.proj = nn.Conv2d(3, dim, kernel_size=patch_size, stride=patch_size)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.proj(x).flatten(2).transpose(1, 2)


class Trunk(nn.Module):
    def __init__(self, cfg: TrunkConfig, patch_size: int):
        super().__init__()
        if min(cfg.out_layers) < cfg.alt_start:
            raise ValueError("output layers must come after alt_start (they carry the camera token)")
        self.cfg = cfg
        self.patch_size = patch_size
        dim = cfg.embed_dim
        self.patch_embed = PatchEmbed(patch_size, dim)
        self.cls_token = nn.Parameter(torch.zeros(1, 1, dim))
        self.camera_token = nn.Parameter(torch.randn(1, 2, dim))
        self.time_token = nn.Parameter(torch.randn(1, 1, dim))
        self.pos_embed = nn.Parameter(torch.zeros(1, 1 + cfg.pos_embed_grid**2, dim))
        nn.init.trunc_normal_(self.pos_embed, std=0.02)
        rope = RoPE2D(cfg.rope_base)
        self.blocks = nn.ModuleList(
            Block(
                dim,
                cfg.num_heads,
                cfg.mlp_ratio,
                ffn=cfg.ffn,
                norm_eps=1e-6,
                qk_norm=i >= cfg.qknorm_start,
                rope=rope if i >= cfg.rope_start else None,
                layerscale_init=cfg.layerscale_init,
            )
            for i in range(cfg.depth)
        )
        self.norm = nn.LayerNorm(dim)  # eps 1e-5 (DA3), unlike the blocks' 1e-6
        self.activation_checkpointing = False

    def is_global(self, i: int) -> bool:
        return i >= self.cfg.alt_start and i % 2 == 1

    def interpolate_pos_embed(self, h: int, w: int) -> torch.Tensor:
        """Learned (1, 1 + h*w, D) position embedding for an h x w patch grid.

        Bicubic with DINOv2's +0.1 offset passed as a scale factor: the sampling positions depend
        on the scale factor, so passing only the output size would give different values."""
        grid = self.cfg.pos_embed_grid
        if h == grid and w == grid:
            return self.pos_embed
        pos = self.pos_embed.float()
        patch = pos[:, 1:].reshape(1, grid, grid, -1).permute(0, 3, 1, 2)
        patch = F.interpolate(
            patch, scale_factor=((h + 0.1) / grid, (w + 0.1) / grid), mode="bicubic", antialias=False
        )
        assert patch.shape[-2:] == (h, w)
        patch = patch.permute(0, 2, 3, 1).reshape(1, h * w, -1)
        return torch.cat((pos[:, :1], patch), dim=1).to(self.pos_embed.dtype)

    @staticmethod
    def _positions(b: int, s: int, h: int, w: int, device) -> tuple[torch.Tensor, torch.Tensor]:
        """RoPE positions (row, col) for local and global blocks, specials at (0, 0)."""
        rows, cols = torch.meshgrid(
            torch.arange(h, device=device), torch.arange(w, device=device), indexing="ij"
        )
        patch = torch.stack((rows, cols), dim=-1).reshape(h * w, 2) + 1
        special = torch.zeros(NUM_SPECIAL, 2, dtype=patch.dtype, device=device)
        local = torch.cat((special, patch)).expand(b * s, -1, -1)
        # Global blocks: every patch at (1, 1), so RoPE only tells specials from patches.
        flat = torch.cat((special, torch.ones_like(patch))).repeat(s, 1).expand(b, -1, -1)
        return local, flat

    def _run(self, blk: Block, x: torch.Tensor, pos: torch.Tensor | None) -> torch.Tensor:
        if self.activation_checkpointing and self.training and torch.is_grad_enabled():
            return checkpoint(blk, x, pos, use_reentrant=False)
        return blk(x, pos)

    def forward(self, images: torch.Tensor, record: dict | None = None) -> TrunkOutput:
        """images: (B, S, 3, H, W) as the trunk expects them (range/normalisation done by caller).

        ``record``, if given, receives some block outputs for debugging (``block{i}_out``)."""
        b, s, _, height, width = images.shape
        h, w = height // self.patch_size, width // self.patch_size
        n_patch = h * w
        x = self.patch_embed(images.flatten(0, 1))
        x = torch.cat((self.cls_token.expand(b * s, -1, -1), x), dim=1)
        x = x + self.interpolate_pos_embed(h, w)
        if record is not None:
            record["block0_in"] = x
        local_pos, global_pos = self._positions(b, s, h, w, images.device)

        features, camera_tokens = [], None
        local_x = x
        for i, blk in enumerate(self.blocks):
            if i == self.cfg.alt_start:
                x = self._insert_special_tokens(x, b, s)
            n_tok = x.shape[1]
            use_rope = i >= self.cfg.rope_start
            if self.is_global(i):
                x = self._run(blk, x.reshape(b, s * n_tok, -1), global_pos if use_rope else None)
                x = x.reshape(b * s, n_tok, -1)
            else:
                pos = local_pos[:, -n_tok:] if use_rope else None  # before alt_start: no time token
                x = self._run(blk, x, pos)
                local_x = x
            if record is not None:
                record[f"block{i}_out"] = x
            if i in self.cfg.out_layers:
                out = torch.cat((local_x, x), dim=-1).reshape(b, s, n_tok, -1)
                camera_tokens = out[:, :, 0]
                dim = x.shape[-1]
                patches = out[:, :, NUM_SPECIAL:]
                features.append(torch.cat((patches[..., :dim], self.norm(patches[..., dim:])), dim=-1))
        assert features[0].shape[2] == n_patch
        return TrunkOutput(features=features, camera_tokens=camera_tokens)

    def _insert_special_tokens(self, x: torch.Tensor, b: int, s: int) -> torch.Tensor:
        """Class slot -> camera token (variant 0 for frame 0, 1 otherwise); time token after it."""
        x = x.reshape(b, s, x.shape[1], -1)
        is_ref = torch.zeros(s, dtype=torch.long, device=x.device)
        is_ref[1:] = 1
        cam = self.camera_token[0, is_ref].to(x.dtype)  # (S, D)
        cam = cam.expand(b, -1, -1)[:, :, None]
        time = self.time_token.to(x.dtype).expand(b, s, 1, -1)
        x = torch.cat((cam, time, x[:, :, 1:]), dim=2)
        return x.reshape(b * s, x.shape[2], -1)
