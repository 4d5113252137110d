"""Windowed sparse-track samples: shared by every reader with cameras, depth and world tracks.

A reader converts its dataset's conventions once into a `TrackScene` (OpenCV cameras as
cam2world in the dataset's own world, pixel-centre intrinsics, planar z, world tracks) and hands it
to `iter_window_samples`, which does everything else the same way for every dataset:

1. cut the scene into windows of `window_length` frames taken every `frame_stride` source frames,
   one window starting every `window_stride` source frames (overlap when the stride is shorter
   than the window's span);
2. select the tracks of each window: observed, visible, in front of and inside camera 0 at the
   window's first frame (a sample stores each track's frame-0 pixel), and observed in at least
   `min_track_length` frames of the window;
3. filter: more than `min_valid_points` valid points (the paper's density filter), counted per
   scene (`density_level = scene`: tracks observed, visible, in front of and inside the camera in
   at least `min_track_length` frames of the whole scene; the paper's "valid points per scene") or
   per window (`density_level = window`: the window's selected tracks at its first frame); at
   least `min_motion` of a window's tracks moving by more than `motion_threshold` (relative to the
   mean track distance). A scene that fails the scene-level test or whose windows are all
   filtered raises `SceneFiltered` with the counts (`.counts`), else every written sample carries
   the scene's window summary in `meta["scene_windows"]` and both levels' counts in
   `meta["filter_counts"]` (the job's report.json lists them per scene and in its totals);
4. re-anchor the world to the window's first camera (cam2world[0] = I exactly), or to a Procrustes
   fit of world tracks onto frame-0 depth (`alignment.mode = fit`, for datasets whose poses are not
   trusted); with dense depth, `mode = check` fits anyway and fails the scene when the fit and the
   stored first camera disagree (a convention error shows up here, not as silent garbage);
5. resize to `long_side` (multiples of `multiple`): RGB area/cubic, dense depth nearest, intrinsics
   and track pixels through the same `PixelMap`;
6. normalise the scale so the mean distance of the window's valid 3D points to the origin is 1:
   the dense depth points when the dataset has depth; otherwise the valid track observations,
   which are also the points of the sparse depth maps written for such datasets
   (`meta["depth_kind"] = "sparse"`).
"""
from __future__ import annotations

from dataclasses import dataclass, field, fields
from typing import Callable, Iterator

import numpy as np

from common import geometry as geo
from common.cli import ConfigError, typed

from .shards import Sample
from .sources.base import SceneError, SceneFiltered, sanitise_key


# --------------------------------------------------------------------------- options


@dataclass
class AlignmentOptions:
    """`dataset.alignment` (values: conf/dataset/<name>.yaml, their one place)."""

    mode: str  # check | fit | pose (see the module docstring)
    max_rms_residual: float  # fit residual, relative to the mean depth of the fitted points
    max_rotation_deg: float  # fitted vs stored first camera
    max_translation: float  # same, relative to the mean depth of the fitted points
    min_points: int  # fewer depth-backed frame-0 tracks: no fit, the stored camera is used

    def __post_init__(self):
        if self.mode not in ("check", "fit", "pose"):
            raise ConfigError(f"alignment.mode must be check, fit or pose, got {self.mode!r}")


def resolution(section: dict) -> dict:
    """The `resolution` a reader's factory merged into its dataset section (conf/preprocess.yaml's)."""
    res = section.get("resolution")
    if not isinstance(res, dict) or not {"long_side", "multiple"} <= set(res):
        raise ConfigError(f"the dataset section needs resolution.long_side and resolution.multiple "
                          f"(conf/preprocess.yaml), got resolution={res!r}")
    return res


@dataclass
class WindowPlan:
    """How a scene is cut into windows and how large a sample is: every reader's settings (a reader
    without tracks, static_windows.py, has only these). Values: conf/dataset/<name>.yaml and
    conf/preprocess.yaml (`resolution`), their one place; no defaults here."""

    long_side: int  # conf/preprocess.yaml `resolution:`
    multiple: int
    window_length: int | None  # frames per window; None = the whole scene in one window
    window_stride: int | None  # source frames between window starts; None = no overlap
    frame_stride: int  # source frames between consecutive frames of a window
    min_window_frames: int  # a scene shorter than one window gives one short window of at least this

    @classmethod
    def settings(cls) -> set[str]:
        """The window/filter setting names (flat `dataset.<name>`, or under `window:`/`filters:`)."""
        return {f.name for f in fields(cls)} - {"alignment", "long_side", "multiple"}

    @classmethod
    def config_values(cls, cfg: dict) -> dict:
        """The window/filter settings a dataset config gives, from either spelling: flat
        (`dataset.min_valid_points`, the documented name) or in the `window:` / `filters:`
        sections. A key in a section that is not a setting is an error naming the valid ones;
        one setting given twice with different values is an error. Other flat keys belong to the
        reader and are not looked at."""
        names = cls.settings()
        values: dict = {}
        where: dict = {}
        spellings = [(f"{sec}.", cfg.get(sec) or {}) for sec in ("window", "filters")]
        spellings.append(("", {k: v for k, v in cfg.items() if k in names}))
        for prefix, section in spellings:
            if not isinstance(section, dict):
                raise ConfigError(f"dataset.{prefix[:-1]} must be a mapping of settings, got {section!r}")
            unknown = set(section) - names
            if unknown:
                raise ConfigError(f"unknown window/filter settings {sorted(prefix + k for k in unknown)}; "
                                  f"known: {sorted(names)} (flat, or under window:/filters:)")
            for key, value in section.items():
                if key in values and values[key] != value:
                    raise ConfigError(f"dataset.{where[key]}{key}={values[key]!r} and dataset.{prefix}{key}={value!r} "
                                      "disagree; give the setting once")
                values[key], where[key] = value, prefix
        return values

    @classmethod
    def from_config(cls, cfg: dict, where: str = "dataset"):
        """From a dataset config section with `resolution` merged in (as the readers' factories do);
        a missing or unknown setting is a ConfigError naming it and `where` (the YAML file)."""
        res = resolution(cfg)
        values = {"long_side": res["long_side"], "multiple": res["multiple"], **cls.config_values(cfg)}
        if "alignment" in {f.name for f in fields(cls)}:
            values["alignment"] = typed(AlignmentOptions, cfg.get("alignment"), f"{where} alignment")
        return typed(cls, values, where)

    def __post_init__(self):
        if self.frame_stride < 1 or (self.window_length is not None and self.window_length < 1):
            raise ConfigError("frame_stride and window_length must be positive")
        if self.window_stride is not None and self.window_stride < 1:
            raise ConfigError("window_stride must be positive")


@dataclass
class WindowOptions(WindowPlan):
    """A tracked reader's windows: the plan, the track filters and the first-frame alignment."""

    min_valid_points: int  # keep windows with MORE than this many selected tracks
    min_track_length: int  # frames of the window a track must be observed in
    min_motion: float  # least fraction of selected tracks that move (0 = off)
    motion_threshold: float  # a track moves if its max displacement / mean track distance exceeds this
    max_tracks: int | None  # cap on stored tracks per window (evenly spaced subset); None = all
    max_reprojection_px: float  # median |stored 2D - projected 3D| at frame 0, where 2D is given
    density_level: str  # where min_valid_points counts: "scene" (the paper) or "window"
    alignment: AlignmentOptions

    def __post_init__(self):
        super().__post_init__()
        if isinstance(self.alignment, dict):
            self.alignment = AlignmentOptions(**self.alignment)
        if self.density_level not in ("scene", "window"):
            raise ConfigError(f"density_level must be scene or window, got {self.density_level!r}")


# --------------------------------------------------------------------------- what a reader provides


@dataclass
class TrackWindow:
    """A window's tracks in the scene's own world: (S,N,3) positions, (S,N) flags.

    `uv`, when the dataset stores 2D tracks, is (S,N,2) in source pixels (OpenCV pixel centres);
    it is only used to check the cameras (the stored pixels are re-derived from the 3D tracks so
    that they agree exactly with the stored cameras)."""

    xyz: np.ndarray
    valid: np.ndarray
    vis: np.ndarray
    uv: np.ndarray | None = None
    ids: np.ndarray | None = None  # (N,) the tracks' ids in the scene; None: column i is track i


@dataclass
class TrackScene:
    """One scene after its reader's convention conversion (design.md conventions, source world)."""

    dataset: str
    scene_id: str
    split: str
    num_frames: int
    source_hw: tuple[int, int]
    intrinsics: np.ndarray  # (T,3,3) pixels, OpenCV pixel centres
    cam2world: np.ndarray  # (T,4,4) OpenCV camera -> the dataset's world
    load_rgb: Callable[[np.ndarray], np.ndarray]  # frame indices -> (S,H,W,3) uint8
    load_depth: Callable[[np.ndarray], np.ndarray] | None = None  # -> (S,H,W) planar z, 0 = invalid
    # (frames, rows, cols) -> (S, len(rows), len(cols)) depth at those source pixels only: readers whose depth
    # costs per pixel (ray-cast from a mesh) give it, and a window without tracks then asks only for the
    # pixels its nearest resize keeps (geometry.nearest_source_index), not the whole source frame
    load_depth_pixels: Callable[[np.ndarray, np.ndarray, np.ndarray], np.ndarray] | None = None
    load_tracks: Callable[[np.ndarray], TrackWindow] | None = None  # None: motion "none"
    frame_ids: list | None = None  # the dataset's own frame ids (timestamps, numbers) for meta
    extra_meta: dict = field(default_factory=dict)


# --------------------------------------------------------------------------- planning


def plan_windows(num_frames: int, opts: WindowPlan) -> list[np.ndarray]:
    """Source frame indices of each window, in order."""
    step = opts.frame_stride
    available = (num_frames - 1) // step + 1 if num_frames > 0 else 0
    length = available if opts.window_length is None else opts.window_length
    if available < length:  # shorter than one window: one short window, or nothing
        return [np.arange(available) * step] if available >= opts.min_window_frames else []
    span = (length - 1) * step + 1
    stride = opts.window_stride or length * step
    return [start + np.arange(length) * step for start in range(0, num_frames - span + 1, stride)]


@dataclass
class _Selection:
    """The tracks of one window that a sample keeps, plus its filter numbers."""

    keep: np.ndarray  # (N,) bool over the window's tracks
    counts: dict
    reason: str | None  # why the window is filtered, None when kept
    filter: str | None = None  # which filter: "density" or "motion"


def _in_view(xyz_world: np.ndarray, ok: np.ndarray, c2w: np.ndarray, k: np.ndarray,
             hw: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    """(N,) in front of and inside the image of camera (c2w, k) for the `ok` (N,) world points,
    and their (N,2) pixels."""
    uv, z = geo.project(np.where(ok[:, None], apply_w2c(c2w, xyz_world), 0.0), k)
    h, w = hw
    inside = (z > 0) & (uv[:, 0] >= -0.5) & (uv[:, 0] < w - 0.5) & (uv[:, 1] >= -0.5) & (uv[:, 1] < h - 0.5)
    return ok & inside, uv


def _select_tracks(tw: TrackWindow, k0: np.ndarray, c2w0: np.ndarray, hw: tuple[int, int],
                   opts: WindowOptions, min_valid_points: int) -> _Selection:
    xyz = apply_w2c(c2w0, tw.xyz)
    valid = tw.valid & np.isfinite(xyz).all(-1)
    vis = tw.vis & valid
    at_first, uv0 = _in_view(tw.xyz[0], valid[0] & vis[0], c2w0, k0, hw)
    long_enough = valid.sum(0) >= opts.min_track_length
    keep = at_first & long_enough
    n_keep = int(keep.sum())
    counts = {"tracks": int(xyz.shape[1]), "tracks_at_first_frame": int(at_first.sum()),
              "tracks_too_short": int((at_first & ~long_enough).sum()), "valid_points": n_keep}
    reason, which = None, None
    if n_keep <= min_valid_points:
        reason, which = (f"{n_keep} valid points (tracks visible in the first frame, observed in >= "
                         f"{opts.min_track_length} frames) <= min_valid_points {min_valid_points}"), "density"
    elif opts.min_motion > 0:
        pts = xyz[:, keep]
        ok = valid[:, keep]
        ref = float(np.linalg.norm(pts[ok], axis=-1).mean())
        disp = np.where(ok, np.linalg.norm(pts - pts[:1], axis=-1), 0.0).max(0)
        fraction = float((disp > opts.motion_threshold * ref).mean())
        counts["moving_fraction"] = fraction
        if fraction < opts.min_motion:
            reason, which = f"moving fraction {fraction:.3g} < min_motion {opts.min_motion}", "motion"
    if reason is None and tw.uv is not None and n_keep:
        stored = tw.uv[0, keep]
        finite = np.isfinite(stored).all(-1)
        if finite.any():
            error = float(np.median(np.linalg.norm(stored[finite] - uv0[keep][finite], axis=-1)))
            counts["median_reprojection_px"] = error
            if not error <= opts.max_reprojection_px:
                raise SceneError(f"stored 2D tracks are {error:.3g} px (median) from the 3D tracks projected with "
                                 f"the stored camera, more than {opts.max_reprojection_px} (pose direction or "
                                 "intrinsics convention?)")
    return _Selection(keep, counts, reason, which)


def scene_valid_points(scene: TrackScene, opts: WindowOptions, chunk: int = 64) -> int:
    """The scene's valid points (the paper's Stereo4D density, "valid points per scene"): tracks
    observed, visible, in front of and inside the camera in at least `min_track_length` (>= 1)
    frames of the whole scene. Read `chunk` frames at a time, so memory holds one chunk's tracks."""
    seen = np.zeros(0, np.int64)  # frames in view, per scene track id
    for start in range(0, scene.num_frames, chunk):
        frames = np.arange(start, min(start + chunk, scene.num_frames))
        tw = scene.load_tracks(frames)
        ids = np.arange(tw.xyz.shape[1]) if tw.ids is None else np.asarray(tw.ids, np.int64)
        if not ids.size:
            continue
        per_track = np.zeros(ids.size, np.int64)
        for s, f in enumerate(frames):
            ok = tw.valid[s] & tw.vis[s] & np.isfinite(tw.xyz[s]).all(-1)
            per_track += _in_view(tw.xyz[s], ok, scene.cam2world[f], scene.intrinsics[f], scene.source_hw)[0]
        if ids.max() >= seen.size:
            seen = np.concatenate([seen, np.zeros(int(ids.max()) + 1 - seen.size, np.int64)])
        np.add.at(seen, ids, per_track)
    return int((seen >= max(1, opts.min_track_length)).sum())


def apply_w2c(c2w0: np.ndarray, points: np.ndarray) -> np.ndarray:
    return geo.apply_se3(geo.invert_se3(c2w0), points)


# --------------------------------------------------------------------------- building samples


def _evenly(mask: np.ndarray, cap: int | None) -> np.ndarray:
    idx = np.flatnonzero(mask)
    if cap is not None and idx.size > cap:
        idx = idx[np.linspace(0, idx.size - 1, cap).round().astype(np.int64)]
    return idx


def sparse_depth(points: np.ndarray, valid: np.ndarray, intrinsics: np.ndarray, cam2world: np.ndarray,
                 hw: tuple[int, int]) -> np.ndarray:
    """(S,H,W) planar z of the valid (S,N,3) world points splatted at their nearest pixel (nearest
    surface wins, 0 elsewhere): the depth a track-only dataset gives."""
    h, w = hw
    out = np.full((points.shape[0], h * w), np.inf)
    for t in range(points.shape[0]):
        uv, z = geo.world_to_pixels(points[t][valid[t]], cam2world[t], intrinsics[t])
        col, row = np.floor(uv[:, 0] + 0.5).astype(np.int64), np.floor(uv[:, 1] + 0.5).astype(np.int64)
        ok = (z > 0) & (col >= 0) & (col < w) & (row >= 0) & (row < h)
        np.minimum.at(out[t], row[ok] * w + col[ok], z[ok])
    out[~np.isfinite(out)] = 0.0
    return out.reshape(-1, h, w).astype(np.float32)


def _first_frame_fit(tw_xyz0: np.ndarray, uv0: np.ndarray, depth0: np.ndarray, k0: np.ndarray,
                     c2w0: np.ndarray, opts: AlignmentOptions) -> tuple[np.ndarray | None, dict]:
    """Procrustes of frame-0 world tracks onto the frame-0 depth at their pixels."""
    h, w = depth0.shape
    col = np.clip(np.floor(uv0[:, 0] + 0.5).astype(np.int64), 0, w - 1)
    row = np.clip(np.floor(uv0[:, 1] + 0.5).astype(np.int64), 0, h - 1)
    z = depth0[row, col].astype(np.float64)
    ok = z > 0
    if ok.sum() < opts.min_points:
        return None, {"method": "stored_camera", "num_points": int(ok.sum()),
                      "reason": f"fewer than {opts.min_points} depth-backed tracks at frame 0"}
    rays = np.concatenate([uv0[ok], np.ones((int(ok.sum()), 1))], 1) @ np.linalg.inv(k0).T
    cam_pts = rays * z[ok, None]
    fit = geo.fit_first_frame_alignment(tw_xyz0[ok], cam_pts)
    ref = float(np.linalg.norm(cam_pts, axis=1).mean())
    rot, trans = geo.pose_disagreement(fit.world_to_camera, c2w0)
    info = fit.report(ref) | {"camera_rotation_disagreement_deg": rot, "camera_translation_disagreement": trans / ref}
    if info["rms_residual"] > opts.max_rms_residual:
        raise SceneError(f"Procrustes residual {info['rms_residual']:.3g} of the depth exceeds {opts.max_rms_residual}: "
                         "world tracks and frame-0 depth disagree (depth units or kind, or camera axes?)")
    if opts.mode == "check" and (rot > opts.max_rotation_deg or trans / ref > opts.max_translation):
        raise SceneError(f"tracks fitted onto the frame-0 depth put the first camera {rot:.3g} deg and "
                         f"{trans / ref:.3g} of the depth away from the stored camera (pose direction or axes?)")
    return fit.world_to_camera, info


def _window_anchor(tracks: TrackWindow | None, idx: np.ndarray, depth_src: np.ndarray | None, k_src: np.ndarray,
                   c2w_src: np.ndarray, opts: AlignmentOptions) -> tuple[np.ndarray, dict]:
    """world -> first camera: the stored camera, or (`mode: fit`) the tracks fitted onto the depth."""
    world_to_cam0 = geo.invert_se3(c2w_src[0])
    alignment: dict = {"method": "stored_camera"}
    if tracks is not None and depth_src is not None and opts.mode != "pose" and idx.size:
        uv0, _ = geo.world_to_pixels(tracks.xyz[0, idx], c2w_src[0], k_src[0])
        fitted, alignment = _first_frame_fit(tracks.xyz[0, idx].astype(np.float64), uv0, depth_src[0], k_src[0],
                                             c2w_src[0], opts)
        if fitted is not None and opts.mode == "fit":
            world_to_cam0 = fitted
            alignment["method"] = "procrustes"
    return world_to_cam0, alignment


def _window_depth(depth_dst: np.ndarray | None, tracks: TrackWindow | None, world_to_cam0: np.ndarray,
                  intrinsics: np.ndarray, cam2world: np.ndarray,
                  dst_hw: tuple[int, int]) -> tuple[np.ndarray, str, str, float]:
    """(depth at the sample size in source units, depth kind, scale source, scale) in the
    re-anchored world: dense depth (already at the sample size), else the splatted track points,
    else none (scale 1)."""
    if depth_dst is not None:
        depth = depth_dst.astype(np.float64)
        depth_kind, scale_source = "dense", "depth"
        scale = geo.normalise_depth_scene(depth, intrinsics, cam2world) if (depth > 0).any() else None
    elif tracks is not None:
        # Every valid observation of the window (not only the kept tracks) gives depth.
        all_xyz = geo.apply_se3(world_to_cam0, tracks.xyz.astype(np.float64))
        all_valid = tracks.valid & np.isfinite(all_xyz).all(-1)
        depth = sparse_depth(np.where(all_valid[..., None], all_xyz, 0.0), all_valid, intrinsics, cam2world, dst_hw)
        depth_kind, scale_source = "sparse", "track_points"
        scale = geo.mean_point_distance(all_xyz, all_valid) if all_valid.any() else None
    else:
        depth = np.zeros((cam2world.shape[0],) + dst_hw)
        depth_kind, scale_source = "none", "none"
        scale = None
    if scale is None or not np.isfinite(scale) or scale <= 0:
        scale, scale_source = 1.0, "none"  # no 3D points at all: metric units are kept
    return depth, depth_kind, scale_source, float(scale)


def _window_tracks(tracks: TrackWindow, idx: np.ndarray, world_to_cam0: np.ndarray, k0: np.ndarray,
                   scale: float) -> dict[str, np.ndarray]:
    """The kept tracks in the sample world (invalid positions 0, never NaN)."""
    xyz = geo.apply_se3(world_to_cam0, tracks.xyz[:, idx].astype(np.float64))
    valid = tracks.valid[:, idx] & np.isfinite(xyz).all(-1)
    vis = tracks.vis[:, idx] & valid
    xyz = np.where(valid[..., None], xyz, 0.0)
    uv, _ = geo.project(xyz[0], k0)
    return {"track_uv": uv, "track_xyz": xyz / scale, "track_valid": valid, "track_vis": vis}


def build_window_sample(scene: TrackScene, frames: np.ndarray, opts: WindowPlan,
                        tracks: TrackWindow | None, selection: _Selection | None, window_index: int,
                        motions: np.ndarray | None = None) -> Sample:
    """One window's sample. `motions`: (S,K+1,4,4) rigid motions in the source world, returned in
    the sample world as `instance_se3` (static_windows.attach_rigid_motion completes them)."""
    src_hw = scene.source_hw
    k_src = scene.intrinsics[frames].astype(np.float64)
    c2w_src = scene.cam2world[frames].astype(np.float64)
    by_pixel = scene.load_depth_pixels is not None and tracks is None  # tracks fit against the whole frame
    depth_src = scene.load_depth(frames) if scene.load_depth is not None and not by_pixel else None
    if depth_src is not None and depth_src.shape != (len(frames),) + tuple(src_hw):
        raise SceneError(f"depth frames are {depth_src.shape[1:]}, images are {tuple(src_hw)}")
    rgb_src = scene.load_rgb(frames)
    if rgb_src.shape != (len(frames),) + tuple(src_hw) + (3,):
        raise SceneError(f"RGB frames are {rgb_src.shape[1:3]}, the scene says {tuple(src_hw)}")

    # Tracks kept by the selection (and the optional cap), still in the source world.
    idx = _evenly(selection.keep, opts.max_tracks) if selection is not None else np.zeros(0, np.int64)
    # a reader without tracks has a WindowPlan only: no track filters, nothing to align
    world_to_cam0, alignment = _window_anchor(tracks, idx, depth_src, k_src, c2w_src,
                                              opts.alignment if tracks is not None else None)
    dst_hw = geo.target_size(*src_hw, opts.long_side, opts.multiple)
    pixel_map = geo.resize_map(src_hw, dst_hw)
    intrinsics = np.stack([pixel_map.apply_to_intrinsics(k) for k in k_src])
    rgb = np.stack([geo.resize_rgb(f, dst_hw) for f in rgb_src])
    if by_pixel:
        rows, cols = geo.nearest_source_index(pixel_map, dst_hw, src_hw)
        depth_dst = scene.load_depth_pixels(frames, rows, cols)
        if depth_dst.shape != (len(frames),) + tuple(dst_hw):
            raise SceneError(f"depth at the sample's pixels is {depth_dst.shape[1:]}, expected {tuple(dst_hw)}")
    else:
        depth_dst = None if depth_src is None else geo.resize_nearest(depth_src, pixel_map, dst_hw, row_axis=1)

    measured = {}  # the depth the scale is measured on, in source units

    def measure(cam2world):
        measured["depth"], measured["kind"], measured["source"], scale = _window_depth(
            depth_dst, tracks, world_to_cam0, intrinsics, cam2world, dst_hw)
        return scale

    world = geo.sample_world(world_to_cam0, c2w_src, measure, motions, exact_first=True, motion_form="similarity")
    depth = measured["depth"] / world.scale
    sample_tracks = _window_tracks(tracks, idx, world_to_cam0, intrinsics[0], world.scale) if tracks is not None else {}
    meta = _window_meta(scene, frames, opts, window_index, world, measured["source"], measured["kind"],
                        pixel_map, alignment, tracks is not None)
    if selection is not None:
        meta["track_counts"] = dict(selection.counts, stored=int(idx.size))
    if scene.frame_ids is not None:
        meta["source_frame_ids"] = [scene.frame_ids[int(f)] for f in frames]
    meta.update(scene.extra_meta)
    key = sanitise_key(f"{scene.dataset}_{scene.split}_{scene.scene_id}_{int(frames[0]):03d}")
    return Sample(key=key, meta=meta, rgb=rgb, depth=depth.astype(np.float32), intrinsics=intrinsics,
                  cam2world=world.cam2world, tracks=sample_tracks, instance_se3=world.instance_se3)


def _window_meta(scene: TrackScene, frames: np.ndarray, opts: WindowPlan, window_index: int,
                 world: geo.SampleWorld, scale_source: str, depth_kind: str, pixel_map: geo.PixelMap,
                 alignment: dict, tracked: bool) -> dict:
    src_hw = scene.source_hw
    start = int(frames[0])
    return {
        "dataset": scene.dataset, "scene_id": scene.scene_id, "split": scene.split,
        "frame_indices": [int(f) for f in frames], "source_hw": [int(src_hw[0]), int(src_hw[1])],
        "scale_factor": float(world.scale), "scale_source": scale_source,
        "world_from_source": world.world_from_source.tolist(),
        "motion": "sparse_tracks" if tracked else "none",
        "pixel_map": pixel_map.as_dict(), "depth_kind": depth_kind, "alignment": alignment,
        "window": {"index": window_index, "start": start, "length": int(len(frames)),
                   "frame_stride": opts.frame_stride, "window_stride": opts.window_stride},
    }


def check_cameras(scene: TrackScene) -> None:
    """SceneError unless the scene has one finite 3x3 intrinsics and 4x4 pose per frame."""
    if scene.intrinsics.shape != (scene.num_frames, 3, 3) or scene.cam2world.shape != (scene.num_frames, 4, 4):
        raise SceneError(f"cameras are {scene.intrinsics.shape} / {scene.cam2world.shape} for {scene.num_frames} frames")
    for name, arr in (("intrinsics", scene.intrinsics), ("camera poses", scene.cam2world)):
        if not np.isfinite(arr).all():
            raise SceneError(f"{name} have {int((~np.isfinite(arr)).sum())} non-finite values")


def iter_window_samples(scene: TrackScene, opts: WindowOptions) -> Iterator[Sample]:
    """The samples of one scene, window by window; raises SceneFiltered when no window passes.

    The filters need only the tracks, so they run for every window before any image is decoded;
    that is also how each written sample knows how many windows of its scene were filtered."""
    check_cameras(scene)
    windows = plan_windows(scene.num_frames, opts)
    if not windows:
        raise SceneFiltered(f"{scene.num_frames} frames at frame stride {opts.frame_stride} give fewer than "
                            f"min_window_frames {opts.min_window_frames}")
    tracked = scene.load_tracks is not None
    counts = {"density_level": opts.density_level, "min_valid_points": opts.min_valid_points,
              "scene_valid_points": None, "windows": len(windows), "windows_written": 0,
              "windows_filtered_density": 0, "windows_filtered_motion": 0}
    window_min = opts.min_valid_points
    if tracked and opts.density_level == "scene":
        # The paper's filter: the whole scene needs the valid points; a window then needs any.
        window_min = 0
        counts["scene_valid_points"] = n = scene_valid_points(scene, opts)
        if n <= opts.min_valid_points:
            raise SceneFiltered(f"{n} valid points in the scene (tracks observed inside the image in >= "
                                f"{max(1, opts.min_track_length)} frames) <= min_valid_points {opts.min_valid_points}",
                                counts=dict(counts, scene_filtered=True))
    # Only the selections are kept between the passes: a window's tracks are loaded again when its
    # sample is built, so memory holds one window's tracks at a time.
    plan: list[tuple[int, np.ndarray, _Selection | None]] = []
    filtered: list[dict] = []
    for i, frames in enumerate(windows):
        selection = None
        if tracked:
            tracks = scene.load_tracks(frames)
            selection = _select_tracks(tracks, scene.intrinsics[frames[0]], scene.cam2world[frames[0]],
                                       scene.source_hw, opts, window_min)
            if selection.reason is not None:
                counts[f"windows_filtered_{selection.filter}"] += 1
                filtered.append({"window": i, "start": int(frames[0]), "reason": selection.reason,
                                 **selection.counts})
                continue
        plan.append((i, frames, selection))
    counts.update(windows_written=len(plan), scene_filtered=False)
    if not plan:
        reasons = "; ".join(f"window {f['window']} (frame {f['start']}): {f['reason']}" for f in filtered[:3])
        more = f"; and {len(filtered) - 3} more" if len(filtered) > 3 else ""
        raise SceneFiltered(f"all {len(windows)} windows filtered: {reasons}{more}", counts=counts)
    summary = {"total": len(windows), "written": len(plan), "filtered": len(filtered), "filtered_windows": filtered}
    for i, frames, selection in plan:
        tracks = scene.load_tracks(frames) if tracked else None
        sample = build_window_sample(scene, frames, opts, tracks, selection, i)
        sample.meta["scene_windows"] = summary
        sample.meta["filter_counts"] = counts
        yield sample
