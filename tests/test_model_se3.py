"""SE(3) exponential: against float64 matrix_exp, gradients, group properties, small angles."""

from __future__ import annotations

import math

import pytest
import torch

from model import se3


def reference(xi: torch.Tensor) -> torch.Tensor:
    return torch.linalg.matrix_exp(se3.hat(xi.double()))


def twists_with_angle(n: int, angle: float, dtype=torch.float64, seed: int = 0) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    xi = torch.randn(n, 6, generator=g, dtype=torch.float64)
    xi[:, 3:] *= angle / xi[:, 3:].norm(dim=-1, keepdim=True)
    return xi.to(dtype)


@pytest.mark.parametrize("angle", [0.0, 1e-9, 1e-5, 1e-2, 0.3, 0.49, 0.51, 1.0, 2.0, math.pi, 5.0,
                                   2 * math.pi, 7.5, 12.0, 20.0])
def test_matches_matrix_exp_float64(angle):
    xi = twists_with_angle(64, angle)
    assert torch.allclose(se3.exp(xi), reference(xi), atol=1e-12 * max(1.0, angle), rtol=0)


@pytest.mark.parametrize("angle", [0.0, 1e-6, 0.1, 0.5, 1.0, math.pi, 2 * math.pi, 9.0, 15.0])
def test_float32_exact_to_rounding(angle):
    xi = twists_with_angle(256, angle)
    ref = reference(xi)
    ours = se3.exp(xi.float()).double()
    # float32 rounding of entries of size ~|rho| (1 + angle): a few ulps.
    scale = 1.0 + xi[:, :3].norm(dim=-1).max().item() * (1 + angle)
    assert (ours - ref).abs().max() < 8 * 2**-24 * scale


def test_transform_points_matches_matrix():
    xi = twists_with_angle(500, 2.5) * torch.tensor([3.0, 3, 3, 1, 1, 1], dtype=torch.float64)
    p = torch.randn(500, 3, dtype=torch.float64)
    assert torch.allclose(se3.transform_points(xi, p), se3.apply(reference(xi), p), atol=1e-12)
    rot, trans = se3.exp_rt(xi)
    assert torch.allclose(rot, reference(xi)[:, :3, :3], atol=1e-12)
    assert torch.allclose(trans, reference(xi)[:, :3, 3], atol=1e-12)


def test_identity_at_zero():
    zero = torch.zeros(3, 6, dtype=torch.float32)
    assert torch.equal(se3.exp(zero), torch.eye(4).expand(3, 4, 4))
    p = torch.randn(3, 3)
    assert torch.equal(se3.transform_points(zero, p), p)


def test_pure_translation():
    xi = torch.tensor([[1.0, -2.0, 0.5, 0.0, 0.0, 0.0]])
    t = se3.exp(xi)
    assert torch.equal(t[0, :3, :3], torch.eye(3)) and torch.equal(t[0, :3, 3], xi[0, :3])


def test_known_rotation_about_z():
    # A quarter turn about z with rho along z: the screw moves (1,0,0) to (0,1,2).
    xi = torch.tensor([[0.0, 0.0, 2.0, 0.0, 0.0, math.pi / 2]], dtype=torch.float64)
    out = se3.transform_points(xi, torch.tensor([[1.0, 0.0, 0.0]], dtype=torch.float64))
    assert torch.allclose(out, torch.tensor([[0.0, 1.0, 2.0]], dtype=torch.float64), atol=1e-15)


def test_inverse_and_composition():
    xi = twists_with_angle(100, 2.0)
    t = se3.exp(xi)
    eye = torch.eye(4, dtype=torch.float64).expand(100, 4, 4)
    assert torch.allclose(se3.exp(-xi) @ t, eye, atol=1e-12)
    assert torch.allclose(se3.invert(t), torch.linalg.inv(t), atol=1e-12)
    # One-parameter subgroup: Exp(a xi) Exp(b xi) = Exp((a + b) xi).
    assert torch.allclose(se3.exp(0.3 * xi) @ se3.exp(1.1 * xi), se3.exp(1.4 * xi), atol=1e-12)
    rot = t[:, :3, :3]
    assert torch.allclose(rot.transpose(1, 2) @ rot, torch.eye(3, dtype=torch.float64).expand(100, 3, 3), atol=1e-12)
    assert torch.allclose(torch.linalg.det(rot), torch.ones(100, dtype=torch.float64), atol=1e-12)


@pytest.mark.parametrize("angle", [0.0, 1e-7, 0.2, 0.5, 3.0, 7.0])
def test_gradcheck(angle):
    xi = twists_with_angle(4, angle).requires_grad_(True)
    p = torch.randn(4, 3, dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(se3.exp, (xi,))
    assert torch.autograd.gradcheck(se3.transform_points, (xi, p))


def test_gradient_finite_at_zero_and_matches_first_order():
    xi = torch.zeros(1, 6, dtype=torch.float64, requires_grad=True)
    p = torch.tensor([[1.0, 2.0, 3.0]], dtype=torch.float64)
    se3.transform_points(xi, p).sum().backward()
    # First order: sum(p + rho + phi x p); d/dphi sum(phi x p) = p x (1, 1, 1).
    expected = torch.tensor([[1.0, 1.0, 1.0, 2.0 - 3.0, 3.0 - 1.0, 1.0 - 2.0]], dtype=torch.float64)
    assert torch.allclose(xi.grad, expected)


def test_small_angle_float32_stable():
    # Near zero the rotation must deviate from I by exactly the first-order term.
    for angle in (1e-8, 1e-6, 1e-4, 1e-3):
        xi = twists_with_angle(32, angle, dtype=torch.float32)
        ref = reference(xi)
        assert torch.isfinite(se3.exp(xi)).all()
        assert (se3.exp(xi).double() - ref).abs().max() < 1e-6


def test_batched_shapes_and_broadcast():
    xi = torch.randn(2, 3, 5, 6)
    assert se3.exp(xi).shape == (2, 3, 5, 4, 4)
    p = torch.randn(2, 1, 5, 3)
    out = se3.transform_points(xi, p)
    assert out.shape == (2, 3, 5, 3)
    assert torch.allclose(out, se3.apply(se3.exp(xi), p.expand(2, 3, 5, 3)), atol=1e-5)
