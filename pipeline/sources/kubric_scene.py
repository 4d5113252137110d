"""The raw Kubric scene as both Kubric releases hold it (raw worker output and TFDS).

Both readers (`kubric.py` for the per-scene folders, `movi_f.py` for the TFDS TFRecords) fill
this one structure in Kubric's own conventions; `convert_kubric_scene` (in `kubric.py`) turns it
into shard samples in the design's conventions. Nothing here is converted yet.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass
class KubricInstance:
    """One entry of Kubric's `instances` list, per-frame arrays with S rows."""

    positions: np.ndarray  # (S,3) float, object origin in the Kubric world (Z up)
    quaternions: np.ndarray  # (S,4) float, (w, x, y, z), object-to-world rotation
    bboxes_3d: np.ndarray  # (S,8,3) float, world corners in itertools.product(bx, by, bz) order
    is_dynamic: bool = False
    asset_id: str = ""
    extra: dict = field(default_factory=dict)  # anything else the release carries (mass, visibility...)


@dataclass
class KubricScene:
    """A Kubric scene in Kubric's conventions: Blender camera axes, ray depth, wxyz quaternions."""

    scene_id: str
    split: str
    rgb: np.ndarray  # (S,H,W,3) uint8
    ray_depth: np.ndarray  # (S,H,W) float32, Euclidean distance to the camera centre, scene units
    segmentation: np.ndarray  # (S,H,W) integer, 0 = background, k+1 = instances[k]
    object_coordinates: np.ndarray  # (S,H,W,3) float32 in [0,1]: position inside the object's bbox
    focal_length: float  # mm
    sensor_width: float  # mm
    camera_positions: np.ndarray  # (S,3), camera centre in the Kubric world
    camera_quaternions: np.ndarray  # (S,4), (w, x, y, z), camera-to-world, Blender axes (looks along -Z, +Y up)
    instances: list[KubricInstance]
    extra: dict = field(default_factory=dict)  # metadata the reader wants carried into meta.json

    @property
    def num_frames(self) -> int:
        return int(self.rgb.shape[0])
