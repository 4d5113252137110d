"""Run a checkpoint on a video and write what it predicts, for people and for viewers.

    python -m model.predict input=<folder of frames | video file> ckpt=<checkpoint | none> out=<folder>
                            [model=giant|tiny|<yaml>] [device=auto|cpu|cuda] [long_side=518]
                            [max_frames=N] [stride=K] [fps=F] [grouping.enabled=true] [export=[colmap,glb]] ...

Options are ``key=value`` (dotted for nested keys); the defaults and their meaning are in
``conf/predict.yaml``. Frames are the sorted image files of a folder, or the frames of a video
(OpenCV). They are resized like the released inference (``model.frames``): the size is taken from
the first frame, the long side becomes ``long_side`` (518) and the short side the nearest multiple
of the model's patch size (14; at least one patch), aspect kept, Lanczos resampling (Pillow). The
model runs on the GPU when there is one. With windows (``window.*``) the frames are decoded and
resized window by window (``model.frames.WindowedImages``: one window's frames held, never the
whole video's); the one pass reads them all first, as the model takes them at once. Pictures are drawn by ``common.drawing``, files written by ``model.export``.

Checkpoints (``ckpt=``, told apart by content in ``model.checkpoint.load_model``):
  * ``none``: a randomly initialised ``model=`` config (``model=tiny`` for smoke tests); the run
    says so loudly on stderr and in ``summary.json`` / the npz (``random_weights``).
  * ``*.safetensors`` in this platform's format (``model.checkpoint.save``; the trainer's
    ``run_dir/checkpoints/stage-<name>.safetensors``): the config is read from the file.
  * the trainer's ``run_dir/checkpoints/step-XXXXXXXX.pt`` (its ``model`` entry is our state dict,
    beside the trainer's components): built from ``model=``, loaded strictly.
  * a folder: its (or its ``checkpoints/``) newest ``stage-*.safetensors``, else newest ``step-*.pt``.
  * anything else: the released state dict (``sm4rt.pt``), ``model.checkpoint.load_official``
    with ``model=`` (giant). Files are read with ``weights_only=True``; nothing is unpickled.

Outputs in ``out=``:
  ``predictions.npz``  images (S,H,W,3) uint8, depth, depth_conf (S,H,W), cam2world (S,4,4),
                       intrinsics (S,3,3), points (S,H,W,3) per-frame depth points, points0
                       (H,W,3), weights (H,W,N), twists / twists_raw (S,N,6), tracks (S,H,W,3);
                       with grouping also weights_raw, tracks_raw, labels (H,W)
  ``tracks.mp4``       (``video=mp4``, OpenCV ``mp4v``; ``video=gif`` or a failing MP4 writer: GIF)
                       left: the input frame with a grid of tracks (heads and tails) projected
                       with each frame's predicted camera; right: all frame-0 points carried
                       to frame t, projected with frame t's camera, splatted near-over-far
                       with their frame-0 colours
  ``assignment.png``   the base weights in PCA colours (with grouping also ``groups.png``)
  ``ply/frame_NNN.ply`` the tracked frame-0 points at frame t (binary PLY, RGB)
  ``scene.mcap``       Foxglove: /camera/image (CompressedImage), /camera/calibration
                       (CameraCalibration), /tf (FrameTransform world -> camera), /pred/points
                       (PointCloud, world), /pred/tracks (SceneUpdate, track lines); JSON with
                       JSON schemas, or ``mcap.encoding=protobuf``: written by the Foxglove SDK
                       with its published schemas (model/export_mcap.py)
  ``colmap/``, ``scene.glb``  with ``export=[colmap,glb]`` (any subset): a COLMAP sparse model with the
                       tracks' multi-frame observations and a binary glTF (model/export_scene.py; also
                       from an existing output folder: ``python -m model.export_scene <out>``)
  ``summary.json``     config, checkpoint, device, shapes, files, timings
"""

from __future__ import annotations

import json
import shutil
import sys
import time
from dataclasses import asdict
from pathlib import Path
from typing import Any, Iterator, Sequence

import numpy as np
import torch

from common import cli
from common.drawing import draw_tracks, grid_indices, label_colours, pca_colours, project_frames, splat

from .checkpoint import RANDOM_BANNER, load_model, resolve_checkpoint
from .export_scene import check_kinds
from .export import write_ply, write_video
from .frames import WindowedImages, open_frames, resize_frames, target_hw
from .intrinsics import read_intrinsics, reconcile
from .memory_plan import check_inference, precision
from .windows import Stitcher, device_fits, plan_windows


def track_frames(images, tracks, cam2world, intrinsics, num_tracks: int, tail: int) -> Iterator[np.ndarray]:
    """Frames of the track video, one at a time: [input + track heads/tails | splat of all tracked
    points]; ``images`` and ``tracks`` may be memory maps (a windowed run), read frame by frame."""
    s, h, w = images.shape[:3]
    colours = images[0].reshape(-1, 3)
    flat = tracks.reshape(s, -1, 3)
    idx = grid_indices(h, w, num_tracks)
    uv_hist = project_frames(flat[:, idx], cam2world, intrinsics)[0]  # (S, m, 2)
    for t in range(s):
        pts = uv_hist[max(0, t - tail): t + 1]
        # a track is drawn whole or not at all: finite and near the image over its tail
        shown = np.isfinite(pts).all((0, 2)) & (np.abs(np.nan_to_num(pts)).max((0, 2)) <= 4 * max(h, w))
        left = draw_tracks(images[t], pts, np.broadcast_to(shown, pts.shape[:2]), colours[idx], radius=1, shift=0)
        right = splat(flat[t], colours, cam2world[t], intrinsics[t], (h, w))
        yield np.concatenate([left, right], axis=1)


def predict(cfg: dict) -> dict:
    """Run the whole command on a resolved config (see conf/predict.yaml); returns the summary."""
    t_start = time.perf_counter()
    out_dir = Path(cfg["out"])
    out_dir.mkdir(parents=True, exist_ok=True)
    device = cli.resolve_device(cfg["device"])
    source = open_frames(cfg["input"], cfg["max_frames"], cfg["stride"])  # counted, not yet decoded
    fps = float(cfg["fps"] or source.fps or 10.0)
    model, ckpt_info = load_model(cfg["ckpt"], cfg["model"], device, int(cfg["seed"]))  # its patch size sizes the frames
    names, s, (h, w) = source.names, len(source), target_hw(source.first.shape[:2], int(cfg["long_side"]),
                                                              model.cfg.patch_size)
    print(f"{s} frames of {source.first.shape[1]}x{source.first.shape[0]} -> {w}x{h}, device {device}", flush=True)
    known_k = None if cli.is_none(cfg["intrinsics"]) else cli.reporting(read_intrinsics)(
        cfg["intrinsics"], s, int(cfg["stride"]), source.first.shape[:2], (h, w))
    prec = precision(model.cfg)
    try:
        plan = plan_windows(cfg["window"], s, lambda: device_fits(cfg["plan"], asdict(model.cfg), h, w, device, prec))
    except ValueError as exc:  # a window setting that cannot work, said in one line
        cli.fail(str(exc))
    check_inference(cfg["plan"], device, model.cfg, plan["frames"] if plan["windowed"] else s, h, w, prec,
                    "model.predict: a window of the video" if plan["windowed"] else "model.predict: the video")
    if plan["windowed"]:  # frames read window by window
        return predict_windowed(cfg, model, ckpt_info, plan, source, fps, device, out_dir, t_start, known_k)
    # one pass: the model takes every frame at once, so they are all read (and held) here
    images = resize_frames(list(source.frames()), int(cfg["long_side"]), model.cfg.patch_size)
    x = torch.from_numpy(images).to(device).permute(0, 3, 1, 2).float().div(255)[None]
    t_model = time.perf_counter()
    intrinsics_info = {"source": "predicted"}
    with torch.inference_mode():
        out = model(x)
        if known_k is not None:
            intrinsics_info = reconcile(out, torch.from_numpy(known_k), model.cfg.official_inference)
        if device.type == "cuda":
            torch.cuda.synchronize()
    t_model = time.perf_counter() - t_model

    arrays = {k: out[k][0].float().cpu().numpy() for k in
              ("depth", "depth_conf", "cam2world", "intrinsics", "points", "points0", "weights", "twists",
               "twists_raw", "tracks")}
    grouping_info = None
    if cfg["grouping"]["enabled"]:
        grouping_info = group(out, model, cfg["grouping"], int(cfg["seed"]), arrays)
    files = write_outputs(cfg, out_dir, images, names, fps, arrays, ckpt_info["random_weights"])
    write_scene_exports(cfg, out_dir, arrays, images, fps, files)

    summary = {"input": str(cfg["input"]), "frames": s, "size_hw": [h, w], "fps": fps, "device": str(device),
               "checkpoint": ckpt_info, "num_bases": int(arrays["weights"].shape[-1]),
               "official_inference": bool(model.cfg.official_inference), "grouping": grouping_info, "files": files,
               "seconds": {"model": round(t_model, 3), "total": round(time.perf_counter() - t_start, 3)},
               "window": {k: v for k, v in plan.items() if k != "ranges"}, "intrinsics": intrinsics_info,
               "config": cfg}
    (out_dir / "summary.json").write_text(json.dumps(summary, indent=2))
    if ckpt_info["random_weights"]:
        print(RANDOM_BANNER.format(name=ckpt_info["model"]), file=sys.stderr, flush=True)
    print(f"wrote {out_dir}: {', '.join(k for k in files)} (model {t_model:.2f} s)", flush=True)
    return summary


def predict_windowed(cfg, model, ckpt_info, plan, source, fps, device, out_dir, t_start, known_k) -> dict:
    """The windowed run (``model.windows``): frames decoded and resized window by window
    (``model.frames.WindowedImages``), each resized frame written once to the scratch folder as it
    is read; whole-video outputs written per window there too, streamed into predictions.npz, the
    exporters reading memory maps; same summary."""
    from .window_outputs import FrameArrays, network_forward, stitch_to_disk, write_npz

    if cfg["grouping"]["enabled"]:
        cli.fail("grouping.enabled=true needs one pass over the video (the windows have their own bases); "
                 "pass window=none or grouping.enabled=false")
    w = cfg["window"]
    stitcher = Stitcher(plan["ranges"], float(w["occlusion_tolerance"]), float(w["inlier_fraction"]),
                        int(cfg["seed"]))
    names, s = source.names, len(source)
    print(f"{len(plan['ranges'])} windows of {plan['frames']} frames, overlap {plan['overlap']}", flush=True)
    frames_store = FrameArrays(out_dir / ".windows" / "frames", s)  # the resized frames, for the npz and drawing
    lazy = WindowedImages(source, int(cfg["long_side"]), model.cfg.patch_size,
                          keep=lambda img: frames_store.append({"images": img[None]}))
    h, wd = lazy.hw
    t_model = time.perf_counter()
    forward = network_forward(model, lazy, device, intrinsics=known_k)
    try:
        store, window_arrays = stitch_to_disk(forward, stitcher, out_dir / ".windows", s)
        lazy.finish()
        (images_file,) = frames_store.close()
    except BaseException:  # e.g. a frame that cannot be decoded: no half-written scratch folder left
        shutil.rmtree(out_dir / ".windows", ignore_errors=True)
        raise
    t_model = time.perf_counter() - t_model
    images = frames_store.open()["images"]  # a memory map: drawn frame by frame
    small = {"images": images_file, "frame_names": np.array(names), "fps": np.float64(fps),
             "random_weights": np.bool_(ckpt_info["random_weights"]), "points0": stitcher.points0,
             "weights": stitcher.records[0].weights, **window_arrays}
    files: dict[str, Any] = {}
    if cfg["outputs"]["npz"]:
        write_npz(out_dir / "predictions.npz", store.paths(), small)
        files["npz"] = "predictions.npz"
    arrays = {**store.open(), "points0": small["points0"], "weights": small["weights"]}
    files.update(write_outputs({**cfg, "outputs": {**cfg["outputs"], "npz": False}}, out_dir, images, names, fps,
                               arrays, ckpt_info["random_weights"]))
    write_scene_exports(cfg, out_dir, arrays, images, fps, files)
    del arrays, images
    store.remove()
    summary = {"input": str(cfg["input"]), "frames": s, "size_hw": [h, wd], "fps": fps, "device": str(device),
               "checkpoint": ckpt_info, "num_bases": int(small["weights"].shape[-1]),
               "official_inference": bool(model.cfg.official_inference), "grouping": None, "files": files,
               "seconds": {"model": round(t_model, 3), "total": round(time.perf_counter() - t_start, 3)},
               "window": {**{k: v for k, v in plan.items() if k != "ranges"}, "windows": stitcher.summary(),
                          "outputs": "written per window to out/.windows (removed at the end), streamed into "
                                     "predictions.npz; exporters read memory maps"},
               "intrinsics": forward.intrinsics_info, "config": cfg}
    (out_dir / "summary.json").write_text(json.dumps(summary, indent=2))
    if ckpt_info["random_weights"]:
        print(RANDOM_BANNER.format(name=ckpt_info["model"]), file=sys.stderr, flush=True)
    print(f"wrote {out_dir}: {', '.join(k for k in files)} (model {t_model:.2f} s)", flush=True)
    return summary


def write_scene_exports(cfg: dict, out_dir: Path, arrays: dict, images, fps: float, files: dict) -> None:
    """``export=[colmap,glb]``: the COLMAP / glTF files of the run's scene (model/export_scene.py;
    settings in conf/export_scene.yaml), into ``files["exports"]``; one pass or windowed alike.
    The scene is built whole (as ``python -m model.export_scene <out>`` builds it), so a very long
    windowed video's exports cost its whole point cloud in memory."""
    if not cfg["export"]:
        return
    from .export_scene import export_settings, write_exports
    from .scene import scene_from_predictions

    scene = scene_from_predictions(dict(arrays, images=images), fps, out_dir.name)
    files["exports"] = write_exports(scene, out_dir, check_kinds(cfg["export"]), export_settings())


def group(out, model, g: dict, seed: int, arrays: dict) -> dict:
    """Adaptive grouping of the weights and the tracks recomposed from the grouped weights, into
    ``arrays`` (the ungrouped ones kept as ``*_raw``); returns what the summary says of it."""
    from .dense_motion import tracks as recompose
    from .grouping import adaptive_grouping

    res = adaptive_grouping(out.weights, eps=g["eps"], min_samples=g["min_samples"],
                            min_cluster_size=g["min_cluster_size"], revert_threshold=g["revert_threshold"],
                            backend=g["backend"], fit_points=g["fit_points"], seed=seed)
    with torch.inference_mode():
        tracks = recompose(res.weights, out.twists, out.points0, recenter_compose=not model.cfg.official_inference)
    arrays.update(weights_raw=arrays["weights"], tracks_raw=arrays["tracks"],
                  weights=res.weights[0].float().cpu().numpy(), tracks=tracks[0].float().cpu().numpy(),
                  labels=res.labels[0])
    return {"clusters": res.num_clusters[0], "noise_fraction": res.noise_fraction[0],
            "reverted": int(res.reverted.sum()), "backend": res.backend}


def write_outputs(cfg: dict, out_dir: Path, images: np.ndarray, names: list[str], fps: float, arrays: dict,
                  random_weights: bool) -> dict[str, Any]:
    """The files ``cfg["outputs"]`` asks for (module doc); returns their names by kind."""
    files: dict[str, Any] = {}
    o, grouped = cfg["outputs"], "labels" in arrays
    s, h, w = images.shape[:3]
    if o["npz"]:
        p = out_dir / "predictions.npz"
        np.savez(p, images=images, frame_names=np.array(names), fps=np.float64(fps),
                 random_weights=np.bool_(random_weights), **arrays)
        files["npz"] = p.name
    if o["assignment"]:
        from common.image_files import write_image

        write_image(out_dir / "assignment.png", pca_colours(arrays["weights_raw" if grouped else "weights"]))
        files["assignment"] = "assignment.png"
        if grouped:
            write_image(out_dir / "groups.png", label_colours(arrays["labels"]))
            files["groups"] = "groups.png"
    if o["video"]:
        def draw():  # one frame at a time (a long windowed video's images and tracks are memory maps)
            return track_frames(images, arrays["tracks"], arrays["cam2world"], arrays["intrinsics"],
                                int(cfg["video_tracks"]), int(cfg["mcap"]["tail"]))
        files["video"] = write_video(draw, out_dir / "tracks", fps, str(o["video"])).name
    if o["ply"]:
        (out_dir / "ply").mkdir(exist_ok=True)
        st = max(1, int(cfg["ply_stride"]))
        cols = images[0][::st, ::st].reshape(-1, 3)
        files["ply"] = []
        for t in range(s):
            name = f"ply/frame_{t:03d}.ply"
            write_ply(out_dir / name, arrays["tracks"][t, ::st, ::st].reshape(-1, 3), cols)
            files["ply"].append(name)
    if o["mcap"]:
        m = cfg["mcap"]
        from .export_mcap import write_scene_mcap

        encoding = str(m["encoding"])
        counts = write_scene_mcap(out_dir / "scene.mcap", images, arrays["cam2world"], arrays["intrinsics"],
                                  arrays["tracks"], fps, grid_indices(h, w, int(m["max_tracks"])), encoding=encoding,
                                  point_stride=int(m["point_stride"]), tail=int(m["tail"]),
                                  jpeg_quality=int(m["jpeg_quality"]))
        files["mcap"] = {"path": "scene.mcap", "encoding": encoding, "messages": counts}
    return files


def main(argv: Sequence[str] | None = None) -> dict:
    argv = list(sys.argv[1:] if argv is None else argv)
    if any(a in ("-h", "--help") for a in argv):
        print(__doc__)
        raise SystemExit(0)
    cfg = cli.load_config("predict", argv, checks={"ckpt": resolve_checkpoint, "export": check_kinds})
    if not Path(str(cfg["input"])).exists():
        cli.fail(f"input={cfg['input']} does not exist; pass input=<a folder of frames or a video file>")
    return cli.reporting(predict)(cfg)  # a planned run that does not fit: one `error:` line


if __name__ == "__main__":
    cli.command(main)()
