"""The shard contract: encode/decode round trip, depth precision, schema checks."""
import io
import tarfile

import numpy as np
import pytest

from pipeline import shards
from pipeline.shards import Sample, SchemaError

from .conftest import JPEG_QUALITY


def make_sample(key="ds_scene_000", s=3, h=28, w=42, k=2):
    rng = np.random.default_rng(0)
    depth = rng.uniform(0.5, 80.0, size=(s, h, w)).astype(np.float32)
    depth[0, 0, :5] = 0
    se3 = np.tile(np.eye(4), (s, k + 1, 1, 1))
    se3[:, 1, :3, 3] = rng.normal(size=(s, 3))
    v, u = np.mgrid[0:h, 0:w]
    rgb = np.stack([u * 255 // w, v * 255 // h, np.full((h, w), 30)], -1).astype(np.uint8)  # smooth, R != B
    return Sample(key=key, meta={"dataset": "ds", "scene_id": "scene", "split": "train", "motion": "dense_rigid",
                                 "scale_factor": 2.0, "frame_indices": list(range(s))},
                  rgb=np.repeat(rgb[None], s, 0), depth=depth,
                  intrinsics=np.repeat(np.eye(3)[None], s, 0), cam2world=np.tile(np.eye(4), (s, 1, 1)),
                  instance_map=rng.integers(0, k + 1, size=(h, w)), instance_se3=se3)


def test_round_trip_keeps_everything():
    sample = make_sample()
    decoded = shards.decode_sample(shards.encode_sample(sample, JPEG_QUALITY))
    assert decoded["meta"]["schema_version"] == shards.SCHEMA_VERSION
    assert decoded["meta"]["scale_factor"] == 2.0
    np.testing.assert_array_equal(decoded["instance_map"], sample.instance_map)
    np.testing.assert_allclose(decoded["instance_se3"], sample.instance_se3, atol=1e-6)
    np.testing.assert_allclose(decoded["cam2world"], sample.cam2world)
    assert np.abs(decoded["rgb"].astype(int) - sample.rgb).mean() < 3  # JPEG: lossy, channel order kept
    assert (decoded["depth"][0, 0, :5] == 0).all()


def test_depth_code_relative_error_below_1e_4():
    sample = make_sample()
    decoded = shards.decode_sample(shards.encode_sample(sample, JPEG_QUALITY))
    valid = sample.depth > 0
    rel = np.abs(decoded["depth"][valid] / sample.depth[valid] - 1)
    assert rel.max() < 1e-4
    bound = np.log(sample.depth[valid].max() / sample.depth[valid].min()) / (2 * 65534)
    assert rel.max() <= bound * 1.01 + 1e-7


def test_sparse_tracks_round_trip():
    rng = np.random.default_rng(1)
    sample = make_sample()
    sample.meta["motion"] = "sparse_tracks"
    sample.instance_map = sample.instance_se3 = None
    sample.tracks = {"track_uv": rng.uniform(0, 40, (5, 2)), "track_xyz": rng.normal(size=(3, 5, 3)),
                     "track_valid": rng.random((3, 5)) > 0.5, "track_vis": rng.random((3, 5)) > 0.5}
    decoded = shards.decode_sample(shards.encode_sample(sample, JPEG_QUALITY))
    for name, value in sample.tracks.items():
        np.testing.assert_allclose(decoded[name], value, atol=1e-6)
    assert decoded["track_valid"].dtype == bool


def test_dotted_keys_and_bad_shapes_are_refused():
    with pytest.raises(SchemaError, match="dot"):
        shards.encode_sample(make_sample(key="a.b"), JPEG_QUALITY)
    bad = make_sample()
    bad.instance_se3 = bad.instance_se3[:, :1]
    with pytest.raises(SchemaError, match="instance_se3"):
        shards.encode_sample(bad, JPEG_QUALITY)
    bad = make_sample()
    bad.depth[1, 2, 3] = np.nan
    with pytest.raises(SchemaError, match="finite"):
        shards.encode_sample(bad, JPEG_QUALITY)


def test_schema_version_is_checked():
    raw = shards.encode_sample(make_sample(), JPEG_QUALITY)
    raw["meta.json"] = raw["meta.json"].replace(b'"schema_version": 1', b'"schema_version": 99')
    with pytest.raises(SchemaError, match="schema version 99"):
        shards.decode_sample(raw)


def test_iter_samples_reads_tars_and_folders(tmp_path):
    import webdataset as wds

    path = tmp_path / "split" / "x-000.tar"
    path.parent.mkdir()
    with wds.TarWriter(str(path)) as writer:
        writer.write(shards.encode_sample(make_sample("ds_a_000"), JPEG_QUALITY))
        writer.write(shards.encode_sample(make_sample("ds_b_000"), JPEG_QUALITY))
    keys = [s["__key__"] for s in shards.iter_samples(tmp_path)]
    assert keys == ["ds_a_000", "ds_b_000"]
    with tarfile.open(path) as tar:
        names = tar.getnames()
    assert "ds_a_000.rgb.000.jpg" in names and "ds_a_000.instance_se3.npy" in names
    assert not any(n.endswith((".pth", ".pickle", ".pyd")) for n in names)
    np.load(io.BytesIO(shards.encode_sample(make_sample(), JPEG_QUALITY)["cam2world.npy"]), allow_pickle=False)


def test_shard_files_are_closed_when_read_or_dropped_and_bad_shards_raise(tmp_path):
    import gc
    import warnings

    import webdataset as wds

    for name in ("x-000.tar", "x-001.tar"):
        with wds.TarWriter(str(tmp_path / name)) as writer:
            writer.write(shards.encode_sample(make_sample(f"{name[:5]}_a"), JPEG_QUALITY))
            writer.write(shards.encode_sample(make_sample(f"{name[:5]}_b"), JPEG_QUALITY))
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        assert len(list(shards.iter_raw_samples(tmp_path))) == 4
        for raw in shards.iter_raw_samples(tmp_path):  # dropped inside the first shard
            break
        del raw
        gc.collect()
    assert [str(w.message) for w in caught if issubclass(w.category, ResourceWarning)] == []
    (tmp_path / "x-002.tar").write_bytes(b"not a tar file" * 100)
    with pytest.raises(Exception, match="x-002.tar"):
        list(shards.iter_raw_samples(tmp_path))


def test_dense_tracks_apply_instance_motion():
    sample = make_sample()
    decoded = shards.decode_sample(shards.encode_sample(sample, JPEG_QUALITY))
    tracks = shards.dense_tracks(decoded)
    p0 = shards.frame0_points(decoded)
    m = decoded["instance_map"] == 1
    np.testing.assert_allclose(tracks[2][m], p0[m] + decoded["instance_se3"][2, 1, :3, 3], atol=1e-5)
    np.testing.assert_allclose(tracks[2][decoded["instance_map"] == 0], p0[decoded["instance_map"] == 0])
    assert shards.moving_mask(decoded).sum() == m.sum()


def test_decoding_a_subset_of_frames_matches_the_full_decode():
    raw = shards.encode_sample(make_sample(s=3), JPEG_QUALITY)
    full = shards.decode_sample(raw)
    part = shards.decode_sample(raw, frames=[0, 2])
    for name in ("rgb", "depth", "intrinsics", "cam2world", "instance_se3"):
        np.testing.assert_array_equal(part[name], full[name][[0, 2]])
    np.testing.assert_array_equal(part["instance_map"], full["instance_map"])
    assert part["meta"]["frame_indices"] == [0, 2] and part["meta"]["num_frames"] == 2
    assert part["depth"].dtype == np.float32
    with pytest.raises(ValueError, match="outside"):
        shards.decode_sample(raw, frames=[3])


def _reference_depth(frames, params):
    """The log16 decode as it was written before the table (exp per pixel), kept as the oracle."""
    from common.image_files import decode_image

    codes = np.stack([decode_image(f, "depth") for f in frames])
    log_min = np.float32(np.log(params["z_min"]))
    step = np.float32((np.log(params["z_max"]) - np.log(params["z_min"])) / (shards.DEPTH_CODE_MAX - 1))
    depth = np.exp(log_min + (codes.astype(np.float32) - 1) * step)
    depth[codes == 0] = 0.0
    return depth


def test_depth_table_decode_is_bit_identical_to_the_per_pixel_formula():
    sample = make_sample(s=4, h=30, w=44)
    sample.depth[1] = np.geomspace(0.05, 300.0, 30 * 44, dtype=np.float32).reshape(30, 44)  # wide range
    raw = shards.encode_sample(sample, JPEG_QUALITY)
    meta = shards.decode_meta(raw)
    frames = [raw[f"depth.{t:03d}.png"] for t in range(4)]
    got = shards.decode_depth(frames, meta["depth_encoding"])
    want = _reference_depth(frames, meta["depth_encoding"])
    assert got.dtype == np.float32 and np.array_equal(got.view(np.uint32), want.view(np.uint32))
    # Every code of the table, not only those in this sample.
    lut = shards.depth_lut(meta["depth_encoding"])
    codes = np.arange(65536, dtype=np.uint16).reshape(256, 256)
    png = shards.encode_image(codes, ".png")
    assert np.array_equal(lut[codes], _reference_depth([png], meta["depth_encoding"])[0])
    assert lut[0] == 0 and lut.shape == (65536,)
    with pytest.raises(SchemaError, match="encoding"):
        shards.depth_lut({"kind": "linear16"})


def test_rgb_decode_is_bit_identical_to_decode_image():
    from common.image_files import decode_image

    rng = np.random.default_rng(3)
    sample = make_sample(s=2, h=42, w=56)
    sample.rgb = rng.integers(0, 256, sample.rgb.shape, dtype=np.uint8)  # noisy: every DCT path used
    raw = shards.encode_sample(sample, JPEG_QUALITY)
    for t in range(2):
        got = shards.decode_rgb(raw[f"rgb.{t:03d}.jpg"])
        assert got.flags.c_contiguous and np.array_equal(got, decode_image(raw[f"rgb.{t:03d}.jpg"]))
    with pytest.raises(ValueError, match="cannot be decoded"):
        shards.decode_rgb(raw["rgb.000.jpg"][:100])


def test_decode_without_pixels_leaves_out_rgb_and_depth_only():
    raw = shards.encode_sample(make_sample(s=3), JPEG_QUALITY)
    full = shards.decode_sample(raw, frames=[2, 0])
    bare = shards.decode_sample(raw, frames=[2, 0], pixels=False)
    assert set(full) - set(bare) == {"rgb", "depth"}
    for name in bare:
        if name not in ("__key__", "meta"):
            np.testing.assert_array_equal(bare[name], full[name])
    assert bare["meta"] == full["meta"]
