"""Closed-form SE(3) exponential for twists ``xi = [rho, phi]`` (translation first).

``Exp(xi) = [[R, V rho], [0, 1]]`` with ``R = I + A Phi + B Phi^2`` and ``V = I + B Phi + C Phi^2``,
``Phi = [phi]_x``, ``theta = |phi|``, ``A = sin(theta)/theta``, ``B = (1 - cos(theta))/theta^2``,
``C = (theta - sin(theta))/theta^3``.

The coefficients are computed from ``theta^2`` with a Taylor branch below ``theta = 0.5`` (exact to
float64 rounding there, and no 0/0 or sqrt(0) in either the value or the gradient) and the closed
form above it, so the map is accurate from 0 to any angle. ``transform_points`` applies the motion
to points through cross products, never forming 3x3 or 4x4 matrices (the memory-light path for
dense per-pixel motion).
"""

from __future__ import annotations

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
