"""`dataset=movi_f` end to end on the genuine TFDS fixture: the same shards as raw Kubric gives.

The fixture's frames carry no later segmentation in the sample, so consistency is checked the
way any user could: tracks of frame-0 pixels, projected into later frames with the stored
cameras, land on the stored depth there unless something hides them (then they lie behind it),
and never float in front of the surface.
"""
import json

import numpy as np
import pytest

from common import geometry as geo
from pipeline import shards
from pipeline.job import run_job

from .conftest import dataset_section, job_config
from .fixtures.movi_f_record import MOVI_F_DIR, write_movi_f_tfds


def movi_cfg(root, out):
    cfg = job_config(root, out)
    cfg["resolution"]["long_side"] = 126
    cfg["dataset"] = dataset_section("movi_f", root, {"config": "128x128"})
    return cfg


@pytest.fixture(scope="module")
def converted(tmp_path_factory, movi_f_root):
    out = tmp_path_factory.mktemp("movi_f_out")
    result = run_job(movi_cfg(movi_f_root, out))
    return result, out


def test_every_record_becomes_a_dense_rigid_sample(converted):
    result, out = converted
    assert result.failed == 0 and result.count("written") == 1
    samples = list(shards.iter_samples(out / "movi_f"))
    assert [s["meta"]["split"] for s in samples] == ["validation"]
    assert [s["meta"]["source"]["video_name"] for s in samples] == ["900"]
    for s in samples:
        assert s["meta"]["motion"] == "dense_rigid" and s["rgb"].shape == (24, 126, 126, 3)
        a = s["meta"]["alignment"]
        assert a["method"] == "procrustes" and a["rms_residual"] < 1e-4
        assert a["camera_rotation_disagreement_deg"] < 0.01 and abs(a["fitted_scale"] - 1) < 1e-4
        np.testing.assert_allclose(s["cam2world"][0], np.eye(4), atol=1e-7)


def _neighbour_depths(depth, row, col):
    """Depth of the 3x3 pixels around each (row, col): rounding at a silhouette may pick the
    surface behind, one of the neighbours then shows the point's own surface."""
    h, w = depth.shape
    return np.stack([depth[np.clip(row + dr, 0, h - 1), np.clip(col + dc, 0, w - 1)]
                     for dr in (-1, 0, 1) for dc in (-1, 0, 1)], -1)


def test_tracks_land_on_later_depth_or_behind_it(converted):
    _, out = converted
    for s in shards.iter_samples(out / "movi_f"):
        tracks = shards.dense_tracks(s)
        moving = shards.moving_mask(s)
        h, w = s["depth"].shape[1:]
        for t in (8, 23):
            uv, z = geo.world_to_pixels(tracks[t], s["cam2world"][t].astype(np.float64), s["intrinsics"][t])
            col, row = np.round(uv[..., 0]).astype(int), np.round(uv[..., 1]).astype(int)
            inside = (col >= 1) & (col < w - 1) & (row >= 1) & (row < h - 1) & (z > 0)
            near = _neighbour_depths(s["depth"][t], row, col)
            on_surface = (np.abs(z[..., None] / near - 1) < 0.01).any(-1)
            in_front = z < 0.98 * near.min(-1)  # closer than every surface around: impossible
            # Moving objects turn: many of their frame-0 points face away later and are hidden.
            for part, visible_share in ((inside, 0.6), (inside & moving, 0.3)):
                if part.sum() > 50:
                    assert on_surface[part].mean() > visible_share, (s["__key__"], t, on_surface[part].mean())
                    assert in_front[part].mean() < 0.005, (s["__key__"], t, in_front[part].mean())


def _copy_fixture(tmp_path, copies):
    """The fixture with its record ``copies`` times in the validation shard, and that shard."""
    root = write_movi_f_tfds(tmp_path / "tfds", copies)
    return root, root / MOVI_F_DIR / "movi_f-validation.tfrecord-00000-of-00001"


def _report(out):
    return {(s["split"], s["scene"]): s for s in json.loads((out / "movi_f" / "report.json").read_text())["scenes"]}


def test_a_corrupt_record_is_reported_and_the_rest_converted(tmp_path):
    from pipeline.sources.tfrecord import index_records

    root, shard = _copy_fixture(tmp_path, 3)
    (off0, _), (off1, len1), _ = index_records(shard)
    data = bytearray(shard.read_bytes())
    data[off1 + 12 + len1 // 2] ^= 0xFF  # inside record 1's data: its CRC no longer matches
    shard.write_bytes(bytes(data))
    result = run_job(movi_cfg(root, tmp_path / "out"))
    rep = _report(tmp_path / "out")
    assert rep[("validation", "00000_00000")]["status"] == "written"
    assert rep[("validation", "00000_00001")]["status"] == "failed"
    assert "CRC" in rep[("validation", "00000_00001")]["reason"] and "record 1" in rep[("validation", "00000_00001")]["reason"]
    assert rep[("validation", "00000_00002")]["status"] == "written"  # the record after it too
    assert result.failed == 1


def test_a_truncated_shard_accounts_for_its_lost_records(tmp_path):
    from pipeline.sources.tfrecord import index_records

    root, shard = _copy_fixture(tmp_path, 3)
    (_, _), (off1, len1), _ = index_records(shard)
    shard.write_bytes(shard.read_bytes()[: off1 + 6])  # record 1's header is cut: records 1 and 2 are lost
    run_job(movi_cfg(root, tmp_path / "out"))
    rep = _report(tmp_path / "out")
    assert rep[("validation", "00000_00000")]["status"] == "written"
    for lost in (rep[("validation", "00000_00001")], rep[("validation", "00000_00002")]):
        assert lost["status"] == "failed" and "framing broken at record 1" in lost["reason"]
