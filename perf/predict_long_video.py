"""model.predict on long videos with windows: forward peak memory, process peak RSS and time vs length.

    PYTHONPATH=. python perf/predict_long_video.py [--frames 50 200 800] [--window 32]
        [--overlap 8] [--long-side 112] [--size 96x128] [--video] [--device cpu] [--threads 1]
        [--repo <tree>] [--out perf/RESULTS-predict-long-video.md]

Generated videos (``pipeline.synthetic``: the built-in rigid scenes, rendered at ``--size`` (96x128),
as PNG frames in a folder, or with ``--video`` an MP4 (OpenCV mp4v), resized by model.predict to
long side 112 -> 84x112) go through ``python -m model.predict ckpt=none
model=tiny window.frames=W window.overlap=O``, one child process per length (npz only; the
video, PLY and MCAP exporters off, as they are not what is measured). Per run: wall time and the
model time, the child's peak resident memory (``ru_maxrss``), the size of predictions.npz, and
each window's forward peak (``summary.json`` -> ``window.windows[].forward_peak_bytes``: on CPU the
growth of the resident high-water mark during the pass, on CUDA the allocator's peak). ``--repo``
runs another tree's model.predict on the same inputs (a before/after comparison: ``git worktree
add --detach /tmp/base main``, then ``--repo /tmp/base``).
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import os
import platform
import subprocess
import sys
import tempfile
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
CHILD = """
import json, resource, sys
from model import predict
summary = predict.main(sys.argv[1:])
w = summary.get("window", {})
print("RESULT " + json.dumps({"maxrss_kib": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss,
      "model_s": summary["seconds"]["model"], "total_s": summary["seconds"]["total"],
      "windows": len(w.get("windows", [])) or 1,
      "forward_peaks": [x["forward_peak_bytes"] for x in w.get("windows", [])],
      "size_hw": summary["size_hw"]}))
"""


def write_video(path: Path, frames: int, hw: tuple[int, int], mp4: bool) -> Path:
    """The generated video as PNG frames in the folder ``path``, or as ``path``.mp4."""
    import cv2

    from pipeline import synthetic
    from common.image_files import write_image

    scene = synthetic.make_scene(seed=0, num_frames=frames, height=96, width=128)

    def frame(t):  # rendered at 96x128 (cheap), scaled up to the size asked for
        rgb = synthetic.render_frame(scene, t)["rgb"]
        return rgb if rgb.shape[:2] == hw else cv2.resize(rgb, (hw[1], hw[0]), interpolation=cv2.INTER_LINEAR)

    if mp4:
        path = path.with_suffix(".mp4")
        writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), 10.0, (hw[1], hw[0]))
        for t in range(frames):
            writer.write(cv2.cvtColor(frame(t), cv2.COLOR_RGB2BGR))
        writer.release()
        return path
    path.mkdir(parents=True, exist_ok=True)
    for t in range(frames):
        write_image(path / f"frame_{t:04d}.png", frame(t))
    return path


def run(frames: int, args, tmp: Path) -> dict:
    video = write_video(tmp / f"video_{frames}", frames, args.size, args.video)
    out = tmp / f"out_{frames}"
    cmd = [sys.executable, "-c", CHILD, f"input={video}", "ckpt=none", "model=tiny", f"out={out}", f"device={args.device}",
           f"long_side={args.long_side}", f"window.frames={args.window}", f"window.overlap={args.overlap}",
           "outputs.video=false", "outputs.ply=false", "outputs.mcap=false", "outputs.assignment=false"]
    # one intra-op thread: on a shared 2-core machine two threads contend (x18 slower, measured here)
    env = {**os.environ, "PYTHONPATH": str(args.repo), "OMP_NUM_THREADS": str(args.threads)}
    t0 = dt.datetime.now()
    proc = subprocess.run(cmd, capture_output=True, text=True, env=env, cwd=args.repo)
    wall = (dt.datetime.now() - t0).total_seconds()
    if proc.returncode:
        raise SystemExit(f"model.predict failed on {frames} frames:\n{proc.stderr[-2000:]}")
    res = json.loads(next(x for x in proc.stdout.splitlines() if x.startswith("RESULT "))[7:])
    peaks = [p for p in res.pop("forward_peaks") if p is not None]
    res.update(frames=frames, wall_s=round(wall, 2), npz_mib=round((out / "predictions.npz").stat().st_size / 2**20, 1),
               peak_rss_mib=round(res.pop("maxrss_kib") / 1024, 1),
               forward_peak_mib_max=round(max(peaks) / 2**20, 1) if peaks else None,
               forward_peak_mib_median=round(sorted(peaks)[len(peaks) // 2] / 2**20, 1) if peaks else None)
    return res


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, nargs="+", default=[50, 200, 800])
    ap.add_argument("--window", type=int, default=32)
    ap.add_argument("--overlap", type=int, default=8)
    ap.add_argument("--long-side", type=int, default=112)
    ap.add_argument("--device", default="cpu", help="model.predict device= (cuda: the allocator's peak per window)")
    ap.add_argument("--threads", type=int, default=1, help="OMP_NUM_THREADS of the model.predict child")
    ap.add_argument("--size", type=lambda v: tuple(int(x) for x in v.split("x")), default=(96, 128),
                    help="HxW the video is rendered at")
    ap.add_argument("--video", action="store_true", help="an MP4 input instead of a folder of PNG frames")
    ap.add_argument("--repo", type=Path, default=REPO, help="the tree whose model.predict runs (default: this one)")
    ap.add_argument("--out", type=Path, default=REPO / "perf" / "RESULTS-predict-long-video.md")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        rows = [run(n, args, Path(tmp)) for n in args.frames]
    for r in rows:
        print(json.dumps(r), flush=True)
    base = rows[0]
    lines = [
        "# model.predict on long videos: windowed inference (perf/predict_long_video.py)", "",
        f"Date: {dt.date.today().isoformat()}. Machine: {platform.node() or 'unknown'}, {platform.processor() or platform.machine()}, "
        f"{os.cpu_count()} CPUs visible (shared with other jobs), device={args.device}, OMP_NUM_THREADS={args.threads}.",
        "Forward peak on CPU = growth of the resident high-water mark during a window's pass: memory the "
        "allocator kept from an earlier window is not counted again, so later windows read lower; the max "
        "over windows is the first window's whole pass (on CUDA the allocator's own peak, per window).",
        f"Code: {args.repo}. Model: tiny, random weights (ckpt=none). Video: pipeline.synthetic rigid scene "
        f"rendered at 96x128{'' if args.size == (96, 128) else f' and scaled to {args.size[0]}x{args.size[1]}'}, {'an MP4 (mp4v)' if args.video else 'PNG frames in a folder'}, "
        f"long_side={args.long_side} -> {rows[0]['size_hw'][0]}x{rows[0]['size_hw'][1]}. "
        f"window.frames={args.window}, window.overlap={args.overlap}. Outputs: predictions.npz only.", "",
        "| frames | windows | forward peak (max / median of windows) MiB | process peak RSS MiB | predictions.npz MiB | model s | wall s | s per frame |",
        "|---|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['frames']} | {r['windows']} | {r['forward_peak_mib_max']} / {r['forward_peak_mib_median']} | "
                     f"{r['peak_rss_mib']} | {r['npz_mib']} | {r['model_s']} | {r['wall_s']} | "
                     f"{r['model_s'] / r['frames']:.3f} |")
    last = rows[-1]
    if base["forward_peak_mib_max"] and last["forward_peak_mib_max"]:
        lines += ["", f"Forward peak, longest vs shortest video: x{last['forward_peak_mib_max'] / base['forward_peak_mib_max']:.2f} "
                      f"(max over windows). Peak RSS growth {last['peak_rss_mib'] - base['peak_rss_mib']:.1f} MiB "
                      f"for {last['npz_mib'] - base['npz_mib']:.1f} MiB more written. "
                      f"Model time per frame x{(last['model_s'] / last['frames']) / (base['model_s'] / base['frames']):.2f}."]
    args.out.write_text("\n".join(lines) + "\n")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
