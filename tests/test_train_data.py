"""The loader: batch contract, clip geometry (re-anchoring, scale, crops), determinism and
restart positions, corrupt shards."""
import dataclasses
import shutil

import numpy as np
import pytest
import torch

from common import geometry
from train import data, targets
from train.clips import ClipConfig, ColourJitter

from .conftest import JPEG_QUALITY
from .train_support import sample_shards

KW = dict(clip_frames=(4, 6), stride_max=2, crop_sizes=[(56, 56), (42, 70)], zoom=(1.0, 1.3),
          jitter={"enabled": True, "prob": 1.0, "brightness": 0.5, "contrast": 0.5, "saturation": 0.5, "hue": 0.1})
# The rest of the settings a run takes from conf/data/*.yaml (LoaderConfig has no defaults for them).
STREAM = dict(max_tracks=1024, batch_size=1, num_workers=0, shuffle_buffer=8, clips_per_window=1, worker_mode="process")


def build_loader(**kw):
    """train.data.build_loader with these tests' settings (KW, STREAM) unless given."""
    return data.build_loader(**{**KW, **STREAM, **kw})


@pytest.fixture(scope="module")
def root(tmp_path_factory):
    return sample_shards(tmp_path_factory)


def test_batches_follow_the_contract(root):
    loader = build_loader(shards=root / "kubric" / "train", batch_size=2, num_workers=0, seed=1,
                          batches_per_epoch=3, **KW)
    loader.set_position(0, 0)
    batches = list(loader)
    assert len(batches) == 3
    for b in batches:
        bs, s, h, w, _ = b["images"].shape
        assert bs == 2 and 4 <= s <= 6 and (h, w) in ((56, 56), (42, 70)) and b["images"].dtype == torch.uint8
        assert b["depth"].shape == (2, s, h, w) and b["instance_map"].shape == (2, h, w)
        assert b["instance_se3"].shape[:2] == (2, s) and torch.all(b["motion"] == 1)
        # World = the clip's first camera; the first frame's instance transforms are the identity.
        assert torch.allclose(b["cam2world"][:, 0], torch.eye(4), atol=1e-5)
        assert torch.allclose(b["instance_se3"][:, 0], torch.eye(4), atol=1e-5)
        for i in range(2):
            scale = geometry.normalise_depth_scene(b["depth"][i].numpy(), b["intrinsics"][i].numpy().astype(np.float64),
                                                   b["cam2world"][i].numpy().astype(np.float64))
            assert scale == pytest.approx(1.0, rel=1e-4)
    assert len({tuple(b["episode"].tolist()) for b in batches}) == 3


def test_crop_size_must_be_a_multiple_of_14(root):
    with pytest.raises(ValueError, match="multiple of 14"):
        build_loader(shards=root / "kubric" / "train", crop_sizes=[(50, 56)], batches_per_epoch=1)


def test_dense_targets_reproject_onto_later_depth(root):
    """GT tracks built on the device, projected with the cropped intrinsics and re-anchored
    cameras, land where the later frame sees the same depth (visible static points)."""
    loader = build_loader(shards=root / "kubric" / "train", batch_size=1, num_workers=0, seed=3,
                          batches_per_epoch=2, **KW)
    loader.set_position(0, 0)
    for batch in loader:
        tg = targets.prepare(batch, "cpu", jitter=False)
        s = tg["depth"].shape[1]
        t = s - 1
        pts = tg["tracks"][0, t][tg["valid"][0, 0]]  # (n,3) world positions at frame t
        w2c = torch.linalg.inv(tg["cam2world"][0, t])
        cam = pts @ w2c[:3, :3].T + w2c[:3, 3]
        k = tg["intrinsics"][0, t]
        u = (cam[:, 0] / cam[:, 2] * k[0, 0] + k[0, 2]).round().long()
        v = (cam[:, 1] / cam[:, 2] * k[1, 1] + k[1, 2]).round().long()
        h, w = tg["depth"].shape[-2:]
        inside = (u >= 0) & (u < w) & (v >= 0) & (v < h) & (cam[:, 2] > 0)
        seen = tg["depth"][0, t][v[inside], u[inside]]
        rel = (seen - cam[inside, 2]).abs() / cam[inside, 2]
        ok = rel[seen > 0]
        assert ok.numel() > 100
        assert (ok < 0.02).float().mean() > 0.8  # occlusions and edges take the rest
        # Background does not move; foreground does.
        bg, fg = tg["bg"][0], tg["fg"][0]
        assert torch.allclose(tg["tracks"][0, :, bg], tg["points0"][0, bg].expand(s, -1, -1), atol=1e-5)
        if fg.any():
            assert (tg["tracks"][0, t, fg] - tg["points0"][0, fg]).norm(dim=-1).max() > 1e-3


def test_colour_jitter_is_one_draw_per_clip():
    frame = torch.rand(1, 1, 3, 8, 8)
    images = frame.expand(1, 3, 3, 8, 8)
    out = targets.colour_jitter(images, torch.tensor([[1.3, 0.8, 1.2, 0.05]]))
    assert torch.allclose(out[:, 0], out[:, 2]) and not torch.allclose(out, images)
    same = targets.colour_jitter(images, torch.tensor([[1.0, 1.0, 1.0, 0.0]]))
    assert torch.allclose(same, images, atol=1e-5)
    # Per clip of a batch: clip 1 keeps the identity draw, clip 0 its own.
    pair = targets.colour_jitter(torch.cat([images, images]), torch.tensor([[1.3, 0.8, 1.2, 0.05], [1.0, 1.0, 1.0, 0.0]]))
    assert torch.allclose(pair[0], out[0], atol=1e-6) and torch.allclose(pair[1], images[0], atol=1e-5)


@pytest.mark.parametrize("workers", [0, 2])
def test_restart_position_gives_identical_batches(root, workers):
    loader = build_loader(shards=root / "kubric" / "train", batch_size=1, num_workers=workers, seed=5,
                          batches_per_epoch=5, **KW)
    loader.set_position(1, 0)
    full = list(loader)
    loader.set_position(1, 3)  # odd start: lanes must be re-assigned to workers
    tail = list(loader)
    assert [int(b["batch_index"]) for b in tail] == [3, 4]
    for a, b in zip(full[3:], tail):
        assert all(torch.equal(a[k], b[k]) for k in a)
    loader.set_position(1, 3, decode_replay=False)  # nothing failed: replay without decoding
    fast = list(loader)
    assert len(fast) == 2 and all(torch.equal(a[k], b[k]) for a, b in zip(full[3:], fast) for k in a)
    loader.set_position(2, 0)
    other = list(loader)
    assert not torch.equal(other[0]["episode"], full[0]["episode"])


@pytest.mark.parametrize("per_window", [1, 3])
def test_replay_without_decoding_decodes_only_the_batches_served(root, monkeypatch, per_window):
    from train import data as data_mod

    kw = dict(shards=root / "kubric" / "train", batch_size=2, seed=8, batches_per_epoch=6,
              clips_per_window=per_window, **KW)
    loader = build_loader(**kw)
    loader.set_position(0, 0)
    full = list(loader)
    made = []
    real = data_mod.make_clip_from_raw
    monkeypatch.setattr(data_mod, "make_clip_from_raw", lambda *a, **k: made.append(1) or real(*a, **k))
    for decode_replay, clips in ((True, 12), (False, 4)):  # 6 batches x 2 clips, or only the last 2 batches'
        made.clear()
        loader.set_position(0, 4, decode_replay=decode_replay)
        tail = list(loader)
        assert len(tail) == 2 and len(made) == clips
        assert all(torch.equal(a[k], b[k]) for a, b in zip(full[4:], tail) for k in a)


def test_mixture_and_ranks_differ(root):
    shards = {"a": root / "kubric" / "train", "b": root / "kubric" / "validation"}
    seen = []
    for rank in (0, 1):
        loader = build_loader(shards=shards, weights={"a": 0.5, "b": 0.5}, batch_size=1, seed=0, rank=rank,
                              world_size=2, batches_per_epoch=8, **KW)
        loader.set_position(0, 0)
        seen.append(list(loader))
    ids = [torch.cat([b["episode"] for b in bs]) for bs in seen]
    assert set(ids[0].tolist()).isdisjoint(ids[1].tolist())
    differ = [x["images"].shape != y["images"].shape or not torch.equal(x["images"], y["images"]) for x, y in zip(*seen)]
    assert sum(differ) >= 6
    datasets = torch.cat([b["dataset"] for bs in seen for b in bs])
    assert {0, 1} <= set(datasets.tolist())


def test_corrupt_shards_are_skipped_and_counted(root, tmp_path):
    folder = tmp_path / "mixed"
    shutil.copytree(root / "kubric" / "train", folder)
    (folder / "garbage.tar").write_bytes(b"this is not a tar file" * 100)
    good = sorted(folder.glob("kubric-*.tar"))[0].read_bytes()
    (folder / "truncated.tar").write_bytes(good[: len(good) // 3])
    loader = build_loader(shards=folder, batch_size=1, seed=0, batches_per_epoch=12, **KW)
    loader.set_position(0, 0)
    with pytest.warns(UserWarning, match="skipping unreadable"):
        batches = list(loader)
    assert len(batches) == 12
    assert sum(int(b["errors"]) for b in batches) > 0


def test_every_shard_file_is_closed_including_mid_shard_and_corrupt_ones(root, tmp_path):
    import gc
    import warnings

    folder = tmp_path / "mixed"
    shutil.copytree(root / "kubric" / "train", folder)
    good = sorted(folder.glob("kubric-*.tar"))[0].read_bytes()
    (folder / "truncated.tar").write_bytes(good[: len(good) // 3])
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        for epochs, batches in ((1, 1), (2, 5)):  # one batch: the epoch ends inside a shard
            loader = build_loader(shards=folder, batch_size=1, seed=0, batches_per_epoch=batches, **KW)
            for epoch in range(epochs):
                loader.set_position(epoch, 0)
                assert len(list(loader)) == batches
        del loader
        gc.collect()
    assert [str(w.message) for w in caught if issubclass(w.category, ResourceWarning)] == []


JITTER = ColourJitter(enabled=True, prob=1.0, brightness=0.3, contrast=0.0, saturation=0.0, hue=0.0)
CLIP_CFG = ClipConfig(stride_max=2, zoom=(1.0, 1.2), max_tracks=64, jitter=JITTER)


def _sparse_track_sample(frames: int, seed: int):
    """A sparse-track window (test_shards.make_sample without instances, 40 random tracks)."""
    from .test_shards import make_sample

    sample = make_sample(s=frames, h=56, w=84)
    sample.meta["motion"] = "sparse_tracks"
    sample.instance_map = sample.instance_se3 = None
    rng = np.random.default_rng(seed)
    sample.tracks = {"track_uv": rng.uniform(0, 80, (40, 2)), "track_xyz": rng.normal(size=(frames, 40, 3)) + [0, 0, 5],
                     "track_valid": np.ones((frames, 40), bool), "track_vis": rng.random((frames, 40)) > 0.2}
    return sample


def test_decoding_only_the_clip_frames_gives_the_same_clip():
    """make_clip_from_raw (decodes the clip's frames only) == make_clip on the full window, for a
    dense-rigid window and for a sparse-track window whose clip starts after frame 0."""
    import numpy as np

    from pipeline import shards as shard_io
    from train.clips import ClipSpec, make_clip, make_clip_from_raw

    from .test_shards import make_sample

    dense = make_sample(s=6, h=56, w=84)
    sparse = _sparse_track_sample(6, seed=5)
    cfg = CLIP_CFG
    spec = ClipSpec(frames=3, height=42, width=56)
    for sample in (dense, sparse):
        raw = shard_io.encode_sample(sample, JPEG_QUALITY)
        for seed in range(6):  # several draws: different strides and (sparse) start frames
            full = make_clip(shard_io.decode_sample(raw), spec, np.random.default_rng(seed), cfg)
            part = make_clip_from_raw(raw, spec, np.random.default_rng(seed), cfg)
            assert full.keys() == part.keys()
            for key in full:
                np.testing.assert_allclose(np.asarray(full[key], dtype=float), np.asarray(part[key], dtype=float),
                                           atol=1e-6, err_msg=key)


def _reference_decode(raw):
    """The window decode as it was before the loader's fast path: BGR decode + channel swap
    (image_files.decode_image) and an exp per depth pixel."""
    from pipeline import shards as shard_io
    from common.image_files import decode_image

    from .test_shards import _reference_depth

    sample = shard_io.decode_sample(raw, pixels=False)
    s = sample["meta"]["num_frames"]
    sample["rgb"] = np.stack([decode_image(raw[f"rgb.{t:03d}.jpg"]) for t in range(s)])
    sample["depth"] = _reference_depth([raw[f"depth.{t:03d}.png"] for t in range(s)], sample["meta"]["depth_encoding"])
    return sample


def test_fast_clip_path_is_bit_identical_to_the_old_decode_and_clip():
    """make_clip_from_raw (per-frame RGB decode, crop of the 16-bit codes, depth table, writing
    into given slots) gives exactly the clip of make_clip on the window decoded the old way: same
    pixels, same float32 depth bits, same cameras, for plain crops, zoomed (resized) crops and a
    nearest upsampling of depth, dense and sparse windows."""
    from pipeline import shards as shard_io
    from train.clips import ClipSpec, make_clip, make_clip_from_raw

    from .test_shards import make_sample

    rng = np.random.default_rng(2)
    dense = make_sample(s=6, h=56, w=84)
    dense.rgb = rng.integers(0, 256, dense.rgb.shape, dtype=np.uint8)
    sparse = make_sample(s=6, h=56, w=84)
    sparse.meta["motion"] = "sparse_tracks"
    sparse.instance_map = sparse.instance_se3 = None
    sparse.tracks = {"track_uv": rng.uniform(0, 80, (40, 2)), "track_xyz": rng.normal(size=(6, 40, 3)) + [0, 0, 5],
                     "track_valid": np.ones((6, 40), bool), "track_vis": rng.random((6, 40)) > 0.2}
    cases = [(ClipSpec(3, 42, 56), {"zoom": (1.0, 1.0)}), (ClipSpec(4, 42, 56), {"zoom": (1.1, 1.5)}),
             (ClipSpec(3, 70, 112), {"zoom": (1.0, 1.3)})]  # the last one enlarges (bicubic, nearest depth)
    for sample in (dense, sparse):
        raw = shard_io.encode_sample(sample, JPEG_QUALITY)
        old = _reference_decode(raw)
        for spec, zoom in cases:
            cfg = dataclasses.replace(CLIP_CFG, **zoom)
            for seed in range(4):
                for augment in (True, False):
                    want = make_clip(old, spec, np.random.default_rng(seed), cfg, augment)
                    slots = {"images": np.full((spec.frames, spec.height, spec.width, 3), 7, np.uint8),
                             "depth": np.full((spec.frames, spec.height, spec.width), -1, np.float32)}
                    for out in (None, slots):
                        got = make_clip_from_raw(raw, spec, np.random.default_rng(seed), cfg, augment, out=out)
                        assert got.keys() == want.keys()
                        for key in want:
                            a, b = np.asarray(want[key]), np.asarray(got[key])
                            assert a.dtype == b.dtype and a.shape == b.shape, key
                            assert np.array_equal(a, b), (key, spec, seed, augment)
                    assert got["images"] is slots["images"] and got["depth"] is slots["depth"]


def test_worker_batches_in_shared_memory_equal_in_process_batches(root):
    """One worker (same single lane as in-process): batches built in shared memory in the worker
    are the in-process batches, tensor for tensor; images stay uint8."""
    kw = dict(shards=root / "kubric" / "train", batch_size=2, seed=4, batches_per_epoch=3, **KW)
    here, there = build_loader(num_workers=0, **kw), build_loader(num_workers=1, **kw)
    here.set_position(0, 0)
    there.set_position(0, 0)
    a, b = list(here), list(there)
    assert len(a) == len(b) == 3
    for x, y in zip(a, b):
        assert x.keys() == y.keys() and x["images"].dtype == torch.uint8
        for k in x:
            assert x[k].dtype == y[k].dtype and torch.equal(x[k], y[k]), k


def test_collate_into_shared_memory_is_the_plain_collate():
    from train.clips import ClipSpec, collate, make_clip_from_raw
    from train.data import _BatchMemory
    from pipeline import shards as shard_io

    from .test_shards import make_sample

    raw = shard_io.encode_sample(make_sample(s=4, h=56, w=84), JPEG_QUALITY)
    spec = ClipSpec(3, 42, 56)
    clips = [make_clip_from_raw(raw, spec, np.random.default_rng(i), ClipConfig.centre_crop(1024)) for i in range(2)]
    plain = collate(clips, 3, 42, 56, 16)
    memory = _BatchMemory(shared=True)
    images = memory("images", (2, 3, 42, 56, 3), np.uint8)
    slotted = [make_clip_from_raw(raw, spec, np.random.default_rng(i), ClipConfig.centre_crop(1024), out={"images": images[i]}) for i in range(2)]
    shared = memory.tensors_for(collate(slotted, 3, 42, 56, 16, empty=memory))
    assert plain.keys() == shared.keys()
    for k in plain:
        assert isinstance(shared[k], torch.Tensor) and shared[k].is_shared(), k
        assert torch.equal(torch.from_numpy(np.asarray(plain[k])), shared[k]), k


def test_uint8_images_normalised_on_the_device_equal_float_images(root):
    """The loader ships uint8 images (11 MB per 24x294x518 clip instead of 44 MB as float32);
    targets.prepare turns them into the float [0, 1] images the released loader builds on the
    CPU (ToTensor: x / 255 in float32), bit for bit."""
    loader = build_loader(shards=root / "kubric" / "train", batch_size=2, num_workers=0, seed=2,
                          batches_per_epoch=1, **KW)
    loader.set_position(0, 0)
    batch = next(iter(loader))
    assert batch["images"].dtype == torch.uint8
    got = targets.prepare(batch, "cpu", jitter=False)["images"]
    want = torch.from_numpy(batch["images"].numpy().astype(np.float32) / 255.0).permute(0, 1, 4, 2, 3)
    assert got.dtype == torch.float32 and torch.equal(got, want)


def test_clips_cut_from_one_kept_window_equal_fresh_clips_and_decode_each_frame_once(monkeypatch):
    """A Window that keeps its frames gives, clip after clip, exactly the clips of a fresh decode
    (dense-rigid and sparse-track windows), and decodes each JPEG and depth PNG at most once."""
    from pipeline import shards as shard_io
    from train import clips as clips_mod
    from train.clips import ClipSpec, Window, make_clip_from_raw

    from .test_shards import make_sample

    sparse = _sparse_track_sample(8, seed=2)
    cfg = CLIP_CFG
    calls = []
    real_rgb, real_depth = shard_io.decode_rgb, shard_io.decode_depth_codes
    monkeypatch.setattr(clips_mod.shard_io, "decode_rgb", lambda data, what="": calls.append(what) or real_rgb(data, what))
    monkeypatch.setattr(clips_mod.shard_io, "decode_depth_codes",
                        lambda data, what="": calls.append(what) or real_depth(data, what))
    for sample in (make_sample(s=8, h=56, w=84), sparse):
        raw = shard_io.encode_sample(sample, JPEG_QUALITY)
        kept = Window(raw, keep_frames=True)
        calls.clear()
        for seed in range(5):  # different lengths, strides, starts (sparse), crops and jitter
            spec = ClipSpec(frames=3 + seed % 3, height=42, width=56)
            got = make_clip_from_raw(kept, spec, np.random.default_rng(seed), cfg)
            before = len(calls)
            want = make_clip_from_raw(raw, spec, np.random.default_rng(seed), cfg)
            del calls[before:]  # only the kept window's decodes are counted
            assert got.keys() == want.keys()
            for key in want:
                assert np.array_equal(np.asarray(got[key]), np.asarray(want[key])), key
        assert len(calls) == len(set(calls)) > 0  # every frame decoded at most once


def test_windows_repeat_and_stop_after_a_failure():
    from train.data import _windows

    out = list(_windows(iter([{"__key__": "a"}, {"__key__": "b"}]), 3))
    assert [w.key for w in out] == ["a"] * 3 + ["b"] * 3 and out[0] is out[2] and out[0].keep_frames
    assert not list(_windows(iter([{"__key__": "a"}]), 1))[0].keep_frames
    seen = []
    for window in _windows(iter([{"__key__": "a"}, {"__key__": "b"}]), 3):
        seen.append(window.key)
        window.failed = window.key == "a"
    assert seen == ["a", "b", "b", "b"]


@pytest.mark.parametrize("workers", [0, 2])
def test_clips_per_window_batches_restart_exactly_and_read_fewer_windows(root, workers, monkeypatch):
    """With clips_per_window = 3 a restart mid-epoch gives the same batches as a full pass, and the
    loader reads a third as many windows as clips."""
    kw = dict(shards=root / "kubric" / "train", batch_size=2, num_workers=workers, seed=4, batches_per_epoch=6,
              clips_per_window=3, **KW)
    loader = build_loader(**kw)
    loader.set_position(0, 0)
    full = list(loader)
    loader.set_position(0, 3)
    tail = list(loader)
    assert [int(b["batch_index"]) for b in tail] == [3, 4, 5]
    for a, b in zip(full[3:], tail):
        assert all(torch.equal(a[k], b[k]) for k in a)
    # Clips of one window: same scene, so the same depth pixels up to crop and scale; count the
    # windows directly instead, in process.
    from train import data as data_mod

    made = []
    real = data_mod.Window
    monkeypatch.setattr(data_mod, "Window", lambda raw, keep_frames: made.append(raw["__key__"]) or real(raw, keep_frames))
    one = build_loader(**{**kw, "num_workers": 0})
    one.set_position(0, 0)
    assert len(list(one)) == 6
    assert len(made) == 4  # 12 clips, 3 per window


def test_clips_per_window_must_be_positive(root):
    with pytest.raises(ValueError, match="clips_per_window"):
        build_loader(shards=root / "kubric" / "train", clips_per_window=0, batches_per_epoch=1)


@pytest.mark.parametrize("start", [0, 3])
def test_thread_lanes_give_the_batches_of_worker_processes(root, start):
    kw = dict(shards=root / "kubric" / "train", batch_size=2, num_workers=2, seed=6, batches_per_epoch=5,
              clips_per_window=2, **KW)
    procs, threads = build_loader(**kw), build_loader(**kw, worker_mode="thread")
    for loader in (procs, threads):
        loader.set_position(1, start)
    a, b = list(procs), list(threads)
    assert [int(x["batch_index"]) for x in b] == list(range(start, 5))
    assert len(a) == len(b)
    for x, y in zip(a, b):
        assert x.keys() == y.keys() and all(torch.equal(x[k], y[k]) for k in x)


def test_an_error_in_a_thread_lane_reaches_the_consumer(root, monkeypatch):
    from train.data import ClipStream

    real = ClipStream.lane_batches

    def failing(self, lane):
        if lane == 1:
            raise RuntimeError("lane 1 broke")
        yield from real(self, lane)

    monkeypatch.setattr(ClipStream, "lane_batches", failing)
    loader = build_loader(shards=root / "kubric" / "train", num_workers=2, worker_mode="thread", batches_per_epoch=4, **KW)
    loader.set_position(0, 0)
    with pytest.raises(RuntimeError, match="lane 1 broke"):
        list(loader)
    with pytest.raises(ValueError, match="worker_mode"):
        build_loader(shards=root / "kubric" / "train", worker_mode="fibre", batches_per_epoch=1)


def test_uncapped_tracks_pad_to_the_batch_and_count_each_clip():
    """max_tracks=None: every surviving track is kept, the batch pads to its largest clip (a clip
    with no surviving track included), and track_count says how many each clip had."""
    from train.clips import ClipSpec, collate, make_clip

    spec = ClipSpec(4, 42, 56)
    clips = []
    for seed, keep in ((0, None), (1, 0)):
        sample = _sparse_track_sample(6, seed)
        if keep == 0:
            sample.tracks["track_vis"][:] = False  # nothing visible at any clip start
        from pipeline import shards as shard_io

        raw = shard_io.decode_sample(shard_io.encode_sample(sample, JPEG_QUALITY))
        clips.append(make_clip(raw, spec, np.random.default_rng(seed), dataclasses.replace(CLIP_CFG, max_tracks=None), augment=False))
    n0 = clips[0]["track_count"]
    assert 0 < n0 <= 40 and clips[0]["track_uv"].shape == (n0, 2) and clips[1]["track_count"] == 0
    batch = collate(clips, 4, 42, 56, None)
    assert batch["track_uv"].shape == (2, n0, 2) and batch["track_xyz"].shape == (2, 4, n0, 3)
    assert batch["track_count"].tolist() == [n0, 0]
    np.testing.assert_array_equal(batch["track_uv"][0], clips[0]["track_uv"])
    assert not batch["track_valid"][1].any()
    capped = collate([make_clip(raw, spec, np.random.default_rng(0), dataclasses.replace(CLIP_CFG, max_tracks=8), augment=False)],
                     4, 42, 56, 8)
    assert capped["track_uv"].shape == (1, 8, 2)


def test_a_bad_jitter_key_stops_the_loader_config_by_name():
    """The clip settings are checked when the loader is configured, not in a worker (where a
    ValueError would be counted as a data error)."""
    bad = dict(KW, jitter={**KW["jitter"], "brightnes": 0.5})
    with pytest.raises(ValueError, match=r"data.jitter: unknown key\(s\) brightnes \(valid: enabled, prob"):
        data.LoaderConfig(shards={}, weights={}, **bad, **STREAM)
    missing = dict(KW, jitter={k: v for k, v in KW["jitter"].items() if k != "hue"})
    with pytest.raises(ValueError, match=r"data.jitter: missing key\(s\) hue"):
        data.LoaderConfig(shards={}, weights={}, **missing, **STREAM)
    cfg = data.LoaderConfig(shards={}, weights={}, **dict(KW, jitter=None), **STREAM).clip_config
    assert cfg.jitter is None and cfg.zoom == (1.0, 1.3) and cfg.max_tracks == 1024


def test_a_window_without_the_clip_asked_for_is_not_called_unreadable():
    """A ClipError (here: no valid depth in the crop) is skipped and counted like unreadable data,
    but its warning says the data is readable."""
    from train.clips import ClipError

    failures = data._Failures()
    with pytest.warns(UserWarning, match=r"cannot give this clip \(the data is readable\): ClipError: no valid depth"):
        failures(ClipError("no valid depth"))
    with pytest.warns(UserWarning, match="skipping unreadable shard data: OSError"):
        failures(OSError("truncated"))
    assert failures.count == 2


def test_the_documented_call_alone_takes_the_other_settings_from_conf_data(root):
    """`build_loader(shards=..., clip_frames=..., batch_size=..., num_workers=..., seed=...)` (its
    docstring's call, issue 27): what is not passed is conf/data/<data>.yaml's, the paper's by default."""
    from omegaconf import OmegaConf

    from train.config import CONF_DIR

    shards = root / "kubric" / "train"
    loader = data.build_loader(shards=shards, clip_frames=(4, 4), batch_size=1, num_workers=0, seed=0)
    paper = OmegaConf.to_container(OmegaConf.load(CONF_DIR / "data" / "paper.yaml"))
    assert loader.cfg.clip_frames == (4, 4) and loader.cfg.seed == 0  # given
    assert loader.cfg.zoom == tuple(paper["zoom"]) and loader.cfg.stride_max == paper["stride_max"]
    assert loader.cfg.crop_sizes == [tuple(hw) for hw in paper["crop_sizes"]] and loader.cfg.jitter == paper["jitter"]
    assert (loader.cfg.max_tracks, loader.cfg.shuffle_buffer) == (paper["max_tracks"], paper["shuffle_buffer"])
    smoke = data.build_loader(shards=shards, clip_frames=(4, 4), batch_size=1, num_workers=0, seed=0,
                              batches_per_epoch=1, data="smoke")
    smoke.set_position(0, 0)
    (batch,) = list(smoke)
    yaml = OmegaConf.load(CONF_DIR / "data" / "smoke.yaml")
    assert tuple(batch["images"].shape[2:4]) in {tuple(hw) for hw in yaml.crop_sizes}
    assert batch["track_uv"].shape[1] == yaml.max_tracks  # padded to smoke's cap (the paper's is null)
    with pytest.raises(FileNotFoundError, match=r"data options: \['paper', 'smoke'\]"):
        data.build_loader(shards=shards, clip_frames=(4, 4), batch_size=1, num_workers=0, seed=0, data="nope")
