"""PointOdyssey as released: `<root>/<split>/<seq>/` with rgbs/, depths/, masks/, anno.npz, info.npz.

Conventions converted here, once: `extrinsics` are world-to-camera (OpenCV axes) and are inverted
to cam2world; `intrinsics` are pixel intrinsics (taken as OpenCV pixel centres: the generator
projects with them and `trajs_2d` agrees, which the window check verifies); depth PNGs are uint16
with z = v / 65535 * 1000 m, planar z, where 0 and the clip value 65535 (>= 1000 m) are invalid.
Tracks: `trajs_3d` world metres, valid = `valids` and finite, visible = `visibs` and valid and a
finite `trajs_2d` (the release has inf/NaN for points behind the camera). Sequences released
without 3D trajectories (empty `info.npz` shape, no `trajs_3d`, or a configured name prefix) are
reported as filtered. The v1.0 file name `annot.npz` is read too.
"""
from __future__ import annotations

import re
from pathlib import Path
from typing import Iterator

import numpy as np

from common import geometry as geo
from common.image_files import ImageReadError, read_image

from ..shards import Sample
from ..windows import TrackScene, TrackWindow, WindowOptions, iter_window_samples
from .base import (SceneError, SceneFiltered, SceneRef, in_order, marked_scene_folders, require_folder,
                   sanitise_key)
from .conversions import load_npz

ANNO_NAMES = ("anno.npz", "annot.npz")
ANNO_KEYS = ("trajs_2d", "trajs_3d", "visibs", "valids", "intrinsics", "extrinsics")
DEPTH_SCALE_M = 1000.0 / 65535.0


def _numbered(folder: Path, prefix: str, suffix: str) -> list[Path]:
    """The frame files `<prefix>_%05d<suffix>`, checked to be 0..n-1 without holes."""
    if not folder.is_dir():
        raise SceneError(f"{folder.name}/ is missing")
    regex = re.compile(rf"^{prefix}_(\d+){re.escape(suffix)}$")
    found = {int(m.group(1)): p for p in folder.iterdir() if (m := regex.match(p.name))}
    missing = sorted(set(range(max(found, default=-1) + 1)) - set(found))
    if missing:
        raise SceneError(f"{folder.name}/: frame(s) {missing[:5]} missing")
    return [found[i] for i in range(len(found))]


def load_annotations(seq_dir: Path) -> tuple[dict, str]:
    anno_path = next((seq_dir / n for n in ANNO_NAMES if (seq_dir / n).exists()), None)
    if anno_path is None:
        raise SceneError(f"neither {' nor '.join(ANNO_NAMES)} exists")
    info_path = seq_dir / "info.npz"
    if info_path.exists():
        info = load_npz(info_path)
        shape = np.asarray(info.get("trajs_3d", np.zeros(0))).reshape(-1)
        if shape.size < 3 or (shape == 0).any():
            raise SceneFiltered(f"no 3D trajectories (info.npz trajs_3d shape {shape.tolist()})")
    anno = load_npz(anno_path)
    if "trajs_3d" not in anno or anno["trajs_3d"].size == 0:
        raise SceneFiltered(f"no 3D trajectories ({anno_path.name} has no or an empty trajs_3d)")
    missing = [k for k in ANNO_KEYS if k not in anno]
    if missing:
        raise SceneError(f"{anno_path.name}: missing key(s) {missing}")
    s = anno["extrinsics"].shape[0]
    n = anno["trajs_3d"].shape[1] if anno["trajs_3d"].ndim == 3 else -1
    want = {"trajs_2d": (s, n, 2), "trajs_3d": (s, n, 3), "visibs": (s, n), "valids": (s, n),
            "intrinsics": (s, 3, 3), "extrinsics": (s, 4, 4)}
    for key, shape in want.items():
        if anno[key].shape != shape:
            raise SceneError(f"{anno_path.name}: {key} has shape {anno[key].shape}, expected {shape}")
    for key in ("intrinsics", "extrinsics"):
        bad = ~np.isfinite(anno[key].astype(np.float64))
        if bad.any():
            raise SceneError(f"{anno_path.name}: {key} has {int(bad.sum())} non-finite values")
    return anno, anno_path.name


class PointOdysseySource:
    """`dataset=pointodyssey`."""

    name = "pointodyssey"

    def __init__(self, root: str | Path, options: WindowOptions, *, splits: list[str] | None,
                 skip_prefixes: list[str] | None):
        self.root = Path(root)
        self.options = options
        self.splits = splits
        self.skip_prefixes = tuple(skip_prefixes or ())

    def list_scenes(self) -> list[SceneRef]:
        require_folder(self.root)
        refs = [SceneRef(sanitise_key(rgbs.parent.name), split_dir or "train", str(rgbs.parent))
                for split_dir, rgbs in marked_scene_folders(self.root, "rgbs")]
        return in_order(refs, self.splits)

    def read_scene(self, ref: SceneRef) -> TrackScene:
        seq = Path(ref.location)
        skip = next((p for p in self.skip_prefixes if seq.name.startswith(p)), None)
        if skip is not None:
            raise SceneFiltered(f"name starts with {skip!r}: released without 3D trajectories (dataset.skip_prefixes)")
        anno, anno_name = load_annotations(seq)
        s = anno["extrinsics"].shape[0]
        rgb_files = _numbered(seq / "rgbs", "rgb", ".jpg")
        depth_files = _numbered(seq / "depths", "depth", ".png")
        if len(rgb_files) != s or len(depth_files) != s:
            raise SceneError(f"{anno_name} has {s} frames, rgbs/ has {len(rgb_files)} and depths/ {len(depth_files)}")
        try:
            hw = read_image(rgb_files[0], np.uint8, 3).shape[:2]
        except ImageReadError as exc:
            raise SceneError(str(exc)) from exc

        def load_rgb(frames):
            try:
                return np.stack([read_image(rgb_files[f], np.uint8, 3) for f in frames])
            except (ImageReadError, ValueError) as exc:  # ValueError: frames of different sizes
                raise SceneError(f"rgbs/: {exc}") from exc

        def load_depth(frames):
            try:
                codes = np.stack([read_image(depth_files[f], np.uint16, 1) for f in frames])
            except (ImageReadError, ValueError) as exc:
                raise SceneError(f"depths/: {exc}") from exc
            z = codes.astype(np.float32) * np.float32(DEPTH_SCALE_M)
            return np.where((codes > 0) & (codes < 65535), z, 0.0).astype(np.float32)

        trajs_3d = anno["trajs_3d"]
        trajs_2d = anno["trajs_2d"]
        valids, visibs = anno["valids"], anno["visibs"]

        def load_tracks(frames):
            xyz = trajs_3d[frames].astype(np.float64)
            uv = trajs_2d[frames].astype(np.float64)
            valid = (valids[frames] > 0.5) & np.isfinite(xyz).all(-1)
            uv_ok = np.isfinite(uv).all(-1)
            vis = (visibs[frames] > 0.5) & valid & uv_ok
            return TrackWindow(xyz=np.where(valid[..., None], xyz, 0.0), valid=valid, vis=vis,
                               uv=np.where(uv_ok[..., None], uv, np.nan))

        k = anno["intrinsics"].astype(np.float64)
        c2w = geo.invert_se3(anno["extrinsics"].astype(np.float64))  # extrinsics are world-to-camera
        return TrackScene(dataset=self.name, scene_id=ref.scene_id, split=ref.split, num_frames=s,
                          source_hw=hw, intrinsics=k, cam2world=c2w, load_rgb=load_rgb, load_depth=load_depth,
                          load_tracks=load_tracks, extra_meta={"source": {"annotations": anno_name,
                                                                          "sequence": seq.name}})

    def convert(self, ref: SceneRef) -> Iterator[Sample]:
        yield from iter_window_samples(self.read_scene(ref), self.options)
