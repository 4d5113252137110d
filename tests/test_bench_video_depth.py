"""Video depth (MonST3R protocol): readers on the datasets' bytes, frame selection, caps, scoring."""

import numpy as np
import pytest

from train.benchmarks import video_depth_data as vd
from train.metrics.depth import lower_median

from .video_depth_files import quantised, write_dpt, write_sequence


def _ramp(h, w, lo, hi, t=0):
    return np.linspace(lo, hi, h * w).reshape(h, w) + 0.1 * t


def test_sintel_dpt_round_trip_and_bad_tag(tmp_path):
    d = _ramp(5, 7, 0.5, 90.0).astype(np.float32)
    write_dpt(tmp_path / "a.dpt", d)
    got = vd.read_sintel_depth(tmp_path / "a.dpt")
    assert got.dtype == np.float32 and got.shape == (5, 7) and np.array_equal(got, d)
    raw = bytearray((tmp_path / "a.dpt").read_bytes())
    (tmp_path / "t.dpt").write_bytes(bytes(raw[:-4]))
    with pytest.raises(ValueError, match="holds"):
        vd.read_sintel_depth(tmp_path / "t.dpt")
    raw[0:4] = np.float32(1.0).tobytes()
    (tmp_path / "b.dpt").write_bytes(bytes(raw))
    with pytest.raises(ValueError, match="tag"):
        vd.read_sintel_depth(tmp_path / "b.dpt")


@pytest.mark.parametrize("subset,factor", [("bonn", 5000.0), ("kitti", 256.0)])
def test_png_depth_scale_and_invalid(tmp_path, subset, factor):
    d = np.array([[0.0, 1.0, 2.5], [10.0, 0.0, 12.0]])
    (p,) = write_sequence(tmp_path, subset, "balloon2" if subset == "bonn" else "2011_09_26_drive_0002_sync_02", [d])
    got = vd.read_gt(subset, p)
    assert got.dtype == np.float64
    assert np.array_equal(got, quantised(d, subset))
    assert got[0, 0] == -1.0 and got[1, 2] == pytest.approx(12.0, abs=1 / factor)
    import cv2

    cv2.imwrite(str(tmp_path / "x8.png"), np.full((2, 2), 7, np.uint8))
    with pytest.raises(ValueError, match="16-bit"):
        vd.read_gt(subset, tmp_path / "x8.png")
    (tmp_path / "junk.png").write_bytes(b"not a png")
    with pytest.raises(ValueError, match="decodable"):
        vd.read_gt(subset, tmp_path / "junk.png")


def test_expected_sequence_lists():
    assert len(vd.sequences("sintel")) == 23 and len(vd.sequences("sintel", "pose14")) == 14
    assert set(vd.sequences("sintel", "pose14")) < set(vd.sequences("sintel"))
    assert vd.sequences("bonn") == ("balloon2", "crowd2", "crowd3", "person_tracking2", "synchronous")
    kitti = vd.sequences("kitti")
    assert len(kitti) == 13 and kitti[0] == "2011_09_26_drive_0002_sync_02"
    with pytest.raises(ValueError):
        vd.sequences("nyu")


def test_bonn_raw_folder_takes_frames_30_to_140(tmp_path):
    depths = [np.full((2, 3), 1.0 + i / 100) for i in range(150)]
    write_sequence(tmp_path, "bonn", "crowd2", depths, prepared=False)
    files = vd.gt_frames(tmp_path, "bonn", "crowd2")
    assert len(files) == 110
    assert vd.read_gt("bonn", files[0])[0, 0] == pytest.approx(1.30)
    assert vd.read_gt("bonn", files[-1])[0, 0] == pytest.approx(2.39)
    short = [np.ones((2, 3))] * 100
    write_sequence(tmp_path, "bonn", "crowd3", short, prepared=False)
    with pytest.raises(ValueError, match="140"):
        vd.gt_frames(tmp_path, "bonn", "crowd3")


def test_kitti_first_110_annotated_frames(tmp_path):
    name = "2011_09_29_drive_0026_sync_02"
    write_sequence(tmp_path, "kitti", name, [np.full((2, 3), 5.0 + i) for i in range(120)], prepared=False)
    files = vd.gt_frames(tmp_path, "kitti", name)
    assert len(files) == 110 and files[0].name == "0000000005.png" and files[-1].name == "0000000114.png"
    with pytest.raises(FileNotFoundError):
        vd.gt_frames(tmp_path, "kitti", "2011_09_26_drive_0005_sync_02")


def test_lower_median_is_torchs():
    import torch

    x = np.array([4.0, 1.0, 3.0, 2.0])
    assert lower_median(x) == 2.0 == torch.median(torch.from_numpy(x)).item()


@pytest.mark.parametrize("subset", ["sintel", "bonn", "kitti"])
@pytest.mark.parametrize("alignment", ["scale&shift", "median", "scale"])
def test_oracle_scores_perfectly(tmp_path, subset, alignment):
    h, w = 8, 12
    gts = [np.fromfunction(lambda y, x: 2.0 + 0.5 * x + 0.25 * y + t, (h, w)) for t in range(3)]
    files = write_sequence(tmp_path, subset, vd.sequences(subset)[0], gts)
    assert vd.gt_frames(tmp_path, subset, vd.sequences(subset)[0]) == files
    pred = 0.5 * np.stack([quantised(g, subset) for g in gts])
    m = vd.score_sequence(pred, files, subset, alignment)
    assert m["valid_pixels"] == 3 * h * w
    # LAD-Adam ends within ~lr of the exact fit
    assert m["abs_rel"] == pytest.approx(0.0, abs=1e-4) and m["delta_1"] == 1.0


def test_prediction_resized_per_frame_in_sorted_frame_order(tmp_path):
    # frame t is constant c_t in GT; the half-resolution prediction 0.5 c_t stays constant under
    # cubic upsampling, so only a frame-order mistake or a missed resize could make it imperfect
    c = [3.0, 9.0, 5.0]
    files = write_sequence(tmp_path, "sintel", "alley_1", [np.full((6, 10), v) for v in c])
    pred = np.stack([np.full((3, 5), 0.5 * v, np.float32) for v in c])
    m = vd.score_sequence(pred, files, "sintel", "median")
    assert m["valid_pixels"] == 180 and m["abs_rel"] == pytest.approx(0.0, abs=1e-7)
    shuffled = vd.score_sequence(pred[::-1].copy(), files, "sintel", "median")
    assert shuffled["abs_rel"] > 0.1


def test_caps_per_subset(tmp_path):
    # Sintel: gt < 70 and the aligned prediction clipped at 70; KITTI: gt > 0 only. (Bonn's cap of
    # 70 m cannot bind: its 16-bit PNG / 5000 tops out at 13.1 m; its 0 -> invalid is checked.)
    gt = np.array([[10.0, 80.0, 0.0, 50.0]])
    pred = np.array([[[10.0, 80.0, 3.0, 100.0]]], np.float32)
    for subset, valid, abs_rel in [("sintel", 2, (0 + 20 / 50) / 2), ("kitti", 3, (0 + 0 + 1) / 3)]:
        files = write_sequence(tmp_path / subset, subset, vd.sequences(subset)[0], [gt])
        m = vd.score_sequence(pred, files, subset, "none")
        assert m["valid_pixels"] == valid, subset
        assert m["abs_rel"] == pytest.approx(abs_rel, abs=1e-3), subset
    files = write_sequence(tmp_path / "bonn", "bonn", "balloon2", [np.array([[10.0, 13.0, 0.0, 12.0]])])
    m = vd.score_sequence(np.array([[[10.0, 13.0, 3.0, 24.0]]], np.float32), files, "bonn", "none")
    assert m["valid_pixels"] == 3 and m["abs_rel"] == pytest.approx(1 / 3)


def test_wrong_frame_count_and_nan_are_reasons(tmp_path):
    files = write_sequence(tmp_path, "sintel", "alley_1", [np.ones((2, 2))] * 3)
    with pytest.raises(ValueError, match="one map per GT frame"):
        vd.score_sequence(np.ones((2, 2, 2), np.float32), files, "sintel")
    bad = np.ones((3, 2, 2), np.float32)
    bad[1, 0, 0] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        vd.score_sequence(bad, files, "sintel")
