"""Writers of miniature WorldTrack release files, in the bytes St4RTrack's builders write.

``data/construct_po_bench.py`` / ``construct_ds_bench.py`` (St4RTrack): ``np.savez_compressed``
of a list of PIL-encoded JPEG bytes (``images_jpeg_bytes``), ``tracks_XYZ`` (T, N, 3) camera
frame, ``fx_fy_cx_cy`` (4,), ``visibility`` (T, N), ``depth_map`` (T, H, W) float32 and
``extrinsics_w2c`` (T, 4, 4). The TAPVid-3D PStudio files (``adt_mini``/``pstudio_mini``) carry
``queries_xyt`` and, for PStudio, no extrinsics.
"""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np
from PIL import Image


def rot_z(deg: float) -> np.ndarray:
    a = np.radians(deg)
    return np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1.0]])


def jpeg_frames(t: int, hw=(24, 32)) -> list[bytes]:
    out = []
    for i in range(t):
        img = np.full((*hw, 3), 10 * i % 255, np.uint8)
        with io.BytesIO() as buf:
            Image.fromarray(img).save(buf, format="JPEG")
            out.append(buf.getvalue())
    return out


def make_scene(t=6, n=8, hw=(24, 32), moving=(0, 1, 2), seed=0, camera_motion=True, pixels=None):
    """World tracks (t, n, 3) in the frame-0 camera, per-frame w2c in a file world, intrinsics.

    Tracks in ``moving`` translate 0.02 m per frame (path > 0.01 m: dynamic), the rest are static.
    ``pixels`` (n, 2) fixes the frame-0 pixels (u, v). Returns dict(world, w2c_file, cam, intr, vis).
    """
    rng = np.random.default_rng(seed)
    h, w = hw
    intr = np.array([30.0, 30.0, w / 2, h / 2])
    z = rng.uniform(2.0, 4.0, n)
    u, v = rng.uniform(2, w - 2, n), rng.uniform(2, h - 2, n)
    if pixels is not None:
        u, v = np.asarray(pixels, float).T
    p0 = np.stack([(u - intr[2]) / intr[0] * z, (v - intr[3]) / intr[1] * z, z], -1)
    world = np.repeat(p0[None], t, axis=0)
    for i in (m for m in moving if m < n):
        world[:, i] += np.arange(t)[:, None] * [0.02, 0.0, 0.0]
    w2c = np.tile(np.eye(4), (t, 1, 1))  # cameras relative to the frame-0 camera
    if camera_motion:
        for i in range(1, t):
            w2c[i, :3, :3] = rot_z(2.0 * i)
            w2c[i, :3, 3] = [0.05 * i, 0.0, 0.01 * i]
    base = np.eye(4)
    base[:3, :3] = rot_z(30.0)
    base[:3, 3] = [3.0, -1.0, 0.5]  # the file's world frame is not the frame-0 camera
    cam = np.einsum("tij,tnj->tni", w2c[:, :3, :3], world) + w2c[:, None, :3, 3]
    vis = np.ones((t, n), bool)
    return {"world": world, "w2c_file": w2c @ base, "cam": cam, "intr": intr, "vis": vis, "hw": hw}


def write_release_file(path, scene, extrinsics=True, depth=True, queries=False):
    """One sequence ``.npz`` as St4RTrack's PO/DS builders write it (PStudio: ``extrinsics=False``)."""
    t, n = scene["vis"].shape
    arrays = {
        "images_jpeg_bytes": jpeg_frames(t, scene["hw"]),
        "tracks_XYZ": scene["cam"],
        "fx_fy_cx_cy": list(scene["intr"]),
        "visibility": scene["vis"],
    }
    if depth:
        arrays["depth_map"] = np.ones((t, *scene["hw"]), np.float32)
    if extrinsics:
        arrays["extrinsics_w2c"] = list(scene["w2c_file"])
    if queries:
        arrays["queries_xyt"] = np.zeros((n, 3))
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(path, **arrays)
    return Path(path)


def dense_oracle(scene, pred_hw, world=None, fill=0.0):
    """A dense (t, H, W, 3) frame-0 pointmap track whose query pixels hold ``world`` tracks."""
    world = scene["world"] if world is None else world
    t = world.shape[0]
    h, w = scene["hw"]
    hp, wp = pred_hw
    dense = np.full((t, hp, wp, 3), fill, np.float32 if world.dtype == np.float32 else np.float64)
    x0 = scene["cam"][0]
    fx, fy, cx, cy = scene["intr"]
    u = (x0[:, 0] / (x0[:, 2] + 1e-8) * fx + cx) * wp / w
    v = (x0[:, 1] / (x0[:, 2] + 1e-8) * fy + cy) * hp / h
    for i in range(world.shape[1]):
        if 0 <= u[i] < wp and 0 <= v[i] < hp and scene["vis"][0, i]:
            dense[:, int(v[i]), int(u[i])] = world[:, i]
    return dense
