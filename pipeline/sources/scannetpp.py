"""ScanNet++: the raw release as downloaded (`dataset.layout: raw`) or the per-scene package most
labs train on, CUT3R's preprocess_scannetpp.py output (`preprocessed`); `auto` tells them apart.

Raw layout (`<root>/data/<scene>/`, or `<root>/<scene>/`; splits from `<root>/splits/*.txt`:
nvs_sem_train -> train, nvs_sem_val -> val, any other list by its name, scenes in no list
`unlisted`, everything `train` without lists): the DSLR stream (scannetpp_dslr.py: fisheye frames
undistorted to the publisher's pinhole camera, depth ray-cast from scans/mesh_aligned_0.05.ply) and
the iPhone stream (scannetpp_iphone.py: rgb.mkv or rgb/, depth.bin, iphone/colmap or
pose_intrinsic_imu.json).

Preprocessed layout under `dataset.root`:
  <scene>/images/<name>.jpg, <scene>/depth/<name>.png, <scene>/scene_metadata.npz
  (or new_scene_metadata.npz) with `images` (N,) names, `trajectories` (N,4,4), `intrinsics` (N,3,3).
  A first-level folder per split (`<root>/<split>/<scene>/`) or none (`train`).
  Conventions converted here, once: depth PNGs are uint16 millimetres (/1000 -> m, 0 = invalid);
  `trajectories` are OpenCV camera-to-world; `intrinsics` are in COLMAP's pixel convention (pixel
  centres at +0.5; CUT3R's `opencv_to_colmap_intrinsics` added 0.5 to cx, cy), so 0.5 is taken off
  here (configurable `colmap_half_pixel`).

In both, DSLR (`DSC*`) and iPhone (`frame_*`) images of a scene have different cameras and sizes,
so each stream is its own sequence (`<scene>_dslr`, `<scene>_iphone`), frames in name order;
`dataset.streams` picks them.
"""
from __future__ import annotations

from pathlib import Path
from typing import Iterator

import numpy as np

from ..shards import Sample
from ..static_windows import StaticOptions, iter_static_samples
from ..windows import TrackScene
from .base import SceneError, SceneRef, in_order, marked_scene_folders, require_folder, sanitise_key
from .conversions import first_image_hw, image_loaders, millimetre_png, read_scene_metadata
from .scannetpp_dslr import CAMERA_SOURCES, LISTS, read_dslr
from .scannetpp_iphone import POSE_SOURCES, read_iphone

COLLECTIONS = {"dslr": "DSC", "iphone": "frame_"}
LAYOUTS = ("raw", "preprocessed", "auto")
SPLIT_NAMES = {"nvs_sem_train": "train", "nvs_sem_val": "val"}


def collection_of(name: str) -> str:
    return next((c for c, prefix in COLLECTIONS.items() if name.startswith(prefix)), "other")


def detect_layout(root: Path) -> str:
    """`raw` if scene folders hold dslr/ or iphone/, `preprocessed` if they hold images/."""
    for base in (root / "data", root):
        if any(p.is_dir() for pattern in ("*/dslr", "*/iphone") for p in base.glob(pattern)):
            return "raw"
    if any(root.glob("*/images")) or any(root.glob("*/*/images")):
        return "preprocessed"
    raise ValueError(f"dataset.root {root} holds neither the raw release (data/<scene>/dslr or iphone) nor "
                     "CUT3R's package (<scene>/images); point dataset.root at one or set dataset.layout")


def release_splits(root: Path) -> dict[str, str] | None:
    """{scene: split} from the release's splits/*.txt, None when it has none."""
    lists = sorted((root / "splits").glob("*.txt")) if (root / "splits").is_dir() else []
    if not lists:
        return None
    out = {}
    for path in lists:
        for line in path.read_text().splitlines():
            if line.strip():
                out.setdefault(line.strip(), SPLIT_NAMES.get(path.stem, path.stem))
    return out


class ScanNetppSource:
    """`dataset=scannetpp`."""

    name = "scannetpp"

    def __init__(self, root: str | Path, options: StaticOptions, *, layout: str, splits: list[str] | None,
                 streams: list[str], colmap_half_pixel: bool, dslr_cameras: str, dslr_lists: list[str],
                 mesh_near: float, mesh_far: float, iphone_poses: str, iphone_pose_check_deg: float):
        for key, value, choices in (("layout", layout, LAYOUTS), ("dslr_cameras", dslr_cameras, CAMERA_SOURCES),
                                    ("iphone_poses", iphone_poses, POSE_SOURCES)):
            if value not in choices:
                raise ValueError(f"dataset.{key} must be one of {', '.join(choices)}, got {value!r}")
        for key, values, choices in (("streams", streams, tuple(COLLECTIONS)), ("dslr_lists", dslr_lists, LISTS)):
            if not values or set(values) - set(choices):
                raise ValueError(f"dataset.{key} must be a non-empty list of {', '.join(choices)}, got {values!r}")
        self.root, self.options, self.splits = Path(root), options, splits
        self.layout = layout
        self.streams = tuple(streams)
        self.half_pixel = 0.5 if colmap_half_pixel else 0.0
        self.dslr = {"cameras": dslr_cameras, "lists": tuple(dslr_lists), "near": mesh_near, "far": mesh_far}
        self.iphone = {"poses": iphone_poses, "pose_check_deg": iphone_pose_check_deg}

    def resolved_layout(self) -> str:
        return detect_layout(self.root) if self.layout == "auto" else self.layout

    def list_scenes(self) -> list[SceneRef]:
        require_folder(self.root)
        return in_order(self._raw_scenes() if self.resolved_layout() == "raw" else self._preprocessed_scenes(), self.splits)

    def _raw_scenes(self) -> list[SceneRef]:
        data = self.root / "data" if (self.root / "data").is_dir() else self.root
        splits = release_splits(self.root)
        refs = []
        for scene_dir in sorted(p for p in data.iterdir() if p.is_dir()):
            if not any((scene_dir / d).is_dir() for d in ("dslr", "iphone", "scans")):
                continue
            split = "train" if splits is None else splits.get(scene_dir.name, "unlisted")
            for stream in self.streams:  # a stream folder missing from a scene is reported, not skipped
                refs.append(SceneRef(sanitise_key(f"{scene_dir.name}_{stream}"), split, str(scene_dir),
                                     extra={"collection": stream, "layout": "raw"}))
        return refs

    def _preprocessed_scenes(self) -> list[SceneRef]:
        refs = []
        for split_dir, images in marked_scene_folders(self.root, "images"):
            scene_dir, split = images.parent, split_dir or "train"
            names = sorted(p.stem for p in images.iterdir() if p.suffix.lower() in (".jpg", ".jpeg", ".png"))
            for coll in self.streams:
                if any(collection_of(n) == coll for n in names):
                    refs.append(SceneRef(sanitise_key(f"{scene_dir.name}_{coll}"), split, str(scene_dir),
                                         extra={"collection": coll}))
        return refs

    def read_scene(self, ref: SceneRef) -> TrackScene:
        scene_dir = Path(ref.location)
        coll = ref.scene_id.rsplit("_", 1)[1]
        if ref.extra.get("layout") == "raw":
            if not (scene_dir / coll).is_dir():
                raise SceneError(f"{coll}/ is missing (dataset.streams asks for it)")
            if coll == "dslr":
                return read_dslr(ref, self.name, self.dslr["cameras"], self.dslr["lists"], self.dslr["near"],
                                 self.dslr["far"])
            return read_iphone(ref, self.name, self.iphone["poses"], self.iphone["pose_check_deg"])
        meta, meta_name = read_scene_metadata(scene_dir, (3, 3))
        names = [str(n) for n in meta["images"]]
        order = sorted((Path(n).stem, i) for i, n in enumerate(names) if collection_of(Path(n).stem) == coll)
        if not order:
            raise SceneError(f"{meta_name} lists no {coll} images")
        rgb_files, depth_files = [], []
        for stem, _ in order:
            rgb = next((scene_dir / "images" / f"{stem}{ext}" for ext in (".jpg", ".JPG", ".png")
                        if (scene_dir / "images" / f"{stem}{ext}").exists()), None)
            depth = scene_dir / "depth" / f"{stem}.png"
            if rgb is None or not depth.exists():
                raise SceneError(f"{meta_name} lists {stem} but images/{stem}.jpg or depth/{stem}.png is missing")
            rgb_files.append(rgb)
            depth_files.append(depth)
        idx = np.array([i for _, i in order])
        k = meta["intrinsics"][idx].astype(np.float64).copy()
        k[:, 0, 2] -= self.half_pixel  # COLMAP pixel centres (+0.5) -> OpenCV (integers)
        k[:, 1, 2] -= self.half_pixel
        c2w = meta["trajectories"][idx].astype(np.float64)
        load_rgb, load_depth = image_loaders(rgb_files, depth_files, millimetre_png)
        return TrackScene(dataset=self.name, scene_id=ref.scene_id, split=ref.split, num_frames=len(order),
                          source_hw=first_image_hw(rgb_files[0]), intrinsics=k, cam2world=c2w, load_rgb=load_rgb,
                          load_depth=load_depth, frame_ids=[s for s, _ in order],
                          extra_meta={"source": {"layout": "preprocessed", "metadata": meta_name,
                                                 "scene": scene_dir.name, "collection": coll}})

    def convert(self, ref: SceneRef) -> Iterator[Sample]:
        yield from iter_static_samples(self.read_scene(ref), self.options)
