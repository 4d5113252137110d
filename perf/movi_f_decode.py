"""Records/s for reading the TFDS MOVi-F release (pipeline/sources/movi_f.py), 1 and 2 processes.

    python perf/movi_f_decode.py [--repeat 48] [--out perf/RESULTS-movi_f.md]

Input: the test fixture's genuine 128x128 record (tests/fixtures/movi_f_tfds, the validation video
900) repeated into two temporary shards of ``--repeat`` records each, plus a synthetic 512x512 variant
(the fixture's frames upscaled and re-encoded as PNG, flows tiled, features.json patched) so
the full-resolution release's cost can be estimated. Stages timed per record:

* ``read``: TFRecord framing + both CRCs
* ``parse``: + ``tf.train.Example`` parse into NumPy
* ``decode``: + full TFDS feature decoding (PNG decode of video/segmentations/depth/normal/
  object_coordinates, uint16 flows, instances, ragged fields)
* ``scene``: + ``example_to_kubric_scene`` (depth range decode, float object coordinates)

1 process reads both shards in turn; 2 processes read one shard each (multiprocessing, spawn).
"""
from __future__ import annotations

import argparse
import datetime as _dt
import multiprocessing as mp
import os
import platform
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from pipeline.sources import movi_f as mf  # noqa: E402
from pipeline.sources import tfrecord as tfr  # noqa: E402
from tests.fixtures.movi_f_record import write_movi_f_tfds  # noqa: E402

STAGES = ("read", "parse", "decode", "scene")


def _run_stage(args) -> int:
    path, data_dir, stage = args
    dec = mf.TfdsExampleDecoder.from_dir(data_dir)
    n = 0
    for rec in tfr.iter_records(path):
        if stage != "read":
            flat = tfr.parse_example(rec.data)
            if stage in ("decode", "scene"):
                ex = dec(flat)
                if stage == "scene":
                    mf.example_to_kubric_scene(ex, "train")
        n += 1
    return n


def _warm(_: int) -> int:
    time.sleep(0.2)
    return os.getpid()


def _upscale_record(data: bytes, factor: int) -> bytes:
    import cv2

    ex = tfr.Example.FromString(data)
    feats = ex.features.feature
    for key in ("video", "segmentations", "depth", "normal", "object_coordinates"):
        vals = feats[key].bytes_list.value
        for i, b in enumerate(list(vals)):
            im = cv2.imdecode(np.frombuffer(b, np.uint8), cv2.IMREAD_UNCHANGED)
            interp = cv2.INTER_NEAREST if key == "segmentations" else cv2.INTER_LINEAR
            im = cv2.resize(im, None, fx=factor, fy=factor, interpolation=interp)
            vals[i] = cv2.imencode(".png", im)[1].tobytes()
    for key in ("forward_flow", "backward_flow"):
        v = np.array(feats[key].int64_list.value).reshape(24, 128, 128, 2)
        v = np.repeat(np.repeat(v, factor, 1), factor, 2)
        del feats[key].int64_list.value[:]
        feats[key].int64_list.value.extend(v.ravel().tolist())
    for key in ("metadata/width", "metadata/height"):
        feats[key].int64_list.value[0] *= factor
    return ex.SerializeToString()


def _make_dataset(tmp: Path, res: int, repeat: int) -> tuple[Path, list[Path]]:
    fixture = write_movi_f_tfds(tmp / "fixture")
    src = mf.find_movi_f_dir(fixture, "128x128")
    recs = [r.data for sh in mf.list_movi_f_shards(fixture, "validation", "128x128")
            for r in tfr.iter_records(sh.path)]
    spec = (src / "features.json").read_text()
    if res != 128:
        recs = [_upscale_record(r, res // 128) for r in recs]
        spec = spec.replace('"128"', f'"{res}"')
    d = tmp / f"movi_f/{res}x{res}/1.0.0"
    d.mkdir(parents=True)
    (d / "features.json").write_text(spec)
    (d / "instances-category.labels.txt").write_text(
        (src / "instances-category.labels.txt").read_text())
    shards = []
    for k in range(2):
        p = d / f"movi_f-train.tfrecord-{k:05d}-of-00002"
        tfr.write_records(p, recs * repeat)
        shards.append(p)
    return d, shards


def _bench(data_dir: Path, shards: list[Path], workers: int, stage: str) -> tuple[int, float]:
    t0 = time.perf_counter()
    if workers == 1:
        n = sum(_run_stage((str(p), str(data_dir), stage)) for p in shards)
    else:
        with mp.get_context("spawn").Pool(workers) as pool:
            pool.map(_warm, range(workers), chunksize=1)  # imports done before timing
            t0 = time.perf_counter()
            n = sum(pool.map(_run_stage, [(str(p), str(data_dir), stage) for p in shards],
                             chunksize=1))
    return n, time.perf_counter() - t0


def _machine() -> str:
    cpu = platform.processor() or platform.machine()
    try:
        for line in open("/proc/cpuinfo"):
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    import cv2
    import google.protobuf
    import crc32c
    from google.protobuf.internal import api_implementation
    return (f"{cpu}; os.cpu_count()={os.cpu_count()}, usable={len(os.sched_getaffinity(0))}; "
            f"Python {platform.python_version()}, numpy {np.__version__}, opencv {cv2.__version__}, "
            f"protobuf {google.protobuf.__version__} ({api_implementation.Type()}), "
            f"crc32c {crc32c.__version__} (hardware={crc32c.hardware_based})")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--repeat", type=int, default=48, help="copies of the fixture's record per 128px shard")
    ap.add_argument("--repeat-512", type=int, default=3, help="copies of the fixture's record per 512px shard")
    ap.add_argument("--out", default=str(ROOT / "perf/RESULTS-movi_f.md"))
    ap.add_argument("--note", default="", help="free text for the results file (load, etc.)")
    args = ap.parse_args()

    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for res, repeat in ((128, args.repeat), (512, args.repeat_512)):
            data_dir, shards = _make_dataset(Path(tmp) / str(res), res, repeat)
            mb = sum(p.stat().st_size for p in shards) / 1e6
            _run_stage((str(shards[0]), str(data_dir), "decode"))  # warm the page cache
            for stage in STAGES:
                for workers in (1, 2):
                    n, dt = _bench(data_dir, shards, workers, stage)
                    rows.append((res, stage, workers, n, dt, mb))
                    print(f"{res}x{res} {stage:6s} workers={workers} {n} records {dt:.2f}s "
                          f"{n / dt:.1f} rec/s {mb / dt:.0f} MB/s", flush=True)

    lines = [
        "# MOVi-F TFDS reader: decode throughput",
        "",
        f"- Date: {_dt.datetime.now().astimezone().isoformat(timespec='seconds')}",
        f"- Machine: {_machine()}",
        f"- Command: `python perf/movi_f_decode.py --repeat {args.repeat} "
        f"--repeat-512 {args.repeat_512}`",
        "- Input: the test fixture's record (128x128, 24 frames, 2.4 MB) repeated into 2 "
        "shards; the 512x512 rows use the same scene upscaled 4x and re-encoded as PNG "
        "(synthetic, smoother than real renders, so PNG decode is if anything cheaper than on "
        "the real release). The fixture's flows are all zero (1-byte varints); real flows are "
        "uint16 codes stored as int64 varints of up to 3 bytes, so `parse` costs more on real "
        "data.",
        "- 1 worker reads both shards in turn; 2 workers (multiprocessing, spawn) one shard each "
        "(pool start-up and imports excluded from the timing).",
        "- The 2 CPU cores are shared with other sessions, so 2-worker numbers are a lower bound "
        "on what 2 dedicated cores give.",
    ]
    if args.note:
        lines.append(f"- Note: {args.note}")
    lines += ["", "| resolution | stage | workers | records | seconds | records/s | MB/s |",
              "|---|---|---|---|---|---|---|"]
    for res, stage, workers, n, dt, mb in rows:
        lines.append(f"| {res}x{res} | {stage} | {workers} | {n} | {dt:.2f} | {n / dt:.1f} | "
                     f"{mb / dt:.0f} |")
    lines += ["", "Stages: `read` = framing + CRCs; `parse` = + Example proto -> NumPy; "
              "`decode` = + all TFDS features (PNGs, flows, instances); `scene` = + "
              "`example_to_kubric_scene`.", ""]
    Path(args.out).write_text("\n".join(lines))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
