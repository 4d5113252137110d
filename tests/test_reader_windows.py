"""The shared window module: window planning, options from config, sparse depth splatting."""
import numpy as np
import pytest

from pipeline import geometry as geo
from pipeline.windows import WindowOptions, plan_windows, sparse_depth


def starts(windows):
    return [(int(w[0]), len(w), int(np.diff(w).max()) if len(w) > 1 else 0) for w in windows]


def test_window_length_stride_overlap_and_frame_stride():
    assert starts(plan_windows(10, WindowOptions(window_length=4))) == [(0, 4, 1), (4, 4, 1)]
    assert starts(plan_windows(10, WindowOptions(window_length=4, window_stride=2))) == [(0, 4, 1), (2, 4, 1), (4, 4, 1), (6, 4, 1)]
    # frame stride 2: a window spans 7 source frames; windows do not overlap by default
    assert starts(plan_windows(20, WindowOptions(window_length=4, frame_stride=2))) == [(0, 4, 2), (8, 4, 2)]
    # shorter than one window: one short window if long enough, else none
    assert starts(plan_windows(5, WindowOptions(window_length=8, min_window_frames=3))) == [(0, 5, 1)]
    assert plan_windows(2, WindowOptions(window_length=8, min_window_frames=3)) == []
    assert starts(plan_windows(6, WindowOptions(window_length=None))) == [(0, 6, 1)]


def test_options_from_config_sections_and_unknown_keys():
    cfg = {"resolution": {"long_side": 224, "multiple": 14}, "window": {"window_length": 12, "frame_stride": 2},
           "filters": {"min_valid_points": 5}, "alignment": {"mode": "fit"}}
    opts = WindowOptions.from_config(cfg, min_valid_points=10000)
    assert (opts.long_side, opts.window_length, opts.frame_stride, opts.min_valid_points) == (224, 12, 2, 5)
    assert opts.alignment.mode == "fit"
    assert WindowOptions.from_config({}, min_valid_points=10000).min_valid_points == 10000
    with pytest.raises(ValueError, match="unknown window/filter settings"):
        WindowOptions.from_config({"filters": {"min_points": 3}})
    with pytest.raises(ValueError, match="alignment.mode"):
        WindowOptions.from_config({"alignment": {"mode": "guess"}})


def test_sparse_depth_keeps_the_nearest_point_per_pixel():
    k = np.array([[10.0, 0, 4.5], [0, 10.0, 4.5], [0, 0, 1]])
    pts = np.array([[[0.0, 0.0, 2.0], [0.0, 0.0, 1.0], [0.2, 0.0, 2.0], [0.0, 0.0, -1.0]]])
    valid = np.array([[True, True, True, True]])
    d = sparse_depth(pts, valid, k[None], np.eye(4)[None], (10, 10))
    assert d[0, 4, 4] == 0  # (4.5, 4.5) rounds up to pixel (5, 5)
    assert d[0, 5, 5] == pytest.approx(1.0) and d[0, 5, 6] == pytest.approx(2.0)
    assert (d > 0).sum() == 2  # the point behind the camera is dropped
    uv, _ = geo.project(pts[0, :3], k)
    assert np.allclose(uv[2], [5.5, 4.5])
