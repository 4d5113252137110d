"""Motion geometry encoder.

Per frame: N motion tokens (+ reserved tokens that join attention but are never decoded), with a
learned-scale sinusoidal time embedding, cross-attend to the first intermediate trunk layer
(post-norm, with a feed-forward); then ``[tokens, G_0]`` passes through frame-wise transformer
blocks with 2-D RoPE, and before block j > 0 the j-th intermediate layer is added to the patch part
through a linear projection. Inputs are the local (frame-wise, un-normalised) half of the trunk
features, as in the released model.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn
from torch.utils.checkpoint import checkpoint

from .config import MotionEncoderConfig
from .layers import Block, RoPE2D


def time_embedding(num_frames: int, dim: int, device, dtype) -> torch.Tensor:
    """(S, dim) Transformer sinusoid of the frame index: even channels sin, odd channels cos."""
    t = torch.arange(num_frames, dtype=torch.float32, device=device)[:, None]
    freq = torch.exp(torch.arange(0, dim, 2, dtype=torch.float32, device=device) * (-math.log(10000.0) / dim))
    pe = torch.zeros(num_frames, dim, device=device)
    pe[:, 0::2] = torch.sin(t * freq)
    pe[:, 1::2] = torch.cos(t * freq)
    return pe.to(dtype)


class CrossAttention(nn.Module):
    """Queries attend to keys/values; packed in-projection like ``nn.MultiheadAttention``."""

    def __init__(self, dim: int, num_heads: int):
        super().__init__()
        self.num_heads = num_heads
        self.in_proj_weight = nn.Parameter(torch.empty(3 * dim, dim))
        self.in_proj_bias = nn.Parameter(torch.zeros(3 * dim))
        self.out_proj = nn.Linear(dim, dim)
        nn.init.xavier_uniform_(self.in_proj_weight)

    def forward(self, query: torch.Tensor, context: torch.Tensor) -> torch.Tensor:
        w_q, w_kv = self.in_proj_weight.split((query.shape[-1], 2 * query.shape[-1]))
        b_q, b_kv = self.in_proj_bias.split((query.shape[-1], 2 * query.shape[-1]))
        q = F.linear(query, w_q, b_q)
        k, v = F.linear(context, w_kv, b_kv).chunk(2, dim=-1)

        def heads(x):
            return x.unflatten(-1, (self.num_heads, -1)).transpose(1, 2)

        out = F.scaled_dot_product_attention(heads(q), heads(k), heads(v))
        return self.out_proj(out.transpose(1, 2).flatten(2))


class MotionEncoder(nn.Module):
    def __init__(self, cfg: MotionEncoderConfig, dim: int, num_bases: int, num_reserved: int,
                 num_layers: int = 4, keep_unused_adapter: bool = False):
        super().__init__()
        self.num_bases = num_bases
        self.num_tokens = num_bases + num_reserved
        self.motion_token = nn.Parameter(torch.randn(1, num_bases, dim))
        self.reserved_token = nn.Parameter(torch.randn(1, num_reserved, dim))
        self.scale = nn.Parameter(0.5 * torch.randn(1))  # learned scale of the time embedding
        self.cross_attn_layer = CrossAttention(dim, cfg.num_heads)
        self.cross_attn_norm = nn.LayerNorm(dim)
        self.cross_attn_ffn = nn.Sequential(nn.Linear(dim, dim), nn.GELU(), nn.Linear(dim, dim))
        self.cross_attn_ffn_norm = nn.LayerNorm(dim)
        rope = RoPE2D(cfg.rope_base)
        self.blocks = nn.ModuleList(
            Block(dim, cfg.num_heads, cfg.mlp_ratio, ffn="mlp", norm_eps=1e-5, qk_norm=True,
                  rope=rope, layerscale_init=cfg.layerscale_init)
            for _ in range(num_layers)
        )
        # Slot 0 has no use (block 0 reads G_0 itself); it holds a tensor only to mirror the
        # released checkpoint when asked to, frozen.
        first = nn.Linear(dim, dim).requires_grad_(False) if keep_unused_adapter else nn.Identity()
        self.feature_adapters = nn.ModuleList([first] + [nn.Linear(dim, dim) for _ in range(num_layers - 1)])
        self.activation_checkpointing = False

    def _run(self, blk: Block, x: torch.Tensor, pos: torch.Tensor) -> torch.Tensor:
        if self.activation_checkpointing and self.training and torch.is_grad_enabled():
            return checkpoint(blk, x, pos, use_reentrant=False)
        return blk(x, pos)

    def forward(self, layers: list[torch.Tensor], h: int, w: int, record: dict | None = None) -> list[torch.Tensor]:
        """layers: intermediate trunk features (B, S, P, D), local half.

        Returns each block's output (B, S, T + P, D), T = bases + reserved tokens first."""
        b, s, p, d = layers[0].shape
        feats = [x.reshape(b * s, p, d) for x in layers]
        tokens = torch.cat((self.motion_token, self.reserved_token), dim=1).to(feats[0].dtype)
        pe = self.scale.to(tokens.dtype) * time_embedding(s, d, tokens.device, tokens.dtype)
        m = (tokens + pe[:, None]).repeat(b, 1, 1)  # (B*S, T, D), frame index fastest
        m = self.cross_attn_norm(m + self.cross_attn_layer(m, feats[0]))
        m = self.cross_attn_ffn_norm(m + self.cross_attn_ffn(m))
        if record is not None:
            record["after_cross_attn"] = m

        rows, cols = torch.meshgrid(torch.arange(h, device=m.device), torch.arange(w, device=m.device), indexing="ij")
        pos = torch.cat((torch.zeros(self.num_tokens, 2, dtype=torch.long, device=m.device),
                         torch.stack((rows, cols), dim=-1).reshape(p, 2)))  # no +1 offset, as released
        pos = pos.expand(b * s, -1, -1)

        x = torch.cat((m, feats[0]), dim=1)
        outputs = []
        for j, blk in enumerate(self.blocks):
            if j > 0:
                x = torch.cat((x[:, : self.num_tokens], x[:, self.num_tokens:] + self.feature_adapters[j](feats[j])), dim=1)
            x = self._run(blk, x, pos)
            outputs.append(x.reshape(b, s, -1, d))
            if record is not None:
                record[f"block{j}_out"] = x
        return outputs
