"""Writers of a miniature DA3-BENCH release in its own layouts and bytes (pose mode).

Each ``write_<subset>(root, scene, w2c)`` writes the frames' images (tiny PNG/JPEG stand-ins: DA3
only checks that they exist before scoring) and the cameras in that dataset's format, and returns
the w2c extrinsics in the order DA3's ``get_data`` yields them.
"""

from __future__ import annotations

import struct
from pathlib import Path

import cv2
import numpy as np
from scipy.spatial.transform import Rotation


def random_w2c(n: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    e = np.tile(np.eye(4), (n, 1, 1))
    e[:, :3, :3] = Rotation.random(n, random_state=seed).as_matrix()
    e[:, :3, 3] = rng.normal(size=(n, 3))
    return e


def _img(path: Path) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    ok = cv2.imwrite(str(path), np.full((4, 6, 3), 128, np.uint8))
    assert ok


def _quat_wxyz(r: np.ndarray) -> list[float]:
    x, y, z, w = Rotation.from_matrix(r).as_quat()
    return [w, x, y, z]


def write_hiroom(root: Path, scene: str, w2c: np.ndarray, extra_image_without_pose: bool = True) -> np.ndarray:
    d = Path(root) / "hiroom/data" / scene
    lst = Path(root) / "hiroom/selected_scene_list_val.txt"
    lst.parent.mkdir(parents=True, exist_ok=True)
    lst.write_text((lst.read_text() if lst.exists() else "") + scene + "\n")
    for i, e in enumerate(w2c):
        _img(d / "image" / f"{i:04d}.png")
        (d / "pose").mkdir(parents=True, exist_ok=True)
        np.save(d / "pose" / f"{i:04d}.npy", e.astype(np.float32))
    if extra_image_without_pose:
        _img(d / "image" / "9999.png")  # no pose: DA3 skips it
    np.save(d / "cam_K.npy", np.eye(3, dtype=np.float32))
    return w2c.astype(np.float32).astype(np.float64)


def write_eth3d(root: Path, scene: str, w2c: np.ndarray, numbers: list[int]) -> np.ndarray:
    """COLMAP text as ETH3D ships it: 4 header lines, a pose line and a 2D-points line per image."""
    d = Path(root) / "eth3d" / scene
    lines = ["# Image list with two lines of data per image:\n",
             "#   IMAGE_ID, QW, QX, QY, QZ, TX, TY, TZ, CAMERA_ID, NAME\n",
             "#   POINTS2D[] as (X, Y, POINT3D_ID)\n",
             f"# Number of images: {len(w2c)}, mean observations per image: 1\n"]
    for i, (e, num) in enumerate(zip(w2c, numbers)):
        name = f"dslr_images/DSC_{num:04d}.JPG"
        q, t = _quat_wxyz(e[:3, :3]), e[:3, 3]
        lines.append(" ".join(str(v) for v in [i + 1, *q, *t, 0, name]) + "\n")
        lines.append("10.5 20.5 -1\n")
        _img(d / "images" / name)
    (d / "dslr_calibration_jpg").mkdir(parents=True, exist_ok=True)
    (d / "dslr_calibration_jpg/images.txt").write_text("".join(lines))
    (d / "dslr_calibration_jpg/cameras.txt").write_text(
        "# Camera list with one line of data per camera:\n#   CAMERA_ID, MODEL, WIDTH, HEIGHT, PARAMS[]\n"
        "# Number of cameras: 1\n0 PINHOLE 6 4 3.0 3.0 3.0 2.0\n")
    return w2c


def write_dtu64(root: Path, scene: str, w2c: np.ndarray) -> np.ndarray:
    """``<scene>/image/%08d.png`` and MVSNet-style ``Cameras/%08d_cam.txt``; returns DA3's order
    (the 34th view first when there are more than 33)."""
    root = Path(root)
    for i, e in enumerate(w2c):
        _img(root / "dtu64" / scene / "image" / f"{i:08d}.png")
        cam = root / "dtu64/Cameras" / f"{i:08d}_cam.txt"
        cam.parent.mkdir(parents=True, exist_ok=True)
        rows = "\n".join(" ".join(f"{v:.17g}" for v in r) for r in e)
        cam.write_text(f"extrinsic\n{rows}\n\nintrinsic\n361.5 0.0 82.9\n0.0 360.3 66.4\n0.0 0.0 1.0\n\n425 2.5\n")
    order = [33] + list(range(33)) + list(range(34, len(w2c))) if len(w2c) > 33 else list(range(len(w2c)))
    return w2c[order]


def write_7scenes(root: Path, scene: str, w2c: np.ndarray) -> np.ndarray:
    d = Path(root) / "7scenes/7Scenes" / scene / ("seq-02" if scene == "stairs" else "seq-01")
    for i, e in enumerate(w2c):
        _img(d / f"frame-{i:06d}.color.png")
        np.savetxt(d / f"frame-{i:06d}.pose.txt", np.linalg.inv(e), fmt="%.17g", delimiter="\t")
    return w2c


def write_colmap_images_bin(path: Path, entries: list[tuple[str, np.ndarray]]) -> None:
    """COLMAP's ``images.bin``: uint64 count; per image int32 id, 4+3 doubles (qw qx qy qz, t),
    int32 camera id, the NUL-terminated name, uint64 #points2D, then (x, y, point3D id) each."""
    out = [struct.pack("<Q", len(entries))]
    for i, (name, e) in enumerate(entries):
        out.append(struct.pack("<i7di", i + 1, *_quat_wxyz(e[:3, :3]), *e[:3, 3], 1))
        out.append(name.encode() + b"\0")
        out.append(struct.pack("<Q", 2) + struct.pack("<ddq", 1.0, 2.0, -1) + struct.pack("<ddq", 3.0, 4.0, 7))
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(b"".join(out))


def write_scannetpp(root: Path, scene: str, w2c: np.ndarray, dslr: np.ndarray | None = None) -> np.ndarray:
    d = Path(root) / "scannetpp" / scene / "merge_dslr_iphone"
    names = [f"iphone/frame_{i * 10:06d}.jpg" for i in range(len(w2c))]
    entries = list(zip(names, w2c))[::-1]  # stored out of order: DA3 sorts the names
    if dslr is not None:
        entries.append(("dslr/DSC00001.JPG", dslr))  # not an iPhone frame: DA3 drops it
        _img(d / "images" / "dslr/DSC00001.JPG")
    for n in names:
        _img(d / "images" / n)
    write_colmap_images_bin(d / "colmap/sparse_render_rgb/images.bin", entries)
    return w2c


# ---- reconstruction ground truth (DA3-BENCH's own files: uint16 PNG depth, aliasing masks, PLY)


def write_png16(path: Path, a: np.ndarray) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    assert cv2.imwrite(str(path), np.asarray(a, np.uint16))


def write_image(path: Path, h: int, w: int) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    assert cv2.imwrite(str(path), np.full((h, w, 3), 128, np.uint8))


def write_hiroom_recon(root: Path, scene: str, gt_depth: list[np.ndarray], alias: dict[int, np.ndarray] | None = None):
    """HiRoom's per-frame GT depth (uint16, 65535 = 100 m) and aliasing masks, images of the depth's
    size, for frames 0000..; (poses: :func:`write_hiroom`)."""
    d = Path(root) / "hiroom/data" / scene
    for i, dep in enumerate(gt_depth):
        write_image(d / "image" / f"{i:04d}.png", *dep.shape)
        write_png16(d / "depth" / f"{i:04d}.png", np.round(dep / 100.0 * 65535.0))
        if alias and i in alias:
            write_png16(d / "aliasing_mask" / f"{i:04d}.png", alias[i].astype(np.uint16) * 255)


def write_7scenes_recon(root: Path, scene: str, gt_depth: list[np.ndarray]):
    """7Scenes' per-frame depth (uint16 mm, 65535 invalid) and colour images of that size."""
    d = Path(root) / "7scenes/7Scenes" / scene / ("seq-02" if scene == "stairs" else "seq-01")
    for i, dep in enumerate(gt_depth):
        write_image(d / f"frame-{i:06d}.color.png", *dep.shape)
        write_png16(d / f"frame-{i:06d}.depth.png", np.where(dep > 0, np.round(dep * 1000.0), 65535))


def write_colmap_cameras_bin(path: Path, cameras: list[tuple[int, int, int, int, list[float]]]) -> None:
    """COLMAP's ``cameras.bin``: uint64 count; per camera int32 id, int32 model id, uint64 width,
    uint64 height, then the model's parameters as doubles (OPENCV = 4: fx fy cx cy k1 k2 p1 p2)."""
    out = [struct.pack("<Q", len(cameras))]
    for cid, model, w, h, params in cameras:
        out.append(struct.pack("<iiQQ", cid, model, w, h) + struct.pack(f"<{len(params)}d", *params))
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(b"".join(out))
