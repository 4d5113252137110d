"""model.predict with windows reads its input lazily (model.frames.WindowedImages): the same
predictions.npz members, byte for byte, and the same summary as with every frame read and resized
up front (a video with stride / max_frames, and a folder), never more than one window of resized
frames held, and an unreadable video reported in one line."""
from __future__ import annotations

import json
import weakref
import zipfile

import cv2
import numpy as np
import pytest

from model import frames as frames_mod
from model import predict
from model.frames import read_frames, resize_frames

from .frames_support import write_frames

FRAMES = 12
ARGS = ["ckpt=none", "model=tiny", "long_side=56", "device=cpu", "outputs.ply=false", "outputs.mcap=false",
        "outputs.assignment=false", "window.frames=4", "window.overlap=2"]


@pytest.fixture(scope="module")
def frames_dir(tmp_path_factory):
    return write_frames(tmp_path_factory.mktemp("frames"), seed=3, frames=FRAMES)


@pytest.fixture(scope="module")
def video(frames_dir, tmp_path_factory):
    path = tmp_path_factory.mktemp("video") / "clip.mp4"
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), 8.0, (90, 60))
    for p in sorted(frames_dir.iterdir()):
        writer.write(cv2.imread(str(p)))
    writer.release()
    return path


class EagerImages:
    """The reference: every frame read and resized up front, windows sliced from the array."""

    def __init__(self, source, long_side, multiple, keep=None):
        self.array = resize_frames(list(source.frames()), long_side, multiple)
        self.shape, self.hw = self.array.shape, self.array.shape[1:3]
        for img in self.array:
            keep(img)

    def __getitem__(self, window):
        return self.array[window]

    def finish(self):
        pass


def members(path):
    """(name, bytes) of each member of an npz, in order (the zip's timestamps aside)."""
    with zipfile.ZipFile(path) as zf:
        return [(i.filename, zf.read(i)) for i in zf.infolist()]


def comparable(summary):
    """The summary without what differs between any two runs: timings, measured memory, out=."""
    s = json.loads(json.dumps(summary))
    s.pop("seconds")
    s["config"].pop("out")
    for w in s["window"]["windows"]:
        w.pop("forward_peak_bytes")
    return s


@pytest.mark.parametrize("kind, extra", [("video", ["stride=2", "max_frames=5"]), ("folder", [])])
def test_streamed_equals_eager(kind, extra, frames_dir, video, tmp_path, monkeypatch):
    src = video if kind == "video" else frames_dir
    argv = [f"input={src}", *ARGS, *extra]
    lazy = predict.main([*argv, f"out={tmp_path / 'lazy'}"])
    monkeypatch.setattr(predict, "WindowedImages", EagerImages)
    eager = predict.main([*argv, f"out={tmp_path / 'eager'}"])
    assert lazy["window"]["windowed"] and comparable(lazy) == comparable(eager)
    a, b = members(tmp_path / "lazy" / "predictions.npz"), members(tmp_path / "eager" / "predictions.npz")
    assert [n for n, _ in a] == [n for n, _ in b] and all(x == y for (_, x), (_, y) in zip(a, b))
    assert (tmp_path / "lazy" / "tracks.mp4").read_bytes() == (tmp_path / "eager" / "tracks.mp4").read_bytes()
    # the frames are those of the eager read, stride and max_frames as before
    frames, names, fps = read_frames(src, 5 if kind == "video" else None, 2 if kind == "video" else 1)
    with np.load(tmp_path / "lazy" / "predictions.npz", allow_pickle=False) as z:
        np.testing.assert_array_equal(z["images"], resize_frames(frames, 56, 14))
        assert z["frame_names"].tolist() == names
    if kind == "video":
        assert names == ["clip.mp4#0", "clip.mp4#2", "clip.mp4#4", "clip.mp4#6", "clip.mp4#8"] and fps == 4.0
        assert lazy["window"]["windows"][-1]["frames"] == [1, 5]
    assert not (tmp_path / "lazy" / ".windows").exists()


def test_held_frames_are_one_window(frames_dir, tmp_path, monkeypatch):
    """Live resized frames (and decoded ones) counted through a wrapper: at most one window."""
    live = {"resized": 0, "decoded": 0}
    peak = dict(live)

    def counted(kind, fn):
        def wrapper(*args):
            out = np.array(fn(*args), copy=True)  # owns its memory: alive while any view of it is
            live[kind] += 1
            peak[kind] = max(peak[kind], live[kind])
            weakref.finalize(out, lambda: live.__setitem__(kind, live[kind] - 1))
            return out
        return wrapper

    monkeypatch.setattr(frames_mod, "resize_frame", counted("resized", frames_mod.resize_frame))
    monkeypatch.setattr(frames_mod, "_read_image", counted("decoded", frames_mod._read_image))
    predict.main([f"input={frames_dir}", f"out={tmp_path / 'w'}", *ARGS, "outputs.video=false"])
    assert peak == {"resized": 4, "decoded": 2}  # window.frames=4; the first frame, kept, and the one decoded
    peak.update(resized=0, decoded=0)
    predict.main([f"input={frames_dir}", f"out={tmp_path / 'one'}", *ARGS, "outputs.video=false", "window=none"])
    assert peak["resized"] == FRAMES  # the one pass holds them all: the count sees it


def test_unreadable_video_is_one_line(video, tmp_path, capsys, monkeypatch):
    bad = tmp_path / "bad.mp4"
    bad.write_bytes(video.read_bytes()[: video.stat().st_size // 2])  # truncated: no index
    with pytest.raises(SystemExit) as exc:
        predict.main([f"input={bad}", f"out={tmp_path / 'o'}", *ARGS])
    err = capsys.readouterr().err.strip()
    assert exc.value.code == 2 and err.startswith(f"error: {bad} cannot be opened as a video") and "\n" not in err

    real = cv2.VideoCapture

    class FailsLater:  # the counting pass reads every frame; the frame reading fails at frame 5
        opened = []

        def __init__(self, path):
            self.cap, self.reads = real(path), 0
            FailsLater.opened.append(self)

        def read(self):
            self.reads += 1
            return (False, None) if len(FailsLater.opened) > 1 and self.reads > 5 else self.cap.read()

        def __getattr__(self, name):
            return getattr(self.cap, name)

    monkeypatch.setattr(cv2, "VideoCapture", FailsLater)
    with pytest.raises(SystemExit):
        predict.main([f"input={video}", f"out={tmp_path / 'late'}", *ARGS, "outputs.video=false"])
    err = [x for x in capsys.readouterr().err.splitlines() if x.startswith("error:")]  # after ckpt=none's banner
    assert len(err) == 1 and err[0].startswith(f"error: {video}: frame 5 cannot be decoded although the counting "
                                               "pass read 12 frames")
    assert not (tmp_path / "late" / ".windows").exists()
