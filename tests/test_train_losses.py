"""Each loss term on hand-made inputs with known values, masks and empty masks."""
import math

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from model import se3
from train import losses, objective


def test_masked_mean_empty_is_zero_with_graph():
    x = torch.ones(3, requires_grad=True)
    out = losses.masked_mean(x, torch.zeros(3, dtype=torch.bool))
    assert out.item() == 0.0
    out.backward()
    assert torch.equal(x.grad, torch.zeros(3))


def test_depth_loss_known_value_scale_invariance_and_masks():
    gt = torch.ones(1, 1, 2, 2)
    pred = torch.tensor([1.0, 1.0, 1.0, 3.0]).view(1, 1, 2, 2)
    valid = torch.ones_like(gt, dtype=torch.bool)
    # norm(pred) = pred / 1.5 -> errors 1/3, 1/3, 1/3, 1 -> mean 0.5
    assert losses.depth_loss(pred, gt, valid).item() == pytest.approx(0.5)
    assert losses.depth_loss(7.0 * gt, gt, valid).item() == pytest.approx(0.0, abs=1e-7)
    valid[0, 0, 1, 1] = False  # the outlier is invalid: the rest agree
    assert losses.depth_loss(pred, gt, valid).item() == pytest.approx(0.0, abs=1e-7)
    assert losses.depth_loss(pred, gt, torch.zeros_like(valid)).item() == 0.0


def test_matrix_to_quaternion_matches_scipy_and_sign_convention():
    rots = Rotation.random(64, random_state=0)
    rots = Rotation.concatenate([rots, Rotation.from_rotvec([[math.pi, 0, 0], [0, math.pi, 0], [0, 0, 0]])])
    q = losses.matrix_to_quaternion(torch.tensor(rots.as_matrix()))
    ref = rots.as_quat()  # xyzw
    ref = ref * np.where(ref[:, 3:] < 0, -1, 1)
    assert torch.all(q[:, 3] >= 0)
    # 180-degree rotations have w = 0 and both signs are the same rotation
    assert np.allclose(np.abs((q.numpy() * ref).sum(1)), 1.0, atol=1e-9)


def _poses(translations):
    c2w = torch.eye(4).repeat(1, len(translations), 1, 1)
    c2w[0, :, :3, 3] = torch.tensor(translations, dtype=torch.float32)
    return c2w


def test_camera_loss_known_values():
    k = torch.tensor([[100.0, 0, 50], [0, 100.0, 40], [0, 0, 1]]).repeat(1, 2, 1, 1)
    gt = _poses([[0, 0, 0], [1, 0, 0]])
    pred = _poses([[0, 0, 0], [2, 0, 0]])
    assert losses.camera_loss(gt, k, gt, k, 80, 100).item() == pytest.approx(0.0, abs=1e-7)
    # Twice the GT step: the median step ratio (0.5) aligns it exactly.
    assert losses.camera_loss(pred, k, gt, k, 80, 100).item() == pytest.approx(0.0, abs=1e-6)
    # Without alignment: |2 - 1| over 2 frames x 3 coordinates.
    assert losses.camera_loss(pred, k, gt, k, 80, 100, align_translation_scale=False).item() == pytest.approx(1 / 6)
    k2 = k.clone()
    k2[..., 0, 0] = 50.0  # fov_w: 2 atan(50/100) -> 2 atan(1)
    expect = (2 * math.atan(1.0) - 2 * math.atan(0.5)) / 2  # mean over (fov_h, fov_w)
    assert losses.camera_loss(gt, k2, gt, k, 80, 100).item() == pytest.approx(expect, rel=1e-5)


def test_camera_loss_is_relative_to_first_frame():
    k = torch.tensor([[100.0, 0, 50], [0, 100.0, 40], [0, 0, 1]]).repeat(1, 3, 1, 1)
    gt = _poses([[0, 0, 0], [1, 0, 0], [1, 1, 0]])
    shift = torch.eye(4)
    shift[:3, :3] = torch.tensor(Rotation.from_rotvec([0.3, -0.2, 0.1]).as_matrix(), dtype=torch.float32)
    shift[:3, 3] = torch.tensor([5.0, -2.0, 1.0])
    assert losses.camera_loss(shift @ gt, k, gt, k, 80, 100).item() == pytest.approx(0.0, abs=1e-5)


def test_scale_loss_known_value_and_mask():
    pts = torch.zeros(1, 2, 2, 3)
    pts[..., 0] = math.e  # every point at distance e -> (log e)^2 = 1
    assert losses.scale_loss(pts).item() == pytest.approx(1.0)
    pts[0, 0, 0] = torch.tensor([1.0, 0, 0])
    mask = torch.ones(1, 2, 2, dtype=torch.bool)
    mask[0, 1:] = False  # mean of (1, e) = (1 + e) / 2
    assert losses.scale_loss(pts, mask).item() == pytest.approx(math.log((1 + math.e) / 2) ** 2)
    assert losses.scale_loss(pts, torch.zeros_like(mask)).item() == 0.0


def test_dense_point_loss_known_values():
    gt = torch.zeros(1, 2, 1, 2, 3)
    pred = torch.zeros(1, 2, 1, 2, 3)
    gt[0, 1, 0, 0] = torch.tensor([1.0, 0, 0])  # fg pixel moves by x=1, prediction stays
    pred[0, 1, 0, 1] = torch.tensor([0, 2.0, 0])  # bg pixel predicted to move by y=2
    gt[0, :, 0, 1] += 5.0  # a static offset is not a displacement
    fg = torch.tensor([[[True, False]]])
    l_fg, l_bg = losses.dense_point_loss(pred, gt, fg, ~fg)
    assert l_fg.item() == pytest.approx(1 / 3)  # mean squared coordinate error
    assert l_bg.item() == pytest.approx(4 / 3)
    l_fg, l_bg = losses.dense_point_loss(pred, gt, fg, ~fg, kind="l2")
    assert (l_fg.item(), l_bg.item()) == pytest.approx((1.0, 2.0))
    none = torch.zeros_like(fg)
    l_fg, l_bg = losses.dense_point_loss(pred, gt, none, none)
    assert (l_fg.item(), l_bg.item()) == (0.0, 0.0)


def test_sparse_point_loss_samples_nearest_pixel_and_masks():
    pred = torch.zeros(1, 2, 3, 3, 3)
    pred[0, 1, 1, 1] = torch.tensor([0.0, 0, 3.0])  # displacement at pixel (u=1, v=1)
    uv = torch.tensor([[[1.2, 0.7], [0.0, 0.0]]])  # rounds to (1, 1); second at (0, 0)
    xyz = torch.zeros(1, 2, 2, 3)
    xyz[0, 1, 0] = torch.tensor([0.0, 0, 1.0])  # GT displacement z=1 -> error 2 in z
    valid = torch.ones(1, 2, 2, dtype=torch.bool)
    # (4/3 + 0) / 2 valid (track, frame) pairs of frames 1..S-1
    assert losses.sparse_point_loss(pred, uv, xyz, valid).item() == pytest.approx(2 / 3)
    valid[0, 1, 1] = False
    assert losses.sparse_point_loss(pred, uv, xyz, valid).item() == pytest.approx(4 / 3)
    valid[0, 0, 0] = False  # not valid at the source frame: dropped
    assert losses.sparse_point_loss(pred, uv, xyz, valid).item() == 0.0


def test_entropy_loss_known_values():
    w = torch.full((1, 1, 2, 4), 0.25)
    w[0, 0, 1] = torch.tensor([1.0, 0, 0, 0])
    assert losses.entropy_loss(w).item() == pytest.approx(math.log(4) / 2, rel=1e-6)
    mask = torch.tensor([[[False, True]]])
    assert losses.entropy_loss(w, mask).item() == pytest.approx(0.0, abs=1e-6)
    assert losses.entropy_loss(w, torch.zeros_like(mask)).item() == 0.0


def test_pseudo_background_loss_known_value():
    w = torch.zeros(1, 2, 2, 3)
    w[0, 0, 0] = torch.tensor([0.9, 0.1, 0.0])
    w[0, 0, 1] = torch.tensor([0.8, 0.2, 0.0])
    w[0, 1, 0] = torch.tensor([0.7, 0.3, 0.0])
    w[0, 1, 1] = torch.tensor([0.4, 0.6, 0.0])  # argmax 1 != mode 0: penalise W_0 = 0.4
    assert losses.pseudo_background_loss(w).item() == pytest.approx(0.16 / 4)
    mask = torch.ones(1, 2, 2, dtype=torch.bool)
    mask[0, 1, 1] = False
    assert losses.pseudo_background_loss(w, mask).item() == 0.0
    # The mode is taken over the mask: with only base-1 pixels, base 1 is the pseudo background.
    mask = torch.zeros(1, 2, 2, dtype=torch.bool)
    mask[0, 1, 1] = True
    assert losses.pseudo_background_loss(w, mask).item() == 0.0


def test_singularity_loss_translation_of_dense_se3():
    twists = torch.zeros(1, 2, 2, 6)
    twists[0, 1, 0] = torch.tensor([1.0, 0, 0, 0, 0, 0.5])  # rotation about z with translation
    twists[0, 1, 1] = torch.tensor([0.0, 2.0, 0, 0, 0, 0])
    weights = torch.tensor([[[[1.0, 0.0], [0.0, 1.0]]]])  # (1,1,2,2): pixel 0 -> base 0, 1 -> base 1
    expect = torch.zeros(1, 2, 1, 2, 3)
    expect[0, 1, 0, 0] = se3.exp(twists[0, 1, 0])[:3, 3]
    expect[0, 1, 0, 1] = torch.tensor([0.0, 2.0, 0])
    pred_t = losses.dense_translation(weights, twists)
    assert torch.allclose(pred_t, expect, atol=1e-6)
    mask = torch.ones(1, 1, 2, dtype=torch.bool)
    assert losses.singularity_loss(weights, twists, expect, mask).item() == pytest.approx(0.0, abs=1e-10)
    off = expect.clone()
    off[0, 1, 0, 1, 1] += 3.0  # one coordinate off by 3 at one of 4 (frame, pixel) pairs
    assert losses.singularity_loss(weights, twists, off, mask).item() == pytest.approx(9 / 3 / 4)
    assert losses.singularity_loss(weights, twists, off, torch.zeros_like(mask)).item() == 0.0


def test_objective_weights_terms():
    b, s, h, w, n = 1, 2, 2, 2, 2
    out = {"weights": torch.full((b, h, w, n), 0.5), "twists": torch.zeros(b, s, n, 6),
           "tracks": torch.zeros(b, s, h, w, 3), "depth": torch.ones(b, s, h, w)}
    gt_tracks = torch.zeros(b, s, h, w, 3)
    gt_tracks[0, 1, 0, 0, 0] = 1.0
    fg = torch.zeros(b, h, w, dtype=torch.bool)
    fg[0, 0, 0] = True
    tg = {"depth": torch.ones(b, s, h, w), "valid": torch.ones(b, s, h, w, dtype=torch.bool),
          "has_dense": torch.tensor([True]), "has_tracks": torch.tensor([False]), "tracks": gt_tracks,
          "fg": fg, "bg": ~fg, "translations": torch.zeros(b, s, h, w, 3)}
    weights = {"lambda_geo": 1.0, "lambda_point": 1.0, "lambda_base": 1.0, "depth": 0.0, "camera": 0.0, "scale": 0.0,
               "dense": 10.0, "alpha": 0.5, "sparse": 0.0, "entropy": 2.0, "pseudo": 0.0, "singular": 0.0,
               "point_error": "mse"}
    total, terms = objective.compute(out, tg, weights)
    ent = 2 * math.log(2)  # fg mean + bg mean, uniform over 2 bases
    assert terms["dense_fg"].item() == pytest.approx(1 / 3)
    assert terms["entropy"].item() == pytest.approx(ent, rel=1e-6)
    assert total.item() == pytest.approx(10 * (1 / 3) + 2 * ent, rel=1e-6)
    assert "singular" not in terms and "depth" not in terms
