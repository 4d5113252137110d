"""The shard sample contract (design.md, contract 1), schema version 1: encode, decode, read.

This is the only module that knows member names. One WebDataset sample = one window of
consecutive frames of one scene:

| member                      | content                                                          |
|-----------------------------|------------------------------------------------------------------|
| `meta.json`                 | schema_version, dataset, scene_id, split, frame_indices, height, width, scale_factor, world_from_source, motion, pixel_map, depth_encoding, ... |
| `rgb.NNN.jpg`               | RGB uint8 frame NNN (JPEG, quality in meta)                      |
| `depth.NNN.png`             | planar depth of frame NNN, 16-bit log code (see below), 0 = invalid |
| `intrinsics.npy`            | (S,3,3) float32, pixels, OpenCV pixel centres                    |
| `cam2world.npy`             | (S,4,4) float32, world = first camera                            |
| `instance_map.png`          | dense_rigid: (H,W) uint16 frame-0 instance ids, 0 = static background |
| `instance_se3.npy`          | dense_rigid: (S,K+1,4,4) float32, frame-0 points -> frame t, sample world; [:,0] = I |
| `track_uv.npy`              | sparse_tracks: (N,2) float32 frame-0 pixel (u, v)                |
| `track_xyz.npy`             | sparse_tracks: (S,N,3) float32 world positions                   |
| `track_valid.npy`, `track_vis.npy` | sparse_tracks: (S,N) bool                                 |

Depth code: `c = 1 + round((ln z - ln z_min) / (ln z_max - ln z_min) * 65534)` with the sample's
`meta["depth_encoding"]` = {z_min, z_max}; 0 = invalid. The relative error is at most
ln(z_max/z_min) / 131068, i.e. below 1e-4 for any depth range up to 1:5e5, and log depth is smooth on
surfaces, so PNG's predictors compress it well. Arrays are `.npy` without pickling.
"""
from __future__ import annotations

import io
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Iterable, Iterator

import cv2
import numpy as np

from common.geometry import apply_se3, unproject
from common.image_files import ImageReadError, decode_image, encode_image

SCHEMA_VERSION = 1
MOTION_KINDS = ("dense_rigid", "sparse_tracks", "none")
DEPTH_CODE_MAX = 65535


class SchemaError(ValueError):
    """A shard sample does not follow the schema this code reads."""


@dataclass
class Sample:
    """One decoded window. Arrays follow design.md's conventions."""

    key: str
    meta: dict
    rgb: np.ndarray  # (S,H,W,3) uint8
    depth: np.ndarray  # (S,H,W) float32, planar z, 0 = invalid
    intrinsics: np.ndarray  # (S,3,3)
    cam2world: np.ndarray  # (S,4,4)
    instance_map: np.ndarray | None = None  # (H,W) int
    instance_se3: np.ndarray | None = None  # (S,K+1,4,4)
    tracks: dict[str, np.ndarray] = field(default_factory=dict)  # track_uv/xyz/valid/vis

    def as_dict(self) -> dict:
        out = {"__key__": self.key, "meta": self.meta, "rgb": self.rgb, "depth": self.depth,
               "intrinsics": self.intrinsics, "cam2world": self.cam2world}
        if self.instance_map is not None:
            out["instance_map"] = self.instance_map
            out["instance_se3"] = self.instance_se3
        out.update(self.tracks)
        return out


# --------------------------------------------------------------------------- depth code


def encode_depth(depth: np.ndarray) -> tuple[list[bytes], dict]:
    """(S,H,W) planar depth -> per-frame 16-bit PNG bytes and the encoding parameters."""
    valid = depth > 0
    if not valid.any():
        params = {"kind": "log16", "z_min": 1.0, "z_max": 1.0}
        return [encode_image(np.zeros(d.shape, np.uint16), ".png") for d in depth], params
    z_min, z_max = float(depth[valid].min()), float(depth[valid].max())
    span = max(np.log(z_max) - np.log(z_min), 1e-12)
    codes = np.zeros(depth.shape, np.uint16)
    codes[valid] = 1 + np.round((np.log(depth[valid]) - np.log(z_min)) / span * (DEPTH_CODE_MAX - 1))
    return [encode_image(c, ".png") for c in codes], {"kind": "log16", "z_min": z_min, "z_max": z_max}


def depth_lut(params: dict) -> np.ndarray:
    """The (65536,) float32 table code -> depth of one sample's log16 encoding (entry 0 = 0, invalid).

    Each entry is computed with exactly the float32 expression that `decode_depth` always used,
    `exp(ln z_min + (c - 1) * step)`, so `depth_lut(p)[codes]` is bit for bit the old decode of every
    pixel; a lookup of 65 536 entries replaces an `exp` per pixel, and the codes can be cropped or
    resampled (nearest) before they become float32."""
    if params.get("kind") != "log16":
        raise SchemaError(f"unknown depth encoding {params.get('kind')!r}")
    log_min = np.float32(np.log(params["z_min"]))
    step = np.float32((np.log(params["z_max"]) - np.log(params["z_min"])) / (DEPTH_CODE_MAX - 1))
    lut = np.exp(log_min + (np.arange(DEPTH_CODE_MAX + 1, dtype=np.float32) - 1) * step)
    lut[0] = 0.0
    return lut


def decode_depth_codes(data: bytes, what: str = "depth") -> np.ndarray:
    """One `depth.NNN.png` -> its (H,W) uint16 codes (0 = invalid)."""
    codes = decode_image(data, what)
    if codes.ndim != 2 or codes.dtype not in (np.uint16, np.uint8):
        raise SchemaError(f"{what}: depth codes must be a single-channel 16-bit PNG, got {codes.dtype} {codes.shape}")
    return codes


def decode_depth(frames: list[bytes], params: dict) -> np.ndarray:
    """Per-frame PNG codes -> (S,H,W) float32 depth. float32 is exact enough: its rounding
    (6e-8 relative) is far below the code's step (< 1e-4). Decoded through `depth_lut`."""
    lut = depth_lut(params)
    return lut[np.stack([decode_depth_codes(f) for f in frames])]


_IMREAD_RGB = getattr(cv2, "IMREAD_COLOR_RGB", None)


def decode_rgb(data: bytes, what: str = "rgb") -> np.ndarray:
    """One `rgb.NNN.jpg` -> (H,W,3) uint8 RGB: the pixels of `image_files.decode_image`, but decoded
    by libjpeg straight into RGB order (OpenCV >= 4.10) instead of BGR followed by a channel-swap
    copy, which cost as much again as the decode (1.2 ms at 518x518)."""
    if _IMREAD_RGB is None:
        image = decode_image(data, what)
    else:
        image = cv2.imdecode(np.frombuffer(data, np.uint8), _IMREAD_RGB | cv2.IMREAD_IGNORE_ORIENTATION)
        if image is None:
            raise ImageReadError(f"{what}: cannot be decoded (truncated or not an image)")
    if image.ndim != 3 or image.shape[2] != 3 or image.dtype != np.uint8:
        raise SchemaError(f"{what}: expected an 8-bit RGB JPEG, got {image.dtype} {image.shape}")
    return image


# --------------------------------------------------------------------------- encode / decode


def _npy(array: np.ndarray) -> bytes:
    buf = io.BytesIO()
    np.save(buf, np.ascontiguousarray(array), allow_pickle=False)
    return buf.getvalue()


def _from_npy(data: bytes) -> np.ndarray:
    return np.load(io.BytesIO(data), allow_pickle=False)


def validate(sample: Sample) -> None:
    """Check shapes and the contract's invariants before a sample is written."""
    s, h, w, _ = sample.rgb.shape
    meta = sample.meta
    if "." in sample.key:
        raise SchemaError(f"key {sample.key!r} contains a dot (WebDataset splits keys at the first dot)")
    if sample.rgb.dtype != np.uint8:
        raise SchemaError(f"rgb must be uint8, got {sample.rgb.dtype}")
    expect = {"depth": (s, h, w), "intrinsics": (s, 3, 3), "cam2world": (s, 4, 4)}
    for name, shape in expect.items():
        if getattr(sample, name).shape != shape:
            raise SchemaError(f"{name} has shape {getattr(sample, name).shape}, expected {shape}")
    if not np.isfinite(sample.depth).all() or (sample.depth < 0).any():
        raise SchemaError("depth must be finite and non-negative (0 = invalid)")
    if meta.get("motion") not in MOTION_KINDS:
        raise SchemaError(f"meta.motion must be one of {MOTION_KINDS}, got {meta.get('motion')!r}")
    if meta["motion"] == "dense_rigid":
        if sample.instance_map is None or sample.instance_map.shape != (h, w):
            raise SchemaError("dense_rigid samples need an (H,W) instance_map")
        k1 = sample.instance_se3.shape[1]
        if sample.instance_se3.shape != (s, k1, 4, 4) or sample.instance_map.max() >= k1:
            raise SchemaError("instance_se3 must be (S,K+1,4,4) with an entry for every instance id")
    if meta["motion"] == "sparse_tracks":
        n = sample.tracks["track_uv"].shape[0]
        want = {"track_uv": (n, 2), "track_xyz": (s, n, 3), "track_valid": (s, n), "track_vis": (s, n)}
        for name, shape in want.items():
            if sample.tracks.get(name) is None or sample.tracks[name].shape != shape:
                raise SchemaError(f"{name} must have shape {shape}")


def encode_sample(sample: Sample, jpeg_quality: int) -> dict[str, bytes]:
    """Sample -> {member name: bytes} for a WebDataset TarWriter (plus `__key__`)."""
    validate(sample)
    depth_pngs, depth_params = encode_depth(sample.depth)
    meta = dict(sample.meta, schema_version=SCHEMA_VERSION, depth_encoding=depth_params,
                num_frames=int(sample.rgb.shape[0]), height=int(sample.rgb.shape[1]),
                width=int(sample.rgb.shape[2]), jpeg_quality=jpeg_quality)
    out: dict[str, bytes] = {"__key__": sample.key, "meta.json": json.dumps(meta, sort_keys=True).encode()}
    for t, (frame, depth_png) in enumerate(zip(sample.rgb, depth_pngs)):
        out[f"rgb.{t:03d}.jpg"] = encode_image(frame, ".jpg", quality=jpeg_quality)
        out[f"depth.{t:03d}.png"] = depth_png
    out["intrinsics.npy"] = _npy(sample.intrinsics.astype(np.float32))
    out["cam2world.npy"] = _npy(sample.cam2world.astype(np.float32))
    if sample.instance_map is not None:
        out["instance_map.png"] = encode_image(sample.instance_map.astype(np.uint16), ".png")
        out["instance_se3.npy"] = _npy(sample.instance_se3.astype(np.float32))
    for name in ("track_uv", "track_xyz"):
        if name in sample.tracks:
            out[f"{name}.npy"] = _npy(sample.tracks[name].astype(np.float32))
    for name in ("track_valid", "track_vis"):
        if name in sample.tracks:
            out[f"{name}.npy"] = _npy(sample.tracks[name].astype(bool))
    return out


def decode_meta(raw: dict) -> dict:
    """The checked meta.json of an undecoded sample (cheap: no image is decoded)."""
    key = raw.get("__key__", "?")
    if "meta.json" not in raw:
        raise SchemaError(f"sample {key}: no meta.json")
    meta = json.loads(raw["meta.json"])
    version = meta.get("schema_version")
    if version != SCHEMA_VERSION:
        raise SchemaError(f"sample {key}: schema version {version}, this code reads {SCHEMA_VERSION}")
    return meta


def decode_sample(raw: dict, frames: Iterable[int] | None = None, pixels: bool = True) -> dict:
    """{member name: bytes} (as WebDataset yields it) -> the decoded sample dict of the public API.

    `frames` (window frame indices, in the order wanted) decodes only those frames: every per-frame
    array is taken at them, and `meta["frame_indices"]` follows. The world, the instance map and
    the sparse tracks' frame-0 pixels stay those of the window's first frame; a caller that
    starts elsewhere re-anchors (train/clips.py does).

    `pixels=False` leaves out `rgb` and `depth` (for a caller that decodes those frame by frame
    itself with `decode_rgb` / `decode_depth_codes` + `depth_lut`, as the training loader does).
    """
    key = raw.get("__key__", "?")
    meta = decode_meta(raw)
    s = meta["num_frames"]
    idx = np.arange(s) if frames is None else np.asarray(list(frames), dtype=np.int64)
    if idx.size == 0 or idx.min() < 0 or idx.max() >= s:
        raise ValueError(f"sample {key}: frames {idx.tolist()} outside 0..{s - 1}")
    pix = {}
    try:
        if pixels:
            pix["rgb"] = np.stack([decode_rgb(raw[f"rgb.{t:03d}.jpg"], f"{key} rgb {t}") for t in idx])
            pix["depth"] = decode_depth([raw[f"depth.{t:03d}.png"] for t in idx], meta["depth_encoding"])
        intrinsics, cam2world = _from_npy(raw["intrinsics.npy"]), _from_npy(raw["cam2world.npy"])
    except KeyError as exc:
        raise SchemaError(f"sample {key}: missing member {exc.args[0]}") from exc
    if frames is not None:
        meta = dict(meta, frame_indices=[meta["frame_indices"][t] for t in idx], num_frames=int(idx.size))
    out = {"__key__": key, "meta": meta, **pix, "intrinsics": intrinsics[idx], "cam2world": cam2world[idx]}
    if "instance_map.png" in raw:
        out["instance_map"] = decode_image(raw["instance_map.png"], f"{key} instance_map").astype(np.int64)
        out["instance_se3"] = _from_npy(raw["instance_se3.npy"])[idx]
    for name in ("track_uv", "track_xyz", "track_valid", "track_vis"):
        if f"{name}.npy" in raw:
            array = _from_npy(raw[f"{name}.npy"])
            out[name] = array if name == "track_uv" else array[idx]
    return out


# --------------------------------------------------------------------------- reading shards


def shard_paths(path_or_paths: str | Path | Iterable[str | Path]) -> list[str]:
    """Expand a shard, a folder (searched recursively for .tar) or a list of either."""
    items = [path_or_paths] if isinstance(path_or_paths, (str, Path)) else list(path_or_paths)
    out: list[str] = []
    for item in items:
        p = Path(item)
        if p.is_dir():
            out.extend(str(x) for x in sorted(p.rglob("*.tar")))
        else:
            out.append(str(item))
    return out


def _shard_files(urls: Iterable[str], handler: Callable[[Exception], bool]) -> Iterator[dict]:
    """The tar members of each shard in turn, each shard followed by webdataset's end marker. A
    shard's file is closed once read, or when the iteration is dropped inside it (webdataset's own
    opener leaves both to the garbage collector: an "unclosed file" per shard)."""
    from webdataset.gopen import gopen
    from webdataset.tariterators import tar_file_expander

    for url in urls:
        try:
            stream = gopen(url)
        except Exception as exn:  # noqa: BLE001 - the handler reports it, or re-raises
            exn.args = exn.args + (url,)
            if handler(exn):
                continue
            raise
        try:
            yield from tar_file_expander([{"url": url, "stream": stream}], handler=handler)
        finally:
            stream.close()


def tar_samples(urls: Iterable[str], handler: Callable[[Exception], bool] | None = None) -> Iterator[dict]:
    """Undecoded samples ({"__key__", "__url__", member: bytes}) of the shards at `urls` (paths or
    webdataset URLs; any iterable, endless too), in order. `handler(exn)` returns True to skip
    unreadable data; by default errors are raised."""
    from webdataset.handlers import reraise_exception
    from webdataset.tariterators import group_by_keys

    handler = handler or reraise_exception
    return group_by_keys(_shard_files(urls, handler), handler=handler)


def iter_raw_samples(path_or_paths) -> Iterator[dict]:
    """Undecoded samples ({member: bytes}) of the given shards, in order."""
    for raw in tar_samples(shard_paths(path_or_paths)):
        yield {k: v for k, v in raw.items() if k != "__url__" and k != "__local_path__"}


def iter_samples(path_or_paths) -> Iterator[dict]:
    """Decoded samples (dicts with meta, rgb, depth, intrinsics, cam2world, ...) of shards or folders."""
    for raw in iter_raw_samples(path_or_paths):
        yield decode_sample(raw)


def iter_metas(path_or_paths) -> Iterator[dict]:
    """The checked meta.json of each sample of the shards, in the order `iter_samples` yields them,
    reading nothing else: a local shard's tar headers are walked with seeks over the image and
    array members (cheap however large the shard), a URL's stream is read through."""
    import tarfile

    from webdataset.gopen import gopen

    for url in shard_paths(path_or_paths):
        local = Path(url).is_file()
        stream = None if local else gopen(url)
        try:
            with tarfile.open(url, "r:*") if local else tarfile.open(fileobj=stream, mode="r|*") as tar:
                for member in tar:
                    if member.isfile() and member.name.endswith(".meta.json"):
                        key = member.name[: -len(".meta.json")]
                        yield decode_meta({"__key__": key, "meta.json": tar.extractfile(member).read()})
        finally:
            if stream is not None:
                stream.close()


# --------------------------------------------------------------------------- dense rigid motion


def frame0_points(sample: dict) -> np.ndarray:
    """(H,W,3) world points of frame 0 from its depth (NaN where depth is invalid)."""
    points = apply_se3(sample["cam2world"][0].astype(np.float64), unproject(sample["depth"][0], sample["intrinsics"][0]))
    return np.where(sample["depth"][0][..., None] > 0, points, np.nan)


def dense_tracks(sample: dict) -> np.ndarray:
    """(S,H,W,3) world positions over time of every frame-0 pixel of a dense_rigid sample.

    Each instance's rotation and translation are applied to its pixels' frame-0 points; no
    per-pixel transform is built. Pixels without depth are NaN.
    """
    if sample["meta"]["motion"] != "dense_rigid":
        raise ValueError(f"dense_tracks needs a dense_rigid sample, got {sample['meta']['motion']}")
    points = frame0_points(sample)
    ids = sample["instance_map"]
    se3 = sample["instance_se3"].astype(np.float64)  # (S,K+1,4,4)
    tracks = np.empty((se3.shape[0],) + points.shape)
    for k in np.unique(ids):
        mask = ids == k
        tracks[:, mask] = np.einsum("sij,nj->sni", se3[:, k, :3, :3], points[mask]) + se3[:, k, None, :3, 3]
    return tracks


def moving_mask(sample: dict, tolerance: float = 1e-6) -> np.ndarray:
    """(H,W) bool: frame-0 pixels whose instance moves at some frame."""
    se3 = sample["instance_se3"]
    moving = np.abs(se3 - np.eye(4)).reshape(se3.shape[0], se3.shape[1], -1).max(axis=(0, 2)) > tolerance
    return moving[sample["instance_map"]]
