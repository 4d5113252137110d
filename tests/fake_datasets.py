"""Small scenes with analytic ground truth, written in each dataset's own on-disk bytes.

`make_scene` builds one scene in design.md's conventions (OpenCV cam2world, pixel-centre K,
planar z): a static back wall and a translating front patch, both fronto-parallel in a local frame
that a fixed rigid transform puts somewhere arbitrary in the world (so the first camera is not the
identity). Depth is ray-cast per pixel, tracks are points on both surfaces with analytic
visibility (inside the image, in front, not hidden by the patch). Each `write_*` function then
converts that ground truth into a dataset's conventions (axes, pose direction, NDC, half pixels,
depth codes, ragged tracks) exactly once, the way the dataset stores it.
"""
from __future__ import annotations

import base64
import gzip
import json
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from pipeline import geometry as geo
from pipeline.image_files import write_image  # noqa: F401  (re-exported for tests)

WALL_Z, PATCH_Z = 6.0, 3.5  # local-frame planes
PATCH_HALF = (0.9, 0.7)


@dataclass
class FakeScene:
    K: np.ndarray  # (3,3) OpenCV pixel centres
    hw: tuple[int, int]
    c2w: np.ndarray  # (T,4,4) OpenCV camera -> world
    depth: np.ndarray  # (T,H,W) planar z
    rgb: np.ndarray  # (T,H,W,3) uint8
    xyz: np.ndarray  # (T,N,3) world
    vis: np.ndarray  # (T,N) analytic visibility
    uv: np.ndarray  # (T,N,2) pixels (OpenCV)
    moving: np.ndarray  # (N,) bool, tracks on the patch

    @property
    def num_frames(self) -> int:
        return self.c2w.shape[0]


def _patch_offset(t: int) -> np.ndarray:
    return np.array([0.08 * t - 0.3, 0.02 * t, 0.0])


def make_scene(num_frames: int = 8, hw=(112, 112), n_wall: int = 300, n_patch: int = 100, seed: int = 0,
               K: np.ndarray | None = None) -> FakeScene:
    rng = np.random.default_rng(seed)
    h, w = hw
    if K is None:
        K = np.array([[0.9 * w, 0, w / 2 - 0.5], [0, 0.9 * w, h / 2 - 0.5], [0, 0, 1.0]])
    # Local cameras: a slow dolly and pan; a fixed rigid transform moves the whole local frame into the world.
    local = []
    for t in range(num_frames):
        rot = geo.Rotation.from_euler("yx", [0.8 * t, -0.3 * t], degrees=True).as_matrix()
        local.append(geo.se3(rot, [0.05 * t, -0.02 * t, 0.03 * t]))
    local = np.stack(local)
    world_from_local = geo.se3(geo.Rotation.from_euler("zyx", [20, -35, 10], degrees=True).as_matrix(), [1.5, -0.7, 2.0])
    c2w = world_from_local[None] @ local

    # Depth: ray-cast the wall and the patch in the local frame.
    rays = geo.camera_rays(K, h, w)  # unit-z camera rays: the hit parameter is planar z
    depth = np.empty((num_frames, h, w))
    rgb = np.empty((num_frames, h, w, 3), np.uint8)
    for t in range(num_frames):
        d = rays @ local[t, :3, :3].T
        o = local[t, :3, 3]
        z_wall = (WALL_Z - o[2]) / d[..., 2]
        z_patch = (PATCH_Z - o[2]) / d[..., 2]
        hit = o + z_patch[..., None] * d - _patch_offset(t)
        on_patch = (np.abs(hit[..., 0]) <= PATCH_HALF[0]) & (np.abs(hit[..., 1]) <= PATCH_HALF[1])
        depth[t] = np.where(on_patch, z_patch, z_wall)
        wall_hit = o + z_wall[..., None] * d
        tex = np.where(on_patch[..., None], hit, wall_hit)
        rgb[t] = (127 + 100 * np.sin(3 * tex[..., [0, 1, 0]] + np.array([0, 1, 2]))).astype(np.uint8)
        rgb[t, on_patch] = rgb[t, on_patch] // 2 + 100

    # Tracks (local): wall points are static, patch points translate with the patch.
    wall = np.stack([rng.uniform(-3, 3, n_wall), rng.uniform(-3, 3, n_wall), np.full(n_wall, WALL_Z)], 1)
    patch0 = np.stack([rng.uniform(-0.85, 0.85, n_patch), rng.uniform(-0.65, 0.65, n_patch), np.full(n_patch, PATCH_Z)], 1)
    xyz_local = np.stack([np.concatenate([wall, patch0 + _patch_offset(t)]) for t in range(num_frames)])
    moving = np.r_[np.zeros(n_wall, bool), np.ones(n_patch, bool)]
    xyz = geo.apply_se3(world_from_local, xyz_local)
    uv = np.empty(xyz.shape[:2] + (2,))
    vis = np.empty(xyz.shape[:2], bool)
    for t in range(num_frames):
        uv[t], z = geo.world_to_pixels(xyz[t], c2w[t], K)
        inside = (z > 0) & (uv[t, :, 0] >= 0) & (uv[t, :, 0] <= w - 1) & (uv[t, :, 1] >= 0) & (uv[t, :, 1] <= h - 1)
        # A wall point is hidden when its ray crosses the patch first.
        cam_pts = geo.apply_se3(geo.invert_se3(local[t]), xyz_local[t])
        d = cam_pts @ local[t, :3, :3].T / cam_pts[:, 2:3]
        o = local[t, :3, 3]
        hit = o + ((PATCH_Z - o[2]) / d[:, 2])[:, None] * d - _patch_offset(t)
        hidden = ~moving & (np.abs(hit[:, 0]) <= PATCH_HALF[0]) & (np.abs(hit[:, 1]) <= PATCH_HALF[1])
        vis[t] = inside & ~hidden
    return FakeScene(K, (h, w), c2w, depth.astype(np.float32), rgb, xyz, vis, uv, moving)


def write_frames_video(path: Path, rgb: np.ndarray, fps: float = 30.0) -> Path:
    """An mp4 (MPEG-4 part 2, as cv2 writes without extra codecs) of RGB frames."""
    h, w = rgb.shape[1:3]
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), fps, (w, h))
    for frame in rgb:
        writer.write(np.ascontiguousarray(frame[..., ::-1]))  # cv2 writes BGR
    writer.release()
    return path


# --------------------------------------------------------------------------- Stereo4D


def stereo4d_intrinsics(hw, hfov_deg: float = 60.0) -> np.ndarray:
    """jaxcam's K for the rectified views, in OpenCV pixel centres (principal point W/2 - 0.5)."""
    h, w = hw
    f = w * 0.5 / np.tan(np.radians(hfov_deg) / 2)
    return np.array([[f, 0, w / 2 - 0.5], [0, f, h / 2 - 0.5], [0, 0, 1.0]])


def ragged_tracks(xyz: np.ndarray, observed: np.ndarray):
    """(T,N,3) + (T,N) observed -> Stereo4D's (lengths, indices, coordinates), per-track blocks."""
    lengths = observed.sum(0).astype(np.int32)
    keep = lengths > 0
    xyz, observed, lengths = xyz[:, keep], observed[:, keep], lengths[keep]
    tracks, frames = np.nonzero(observed.T)  # track-major: one block per track, frames ascending
    return lengths, frames.astype(np.int32), xyz[frames, tracks].astype(np.float32)


def write_stereo4d(root: Path, name: str, scene: FakeScene, split: str | None = None, video: str = "mp4",
                   observed: np.ndarray | None = None, video_frames: int | None = None, **overrides) -> dict:
    """`npz/[<split>/]<name>.npz` + `processed/<name>/<name>-left_rectified.mp4` (or a frames folder)."""
    observed = scene.vis if observed is None else observed
    lengths, indices, coords = ragged_tracks(scene.xyz, observed)
    t = scene.num_frames
    arrays = {
        "name": np.array(name), "video_id": np.array(name.rsplit("_", 1)[0]),
        "timestamps": (130030030 + np.arange(t) * 33367).astype(np.int64),
        "camera2world": scene.c2w[:, :3, :].astype(np.float32),
        "track_lengths": lengths, "track_indices": indices, "track_coordinates": coords,
        "rectified2rig": np.stack([np.eye(3), np.eye(3)]).astype(np.float32),
        "fov_bounds": np.array([-30.0, 30.0, -30.0, 30.0], np.float32),
    }
    arrays.update(overrides)
    arrays = {k: v for k, v in arrays.items() if v is not None}
    npz_dir = root / "npz" / split if split else root / "npz"
    npz_dir.mkdir(parents=True, exist_ok=True)
    np.savez(npz_dir / f"{name}.npz", **arrays)
    out = root / "processed" / name
    out.mkdir(parents=True, exist_ok=True)
    frames = scene.rgb[: video_frames if video_frames is not None else t]
    if video == "mp4":
        write_frames_video(out / f"{name}-left_rectified.mp4", frames)
    elif video == "frames":
        folder = out / f"{name}-left_rectified"
        folder.mkdir(exist_ok=True)
        for i, frame in enumerate(frames):
            write_image(folder / f"{i:05d}.png", frame)
    return arrays


# --------------------------------------------------------------------------- PointOdyssey


PO_PALETTE = np.array([[0, 0, 0], [230, 25, 75], [60, 180, 75]], np.uint8)


def write_pointodyssey(seq_dir: Path, scene: FakeScene, anno_name: str = "anno.npz", with_info: bool = True,
                       drop: tuple = (), **overrides) -> dict:
    """`rgbs/ depths/ masks/ normals/ anno.npz info.npz`; extrinsics world-to-camera, depth uint16."""
    for sub in ("rgbs", "depths", "masks", "normals"):
        (seq_dir / sub).mkdir(parents=True, exist_ok=True)
    h, w = scene.hw
    for t in range(scene.num_frames):
        write_image(seq_dir / "rgbs" / f"rgb_{t:05d}.jpg", scene.rgb[t])
        code = np.clip(np.round(scene.depth[t] / 1000.0 * 65535), 0, 65535).astype(np.uint16)
        write_image(seq_dir / "depths" / f"depth_{t:05d}.png", code)
        near = scene.depth[t] < (WALL_Z + PATCH_Z) / 2
        write_image(seq_dir / "masks" / f"mask_{t:05d}.png", PO_PALETTE[near.astype(int)])
        write_image(seq_dir / "normals" / f"normal_{t:05d}.jpg", np.full((h, w, 3), 128, np.uint8))
    uv = scene.uv.copy()
    behind = ~scene.vis & (np.arange(scene.xyz.shape[1]) % 7 == 0)[None]
    uv[behind] = np.inf  # the release has inf where a point left the view
    anno = {
        "trajs_2d": uv.astype(np.float32), "trajs_3d": scene.xyz.astype(np.float32),
        "visibs": scene.vis.astype(np.float32), "valids": np.ones(scene.vis.shape, np.float32),
        "intrinsics": np.repeat(scene.K[None], scene.num_frames, 0).astype(np.float32),
        "extrinsics": geo.invert_se3(scene.c2w).astype(np.float32),
    }
    anno.update(overrides)
    anno = {k: v for k, v in anno.items() if k not in drop and v is not None}
    np.savez(seq_dir / anno_name, **anno)
    if with_info:
        np.savez(seq_dir / "info.npz", trajs_3d=np.array(anno.get("trajs_3d", np.zeros((0,))).shape))
    return anno


# --------------------------------------------------------------------------- Dynamic Replica

P3D_FLIP = np.diag([-1.0, -1.0, 1.0])


def float16_png_bits(depth: np.ndarray) -> np.ndarray:
    """Dynamic Replica's depth PNG payload: the float16 bits of each value as uint16."""
    return depth.astype(np.float16).view(np.uint16)


def to_pytorch3d(c2w: np.ndarray, K: np.ndarray, hw, fmt: str = "ndc_isotropic") -> dict:
    """OpenCV cam2world + pixel K -> PyTorch3D viewpoint: row-vector world->view (R, T), NDC f/p.

    PyTorch3D: X_cam = X_world @ R + T with +X left, +Y up; its screen space puts pixel centres at
    i + 0.5, hence the half pixel on the principal point."""
    w2c = geo.invert_se3(c2w)
    r_cv, t_cv = w2c[:3, :3], w2c[:3, 3]
    R = (P3D_FLIP @ r_cv).T
    T = P3D_FLIP @ t_cv
    h, w = hw
    half = np.array([w / 2, h / 2])
    s = np.full(2, min(w, h) / 2) if fmt == "ndc_isotropic" else half
    c_screen = K[:2, 2] + 0.5
    return {"R": R.tolist(), "T": T.tolist(), "focal_length": (np.diag(K)[:2] / s).tolist(),
            "principal_point": ((half - c_screen) / s).tolist(), "intrinsics_format": fmt}


def write_dynamic_replica(root: Path, split: str, seq: str, scene: FakeScene, right: FakeScene | None = None,
                          fmt: str = "ndc_isotropic", extra_annotations: list | None = None,
                          traj_override: dict | None = None) -> list[dict]:
    """`<split>/frame_annotations_<split>.jgz` + `<seq>_source_{left,right}/...` + left trajectories."""
    import torch

    split_dir = root / split
    annotations = []
    for cam, sc in (("left", scene), ("right", right if right is not None else scene)):
        view = f"{seq}_source_{cam}"
        for sub in ("images", "depths", "masks"):
            (split_dir / view / sub).mkdir(parents=True, exist_ok=True)
        if cam == "left":
            (split_dir / view / "trajectories").mkdir(exist_ok=True)
        h, w = sc.hw
        for t in range(sc.num_frames):
            img = f"{view}/images/{view}-{t:04d}.png"
            dep = f"{view}/depths/{view}_{t:04d}.geometric.png"
            msk = f"{view}/masks/{view}_{t:04d}.png"
            write_image(split_dir / img, sc.rgb[t])
            write_image(split_dir / dep, float16_png_bits(sc.depth[t]))
            write_image(split_dir / msk, ((sc.depth[t] < (WALL_Z + PATCH_Z) / 2) * 255).astype(np.uint8))
            ann = {"sequence_name": seq, "frame_number": t, "frame_timestamp": t / 30.0, "camera_name": cam,
                   "image": {"path": img, "size": [h, w]},
                   "depth": {"path": dep, "scale_adjustment": 1.0, "mask_path": None},
                   "mask": {"path": msk, "mass": 1.0},
                   "viewpoint": to_pytorch3d(sc.c2w[t], sc.K, sc.hw, fmt), "meta": {}}
            if cam == "left":
                traj = f"{view}/trajectories/{t:06d}.pth"
                ann["trajectories"] = {"path": traj}
                uv, z = geo.world_to_pixels(sc.xyz[t], sc.c2w[t], sc.K)
                payload = {"traj_3d_world": torch.from_numpy(sc.xyz[t].astype(np.float32)),
                           "traj_2d": torch.from_numpy(np.concatenate([uv, z[:, None]], 1).astype(np.float32)),
                           "verts_inds_vis": torch.from_numpy(sc.vis[t]),
                           "instances": torch.from_numpy(sc.moving.astype(np.int64)),
                           "img": torch.from_numpy(sc.rgb[t])}
                if traj_override and t in traj_override:
                    payload = traj_override[t](payload)
                torch.save(payload, split_dir / traj)
            annotations.append(ann)
    annotations += extra_annotations or []
    path = split_dir / f"frame_annotations_{split}.jgz"
    old = json.loads(gzip.open(path, "rt").read()) if path.exists() else []
    with gzip.open(path, "wt", encoding="utf8") as f:
        json.dump(old + annotations, f)
    return annotations


# --------------------------------------------------------------------------- MCAP (Foxglove schemas)

_FOXGLOVE_FIELDS = {  # the subset of foxglove/*.proto the reader uses, with the real field numbers
    "Vector3": [("x", 1, "double"), ("y", 2, "double"), ("z", 3, "double")],
    "Quaternion": [("x", 1, "double"), ("y", 2, "double"), ("z", 3, "double"), ("w", 4, "double")],
    "CompressedImage": [("timestamp", 1, ".google.protobuf.Timestamp"), ("data", 2, "bytes"), ("format", 3, "string"),
                        ("frame_id", 4, "string")],
    "RawImage": [("timestamp", 1, ".google.protobuf.Timestamp"), ("width", 2, "fixed32"), ("height", 3, "fixed32"),
                 ("encoding", 4, "string"), ("step", 5, "fixed32"), ("data", 6, "bytes"), ("frame_id", 7, "string")],
    "CameraCalibration": [("timestamp", 1, ".google.protobuf.Timestamp"), ("width", 2, "fixed32"),
                          ("height", 3, "fixed32"), ("distortion_model", 4, "string"), ("D", 5, "double*"),
                          ("K", 6, "double*"), ("R", 7, "double*"), ("P", 8, "double*"), ("frame_id", 9, "string")],
    "FrameTransform": [("timestamp", 1, ".google.protobuf.Timestamp"), ("parent_frame_id", 2, "string"),
                       ("child_frame_id", 3, "string"), ("translation", 4, ".foxglove.Vector3"),
                       ("rotation", 5, ".foxglove.Quaternion")],
}


def foxglove_protobuf():
    """(FileDescriptorSet bytes, {name: message class}) for the Foxglove messages above."""
    from google.protobuf import descriptor_pb2, descriptor_pool, message_factory, timestamp_pb2

    F = descriptor_pb2.FieldDescriptorProto
    scalar = {"double": F.TYPE_DOUBLE, "bytes": F.TYPE_BYTES, "string": F.TYPE_STRING, "fixed32": F.TYPE_FIXED32}
    ts = descriptor_pb2.FileDescriptorProto()
    timestamp_pb2.DESCRIPTOR.CopyToProto(ts)
    fox = descriptor_pb2.FileDescriptorProto(name="foxglove/messages.proto", package="foxglove", syntax="proto3",
                                             dependency=[ts.name])
    for name, spec in _FOXGLOVE_FIELDS.items():
        m = fox.message_type.add(name=name)
        for fname, number, ftype in spec:
            f = m.field.add(name=fname, number=number)
            repeated = ftype.endswith("*")
            ftype = ftype.rstrip("*")
            f.label = F.LABEL_REPEATED if repeated else F.LABEL_OPTIONAL
            if ftype.startswith("."):
                f.type, f.type_name = F.TYPE_MESSAGE, ftype
            else:
                f.type = scalar[ftype]
    fds = descriptor_pb2.FileDescriptorSet(file=[fox, ts])  # dependency after its user: readers must cope
    pool = descriptor_pool.DescriptorPool()
    pool.Add(ts)
    pool.Add(fox)
    classes = {n: message_factory.GetMessageClass(pool.FindMessageTypeByName(f"foxglove.{n}")) for n in _FOXGLOVE_FIELDS}
    return fds.SerializeToString(), classes


def write_mcap(path: Path, scene: FakeScene, encoding: str = "protobuf", depth: bool = True, calibration: bool = True,
               poses: bool = True, pose_jitter_ns: int = 3_000_000, camera_frame: str = "cam_optical",
               extra_images: int = 0) -> Path:
    """A recording: PNG CompressedImage, CameraCalibration, world->camera FrameTransform (x,y,z,w
    quaternion = pose of the camera in the world), RawImage 16UC1 depth in millimetres."""
    from mcap.writer import Writer

    fds, cls = foxglove_protobuf()
    period = 33_333_333
    t0 = 1_700_000_000_000_000_000
    h, w = scene.hw
    with open(path, "wb") as f:
        writer = Writer(f)
        writer.start()
        channels = {}
        for topic, name in (("/camera/image", "CompressedImage"), ("/camera/calibration", "CameraCalibration"),
                            ("/tf", "FrameTransform"), ("/camera/depth", "RawImage")):
            if encoding == "protobuf":
                sid = writer.register_schema(f"foxglove.{name}", "protobuf", fds)
            else:
                sid = writer.register_schema(f"foxglove.{name}", "jsonschema", b"{}")
            channels[topic] = writer.register_channel(topic, encoding, sid)

        def emit(topic, name, fields, stamp):
            if encoding == "protobuf":
                msg = cls[name]()
                for k, v in fields.items():
                    if k == "timestamp":
                        msg.timestamp.seconds, msg.timestamp.nanos = divmod(v, 1_000_000_000)
                    elif isinstance(v, dict):
                        for kk, vv in v.items():
                            setattr(getattr(msg, k), kk, vv)
                    elif isinstance(v, list):
                        getattr(msg, k).extend(v)
                    else:
                        setattr(msg, k, v)
                data = msg.SerializeToString()
            else:
                plain = {k: (base64.b64encode(v).decode() if isinstance(v, bytes) else v) for k, v in fields.items()}
                if "timestamp" in plain:
                    plain["timestamp"] = dict(zip(("sec", "nsec"), divmod(plain["timestamp"], 1_000_000_000)))
                data = json.dumps(plain).encode()
            writer.add_message(channels[topic], log_time=stamp, data=data, publish_time=stamp)

        if calibration:
            emit("/camera/calibration", "CameraCalibration",
                 {"timestamp": t0, "frame_id": camera_frame, "width": w, "height": h, "distortion_model": "plumb_bob",
                  "D": [0.0] * 5, "K": scene.K.reshape(-1).tolist(), "R": np.eye(3).reshape(-1).tolist(),
                  "P": np.c_[scene.K, np.zeros(3)].reshape(-1).tolist()}, t0)
        for t in range(scene.num_frames + extra_images):
            stamp = t0 + t * period
            src = min(t, scene.num_frames - 1)
            png = cv2.imencode(".png", np.ascontiguousarray(scene.rgb[src][..., ::-1]))[1].tobytes()
            emit("/camera/image", "CompressedImage", {"timestamp": stamp, "frame_id": camera_frame, "format": "png",
                                                      "data": png}, stamp)
            if poses and t < scene.num_frames:
                quat = geo.Rotation.from_matrix(scene.c2w[t, :3, :3]).as_quat()  # x, y, z, w
                emit("/tf", "FrameTransform",
                     {"timestamp": stamp + pose_jitter_ns, "parent_frame_id": "world", "child_frame_id": camera_frame,
                      "translation": dict(zip("xyz", scene.c2w[t, :3, 3].tolist())),
                      "rotation": dict(zip("xyzw", quat.tolist()))}, stamp + pose_jitter_ns)
                emit("/tf", "FrameTransform",  # an unrelated edge of the tree, to be ignored
                     {"timestamp": stamp, "parent_frame_id": "world", "child_frame_id": "base_link",
                      "translation": {"x": 9.0}, "rotation": {"w": 1.0}}, stamp)
            if depth and t < scene.num_frames:
                mm = np.round(scene.depth[src] * 1000).astype("<u2")
                emit("/camera/depth", "RawImage", {"timestamp": stamp, "frame_id": camera_frame, "width": w,
                                                   "height": h, "encoding": "16UC1", "step": 2 * w,
                                                   "data": mm.tobytes()}, stamp)
        writer.finish()
    return path
