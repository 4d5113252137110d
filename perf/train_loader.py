"""Loader throughput: clips/s per worker at 24 frames of 294x518, and scaling with workers,
against a per-file loader that reads the same scenes the way the released code does.

    python -m perf.train_loader [--out DIR] [--clips 24] [--workers 0 1 2] [--repeats 3] [--profile]
        [--clips-per-window 1 4 8] [--worker-modes process thread] [--resume-at N]

Data: the built-in sample generated at 518x518 (5 scenes, 24 frames), converted to shards at
long side 518. The per-file baseline writes each scene as the released Kubric layout
(`frames/000..023.png`, `static.png`, a dense float32 world-point tensor (1,24,518,518,3) as .npy
instead of .pt -- same bytes, no pickle) and reads it like `kubric_motion.py`: PIL open + RGB +
Lanczos resize to 518x518 + ToTensor per frame, the world points loaded whole, nearest-resized,
scaled, and turned into per-frame displacements. Ours decodes the shard window (JPEG + 16-bit
depth PNGs), picks the clip, crops 294x518, re-anchors and re-normalises; dense targets are then
built on the training device (not counted here: they are GPU work). `--clips-per-window k` also
times the loader cutting k clips from each decoded window (`data.clips_per_window`): the same
kind of clip, but k of them share one decode of the window's frames. `--worker-modes thread` also
times the loader's lanes as threads of this process (`data.worker_mode=thread`): no worker
processes, so no batch hand-off through shared memory.

Every process runs one thread (torch and OpenCV), so "per worker" is one core's worth of work;
each rate is the best of `--repeats` passes (the machine is shared) and the JSON records the load
average before and after. `cpu_ms_per_clip` is the CPU time the clip-making processes (the
workers, or this process when in-process) spent per clip: 1000 / it is a worker's rate on a core
of its own, which holds up better than wall-clock rates while others use the machine. `--profile` adds the per-step cost of one clip in one process (best of
several repetitions, ms): the image-decode floor (one JPEG, one 16-bit depth PNG at the sample's
518x518), the rest of `make_clip_from_raw`, `normalise_depth_scene`, collation, and writing the
batch into fresh shared memory (what a worker would pay to hand it to the main process if the
batch were not allocated there in the first place, `train.data._BatchMemory`). `--resume-at N`
adds the time to the first batch after a restart at batch N, replaying the skipped batches with
and without decoding (`Loader.set_position(..., decode_replay=...)`).
"""
from __future__ import annotations

import argparse
import datetime
import json
import os
import time
from pathlib import Path

import cv2
import numpy as np
import torch

from pipeline.job import run_job

from pipeline.sources import job_config
from pipeline.shards import dense_tracks, iter_samples
from pipeline.synthetic import write_sample_dataset
from train.data import build_loader

SIZE = 518


def make_data(out: Path) -> tuple[Path, Path]:
    shards, files = out / "shards", out / "perfile"
    if not (shards / "kubric" / "train").exists():
        raw = out / "raw"
        write_sample_dataset(raw / "train", num_scenes=5, seed=0, num_frames=24, height=SIZE, width=SIZE)
        run_job(job_config("kubric", raw, job={"output_dir": str(shards), "num_workers": 0, "progress": False,
                                               "resolution": {"long_side": SIZE}, "shard": {"max_samples": 8}}))
    if not files.exists():
        from PIL import Image

        for sample in iter_samples(shards / "kubric" / "train"):
            seq = files / sample["__key__"]
            (seq / "frames").mkdir(parents=True)
            for t, frame in enumerate(sample["rgb"]):
                Image.fromarray(frame).save(seq / "frames" / f"{t:03d}.png")
            static = (sample["instance_map"] == 0).astype(np.uint8) * 255
            Image.fromarray(static).save(seq / "static.png")
            tracks = np.nan_to_num(dense_tracks(sample)).astype(np.float32)[None]
            np.save(seq / "world_pts.npy", tracks)
            (seq / "scale.txt").write_text("1.0")
    return shards, files


def released_style_clip(seq: Path) -> dict:
    """One clip read as kubric_motion.py does (24 PNGs + the dense world-point tensor)."""
    from PIL import Image

    imgs = []
    for t in range(24):
        im = Image.open(seq / "frames" / f"{t:03d}.png").convert("RGB").resize((SIZE, SIZE), Image.LANCZOS)
        imgs.append(torch.from_numpy(np.asarray(im, np.float32) / 255.0).permute(2, 0, 1))
    pts = torch.from_numpy(np.load(seq / "world_pts.npy", allow_pickle=False))[0]
    pts = torch.nn.functional.interpolate(pts.permute(0, 3, 1, 2), size=(SIZE, SIZE), mode="nearest-exact")
    pts = pts.permute(0, 2, 3, 1) / float((seq / "scale.txt").read_text())
    disp = pts - pts[:1]
    seg = np.asarray(Image.open(seq / "static.png").convert("L").resize((SIZE, SIZE), Image.NEAREST)) != 0
    return {"img": torch.stack(imgs), "world_pt": pts[0], "disp": disp, "background": torch.from_numpy(seg)}


def time_perfile(files: Path, clips: int) -> float:
    seqs = sorted(p for p in files.iterdir() if p.is_dir())
    released_style_clip(seqs[0])  # warm the page cache like the shards get warmed
    t0 = time.perf_counter()
    for i in range(clips):
        released_style_clip(seqs[i % len(seqs)])
    return clips / (time.perf_counter() - t0)


def _cpu_s(pids: list[int]) -> float:
    """CPU seconds (user + system) used so far by these processes (Linux /proc)."""
    tick, total = os.sysconf("SC_CLK_TCK"), 0.0
    for pid in pids:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
        total += (int(fields[11]) + int(fields[12])) / tick
    return total


def time_ours(shards: Path, clips: int, workers: int, clips_per_window: int = 1,
              worker_mode: str = "process") -> tuple[float, float]:
    """(clips/s, CPU ms per clip of the process(es) making the clips: the worker(s), or this one)."""
    loader = build_loader(shards=shards / "kubric" / "train", clip_frames=(24, 24), crop_sizes=[(294, 518)],
                          batch_size=1, num_workers=workers, seed=0, batches_per_epoch=clips + max(workers, 1) * 2,
                          shuffle_buffer=2, stride_max=1, clips_per_window=clips_per_window,
                          worker_mode=worker_mode, zoom=(1.0, 1.0), jitter=None, max_tracks=1024)
    loader.set_position(0, 0)
    it = iter(loader)
    for _ in range(max(workers, 1) * 2):  # worker start-up and first shard opens are not throughput
        next(it)
    pids = [w.pid for w in getattr(it, "_workers", [])]
    cpu0, t0 = (_cpu_s(pids) if pids else time.process_time()), time.perf_counter()
    for _ in range(clips):
        next(it)
    wall = time.perf_counter() - t0
    cpu = (_cpu_s(pids) if pids else time.process_time()) - cpu0
    return clips / wall, cpu / clips * 1000


def time_restart(shards: Path, start: int) -> dict:
    """Seconds to the first batch after a restart at batch `start` (one lane, 24x294x518 clips):
    the skipped batches replayed with decoding (the safe default) and without (what the trainer
    uses when the epoch had no data error before `start`)."""
    out = {}
    for decode in (True, False):
        loader = build_loader(shards=shards / "kubric" / "train", clip_frames=(24, 24), crop_sizes=[(294, 518)],
                              batch_size=1, num_workers=0, seed=0, batches_per_epoch=start + 1, shuffle_buffer=2,
                              stride_max=1, zoom=(1.0, 1.0), jitter=None, max_tracks=1024, clips_per_window=1,
                              worker_mode="process")
        loader.set_position(0, start, decode_replay=decode)
        t0 = time.perf_counter()
        next(iter(loader))
        out["decode_replay_s" if decode else "fast_replay_s"] = time.perf_counter() - t0
    return out


def _best_ms(fn, repeats: int = 5, inner: int = 3) -> float:
    fn()
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        for _ in range(inner):
            fn()
        best = min(best, (time.perf_counter() - t0) / inner)
    return best * 1000


def profile_clip(shards: Path) -> dict:
    """Per-step cost (ms) of one 24-frame 294x518 clip from a 518x518 window, one thread."""
    from common import geometry
    from pipeline import shards as shard_io
    from train.clips import ClipConfig, ClipSpec, collate, make_clip_from_raw
    from train.data import _BatchMemory

    t0 = time.perf_counter()
    raws = list(shard_io.iter_raw_samples(shards / "kubric" / "train"))
    tar_ms = (time.perf_counter() - t0) / len(raws) * 1000
    raw = raws[1]
    frames = range(int(shard_io.decode_meta(raw)["num_frames"]))
    jpegs = [raw[f"rgb.{t:03d}.jpg"] for t in frames]
    pngs = [raw[f"depth.{t:03d}.png"] for t in frames]
    spec, cfg = ClipSpec(24, 294, 518), ClipConfig.centre_crop(None)
    jpeg_ms = _best_ms(lambda: [shard_io.decode_rgb(j) for j in jpegs]) / len(jpegs)
    bgr_ms = _best_ms(lambda: [cv2.imdecode(np.frombuffer(j, np.uint8), cv2.IMREAD_UNCHANGED) for j in jpegs]) / len(jpegs)
    png_ms = _best_ms(lambda: [shard_io.decode_depth_codes(p) for p in pngs]) / len(pngs)
    clip_ms = _best_ms(lambda: make_clip_from_raw(raw, spec, np.random.default_rng(0), cfg))
    clip = make_clip_from_raw(raw, spec, np.random.default_rng(0), cfg)
    depth = clip["depth"] * np.float32(1.0)
    norm_ms = _best_ms(lambda: geometry.normalise_depth_scene(depth, clip["intrinsics"].astype(np.float64),
                                                              clip["cam2world"].astype(np.float64)))
    collate_ms = _best_ms(lambda: collate([clip], 24, 294, 518, 1024))
    batch = collate([clip], 24, 294, 518, 1024)

    def to_shared():
        memory = _BatchMemory(shared=True)
        for name, array in batch.items():
            memory(name, array.shape, array.dtype)[...] = array
    shared_ms = _best_ms(to_shared)
    decode_ms = len(jpegs) * jpeg_ms + len(pngs) * png_ms
    return {"tar_read_per_sample_ms": tar_ms, "jpeg_518_rgb_ms": jpeg_ms, "jpeg_518_bgr_no_swap_ms": bgr_ms,
            "png16_518_ms": png_ms, "decode_floor_24_frames_ms": decode_ms,
            "make_clip_from_raw_ms": clip_ms, "of_which_not_decode_ms": clip_ms - decode_ms,
            "of_which_normalise_depth_scene_ms": norm_ms, "collate_ms": collate_ms,
            "batch_to_fresh_shared_memory_ms": shared_ms,
            "batch_bytes": int(sum(np.asarray(v).nbytes for v in batch.values())),
            "decode_floor_clips_per_s": 1000 / decode_ms}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--out", type=Path, default=Path("outputs/bench_loader"))
    ap.add_argument("--clips", type=int, default=24)
    ap.add_argument("--workers", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--repeats", type=int, default=1)
    ap.add_argument("--profile", action="store_true")
    ap.add_argument("--clips-per-window", type=int, nargs="+", default=[1],
                    help="data.clips_per_window values to time (k > 1: k clips per decoded window)")
    ap.add_argument("--worker-modes", nargs="+", default=["process"], choices=["process", "thread"],
                    help="data.worker_mode values to time for worker counts > 0")
    ap.add_argument("--resume-at", type=int, default=None,
                    help="also time a restart at this batch (replay with and without decoding)")
    args = ap.parse_args()
    torch.set_num_threads(1)
    cv2.setNumThreads(1)  # inherited by the loader's worker processes
    shards, files = make_data(args.out)
    res = {"date": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
           "load_before": os.getloadavg(), "cpus": os.cpu_count()}
    res["perfile_clips_per_s"] = max(time_perfile(files, max(4, args.clips // 4)) for _ in range(args.repeats))
    for k in args.clips_per_window:
        for mode in args.worker_modes:
            tag = ("ours" if k == 1 else f"ours_per_window{k}") + ("" if mode == "process" else "_threads")
            for w in args.workers:
                if w == 0 and mode == "thread":
                    continue  # in-process is one and the same
                runs = [time_ours(shards, args.clips, w, k, mode) for _ in range(args.repeats)]
                res[f"{tag}_workers{w}_clips_per_s"] = max(r[0] for r in runs)
                res[f"{tag}_workers{w}_cpu_ms_per_clip"] = min(r[1] for r in runs)
    if args.profile:
        res["profile_ms"] = profile_clip(shards)
    if args.resume_at is not None:
        res[f"restart_at_{args.resume_at}"] = time_restart(shards, args.resume_at)
    res["load_after"] = os.getloadavg()
    print(json.dumps(res, indent=1))


if __name__ == "__main__":
    main()
