"""Dynamic Replica as released: `<root>/<split>/frame_annotations_<split>.jgz` plus per-view folders.

Each split folder (train, valid, test, real, ...) holds `frame_annotations_<split>.jgz`, a gzipped
JSON list of PyTorch3D frame annotations of both views, and `<seq>_source_{left,right}/` with
`images/`, `depths/`, `masks/` and (left view only) `trajectories/%06d.pth`. Paths in the
annotations are relative to the split folder; paths that already start with the split name
(relative to the root) are accepted too. Only the left view is converted (it alone has tracks).

Conventions converted here, once:
- viewpoint (R, T) is PyTorch3D's row-vector world-to-view, X_view = X_world @ R + T, with +X left
  and +Y up: OpenCV world-to-camera is R_cv = diag(-1,-1,1) R^T, t_cv = diag(-1,-1,1) T, inverted
  to cam2world;
- focal_length / principal_point are NDC per `intrinsics_format`: s = min(W,H)/2 on both axes for
  `ndc_isotropic`, (W/2, H/2) for `ndc_norm_image_bounds`; f_px = f s and c = (W/2, H/2) - p s in
  PyTorch3D's screen space, whose pixel centres sit at i + 0.5, so OpenCV's is c - 0.5;
- depth PNGs hold float16 bit patterns (metres, planar z); values below 1e-5 or non-finite are 0;
- trajectories: `traj_3d_world` (N,3) world, `verts_inds_vis` (N,) per frame, read with
  `torch.load(weights_only=True)` (no arbitrary unpickling); visible = flag and inside the image.
"""
from __future__ import annotations

import functools
import gzip
import json
import zlib
from pathlib import Path
from typing import Iterator

import numpy as np

from common import geometry as geo
from common.image_files import ImageReadError, read_image

from ..shards import Sample
from ..windows import TrackScene, TrackWindow, WindowOptions, iter_window_samples
from .base import SceneError, SceneRef, require_folder, sanitise_key

P3D_TO_CV = np.diag([-1.0, -1.0, 1.0])
DEPTH_EPS = 1e-5
ANNOTATIONS = "frame_annotations_{}.jgz"


@functools.lru_cache(maxsize=2)
def _read_annotations(path: str) -> list:
    with gzip.open(path, "rt", encoding="utf8") as f:
        data = json.load(f)
    if not isinstance(data, list):
        raise ValueError("not a JSON list of frame annotations")
    return data


def _is_left(ann: dict) -> bool:
    name = ann.get("camera_name")
    if name is not None:
        return name == "left"
    return "_source_left" in str(ann.get("image", {}).get("path", ""))


def pytorch3d_to_opencv(R, T) -> np.ndarray:
    """PyTorch3D viewpoint (row-vector world-to-view) -> OpenCV cam2world 4x4."""
    R = np.asarray(R, np.float64).reshape(3, 3)
    T = np.asarray(T, np.float64).reshape(3)
    return geo.invert_se3(geo.se3(P3D_TO_CV @ R.T, P3D_TO_CV @ T))


def ndc_to_pixels(focal, principal, hw, fmt: str) -> np.ndarray:
    h, w = hw
    half = np.array([w / 2, h / 2])
    if fmt == "ndc_isotropic":
        s = np.full(2, min(w, h) / 2)
    elif fmt == "ndc_norm_image_bounds":
        s = half
    else:
        raise SceneError(f"unknown intrinsics_format {fmt!r} (expected ndc_isotropic or ndc_norm_image_bounds)")
    f = np.asarray(focal, np.float64).reshape(2) * s
    c = half - np.asarray(principal, np.float64).reshape(2) * s - 0.5  # screen (centres at +0.5) -> OpenCV
    return np.array([[f[0], 0.0, c[0]], [0.0, f[1], c[1]], [0.0, 0.0, 1.0]])


def read_float16_depth(path: Path) -> np.ndarray:
    try:
        bits = read_image(path, np.uint16, 1)
    except ImageReadError as exc:
        raise SceneError(str(exc)) from exc
    depth = np.ascontiguousarray(bits).view(np.float16).astype(np.float32)
    return np.where(np.isfinite(depth) & (depth >= DEPTH_EPS), depth, 0.0).astype(np.float32)


def load_trajectory(path: Path) -> tuple[np.ndarray, np.ndarray]:
    import pickle

    import torch

    try:
        data = torch.load(path, map_location="cpu", weights_only=True)
    except FileNotFoundError as exc:
        raise SceneError(f"trajectories/{path.name} is missing") from exc
    except (pickle.UnpicklingError, RuntimeError, EOFError, OSError, ValueError, AttributeError) as exc:
        # weights_only refuses anything but tensors and plain containers: report, never execute.
        raise SceneError(f"trajectories/{path.name}: unreadable or not plain tensors ({type(exc).__name__}: "
                         f"{str(exc).splitlines()[0][:160]})") from exc
    if not isinstance(data, dict) or "traj_3d_world" not in data or "verts_inds_vis" not in data:
        keys = sorted(data) if isinstance(data, dict) else type(data).__name__
        raise SceneError(f"trajectories/{path.name}: expected traj_3d_world and verts_inds_vis, found {keys}")
    xyz = np.asarray(data["traj_3d_world"].detach().cpu().numpy(), np.float64)
    vis = np.asarray(data["verts_inds_vis"].detach().cpu().numpy()).astype(bool)
    if xyz.ndim != 2 or xyz.shape[1] != 3 or vis.shape != (xyz.shape[0],):
        raise SceneError(f"trajectories/{path.name}: traj_3d_world {xyz.shape}, verts_inds_vis {vis.shape}")
    return xyz, vis


class DynamicReplicaSource:
    """`dataset=dynamic_replica` (left views)."""

    name = "dynamic_replica"

    def __init__(self, root: str | Path, options: WindowOptions, *, splits: list[str] | None):
        self.root = Path(root)
        self.options = options
        self.splits = splits

    def _split_dirs(self) -> list[tuple[str, Path]]:
        require_folder(self.root)
        found = [(p.name[len("frame_annotations_"):-len(".jgz")], p.parent)
                 for p in sorted(self.root.glob("frame_annotations_*.jgz")) + sorted(self.root.glob("*/frame_annotations_*.jgz"))]
        return [(s, d) for s, d in found if not self.splits or s in self.splits]

    def list_scenes(self) -> list[SceneRef]:
        refs = []
        for split, split_dir in self._split_dirs():
            path = split_dir / ANNOTATIONS.format(split)
            try:
                annotations = _read_annotations(str(path))
            except (OSError, EOFError, zlib.error, ValueError, UnicodeDecodeError) as exc:
                # One unreadable index is one failed entry in the report, not a crashed job.
                refs.append(SceneRef(f"frame_annotations_{split}", split, str(path),
                                     extra={"error": f"{path.name}: unreadable ({type(exc).__name__}: {exc})"}))
                continue
            per_seq: dict[str, list] = {}
            for ann in annotations:
                if isinstance(ann, dict) and _is_left(ann):
                    per_seq.setdefault(str(ann.get("sequence_name")), []).append(ann)
            for seq in sorted(per_seq):
                # The left view's annotations travel with the ref, so a worker does not parse the whole index.
                refs.append(SceneRef(sanitise_key(seq), split, str(split_dir), extra={"sequence": seq, "frames": per_seq[seq]}))
        return refs

    def _resolve(self, split_dir: Path, rel: str) -> Path:
        path = split_dir / rel
        return path if path.exists() or not (self.root / rel).exists() else self.root / rel

    def read_scene(self, ref: SceneRef) -> TrackScene:
        if "error" in ref.extra:
            raise SceneError(ref.extra["error"])
        split_dir = Path(ref.location)
        try:
            frames = sorted(ref.extra["frames"], key=lambda a: int(a["frame_number"]))
            numbers = [int(a["frame_number"]) for a in frames]
            if numbers != list(range(len(frames))):
                raise SceneError(f"left-view frame numbers are not 0..{len(frames) - 1} (got {numbers[:5]}...)")
            hw = tuple(int(x) for x in frames[0]["image"]["size"])
            c2w, ks, images, depths, trajs = [], [], [], [], []
            for a in frames:
                vp = a["viewpoint"]
                if tuple(int(x) for x in a["image"]["size"]) != hw:
                    raise SceneError(f"frame {a['frame_number']}: image size {a['image']['size']} differs from frame 0")
                c2w.append(pytorch3d_to_opencv(vp["R"], vp["T"]))
                ks.append(ndc_to_pixels(vp["focal_length"], vp["principal_point"], hw,
                                        vp.get("intrinsics_format", "ndc_norm_image_bounds")))
                images.append(self._resolve(split_dir, a["image"]["path"]))
                depths.append(self._resolve(split_dir, a["depth"]["path"]))
                traj = (a.get("trajectories") or {}).get("path") or \
                    f"{ref.extra['sequence']}_source_left/trajectories/{int(a['frame_number']):06d}.pth"
                trajs.append(self._resolve(split_dir, traj))
        except (KeyError, TypeError, ValueError) as exc:
            raise SceneError(f"frame annotation malformed: {type(exc).__name__}: {exc}") from exc
        num = len(frames)
        cam2world, intrinsics = np.stack(c2w), np.stack(ks)

        def load_rgb(idx):
            out = []
            for i in idx:
                try:
                    image = read_image(images[i], np.uint8)
                except ImageReadError as exc:
                    raise SceneError(str(exc)) from exc
                if image.ndim != 3 or image.shape[2] not in (3, 4):
                    raise SceneError(f"{images[i].name}: expected an RGB image, found shape {image.shape}")
                out.append(image[..., :3])
            try:
                return np.stack(out)
            except ValueError as exc:
                raise SceneError(f"images of different sizes: {exc}") from exc

        def load_depth(idx):
            out = [read_float16_depth(depths[i]) for i in idx]
            for i, d in zip(idx, out):
                if d.shape != hw:
                    raise SceneError(f"{depths[i].name} is {d.shape[1]}x{d.shape[0]}, the annotation says {hw[1]}x{hw[0]}")
            return np.stack(out)

        def load_tracks(idx):
            xyz, vis = zip(*(load_trajectory(trajs[i]) for i in idx))
            if len({x.shape[0] for x in xyz}) != 1:
                raise SceneError(f"trajectory files of one sequence have different vertex counts {sorted({x.shape[0] for x in xyz})}")
            xyz, vis = np.stack(xyz), np.stack(vis)
            valid = np.isfinite(xyz).all(-1)
            h, w = hw
            inside = np.zeros_like(vis)
            for t, i in enumerate(idx):  # visible: the renderer's flag and inside this frame's image
                uv, z = geo.world_to_pixels(np.where(valid[t][:, None], xyz[t], 0.0), cam2world[i], intrinsics[i])
                inside[t] = (z > 0) & (uv[:, 0] >= -0.5) & (uv[:, 0] < w - 0.5) & (uv[:, 1] >= -0.5) & (uv[:, 1] < h - 0.5)
            return TrackWindow(xyz=np.where(valid[..., None], xyz, 0.0), valid=valid, vis=vis & valid & inside)

        return TrackScene(dataset=self.name, scene_id=ref.scene_id, split=ref.split, num_frames=num, source_hw=hw,
                          intrinsics=intrinsics, cam2world=cam2world, load_rgb=load_rgb, load_depth=load_depth,
                          load_tracks=load_tracks, frame_ids=[float(a.get("frame_timestamp", i)) for i, a in enumerate(frames)],
                          extra_meta={"source": {"sequence": ref.extra.get("sequence"), "view": "left",
                                                 "intrinsics_format": frames[0]["viewpoint"].get("intrinsics_format")}})

    def convert(self, ref: SceneRef) -> Iterator[Sample]:
        yield from iter_window_samples(self.read_scene(ref), self.options)
