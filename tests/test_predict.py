"""model.predict end to end on generated frames with a tiny random model; MCAP read back."""
from __future__ import annotations

import base64
import json

import cv2
import numpy as np
import pytest
import torch

from model import build_model
from model import checkpoint as ckpt_io
from model import predict
from model.frames import resize_frames
from common import cli

from .frames_support import write_frames

FRAMES = 4
TOPICS = {"/camera/image": "foxglove.CompressedImage", "/camera/calibration": "foxglove.CameraCalibration",
          "/tf": "foxglove.FrameTransform", "/pred/points": "foxglove.PointCloud",
          "/pred/tracks": "foxglove.SceneUpdate"}


@pytest.fixture(scope="module")
def frames_dir(tmp_path_factory):
    return write_frames(tmp_path_factory.mktemp("frames"), seed=1, frames=FRAMES)


@pytest.fixture(scope="module")
def run(frames_dir, tmp_path_factory):
    out = tmp_path_factory.mktemp("pred")
    summary = predict.main([f"input={frames_dir}", "ckpt=none", "model=tiny", f"out={out}", "long_side=56",
                            "device=cpu", "mcap.point_stride=1", "mcap.max_tracks=30", "mcap.tail=2"])
    return out, summary


def test_released_resizing():
    from model.config import ModelConfig

    patch = ModelConfig.named("giant").patch_size  # the model config's patch size (14), as callers pass it
    sizes = [resize_frames([np.zeros((h, w, 3), np.uint8)], 518, patch).shape[1:3]
             for h, w in ((480, 854), (500, 500), (854, 480), (60, 90))]
    assert sizes == [(294, 518), (518, 518), (518, 294), (350, 518)]


def test_predict_writes_every_file(run):
    out, summary = run
    assert summary["checkpoint"]["random_weights"] is True and summary["frames"] == FRAMES
    h, w = summary["size_hw"]
    assert (h, w) == (42, 56)  # 60x90 -> long side 56, short side round(37.3 / 14) * 14
    with np.load(out / "predictions.npz", allow_pickle=False) as z:
        n = z["weights"].shape[-1]
        shapes = {k: z[k].shape for k in z.files}
        assert bool(z["random_weights"])
        tracks, cam2world = z["tracks"], z["cam2world"]
    assert shapes["images"] == (FRAMES, h, w, 3) and shapes["depth"] == (FRAMES, h, w)
    assert shapes["cam2world"] == (FRAMES, 4, 4) and shapes["intrinsics"] == (FRAMES, 3, 3)
    assert shapes["weights"] == (h, w, n) and shapes["twists"] == (FRAMES, n, 6)
    assert shapes["tracks"] == (FRAMES, h, w, 3) and shapes["points0"] == (h, w, 3)
    assert np.isfinite(tracks).all()

    cap = cv2.VideoCapture(str(out / summary["files"]["video"]))
    count = 0
    while cap.read()[0]:
        count += 1
    assert count == FRAMES
    png = cv2.imread(str(out / "assignment.png"))
    assert png.shape == (h, w, 3)
    for t, name in enumerate(summary["files"]["ply"]):
        data = (out / name).read_bytes()
        header, body = data.split(b"end_header\n", 1)
        assert b"element vertex %d" % (h * w) in header and len(body) == h * w * 15
        xyz = np.frombuffer(body, dtype=[("p", "<f4", 3), ("c", "u1", 3)])["p"]
        np.testing.assert_allclose(xyz, tracks[t].reshape(-1, 3), rtol=1e-6)
    assert len(summary["files"]["ply"]) == FRAMES
    assert json.loads((out / "summary.json").read_text())["files"]["mcap"]["path"] == "scene.mcap"


def test_mcap_reads_back(run):
    from mcap.reader import make_reader

    out, summary = run
    h, w = summary["size_hw"]
    with np.load(out / "predictions.npz", allow_pickle=False) as z:
        tracks, cam2world, intr = z["tracks"], z["cam2world"], z["intrinsics"]
    with open(out / "scene.mcap", "rb") as f:
        reader = make_reader(f)
        summ = reader.get_summary()
        topics = {c.topic: summ.schemas[c.schema_id].name for c in summ.channels.values()}
        assert topics == TOPICS
        assert all(summ.schemas[c.schema_id].encoding == "jsonschema" and c.message_encoding == "json"
                   for c in summ.channels.values())
        counts = {summ.channels[cid].topic: n for cid, n in summ.statistics.channel_message_counts.items()}
        assert counts == {t: FRAMES for t in TOPICS}
        msgs = {t: [] for t in TOPICS}
        for _, channel, message in reader.iter_messages(log_time_order=True):
            msgs[channel.topic].append((message.log_time, json.loads(message.data)))
    for t in range(FRAMES):
        img = msgs["/camera/image"][t][1]
        assert img["format"] == "jpeg"
        dec = cv2.imdecode(np.frombuffer(base64.b64decode(img["data"]), np.uint8), cv2.IMREAD_COLOR)
        assert dec.shape == (h, w, 3)
        np.testing.assert_allclose(msgs["/camera/calibration"][t][1]["K"], intr[t].reshape(-1), rtol=1e-6)
        tf = msgs["/tf"][t][1]
        assert (tf["parent_frame_id"], tf["child_frame_id"]) == ("world", "camera")
        np.testing.assert_allclose([tf["translation"][k] for k in "xyz"], cam2world[t, :3, 3], rtol=1e-6, atol=1e-7)
        cloud = msgs["/pred/points"][t][1]
        rec = np.frombuffer(base64.b64decode(cloud["data"]), dtype=[("p", "<f4", 3), ("c", "u1", 4)])
        assert cloud["point_stride"] == 16 and rec.size == h * w
        np.testing.assert_allclose(rec["p"], tracks[t].reshape(-1, 3), rtol=1e-6)
        lines = msgs["/pred/tracks"][t][1]["entities"][0]["lines"]
        assert len(lines) == (1 if t else 0)
        if t:
            assert len(lines[0]["points"]) == 2 * 30 * min(t, 2)
    times = [lt for lt, _ in msgs["/tf"]]
    assert times == sorted(times) and times[1] - times[0] == int(1e9 / 10)


def test_video_input_and_grouping(frames_dir, tmp_path):
    video = tmp_path / "clip.mp4"
    writer = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"mp4v"), 5.0, (90, 60))
    for p in sorted(frames_dir.iterdir()):
        writer.write(cv2.imread(str(p)))
    writer.release()
    out = tmp_path / "out"
    summary = predict.main([f"input={video}", "ckpt=none", "model=tiny", f"out={out}", "long_side=56",
                            "outputs.ply=false", "outputs.mcap=false", "outputs.video=gif", "max_frames=3",
                            "grouping.enabled=true", "grouping.min_cluster_size=40", "grouping.min_samples=5"])
    assert summary["frames"] == 3 and summary["fps"] == 5.0
    assert summary["files"]["video"] == "tracks.gif" and (out / "groups.png").exists()
    with np.load(out / "predictions.npz", allow_pickle=False) as z:
        labels, weights = z["labels"], z["weights"]
        assert "tracks_raw" in z.files and "mcap" not in summary["files"]
    for k in np.unique(labels):  # grouped weights are constant per cluster
        assert np.ptp(weights[labels == k], axis=0).max() < 1e-6


def test_checkpoint_kinds(tmp_path):
    """Every ckpt= kind loads the same weights; training checkpoints are told apart by their
    entries (the trainer's component layout and the flat layout before it), not a format string."""
    from train import checkpointing
    from train.state import TrainState

    torch.manual_seed(1)
    model = build_model("tiny").eval()
    ref = {k: v.clone() for k, v in model.state_dict().items()}
    ckpt_io.save(model, tmp_path / "stage-I.safetensors")
    opt = torch.optim.SGD(model.parameters(), lr=0.1)
    (tmp_path / "run").mkdir()
    components = checkpointing.save(tmp_path / "run", 7, {"model": model, "optimizer": opt, "train_state": TrainState(step=7)}, 0)
    flat = tmp_path / "step-00000003.pt"  # the layout before components: step, stage, ... at the top
    torch.save({"format": checkpointing.FORMAT, "model": model.state_dict(), "optimizer": opt.state_dict(),
                "step": 3, "stage_index": 0, "stage": "I", "stage_step": 3, "stage_done": False,
                "counters": {}, "data_position": {}, "rng": {}}, flat)
    released = {ckpt_io.to_released(k): v for k, v in model.state_dict().items()}
    torch.save(released, tmp_path / "sm4rt.pt")
    torch.save({"model": released}, tmp_path / "wrapped.pt")  # released names under "model", nothing else
    # the released trainer's checkpoint-last.pth layout (its pickled args left out): a step, no stage
    torch.save({"model": released, "optimizer": {}, "epoch": 2, "step": 5}, tmp_path / "checkpoint-last.pth")
    for path, kind in ((tmp_path / "stage-I.safetensors", "platform"), (components, "trainer-step"),
                       (flat, "trainer-step"), (tmp_path / "run", "trainer-step"), (tmp_path / "sm4rt.pt", "released"),
                       (tmp_path / "wrapped.pt", "released"), (tmp_path / "checkpoint-last.pth", "released"),
                       (tmp_path, "platform")):  # folder: stage file first
        loaded, info = ckpt_io.load_model(path, "tiny")
        assert info["kind"] == kind and not info["random_weights"] and not loaded.training, path
        for k, v in loaded.state_dict().items():
            assert torch.equal(v, ref[k]), k
    assert not ckpt_io.is_training_checkpoint({"model": released})
    assert not ckpt_io.is_training_checkpoint({"step": 3, "stage": "I", "model": "not a state dict"})


def test_bad_arguments_are_reported(capsys):
    """One line on stderr and exit status 2 (common.cli; more cases in test_cli_errors.py)."""
    for argv, message in ((["ckpt=none"], "error: missing required value(s): input=..."),
                          (["input=x", "ckpt=none", "no_such_key=1"], "error: unknown key 'no_such_key'")):
        with pytest.raises(SystemExit) as exc:
            cli.load_config("predict", argv)
        assert exc.value.code == 2 and capsys.readouterr().err.startswith(message)
