"""Kubric MOVi-F as published in TFDS (``movi_f/<res>/<version>/``), read without TensorFlow.

The generic part, decoding any TFDS dataset from its ``features.json`` and ``dataset_info.json``,
is ``tfds.py`` (its names are re-exported here); this module holds what is MOVi-F's own: finding
``movi_f/<config>/<version>`` under ``dataset.root``, turning a decoded example into a
:class:`KubricScene` and the ``dataset=movi_f`` source.

:func:`example_to_kubric_scene` turns a decoded example into a :class:`KubricScene` in Kubric's
own conventions (ray depth, wxyz quaternions, Blender camera axes); nothing is converted to the
design's conventions here.
"""
from __future__ import annotations

import os
import re
from pathlib import Path
from typing import Any, Iterator, Sequence

import numpy as np

from common.cli import UsageError

from ..shards import Sample
from .base import SceneError, SceneRef
from .kubric import KubricOptions, convert_kubric_scene
from .kubric_scene import KubricInstance, KubricScene
from .tfds import (
    FeatureDecodeError,
    MissingFeatureError,
    RecordRange,
    ShardInfo,
    SplitInfo,
    TfdsDatasetInfo,
    TfdsExampleDecoder,
    TfdsRecord,
    iter_tfds,
    read_dataset_info,
    record_ranges,
    split_shards,
)
from .tfrecord import TFRecordError, index_records, read_record

__all__ = [
    "CONFIGS",
    "MissingFeatureError",
    "FeatureDecodeError",
    "SplitInfo",
    "TfdsDatasetInfo",
    "ShardInfo",
    "RecordRange",
    "MoviFRecord",
    "TfdsExampleDecoder",
    "choose_config",
    "find_movi_f_dir",
    "load_dataset_info",
    "list_movi_f_shards",
    "record_ranges",
    "iter_movi_f",
    "decode_example",
    "example_to_kubric_scene",
]

CONFIGS = ("128x128", "256x256", "512x512")

# The generic TFDS reader under the names this module has always given it.
MoviFRecord = TfdsRecord
iter_movi_f = iter_tfds


# --------------------------------------------------------------------------------------------
# the data directory: movi_f/<config>/<version>


_VERSION_RE = re.compile(r"^\d+\.\d+\.\d+$")


class MoviFConfigError(UsageError, FileNotFoundError):
    """``dataset.root`` / ``dataset.config`` do not name a TFDS movi_f data directory; the message
    lists what was found and the override to pass."""


def _versions(folder: Path) -> list[Path]:
    """Version folders (``1.0.0``) holding dataset_info.json, lowest first."""
    if not folder.is_dir():
        return []
    return sorted((p for p in folder.iterdir() if _VERSION_RE.match(p.name) and (p / "dataset_info.json").is_file()),
                  key=lambda p: tuple(int(x) for x in p.name.split(".")))


def found_configs(root: str | os.PathLike) -> tuple[Path | None, list[str]]:
    """(folder holding the configuration folders, their names) for a TFDS data dir or ``movi_f/``."""
    root = Path(root)
    for base in (root / "movi_f", root):
        if base.is_dir():
            names = sorted(p.name for p in base.iterdir() if p.is_dir() and _versions(p))
            if names:
                return base, names
    return None, []


def choose_config(root: str | os.PathLike, config: str | None = None) -> tuple[str, str | None]:
    """(configuration to read, a note for the log when it was chosen for the user).

    ``config=None`` takes the only configuration present (a common download holds only
    ``128x128``); with several present, or a requested one missing, the error lists what is
    there and the ``dataset.config=`` to pass. A ``root`` that is a configuration or version
    folder fixes the configuration itself."""
    root = Path(root)
    if (root / "dataset_info.json").is_file():
        return root.parent.name, None
    if _versions(root):
        return root.name, None
    base, names = found_configs(root)
    if not names:
        raise MoviFConfigError(
            f"no TFDS movi_f data under dataset.root={root} (looked for <root>/movi_f/<config>/<version>/"
            f"dataset_info.json and the same below <root>); pass dataset.root=<the TFDS data dir>")
    choices = ", ".join(f"dataset.config={n}" for n in names)
    if config is None:
        if len(names) == 1:
            return names[0], f"dataset.config not set: using {names[0]}, the only configuration in {base}"
        raise MoviFConfigError(f"{base} holds the configurations {', '.join(names)}; pass one of {choices}")
    if config not in names:
        raise MoviFConfigError(f"configuration {config!r} not found in {base}, which holds {', '.join(names)}; "
                               f"pass {choices}")
    return config, None


def find_movi_f_dir(root: str | os.PathLike, config: str | None = None,
                    version: str | None = None) -> Path:
    """The TFDS data directory ``.../movi_f/<config>/<version>``.

    ``root`` may be that directory itself (it holds dataset_info.json), or the TFDS
    ``data_dir`` holding ``movi_f/``, or ``movi_f/``, or ``movi_f/<config>/``. ``config=None``
    takes the only configuration present (``choose_config``); ``version=None`` picks the
    highest version present.
    """
    root = Path(root)
    if (root / "dataset_info.json").is_file():
        return root
    config, _ = choose_config(root, config)
    for c in (root / "movi_f" / config, root / config, root):
        versions = _versions(c)
        if version is None and versions:
            return versions[-1]
        if version is not None and (c / version / "dataset_info.json").is_file():
            return c / version
        if versions:  # the configuration folder, without the requested version
            raise MoviFConfigError(f"version {version!r} of movi_f {config} not found in {c}, which holds "
                                   f"{', '.join(v.name for v in versions)}; pass dataset.version={versions[-1].name} "
                                   f"(or dataset.version=null: the highest)")
    raise MoviFConfigError(f"no TFDS movi_f data directory for config {config!r} under {root}")


def load_dataset_info(root: str | os.PathLike, config: str | None = None,
                      version: str | None = None) -> TfdsDatasetInfo:
    """dataset_info.json and features.json of the data directory :func:`find_movi_f_dir` picks
    (``tfds.read_dataset_info``)."""
    return read_dataset_info(find_movi_f_dir(root, config, version), default_name="movi_f")


def list_movi_f_shards(root: str | os.PathLike, split: str, config: str | None = None,
                       version: str | None = None) -> list[ShardInfo]:
    """The shards of one split with their record counts (one task per shard, or see
    :func:`record_ranges`)."""
    return split_shards(load_dataset_info(root, config, version), split)


def decode_example(data: bytes, decoder: TfdsExampleDecoder) -> dict:
    """Decode one serialized MOVi-F example (same as ``decoder(data)``)."""
    return decoder(data)


# --------------------------------------------------------------------------------------------
# to KubricScene


def _py(v):
    """JSON-friendly Python value of a decoded scalar/array/bytes."""
    if isinstance(v, bytes):
        return v.decode("utf-8")
    if isinstance(v, np.ndarray):
        if v.dtype == object:
            return [_py(x) for x in v.tolist()]
        return v.tolist()
    if isinstance(v, np.generic):
        return v.item()
    return v


def _decode_range(codes: np.ndarray, rng: np.ndarray) -> np.ndarray:
    lo, hi = np.float32(rng[0]), np.float32(rng[1])
    return codes.astype(np.float32) * ((hi - lo) / np.float32(65535)) + lo


def example_to_kubric_scene(example: dict, split: str, *, category_names: Sequence[str] | None
                            = None, dense_extras: bool = False) -> KubricScene:
    """Fill a :class:`KubricScene` from a decoded MOVi-F example, in Kubric's conventions.

    ``ray_depth = depth/65535*(max-min)+min`` with ``metadata.depth_range`` (still ray distance);
    ``object_coordinates = v/65535``; quaternions as stored (w, x, y, z); segmentation (S,H,W)
    int32. ``extra`` carries (JSON-friendly) ``metadata``, ``background``, ``field_of_view`` and
    ``collisions``; intrinsics follow from focal length and sensor width in the conversion. With
    ``dense_extras`` it also carries float32 ``normal`` (S,H,W,3) = v/65535*2-1 and
    ``forward_flow``/``backward_flow`` (S,H,W,2) decoded with their ranges.
    """
    try:
        md, cam, inst = example["metadata"], example["camera"], example["instances"]
        video, depth_codes = example["video"], example["depth"]
        seg, oc = example["segmentations"], example["object_coordinates"]
    except KeyError as exc:
        raise MissingFeatureError(f"decoded example lacks {exc.args[0]!r}",
                                  feature=exc.args[0]) from None
    rng = _checked_depth_range(example)
    instances = _instances(inst, category_names)
    collisions = _collisions(example.get("events", {}).get("collisions", {}))
    focal, sensor = float(cam["focal_length"]), float(cam["sensor_width"])
    extra: dict[str, Any] = {
        "source": "movi_f_tfds",
        "metadata": {key: _py(v) for key, v in md.items()},
        "background": _py(example.get("background", b"")),
        "field_of_view": float(cam["field_of_view"]),
        "collisions": collisions,
    }
    if dense_extras:
        extra["normal"] = example["normal"].astype(np.float32) * np.float32(2 / 65535) - 1
        for name in ("forward_flow", "backward_flow"):
            extra[name] = _decode_range(example[name], np.asarray(md[f"{name}_range"]))

    return KubricScene(
        scene_id=_py(md["video_name"]),
        split=split,
        rgb=video,
        ray_depth=_decode_range(depth_codes[..., 0], rng),
        segmentation=seg[..., 0].astype(np.int32),
        object_coordinates=oc.astype(np.float32) * np.float32(1 / 65535),
        focal_length=focal,
        sensor_width=sensor,
        camera_positions=cam["positions"],
        camera_quaternions=cam["quaternions"],
        instances=instances,
        extra=extra,
    )


def _checked_depth_range(example: dict) -> np.ndarray:
    """The example's features agree with its metadata (frames, size, instances); its depth range."""
    md, cam, inst = example["metadata"], example["camera"], example["instances"]
    seg, oc, depth_codes = example["segmentations"], example["object_coordinates"], example["depth"]
    s, h, w = example["video"].shape[:3]
    checks = [
        (int(md["num_frames"]) == s, f"metadata.num_frames={int(md['num_frames'])}, video has {s}"),
        (int(md["height"]) == h and int(md["width"]) == w,
         f"metadata {int(md['height'])}x{int(md['width'])}, video {h}x{w}"),
        (depth_codes.shape[:3] == (s, h, w) and seg.shape[:3] == (s, h, w)
         and oc.shape[:3] == (s, h, w), "depth/segmentations/object_coordinates shape mismatch"),
        (cam["positions"].shape == (s, 3) and cam["quaternions"].shape == (s, 4),
         "camera positions/quaternions do not have one row per frame"),
        (len(inst["positions"]) == int(md["num_instances"]),
         f"metadata.num_instances={int(md['num_instances'])} but {len(inst['positions'])} "
         f"instances"),
    ]
    for ok, why in checks:
        if not ok:
            raise FeatureDecodeError(f"inconsistent example: {why}", feature="metadata")
    rng = np.asarray(md["depth_range"], np.float32)
    if not (np.all(np.isfinite(rng)) and rng[1] >= rng[0]):
        raise FeatureDecodeError(f"bad depth_range {rng.tolist()}", feature="metadata/depth_range")
    return rng


def _instances(inst: dict, category_names: Sequence[str] | None) -> list[KubricInstance]:
    """One :class:`KubricInstance` per instance; the physics and 2D annotations go to ``extra``."""
    instances = []
    for i in range(len(inst["positions"])):
        cat = int(inst["category"][i])
        extra = {
            "mass": float(inst["mass"][i]),
            "friction": float(inst["friction"][i]),
            "restitution": float(inst["restitution"][i]),
            "scale": float(inst["scale"][i]),
            "category": cat,
            "velocities": inst["velocities"][i],
            "angular_velocities": inst["angular_velocities"][i],
            "image_positions": inst["image_positions"][i],
            "visibility": inst["visibility"][i],
            "bboxes": inst["bboxes"][i],
            "bbox_frames": inst["bbox_frames"][i],
        }
        if category_names is not None and 0 <= cat < len(category_names):
            extra["category_name"] = category_names[cat]
        instances.append(KubricInstance(
            positions=inst["positions"][i],
            quaternions=inst["quaternions"][i],
            bboxes_3d=inst["bboxes_3d"][i],
            is_dynamic=bool(inst["is_dynamic"][i]),
            asset_id=_py(inst["asset_id"][i]),
            extra=extra,
        ))
    return instances


def _collisions(col: dict) -> list[dict]:
    """``events/collisions`` as JSON-friendly dicts, one per collision."""
    return [
        {"instances": _py(col["instances"][j]), "frame": int(col["frame"][j]),
         "force": float(col["force"][j]), "position": _py(col["position"][j]),
         "image_position": _py(col["image_position"][j]),
         "contact_normal": _py(col["contact_normal"][j])}
        for j in range(len(col.get("frame", [])))
    ]


# --------------------------------------------------------------------------------------------
# the source: `dataset=movi_f`

# Features the conversion needs; flows (S*H*W*2 varints each) and normals are not decoded.
CONVERSION_FEATURES = ("video", "segmentations", "depth", "object_coordinates", "metadata",
                       "background", "camera", "instances", "events")


class MoviFSource:
    """`dataset=movi_f`: the TFDS release, one scene per record, converted like raw Kubric.

    Scenes are listed from the record headers (12 bytes each), so a task reads only its own
    records. A shard whose framing breaks yields failed scenes for every record it should
    still hold (dataset_info.json gives the count), so each record is accounted for.
    """

    name = "movi_f"

    def __init__(self, root, options: KubricOptions, *, config: str | None, version: str | None,
                 splits: Sequence[str] | None):
        self.root, self.options, self.config, self.version = root, options, config, version
        self.splits = splits
        self._decoder = None

    def list_scenes(self) -> list[SceneRef]:
        config, note = choose_config(self.root, self.config)
        if note:
            print(note, flush=True)
        info = load_dataset_info(self.root, config, self.version)
        refs = []
        for split in sorted(info.splits):
            if self.splits and split not in self.splits:
                continue
            for shard in list_movi_f_shards(self.root, split, config, self.version):
                stem = f"{shard.shard_index:05d}"
                try:
                    offsets = [off for off, _ in index_records(shard.path)]
                    error = None
                except TFRecordError as exc:
                    offsets, error = [off for off, _ in exc.partial_index], exc
                for i, off in enumerate(offsets):
                    refs.append(SceneRef(f"{stem}_{i:05d}", split, f"{shard.path}@{off}",
                                         {"index": i}))
                if error is not None:
                    reason = f"{shard.path.name}: record framing broken at record {error.index}: {error.reason}"
                    for i in range(len(offsets), max(shard.num_records, len(offsets) + 1)):
                        refs.append(SceneRef(f"{stem}_{i:05d}", split, f"{shard.path}@unreadable{i}",
                                             {"index": i, "error": reason}))
        return refs

    def convert(self, ref: SceneRef) -> Iterator[Sample]:
        if "error" in ref.extra:
            raise SceneError(ref.extra["error"])
        if self._decoder is None:
            data_dir = find_movi_f_dir(self.root, self.config, self.version)
            self._decoder = TfdsExampleDecoder.from_dir(data_dir, only=CONVERSION_FEATURES)
        path, _, offset = ref.location.rpartition("@")
        try:
            example = self._decoder(read_record(path, int(offset), index=ref.extra.get("index")))
            scene = example_to_kubric_scene(example, ref.split)
        except TFRecordError as exc:
            raise SceneError(str(exc)) from exc
        scene.scene_id = ref.scene_id
        scene.extra["video_name"] = scene.extra["metadata"].get("video_name")
        scene.extra.pop("collisions", None)
        yield convert_kubric_scene(scene, self.options, dataset=self.name)
