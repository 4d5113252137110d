"""Per-pixel targets built on the training device from a loader batch.

The loader ships compact annotations (frame-0 instance map, per-instance SE(3), depth); here they
become float images with the clip's colour jitter, GT source points P0, dense GT tracks, the
GT dense-SE(3) translations and the foreground/background masks. Rotations and translations are
applied to points directly, one instance at a time: no per-pixel 4x4 matrix is built.
"""
from __future__ import annotations

import torch

from model.camera import unproject

DENSE, SPARSE = 1, 2
# RGB -> YIQ and back: a hue rotation is a rotation of the (I, Q) chroma plane.
_YIQ = torch.tensor([[0.299, 0.587, 0.114], [0.596, -0.274, -0.322], [0.211, -0.523, 0.312]])


def colour_jitter(images: torch.Tensor, params: torch.Tensor) -> torch.Tensor:
    """images (B,S,3,H,W) in [0,1], params (B,4) [brightness, contrast, saturation, hue]: one draw
    per clip applied to every frame, so the sequence stays consistent."""
    bright, contrast, sat, hue = (p.view(-1, 1, 1, 1, 1) for p in params.unbind(-1))
    gray_w = images.new_tensor([0.299, 0.587, 0.114]).view(1, 1, 3, 1, 1)
    x = images * bright
    gray = (x * gray_w).sum(2, keepdim=True)
    x = (x - gray.mean((-1, -2), keepdim=True)) * contrast + gray.mean((-1, -2), keepdim=True)
    gray = (x * gray_w).sum(2, keepdim=True)
    x = gray + (x - gray) * sat
    yiq_m = _YIQ.to(images)
    yiq = torch.einsum("ij,bsjhw->bsihw", yiq_m, x)
    angle = hue * 2 * torch.pi
    cos, sin = torch.cos(angle), torch.sin(angle)  # (B,1,1,1,1)
    i, q = yiq[:, :, 1:2], yiq[:, :, 2:3]
    yiq = torch.cat((yiq[:, :, :1], cos * i - sin * q, sin * i + cos * q), dim=2)
    x = torch.einsum("ij,bsjhw->bsihw", torch.linalg.inv(yiq_m), yiq)
    return x.clamp(0, 1)


def moving_instances(instance_se3: torch.Tensor, tolerance: float = 1e-6) -> torch.Tensor:
    """(B,S,K+1,4,4) -> (B,K+1) bool: instances whose transform differs from I at some frame."""
    eye = torch.eye(4, dtype=instance_se3.dtype, device=instance_se3.device)
    return (instance_se3 - eye).abs().flatten(-2).amax(dim=(1, 3)) > tolerance


def dense_tracks(points0: torch.Tensor, instance_map: torch.Tensor, instance_se3: torch.Tensor) -> torch.Tensor:
    """GT tracks (B,S,H,W,3): each pixel's instance transform applied to its frame-0 point."""
    b, s, k1 = instance_se3.shape[:3]
    out = points0.new_zeros(b, s, *points0.shape[1:])
    for k in range(k1):
        mask = (instance_map == k)[:, None, :, :, None]
        if not mask.any():
            continue
        rot = instance_se3[:, :, k, :3, :3]
        moved = torch.einsum("bsij,bhwj->bshwi", rot, points0) + instance_se3[:, :, k, None, None, :3, 3]
        out = torch.where(mask, moved, out)
    return out


def dense_translations(instance_map: torch.Tensor, instance_se3: torch.Tensor) -> torch.Tensor:
    """Translation of each pixel's GT transform (B,S,H,W,3) (the twist-singularity target)."""
    b, s = instance_se3.shape[:2]
    trans = instance_se3[..., :3, 3]  # (B,S,K+1,3)
    idx = instance_map[:, None].expand(b, s, *instance_map.shape[1:]).flatten(2)  # (B,S,HW)
    gathered = torch.gather(trans, 2, idx[..., None].expand(*idx.shape, 3))
    return gathered.view(b, s, *instance_map.shape[1:], 3)


def prepare(batch: dict, device: torch.device | str, jitter: bool = True) -> dict:
    """Loader batch -> model inputs and targets on `device` (float32). Images arrive as uint8
    (B,S,H,W,3) (a quarter of float32's bytes through the loader's queues) and become float [0, 1]
    here, on the device."""
    dev = torch.device(device)
    t = {k: v.to(dev, non_blocking=True) for k, v in batch.items()}
    images = t["images"].permute(0, 1, 4, 2, 3).float() / 255.0
    if jitter:
        images = colour_jitter(images, t["jitter"].float())
    depth = t["depth"].float()
    valid = depth > 0
    points0 = unproject(depth[:, 0], t["intrinsics"][:, 0].float())  # world = camera 0
    out = {"images": images, "depth": depth, "valid": valid, "intrinsics": t["intrinsics"].float(),
           "cam2world": t["cam2world"].float(), "points0": points0, "motion": t["motion"],
           "track_uv": t["track_uv"], "track_xyz": t["track_xyz"], "track_valid": t["track_valid"] & t["track_vis"][:, :1],
           "instance_map": t["instance_map"]}
    dense = t["motion"] == DENSE
    out["has_dense"] = dense
    out["has_tracks"] = t["motion"] == SPARSE
    if dense.any():
        se3 = t["instance_se3"].float()
        moving = torch.gather(moving_instances(se3), 1, t["instance_map"].flatten(1)).view_as(t["instance_map"])
        v0 = valid[:, 0] & dense[:, None, None]
        out["fg"], out["bg"] = v0 & moving, v0 & ~moving
        out["tracks"] = dense_tracks(points0, t["instance_map"], se3)
        out["translations"] = dense_translations(t["instance_map"], se3)
    return out
