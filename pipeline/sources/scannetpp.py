"""ScanNet++ as the preprocessed per-scene package most labs train on (CUT3R's preprocess_scannetpp.py).

Layout under `dataset.root` (`dataset.layout: preprocessed`, the only one: the raw release has no
per-frame depth for the DSLR images, which CUT3R renders from the mesh with pyrender):
  <scene>/images/<name>.jpg, <scene>/depth/<name>.png, <scene>/scene_metadata.npz
  (or new_scene_metadata.npz) with `images` (N,) names, `trajectories` (N,4,4), `intrinsics` (N,3,3).
`dataset.splits_from`: a first-level folder per split (`<root>/<split>/<scene>/`) or none (`train`).

Conventions converted here, once: depth PNGs are uint16 millimetres (/1000 -> m, 0 = invalid);
`trajectories` are OpenCV camera-to-world; `intrinsics` are in COLMAP's pixel convention (pixel
centres at +0.5; CUT3R's `opencv_to_colmap_intrinsics` added 0.5 to cx, cy), so 0.5 is taken off
here (configurable `colmap_half_pixel`). DSLR (`DSC*`) and iPhone (`frame_*`) images of a scene
have different cameras and sizes, so each collection is its own sequence (`<scene>_dslr`,
`<scene>_iphone`), frames in name order.
"""
from __future__ import annotations

from pathlib import Path
from typing import Iterator

import numpy as np

from ..shards import Sample
from ..static_windows import StaticOptions, iter_static_samples
from ..windows import TrackScene
from .base import SceneError, SceneRef, sanitise_key
from .conversions import first_image_hw, image_loaders, millimetre_png, read_scene_metadata

COLLECTIONS = {"dslr": "DSC", "iphone": "frame_"}


def collection_of(name: str) -> str:
    return next((c for c, prefix in COLLECTIONS.items() if name.startswith(prefix)), "other")


class ScanNetppSource:
    """`dataset=scannetpp`."""

    name = "scannetpp"

    def __init__(self, root: str | Path, options: StaticOptions, layout: str = "preprocessed",
                 splits: list[str] | None = None, collections=("dslr", "iphone"), colmap_half_pixel: bool = True):
        if layout != "preprocessed":
            raise ValueError("scannetpp supports dataset.layout=preprocessed only (the raw DSLR release has no "
                             "depth; CUT3R renders it from the meshes)")
        self.root, self.options, self.splits = Path(root), options, splits
        self.collections = tuple(collections)
        self.half_pixel = 0.5 if colmap_half_pixel else 0.0

    def list_scenes(self) -> list[SceneRef]:
        if not self.root.is_dir():
            raise FileNotFoundError(f"dataset root {self.root} is not a folder")
        refs = []
        for images in sorted(self.root.glob("*/images")) + sorted(self.root.glob("*/*/images")):
            scene_dir = images.parent
            rel = scene_dir.relative_to(self.root).parts
            split = rel[0] if len(rel) > 1 else "train"
            names = sorted(p.stem for p in images.iterdir() if p.suffix.lower() in (".jpg", ".jpeg", ".png"))
            for coll in self.collections:
                if any(collection_of(n) == coll for n in names):
                    refs.append(SceneRef(sanitise_key(f"{scene_dir.name}_{coll}"), split, str(scene_dir),
                                         extra={"collection": coll}))
        refs.sort(key=lambda r: (r.split, r.scene_id))
        return [r for r in refs if not self.splits or r.split in self.splits]

    def read_scene(self, ref: SceneRef) -> TrackScene:
        scene_dir = Path(ref.location)
        coll = ref.scene_id.rsplit("_", 1)[1]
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
