"""The transform tree shared by the recording readers: chains, interpolation, drops, errors."""
import numpy as np
import pytest
from scipy.spatial.transform import Rotation, Slerp

from common import geometry as geo
from pipeline.sources.base import SceneError
from pipeline.sources.tf_tree import TfTree
from pipeline.sources.time_chunks import plan_chunks
from pipeline.sources import build_source

MS = 1_000_000


def pose(rotvec, t):
    return geo.se3(Rotation.from_rotvec(rotvec).as_matrix(), t)


def test_slerp_and_lerp_of_a_dynamic_edge_match_scipy():
    tree = TfTree()
    a, b = pose([0.3, -1.0, 0.5], [0, 0, 0]), pose([-0.8, 0.2, 1.1], [1.0, 2.0, -3.0])
    tree.add("world", "cam", 0, a)
    tree.add("world", "cam", 40 * MS, b)
    t = np.array([0, 10 * MS, 25 * MS, 40 * MS])
    got, ok, drops = tree.lookup("world", "cam", t, tol_ns=20 * MS)
    assert ok.all() and drops == {"outside_tf_range": 0, "tf_gap": 0}
    want = Slerp([0, 40], Rotation.from_matrix(np.stack([a[:3, :3], b[:3, :3]])))(t / MS).as_matrix()
    np.testing.assert_allclose(got[:, :3, :3], want, atol=1e-12)
    np.testing.assert_allclose(got[:, :3, 3], (t / (40 * MS))[:, None] * b[:3, 3], atol=1e-12)


def test_chain_up_and_down_through_a_common_ancestor():
    tree = TfTree()
    m_o, o_b, b_c, b_l = (pose(np.random.default_rng(i).normal(size=3), np.random.default_rng(i + 9).normal(size=3))
                          for i in range(4))
    tree.add("map", "odom", 0, m_o, static=True)
    tree.add("odom", "base", 5, o_b)
    tree.add("base", "cam", 0, b_c, static=True)
    tree.add("base", "lidar", 0, b_l, static=True)
    got, ok, _ = tree.lookup("map", "cam", [5], 0)
    np.testing.assert_allclose(got[0], m_o @ o_b @ b_c, atol=1e-12)
    got, ok, _ = tree.lookup("lidar", "cam", [5], 0)  # the world is in another branch
    np.testing.assert_allclose(got[0], np.linalg.inv(b_l) @ b_c, atol=1e-12)
    assert tree.root("cam") == "map"


def test_drops_outside_the_range_and_in_gaps_never_extrapolated():
    tree = TfTree()
    for s in (0, 10, 20, 100, 110):
        tree.add("world", "cam", s * MS, pose([0, 0, s / 100], [s, 0, 0]))
    t = np.array([-1, 5, 30, 60, 95, 110, 111]) * MS
    _, ok, drops = tree.lookup("world", "cam", t, tol_ns=10 * MS)
    np.testing.assert_array_equal(ok, [False, True, True, False, True, True, False])
    assert drops == {"outside_tf_range": 2, "tf_gap": 1}


def test_tree_errors():
    tree = TfTree()
    tree.add("map", "base", 0, np.eye(4), static=True)
    tree.add("rig", "cam", 0, np.eye(4), static=True)
    with pytest.raises(SceneError, match="no transform path from 'map' to 'cam'"):
        tree.lookup("map", "cam", [0], 0)
    with pytest.raises(SceneError, match="frame 'cam' has two parents"):
        tree.add("base", "cam", 0, np.eye(4))
    with pytest.raises(SceneError, match="invalid quaternion"):
        from pipeline.sources.tf_tree import pose_matrix

        pose_matrix([0, 0, 0], [0, 0, 0, 0])


def test_time_chunks_hold_whole_windows():
    period = 33_333_333
    window = build_source("rosbag", root="/unused", window_length=8, frame_stride=1, window_stride=None).options
    chunks = plan_chunks(0, 95 * period, 96, window, 2)
    stamps = np.arange(96) * period + np.random.default_rng(0).integers(-3_000_000, 3_000_000, 96)
    counts = [int(((stamps >= a) & (stamps < b)).sum()) for a, b in chunks]
    assert counts == [16] * 6
    assert plan_chunks(0, 10, 5, window, None) == [(0, 11)]
