"""Transformer building blocks shared by the trunk and the motion encoder.

Parameter names follow DINOv2 / DA3 (``attn.qkv``, ``ls1.gamma``, ``mlp.w12``, ...) so the
released and DA3 checkpoints load without renaming inside a block.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn


class RoPE2D(nn.Module):
    """2-D rotary embedding: first half of each head's channels rotated by the row, second half by
    the column; rotate-half pairing (c, c + d/2) within each half."""

    def __init__(self, base: float = 100.0):
        super().__init__()
        self.base = base

    def _rotate(self, x: torch.Tensor, pos: torch.Tensor) -> torch.Tensor:
        dim = x.shape[-1]
        inv_freq = self.base ** -(torch.arange(0, dim, 2, device=x.device, dtype=torch.float32) / dim)
        angles = pos.to(torch.float32)[..., None] * inv_freq  # (B, N, dim/2)
        angles = torch.cat((angles, angles), dim=-1)[:, None]  # broadcast over heads
        cos, sin = angles.cos().to(x.dtype), angles.sin().to(x.dtype)
        x1, x2 = x.chunk(2, dim=-1)
        return x * cos + torch.cat((-x2, x1), dim=-1) * sin

    def forward(self, x: torch.Tensor, pos: torch.Tensor) -> torch.Tensor:
        """x: (B, heads, N, d); pos: (B, N, 2) integer (row, col)."""
        rows, cols = x.chunk(2, dim=-1)
        return torch.cat((self._rotate(rows, pos[..., 0]), self._rotate(cols, pos[..., 1])), dim=-1)


class Attention(nn.Module):
    """Multi-head self-attention through ``scaled_dot_product_attention``, optional QK-norm/RoPE."""

    def __init__(self, dim: int, num_heads: int, qk_norm: bool = False, rope: RoPE2D | None = None):
        super().__init__()
        self.num_heads = num_heads
        head_dim = dim // num_heads
        self.qkv = nn.Linear(dim, 3 * dim)
        # QK-norm is a plain LayerNorm over each head's channels (eps 1e-5, as released).
        self.q_norm = nn.LayerNorm(head_dim) if qk_norm else nn.Identity()
        self.k_norm = nn.LayerNorm(head_dim) if qk_norm else nn.Identity()
        self.proj = nn.Linear(dim, dim)
        self.rope = rope

    def forward(self, x: torch.Tensor, pos: torch.Tensor | None = None) -> torch.Tensor:
        b, n, c = x.shape
        q, k, v = self.qkv(x).reshape(b, n, 3, self.num_heads, c // self.num_heads).permute(2, 0, 3, 1, 4)
        q, k = self.q_norm(q), self.k_norm(k)
        if self.rope is not None and pos is not None:
            q, k = self.rope(q, pos), self.rope(k, pos)
        out = F.scaled_dot_product_attention(q, k, v)
        return self.proj(out.transpose(1, 2).reshape(b, n, c))


class SwiGLU(nn.Module):
    """Fused SwiGLU FFN of DINOv2-giant: ``w3(silu(x1) * x2)`` with ``[x1, x2] = w12(x)``."""

    def __init__(self, dim: int, mlp_ratio: float):
        super().__init__()
        hidden = (int(dim * mlp_ratio * 2 / 3) + 7) // 8 * 8
        self.w12 = nn.Linear(dim, 2 * hidden)
        self.w3 = nn.Linear(hidden, dim)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x1, x2 = self.w12(x).chunk(2, dim=-1)
        return self.w3(F.silu(x1) * x2)


class Mlp(nn.Module):
    def __init__(self, dim: int, mlp_ratio: float):
        super().__init__()
        hidden = int(dim * mlp_ratio)
        self.fc1 = nn.Linear(dim, hidden)
        self.fc2 = nn.Linear(hidden, dim)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.fc2(F.gelu(self.fc1(x)))


class LayerScale(nn.Module):
    def __init__(self, dim: int, init: float):
        super().__init__()
        self.gamma = nn.Parameter(torch.full((dim,), init))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return x * self.gamma


class Block(nn.Module):
    """Pre-LN transformer block: ``x + ls1(attn(norm1 x))`` then ``x + ls2(ffn(norm2 x))``."""

    def __init__(
        self,
        dim: int,
        num_heads: int,
        mlp_ratio: float = 4.0,
        ffn: str = "mlp",
        norm_eps: float = 1e-5,
        qk_norm: bool = False,
        rope: RoPE2D | None = None,
        layerscale_init: float = 1.0,
    ):
        super().__init__()
        self.norm1 = nn.LayerNorm(dim, eps=norm_eps)
        self.attn = Attention(dim, num_heads, qk_norm=qk_norm, rope=rope)
        self.ls1 = LayerScale(dim, layerscale_init)
        self.norm2 = nn.LayerNorm(dim, eps=norm_eps)
        self.mlp = SwiGLU(dim, mlp_ratio) if ffn == "swiglu" else Mlp(dim, mlp_ratio)
        self.ls2 = LayerScale(dim, layerscale_init)

    def forward(self, x: torch.Tensor, pos: torch.Tensor | None = None) -> torch.Tensor:
        x = x + self.ls1(self.attn(self.norm1(x), pos))
        return x + self.ls2(self.mlp(self.norm2(x)))
