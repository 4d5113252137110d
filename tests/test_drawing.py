"""common.drawing, the one drawing module of inspect, visualise and predict: known pixels, and the
pictures of all three on small fixed inputs equal to those recorded before the module existed
(main at 13e1606: pipeline/inspect.py, train/visualise.py, model/predict.py drawing on their own)."""
from __future__ import annotations

import hashlib

import numpy as np

from model import export, predict
from common import drawing
from pipeline import inspect
from common.drawing import grid_pixels, project_frames
from train import visualise

# sha256 (first 16 hex digits) of dtype, shape and bytes of each picture, written by the code
# before the drawing module; the inputs are below.
RECORDED = {
    "inspect_sparse": "0ab80d06b974e151",
    "inspect_dense": "e3e16dece0f19009",
    "visualise_gt": "f1739fb79cc4c9b1",
    "visualise_nogt": "167919a513bef4b4",
    "predict_video": "2d7b588ffa4c1c2c",
    "predict_video_tail8": "b3841460c86662ce",
    "predict_pca": "a7b7aed780cfcb91",
    "predict_labels": "3e199c809552262a",
    "grid_indices": "c8e60684e663a24c",
    "ply": "60aaa13f32fc8146",
}

S, H, W = 4, 24, 32


def _rot(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def cameras():
    c2w = np.stack([np.eye(4)] * S)
    for t in range(S):
        c2w[t, :3, :3] = _rot(0.05 * t)
        c2w[t, :3, 3] = (0.1 * t, -0.03 * t, 0.02 * t)
    k = np.stack([np.array([[30.0, 0, 15.5], [0, 29.0, 11.5], [0, 0, 1]])] * S)
    return c2w, k


def world_tracks(rng, n):
    """(S, n, 3) points in front, drifting; a few behind the camera at frame 2, one NaN."""
    p0 = np.stack([rng.uniform(-1, 1, n), rng.uniform(-0.8, 0.8, n), rng.uniform(2, 4, n)], 1)
    vel = rng.normal(0, 0.05, (n, 3))
    tr = p0[None] + np.arange(S)[:, None, None] * vel[None]
    tr[2, :3, 2] = -1.0
    tr[1, 3] = np.nan
    return tr


def sample_sparse():
    rng = np.random.default_rng(11)
    c2w, k = cameras()
    depth = rng.uniform(1, 5, (S, H, W)).astype(np.float32)
    depth[:, :3, :5] = 0
    return {"rgb": rng.integers(0, 256, (S, H, W, 3), dtype=np.uint8), "depth": depth,
            "cam2world": c2w.astype(np.float32), "intrinsics": k.astype(np.float32),
            "meta": {"motion": "sparse_tracks"}, "track_xyz": world_tracks(rng, 20).astype(np.float32),
            "instance_map": rng.integers(0, 4, (H, W)).astype(np.int32)}


def sample_dense():
    rng = np.random.default_rng(12)
    c2w, k = cameras()
    depth = rng.uniform(1, 5, (S, H, W)).astype(np.float32)
    depth[0, 5:9, 6:12] = 0
    se3 = np.stack([np.stack([np.eye(4)] * 3)] * S)
    for t in range(S):
        se3[t, 1, :3, 3] = (0.05 * t, 0, 0)
        se3[t, 2, :3, :3] = _rot(-0.1 * t)
    ids = np.zeros((H, W), np.int32)
    ids[4:14, 4:16], ids[10:20, 18:30] = 1, 2
    return {"rgb": rng.integers(0, 256, (S, H, W, 3), dtype=np.uint8), "depth": depth,
            "cam2world": c2w.astype(np.float32), "intrinsics": k.astype(np.float32),
            "meta": {"motion": "dense_rigid"}, "instance_map": ids, "instance_se3": se3.astype(np.float32)}


def snapshot(with_gt=True):
    rng = np.random.default_rng(13)
    c2w, k = cameras()
    return {"image0": rng.uniform(0, 1, (H, W, 3)).astype(np.float32),
            "image_last": rng.uniform(0, 1, (H, W, 3)).astype(np.float32),
            "labels": rng.integers(0, 5, (H, W)), "num_bases": 6,
            "pred": world_tracks(rng, 16).astype(np.float32),
            "gt": world_tracks(rng, 16).astype(np.float32) if with_gt else None,
            "intrinsics": k.astype(np.float32), "cam2world": c2w.astype(np.float32)}


def prediction():
    """images (S,H,W,3), tracks (S,H,W,3), cam2world, intrinsics, weights (H,W,N), labels (H,W)."""
    rng = np.random.default_rng(14)
    c2w, k = cameras()
    uv = np.stack(np.meshgrid(np.arange(W), np.arange(H)), -1).astype(np.float64)
    z = rng.uniform(2, 4, (H, W))
    p0 = np.concatenate([(uv - k[0, :2, 2]) / np.diag(k[0])[:2] * z[..., None], z[..., None]], -1)
    vel = rng.normal(0, 0.03, (H, W, 3))
    tracks = p0[None] + np.arange(S)[:, None, None, None] * vel[None]
    tracks[3, 0, 0] = np.nan
    tracks[2, 5, 5, 2] = -0.5
    return (rng.integers(0, 256, (S, H, W, 3), dtype=np.uint8), tracks.astype(np.float32),
            c2w.astype(np.float32), k.astype(np.float32),
            rng.random((H, W, 5)).astype(np.float32), rng.integers(0, 6, (H, W)))


def digest(*arrays) -> str:
    h = hashlib.sha256()
    for a in arrays:
        a = np.ascontiguousarray(a)
        h.update(str((a.dtype.str, a.shape)).encode())
        h.update(a.tobytes())
    return h.hexdigest()[:16]


def _pictures(tmp_path) -> dict[str, str]:
    images, tracks, c2w, k, weights, labels = prediction()
    export.write_ply(tmp_path / "a.ply", tracks[1].reshape(-1, 3), images[0].reshape(-1, 3))
    return {
        "inspect_sparse": digest(inspect.render_sample(sample_sparse(), 3)),
        "inspect_dense": digest(inspect.render_sample(sample_dense(), 4)),
        "visualise_gt": digest(*visualise.render(snapshot(True)).values()),
        "visualise_nogt": digest(*visualise.render(snapshot(False), min_side=64).values()),
        "predict_video": digest(*predict.track_frames(images, tracks, c2w, k, 40, 2)),
        "predict_video_tail8": digest(*predict.track_frames(images, tracks, c2w, k, 400, 8)),
        "predict_pca": digest(drawing.pca_colours(weights)),
        "predict_labels": digest(drawing.label_colours(labels)),
        "grid_indices": digest(drawing.grid_indices(H, W, 40)),
        "ply": digest(np.frombuffer((tmp_path / "a.ply").read_bytes(), np.uint8)),
    }


def test_pictures_equal_those_recorded_before_the_drawing_module(tmp_path):
    assert _pictures(tmp_path) == RECORDED


def test_the_recorded_pictures_show_tracks():
    """The fixed inputs exercise the drawing: tracks change the frames, and a gap changes them again."""
    sample = sample_sparse()
    plain = inspect.render_sample({**sample, "meta": {"motion": "none"}}, 3)
    drawn = inspect.render_sample(sample, 3)
    assert (plain != drawn).any(-1).sum() > 100
    images, tracks, c2w, k, _, _ = prediction()
    left = list(predict.track_frames(images, tracks, c2w, k, 40, 2))[2][:, :W]
    assert (left != images[2]).any(-1).sum() > 40


def _rotation(rng):
    q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    return q * np.sign(np.linalg.det(q))


def test_project_lands_at_known_pixels():
    k = np.array([[100.0, 0, 20], [0, 100.0, 10], [0, 0, 1]])
    c2w = np.stack([np.eye(4)] * 3)
    c2w[1, :3, 3] = (1.0, 0.0, 0.0)  # frame 1: the camera moved 1 to the right
    rng = np.random.default_rng(0)
    c2w[2, :3, :3], c2w[2, :3, 3] = _rotation(rng), rng.normal(size=3)
    # frame 2: a point 4 in front of camera 2, 0.2 right and 0.1 down of its axis
    world2 = c2w[2, :3, :3] @ np.array([0.2, 0.1, 4.0]) + c2w[2, :3, 3]
    points = np.array([[[1.0, 0.5, 5.0]], [[1.0, 0.5, 5.0]], [world2]])  # (S=3, n=1, 3)
    uv, z = project_frames(points, c2w, np.stack([k] * 3))
    np.testing.assert_allclose(uv[:, 0], [[40.0, 20.0], [20.0, 20.0], [25.0, 12.5]], atol=1e-9)
    np.testing.assert_allclose(z[:, 0], [5.0, 5.0, 4.0], atol=1e-9)


def test_grid_pixels_keep_valid_only():
    valid = np.ones((30, 40), bool)
    valid[:, :20] = False
    rows, cols = grid_pixels(valid, 64)
    assert rows.size == 32 and (cols >= 20).all() and (rows > 0).all() and (rows < 29).all()



def test_draw_tracks_cuts_or_joins_gaps():
    black = np.zeros((20, 20, 3), np.uint8)
    uv = np.array([[[2.0, 5.0]], [[10.0, 5.0]], [[16.0, 5.0]], [[16.0, 15.0]]])  # (T=4, n=1, 2)
    ok = np.array([[True], [True], [False], [True]])
    cut = drawing.draw_tracks(black, uv, ok, (255, 0, 0), radius=1, shift=0)
    assert cut[5, 3:10, 0].min() > 100 and cut[5, 12:16, 0].max() == 0  # 0-1 drawn, 1-2 not
    assert cut[15, 16, 0] > 100 and cut[10, 16, 0] == 0  # a dot at the head, no segment 2-3
    joined = drawing.draw_tracks(black, uv, ok, (0, 255, 0), radius=1, shift=0, join_gaps=True)
    assert joined[10, 13, 1] > 0 and joined[5, 14, 1] == 0  # 1 joined straight to 3
    ok[-1] = False
    assert drawing.draw_tracks(black, uv, ok, (0, 0, 255), radius=1, shift=0)[15, 16].max() == 0  # no head
    headed = drawing.draw_tracks(black, uv, ok, np.array([[0, 0, 255]]), radius=1, shift=0, join_gaps=True)
    assert headed[5, 10, 2] > 100  # join: the head is the last existing point
    assert black.max() == 0


def test_splat_nearest_point_wins():
    k = np.array([[10.0, 0, 2], [0, 10.0, 2], [0, 0, 1]])
    points = np.array([[0.0, 0.0, 2.0], [0.0, 0.0, 1.0], [0.1, 0.0, 1.0], [0.0, 0.0, -1.0], [np.nan, 0, 1]])
    colours = np.array([[1, 1, 1], [2, 2, 2], [3, 3, 3], [4, 4, 4], [5, 5, 5]], np.uint8)
    canvas = drawing.splat(points, colours, np.eye(4), k, (5, 5))
    assert canvas[2, 2].tolist() == [2, 2, 2] and canvas[2, 3].tolist() == [3, 3, 3]
    assert (canvas.reshape(-1, 3).sum(1) > 0).sum() == 2  # behind the camera and NaN: not drawn


def test_label_colours_and_grids():
    labels = np.array([[0, 1], [2, 1]])
    col = drawing.label_colours(labels, seed=7, low=60, high=255, background=40)
    assert col[0, 0].tolist() == [40, 40, 40] and (col[0, 1] == col[1, 1]).all() and col[1, 0].min() >= 60
    idx = drawing.grid_indices(30, 40, 12)
    assert idx.size == 12 and (np.diff(idx) > 0).all()
    assert drawing.pca_colours(np.random.default_rng(0).random((4, 5, 2))).shape == (4, 5, 3)
