"""Closed-form SE(3) exponential for twists ``xi = [rho, phi]`` (translation first).

``Exp(xi) = [[R, V rho], [0, 1]]`` with ``R = I + A Phi + B Phi^2`` and ``V = I + B Phi + C Phi^2``,
``Phi = [phi]_x``, ``theta = |phi|``, ``A = sin(theta)/theta``, ``B = (1 - cos(theta))/theta^2``,
``C = (theta - sin(theta))/theta^3``.

The coefficients are computed from ``theta^2`` with a Taylor branch below ``theta = 0.5`` (exact to
float64 rounding there, and no 0/0 or sqrt(0) in either the value or the gradient) and the closed
form above it, so the map is accurate from 0 to any angle. ``transform_points`` applies the motion
to points through cross products, never forming 3x3 or 4x4 matrices (the memory-light path for
dense per-pixel motion).

The logarithm (``log``, ``log_rt``) inverts ``exp`` with rotation angles in [0, pi];
``log_sequence`` unwraps the angle over time, so a transform sequence spinning past pi becomes a
continuous twist sequence (ground-truth instance motions -> twists).
"""

from __future__ import annotations

import math

import torch

# theta^2 below this uses the Taylor series (truncation error < 1e-16 at the switch).
_TAYLOR_SWITCH = 0.25


def skew(v: torch.Tensor) -> torch.Tensor:
    """(..., 3) -> (..., 3, 3) with ``skew(a) @ b == cross(a, b)``."""
    x, y, z = v.unbind(-1)
    o = torch.zeros_like(x)
    return torch.stack((o, -z, y, z, o, -x, -y, x, o), dim=-1).reshape(*v.shape, 3)


def hat(xi: torch.Tensor) -> torch.Tensor:
    """(..., 6) twist -> (..., 4, 4) element of se(3)."""
    top = torch.cat((skew(xi[..., 3:]), xi[..., :3, None]), dim=-1)
    bottom = torch.zeros_like(top[..., :1, :])
    return torch.cat((top, bottom), dim=-2)


def _coefficients(theta2: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """A, B, C of the exponential as functions of theta^2, stable and differentiable everywhere."""
    small = theta2 < _TAYLOR_SWITCH
    t2 = torch.where(small, theta2, torch.zeros_like(theta2))
    # Horner form of the series in theta^2 up to theta^12.
    a_s = 1 - t2 / 6 * (1 - t2 / 20 * (1 - t2 / 42 * (1 - t2 / 72 * (1 - t2 / 110 * (1 - t2 / 156)))))
    b_s = 0.5 * (1 - t2 / 12 * (1 - t2 / 30 * (1 - t2 / 56 * (1 - t2 / 90 * (1 - t2 / 132 * (1 - t2 / 182))))))
    c_s = (1 - t2 / 20 * (1 - t2 / 42 * (1 - t2 / 72 * (1 - t2 / 110 * (1 - t2 / 156 * (1 - t2 / 210)))))) / 6

    # The large branch sees a safe argument, so its gradient stays finite where it is unused.
    theta = torch.sqrt(torch.where(small, torch.ones_like(theta2), theta2))
    sin = torch.sin(theta)
    half_sin = torch.sin(0.5 * theta)
    a_l = sin / theta
    b_l = 2 * half_sin * half_sin / (theta * theta)  # 1 - cos without cancellation
    c_l = (theta - sin) / (theta * theta * theta)
    return (
        torch.where(small, a_s, a_l),
        torch.where(small, b_s, b_l),
        torch.where(small, c_s, c_l),
    )


def exp_rt(xi: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """(..., 6) -> rotation (..., 3, 3) and translation (..., 3)."""
    rho, phi = xi[..., :3], xi[..., 3:]
    a, b, c = (k[..., None, None] for k in _coefficients((phi * phi).sum(-1)))
    phi_x = skew(phi)
    phi_x2 = phi_x @ phi_x
    eye = torch.eye(3, dtype=xi.dtype, device=xi.device)
    rot = eye + a * phi_x + b * phi_x2
    v = eye + b * phi_x + c * phi_x2
    return rot, (v @ rho[..., None])[..., 0]


def exp(xi: torch.Tensor) -> torch.Tensor:
    """Batched SE(3) exponential: (..., 6) twists -> (..., 4, 4) transforms."""
    rot, trans = exp_rt(xi)
    top = torch.cat((rot, trans[..., None]), dim=-1)
    bottom = torch.zeros_like(top[..., :1, :])
    bottom[..., 0, 3] = 1
    return torch.cat((top, bottom), dim=-2)


def transform_points(xi: torch.Tensor, points: torch.Tensor) -> torch.Tensor:
    """``Exp(xi) p`` for (..., 6) twists and (..., 3) points (broadcast), without matrices.

    ``R p = p + A phi x p + B phi x (phi x p)`` and ``V rho`` likewise, so the per-element work and
    memory are a few 3-vectors instead of a 4x4 matrix.
    """
    rho, phi = xi[..., :3], xi[..., 3:]
    a, b, c = (k[..., None] for k in _coefficients((phi * phi).sum(-1)))
    points, phi = torch.broadcast_tensors(points, phi)
    phi_p = torch.linalg.cross(phi, points)
    phi_rho = torch.linalg.cross(phi, rho)
    rotated = points + a * phi_p + b * torch.linalg.cross(phi, phi_p)
    translation = rho + b * phi_rho + c * torch.linalg.cross(phi, phi_rho)
    return rotated + translation


def apply(transform: torch.Tensor, points: torch.Tensor) -> torch.Tensor:
    """Apply (..., 4, 4) transforms to (..., 3) points."""
    return (transform[..., :3, :3] @ points[..., None])[..., 0] + transform[..., :3, 3]


def invert(transform: torch.Tensor) -> torch.Tensor:
    """Inverse of rigid (..., 4, 4) transforms: ``[R^T, -R^T t]``."""
    rot_t = transform[..., :3, :3].transpose(-1, -2)
    trans = -(rot_t @ transform[..., :3, 3:4])
    out = torch.cat((torch.cat((rot_t, trans), dim=-1), transform[..., 3:4, :]), dim=-2)
    return out


def _so3_log(rot: torch.Tensor) -> torch.Tensor:
    """Rotation vectors (angle in [0, pi]) of rotation matrices (..., 3, 3), float64."""
    from scipy.spatial.transform import Rotation

    flat = rot.detach().cpu().numpy().reshape(-1, 3, 3)
    vec = Rotation.from_matrix(flat).as_rotvec()  # robust near 0 and pi
    return torch.as_tensor(vec, dtype=rot.dtype, device=rot.device).reshape(*rot.shape[:-2], 3)


def _v_inverse_apply(phi: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
    """``V(phi)^-1 t`` with ``V^-1 = I - Phi/2 + D Phi^2``, ``D = (1 - theta sin / (2 (1 - cos))) / theta^2``."""
    theta2 = (phi * phi).sum(-1, keepdim=True)
    small = theta2 < 1e-4
    th2 = torch.where(small, torch.ones_like(theta2), theta2)
    th = torch.sqrt(th2)
    d_large = (1 - th * torch.sin(th) / (2 * (1 - torch.cos(th)))) / th2
    d_small = 1 / 12 + theta2 / 720 + theta2 * theta2 / 30240  # Taylor series of D
    d = torch.where(small, d_small, d_large)
    pt = torch.linalg.cross(phi, t)
    return t - 0.5 * pt + d * torch.linalg.cross(phi, pt)


def log_rt(rot: torch.Tensor, trans: torch.Tensor, phi: torch.Tensor | None = None) -> torch.Tensor:
    """Twist ``[rho, phi]`` with ``Exp(xi) = [R, t]``; ``phi`` may be given (an unwrapped angle)."""
    phi = _so3_log(rot) if phi is None else phi
    return torch.cat((_v_inverse_apply(phi, trans), phi), dim=-1)


def log(transform: torch.Tensor) -> torch.Tensor:
    """SE(3) logarithm of (..., 4, 4) rigid transforms -> (..., 6) twists, rotation angle <= pi."""
    return log_rt(transform[..., :3, :3], transform[..., :3, 3])


def unwrap_rotvecs(phi: torch.Tensor, dim: int = -2) -> torch.Tensor:
    """Rotation vectors along a time axis made continuous: at each step the equivalent vector
    ``phi (1 + 2 pi k / |phi|)`` closest to the previous one (angles may then exceed pi), so a
    body spinning past pi keeps a monotone twist sequence instead of jumping to -pi."""
    phi = phi.movedim(dim, 0).clone()
    for t in range(1, phi.shape[0]):
        cur, prev = phi[t], phi[t - 1]
        theta = cur.norm(dim=-1, keepdim=True)
        axis = cur / theta.clamp_min(1e-12)
        best, best_d = cur, (cur - prev).norm(dim=-1, keepdim=True)
        for k in (-2, -1, 1, 2):
            cand = axis * (theta + 2 * math.pi * k)
            d = (cand - prev).norm(dim=-1, keepdim=True)
            take = d < best_d
            best, best_d = torch.where(take, cand, best), torch.where(take, d, best_d)
        phi[t] = torch.where(theta > 1e-12, best, cur)
    return phi.movedim(0, dim)


def log_sequence(transforms: torch.Tensor, time_dim: int = 0) -> torch.Tensor:
    """Twist sequences of transform sequences (..., 4, 4) with time along ``time_dim``: the SE(3)
    log per frame with the rotation vector unwrapped over time (see ``unwrap_rotvecs``)."""
    transforms = torch.as_tensor(transforms, dtype=torch.float64)
    rot, trans = transforms[..., :3, :3], transforms[..., :3, 3]
    phi = unwrap_rotvecs(_so3_log(rot), dim=time_dim)
    return log_rt(rot, trans, phi)
