"""Run a checkpoint on a video and write what it predicts, for people and for viewers.

    python -m model.predict input=<folder of frames | video file> ckpt=<checkpoint | none> out=<folder>
                            [model=giant|tiny|<yaml>] [device=auto|cpu|cuda] [long_side=518]
                            [max_frames=N] [stride=K] [fps=F] [grouping.enabled=true] ...

Options are ``key=value`` (dotted for nested keys); the defaults and their meaning are in
``conf/predict.yaml``. Frames are the sorted image files of a folder, or the frames of a video
(OpenCV). They are resized like the released inference: the size is taken from the first frame,
the long side becomes ``long_side`` (518) and the short side the nearest multiple of 14 (at least
14), aspect kept, Lanczos resampling (Pillow). The model runs on the GPU when there is one.

Checkpoints (``ckpt=``):
  * ``none``: a randomly initialised ``model=`` config (``model=tiny`` for smoke tests); the run
    says so loudly on stderr and in ``summary.json`` / the npz (``random_weights``).
  * ``*.safetensors`` in this platform's format (``model.checkpoint.save``; the trainer's
    ``run_dir/checkpoints/stage-<name>.safetensors``): the config is read from the file.
  * the trainer's ``run_dir/checkpoints/step-XXXXXXXX.pt`` (``format: sm4rt-train/1``, its
    ``model`` entry is our state dict): built from ``model=``, loaded strictly.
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
  ``summary.json``     config, checkpoint, device, shapes, files, timings
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path
from typing import Any, Sequence

import numpy as np
import torch

from pipeline import cli

CONF_DIR = Path(__file__).resolve().parent.parent / "conf"
IMAGE_EXTS = (".png", ".jpg", ".jpeg", ".bmp", ".webp", ".tif", ".tiff")
VIDEO_EXTS = (".mp4", ".avi", ".mov", ".mkv", ".webm", ".m4v", ".gif")


# --------------------------------------------------------------------------- key=value configs


def load_config(name: str, argv: Sequence[str]) -> dict:
    """``conf/<name>.yaml`` with ``key=value`` overrides (OmegaConf dotlist); unknown keys, unset
    required values (``???``), a checkpoint that does not exist and a CUDA device on a machine
    without one end the command in one line (``pipeline.cli``) before anything loads. Plain
    argument parsing instead of ``@hydra.main`` because ``data=PATH`` / ``model=tiny`` would clash
    with the ``conf/data`` / ``conf/model`` config groups of the trainer, and these commands want
    no Hydra output folders."""
    from omegaconf import OmegaConf
    from omegaconf.errors import ConfigKeyError

    base = OmegaConf.load(CONF_DIR / f"{name}.yaml")
    OmegaConf.set_struct(base, True)
    bad = [a for a in argv if "=" not in a]
    if bad:
        cli.fail(f"arguments must be key=value, got {bad} (see conf/{name}.yaml, e.g. ckpt=none)")
    for arg in argv:  # one at a time, so the message names the key that is wrong
        key = arg.partition("=")[0]
        try:
            OmegaConf.merge(base, OmegaConf.from_dotlist([arg]))
        except ConfigKeyError:
            cli.fail(cli.unknown_key_message(base, key))
        except Exception as exc:  # a value of the wrong type for its key, unparsable text
            cli.fail(f"bad override {arg!r}: {str(exc).splitlines()[0]}")
    cfg = OmegaConf.merge(base, OmegaConf.from_dotlist(list(argv)))
    missing = sorted(OmegaConf.missing_keys(cfg))
    if missing:
        cli.fail(f"missing required value(s): {', '.join(k + '=...' for k in missing)} (see conf/{name}.yaml)")
    plain = OmegaConf.to_container(cfg, resolve=True)
    if "device" in plain:
        cli.check_device(plain["device"])
    if "ckpt" in plain:
        try:
            resolve_checkpoint(plain["ckpt"])
        except cli.UsageError as exc:
            cli.fail(str(exc))
    return plain


def is_none(value: Any) -> bool:
    return value is None or str(value).strip().lower() in ("none", "null", "")


def resolve_device(device: str) -> torch.device:
    if device == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    return torch.device(device)


# --------------------------------------------------------------------------- checkpoints


RANDOM_BANNER = """
##########################################################################
#  NO CHECKPOINT (ckpt=none): the model '{name}' has RANDOM WEIGHTS.     
#  Every number and picture of this run is meaningless (smoke test only).
##########################################################################
"""


CKPT_KINDS = "a .safetensors file, a trainer step-*.pt, a run folder, the released sm4rt.pt, or ckpt=none (random weights)"


class CheckpointNotFoundError(cli.UsageError, FileNotFoundError):
    """``ckpt=`` names nothing that exists (or a folder without checkpoints)."""


def _find_in_folder(folder: Path) -> Path:
    for d in (folder, folder / "checkpoints"):
        if not d.is_dir():
            continue
        for pattern in ("stage-*.safetensors", "step-*.pt"):
            found = sorted(d.glob(pattern), key=lambda p: (p.stat().st_mtime, p.name))
            if found:
                return found[-1]
    raise CheckpointNotFoundError(f"no stage-*.safetensors or step-*.pt in {folder} or {folder / 'checkpoints'}; "
                                  f"pass ckpt=<{CKPT_KINDS}>")


def resolve_checkpoint(ckpt: Any) -> Path | None:
    """The file a ``ckpt=`` value names (``None`` for ckpt=none); the one place that checks it exists."""
    if is_none(ckpt):
        return None
    path = Path(str(ckpt))
    if path.is_dir():
        return _find_in_folder(path)
    if not path.is_file():
        raise CheckpointNotFoundError(f"checkpoint ckpt={ckpt} does not exist; pass ckpt=<{CKPT_KINDS}>")
    return path


def load_model(ckpt: Any, model_cfg: Any = "giant", device: str | torch.device = "cpu", seed: int = 0):
    """(model in eval mode on ``device``, description dict) for a ``ckpt=`` value (see module doc)."""
    from . import build_model
    from . import checkpoint as ckpt_io

    device = torch.device(device)
    if is_none(ckpt):
        torch.manual_seed(seed)
        model = build_model(model_cfg)
        name = model.cfg.name if hasattr(model.cfg, "name") else str(model_cfg)
        print(RANDOM_BANNER.format(name=name), file=sys.stderr, flush=True)
        return model.to(device).eval(), {"kind": "random", "path": None, "model": str(name), "random_weights": True}
    path = resolve_checkpoint(ckpt)
    if path.suffix == ".safetensors":
        from safetensors import safe_open

        with safe_open(str(path), framework="pt") as f:
            fmt = (f.metadata() or {}).get("format")
        if fmt == ckpt_io.FORMAT:
            model = ckpt_io.load(path)
            kind = "platform"
        else:
            model = ckpt_io.load_official(path, model_cfg)
            kind = "released"
    else:
        state = torch.load(path, map_location="cpu", weights_only=True, mmap=True)
        if isinstance(state, dict) and state.get("format") == "sm4rt-train/1":
            model = build_model(model_cfg)
            model.load_state_dict(state["model"], strict=True)
            kind = "trainer-step"
        else:
            model = ckpt_io.load_official(state, model_cfg)
            kind = "released"
    return model.to(device).eval(), {"kind": kind, "path": str(path), "model": model.cfg.name,
                                     "random_weights": False}


# --------------------------------------------------------------------------- frames


def read_frames(source: str | Path, max_frames: int | None = None, stride: int = 1) -> tuple[list[np.ndarray], list[str], float | None]:
    """RGB uint8 frames of an image folder (sorted names) or a video; (frames, names, fps)."""
    import cv2

    src = Path(source)
    stride = max(1, int(stride))
    fps = None
    if src.is_dir():
        files = sorted(p for p in src.iterdir() if p.suffix.lower() in IMAGE_EXTS)[::stride]
        if max_frames:
            files = files[: int(max_frames)]
        frames, names = [], []
        for p in files:
            bgr = cv2.imread(str(p), cv2.IMREAD_COLOR)
            if bgr is None:
                raise ValueError(f"{p} cannot be decoded as an image")
            frames.append(cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB))
            names.append(p.name)
    elif src.is_file() and src.suffix.lower() in IMAGE_EXTS:
        bgr = cv2.imread(str(src), cv2.IMREAD_COLOR)
        if bgr is None:
            raise ValueError(f"{src} cannot be decoded as an image")
        frames, names = [cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)], [src.name]
    elif src.is_file():
        cap = cv2.VideoCapture(str(src))
        if not cap.isOpened():
            raise ValueError(f"{src} cannot be opened as a video")
        fps = float(cap.get(cv2.CAP_PROP_FPS)) or None
        frames, names, i = [], [], 0
        while True:
            ok, bgr = cap.read()
            if not ok or (max_frames and len(frames) >= int(max_frames)):
                break
            if i % stride == 0:
                frames.append(cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB))
                names.append(f"{src.name}#{i}")
            i += 1
        cap.release()
        if fps:
            fps /= stride
    else:
        raise FileNotFoundError(f"input {src} is neither a folder of frames nor a video file")
    if not frames:
        raise ValueError(f"no frames found in {src}")
    return frames, names, fps


def resize_frames(frames: list[np.ndarray], long_side: int = 518, multiple: int = 14) -> np.ndarray:
    """The released resizing: size from the first frame, long side ``long_side``, short side the
    nearest multiple of 14 (>= 14), Lanczos. Returns (S, H, W, 3) uint8."""
    from PIL import Image

    from pipeline.geometry import target_size

    h0, w0 = frames[0].shape[:2]
    long_side = int(round(long_side / multiple)) * multiple  # a multiple of the patch, like 518
    th, tw = target_size(h0, w0, long_side, multiple)
    return np.stack([np.asarray(Image.fromarray(f).resize((tw, th), Image.Resampling.LANCZOS)) for f in frames])


# --------------------------------------------------------------------------- pictures


def pca_colors(weights: np.ndarray) -> np.ndarray:
    """(H, W, N) weights -> (H, W, 3) uint8: the first three principal components, each mapped to
    [0, 255] by its 1st-99th percentile; sign fixed so the largest loading is positive."""
    h, w, n = weights.shape
    x = weights.reshape(-1, n).astype(np.float64)
    x = x - x.mean(0)
    _, _, vt = np.linalg.svd(x, full_matrices=False)
    vt = vt[:3]
    vt = vt * np.sign(vt[np.arange(vt.shape[0]), np.abs(vt).argmax(1)])[:, None]
    comp = x @ vt.T
    if comp.shape[1] < 3:
        comp = np.concatenate([comp, np.zeros((comp.shape[0], 3 - comp.shape[1]))], 1)
    lo, hi = np.percentile(comp, 1, axis=0), np.percentile(comp, 99, axis=0)
    out = (comp - lo) / np.where(hi - lo > 1e-12, hi - lo, 1.0)
    return (np.clip(out, 0, 1) * 255).round().astype(np.uint8).reshape(h, w, 3)


def label_colors(labels: np.ndarray) -> np.ndarray:
    rng = np.random.default_rng(0)
    palette = rng.integers(40, 256, size=(int(labels.max()) + 1, 3)).astype(np.uint8)
    return palette[labels]


def project(points_world: np.ndarray, cam2world: np.ndarray, intrinsics: np.ndarray):
    """(n, 3) world points -> pixel (u, v) (n, 2) and camera depth z (n,)."""
    rot, cen = cam2world[:3, :3], cam2world[:3, 3]
    pc = (points_world - cen) @ rot  # R^T (x - c) in row-vector form
    z = pc[:, 2]
    zs = np.where(np.abs(z) > 1e-9, z, 1e-9)
    u = intrinsics[0, 0] * pc[:, 0] / zs + intrinsics[0, 2]
    v = intrinsics[1, 1] * pc[:, 1] / zs + intrinsics[1, 2]
    return np.stack([u, v], 1), z


def splat(points_world: np.ndarray, colors: np.ndarray, cam2world, intrinsics, hw) -> np.ndarray:
    """Points drawn with their colours, the nearest point winning at each pixel (z-buffer)."""
    h, w = hw
    canvas = np.zeros((h, w, 3), np.uint8)
    uv, z = project(points_world, cam2world, intrinsics)
    ui, vi = np.round(uv[:, 0]).astype(np.int64), np.round(uv[:, 1]).astype(np.int64)
    ok = np.isfinite(z) & (z > 1e-6) & (ui >= 0) & (ui < w) & (vi >= 0) & (vi < h)
    pix, zz, col = vi[ok] * w + ui[ok], z[ok], colors[ok]
    order = np.lexsort((zz, pix))  # by pixel, nearest first
    first = np.ones(order.size, bool)
    first[1:] = pix[order][1:] != pix[order][:-1]
    sel = order[first]
    canvas.reshape(-1, 3)[pix[sel]] = col[sel]
    return canvas


def grid_indices(h: int, w: int, count: int) -> np.ndarray:
    """~count pixel indices on a regular grid over an (h, w) image, raster order."""
    step = max(1, int(np.sqrt(h * w / max(count, 1))))
    vv, uu = np.meshgrid(np.arange(step // 2, h, step), np.arange(step // 2, w, step), indexing="ij")
    return (vv * w + uu).reshape(-1)[:count]


def track_frames(images, tracks, cam2world, intrinsics, num_tracks: int = 400, tail: int = 8) -> list[np.ndarray]:
    """Frames of the track video: [input + track heads/tails | splat of all tracked points]."""
    import cv2

    s, h, w = images.shape[:3]
    colors = images[0].reshape(-1, 3)
    flat = tracks.reshape(s, -1, 3)
    idx = grid_indices(h, w, num_tracks)
    uv_hist = np.stack([project(flat[t, idx], cam2world[t], intrinsics[t])[0] for t in range(s)])  # (S, m, 2)
    out = []
    for t in range(s):
        left = np.ascontiguousarray(images[t].copy())
        for j in range(idx.size):
            col = tuple(int(c) for c in colors[idx[j]])
            pts = uv_hist[max(0, t - tail): t + 1, j]
            if not np.isfinite(pts).all() or np.abs(pts).max() > 4 * max(h, w):
                continue
            if len(pts) > 1:
                cv2.polylines(left, [np.round(pts).astype(np.int32)[:, None]], False, col, 1, cv2.LINE_AA)
            cv2.circle(left, tuple(int(v) for v in np.round(pts[-1])), 1, col, -1, cv2.LINE_AA)
        right = splat(flat[t], colors, cam2world[t], intrinsics[t], (h, w))
        out.append(np.concatenate([left, right], axis=1))
    return out


def write_video(frames: list[np.ndarray], path_stem: Path, fps: float, kind: str = "mp4") -> Path:
    """MP4 (OpenCV mp4v) or GIF (Pillow); falls back to GIF when the MP4 writer cannot open."""
    import cv2

    if kind == "mp4":
        path = path_stem.with_suffix(".mp4")
        h, w = frames[0].shape[:2]
        writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), float(fps), (w, h))
        if writer.isOpened():
            for f in frames:
                writer.write(cv2.cvtColor(f, cv2.COLOR_RGB2BGR))
            writer.release()
            if path.exists() and path.stat().st_size > 0:
                return path
        writer.release()
        print(f"warning: the MP4 writer could not write {path}; writing a GIF instead", file=sys.stderr)
    from PIL import Image

    path = path_stem.with_suffix(".gif")
    imgs = [Image.fromarray(f) for f in frames]
    imgs[0].save(path, save_all=True, append_images=imgs[1:], duration=int(round(1000 / fps)), loop=0)
    return path


def write_ply(path: Path, points: np.ndarray, colors: np.ndarray) -> int:
    """Binary little-endian PLY with float xyz and uchar rgb; non-finite points are dropped."""
    ok = np.isfinite(points).all(axis=1)
    rec = np.empty(int(ok.sum()), dtype=[("x", "<f4"), ("y", "<f4"), ("z", "<f4"),
                                         ("red", "u1"), ("green", "u1"), ("blue", "u1")])
    rec["x"], rec["y"], rec["z"] = points[ok, 0], points[ok, 1], points[ok, 2]
    rec["red"], rec["green"], rec["blue"] = colors[ok, 0], colors[ok, 1], colors[ok, 2]
    header = ("ply\nformat binary_little_endian 1.0\ncomment SM4RT tracked frame-0 points\n"
              f"element vertex {rec.size}\nproperty float x\nproperty float y\nproperty float z\n"
              "property uchar red\nproperty uchar green\nproperty uchar blue\nend_header\n")
    with open(path, "wb") as f:
        f.write(header.encode("ascii"))
        f.write(rec.tobytes())
    return int(rec.size)


# --------------------------------------------------------------------------- the command


def predict(cfg: dict) -> dict:
    """Run the whole command on a resolved config (see conf/predict.yaml); returns the summary."""
    from . import dense_motion

    t_start = time.perf_counter()
    out_dir = Path(cfg["out"])
    out_dir.mkdir(parents=True, exist_ok=True)
    device = resolve_device(cfg["device"])
    frames, names, video_fps = read_frames(cfg["input"], cfg.get("max_frames"), cfg.get("stride", 1))
    fps = float(cfg["fps"] or video_fps or 10.0)
    images = resize_frames(frames, int(cfg["long_side"]))
    s, h, w = images.shape[:3]
    print(f"{s} frames of {frames[0].shape[1]}x{frames[0].shape[0]} -> {w}x{h}, device {device}", flush=True)

    model, ckpt_info = load_model(cfg["ckpt"], cfg["model"], device, int(cfg.get("seed", 0)))
    x = torch.from_numpy(images).to(device).permute(0, 3, 1, 2).float().div(255)[None]
    t_model = time.perf_counter()
    with torch.inference_mode():
        out = model(x)
        if device.type == "cuda":
            torch.cuda.synchronize()
    t_model = time.perf_counter() - t_model

    arrays = {k: out[k][0].float().cpu().numpy() for k in
              ("depth", "depth_conf", "cam2world", "intrinsics", "points", "points0", "weights", "twists",
               "twists_raw", "tracks")}
    g = cfg["grouping"]
    grouping_info = None
    if g["enabled"]:
        from .grouping import adaptive_grouping

        res = adaptive_grouping(out.weights, eps=g["eps"], min_samples=g["min_samples"],
                                min_cluster_size=g["min_cluster_size"], revert_threshold=g["revert_threshold"],
                                backend=g["backend"], fit_points=g["fit_points"], seed=int(cfg.get("seed", 0)))
        with torch.inference_mode():
            tracks = dense_motion.tracks(res.weights, out.twists, out.points0,
                                         recenter_compose=not model.cfg.official_inference)
        arrays.update(weights_raw=arrays["weights"], tracks_raw=arrays["tracks"],
                      weights=res.weights[0].float().cpu().numpy(), tracks=tracks[0].float().cpu().numpy(),
                      labels=res.labels[0])
        grouping_info = {"clusters": res.num_clusters[0], "noise_fraction": res.noise_fraction[0],
                         "reverted": int(res.reverted.sum()), "backend": res.backend}

    files: dict[str, Any] = {}
    o = cfg["outputs"]
    if o["npz"]:
        p = out_dir / "predictions.npz"
        np.savez(p, images=images, frame_names=np.array(names), fps=np.float64(fps),
                 random_weights=np.bool_(ckpt_info["random_weights"]), **arrays)
        files["npz"] = p.name
    if o["assignment"]:
        from pipeline.image_files import write_image

        write_image(out_dir / "assignment.png", pca_colors(arrays["weights_raw" if g["enabled"] else "weights"]))
        files["assignment"] = "assignment.png"
        if g["enabled"]:
            write_image(out_dir / "groups.png", label_colors(arrays["labels"]))
            files["groups"] = "groups.png"
    if o["video"]:
        vid = track_frames(images, arrays["tracks"], arrays["cam2world"], arrays["intrinsics"],
                           int(cfg["video_tracks"]), int(cfg["mcap"]["tail"]))
        files["video"] = write_video(vid, out_dir / "tracks", fps, str(o["video"])).name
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

        encoding = str(m.get("encoding", "json"))
        counts = write_scene_mcap(out_dir / "scene.mcap", images, arrays["cam2world"], arrays["intrinsics"],
                                  arrays["tracks"], fps, grid_indices(h, w, int(m["max_tracks"])), encoding=encoding,
                                  point_stride=int(m["point_stride"]), tail=int(m["tail"]),
                                  jpeg_quality=int(m["jpeg_quality"]))
        files["mcap"] = {"path": "scene.mcap", "encoding": encoding, "messages": counts}

    summary = {"input": str(cfg["input"]), "frames": s, "size_hw": [h, w], "fps": fps, "device": str(device),
               "checkpoint": ckpt_info, "num_bases": int(arrays["weights"].shape[-1]),
               "official_inference": bool(model.cfg.official_inference), "grouping": grouping_info, "files": files,
               "seconds": {"model": round(t_model, 3), "total": round(time.perf_counter() - t_start, 3)},
               "config": cfg}
    (out_dir / "summary.json").write_text(json.dumps(summary, indent=2))
    if ckpt_info["random_weights"]:
        print(RANDOM_BANNER.format(name=ckpt_info["model"]), file=sys.stderr, flush=True)
    print(f"wrote {out_dir}: {', '.join(k for k in files)} (model {t_model:.2f} s)", flush=True)
    return summary


def main(argv: Sequence[str] | None = None) -> dict:
    argv = list(sys.argv[1:] if argv is None else argv)
    if any(a in ("-h", "--help") for a in argv):
        print(__doc__)
        raise SystemExit(0)
    cfg = load_config("predict", argv)
    if not Path(str(cfg["input"])).exists():
        cli.fail(f"input={cfg['input']} does not exist; pass input=<a folder of frames or a video file>")
    return predict(cfg)


if __name__ == "__main__":
    main()
