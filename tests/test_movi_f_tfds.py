"""The TFDS MOVi-F reader (pipeline/sources/tfrecord.py, pipeline/sources/movi_f.py).

Runs on a genuine TFDS record (tests/fixtures/movi_f_tfds: the validation video 900 of the 128x128
configuration, 24 frames, as released; the movi_f_root fixture writes it out) plus corrupted /
hand-written TFRecords in tmp. Where two records are needed, the released record's frame is stored
twice (write_movi_f_tfds(copies=2)): TFRecord frames are independent, so the concatenation is the
two-record file TensorFlow writes.
"""
from __future__ import annotations

import json
import math
import shutil
import struct
import zlib
from pathlib import Path

import numpy as np
import pytest

from common.geometry import intrinsics_from_focal
from pipeline.sources import movi_f as mf
from pipeline.sources import tfrecord as tfr
from pipeline.sources.kubric_scene import KubricScene

from .conftest import reader
from .fixtures.movi_f_record import MOVI_F_DIR, write_movi_f_tfds

VALID_NAME = "movi_f-validation.tfrecord-00000-of-00001"
RECORD_LENGTH = 2382275  # the released record's data; its frame adds 16 bytes
S, H, W = 24, 128, 128


# --------------------------------------------------------------------------------------------
# independent helpers (ground truth written here, not taken from the modules under test)


def _crc32c_table():
    poly, table = 0x82F63B78, []
    for i in range(256):
        c = i
        for _ in range(8):
            c = (c >> 1) ^ poly if c & 1 else c >> 1
        table.append(c)
    return table


_TABLE = _crc32c_table()


def py_crc32c(data: bytes) -> int:
    c = 0xFFFFFFFF
    for b in data:
        c = _TABLE[(c ^ b) & 0xFF] ^ (c >> 8)
    return c ^ 0xFFFFFFFF


def py_masked(data: bytes) -> int:
    c = py_crc32c(data)
    return ((((c >> 15) | (c << 17)) & 0xFFFFFFFF) + 0xA282EAD8) & 0xFFFFFFFF


def py_write_tfrecord(path: Path, records: list[bytes]) -> None:
    """A TFRecord writer independent of tfrecord.py (pure-Python CRC-32C)."""
    with open(path, "wb") as f:
        for data in records:
            n = struct.pack("<Q", len(data))
            f.write(n + struct.pack("<I", py_masked(n)) + data + struct.pack("<I", py_masked(data)))


def fast_write_tfrecord(path: Path, records: list[bytes]) -> None:
    """Same framing, C CRC (for multi-MB records)."""
    import crc32c

    def masked(b):
        c = crc32c.crc32c(b)
        return ((((c >> 15) | (c << 17)) & 0xFFFFFFFF) + 0xA282EAD8) & 0xFFFFFFFF

    with open(path, "wb") as f:
        for data in records:
            n = struct.pack("<Q", len(data))
            f.write(n + struct.pack("<I", masked(n)) + data + struct.pack("<I", masked(data)))


def py_png_decode(data: bytes) -> np.ndarray:
    """Minimal PNG decoder (non-interlaced gray/RGB/RGBA, 8/16 bit) as ground truth for cv2."""
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    pos, idat, hdr = 8, b"", None
    while pos < len(data):
        (n,) = struct.unpack(">I", data[pos:pos + 4])
        kind, body = data[pos + 4:pos + 8], data[pos + 8:pos + 8 + n]
        pos += 12 + n
        if kind == b"IHDR":
            hdr = struct.unpack(">IIBBBBB", body)
        elif kind == b"IDAT":
            idat += body
    w, h, depth, ctype, _, _, interlace = hdr
    assert interlace == 0 and depth in (8, 16)
    ch = {0: 1, 2: 3, 6: 4}[ctype]
    bpp = ch * depth // 8
    raw = zlib.decompress(idat)
    stride = w * bpp
    out = np.zeros((h, stride), np.int32)
    prev = np.zeros(stride, np.int32)
    for y in range(h):
        ftype = raw[y * (stride + 1)]
        line = np.frombuffer(raw, np.uint8, stride, y * (stride + 1) + 1).astype(np.int32)
        cur = np.zeros(stride, np.int32)
        if ftype in (0, 2):
            cur = (line + (prev if ftype == 2 else 0)) & 0xFF
        else:
            for x in range(stride):
                a = cur[x - bpp] if x >= bpp else 0
                b = prev[x]
                c = prev[x - bpp] if x >= bpp else 0
                if ftype == 1:
                    pred = a
                elif ftype == 3:
                    pred = (a + b) // 2
                else:
                    p = a + b - c
                    pa, pb, pc = abs(p - a), abs(p - b), abs(p - c)
                    pred = a if pa <= pb and pa <= pc else (b if pb <= pc else c)
                cur[x] = (line[x] + pred) & 0xFF
        out[y] = cur
        prev = cur
    u8 = out.astype(np.uint8)
    if depth == 16:
        img = u8.reshape(h, w * ch, 2)
        return (img[..., 0].astype(np.uint16) * 256 + img[..., 1]).reshape(h, w, ch)
    return u8.reshape(h, w, ch)


def quat_to_rot(q):
    w, x, y, z = q
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ])


# --------------------------------------------------------------------------------------------
# fixtures


@pytest.fixture(scope="module")
def root(movi_f_root):
    """The TFDS data_dir holding movi_f/ (read-only)."""
    return movi_f_root


@pytest.fixture(scope="module")
def data_dir(root):
    return root / MOVI_F_DIR


@pytest.fixture(scope="module")
def valid(data_dir):
    return data_dir / VALID_NAME


@pytest.fixture(scope="module")
def pair_root(tmp_path_factory):
    """The fixture with its record's frame twice in the shard (module docstring)."""
    return write_movi_f_tfds(tmp_path_factory.mktemp("pair"), copies=2)


@pytest.fixture(scope="module")
def pair(pair_root):
    """A two-record file in TensorFlow's framing (read-only)."""
    return pair_root / MOVI_F_DIR / VALID_NAME


@pytest.fixture(scope="module")
def decoder(data_dir):
    return mf.TfdsExampleDecoder.from_dir(data_dir)


@pytest.fixture(scope="module")
def decoded(decoder, root):
    """{split: [MoviFRecord, ...]} for the whole fixture."""
    return {"validation": [r for sh in mf.list_movi_f_shards(root, "validation", "128x128")
                           for r in mf.iter_movi_f(sh, decoder, errors="raise")]}


@pytest.fixture(scope="module")
def scenes(decoded, decoder):
    names = decoder.class_names("instances/category")
    return [mf.example_to_kubric_scene(r.example, split, category_names=names)
            for split, recs in decoded.items() for r in recs]


@pytest.fixture(scope="module")
def record(valid):
    """The released record's data (a serialized tf.train.Example)."""
    (only,) = [r.data for r in tfr.iter_records(valid)]
    return only


# --------------------------------------------------------------------------------------------
# framing


def test_crc32c_known_vector():
    assert py_crc32c(b"123456789") == 0xE3069283
    assert tfr.masked_crc32c(b"123456789") == py_masked(b"123456789")
    assert tfr.masked_crc32c(b"") == py_masked(b"")


def test_roundtrip_own_writer(tmp_path):
    recs = [b"", b"x", bytes(range(256)) * 3, b"\x00" * 1000, b"last"]
    p = tmp_path / "a.tfrecord"
    py_write_tfrecord(p, recs)
    idx = tfr.index_records(p)
    assert [n for _, n in idx] == [len(r) for r in recs]
    assert idx[0][0] == 0 and all(idx[i + 1][0] == idx[i][0] + 16 + idx[i][1]
                                  for i in range(len(idx) - 1))
    got = list(tfr.iter_records(p))
    assert [r.data for r in got] == recs
    assert [(r.offset, r.length) for r in got] == idx and [r.index for r in got] == [0, 1, 2, 3, 4]
    assert [r.data for r in tfr.iter_records(p, 2, 4)] == recs[2:4]
    assert [r.index for r in tfr.iter_records(p, 3, start_offset=idx[3][0])] == [3, 4]
    assert list(tfr.iter_records(p, 9)) == []
    assert tfr.read_record(p, idx[2][0]) == recs[2]
    # and the module's writer makes the same bytes
    q = tmp_path / "b.tfrecord"
    assert tfr.write_records(q, recs) == idx
    assert q.read_bytes() == p.read_bytes()


def test_fixture_framing_is_byte_exact(valid, pair):
    """Re-framing the fixture's records with encode_record gives TensorFlow's bytes back."""
    for path in (valid, pair):
        blob = path.read_bytes()
        recs = [r.data for r in tfr.iter_records(path)]
        assert b"".join(tfr.encode_record(r) for r in recs) == blob
    assert tfr.index_records(valid) == [(0, RECORD_LENGTH)]
    assert tfr.index_records(pair) == [(0, RECORD_LENGTH), (RECORD_LENGTH + 16, RECORD_LENGTH)]


def _flip(path: Path, pos: int, out: Path) -> Path:
    b = bytearray(path.read_bytes())
    b[pos] ^= 0x40
    out.write_bytes(bytes(b))
    return out


def test_bad_data_crc_names_record(tmp_path, decoder, data_dir, pair):
    second = tfr.index_records(pair)[1][0]
    p = _flip(pair, second + 12 + 5000, tmp_path / "movi_f-train.tfrecord-00000-of-00001")
    with pytest.raises(tfr.RecordCRCError) as ei:
        list(tfr.iter_records(p))
    assert ei.value.index == 1 and ei.value.offset == second and not ei.value.in_header
    assert "record 1" in str(ei.value) and "data CRC" in str(ei.value)
    # report mode: record 0 decodes, record 1 is reported, nothing raised
    shutil.copy(data_dir / "features.json", tmp_path / "features.json")
    out = list(mf.iter_movi_f(p, decoder, split="train"))
    assert [r.index for r in out] == [0, 1]
    assert out[0].error is None and out[0].example["metadata"]["video_name"] == b"900"
    assert isinstance(out[1].error, tfr.RecordCRCError) and out[1].example is None
    # a flipped byte in the first record does not hide the second
    p2 = _flip(pair, 12 + 100, tmp_path / "x.tfrecord")
    out = list(tfr.iter_records(p2, errors="report"))
    assert out[0].error is not None and out[1].error is None and out[1].data is not None
    # unchecked reading returns the bytes as stored
    assert len(next(tfr.iter_records(p2, check_crc=False)).data) == RECORD_LENGTH


def test_bad_length_crc_stops(tmp_path, pair):
    second = tfr.index_records(pair)[1][0]
    p = _flip(pair, second + 2, tmp_path / "x.tfrecord")
    with pytest.raises(tfr.RecordCRCError) as ei:
        tfr.index_records(p)
    assert ei.value.in_header and ei.value.index == 1 and ei.value.offset == second
    out = list(tfr.iter_records(p, errors="report"))
    assert len(out) == 2 and out[0].error is None and out[1].error.in_header


@pytest.mark.parametrize("cut", [5, 12 + 1000, -3])
def test_truncated_file(tmp_path, cut, pair):
    blob = pair.read_bytes()
    second = tfr.index_records(pair)[1][0]
    p = tmp_path / "t.tfrecord"
    p.write_bytes(blob[:second + cut] if cut > 0 else blob[:cut])
    with pytest.raises(tfr.TruncatedRecordError) as ei:
        list(tfr.iter_records(p))
    assert ei.value.index == 1 and ei.value.offset == second and "record 1" in str(ei.value)
    with pytest.raises(tfr.TruncatedRecordError):
        tfr.index_records(p)
    out = list(tfr.iter_records(p, errors="report"))
    assert len(out) == 2 and out[0].data is not None
    assert isinstance(out[1].error, tfr.TruncatedRecordError)


def test_malformed_proto(tmp_path, decoder):
    p = tmp_path / "m.tfrecord"
    py_write_tfrecord(p, [b"\x0a\xff\xff\xff\x0f garbage", b""])
    with pytest.raises(tfr.MalformedExampleError):
        tfr.parse_example(b"\x0a\xff\xff\xff\x0f garbage")
    out = list(mf.iter_movi_f(p, decoder))
    assert isinstance(out[0].error, tfr.MalformedExampleError)
    assert out[0].error.index == 0 and "not a tf.train.Example" in str(out[0].error)
    # an empty Example parses, and then lacks every feature
    assert isinstance(out[1].error, mf.MissingFeatureError) and out[1].error.index == 1
    with pytest.raises(tfr.MalformedExampleError):
        list(mf.iter_movi_f(p, decoder, errors="raise"))


def test_parse_example_roundtrip():
    data = tfr.make_example({"a": [b"x", b"yz"], "b": np.array([1.5, -2.0]),
                             "c": np.array([[1, 2], [3, -4]]), "d": np.zeros(0)})
    got = tfr.parse_example(data)
    assert got["a"] == [b"x", b"yz"]
    assert got["b"].dtype == np.float32 and got["b"].tolist() == [1.5, -2.0]
    assert got["c"].dtype == np.int64 and got["c"].tolist() == [1, 2, 3, -4]
    assert got["d"].size == 0


# --------------------------------------------------------------------------------------------
# the data directory


def test_find_dir_and_shards(root, data_dir, valid):
    for where in (root, root / "movi_f", root / "movi_f/128x128", data_dir):
        assert mf.find_movi_f_dir(where, "128x128") == data_dir
    assert mf.find_movi_f_dir(root, "128x128", "1.0.0") == data_dir
    assert mf.find_movi_f_dir(root) == data_dir  # no config named: the only one present
    with pytest.raises(FileNotFoundError, match=r"'512x512' not found .* holds 128x128; pass dataset.config=128x128"):
        mf.find_movi_f_dir(root, "512x512")
    with pytest.raises(FileNotFoundError):
        mf.find_movi_f_dir(root, "128x128", "2.0.0")
    val = mf.list_movi_f_shards(root, "validation", "128x128")
    assert [(s.path, s.num_records, s.shard_index, s.num_shards) for s in val] == [(valid, 1, 0, 1)]
    for s in val:  # dataset_info.json's counts are the files' counts
        assert len(tfr.index_records(s.path)) == s.num_records
    for split in ("test", "train"):  # the fixture keeps the validation split only
        with pytest.raises(KeyError, match=split):
            mf.list_movi_f_shards(root, split, "128x128")
    info = mf.load_dataset_info(root, "128x128")
    assert (info.name, info.config, info.version) == ("movi_f", "128x128", "1.0.0")
    assert info.splits["validation"].num_bytes == valid.stat().st_size


def test_other_configs_and_default_template(tmp_path, data_dir, record):
    """256x256 / 512x512 are found by config name; names follow the template even with
    several shards and with no filepathTemplate (older TFDS); missing shards are reported."""
    info = json.loads((data_dir / "dataset_info.json").read_text())
    for config in ("256x256", "512x512"):
        d = tmp_path / "movi_f" / config / "1.0.0"
        d.mkdir(parents=True)
        i2 = json.loads(json.dumps(info))
        i2["configName"] = config
        i2["splits"][0]["shardLengths"] = ["1", "1"]
        del i2["splits"][0]["filepathTemplate"]
        (d / "dataset_info.json").write_text(json.dumps(i2))
        shutil.copy(data_dir / "features.json", d)
        for k in range(2):
            fast_write_tfrecord(d / f"movi_f-validation.tfrecord-{k:05d}-of-00002", [record])
        sh = mf.list_movi_f_shards(tmp_path, "validation", config)
        assert [s.path.name for s in sh] == ["movi_f-validation.tfrecord-00000-of-00002",
                                            "movi_f-validation.tfrecord-00001-of-00002"]
        assert mf.load_dataset_info(tmp_path, config).config == config
    (tmp_path / "movi_f/512x512/1.0.0/movi_f-validation.tfrecord-00001-of-00002").unlink()
    with pytest.raises(FileNotFoundError, match="00001-of-00002"):
        mf.list_movi_f_shards(tmp_path, "validation", "512x512")


def _copy_config(data_dir: Path, root: Path, config: str) -> Path:
    """The genuine 128x128 TFDS folder, filed under another configuration's name."""
    d = root / "movi_f" / config / "1.0.0"
    shutil.copytree(data_dir, d)
    return d


def test_config_chosen_from_what_is_there(tmp_path, capsys, root, data_dir):
    """Only one configuration downloaded (the common case): it is used, and the log says so;
    several: the requested one, else an error listing them with the override to pass."""
    only = tmp_path / "only"
    shutil.copytree(root, only)
    assert mf.choose_config(only) == ("128x128", f"dataset.config not set: using 128x128, the only "
                                                 f"configuration in {only / 'movi_f'}")
    assert mf.choose_config(only / "movi_f") [0] == "128x128"
    assert mf.choose_config(only / "movi_f/128x128") == ("128x128", None)  # the path names it
    assert mf.choose_config(only / "movi_f/128x128/1.0.0") == ("128x128", None)
    source = reader("movi_f", only, long_side=56, config=None)
    refs = source.list_scenes()
    assert len(refs) == 1 and "using 128x128, the only configuration" in capsys.readouterr().out
    sample = next(source.convert(refs[0]))  # the tasks find the same configuration
    assert sample.meta["dataset"] == "movi_f" and max(sample.rgb.shape[1:3]) == 56

    several = tmp_path / "several"
    _copy_config(data_dir, several, "128x128")
    d256 = _copy_config(data_dir, several, "256x256")
    assert mf.find_movi_f_dir(several, "256x256") == d256
    assert mf.choose_config(several, "128x128") == ("128x128", None)
    with pytest.raises(mf.MoviFConfigError, match=r"holds the configurations 128x128, 256x256; "
                                                  r"pass one of dataset.config=128x128, dataset.config=256x256"):
        mf.choose_config(several)
    with pytest.raises(mf.MoviFConfigError, match=r"'512x512' not found in .*several/movi_f, which holds "
                                                  r"128x128, 256x256; pass dataset.config=128x128, dataset.config=256x256"):
        reader("movi_f", several, config="512x512").list_scenes()
    with pytest.raises(mf.MoviFConfigError, match=r"version '2.0.0' .* holds 1.0.0; pass dataset.version=1.0.0"):
        mf.find_movi_f_dir(several, "256x256", "2.0.0")
    with pytest.raises(mf.MoviFConfigError, match="no TFDS movi_f data under dataset.root"):
        mf.choose_config(tmp_path / "empty")


def test_spec_shapes_follow_features_json(data_dir, record):
    """The shapes come from features.json: a 256x256 spec rejects the 128x128 records."""
    spec = json.loads((data_dir / "features.json").read_text().replace('"128"', '"256"'))
    dec = mf.TfdsExampleDecoder(spec, data_dir)
    video = next(lf for lf in dec.leaves if lf.key == "video")
    assert (video.seq, video.shape) == ((24,), (256, 256, 3))
    with pytest.raises(mf.FeatureDecodeError) as ei:
        dec(record)
    assert ei.value.feature in ("backward_flow", "depth", "forward_flow", "normal", "video",
                                "object_coordinates", "segmentations")


def test_record_ranges(pair_root):
    sh = [mf.ShardInfo(Path("a"), "train", 0, 2, 5), mf.ShardInfo(Path("b"), "train", 1, 2, 3)]
    assert [(r.shard.path.name, r.start, r.stop) for r in mf.record_ranges(sh, 2)] == [
        ("a", 0, 2), ("a", 2, 4), ("a", 4, 5), ("b", 0, 2), ("b", 2, 3)]
    assert [(r.start, r.stop) for r in mf.record_ranges(sh)] == [(0, 5), (0, 3)]
    # a range of the two-record fixture reads only its records
    rr = mf.record_ranges(mf.list_movi_f_shards(pair_root, "validation", "128x128"), 1)
    got = [[(r.index, r.example["metadata"]["video_name"]) for r in mf.iter_movi_f(x)] for x in rr]
    assert got == [[(0, b"900")], [(1, b"900")]]


# --------------------------------------------------------------------------------------------
# decoded examples: exactly what tfds.as_numpy gives


EXPECTED = {  # key: (shape, dtype); k = number of instances
    "video": ((S, H, W, 3), np.uint8),
    "segmentations": ((S, H, W, 1), np.uint8),
    "depth": ((S, H, W, 1), np.uint16),
    "forward_flow": ((S, H, W, 2), np.uint16),
    "backward_flow": ((S, H, W, 2), np.uint16),
    "normal": ((S, H, W, 3), np.uint16),
    "object_coordinates": ((S, H, W, 3), np.uint16),
    "camera/positions": ((S, 3), np.float32),
    "camera/quaternions": ((S, 4), np.float32),
    "metadata/depth_range": ((2,), np.float32),
    "metadata/forward_flow_range": ((2,), np.float32),
    "metadata/backward_flow_range": ((2,), np.float32),
    "instances/positions": (("k", S, 3), np.float32),
    "instances/quaternions": (("k", S, 4), np.float32),
    "instances/velocities": (("k", S, 3), np.float32),
    "instances/angular_velocities": (("k", S, 3), np.float32),
    "instances/bboxes_3d": (("k", S, 8, 3), np.float32),
    "instances/image_positions": (("k", S, 2), np.float32),
    "instances/visibility": (("k", S), np.uint16),
    "instances/mass": (("k",), np.float32),
    "instances/friction": (("k",), np.float32),
    "instances/restitution": (("k",), np.float32),
    "instances/scale": (("k",), np.float32),
    "instances/is_dynamic": (("k",), np.bool_),
    "instances/category": (("k",), np.int64),
    "instances/asset_id": (("k",), object),
    "events/collisions/instances": (("c", 2), np.uint16),
    "events/collisions/frame": (("c",), np.int32),
    "events/collisions/force": (("c",), np.float32),
    "events/collisions/position": (("c", 3), np.float32),
    "events/collisions/image_position": (("c", 2), np.float32),
    "events/collisions/contact_normal": (("c", 3), np.float32),
}
SCALARS = {
    "camera/focal_length": np.float32, "camera/sensor_width": np.float32,
    "camera/field_of_view": np.float32, "metadata/width": np.int32, "metadata/height": np.int32,
    "metadata/num_frames": np.int32, "metadata/num_instances": np.uint16,
    "metadata/motion_blur": np.float32,
}


def _get(ex, key):
    for p in key.split("/"):
        ex = ex[p]
    return ex


def _flat_keys(d, pre=""):
    out = set()
    for k, v in d.items():
        out |= _flat_keys(v, pre + k + "/") if isinstance(v, dict) else {pre + k}
    return out


def test_decoded_structure(decoded):
    names = {"validation": [b"900"]}
    for split, recs in decoded.items():
        assert [r.example["metadata"]["video_name"] for r in recs] == names[split]
        for r in recs:
            ex = r.example
            assert _flat_keys(ex) == set(EXPECTED) | set(SCALARS) | {
                "background", "metadata/video_name", "instances/bboxes", "instances/bbox_frames"}
            k = int(ex["metadata"]["num_instances"])
            c = len(ex["events"]["collisions"]["frame"])
            for key, (shape, dtype) in EXPECTED.items():
                v = _get(ex, key)
                want = tuple(k if d == "k" else c if d == "c" else d for d in shape)
                assert isinstance(v, np.ndarray) and v.shape == want and v.dtype == dtype, key
            for key, t in SCALARS.items():
                assert type(_get(ex, key)) is t, key
            assert type(ex["background"]) is bytes and type(ex["metadata"]["video_name"]) is bytes
            assert all(type(a) is bytes for a in ex["instances"]["asset_id"])
            for key, inner in (("bboxes", (4,)), ("bbox_frames", ())):
                v = ex["instances"][key]
                assert isinstance(v, list) and len(v) == k
                assert all(a.shape[1:] == inner for a in v)
            assert ex["instances"]["bboxes"][0].dtype == np.float32
            assert ex["instances"]["bbox_frames"][0].dtype == np.int32


def test_decoded_values(decoded, record):
    for recs in decoded.values():
        for r in recs:
            ex = r.example
            md, cam, ins = ex["metadata"], ex["camera"], ex["instances"]
            assert (md["num_frames"], md["width"], md["height"]) == (24, 128, 128)
            k = int(md["num_instances"])
            assert 1 <= k and ex["segmentations"].max() <= k
            assert set(np.unique(ex["segmentations"])) <= set(range(k + 1))
            assert np.all((ins["category"] >= 0) & (ins["category"] < 17))
            # depth codes span the whole uint16 range: depth_range is the video's min/max
            assert ex["depth"].min() == 0 and ex["depth"].max() == 65535
            lo, hi = md["depth_range"]
            assert 0 < lo < hi
            # camera: Kubric's fixed lens, fov = 2 atan(sw / 2f) in radians
            assert (cam["focal_length"], cam["sensor_width"]) == (35.0, 32.0)
            assert math.isclose(cam["field_of_view"], 2 * math.atan(16 / 35), rel_tol=1e-6)
            np.testing.assert_allclose(np.linalg.norm(cam["quaternions"], axis=1), 1, atol=1e-5)
            np.testing.assert_allclose(np.linalg.norm(ins["quaternions"], axis=2), 1, atol=1e-5)
            assert ins["is_dynamic"].any()
    # the flows are raw uint16 tensors: the stored int64 values, cast
    flat = tfr.parse_example(record)
    ex0 = decoded["validation"][0].example
    np.testing.assert_array_equal(ex0["forward_flow"].ravel(), flat["forward_flow"])
    np.testing.assert_array_equal(ex0["backward_flow"].ravel(), flat["backward_flow"])


def test_pngs_match_independent_decoder(decoded, record):
    """cv2 path == a from-scratch PNG decoder (RGB order, 16-bit big-endian, gray -> (h,w,1))."""
    flat = tfr.parse_example(record)
    ex = decoded["validation"][0].example
    for key in ("video", "segmentations", "depth", "normal", "object_coordinates"):
        for t in (0, 17):
            ref = py_png_decode(flat[key][t])
            assert ref.dtype == ex[key].dtype, key
            np.testing.assert_array_equal(ex[key][t], ref, err_msg=key)


def test_rigid_boxes_and_static_objects(decoded):
    for recs in decoded.values():
        for r in recs:
            ins = r.example["instances"]
            for k in range(len(ins["positions"])):
                rot = np.stack([quat_to_rot(q) for q in ins["quaternions"][k].astype(np.float64)])
                local = np.einsum("tji,tcj->tci", rot, ins["bboxes_3d"][k] - ins["positions"][k][:, None])
                # the same box in the object frame at every frame (rigid, wxyz quaternions)
                np.testing.assert_allclose(local, np.broadcast_to(local[:1], local.shape), atol=1e-5)
                # corners in itertools.product(bx, by, bz) order, an axis-aligned box
                lo, hi = local[0].min(0), local[0].max(0)
                prod = np.array([[bx, by, bz] for bx in (lo[0], hi[0]) for by in (lo[1], hi[1])
                                 for bz in (lo[2], hi[2])])
                np.testing.assert_allclose(local[0], prod, atol=1e-5)
                if not ins["is_dynamic"][k]:  # MOVi-F: static objects stay put in this fixture
                    assert np.ptp(ins["positions"][k], axis=0).max() < 1e-4


def _intrinsics(scene):
    h, w = scene.ray_depth.shape[1:]
    return intrinsics_from_focal(scene.focal_length, scene.sensor_width, w, h)


def _rays(scene):
    s, h, w = scene.ray_depth.shape
    K = _intrinsics(scene)
    v, u = np.mgrid[0:h, 0:w]
    # OpenCV pixel -> Blender camera axes (x right, y up, looking along -z)
    d = np.stack([(u - K[0, 2]) / K[0, 0], -(v - K[1, 2]) / K[1, 1], -np.ones((h, w))], -1)
    return d / np.linalg.norm(d, axis=-1, keepdims=True)


def test_kubric_scene_fields(scenes, data_dir):
    assert [s.scene_id for s in scenes] == ["900"]
    assert [s.split for s in scenes] == ["validation"]
    for sc in scenes:
        assert isinstance(sc, KubricScene) and sc.num_frames == 24
        assert sc.rgb.shape == (S, H, W, 3) and sc.rgb.dtype == np.uint8
        assert sc.ray_depth.shape == (S, H, W) and sc.ray_depth.dtype == np.float32
        assert sc.segmentation.shape == (S, H, W) and sc.segmentation.dtype.kind == "i"
        assert sc.object_coordinates.shape == (S, H, W, 3)
        assert sc.object_coordinates.dtype == np.float32
        assert 0 <= sc.object_coordinates.min() and sc.object_coordinates.max() <= 1
        lo, hi = sc.extra["metadata"]["depth_range"]
        assert math.isclose(sc.ray_depth.min(), lo, rel_tol=1e-6)
        assert math.isclose(sc.ray_depth.max(), hi, rel_tol=1e-6)
        # intrinsics from focal length and sensor width: fx = 35/32 * W = 140 at 128 px
        np.testing.assert_allclose(_intrinsics(sc), [[140, 0, 63.5], [0, 140, 63.5], [0, 0, 1]])
        assert (sc.focal_length, sc.sensor_width) == (35.0, 32.0)
        assert sc.camera_positions.shape == (S, 3) and sc.camera_quaternions.shape == (S, 4)
        assert len(sc.instances) == sc.extra["metadata"]["num_instances"]
        for ins in sc.instances:
            assert ins.positions.shape == (S, 3) and ins.quaternions.shape == (S, 4)
            assert ins.bboxes_3d.shape == (S, 8, 3) and isinstance(ins.is_dynamic, bool)
            assert isinstance(ins.asset_id, str) and ins.asset_id
            assert ins.extra["category_name"] in mf.TfdsExampleDecoder.from_dir(
                data_dir).class_names("instances/category")
            assert ins.extra["visibility"].shape == (S,)
        json.dumps(sc.extra)  # carried into meta.json as is
        assert sc.extra["background"] == "synthetic_dome"


def test_camera_reprojects_static_background(scenes):
    """Back-project frame 0 background with ray depth, wxyz camera-to-world, Blender axes and
    K from focal/sensor; project into later frames: it lands on the same depth."""
    for sc in scenes:
        rays, K = _rays(sc), _intrinsics(sc)
        R0 = quat_to_rot(sc.camera_quaternions[0])
        bg = sc.segmentation[0] == 0
        X = sc.camera_positions[0] + (rays[bg] * sc.ray_depth[0][bg][:, None]) @ R0.T
        for t in (8, 23):
            Rt = quat_to_rot(sc.camera_quaternions[t])
            Xc = (X - sc.camera_positions[t]) @ Rt  # world -> camera
            u = K[0, 0] * Xc[:, 0] / -Xc[:, 2] + K[0, 2]
            v = -K[1, 1] * Xc[:, 1] / -Xc[:, 2] + K[1, 2]
            ui, vi = np.round(u).astype(int), np.round(v).astype(int)
            ok = (Xc[:, 2] < 0) & (ui >= 0) & (ui < W) & (vi >= 0) & (vi < H)
            ok[ok] &= sc.segmentation[t][vi[ok], ui[ok]] == 0
            assert ok.sum() > 3000
            d = np.linalg.norm(Xc[ok], axis=1)
            rel = np.abs(sc.ray_depth[t][vi[ok], ui[ok]] - d) / d
            assert np.median(rel) < 0.005, (sc.scene_id, t, np.median(rel))


def test_object_coordinates_agree_with_boxes_and_depth(scenes):
    """Object coordinates placed in the frame's 3D box land at the pixel's ray depth
    (segment id k+1 <-> instances[k], objcoord = v/65535 inside the product-order box)."""
    for sc in scenes:
        for k, ins in enumerate(sc.instances):
            for t in (0, 11, 23):
                m = sc.segmentation[t] == k + 1
                if m.sum() < 10:
                    continue
                c, B = sc.object_coordinates[t][m].astype(np.float64), ins.bboxes_3d[t]
                X = B[0] + c[:, :1] * (B[4] - B[0]) + c[:, 1:2] * (B[2] - B[0]) + c[:, 2:] * (B[1] - B[0])
                d = np.linalg.norm(X - sc.camera_positions[t], axis=1)
                rel = np.abs(d - sc.ray_depth[t][m]) / d
                assert np.median(rel) < 1e-3, (sc.scene_id, k, t, np.median(rel))


def test_dense_extras(decoded):
    sc = mf.example_to_kubric_scene(decoded["validation"][0].example, "validation",
                                    dense_extras=True)
    n = sc.extra["normal"]
    assert n.shape == (S, H, W, 3) and n.dtype == np.float32 and -1 <= n.min() and n.max() <= 1
    fg = sc.segmentation > 0  # normals are unit vectors (up to uint16 quantisation)
    assert np.median(np.abs(np.linalg.norm(n[fg], axis=-1) - 1)) < 1e-3
    assert sc.extra["forward_flow"].shape == (S, H, W, 2)


# --------------------------------------------------------------------------------------------
# modified records: missing features, ragged sequences, bad values


def _edited(data: bytes, drop=(), set_=None) -> bytes:
    ex = tfr.Example.FromString(data)
    for k in drop:
        del ex.features.feature[k]
    for k, v in (set_ or {}).items():
        del ex.features.feature[k]
        ex.features.feature[k].CopyFrom(tfr.Example.FromString(tfr.make_example({k: v}))
                                        .features.feature[k])
    return ex.SerializeToString()


@pytest.mark.parametrize("key", ["camera/positions", "depth", "instances/bboxes/ragged_row_lengths_0",
                                 "metadata/depth_range"])
def test_missing_feature_named(tmp_path, record, decoder, key):
    p = tmp_path / "movi_f-train.tfrecord-00000-of-00001"
    fast_write_tfrecord(p, [record, _edited(record, drop=[key])])
    out = list(mf.iter_movi_f(p, decoder, split="train"))
    assert out[0].error is None
    err = out[1].error
    assert isinstance(err, mf.MissingFeatureError) and err.index == 1
    assert err.feature == key.replace("/ragged_row_lengths_0", "")
    assert repr(key) in str(err) and "record 1" in str(err) and str(p) in str(err)


def test_ragged_bboxes_and_collisions(record, decoder):
    flat_boxes = np.arange(5 * 4, dtype=np.float32).reshape(5, 4) / 20
    data = _edited(record, set_={
        "instances/bboxes/ragged_flat_values": flat_boxes,
        "instances/bboxes/ragged_row_lengths_0": np.array([2, 0, 3, 0]),
        "instances/bbox_frames/ragged_flat_values": np.array([3, 4, 0, 1, 23]),
        "instances/bbox_frames/ragged_row_lengths_0": np.array([2, 0, 3, 0]),
        "events/collisions/instances": np.array([[0, 65535], [1, 2]]),
        "events/collisions/frame": np.array([4, 9]),
        "events/collisions/force": np.array([1.5, 0.25]),
        "events/collisions/position": np.arange(6.0),
        "events/collisions/image_position": np.arange(4.0) / 4,
        "events/collisions/contact_normal": np.array([0, 0, 1.0, 1, 0, 0]),
    })
    ex = decoder(data)
    bb, bf = ex["instances"]["bboxes"], ex["instances"]["bbox_frames"]
    assert [a.shape for a in bb] == [(2, 4), (0, 4), (3, 4), (0, 4)]
    np.testing.assert_array_equal(np.concatenate(bb), flat_boxes)
    assert [a.tolist() for a in bf] == [[3, 4], [], [0, 1, 23], []]
    col = ex["events"]["collisions"]
    assert col["instances"].tolist() == [[0, 65535], [1, 2]] and col["instances"].dtype == np.uint16
    assert col["frame"].tolist() == [4, 9] and col["position"].shape == (2, 3)
    sc = mf.example_to_kubric_scene(ex, "train")
    assert sc.instances[2].extra["bbox_frames"].tolist() == [0, 1, 23]
    assert sc.extra["collisions"][0] == {
        "instances": [0, 65535], "frame": 4, "force": 1.5, "position": [0.0, 1.0, 2.0],
        "image_position": [0.0, 0.25], "contact_normal": [0.0, 0.0, 1.0]}
    # row lengths that do not add up to the values are an error naming the feature
    bad = _edited(data, set_={"instances/bboxes/ragged_row_lengths_0": np.array([2, 0, 2, 0])})
    with pytest.raises(mf.FeatureDecodeError) as ei:
        decoder(bad)
    assert ei.value.feature == "instances/bboxes"


@pytest.mark.parametrize("key,value,why", [
    ("instances/visibility", np.full(96, 70000), "do not fit uint16"),
    ("camera/positions", np.zeros(71, np.float32), "values"),
    ("metadata/width", np.array([1.0]), "float_list"),
    ("video_bad", None, "not a decodable image"),
])
def test_bad_values(record, decoder, key, value, why):
    if key == "video_bad":
        ex = tfr.Example.FromString(record)
        ex.features.feature["video"].bytes_list.value[3] = b"\x89PNG broken"
        data, key = ex.SerializeToString(), "video"
    else:
        data = _edited(record, set_={key: value})
    with pytest.raises(mf.FeatureDecodeError, match=why) as ei:
        decoder(data)
    assert ei.value.feature == key


def test_png_channel_and_dtype_checked(record, decoder):
    ex = tfr.Example.FromString(record)
    d = ex.features.feature["depth"].bytes_list.value
    seg0 = ex.features.feature["segmentations"].bytes_list.value[0]
    d[0] = seg0  # an 8-bit PNG where 16-bit depth is declared
    with pytest.raises(mf.FeatureDecodeError, match="uint8") as ei:
        decoder(ex.SerializeToString())
    assert ei.value.feature == "depth"


def test_decoder_only_and_scene_consistency(record, decoded, data_dir):
    dec = mf.TfdsExampleDecoder.from_dir(data_dir, only=["metadata", "camera"])
    ex = dec(record)
    assert set(ex) == {"metadata", "camera"}
    with pytest.raises(ValueError):
        mf.TfdsExampleDecoder.from_dir(data_dir, only=["nope"])
    bad = dict(decoded["validation"][0].example)
    bad["metadata"] = dict(bad["metadata"], num_instances=np.uint16(5))
    with pytest.raises(mf.FeatureDecodeError, match="num_instances"):
        mf.example_to_kubric_scene(bad, "train")
    with pytest.raises(mf.MissingFeatureError):
        mf.example_to_kubric_scene({"metadata": {}}, "train")
