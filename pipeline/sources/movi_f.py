"""Kubric MOVi-F as published in TFDS (``movi_f/<res>/<version>/``), read without TensorFlow.

The data directory holds ``dataset_info.json`` (splits, shard lengths, file-name template),
``features.json`` (the serialized ``tfds.features.FeaturesDict``), ``<feature>.labels.txt`` for
class labels, and TFRecord shards of serialized ``tf.train.Example`` (see ``tfrecord.py``).

Decoding follows TFDS's ``example_serializer`` / ``example_parser`` rules, driven by
``features.json`` (so the 128x128, 256x256 and 512x512 configs need no code of their own):

* A ``FeaturesDict`` is flattened with ``/`` (``camera/positions``, ``instances/bboxes_3d``).
* ``Tensor`` values are stored flat in a ``float_list`` (floating) or ``int64_list`` (integers
  and bool) and cast back to the declared dtype.
* ``Text`` is a ``bytes_list``; ``tfds.as_numpy`` returns ``bytes`` (and an object array of
  ``bytes`` for a sequence of texts), so do we.
* ``Image`` is one PNG per image in a ``bytes_list``; ``Video`` is a sequence of images.
  Decoded with ``cv2.imdecode(IMREAD_UNCHANGED)`` (BGR reordered to RGB), dtype and channel
  count checked against the spec.
* ``ClassLabel`` is an int64; ``BBoxFeature`` a float32 (4,) ``[ymin, xmin, ymax, xmax]``.
* A ``Sequence`` prepends a dimension. A sequence of a ``FeaturesDict`` becomes a dict of
  stacked arrays (``instances["positions"]`` is (k, s, 3)). Nested sequences (``instances/
  bboxes``, ``instances/bbox_frames``: rank 2) are stored TFDS-ragged as
  ``<key>/ragged_flat_values`` plus ``<key>/ragged_row_lengths_<i>``; ``tfds.as_numpy`` gives a
  ``tf.RaggedTensor`` for these, and we give its NumPy equivalent: a list (one entry per
  instance) of arrays, e.g. ``instances["bboxes"][k]`` of shape (n_k, 4) float32 and
  ``instances["bbox_frames"][k]`` of shape (n_k,) int32.
* Scalars come back as NumPy scalars (``np.int32``, ``np.float32``, ...), like ``tfds.as_numpy``.

:func:`example_to_kubric_scene` turns a decoded example into a :class:`KubricScene` in Kubric's
own conventions (ray depth, wxyz quaternions, Blender camera axes); nothing is converted to the
design's conventions here.
"""
from __future__ import annotations

import json
import math
import os
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterator, Literal, Sequence

import cv2
import numpy as np

from ..cli import UsageError
from ..shards import Sample
from .base import SceneError, SceneRef
from .kubric import KubricOptions, convert_kubric_scene
from .kubric_scene import KubricInstance, KubricScene
from .tfrecord import (
    MalformedExampleError,
    TFRecordError,
    index_records,
    iter_records,
    parse_example,
    read_record,
)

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
DEFAULT_TEMPLATE = "{DATASET}-{SPLIT}.{FILEFORMAT}-{SHARD_X_OF_Y}"


# --------------------------------------------------------------------------------------------
# errors


class MissingFeatureError(MalformedExampleError):
    """The example lacks a key the feature spec requires. ``feature`` names it."""

    def __init__(self, reason: str, *, feature: str | None = None, **kw):
        self.feature = feature
        super().__init__(reason, **kw)


class FeatureDecodeError(MalformedExampleError):
    """A feature is present but its values do not fit the spec. ``feature`` names it."""

    def __init__(self, reason: str, *, feature: str | None = None, **kw):
        self.feature = feature
        super().__init__(reason, **kw)


# --------------------------------------------------------------------------------------------
# the feature spec (features.json)


@dataclass(frozen=True)
class _Leaf:
    path: tuple[str, ...]  # nested dict path ("instances", "bboxes")
    kind: str  # "tensor" | "text" | "image"
    dtype: np.dtype
    shape: tuple[int | None, ...]  # shape of one item, without sequence dims
    seq: tuple[int | None, ...] = ()  # sequence lengths, outermost first (None = variable)
    names: tuple[str, ...] | None = None  # class label names, when known

    @property
    def key(self) -> str:
        return "/".join(self.path)


def _dims(shape_json: dict | None) -> tuple[int | None, ...]:
    dims = (shape_json or {}).get("dimensions", [])
    return tuple(None if int(d) < 0 else int(d) for d in dims)


_CLASS_SUFFIX = "tensorflow_datasets.core.features."


def _spec_leaves(node: dict, path: tuple[str, ...], seq: tuple, labels_dir: Path | None
                 ) -> list[_Leaf]:
    """Walk one features.json node (the proto-JSON form of a FeatureConnector)."""
    if "featuresDict" in node:
        out = []
        for name, sub in node["featuresDict"]["features"].items():
            out += _spec_leaves(sub, path + (name,), seq, labels_dir)
        return out
    if "sequence" in node:
        length = int(node["sequence"].get("length", -1))
        return _spec_leaves(node["sequence"]["feature"], path,
                            seq + (None if length < 0 else length,), labels_dir)
    if "tensor" in node:
        t = node["tensor"]
        enc = t.get("encoding", "none")
        if enc not in ("none", ""):
            raise ValueError(f"{'/'.join(path)}: Tensor encoding {enc!r} is not supported")
        return [_Leaf(path, "tensor", np.dtype(t["dtype"]), _dims(t.get("shape")), seq)]
    if "image" in node:
        t = node["image"]
        fmt = t.get("encodingFormat", "png")
        if fmt not in ("png", "jpeg"):
            raise ValueError(f"{'/'.join(path)}: image encoding {fmt!r} is not supported")
        return [_Leaf(path, "image", np.dtype(t.get("dtype", "uint8")), _dims(t.get("shape")),
                      seq)]
    if "video" in node:
        t = node["video"]
        fmt = t.get("encodingFormat", "png")
        if fmt not in ("png", "jpeg"):
            raise ValueError(f"{'/'.join(path)}: video encoding {fmt!r} is not supported")
        dims = _dims(t.get("shape"))
        return [_Leaf(path, "image", np.dtype(t.get("dtype", "uint8")), dims[1:],
                      seq + (dims[0],))]
    if "text" in node:
        return [_Leaf(path, "text", np.dtype(object), (), seq)]
    if "classLabel" in node:
        names = None
        if labels_dir is not None:
            f = labels_dir / ("-".join(path) + ".labels.txt")
            if f.is_file():
                names = tuple(line for line in f.read_text().splitlines() if line)
        return [_Leaf(path, "tensor", np.dtype(np.int64), (), seq, names)]
    if "boundingBox" in node:
        t = node["boundingBox"]
        return [_Leaf(path, "tensor", np.dtype(t.get("dtype", "float32")),
                      _dims(t.get("shape")) or (4,), seq)]
    raise ValueError(f"{'/'.join(path) or '<root>'}: unsupported feature "
                     f"{node.get('pythonClassName', sorted(node))}")


def _int_bounds(dtype: np.dtype) -> tuple[int, int]:
    if dtype == np.bool_:
        return 0, 1
    info = np.iinfo(dtype)
    return int(info.min), int(info.max)


class TfdsExampleDecoder:
    """Decode serialized examples the way ``tfds.as_numpy`` returns them, from a features.json.

    ``decoder(data: bytes) -> dict`` (nested, see the module docstring).
    ``only``: optional top-level feature names to decode (others are skipped, e.g. the flows
    when a converter does not need them).
    """

    def __init__(self, features_json: dict, labels_dir: str | os.PathLike | None = None,
                 only: Sequence[str] | None = None):
        leaves = _spec_leaves(features_json, (), (), Path(labels_dir) if labels_dir else None)
        if only is not None:
            unknown = set(only) - {lf.path[0] for lf in leaves}
            if unknown:
                raise ValueError(f"unknown features {sorted(unknown)}")
            leaves = [lf for lf in leaves if lf.path[0] in only]
        self.leaves: tuple[_Leaf, ...] = tuple(leaves)

    @classmethod
    def from_dir(cls, data_dir: str | os.PathLike, only: Sequence[str] | None = None
                 ) -> "TfdsExampleDecoder":
        data_dir = Path(data_dir)
        with open(data_dir / "features.json") as f:
            spec = json.load(f)
        return cls(spec, data_dir, only)

    def class_names(self, key: str) -> tuple[str, ...] | None:
        for lf in self.leaves:
            if lf.key == key:
                return lf.names
        raise KeyError(key)

    def __call__(self, data: bytes | dict) -> dict:
        flat = parse_example(data) if isinstance(data, (bytes, bytearray, memoryview)) else data
        out: dict = {}
        for lf in self.leaves:
            value = self._decode_leaf(lf, flat)
            d = out
            for p in lf.path[:-1]:
                d = d.setdefault(p, {})
            d[lf.path[-1]] = value
        return out

    # -- leaves ---------------------------------------------------------------------------

    @staticmethod
    def _get(flat: dict, key: str, leaf: _Leaf):
        try:
            return flat[key]
        except KeyError:
            raise MissingFeatureError(f"feature {key!r} is missing from the example",
                                      feature=leaf.key) from None

    def _decode_leaf(self, lf: _Leaf, flat: dict):
        if len(lf.seq) >= 2:  # TFDS-ragged
            values = self._get(flat, lf.key + "/ragged_flat_values", lf)
            items = self._items(lf, values, lf.key + "/ragged_flat_values", None)
            lengths = []
            for i in range(len(lf.seq) - 1):
                key = f"{lf.key}/ragged_row_lengths_{i}"
                rl = self._get(flat, key, lf)
                if isinstance(rl, list) or rl.dtype.kind != "i" and rl.size:
                    raise FeatureDecodeError(f"{key!r} must be an int64_list", feature=lf.key)
                if rl.size and rl.min() < 0:
                    raise FeatureDecodeError(f"{key!r} has negative row lengths",
                                             feature=lf.key)
                lengths.append(rl.astype(np.int64))
            for i in range(len(lengths) - 1, -1, -1):
                rl = lengths[i]
                n = len(items)
                if int(rl.sum()) != n:
                    raise FeatureDecodeError(
                        f"ragged_row_lengths_{i} sum to {int(rl.sum())} but there are {n} "
                        f"values below them", feature=lf.key)
                fixed = lf.seq[i + 1]
                if fixed is not None and rl.size and np.any(rl != fixed):
                    raise FeatureDecodeError(
                        f"ragged_row_lengths_{i} must all be {fixed}", feature=lf.key)
                cuts = np.cumsum(rl)[:-1]
                if isinstance(items, np.ndarray):
                    items = list(np.split(items, cuts)) if rl.size else []
                else:
                    bounds = np.concatenate([[0], np.cumsum(rl)]).tolist()
                    items = [items[a:b] for a, b in zip(bounds[:-1], bounds[1:])]
            if lf.seq[0] is not None and len(items) != lf.seq[0]:
                raise FeatureDecodeError(f"expected {lf.seq[0]} entries, got {len(items)}",
                                         feature=lf.key)
            return items
        values = self._get(flat, lf.key, lf)
        arr = self._items(lf, values, lf.key, lf.seq[0] if lf.seq else None)
        if not lf.seq:
            if lf.kind != "tensor":
                return arr[0]
            if arr.shape[0] != 1:
                raise FeatureDecodeError(f"expected one item, got {arr.shape[0]}",
                                         feature=lf.key)
            arr = arr[0]
            return arr[()] if arr.ndim == 0 else arr
        return arr

    def _items(self, lf: _Leaf, values, key: str, count: int | None):
        """Values of one stored key as an array of items, shape (n,) + item shape."""
        if lf.kind == "text":
            if not isinstance(values, list):
                if values.size:
                    raise FeatureDecodeError(f"{key!r} must be a bytes_list", feature=lf.key)
                values = []
            if count is not None and len(values) != count:
                raise FeatureDecodeError(f"expected {count} strings, got {len(values)}",
                                         feature=lf.key)
            if not lf.seq:
                if len(values) != 1:
                    raise FeatureDecodeError(f"expected one string, got {len(values)}",
                                             feature=lf.key)
                return values
            arr = np.empty(len(values), dtype=object)
            arr[:] = values
            return arr
        if lf.kind == "image":
            if not isinstance(values, list):
                if values.size:
                    raise FeatureDecodeError(f"{key!r} must be a bytes_list of encoded images",
                                             feature=lf.key)
                values = []
            if count is not None and len(values) != count:
                raise FeatureDecodeError(f"expected {count} images, got {len(values)}",
                                         feature=lf.key)
            n = len(values) if lf.seq else 1
            if not lf.seq and len(values) != 1:
                raise FeatureDecodeError(f"expected one image, got {len(values)}",
                                         feature=lf.key)
            if any(d is None for d in lf.shape):
                ims = [_decode_image(b, lf, i) for i, b in enumerate(values)]
                return ims if lf.seq else ims[:1]
            out = np.empty((n,) + tuple(lf.shape), lf.dtype)
            for i, b in enumerate(values):
                out[i] = _decode_image(b, lf, i)
            return out
        # numeric tensor
        if isinstance(values, list):
            raise FeatureDecodeError(f"{key!r} is a bytes_list but the spec says "
                                     f"{lf.dtype}", feature=lf.key)
        if values.size:
            want_float = lf.dtype.kind == "f"
            if want_float != (values.dtype.kind == "f"):
                raise FeatureDecodeError(
                    f"{key!r} is a {'float' if values.dtype.kind == 'f' else 'int64'}_list but "
                    f"the spec says {lf.dtype}", feature=lf.key)
            if not want_float:
                lo, hi = _int_bounds(lf.dtype)
                vmin, vmax = int(values.min()), int(values.max())
                if vmin < lo or vmax > hi:
                    raise FeatureDecodeError(
                        f"{key!r} values [{vmin}, {vmax}] do not fit {lf.dtype}",
                        feature=lf.key)
        arr = values.astype(lf.dtype, copy=False)
        shape = lf.shape
        n_none = sum(d is None for d in shape)
        if n_none == 0:
            per = math.prod(shape)
            if per == 0:
                n = count if count is not None else 0
            else:
                if arr.size % per:
                    raise FeatureDecodeError(
                        f"{arr.size} values are not a whole number of {shape} items",
                        feature=lf.key)
                n = arr.size // per
            if count is not None and n != count:
                raise FeatureDecodeError(
                    f"expected {count} items of shape {shape} ({count * per} values), got "
                    f"{arr.size} values", feature=lf.key)
            if not lf.seq and n != 1:
                raise FeatureDecodeError(
                    f"expected {math.prod(shape)} values for shape {shape}, got {arr.size}",
                    feature=lf.key)
            return arr.reshape((n,) + tuple(shape))
        if n_none == 1 and (not lf.seq or count is not None):
            n = count if lf.seq else 1
            return arr.reshape((n,) + tuple(-1 if d is None else d for d in shape))
        raise FeatureDecodeError(f"cannot infer the shape {lf.seq + shape} from flat values",
                                 feature=lf.key)


def _decode_image(data: bytes, lf: _Leaf, i: int) -> np.ndarray:
    im = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)
    if im is None:
        raise FeatureDecodeError(f"image {i} of {lf.key!r} is not a decodable image",
                                 feature=lf.key)
    if im.dtype != lf.dtype:
        raise FeatureDecodeError(
            f"image {i} of {lf.key!r} decodes to {im.dtype}, the spec says {lf.dtype}",
            feature=lf.key)
    if im.ndim == 2:
        im = im[:, :, None]
    elif im.shape[2] == 3:
        im = im[:, :, ::-1]
    elif im.shape[2] == 4:
        im = im[:, :, [2, 1, 0, 3]]
    want = lf.shape
    if len(want) == 3 and want[2] is not None and im.shape[2] != want[2]:
        raise FeatureDecodeError(
            f"image {i} of {lf.key!r} has {im.shape[2]} channels, the spec says {want[2]}",
            feature=lf.key)
    if any(w is not None and w != g for w, g in zip(want[:2], im.shape[:2])):
        raise FeatureDecodeError(
            f"image {i} of {lf.key!r} is {im.shape[0]}x{im.shape[1]}, the spec says "
            f"{want[0]}x{want[1]}", feature=lf.key)
    return im


# --------------------------------------------------------------------------------------------
# the data directory (dataset_info.json)


@dataclass(frozen=True)
class SplitInfo:
    name: str
    shard_lengths: tuple[int, ...]
    shard_paths: tuple[Path, ...]
    num_bytes: int

    @property
    def num_examples(self) -> int:
        return sum(self.shard_lengths)


@dataclass(frozen=True)
class TfdsDatasetInfo:
    data_dir: Path  # .../movi_f/<config>/<version>
    name: str
    config: str
    version: str
    file_format: str
    splits: dict[str, SplitInfo]
    features: dict = field(repr=False, default_factory=dict)  # features.json


@dataclass(frozen=True)
class ShardInfo:
    """One TFRecord shard of a split: ``num_records`` from dataset_info.json."""

    path: Path
    split: str
    shard_index: int
    num_shards: int
    num_records: int


@dataclass(frozen=True)
class RecordRange:
    """Records ``start <= i < stop`` of one shard: the unit of work for one task."""

    shard: ShardInfo
    start: int
    stop: int

    @property
    def num_records(self) -> int:
        return self.stop - self.start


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


def _shard_filename(template: str, name: str, split: str, file_format: str, index: int,
                    num: int) -> str:
    return (template.replace("{DATASET}", name).replace("{SPLIT}", split)
            .replace("{FILEFORMAT}", file_format)
            .replace("{SHARD_X_OF_Y}", f"{index:05d}-of-{num:05d}")
            .replace("{SHARD_INDEX}", f"{index:05d}").replace("{NUM_SHARDS}", f"{num:05d}"))


def load_dataset_info(root: str | os.PathLike, config: str | None = None,
                      version: str | None = None) -> TfdsDatasetInfo:
    """Read dataset_info.json and features.json; shard file names are derived like TFDS does
    (``filepathTemplate``, default ``{DATASET}-{SPLIT}.{FILEFORMAT}-{SHARD_X_OF_Y}`` with
    5-digit ``XXXXX-of-YYYYY``) and checked to exist."""
    data_dir = find_movi_f_dir(root, config, version)
    with open(data_dir / "dataset_info.json") as f:
        info = json.load(f)
    with open(data_dir / "features.json") as f:
        features = json.load(f)
    name = info.get("name", "movi_f")
    file_format = info.get("fileFormat", "tfrecord")
    if file_format != "tfrecord":
        raise ValueError(f"{data_dir}: fileFormat {file_format!r}, only tfrecord is supported")
    splits = {}
    for s in info.get("splits", []):
        lengths = tuple(int(x) for x in s.get("shardLengths", []))
        template = s.get("filepathTemplate") or DEFAULT_TEMPLATE
        paths = tuple(data_dir / _shard_filename(template, name, s["name"], file_format, i,
                                                 len(lengths)) for i in range(len(lengths)))
        missing = [p.name for p in paths if not p.is_file()]
        if missing:
            raise FileNotFoundError(f"{data_dir}: split {s['name']!r} lists {len(paths)} shards "
                                    f"but these are missing: {missing[:5]}")
        splits[s["name"]] = SplitInfo(s["name"], lengths, paths, int(s.get("numBytes", 0)))
    return TfdsDatasetInfo(data_dir, name, info.get("configName", data_dir.parent.name),
                           info.get("version", data_dir.name), file_format, splits, features)


def list_movi_f_shards(root: str | os.PathLike, split: str, config: str | None = None,
                       version: str | None = None) -> list[ShardInfo]:
    """The shards of one split with their record counts (one task per shard, or see
    :func:`record_ranges`)."""
    info = load_dataset_info(root, config, version)
    if split not in info.splits:
        raise KeyError(f"split {split!r} not in {info.data_dir} (has {sorted(info.splits)})")
    s = info.splits[split]
    n = len(s.shard_paths)
    return [ShardInfo(p, split, i, n, length)
            for i, (p, length) in enumerate(zip(s.shard_paths, s.shard_lengths))]


def record_ranges(shards: Sequence[ShardInfo], records_per_task: int | None = None
                  ) -> list[RecordRange]:
    """Split shards into record ranges of at most ``records_per_task`` (None: whole shards)."""
    out = []
    for sh in shards:
        step = sh.num_records if not records_per_task else records_per_task
        for a in range(0, sh.num_records, max(step, 1)):
            out.append(RecordRange(sh, a, min(a + step, sh.num_records)))
    return out


# --------------------------------------------------------------------------------------------
# iterating decoded records


@dataclass
class MoviFRecord:
    """One record of a shard: ``example`` (decoded) or ``error`` (with its reason)."""

    split: str
    shard: Path
    index: int  # record index in the shard
    offset: int  # byte offset of the record header
    example: dict | None = None
    error: TFRecordError | None = None


def decode_example(data: bytes, decoder: TfdsExampleDecoder) -> dict:
    """Decode one serialized MOVi-F example (same as ``decoder(data)``)."""
    return decoder(data)


def iter_movi_f(
    target: ShardInfo | RecordRange | str | os.PathLike,
    decoder: TfdsExampleDecoder | None = None,
    *,
    split: str | None = None,
    start: int = 0,
    stop: int | None = None,
    start_offset: int | None = None,
    errors: Literal["raise", "report"] = "report",
) -> Iterator[MoviFRecord]:
    """Decode the records of a shard (or a record range), one at a time.

    With ``errors="report"`` (default) each bad record (CRC, malformed proto, missing or
    undecodable feature) is yielded with ``error`` set and the rest are still decoded; a bad
    length CRC or a truncation ends the shard (framing is lost) after its error record.
    ``decoder`` defaults to one built from the shard's directory.
    """
    if isinstance(target, RecordRange):
        path, split, start, stop = target.shard.path, target.shard.split, target.start, \
            target.stop
    elif isinstance(target, ShardInfo):
        path, split = target.path, target.split
    else:
        path = Path(target)
    path = Path(path)
    if decoder is None:
        decoder = TfdsExampleDecoder.from_dir(path.parent)
    split = split or ""
    for rec in iter_records(path, start, stop, start_offset=start_offset, errors=errors):
        if rec.error is not None:
            yield MoviFRecord(split, path, rec.index, rec.offset, error=rec.error)
            continue
        try:
            ex = decoder(rec.data)
        except TFRecordError as exc:
            exc = exc.located(path=str(path), index=rec.index, offset=rec.offset)
            if errors == "raise":
                raise exc from None
            yield MoviFRecord(split, path, rec.index, rec.offset, error=exc)
            continue
        yield MoviFRecord(split, path, rec.index, rec.offset, example=ex)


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
    s, h, w = video.shape[:3]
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

    k = len(inst["positions"])
    instances = []
    for i in range(k):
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

    col = example.get("events", {}).get("collisions", {})
    collisions = [
        {"instances": _py(col["instances"][j]), "frame": int(col["frame"][j]),
         "force": float(col["force"][j]), "position": _py(col["position"][j]),
         "image_position": _py(col["image_position"][j]),
         "contact_normal": _py(col["contact_normal"][j])}
        for j in range(len(col.get("frame", [])))
    ]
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

    def __init__(self, root, options: KubricOptions, config: str | None = None, version: str | None = None,
                 splits: Sequence[str] | None = None):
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
