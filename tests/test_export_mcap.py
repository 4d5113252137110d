"""The predicted scene for Foxglove (model/export_mcap.py) against the schemas published in foxglove-sdk."""
import json

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from model import export_mcap as ex
from common.drawing import grid_indices
from pipeline.sources.mcap import _plain, _ProtobufDecoder
from .conftest import reader

pytest.importorskip("foxglove")
S, H, W = 4, 20, 28


@pytest.fixture(scope="module")
def prediction():
    rng = np.random.default_rng(0)
    images = rng.integers(0, 255, (S, H, W, 3), dtype=np.uint8)
    cam2world = np.tile(np.eye(4), (S, 1, 1))
    cam2world[:, :3, :3] = Rotation.from_rotvec(rng.normal(size=(S, 3)) * 0.3).as_matrix()
    cam2world[:, :3, 3] = rng.normal(size=(S, 3))
    k = np.array([[30.0, 0, 13.5], [0, 31.0, 9.5], [0, 0, 1]])
    tracks = (rng.normal(size=(S, H, W, 3)) + [0, 0, 3]).astype(np.float32)
    return images, cam2world, np.repeat(k[None], S, 0), tracks


def write(path, prediction, encoding):
    images, c2w, k, tracks = prediction
    return ex.write_scene_mcap(path, images, c2w, k, tracks, 10.0, grid_indices(H, W, 12), encoding=encoding,
                               point_stride=1, tail=2)


def read_all(path):
    from mcap.reader import make_reader

    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        msgs = [(schema, channel, message) for schema, channel, message in reader.iter_messages(log_time_order=True)]
    return summary, msgs


def test_json_schemas_match_the_published_descriptors(monkeypatch):
    assert ex.schema_mismatches() == []
    bad = json.loads(json.dumps(ex.SCHEMAS))
    bad["foxglove.FrameTransform"]["properties"]["child_frame"] = {"type": "string"}  # a misspelt field
    bad["foxglove.PointCloud"]["properties"]["point_stride"] = {"type": "number"}  # a uint32 as a float
    monkeypatch.setattr(ex, "SCHEMAS", bad)
    got = ex.schema_mismatches()
    assert any("child_frame: not a field of foxglove.FrameTransform" in m for m in got)
    assert any("point_stride: JSON number for TYPE_FIXED32" in m or "point_stride: JSON number" in m for m in got)


def test_json_scene_messages_fit_the_published_schemas(tmp_path, prediction):
    counts = write(tmp_path / "scene.mcap", prediction, "json")
    assert counts == {t: S for t in ex.TOPICS}
    summary, msgs = read_all(tmp_path / "scene.mcap")
    assert len(msgs) == 5 * S
    for schema, channel, message in msgs:
        assert schema.encoding == "jsonschema" and channel.message_encoding == "json"
        ex.check_json_message(message.data, schema.name)
    tf = json.loads(next(m.data for _, c, m in msgs if c.topic == "/tf"))
    tf["translation"]["x"] = "1.0"  # a string where the schema has a double
    with pytest.raises(TypeError):
        ex.check_json_message(json.dumps(tf).encode(), "foxglove.FrameTransform")
    tf["translation"] = {"x": 1.0, "q": 2.0}
    with pytest.raises(ValueError, match="foxglove.Vector3 has no field 'translation.q'"):
        ex.check_json_message(json.dumps(tf).encode(), "foxglove.FrameTransform")


def test_protobuf_scene_written_by_the_sdk_opens_back(tmp_path, prediction):
    images, c2w, k, tracks = prediction
    path = tmp_path / "scene.mcap"
    counts = write(path, prediction, "protobuf")
    assert counts == {t: S for t in ex.TOPICS}
    summary, msgs = read_all(path)
    topics = {c.topic: summary.schemas[c.schema_id] for c in summary.channels.values()}
    assert {t: s.name for t, s in topics.items()} == ex.TOPICS
    for topic, schema in topics.items():  # the SDK's own published schema, byte for byte
        assert schema.encoding == "protobuf" and schema.data == ex.published_schema(schema.name)[0].data
    decoder = _ProtobufDecoder()
    by_topic = {}
    for schema, channel, message in msgs:
        assert channel.message_encoding == "protobuf"
        by_topic.setdefault(channel.topic, []).append((message.log_time, _plain(decoder.decode(schema, message.data))))
    for t in range(S):
        cloud = by_topic["/pred/points"][t][1]
        rec = np.frombuffer(cloud["data"], dtype=[("p", "<f4", 3), ("c", "u1", 4)])
        np.testing.assert_array_equal(rec["p"], tracks[t].reshape(-1, 3))
        np.testing.assert_array_equal(rec["c"][:, :3], images[0].reshape(-1, 3))
        assert [f["name"] for f in cloud["fields"]] == ["x", "y", "z", "red", "green", "blue", "alpha"]
        lines = by_topic["/pred/tracks"][t][1]["entities"][0].get("lines", [])
        assert len(lines) == (1 if t else 0) and (not t or len(lines[0]["points"]) == 2 * 12 * min(t, 2))
    assert [lt for lt, _ in by_topic["/tf"]] == [int(t * 1e8) for t in range(S)]
    # and the platform's own Foxglove reader gets the predicted cameras back
    src = reader("mcap", path, window_length=S, chunk_windows=None)
    scene = src.read_scene(src.list_scenes()[0])
    np.testing.assert_allclose(scene.cam2world, c2w, atol=1e-9)
    np.testing.assert_allclose(scene.intrinsics, k)
    assert scene.extra_meta["source"]["world_frame"] == "world"


def test_unknown_encoding_is_refused(tmp_path, prediction):
    with pytest.raises(ValueError, match="mcap.encoding must be one of"):
        write(tmp_path / "scene.mcap", prediction, "cbor")
