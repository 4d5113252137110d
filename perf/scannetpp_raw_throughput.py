"""Seconds per scene and peak memory per task of the ScanNet++ raw reader, DSLR and iPhone streams,
at the release's frame sizes, for sizing a conversion of the whole release.

    python perf/scannetpp_raw_throughput.py [--dslr-frames 48] [--iphone-frames 48] [--triangles 1000000]

One scene is generated in the release's bytes (tests/scannetpp_release.py) at release sizes: DSLR
resized_images 1752x1168 JPEG (OPENCV_FISHEYE), iPhone rgb.mkv 1920x1440 (FFV1) with depth.bin
256x192 (LZ4 per frame), and a laser-scan mesh of about `--triangles` triangles (the box room's
faces cut into a grid). Each stream is converted by the job in a fresh process with one task
(num_workers 0, what one Ray task does), one window of all its frames (the default window_length
is 48); the process's peak RSS is the memory one task needs. Also timed alone, per frame: the
fisheye remap, the ray casting, the video decoding and the depth.bin decoding.
"""
from __future__ import annotations

import argparse
import datetime
import json
import os
import platform
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402

DSLR_HW, IPHONE_RGB_HW = (1168, 1752), (1440, 1920)
# fx fy cx cy k1..k4 of a ScanNet++-like DSLR (about 96 deg across the resized frame), COLMAP pixels
DSLR_PARAMS = np.array([790.0, 790.0, 876.0, 584.0, -0.03, 0.004, -0.001, 0.0002])
IPHONE_K = np.array([[1440.0, 0, 959.5], [0, 1440.0, 719.5], [0, 0, 1]])


def write_mesh(path: Path, triangles: int) -> int:
    import open3d as o3d

    from tests import scannetpp_release as sr

    n = max(1, int(round(np.sqrt(triangles / 12))))
    verts, tris = [], []
    g = np.linspace(0, 1, n + 1)
    uu, vv = np.meshgrid(g, g)
    for axis in range(3):
        for side in (sr.LO, sr.HI):
            a, b = [i for i in range(3) if i != axis]
            p = np.zeros((n + 1, n + 1, 3))
            p[..., axis] = side[axis]
            p[..., a] = sr.LO[a] + uu * (sr.HI[a] - sr.LO[a])
            p[..., b] = sr.LO[b] + vv * (sr.HI[b] - sr.LO[b])
            base = sum(len(v) for v in verts)
            verts.append(p.reshape(-1, 3))
            i = np.arange(n)[:, None] * (n + 1) + np.arange(n)[None]
            i = i.ravel() + base
            tris += [np.stack([i, i + 1, i + n + 2], -1), np.stack([i, i + n + 2, i + n + 1], -1)]
    mesh = o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(np.concatenate(verts)),
                                     o3d.utility.Vector3iVector(np.concatenate(tris).astype(np.int32)))
    path.parent.mkdir(parents=True, exist_ok=True)
    o3d.io.write_triangle_mesh(str(path), mesh, write_ascii=False)
    return len(mesh.triangles)


def write_scene(scene_dir: Path, dslr_frames: int, iphone_frames: int, triangles: int) -> int:
    import cv2

    from common.image_files import write_image
    from tests import scannetpp_release as sr

    dslr = scene_dir / "dslr"
    (dslr / "resized_images").mkdir(parents=True, exist_ok=True)
    c2w = np.stack([sr.looking([-0.9 + 0.02 * t, -0.5 + 0.01 * t, 1.4], 1.5 * t) for t in range(dslr_frames)])
    names = [f"DSC{t + 1:05d}.JPG" for t in range(dslr_frames)]
    rays = sr.fisheye_rays(DSLR_HW, DSLR_PARAMS)
    for name, pose in zip(names, c2w):
        write_image(dslr / "resized_images" / name, sr.render_rays(rays, pose)[1], quality=95)
    sr.write_colmap(dslr / "colmap", f"OPENCV_FISHEYE {DSLR_HW[1]} {DSLR_HW[0]} " + " ".join(map(str, DSLR_PARAMS)),
                    names, c2w)
    (dslr / "train_test_lists.json").write_text(json.dumps({"train": names, "test": []}))
    iphone = scene_dir / "iphone"
    iphone.mkdir(parents=True)
    c2w = np.stack([sr.looking([0.6 - 0.01 * t, 0.4, 1.2], 160.0 + 0.5 * t, -12.0) for t in range(iphone_frames)])
    writer = cv2.VideoWriter(str(iphone / "rgb.mkv"), cv2.VideoWriter_fourcc(*"FFV1"), 60,
                             (IPHONE_RGB_HW[1], IPHONE_RGB_HW[0]))
    k_depth = IPHONE_K.copy()
    k_depth[:2] *= sr.IPHONE_HW[1] / IPHONE_RGB_HW[1]
    k_depth[:2, 2] = (np.array([sr.IPHONE_HW[1], sr.IPHONE_HW[0]]) - 1) / 2
    depth = []
    for pose in c2w:
        writer.write(np.ascontiguousarray(sr.pinhole_view(IPHONE_K, pose, IPHONE_RGB_HW)[1][..., ::-1]))
        depth.append(sr.pinhole_view(k_depth, pose, sr.IPHONE_HW)[0])
    writer.release()
    (iphone / "depth.bin").write_bytes(sr.depth_bin(np.stack(depth), "lz4"))
    k = IPHONE_K
    sr.write_colmap(iphone / "colmap", f"PINHOLE {IPHONE_RGB_HW[1]} {IPHONE_RGB_HW[0]} {k[0, 0]} {k[1, 1]} "
                    f"{k[0, 2] + 0.5} {k[1, 2] + 0.5}", [f"frame_{i:06d}.jpg" for i in range(iphone_frames)], c2w)
    return write_mesh(scene_dir / "scans" / "mesh_aligned_0.05.ply", triangles)


def child(root: str, out: str, stream: str, frames: int, long_side: int) -> None:
    """One stream converted in this process (one task); prints seconds and peak RSS as JSON."""
    from pipeline.job import run_job
    from pipeline.sources import job_config

    cfg = job_config("scannetpp", root, layout="raw", streams=[stream],
                     window={"window_length": frames, "min_window_frames": 2, "frame_stride": 1},
                     job={"output_dir": out, "num_workers": 0, "progress": False,
                          "resolution": {"long_side": long_side}, "shard": {"max_samples": 1},
                          "ray": {"max_retries": 1, "object_store_memory": 200 * 2**20}})
    start = time.perf_counter()
    result = run_job(cfg)
    seconds = time.perf_counter() - start
    print(json.dumps({"seconds": seconds, "written": result.count("written"), "failed": result.failed,
                      "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024}))


def per_frame_costs(scene_dir: Path) -> dict:
    from pipeline import colmap
    from common.image_files import read_image
    from pipeline.mesh_depth import MeshDepth
    from pipeline.sources.scannetpp_dslr import FisheyeUndistortion
    from pipeline.sources.scannetpp_iphone import DepthBin
    from pipeline.sources.video import VideoFrames

    k_cv = colmap.colmap_to_opencv_pixels(colmap.Camera("OPENCV_FISHEYE", 0, 0, DSLR_PARAMS).pinhole())
    und = FisheyeUndistortion(k_cv, DSLR_PARAMS[4:], DSLR_HW)
    image = read_image(next((scene_dir / "dslr" / "resized_images").iterdir()), np.uint8, 3)
    out = {}
    t = time.perf_counter()
    for _ in range(5):
        und(image)
    out["dslr_remap_s"] = (time.perf_counter() - t) / 5
    t = time.perf_counter()
    mesh = MeshDepth(scene_dir / "scans" / "mesh_aligned_0.05.ply", 0.05, 20.0)
    out["mesh_load_s"] = time.perf_counter() - t
    from tests import scannetpp_release as sr

    t = time.perf_counter()
    for i in range(3):
        mesh.render(und.k, sr.looking([0.0, 0.0, 1.4], 20.0 * i), DSLR_HW)
    out["dslr_raycast_s"] = (time.perf_counter() - t) / 3
    video = VideoFrames(scene_dir / "iphone" / "rgb.mkv")
    t = time.perf_counter()
    video(np.arange(video.count))
    out["iphone_decode_s"] = (time.perf_counter() - t) / video.count
    t = time.perf_counter()
    depth = DepthBin(scene_dir / "iphone" / "depth.bin")
    depth.frames(range(depth.count))
    out["iphone_depth_bin_s"] = (time.perf_counter() - t) / depth.count
    return out


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--dslr-frames", type=int, default=48)
    ap.add_argument("--iphone-frames", type=int, default=48)
    ap.add_argument("--triangles", type=int, default=1_000_000)
    ap.add_argument("--long-side", type=int, default=518)
    ap.add_argument("--child", nargs=4, metavar=("ROOT", "OUT", "STREAM", "FRAMES"), help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child:
        os.environ.setdefault("OMP_WAIT_POLICY", "passive")
        child(args.child[0], args.child[1], args.child[2], int(args.child[3]), args.long_side)
        return
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp) / "release"
        start = time.perf_counter()
        triangles = write_scene(root / "data" / "bench00000", args.dslr_frames, args.iphone_frames, args.triangles)
        print(f"generated in {time.perf_counter() - start:.0f} s; mesh {triangles} triangles", flush=True)
        rows = {}
        for stream, frames in (("dslr", args.dslr_frames), ("iphone", args.iphone_frames)):
            res = subprocess.run([sys.executable, __file__, "--long-side", str(args.long_side), "--child", str(root),
                                  str(Path(tmp) / f"out_{stream}"), stream, str(frames)],
                                 capture_output=True, text=True, check=True, env={**os.environ, "PYTHONPATH": str(ROOT)})
            rows[stream] = json.loads(res.stdout.strip().splitlines()[-1])
            print(stream, rows[stream], flush=True)
        costs = per_frame_costs(root / "data" / "bench00000")
    print(f"\nmachine: {platform.processor() or platform.machine()}, {os.cpu_count()} CPUs, python "
          f"{platform.python_version()}; date {datetime.date.today()}; long side {args.long_side}; mesh {triangles} "
          "triangles")
    print("| stream | source size | frames | seconds | s/frame | scenes/s (this many frames) | peak RSS per task (MB) |")
    print("|---|---|---|---|---|---|---|")
    for stream, frames, hw in (("dslr", args.dslr_frames, DSLR_HW), ("iphone", args.iphone_frames, IPHONE_RGB_HW)):
        r = rows[stream]
        print(f"| {stream} | {hw[1]}x{hw[0]} | {frames} | {r['seconds']:.1f} | {r['seconds'] / frames:.3f} | "
              f"{1 / r['seconds']:.4f} | {r['peak_rss_mb']:.0f} |")
    print("per frame, alone: " + ", ".join(f"{k} {v:.4f}" for k, v in costs.items()))


if __name__ == "__main__":
    main()
