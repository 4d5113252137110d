"""Windows of depth-and-camera scenes (motion "none") and of dense rigid scenes, on windows.py.

The stage III sets (ARKitScenes, HyperSim, ScanNet++, VKITTI2, Waymo) have cameras and depth but no
tracks. Their readers convert conventions once into a `windows.TrackScene` without `load_tracks`
and hand it to `iter_static_samples`, which adds to windows.py only what it cannot express:

- **stride ranges**: `window.frame_stride: [lo, hi]` draws each window's frame stride from lo..hi,
  deterministically from the scene id (a rerun writes the same frames); a single int is a fixed
  stride, planned by `windows.plan_windows` itself;
- **a multi-view check**: one frame's depth unprojected through the stored cameras must land on
  the depth of another; a scene whose frames disagree fails with the reason (a flipped pose
  direction, a transposed rotation, OpenGL or Waymo camera axes, an intrinsics convention or a
  depth unit shows up here instead of as silent garbage). Pairs are chosen by camera motion, not
  by index: frames 0.1 s apart barely move on 60 fps video, and a convention error is invisible
  without baseline or rotation. Per scene, a few anchor frames are each paired with the first
  later frame whose camera moved `min_baseline` x the anchor's median depth or `min_rotation_deg`;
  per window, frame 0 is judged against frame 1 and against its first such frame (the last frame's
  agreement is recorded);
- **a gravity guard** for readers whose world has a known down (Waymo: z up): a correct OpenCV
  camera's y axis points down, within `max_gravity_angle_deg`. It does not depend on the view, so it
  catches axes a depth comparison cannot: a side camera facing building fronts at nearly constant
  depth sees the same depth whichever way it moves;
- **dense rigid motion** (VKITTI2 cars): a reader's per-window instance map of frame 0 and per-instance
  motions in its source world are conjugated into the sample world (T' = W T W^-1, W =
  `meta.world_from_source`, which includes the scale), the map is resized through the sample's
  `PixelMap`, and the motions are checked against the depth of later frames.

Each window's sample itself (re-anchoring, resizing, scale, meta, and the motions' conjugation:
`geometry.sample_world`) comes from `windows.build_window_sample`, unchanged.
"""
from __future__ import annotations

import dataclasses
import zlib
from dataclasses import dataclass
from typing import Callable, Iterator

import numpy as np

from common import geometry as geo
from common.cli import ConfigError, typed

from .shards import Sample
from .sources.base import SceneError, SceneFiltered
from .windows import TrackScene, WindowPlan, build_window_sample, check_cameras, plan_windows


@dataclass
class RigidCheckOptions:
    """`dataset.rigid_check`: moving objects' frame-0 points carried by their motions must land on
    later depth (readers with dense rigid motion: VKITTI2)."""

    enabled: bool
    tolerance: float  # |reprojected z - stored z| / stored z that counts as agreement
    min_agreement: float  # fraction of overlapping pixels that must agree (occlusions, movers disagree)
    min_overlap: int  # fewer overlapping pixels: not judged


@dataclass
class ConsistencyOptions(RigidCheckOptions):
    """`dataset.consistency`: the multi-view check of depth and cameras (and the gravity guard)."""

    # A pair is far enough apart once its cameras moved this share of the first frame's median
    # depth, or turned this much: enough to expose a wrong pose convention, little enough to overlap.
    min_baseline: float
    min_rotation_deg: float
    scene_anchors: int  # per-scene pairs: anchors spread over the scene, each with its first moved frame
    max_gravity_angle_deg: float  # readers with a known world down: camera y within this of it


@dataclass
class StaticOptions:
    """A depth-and-camera reader's settings; values: conf/dataset/<name>.yaml and conf/preprocess.yaml
    (`resolution`), their one place."""

    window: WindowPlan  # window.frame_stride is stride_range[0] when a range is given
    stride_range: tuple[int, int] | None  # None: window.frame_stride (from `window.frame_stride: [lo, hi]`)
    consistency: ConsistencyOptions
    rigid: RigidCheckOptions | None  # `rigid_check:`; None: the dataset has no dense rigid motion

    @classmethod
    def from_config(cls, cfg: dict, where: str = "dataset") -> "StaticOptions":
        """From a dataset config section with `resolution` merged in; a missing or unknown setting
        is a ConfigError naming it and `where` (the YAML file)."""
        window = WindowPlan.config_values(cfg)  # flat or under window:/filters:
        stride = window.get("frame_stride")
        stride_range = None
        if isinstance(stride, (list, tuple)):
            if len(stride) != 2 or not all(isinstance(s, int) and s >= 1 for s in stride) or stride[0] > stride[1]:
                raise ConfigError(f"window.frame_stride must be an int or [lo, hi] with 1 <= lo <= hi, got {stride}")
            stride_range = (int(stride[0]), int(stride[1]))
            window["frame_stride"] = stride_range[0]
        plan = WindowPlan.from_config({"resolution": cfg.get("resolution"), "window": window}, where)
        rigid = cfg.get("rigid_check")
        return cls(window=plan, stride_range=stride_range,
                   consistency=typed(ConsistencyOptions, cfg.get("consistency"), f"{where} consistency"),
                   rigid=None if rigid is None else typed(RigidCheckOptions, rigid, f"{where} rigid_check"))


# --------------------------------------------------------------------------- planning


def plan_strided_windows(num_frames: int, opts: StaticOptions, key: str) -> list[tuple[np.ndarray, int]]:
    """(frame indices, stride) of each window. A fixed stride is windows.plan_windows' plan."""
    wopts = opts.window
    if opts.stride_range is None or opts.stride_range[0] == opts.stride_range[1]:
        stride = wopts.frame_stride if opts.stride_range is None else opts.stride_range[0]
        return [(f, stride) for f in plan_windows(num_frames, dataclasses.replace(wopts, frame_stride=stride))]
    lo, hi = opts.stride_range
    rng = np.random.default_rng(zlib.crc32(key.encode()))  # stable across runs and processes
    out: list[tuple[np.ndarray, int]] = []
    start = 0
    while True:
        drawn = int(rng.integers(lo, hi + 1))
        chosen = None
        for s in range(drawn, lo - 1, -1):  # the drawn stride, or the largest smaller one that fits
            length = wopts.window_length or (num_frames - start - 1) // s + 1
            if start + (length - 1) * s < num_frames and length >= 1:
                chosen = (s, length)
                break
        if chosen is None:
            break
        s, length = chosen
        out.append((start + np.arange(length) * s, s))
        if wopts.window_length is None:
            break
        start += wopts.window_stride or (length - 1) * s + 1
    if not out:  # shorter than one window: the short window windows.py would give, at the least stride
        out = [(f, lo) for f in plan_windows(num_frames, dataclasses.replace(wopts, frame_stride=lo))]
    return out


# --------------------------------------------------------------------------- checks


def reprojection_agreement(depth: np.ndarray, intrinsics: np.ndarray, cam2world: np.ndarray, i: int, j: int,
                           tolerance: float, mask: np.ndarray | None = None,
                           motion: np.ndarray | None = None,
                           target_mask: np.ndarray | None = None, pixel_stride: int = 1) -> tuple[float, int]:
    """Fraction of frame-i depth points (optionally only `mask`, only every `pixel_stride`-th row
    and column, optionally moved by the 4x4 `motion` in the world) whose projection into frame j
    agrees with frame j's depth; and how many landed on a valid pixel of frame j (optionally only
    pixels in `target_mask`)."""
    h, w = depth.shape[1:]
    valid = depth[i] > 0 if mask is None else (depth[i] > 0) & mask
    if pixel_stride > 1:
        valid = valid.copy()
        valid[np.arange(h) % pixel_stride != 0] = False
        valid[:, np.arange(w) % pixel_stride != 0] = False
    if not valid.any():
        return 0.0, 0
    row, col = np.nonzero(valid)
    rays = np.stack([col, row, np.ones_like(col)], -1).astype(np.float64) @ np.linalg.inv(intrinsics[i]).T
    pts = geo.apply_se3(cam2world[i], rays * depth[i][valid][:, None])
    if motion is not None:
        pts = geo.apply_se3(motion, pts)
    uv, z = geo.world_to_pixels(pts, cam2world[j], intrinsics[j])
    col, row = np.floor(uv[:, 0] + 0.5).astype(np.int64), np.floor(uv[:, 1] + 0.5).astype(np.int64)
    inside = (z > 0) & (col >= 0) & (col < w) & (row >= 0) & (row < h)
    stored = depth[j][row[inside], col[inside]]
    ok = stored > 0
    if target_mask is not None:
        ok &= target_mask[row[inside], col[inside]]
    if not ok.any():
        return 0.0, 0
    rel = np.abs(z[inside][ok] - stored[ok]) / stored[ok]
    return float((rel <= tolerance).mean()), int(ok.sum())


def camera_motion(c2w: np.ndarray, i: int, j: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(baseline, rotation deg) of cameras j relative to camera i."""
    base = np.linalg.norm(c2w[j, :3, 3] - c2w[i, :3, 3], axis=-1)
    rel = np.einsum("ji,njk->nik", c2w[i, :3, :3], c2w[j, :3, :3])
    cos = (np.trace(rel, axis1=1, axis2=2) - 1.0) / 2.0
    return base, np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))


def moved_partner(c2w: np.ndarray, i: int, depth_i: np.ndarray, opts: ConsistencyOptions,
                  last: int | None = None) -> tuple[int | None, dict]:
    """The first frame after i (up to `last`) whose camera moved far enough (see ConsistencyOptions);
    when none did, the one that moved most (its entry says `moved: False`)."""
    last = c2w.shape[0] - 1 if last is None else last
    valid = depth_i[depth_i > 0]
    if last <= i or valid.size == 0:
        return None, {}
    later = np.arange(i + 1, last + 1)
    base, rot = camera_motion(c2w, i, later)
    scale = float(np.median(valid))
    score = np.maximum(base / (opts.min_baseline * scale), rot / opts.min_rotation_deg)
    far = np.flatnonzero(score >= 1.0)
    k = int(far[0]) if far.size else int(np.argmax(score))
    return int(later[k]), {"baseline": float(base[k] / scale), "rotation_deg": float(rot[k]), "moved": bool(far.size)}


def _judge(depth, k, c2w, i, j, opts, what: str, names, pixel_stride: int = 1) -> dict:
    """Frame i's depth against frame j's (arrays of whole windows or just these two frames, with
    `names` their labels); SceneError when they disagree."""
    fraction, overlap = reprojection_agreement(depth, k, c2w, i, j, opts.tolerance, pixel_stride=pixel_stride)
    judged = overlap >= opts.min_overlap
    if judged and fraction < opts.min_agreement:
        raise SceneError(
            f"{what} {names[0]} vs {names[1]}: only {fraction:.0%} of {overlap} depth points reprojected "
            f"through the stored cameras agree with the depth within {opts.tolerance:.0%} "
            f"(< {opts.min_agreement:.0%}): pose direction, camera axes, intrinsics or depth units?")
    return {"agreement": fraction, "overlap": overlap, "judged": judged}


def check_multiview(sample: Sample, opts: ConsistencyOptions) -> dict:
    """Frame 0 against frame 1 and its first moved frame (SceneError when they disagree), and the last (recorded)."""
    s = sample.depth.shape[0]
    if s < 2:
        return {"tolerance": opts.tolerance, "pairs": {}}
    depth = sample.depth.astype(np.float64)
    k, c2w = sample.intrinsics.astype(np.float64), sample.cam2world.astype(np.float64)
    partner, motion = moved_partner(c2w, 0, depth[0], opts)
    src = sample.meta["frame_indices"]
    pairs = {}
    for j in sorted({1, s - 1, partner or 1}):
        # Over a long window movers and occlusion lower a correct scene's agreement: the last frame is
        # only recorded, unless it is the first that moved enough.
        if j in (1, partner):
            entry = _judge(depth, k, c2w, 0, j, opts, "window frames 0 vs " + str(j) + ", source frames",
                           (src[0], src[j]))
        else:
            fraction, overlap = reprojection_agreement(depth, k, c2w, 0, j, opts.tolerance)
            entry = {"agreement": fraction, "overlap": overlap, "judged": False}
        pairs[str(j)] = {**entry, **(motion if j == partner else {})}
    return {"tolerance": opts.tolerance, "pairs": pairs}


SCENE_PAIR_POINTS = 100_000  # source pixels judged per scene pair (a 1920x1280 frame: every 5th row and column)


def check_scene_pairs(scene: TrackScene, opts: ConsistencyOptions) -> list[dict]:
    """The per-scene multi-view check at source resolution: `scene_anchors` anchors spread over the
    scene, each against its first later frame that moved enough (SceneError when they disagree)."""
    t = scene.num_frames
    anchors = sorted({int(a) for a in np.linspace(0, t - 1, opts.scene_anchors + 1)[:-1]})
    c2w, k = scene.cam2world.astype(np.float64), scene.intrinsics.astype(np.float64)
    names = scene.frame_ids or list(range(t))
    out = []
    for a in anchors:
        (depth_a,) = scene.load_depth(np.array([a]))
        j, motion = moved_partner(c2w, a, depth_a, opts)
        if j is None:
            continue
        pair = np.array([a, j])
        depth = np.stack([depth_a, scene.load_depth(np.array([j]))[0]]).astype(np.float64)
        stride = max(1, int(np.ceil(np.sqrt(depth_a.size / SCENE_PAIR_POINTS))))  # full-size frames: a grid
        out.append({"frames": [names[a], names[j]], **motion, "pixel_stride": stride,
                    **_judge(depth, k[pair], c2w[pair], 0, 1, opts, "scene frames", (names[a], names[j]), stride)})
    return out


def check_gravity(cam2world: np.ndarray, world_down: np.ndarray, max_angle_deg: float) -> dict:
    """The cameras' y axes against the world's down: SceneError when the median angle is above the limit."""
    down = np.asarray(world_down, np.float64) / np.linalg.norm(world_down)
    angle = np.degrees(np.arccos(np.clip(cam2world[:, :3, 1] @ down, -1.0, 1.0)))
    median = float(np.median(angle))
    if median > max_angle_deg:
        raise SceneError(f"camera y axes are {median:.1f} deg from the world's down (median over {len(angle)} "
                         f"frames; an OpenCV camera's y points down, limit {max_angle_deg:g} deg): camera axes "
                         "(OpenGL, Waymo x-forward) or pose direction?")
    return {"median_deg": median, "max_deg": float(angle.max()), "limit_deg": max_angle_deg}


@dataclass
class RigidMotion:
    """A window's dense rigid motion in the reader's source world (before re-anchoring)."""

    instance_map: np.ndarray  # (H,W) frame-0 ids at source resolution, 0 = static background
    motions: np.ndarray  # (S,K+1,4,4) frame-0 points -> frame t, source world; [:,0] = I
    instances: list[dict]  # per id 1..K: whatever the reader knows (track id, held frames, ...)


def _checked_motion(rigid: Callable[[np.ndarray], RigidMotion | None], frames: np.ndarray
                    ) -> tuple[RigidMotion | None, SceneError | None]:
    """The window's rigid motion, checked against the window; a SceneError is returned, not raised,
    so that the window's own checks (multi-view) still report first, as they always did."""
    try:
        motion = rigid(frames)
        if motion is not None:
            s, k1 = len(frames), motion.motions.shape[1]
            if motion.motions.shape != (s, k1, 4, 4) or motion.instance_map.max(initial=0) >= k1:
                raise SceneError(f"rigid motion has shape {motion.motions.shape} for {s} frames and ids up to "
                                 f"{motion.instance_map.max(initial=0)}")
        return motion, None
    except SceneError as exc:
        return None, exc


def attach_rigid_motion(sample: Sample, motion: RigidMotion, opts: RigidCheckOptions) -> None:
    """Turn a window sample built with the motions (`build_window_sample(motions=...)`, which moved
    them into the sample world) into a dense_rigid one (in place): the instance map, the meta and
    the check."""
    pm = sample.meta["pixel_map"]
    pixel_map = geo.PixelMap(pm["sx"], pm["sy"], pm["ox"], pm["oy"])
    ids = geo.resize_nearest(motion.instance_map, pixel_map, sample.rgb.shape[1:3])
    sample.instance_map = ids.astype(np.int64)
    sample.meta["motion"] = "dense_rigid"
    sample.meta["instances"] = [dict(info, id=i + 1, moving=moving) for i, (info, moving)
                                in enumerate(zip(motion.instances, geo.moving_instances(sample.instance_se3)))]
    sample.meta["rigid_check"] = check_rigid(sample, opts)


def check_rigid(sample: Sample, opts: RigidCheckOptions) -> dict:
    """Moving instances' frame-0 points, carried by their motion to the last frame, must land on its depth."""
    if not opts.enabled:
        return {"enabled": False}
    s = sample.depth.shape[0]
    depth = sample.depth.astype(np.float64)
    k, c2w = sample.intrinsics.astype(np.float64), sample.cam2world.astype(np.float64)
    agree = total = 0.0
    per_frame = {}
    for t in sorted({1, s - 1} - {0}):
        for i, info in enumerate(sample.meta["instances"]):
            if not info["moving"] or info.get("held_frames"):
                continue  # a held (unknown) pose is not a claim to check
            frac, n = reprojection_agreement(depth, k, c2w, 0, t, opts.tolerance, sample.instance_map == i + 1,
                                             sample.instance_se3[t, i + 1].astype(np.float64))
            agree += frac * n
            total += n
        per_frame[str(t)] = int(total)
    if total >= opts.min_overlap and agree / total < opts.min_agreement:
        raise SceneError(f"moving objects' frame-0 depth points carried by their poses agree with later depth for "
                         f"only {agree / total:.0%} of {int(total)} points (< {opts.min_agreement:.0%}): object pose "
                         "convention (rotation order or sign) or instance ids?")
    return {"agreement": agree / total if total else None, "overlap": int(total), "tolerance": opts.tolerance}


# --------------------------------------------------------------------------- the scene loop


def iter_static_samples(scene: TrackScene, opts: StaticOptions,
                        rigid: Callable[[np.ndarray], RigidMotion | None] | None = None,
                        world_down: np.ndarray | None = None) -> Iterator[Sample]:
    """The samples of one depth-and-camera scene (motion "none", or "dense_rigid" where `rigid`
    gives the window's motion); raises SceneFiltered when the scene has no window. `world_down`:
    the source world's gravity direction, where the dataset defines one (the gravity guard)."""
    if scene.load_tracks is not None:
        raise ValueError("iter_static_samples is for scenes without tracks; use windows.iter_window_samples")
    if rigid is not None and opts.rigid is None:
        raise ConfigError(f"{scene.dataset} gives dense rigid motion but its config has no rigid_check: section "
                          f"(set it in conf/dataset/{scene.dataset}.yaml)")
    check_cameras(scene)
    plan = plan_strided_windows(scene.num_frames, opts, f"{scene.dataset}/{scene.split}/{scene.scene_id}")
    if not plan:
        raise SceneFiltered(f"{scene.num_frames} frames give no window of at least "
                            f"{opts.window.min_window_frames} frames at frame stride "
                            f"{opts.stride_range[0] if opts.stride_range else opts.window.frame_stride}")
    summary = {"total": len(plan), "written": len(plan), "filtered": 0, "filtered_windows": [],
               "stride_range": list(opts.stride_range) if opts.stride_range else None}
    scene_check = {}
    if opts.consistency.enabled:
        if world_down is not None:
            scene_check["gravity"] = check_gravity(scene.cam2world, world_down, opts.consistency.max_gravity_angle_deg)
        scene_check["pairs"] = check_scene_pairs(scene, opts.consistency)
    for i, (frames, stride) in enumerate(plan):
        motion, motion_error = _checked_motion(rigid, frames) if rigid is not None else (None, None)
        sample = build_window_sample(scene, frames, dataclasses.replace(opts.window, frame_stride=stride),
                                     None, None, i, motions=None if motion is None else motion.motions.astype(np.float64))
        if opts.consistency.enabled:
            sample.meta["multiview_check"] = {**check_multiview(sample, opts.consistency), "scene": scene_check}
        if motion_error is not None:
            raise motion_error
        if motion is not None:
            attach_rigid_motion(sample, motion, opts.rigid)
        sample.meta["scene_windows"] = summary
        yield sample
