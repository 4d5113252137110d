"""Geometry shared by every reader and by the training loader.

Conventions (design.md): OpenCV cameras (x right, y down, z forward), poses are cam2world 4x4,
pixel centres at integer coordinates, depth is planar z with 0 = invalid. Each reader converts
its dataset's conventions with the helpers here, once, at its edge.
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from scipy.spatial.transform import Rotation

# Blender/OpenGL camera (x right, y up, looks along -z) -> OpenCV camera: flip y and z.
GL_TO_CV = np.diag([1.0, -1.0, -1.0, 1.0])


# --------------------------------------------------------------------------- rigid transforms


def se3(rotation: np.ndarray, translation: np.ndarray) -> np.ndarray:
    """Stack (...,3,3) rotations and (...,3) translations into (...,4,4) transforms."""
    rotation = np.asarray(rotation, dtype=np.float64)
    translation = np.asarray(translation, dtype=np.float64)
    out = np.zeros(rotation.shape[:-2] + (4, 4))
    out[..., :3, :3] = rotation
    out[..., :3, 3] = translation
    out[..., 3, 3] = 1.0
    return out


def quat_wxyz_to_matrix(quaternions: np.ndarray) -> np.ndarray:
    """(...,4) quaternions in (w, x, y, z) order -> (...,3,3) rotation matrices."""
    q = np.asarray(quaternions, dtype=np.float64)
    flat = q.reshape(-1, 4)
    return Rotation.from_quat(flat, scalar_first=True).as_matrix().reshape(q.shape[:-1] + (3, 3))


def matrix_to_quat_wxyz(rotations: np.ndarray) -> np.ndarray:
    r = np.asarray(rotations, dtype=np.float64)
    flat = Rotation.from_matrix(r.reshape(-1, 3, 3)).as_quat(scalar_first=True)
    return flat.reshape(r.shape[:-2] + (4,))


def invert_se3(transforms: np.ndarray) -> np.ndarray:
    t = np.asarray(transforms, dtype=np.float64)
    rot_t = np.swapaxes(t[..., :3, :3], -1, -2)
    return se3(rot_t, -np.einsum("...ij,...j->...i", rot_t, t[..., :3, 3]))


def apply_se3(transforms: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Apply (...,4,4) transforms to (...,3) points (broadcast over leading axes)."""
    t = np.asarray(transforms)
    return np.einsum("...ij,...j->...i", t[..., :3, :3], points) + t[..., :3, 3]


def rotation_angle_deg(rotation: np.ndarray) -> float:
    """Geodesic angle of a 3x3 rotation, in degrees."""
    cos = (np.trace(rotation) - 1.0) / 2.0
    return float(np.degrees(np.arccos(np.clip(cos, -1.0, 1.0))))


# --------------------------------------------------------------------------- Procrustes


@dataclass
class Similarity:
    """dst ~= scale * rotation @ src + translation, from `umeyama`."""

    scale: float
    rotation: np.ndarray  # (3,3)
    translation: np.ndarray  # (3,)
    rms_residual: float  # root mean square of |dst - fit(src)|

    def matrix(self) -> np.ndarray:
        return se3(self.scale * self.rotation, self.translation)


def umeyama(src: np.ndarray, dst: np.ndarray, with_scale: bool = False,
            weights: np.ndarray | None = None) -> Similarity:
    """Least-squares similarity (or rigid, `with_scale=False`) transform from src to dst.

    Umeyama 1991: SVD of the cross-covariance with the reflection guard, so the result is a proper
    rotation even for noisy or nearly planar point sets. ``weights`` (n,) >= 0 make it the
    weighted least-squares fit (means, covariance and variance weighted; e.g. by confidence);
    ``rms_residual`` is then weighted too.
    """
    src = np.asarray(src, dtype=np.float64)
    dst = np.asarray(dst, dtype=np.float64)
    if src.shape != dst.shape or src.ndim != 2 or src.shape[1] != 3:
        raise ValueError(f"umeyama needs two (n,3) arrays, got {src.shape} and {dst.shape}")
    if src.shape[0] < 3:
        raise ValueError(f"umeyama needs at least 3 point pairs, got {src.shape[0]}")
    if weights is None:
        wts = np.full(src.shape[0], 1.0 / src.shape[0])
    else:
        wts = np.asarray(weights, dtype=np.float64).reshape(-1)
        if wts.shape[0] != src.shape[0] or not np.all(wts >= 0) or wts.sum() <= 0:
            raise ValueError(f"umeyama weights must be {src.shape[0]} non-negative numbers, not all 0")
        wts = wts / wts.sum()
    mu_src, mu_dst = wts @ src, wts @ dst
    src_c, dst_c = src - mu_src, dst - mu_dst
    cov = (dst_c * wts[:, None]).T @ src_c
    u, sigma, vt = np.linalg.svd(cov)
    sign = np.ones(3)
    if np.linalg.det(u) * np.linalg.det(vt) < 0:
        sign[-1] = -1.0
    rotation = u @ np.diag(sign) @ vt
    var_src = wts @ (src_c**2).sum(1)
    scale = float((sigma * sign).sum() / var_src) if with_scale else 1.0
    translation = mu_dst - scale * rotation @ mu_src
    residual = dst - (scale * src @ rotation.T + translation)
    rms = float(np.sqrt(wts @ (residual**2).sum(1)))
    return Similarity(scale, rotation, translation, rms)


# --------------------------------------------------------------------------- cameras and depth


def intrinsics_from_focal(focal_mm: float, sensor_width_mm: float, width: int, height: int) -> np.ndarray:
    """Pixel intrinsics of a centred pinhole camera with square pixels (OpenCV pixel centres).

    The principal point is at (W/2 - 0.5, H/2 - 0.5): the image centre in a convention where
    pixel centres sit at integers (raster conventions put it at W/2).
    """
    f = focal_mm / sensor_width_mm * width
    return np.array([[f, 0.0, width / 2 - 0.5], [0.0, f, height / 2 - 0.5], [0.0, 0.0, 1.0]])


def pixel_grid(height: int, width: int) -> np.ndarray:
    """(H,W,2) array of (u, v) = (column, row) pixel-centre coordinates."""
    v, u = np.mgrid[0:height, 0:width].astype(np.float64)
    return np.stack([u, v], axis=-1)


def camera_rays(intrinsics: np.ndarray, height: int, width: int) -> np.ndarray:
    """(H,W,3) rays K^-1 [u, v, 1] with unit z."""
    uv = pixel_grid(height, width)
    homog = np.concatenate([uv, np.ones((height, width, 1))], axis=-1)
    return homog @ np.linalg.inv(intrinsics).T


def ray_distance_to_planar(ray_depth: np.ndarray, intrinsics: np.ndarray) -> np.ndarray:
    """Euclidean distance to the camera centre -> planar z (for one (H,W) map)."""
    h, w = ray_depth.shape
    norm = np.linalg.norm(camera_rays(intrinsics, h, w), axis=-1)
    return (ray_depth / norm).astype(np.float32)


def unproject(depth: np.ndarray, intrinsics: np.ndarray) -> np.ndarray:
    """(H,W) planar depth -> (H,W,3) camera-frame points (invalid pixels give z = 0 points)."""
    h, w = depth.shape
    return camera_rays(intrinsics, h, w) * depth[..., None]


def project(points_cam: np.ndarray, intrinsics: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(...,3) camera-frame points -> (...,2) pixel (u, v) and (...) z."""
    z = points_cam[..., 2]
    safe = np.where(np.abs(z) > 1e-12, z, 1e-12)
    uv = points_cam[..., :2] / safe[..., None]
    uv = uv @ intrinsics[:2, :2].T + intrinsics[:2, 2]
    return uv, z


def world_to_pixels(points_world: np.ndarray, cam2world: np.ndarray, intrinsics: np.ndarray):
    """Project world points (...,3) with one camera: (...,2) pixels and (...) z."""
    return project(apply_se3(invert_se3(cam2world), points_world), intrinsics)


# --------------------------------------------------------------------------- resizing


@dataclass(frozen=True)
class PixelMap:
    """Affine map of pixel coordinates, source -> sample: u' = sx * u + ox, v' = sy * v + oy.

    Pixel centres at integers on both sides, so a pure resize by factor s has o = (s - 1) / 2.
    Kept in each sample's meta so any sample pixel can be traced back to the raw frames.
    """

    sx: float
    sy: float
    ox: float
    oy: float

    def apply_to_intrinsics(self, intrinsics: np.ndarray) -> np.ndarray:
        a = np.array([[self.sx, 0.0, self.ox], [0.0, self.sy, self.oy], [0.0, 0.0, 1.0]])
        return a @ intrinsics

    def to_source(self, uv: np.ndarray) -> np.ndarray:
        uv = np.asarray(uv, dtype=np.float64)
        return np.stack([(uv[..., 0] - self.ox) / self.sx, (uv[..., 1] - self.oy) / self.sy], -1)

    def to_sample(self, uv: np.ndarray) -> np.ndarray:
        uv = np.asarray(uv, dtype=np.float64)
        return np.stack([uv[..., 0] * self.sx + self.ox, uv[..., 1] * self.sy + self.oy], -1)

    def as_dict(self) -> dict:
        return {"sx": self.sx, "sy": self.sy, "ox": self.ox, "oy": self.oy,
                "convention": "u_sample = sx * u_source + ox (pixel centres at integers)"}


def target_size(height: int, width: int, long_side: int, multiple: int) -> tuple[int, int]:
    """(H', W') with the long side `long_side` and both sides multiples of `multiple` (the model's patch
    size, which callers pass from their config), aspect kept."""
    if long_side % multiple:
        raise ValueError(f"long side {long_side} is not a multiple of {multiple}")
    scale = long_side / max(height, width)
    h = max(multiple, int(round(height * scale / multiple)) * multiple)
    w = max(multiple, int(round(width * scale / multiple)) * multiple)
    return (long_side if height >= width else h), (long_side if width > height else w)


def resize_map(src_hw: tuple[int, int], dst_hw: tuple[int, int]) -> PixelMap:
    """The PixelMap of a plain resize of the whole image (no crop)."""
    sy, sx = dst_hw[0] / src_hw[0], dst_hw[1] / src_hw[1]
    return PixelMap(sx, sy, (sx - 1) / 2, (sy - 1) / 2)


def nearest_source_index(pixel_map: PixelMap, dst_hw: tuple[int, int], src_hw: tuple[int, int]):
    """For each sample pixel centre, the nearest source pixel (rows (H',), cols (W',))."""
    rows = np.arange(dst_hw[0], dtype=np.float64)
    cols = np.arange(dst_hw[1], dtype=np.float64)
    src_rows = np.clip(np.floor((rows - pixel_map.oy) / pixel_map.sy + 0.5), 0, src_hw[0] - 1)
    src_cols = np.clip(np.floor((cols - pixel_map.ox) / pixel_map.sx + 0.5), 0, src_hw[1] - 1)
    return src_rows.astype(np.int64), src_cols.astype(np.int64)


def resize_nearest(array: np.ndarray, pixel_map: PixelMap, dst_hw: tuple[int, int],
                   row_axis: int = 0) -> np.ndarray:
    """Nearest-pixel resampling of maps (depth, instance ids, object coordinates).

    `row_axis` is the axis of image rows (0 for one (H,W[,C]) image, 1 for an (S,H,W[,C]) stack).
    Nearest sampling never blends values across an object boundary, so a depth stays the depth
    of some surface and an id stays an id.
    """
    src_hw = (array.shape[row_axis], array.shape[row_axis + 1])
    rows, cols = nearest_source_index(pixel_map, dst_hw, src_hw)
    return np.take(np.take(array, rows, axis=row_axis), cols, axis=row_axis + 1)


def resize_rgb(frame: np.ndarray, dst_hw: tuple[int, int]) -> np.ndarray:
    """Resize one (H,W,3) uint8 frame: area averaging when shrinking, bicubic when growing.

    cv2 resizes whole images with pixel-centre alignment, which matches `resize_map`.
    """
    h, w = frame.shape[:2]
    shrinking = dst_hw[0] * dst_hw[1] < h * w
    interp = cv2.INTER_AREA if shrinking else cv2.INTER_CUBIC
    return cv2.resize(frame, (dst_hw[1], dst_hw[0]), interpolation=interp)


# --------------------------------------------------------------------------- normalisation


def mean_point_distance(points: np.ndarray, valid: np.ndarray | None = None) -> float:
    """Mean Euclidean distance of the (valid) (...,3) points to the origin."""
    p = points.reshape(-1, 3)
    if valid is not None:
        p = p[valid.reshape(-1)]
    if p.shape[0] == 0:
        raise ValueError("no valid points to normalise the scale with")
    return float(np.linalg.norm(p, axis=1).mean())


def scale_transform(scale: float) -> np.ndarray:
    """The 4x4 similarity x -> x / scale (how a sample's world is normalised)."""
    return np.diag([1.0 / scale, 1.0 / scale, 1.0 / scale, 1.0])


def depth_points_in_world(depth: np.ndarray, intrinsics: np.ndarray, cam2world: np.ndarray) -> np.ndarray:
    """(S,H,W) depth, (S,3,3) K, (S,4,4) poses -> (S,H,W,3) world points (0-depth pixels included)."""
    return np.stack([apply_se3(c2w, unproject(d, k)) for d, k, c2w in zip(depth, intrinsics, cam2world)])


def normalise_depth_scene(depth: np.ndarray, intrinsics: np.ndarray, cam2world: np.ndarray) -> float:
    """The scale factor s of design.md: mean distance of all valid (z > 0) depth points to the origin.

    With p = z * ray, ray = K^-1 [u, v, 1], and the pose (R, t): |R p + t|^2 = z^2 |ray|^2 +
    2 z ray.(R^T t) + |t|^2. ray.(R^T t) is affine in u and v, so it is a row vector plus a column
    vector; |ray|^2 depends on K only and is computed once per distinct K. A frame thus costs a
    few in-place (H,W) float32 passes and no (H,W,3) array; the sum is accumulated in float64.
    Invalid pixels with z = 0 (the shards' invalid value) give exactly |t|^2, which is subtracted;
    other invalid values (negative, NaN) are set to 0 first.
    """
    total, count = 0.0, 0
    cached_k = kinv = ray_sq = None
    for d, k, c2w in zip(depth, intrinsics, cam2world):
        z = np.asarray(d, np.float32)
        h, w = z.shape
        k = np.asarray(k, np.float64)
        if cached_k is None or not np.array_equal(k, cached_k) or ray_sq.shape != (h, w):
            cached_k, kinv = k, np.linalg.inv(k)
            u, v = pixel_grid(1, w)[0, :, 0], pixel_grid(h, 1)[:, 0, 1]
            ray_sq = np.zeros((h, w), np.float32)
            for c in range(3):  # component c of the rays: kinv[c] . [u, v, 1]
                comp = (kinv[c, 0] * u + kinv[c, 2]).astype(np.float32)[None, :] + (kinv[c, 1] * v).astype(np.float32)[:, None]
                ray_sq += comp * comp
        n = int(np.count_nonzero(z > 0))
        if n == 0:
            continue
        zeros = int(np.count_nonzero(z == 0))
        if n + zeros < z.size:  # negative or NaN depth: invalid too
            z = np.where(z > 0, z, np.float32(0))
        c2w = np.asarray(c2w, np.float64)
        t = c2w[:3, 3]
        a = kinv.T @ (c2w[:3, :3].T @ t)  # ray.(R^T t) = a0 u + a1 v + a2
        t_sq = np.float32(t @ t)
        sq = z * ray_sq
        sq += (2 * (a[0] * u + a[2])).astype(np.float32)[None, :]
        sq += (2 * a[1] * v).astype(np.float32)[:, None]
        sq *= z
        sq += t_sq
        np.sqrt(np.maximum(sq, 0, out=sq), out=sq)
        total += float(sq.sum(dtype=np.float64)) - (z.size - n) * float(np.sqrt(t_sq))
        count += n
    if count == 0:
        raise ValueError("no valid points to normalise the scale with")
    return total / count


# --------------------------------------------------------------------------- the sample world


@dataclass
class SampleWorld:
    """A sample's (or a clip's) world: its first camera at the origin, scaled so that the mean
    distance of its depth points to the origin is 1 (design.md)."""

    cam2world: np.ndarray  # (S,4,4)
    scale: float  # source units per sample unit (depth and translations were divided by it)
    world_from_source: np.ndarray  # (4,4) similarity x -> anchor x / scale
    instance_se3: np.ndarray | None = None  # (S,K+1,4,4) frame-0 -> frame-t motions, [:, 0] = I


def sample_world(anchor: np.ndarray, cam2world: np.ndarray, measure_scale, motions: np.ndarray | None = None,
                 camera_anchor: np.ndarray | None = None, exact_first: bool = False, camera_form: str = "divide",
                 motion_form: str = "rigid", static_identity: bool = True) -> SampleWorld:
    """Source cameras (S,4,4) and rigid motions (S,K+1,4,4), both in the source world, moved into
    the sample world: the one place the pipeline and the loader re-anchor and normalise.

    `anchor` (4,4 rigid) takes the source world to the first camera; the cameras become
    `camera_anchor @ cam2world` (default `anchor`; Kubric keeps its metadata camera for them while
    the motions follow the Procrustes world), camera 0 set to I exactly if `exact_first`.
    `measure_scale(cam2world)` gives the scale in that world (the depth points' mean distance);
    `world_from_source` is W = N A with N = scale_transform(scale). Motions become T' = W T W^-1.

    The forms are equal in exact arithmetic and differ in float64 rounding, so each caller keeps the
    one its outputs were always written with (shards and clips stay byte-identical, tested):
    `camera_form` "divide" divides the translations in place, "similarity" is N C N^-1;
    `motion_form` "rigid" is A T A^-1 with translations divided, "similarity" is W T np.linalg.inv(W).
    `static_identity`: motion 0 (the static background) is set to I exactly.
    """
    rel = (anchor if camera_anchor is None else camera_anchor)[None] @ cam2world
    if exact_first:
        rel[0] = np.eye(4)  # exactly, not up to round-off
    scale = measure_scale(rel)
    norm = scale_transform(scale)
    if camera_form == "divide":
        rel[:, :3, 3] /= scale
    else:
        rel = norm @ rel @ np.linalg.inv(norm)
    world_from_source = norm @ anchor
    se3 = None
    if motions is not None:
        if motion_form == "rigid":
            se3 = anchor @ motions @ invert_se3(anchor)
            se3[..., :3, 3] /= scale
        else:
            se3 = world_from_source @ motions @ np.linalg.inv(world_from_source)
        if static_identity:
            se3[:, 0] = np.eye(4)
    return SampleWorld(rel, scale, world_from_source, se3)


def moving_instances(instance_se3: np.ndarray, tolerance: float = 1e-9) -> list[bool]:
    """Per instance id 1..K of (S,K+1,4,4) motions: whether it moves in any frame."""
    return [bool(np.abs(m - np.eye(4)).max() > tolerance) for m in np.moveaxis(instance_se3, 1, 0)[1:]]


# --------------------------------------------------------------------------- first-frame alignment


@dataclass
class Alignment:
    """world -> first-camera transform fitted by Procrustes, with its diagnostics."""

    world_to_camera: np.ndarray  # (4,4) rigid
    rms_residual: float  # over the inliers, in scene units
    rms_residual_all: float  # over all point pairs
    fitted_scale: float  # of a similarity fit to the same pairs (1 when the depth kind is right)
    num_points: int

    def report(self, reference_scale: float) -> dict:
        """Diagnostics relative to `reference_scale` (e.g. the mean depth), for meta.json."""
        return {"method": "procrustes", "num_points": self.num_points,
                "rms_residual": self.rms_residual / reference_scale,
                "rms_residual_all": self.rms_residual_all / reference_scale,
                "fitted_scale": self.fitted_scale}


def fit_first_frame_alignment(world_points: np.ndarray, camera_points: np.ndarray,
                              inlier_fraction: float = 0.9) -> Alignment:
    """Rigid fit taking independent world points onto the same points in camera-0 coordinates.

    One trimmed refit drops the worst (1 - inlier_fraction) pairs, which at object edges can
    carry a neighbour's depth or coordinates.
    """
    first = umeyama(world_points, camera_points)
    residual = np.linalg.norm(apply_se3(first.matrix(), world_points) - camera_points, axis=1)
    keep = residual <= np.quantile(residual, inlier_fraction)
    if keep.sum() < 3:
        keep[:] = True
    fit = umeyama(world_points[keep], camera_points[keep])
    all_residual = np.linalg.norm(apply_se3(fit.matrix(), world_points) - camera_points, axis=1)
    similarity = umeyama(world_points[keep], camera_points[keep], with_scale=True)
    return Alignment(fit.matrix(), fit.rms_residual, float(np.sqrt((all_residual**2).mean())),
                     similarity.scale, int(world_points.shape[0]))


def pose_disagreement(world_to_camera: np.ndarray, cam2world: np.ndarray) -> tuple[float, float]:
    """How far a fitted world->camera transform is from the inverse of a stored camera pose:
    (rotation angle in degrees, translation distance in scene units)."""
    delta = world_to_camera @ cam2world  # identity when they agree
    return rotation_angle_deg(delta[:3, :3]), float(np.linalg.norm(delta[:3, 3]))


# --------------------------------------------------------------------------- poses between samples


def interpolate_poses(times: np.ndarray, poses: np.ndarray, query: np.ndarray,
                      max_gap: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Rigid poses (N,4,4) sampled at increasing `times`, evaluated at `query` times: rotation by
    slerp (scipy's Slerp), translation linearly. Returns ((Q,4,4) poses, (Q,) valid): a query
    outside [times[0], times[-1]] is never extrapolated, and one between two samples more than
    `max_gap` apart is not bridged; both are invalid (their pose is the identity)."""
    from scipy.spatial.transform import Slerp

    times, query = np.asarray(times, np.float64), np.asarray(query, np.float64)
    poses = np.asarray(poses, np.float64)
    out = np.tile(np.eye(4), (query.shape[0], 1, 1))
    valid = (query >= times[0]) & (query <= times[-1])
    if times.shape[0] < 2:
        valid &= query == times[0]
        out[valid] = poses[0]
        return out, valid
    if np.any(np.diff(times) <= 0):
        raise ValueError("pose times must increase strictly")
    right = np.clip(np.searchsorted(times, query, side="left"), 1, times.shape[0] - 1)
    if max_gap is not None:
        valid &= (times[right] - times[right - 1] <= max_gap) | np.isclose(query, times[right]) \
            | np.isclose(query, times[right - 1])
    if valid.any():
        q = query[valid]
        out[valid, :3, :3] = Slerp(times, Rotation.from_matrix(poses[:, :3, :3]))(q).as_matrix()
        for axis in range(3):
            out[valid, axis, 3] = np.interp(q, times, poses[:, axis, 3])
    return out, valid
