"""Kubric (MOVi) scenes as Kubric's worker writes them, and their conversion into samples.

Reading (`read_scene_folder`) keeps Kubric's conventions; `convert_kubric_scene` converts them,
once, into the design's: OpenCV camera (`c2w @ diag(1,-1,-1,1)`), (w, x, y, z) quaternions,
planar z from ray distance, principal point at (W/2 - 0.5, H/2 - 0.5). The TFDS reader
(`movi_f.py`) builds the same `KubricScene` and shares the conversion.

Alignment (paper §4.2): world points of the object pixels at frame 0 come from
`object_coordinates` mapped through each instance's `bboxes_3d` (Kubric's point-tracking recipe),
independent of depth and camera; a Procrustes fit takes them onto the frame-0 depth points. The
fit sets the world of the instance motions; cameras are taken relative to the first one. The fit's
residual and its disagreement with the metadata camera are checked, which catches convention
errors (quaternion order, axes, depth kind) as a failed scene instead of silent garbage.
"""
from __future__ import annotations

import json
import re
from dataclasses import dataclass
from itertools import product
from pathlib import Path
from typing import Iterator

import numpy as np

from common import geometry as geo
from common.cli import typed
from common.image_files import ImageReadError, read_image, read_palette_png, read_tiff

from ..shards import Sample
from .base import SceneError, SceneRef, require_folder, sanitise_key
from .kubric_scene import KubricInstance, KubricScene

FRAME_FILES = {  # Kubric's per-frame files the conversion needs
    "rgba": "rgba_{:05d}.png",
    "depth": "depth_{:05d}.tiff",
    "segmentation": "segmentation_{:05d}.png",
    "object_coordinates": "object_coordinates_{:05d}.png",
}
SPLIT_NAMES = ("train", "validation", "val", "test")
UNIT_BOX = np.array(list(product((-0.5, 0.5), repeat=3)))  # corner order of bboxes_3d


@dataclass
class KubricOptions:
    """The sample size and the alignment checks (values: conf/preprocess.yaml `resolution:` and
    conf/dataset/kubric.yaml / movi_f.yaml `alignment:`, their one place)."""

    long_side: int
    multiple: int
    max_rms_residual: float  # relative to the mean depth of the fitted points
    max_rotation_deg: float  # fitted vs metadata camera
    max_translation: float  # relative to the mean depth of the fitted points
    max_bbox_error: float  # instance poses vs bboxes_3d, relative to the box size
    min_alignment_points: int

    @classmethod
    def from_config(cls, cfg, where: str = "dataset") -> "KubricOptions":
        """From a dataset section with `resolution` merged in; its fields are `alignment.<name>`."""
        from ..windows import resolution

        res, align = resolution(cfg), dict(cfg.get("alignment") or {})
        return typed(cls, {**align, "long_side": res["long_side"], "multiple": res["multiple"]}, f"{where} alignment")


# --------------------------------------------------------------------------- listing and reading


def find_scene_folders(root: str | Path) -> list[tuple[str, str, Path]]:
    """(split, scene_id, folder) of every scene folder under root, sorted.

    A scene folder holds `metadata.json` or Kubric frame files; a first-level folder named like a
    split (train, validation, ...) gives its split, anything else is `train`.
    """
    root = Path(root)
    require_folder(root)
    found = set()
    for marker in ("metadata.json", "rgba_00000.png"):
        found.update(p.parent for p in root.rglob(marker))
    out = []
    for folder in sorted(found):
        rel = folder.relative_to(root).parts
        split = rel[0] if len(rel) > 1 and rel[0] in SPLIT_NAMES else "train"
        split = "validation" if split == "val" else split
        scene_id = "_".join(rel[1:] if split == rel[0] else rel) or root.name
        out.append((split, scene_id, folder))
    return out


def _load_metadata(folder: Path) -> dict:
    path = folder / "metadata.json"
    if not path.exists():
        raise SceneError("metadata.json is missing")
    try:
        meta = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise SceneError(f"metadata.json is malformed: {exc}") from exc
    try:
        cam = meta["camera"]
        for key in ("focal_length", "sensor_width", "positions", "quaternions"):
            cam[key]
        meta["instances"]
    except (KeyError, TypeError) as exc:
        raise SceneError(f"metadata.json lacks {exc}") from exc
    return meta


def _frame_count(folder: Path, pattern: str) -> int:
    regex = re.compile("^" + pattern.replace("{:05d}", r"(\d{5})") + "$")
    indices = sorted(int(m.group(1)) for p in folder.iterdir() if (m := regex.match(p.name)))
    missing = sorted(set(range(max(indices, default=-1) + 1)) - set(indices))
    if missing:
        raise SceneError(f"{pattern.format(0).replace('00000', '*')}: frame(s) {missing} missing")
    return len(indices)


def read_scene_folder(folder: str | Path, scene_id: str, split: str) -> KubricScene:
    """Load one raw Kubric scene folder, checking that its files agree with each other."""
    folder = Path(folder)
    meta = _load_metadata(folder)
    cam = meta["camera"]
    num_frames = len(cam["positions"])
    counts = {name: _frame_count(folder, pattern) for name, pattern in FRAME_FILES.items()}
    if any(c != num_frames for c in counts.values()):
        listing = ", ".join(f"{c} {name}" for name, c in counts.items())
        raise SceneError(f"frame count mismatch: metadata has {num_frames} camera poses, files have {listing}")
    try:
        rgba = [read_image(folder / FRAME_FILES["rgba"].format(t), np.uint8, 4) for t in range(num_frames)]
        depth = [read_tiff(folder / FRAME_FILES["depth"].format(t)) for t in range(num_frames)]
        seg = [read_palette_png(folder / FRAME_FILES["segmentation"].format(t)) for t in range(num_frames)]
        coords = [read_image(folder / FRAME_FILES["object_coordinates"].format(t), np.uint16, 3)
                  for t in range(num_frames)]
    except ImageReadError as exc:
        raise SceneError(str(exc)) from exc
    h, w = rgba[0].shape[:2]
    for t in range(num_frames):
        depth[t] = np.asarray(depth[t], dtype=np.float32).reshape(depth[t].shape[:2])
        for name, arr in (("rgba", rgba[t]), ("depth", depth[t]), ("segmentation", seg[t]),
                          ("object_coordinates", coords[t])):
            if arr.shape[:2] != (h, w):
                raise SceneError(f"{FRAME_FILES[name].format(t)} is {arr.shape[1]}x{arr.shape[0]}, frame 0 is {w}x{h}")
        bad = ~np.isfinite(depth[t])
        if bad.any():
            raise SceneError(f"{FRAME_FILES['depth'].format(t)} has {int(bad.sum())} non-finite values")
    instances = []
    try:
        for k, inst in enumerate(meta["instances"]):
            instances.append(KubricInstance(
                positions=np.asarray(inst["positions"], np.float64).reshape(num_frames, 3),
                quaternions=np.asarray(inst["quaternions"], np.float64).reshape(num_frames, 4),
                bboxes_3d=np.asarray(inst["bboxes_3d"], np.float64).reshape(num_frames, 8, 3),
                is_dynamic=bool(inst.get("is_dynamic", False)),
                asset_id=str(inst.get("asset_id", "")),
            ))
        cam_pos = np.asarray(cam["positions"], np.float64).reshape(num_frames, 3)
        cam_quat = np.asarray(cam["quaternions"], np.float64).reshape(num_frames, 4)
    except (KeyError, ValueError, TypeError) as exc:
        raise SceneError(f"metadata.json instance/camera arrays malformed: {exc}") from exc
    return KubricScene(
        scene_id=scene_id, split=split, rgb=np.stack(rgba)[..., :3], ray_depth=np.stack(depth),
        segmentation=np.stack(seg).astype(np.int64), object_coordinates=np.stack(coords).astype(np.float32) / 65535.0,
        focal_length=float(cam["focal_length"]), sensor_width=float(cam["sensor_width"]),
        camera_positions=cam_pos, camera_quaternions=cam_quat, instances=instances,
        extra={"source_resolution": [w, h], "background": meta.get("metadata", {}).get("background")},
    )


# --------------------------------------------------------------------------- conversion


def _instance_poses(inst: KubricInstance) -> np.ndarray:
    return geo.se3(geo.quat_wxyz_to_matrix(inst.quaternions), inst.positions)


def _check_instance_motion(k: int, inst: KubricInstance, motion: np.ndarray, max_error: float) -> None:
    """The poses must carry the frame-0 bbox corners onto each frame's corners."""
    size = np.linalg.norm(inst.bboxes_3d[0, 7] - inst.bboxes_3d[0, 0])
    moved = geo.apply_se3(motion[:, None], inst.bboxes_3d[0][None])
    error = np.abs(moved - inst.bboxes_3d).max() / max(size, 1e-9)
    if error > max_error:
        raise SceneError(f"instance {k}: positions/quaternions disagree with bboxes_3d by {error:.3g} of the box "
                         "size (quaternion order or pose direction?)")


def _object_world_points(scene: KubricScene, t: int) -> tuple[np.ndarray, np.ndarray]:
    """World points of the object pixels of frame t from object coordinates and bboxes (mask, points)."""
    seg = scene.segmentation[t]
    mask = seg > 0
    ids = seg[mask] - 1
    if ids.size and ids.max() >= len(scene.instances):
        raise SceneError(f"segmentation id {ids.max() + 1} but only {len(scene.instances)} instances")
    local = scene.object_coordinates[t][mask].astype(np.float64) - 0.5
    points = np.empty((ids.size, 3))
    homog_box = np.concatenate([UNIT_BOX, np.ones((8, 1))], 1)
    for k in np.unique(ids):
        # Affine map unit box -> world corners, least squares over the 8 corners (Kubric's recipe).
        affine, *_ = np.linalg.lstsq(homog_box, scene.instances[k].bboxes_3d[t], rcond=None)
        sel = ids == k
        points[sel] = np.concatenate([local[sel], np.ones((sel.sum(), 1))], 1) @ affine
    return mask, points


def _first_camera(scene: KubricScene, depth0: np.ndarray, k_src: np.ndarray, c2w0: np.ndarray,
                  opts: KubricOptions) -> tuple[np.ndarray, dict]:
    """world -> first camera: the Procrustes fit, checked against the metadata camera (which it
    replaces only when too few object pixels are seen at frame 0), and the fit's diagnostics."""
    # Procrustes: independent world points of object pixels -> the same pixels from frame-0 depth.
    mask, world_pts = _object_world_points(scene, 0)
    cam_pts = geo.unproject(depth0, k_src)[mask]
    if len(world_pts) >= opts.min_alignment_points:
        fit = geo.fit_first_frame_alignment(world_pts, cam_pts)
        ref = float(np.linalg.norm(cam_pts, axis=1).mean())
        rot_deg, trans = geo.pose_disagreement(fit.world_to_camera, c2w0)
        alignment_info = fit.report(ref) | {"camera_rotation_disagreement_deg": rot_deg,
                                            "camera_translation_disagreement": trans / ref}
        if alignment_info["rms_residual"] > opts.max_rms_residual:
            raise SceneError(f"Procrustes residual {alignment_info['rms_residual']:.3g} of the depth exceeds "
                             f"{opts.max_rms_residual} (depth kind or object coordinates inconsistent)")
        if rot_deg > opts.max_rotation_deg or trans / ref > opts.max_translation:
            raise SceneError(f"fitted first camera disagrees with the metadata camera by {rot_deg:.3g} deg and "
                             f"{trans / ref:.3g} of the depth (camera axes or quaternion order?)")
        world_to_cam0 = fit.world_to_camera
    else:
        world_to_cam0 = geo.invert_se3(c2w0)
        alignment_info = {"method": "metadata_camera", "num_points": int(len(world_pts)),
                          "reason": f"fewer than {opts.min_alignment_points} object pixels at frame 0"}
    return world_to_cam0, alignment_info


def convert_kubric_scene(scene: KubricScene, opts: KubricOptions, dataset: str = "kubric") -> Sample:
    s = scene.num_frames
    src_h, src_w = scene.rgb.shape[1:3]
    if (scene.ray_depth <= 0).any():
        raise SceneError(f"{int((scene.ray_depth <= 0).sum())} depth values <= 0 (Kubric depth is always positive)")
    k_src = geo.intrinsics_from_focal(scene.focal_length, scene.sensor_width, src_w, src_h)
    depth_src = np.stack([geo.ray_distance_to_planar(d, k_src) for d in scene.ray_depth])
    c2w_src = geo.se3(geo.quat_wxyz_to_matrix(scene.camera_quaternions), scene.camera_positions) @ geo.GL_TO_CV

    world_to_cam0, alignment_info = _first_camera(scene, depth_src[0], k_src, c2w_src[0], opts)

    # Instance motion frame 0 -> t, in the source world, checked against the boxes.
    motions = [np.tile(np.eye(4), (s, 1, 1))]
    for k, inst in enumerate(scene.instances):
        poses = _instance_poses(inst)
        motions.append(poses @ geo.invert_se3(poses[0])[None])
        _check_instance_motion(k, inst, motions[-1], opts.max_bbox_error)

    # Resize to the sample resolution: RGB area/cubic, depth and ids nearest.
    dst_hw = geo.target_size(src_h, src_w, opts.long_side, opts.multiple)
    pixel_map = geo.resize_map((src_h, src_w), dst_hw)
    k_dst = pixel_map.apply_to_intrinsics(k_src)
    rgb = np.stack([geo.resize_rgb(f, dst_hw) for f in scene.rgb])
    depth = geo.resize_nearest(depth_src, pixel_map, dst_hw, row_axis=1)
    instance_map = geo.resize_nearest(scene.segmentation[0], pixel_map, dst_hw)
    intrinsics = np.repeat(k_dst[None], s, axis=0)

    # The sample world: cameras relative to the first metadata camera, motions conjugated into the
    # fitted first-camera world, the mean distance of the depth points to the origin 1.
    world = geo.sample_world(world_to_cam0, c2w_src, lambda c2w: geo.normalise_depth_scene(depth, intrinsics, c2w),
                             np.stack(motions, axis=1), camera_anchor=geo.invert_se3(c2w_src[0]))
    scale = world.scale
    depth = depth / scale
    moving = geo.moving_instances(world.instance_se3)
    meta = {
        "dataset": dataset, "scene_id": scene.scene_id, "split": scene.split,
        "frame_indices": list(range(s)), "source_hw": [src_h, src_w],
        "scale_factor": scale, "world_from_source": world.world_from_source.tolist(),
        "motion": "dense_rigid", "pixel_map": pixel_map.as_dict(), "alignment": alignment_info,
        "instances": [{"id": k + 1, "asset_id": inst.asset_id, "is_dynamic": inst.is_dynamic, "moving": mv}
                      for k, (inst, mv) in enumerate(zip(scene.instances, moving))],
        "source": {k: v for k, v in scene.extra.items() if v is not None},
    }
    key = sanitise_key(f"{dataset}_{scene.split}_{scene.scene_id}_000")
    return Sample(key=key, meta=meta, rgb=rgb, depth=depth.astype(np.float32), intrinsics=intrinsics,
                  cam2world=world.cam2world, instance_map=instance_map, instance_se3=world.instance_se3)


# --------------------------------------------------------------------------- the source


class KubricSource:
    """`dataset=kubric`: a folder of raw Kubric scene folders (or the built-in sample)."""

    name = "kubric"

    def __init__(self, root: str | Path, options: KubricOptions, *, splits: list[str] | None):
        self.root = Path(root)
        self.options = options
        self.splits = splits

    def list_scenes(self) -> list[SceneRef]:
        refs = [SceneRef(scene_id, split, str(folder)) for split, scene_id, folder in find_scene_folders(self.root)]
        return [r for r in refs if not self.splits or r.split in self.splits]

    def convert(self, ref: SceneRef) -> Iterator[Sample]:
        scene = read_scene_folder(ref.location, ref.scene_id, ref.split)
        yield convert_kubric_scene(scene, self.options, dataset=self.name)
