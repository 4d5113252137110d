"""TFDS datasets as ``tfds`` writes them, read without TensorFlow: a data directory's
``dataset_info.json`` (splits, shard lengths, file-name template), ``features.json`` (the
serialized ``tfds.features.FeaturesDict``), ``<feature>.labels.txt`` for class labels, and TFRecord
shards of serialized ``tf.train.Example`` (see ``tfrecord.py``). Nothing here knows a dataset:
``movi_f.py`` is the MOVi-F reader on top.

Decoding follows TFDS's ``example_serializer`` / ``example_parser`` rules, driven by
``features.json`` (so MOVi-F's 128x128, 256x256 and 512x512 configs need no code of their own):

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
"""
from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterator, Literal, Sequence

import cv2
import numpy as np

from .tfrecord import MalformedExampleError, TFRecordError, iter_records, parse_example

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

    def _decode_ragged(self, lf: _Leaf, flat: dict) -> list:
        """A TFDS-ragged leaf (nested sequences): flat values cut by the row lengths, innermost first."""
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

    def _decode_leaf(self, lf: _Leaf, flat: dict):
        if len(lf.seq) >= 2:
            return self._decode_ragged(lf, flat)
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
            return _text_items(lf, values, key, count)
        if lf.kind == "image":
            return _image_items(lf, values, key, count)
        return _numeric_items(lf, values, key, count)


def _text_items(lf: _Leaf, values, key: str, count: int | None):
    """A bytes_list of texts: the bytes (one) or an object array of them (a sequence)."""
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


def _image_items(lf: _Leaf, values, key: str, count: int | None):
    """A bytes_list of encoded images, decoded and checked against the spec."""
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


def _numeric_items(lf: _Leaf, values, key: str, count: int | None):
    """A float_list / int64_list checked against the dtype and reshaped to (n,) + item shape."""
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
    data_dir: Path  # .../<name>/<config>/<version>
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


def _shard_filename(template: str, name: str, split: str, file_format: str, index: int,
                    num: int) -> str:
    return (template.replace("{DATASET}", name).replace("{SPLIT}", split)
            .replace("{FILEFORMAT}", file_format)
            .replace("{SHARD_X_OF_Y}", f"{index:05d}-of-{num:05d}")
            .replace("{SHARD_INDEX}", f"{index:05d}").replace("{NUM_SHARDS}", f"{num:05d}"))


def read_dataset_info(data_dir: str | os.PathLike, default_name: str) -> TfdsDatasetInfo:
    """Read a data directory's dataset_info.json and features.json; shard file names are derived
    like TFDS does (``filepathTemplate``, default ``{DATASET}-{SPLIT}.{FILEFORMAT}-{SHARD_X_OF_Y}``
    with 5-digit ``XXXXX-of-YYYYY``) and checked to exist. ``default_name``: where the json has none."""
    data_dir = Path(data_dir)
    with open(data_dir / "dataset_info.json") as f:
        info = json.load(f)
    with open(data_dir / "features.json") as f:
        features = json.load(f)
    name = info.get("name", default_name)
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


def split_shards(info: TfdsDatasetInfo, split: str) -> list[ShardInfo]:
    """The shards of one split with their record counts (one task per shard, or see
    :func:`record_ranges`)."""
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
class TfdsRecord:
    """One record of a shard: ``example`` (decoded) or ``error`` (with its reason)."""

    split: str
    shard: Path
    index: int  # record index in the shard
    offset: int  # byte offset of the record header
    example: dict | None = None
    error: TFRecordError | None = None


def iter_tfds(
    target: ShardInfo | RecordRange | str | os.PathLike,
    decoder: TfdsExampleDecoder | None = None,
    *,
    split: str | None = None,
    start: int = 0,
    stop: int | None = None,
    start_offset: int | None = None,
    errors: Literal["raise", "report"] = "report",
) -> Iterator[TfdsRecord]:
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
            yield TfdsRecord(split, path, rec.index, rec.offset, error=rec.error)
            continue
        try:
            ex = decoder(rec.data)
        except TFRecordError as exc:
            exc = exc.located(path=str(path), index=rec.index, offset=rec.offset)
            if errors == "raise":
                raise exc from None
            yield TfdsRecord(split, path, rec.index, rec.offset, error=exc)
            continue
        yield TfdsRecord(split, path, rec.index, rec.offset, example=ex)
