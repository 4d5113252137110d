"""HyperSim: the raw release as downloaded (`dataset.layout: raw`, read in hypersim_raw.py with h5py)
and the package CUT3R's preprocess_hypersim.py writes (`preprocessed`, what SM4RT's depth_hypersim.py reads).

Preprocessed layout under `dataset.root`: `<scene>/<cam_NN>/<frame:06d>_rgb.png`, `_depth.npy`
(float32 metres) and `_cam.npz {intrinsics (3,3), pose (4,4)}`. Each camera trajectory of a scene is
one sequence (`<scene>_<cam_NN>`); `<root>/<split>/<scene>/...` gives a split, else `train`.

Conventions converted here, once: `pose` is OpenCV camera-to-world (CUT3R already applied
`R_c2w · diag(1,-1,-1)` and the metres-per-asset-unit scale); `depth_kind: planar` (CUT3R's
output) is z, `depth_kind: ray` is HyperSim's own distance to the camera centre and is turned into
z with `geometry.ray_distance_to_planar`; non-finite and non-positive depth becomes 0 (HyperSim
has NaN where no geometry was hit). The raw layout's conventions are in hypersim_raw.py.
"""
from __future__ import annotations

import re
from pathlib import Path
from typing import Iterator

import numpy as np

from common import geometry as geo

from ..shards import Sample
from ..static_windows import StaticOptions, iter_static_samples
from ..windows import TrackScene
from . import hypersim_raw
from .base import SceneError, SceneRef, in_order, marked_scene_folders, require_folder, sanitise_key
from .conversions import first_image_hw, image_loaders, load_npz

FRAME = re.compile(r"^(\d+)_rgb\.(png|jpg)$")


def read_depth_npy(path: Path) -> np.ndarray:
    try:
        depth = np.load(path, allow_pickle=False)
    except (OSError, ValueError, EOFError) as exc:
        raise SceneError(f"{path.name}: unreadable npy ({exc})") from exc
    if depth.ndim == 3 and depth.shape[-1] == 1:
        depth = depth[..., 0]
    if depth.ndim != 2 or not np.issubdtype(depth.dtype, np.floating):
        raise SceneError(f"{path.name}: expected an (H,W) float depth map, got {depth.dtype} {depth.shape}")
    depth = depth.astype(np.float32)
    return np.where(np.isfinite(depth) & (depth > 0), depth, 0.0).astype(np.float32)


class HypersimSource:
    """`dataset=hypersim`."""

    name = "hypersim"

    def __init__(self, root: str | Path, options: StaticOptions, *, layout: str, splits: list[str] | None,
                 depth_kind: str, rgb: str):
        if layout not in ("raw", "preprocessed"):
            raise ValueError(f"dataset.layout must be raw or preprocessed, got {layout!r}")
        if depth_kind not in ("planar", "ray"):
            raise ValueError(f"dataset.depth_kind must be planar or ray, got {depth_kind!r}")
        if rgb not in ("tonemap", "color_hdf5"):
            raise ValueError(f"dataset.rgb must be tonemap or color_hdf5, got {rgb!r}")
        self.root, self.options, self.splits, self.depth_kind = Path(root), options, splits, depth_kind
        self.layout, self.rgb = layout, rgb
        self._table = None

    def list_scenes(self) -> list[SceneRef]:
        require_folder(self.root)
        if self.layout == "raw":
            refs = [SceneRef(sanitise_key(sid), split, str(cam)) for split, sid, cam in hypersim_raw.list_raw_scenes(self.root)]
            return in_order(refs, self.splits)
        refs = [SceneRef(sanitise_key(f"{cam.parent.name}_{cam.name}"), split_dir or "train", str(cam))
                for split_dir, cam in marked_scene_folders(self.root, "cam_*") if cam.is_dir()]
        return in_order(refs, self.splits)

    def read_scene(self, ref: SceneRef) -> TrackScene:
        if self.layout == "raw":
            if self._table is None:  # one read per worker of the ~460-row table
                self._table = hypersim_raw.read_camera_table(self.root / hypersim_raw.CAMERA_TABLE)
            return hypersim_raw.read_raw_scene(ref, self.root, self._table, self.rgb, self.name)
        cam = Path(ref.location)
        frames = sorted((int(m.group(1)), p) for p in cam.iterdir() if (m := FRAME.match(p.name)))
        if not frames:
            raise SceneError("no <frame>_rgb.png frames")
        rgb_files, depth_files, ks, poses = [], [], [], []
        for f, rgb in frames:
            stem = rgb.name.split("_rgb")[0]
            depth, cam_npz = cam / f"{stem}_depth.npy", cam / f"{stem}_cam.npz"
            if not depth.exists() or not cam_npz.exists():
                raise SceneError(f"frame {stem}: {depth.name} or {cam_npz.name} is missing")
            data = load_npz(cam_npz)
            if "intrinsics" not in data or "pose" not in data:
                raise SceneError(f"{cam_npz.name}: needs intrinsics and pose, has {sorted(data)}")
            ks.append(np.asarray(data["intrinsics"], np.float64).reshape(3, 3))
            poses.append(np.asarray(data["pose"], np.float64).reshape(4, 4))
            rgb_files.append(rgb)
            depth_files.append(depth)
        k = np.stack(ks)
        if self.depth_kind == "ray":
            by_path = {p: k[i] for i, p in enumerate(depth_files)}

            def decode(path):
                return geo.ray_distance_to_planar(read_depth_npy(path), by_path[path])
        else:
            decode = read_depth_npy
        load_rgb, load_depth = image_loaders(rgb_files, depth_files, decode)
        return TrackScene(dataset=self.name, scene_id=ref.scene_id, split=ref.split, num_frames=len(frames),
                          source_hw=first_image_hw(rgb_files[0]), intrinsics=k, cam2world=np.stack(poses),
                          load_rgb=load_rgb, load_depth=load_depth, frame_ids=[f for f, _ in frames],
                          extra_meta={"source": {"layout": "preprocessed", "depth_kind": self.depth_kind,
                                                 "scene": cam.parent.name, "camera": cam.name}})

    def convert(self, ref: SceneRef) -> Iterator[Sample]:
        yield from iter_static_samples(self.read_scene(ref), self.options)
