"""Camera head (DA3 CameraDec) and the camera geometry it needs.

The head maps each frame's camera token to a 9-D pose encoding ``[t (3), q (4, xyzw), fov_h,
fov_w]`` of a camera-to-world pose; intrinsics have the principal point at the image centre.
"""

from __future__ import annotations

import torch
from torch import nn


class CameraHead(nn.Module):
    def __init__(self, dim_in: int):
        super().__init__()
        self.backbone = nn.Sequential(nn.Linear(dim_in, dim_in), nn.ReLU(), nn.Linear(dim_in, dim_in), nn.ReLU())
        self.fc_t = nn.Linear(dim_in, 3)
        self.fc_qvec = nn.Linear(dim_in, 4)
        self.fc_fov = nn.Sequential(nn.Linear(dim_in, 2), nn.ReLU())

    def forward(self, tokens: torch.Tensor) -> torch.Tensor:
        """(..., dim_in) camera tokens -> (..., 9) pose encoding."""
        x = self.backbone(tokens)
        return torch.cat((self.fc_t(x), self.fc_qvec(x), self.fc_fov(x)), dim=-1)


def quaternion_to_matrix(q: torch.Tensor) -> torch.Tensor:
    """(..., 4) quaternion (x, y, z, w), any norm -> (..., 3, 3) rotation."""
    x, y, z, w = q.unbind(-1)
    s = 2.0 / (q * q).sum(-1)
    m = (
        1 - s * (y * y + z * z), s * (x * y - z * w), s * (x * z + y * w),
        s * (x * y + z * w), 1 - s * (x * x + z * z), s * (y * z - x * w),
        s * (x * z - y * w), s * (y * z + x * w), 1 - s * (x * x + y * y),
    )
    return torch.stack(m, dim=-1).reshape(*q.shape[:-1], 3, 3)


def decode_pose(pose_enc: torch.Tensor, height: int, width: int) -> tuple[torch.Tensor, torch.Tensor]:
    """(..., 9) pose encoding -> cam2world (..., 4, 4) and pixel intrinsics (..., 3, 3)."""
    t, q, fov = pose_enc[..., :3], pose_enc[..., 3:7], pose_enc[..., 7:9]
    c2w = torch.zeros(*pose_enc.shape[:-1], 4, 4, dtype=pose_enc.dtype, device=pose_enc.device)
    c2w[..., :3, :3] = quaternion_to_matrix(q)
    c2w[..., :3, 3] = t
    c2w[..., 3, 3] = 1
    fy = (height / 2) / torch.tan(fov[..., 0] / 2).clamp(min=1e-6)
    fx = (width / 2) / torch.tan(fov[..., 1] / 2).clamp(min=1e-6)
    k = torch.zeros(*pose_enc.shape[:-1], 3, 3, dtype=pose_enc.dtype, device=pose_enc.device)
    k[..., 0, 0], k[..., 1, 1] = fx, fy
    k[..., 0, 2], k[..., 1, 2] = width / 2, height / 2
    k[..., 2, 2] = 1
    return c2w, k


def unproject(depth: torch.Tensor, intrinsics: torch.Tensor, cam2world: torch.Tensor | None = None) -> torch.Tensor:
    """Planar depth (..., H, W) -> points (..., H, W, 3) at integer pixel centres (OpenCV).

    In camera coordinates, or in the world when ``cam2world`` (..., 4, 4) is given."""
    height, width = depth.shape[-2:]
    v, u = torch.meshgrid(
        torch.arange(height, dtype=depth.dtype, device=depth.device),
        torch.arange(width, dtype=depth.dtype, device=depth.device),
        indexing="ij",
    )
    k = intrinsics[..., None, None, :, :]
    x = (u - k[..., 0, 2]) * depth / k[..., 0, 0]
    y = (v - k[..., 1, 2]) * depth / k[..., 1, 1]
    points = torch.stack((x, y, depth), dim=-1)
    if cam2world is None:
        return points
    rot = cam2world[..., None, None, :3, :3]
    return (rot @ points[..., None])[..., 0] + cam2world[..., None, None, :3, 3]
