"""TFRecord files and `tf.train.Example` protos, read without TensorFlow.

Framing (one record, little-endian)::

    uint64  length
    uint32  masked_crc32c(length bytes)
    byte    data[length]
    uint32  masked_crc32c(data)

with ``masked(c) = ((c >> 15) | (c << 17)) + 0xA282EAD8  (mod 2**32)`` and CRC-32C (Castagnoli).

Choices
-------
* CRC-32C comes from the ``crc32c`` package (ICRAR/crc32c): one small C extension with
  SSE4.2 / ARMv8 hardware paths and a software fallback, wheels for every platform, no other
  dependencies, and a plain ``crc32c.crc32c(bytes) -> int`` call. ``google-crc32c`` would do
  too, but it falls back to a slow pure-Python path when its wheel lacks the C library, and
  its API (``value(bytes)``) is the same amount of code; we only need the one function.
* ``tf.train.Example`` is parsed with the ``protobuf`` package (its upb C backend). The
  schema (Example / Features / Feature / BytesList / FloatList / Int64List, field numbers as
  in tensorflow/core/example/{example,feature}.proto) is declared below with
  ``descriptor_pb2`` and turned into message classes at import time, in a private descriptor
  pool (so it never clashes with TensorFlow's own registration if both are imported). No
  ``protoc`` step and no generated file. We use protobuf rather than a hand-written wire
  decoder because protobuf is already a well-kept, fuzzed parser of exactly this format
  (packed and unpacked repeated fields, unknown fields, map entries, UTF-8 checks), and the
  upb backend parses a 2.4 MB MOVi-F record in ~12 ms and hands repeated scalars to
  ``numpy.array`` at C speed; a hand-written decoder would need its own varint code and
  tests and would not be faster.

Streaming: :func:`iter_records` reads one record at a time (never a whole file) and can start
at a record index (skipping earlier records by their headers only) or directly at a byte
offset from :func:`index_records`, so separate workers can read disjoint record ranges of one
file.

Errors are :class:`TFRecordError` subclasses carrying the path, the record index, the byte
offset of the record's header and a reason.
"""
from __future__ import annotations

import copy
import os
import struct
from dataclasses import dataclass
from typing import BinaryIO, Iterable, Iterator, Literal

import crc32c as _crc32c
import numpy as np
from google.protobuf import descriptor_pb2, descriptor_pool, message, message_factory

__all__ = [
    "TFRecordError",
    "RecordCRCError",
    "TruncatedRecordError",
    "MalformedExampleError",
    "Record",
    "masked_crc32c",
    "encode_record",
    "write_records",
    "index_records",
    "iter_records",
    "read_record",
    "Example",
    "parse_example",
    "make_example",
]

_HEADER = struct.Struct("<QI")  # length, masked crc of the length
_FOOTER = struct.Struct("<I")  # masked crc of the data
_LEN = struct.Struct("<Q")
_MASK_DELTA = 0xA282EAD8


# --------------------------------------------------------------------------------------------
# errors


class TFRecordError(ValueError):
    """A record that cannot be read. ``index`` and ``offset`` locate it (offset of its header)."""

    def __init__(self, reason: str, *, path: str | None = None, index: int | None = None,
                 offset: int | None = None):
        self.reason = reason
        self.path = path
        self.index = index
        self.offset = offset
        where = []
        if path is not None:
            where.append(str(path))
        if index is not None:
            where.append(f"record {index}")
        if offset is not None:
            where.append(f"offset {offset}")
        super().__init__(f"{', '.join(where)}: {reason}" if where else reason)

    def located(self, *, path=None, index=None, offset=None) -> "TFRecordError":
        """A copy with the still-unknown location fields filled in (for ``raise``)."""
        err = copy.copy(self)
        TFRecordError.__init__(
            err, self.reason,
            path=self.path if self.path is not None else path,
            index=self.index if self.index is not None else index,
            offset=self.offset if self.offset is not None else offset,
        )
        return err


class RecordCRCError(TFRecordError):
    """A CRC mismatch. ``in_header`` is True when the length's CRC is bad (framing is lost)."""

    def __init__(self, reason: str, *, in_header: bool = False, **kw):
        self.in_header = in_header
        super().__init__(reason, **kw)


class TruncatedRecordError(TFRecordError):
    """The file ends inside a record (header, data or footer)."""


class MalformedExampleError(TFRecordError):
    """The record's bytes are not a valid ``tf.train.Example``."""


# --------------------------------------------------------------------------------------------
# framing


def masked_crc32c(data: bytes | bytearray | memoryview) -> int:
    """TFRecord's masked CRC-32C of ``data``."""
    crc = _crc32c.crc32c(data)
    return ((((crc >> 15) | (crc << 17)) & 0xFFFFFFFF) + _MASK_DELTA) & 0xFFFFFFFF


def encode_record(data: bytes) -> bytes:
    """One framed record (header, data, footer)."""
    length = _LEN.pack(len(data))
    return length + struct.pack("<I", masked_crc32c(length)) + bytes(data) + _FOOTER.pack(
        masked_crc32c(data))


def write_records(path: str | os.PathLike, records: Iterable[bytes]) -> list[tuple[int, int]]:
    """Write an uncompressed TFRecord file; returns the (offset, length) of each record."""
    index = []
    with open(path, "wb") as f:
        for data in records:
            index.append((f.tell(), len(data)))
            f.write(encode_record(data))
    return index


@dataclass(frozen=True)
class Record:
    """One record: ``index`` in its file, ``offset`` of its header, ``length`` of its data.

    ``data`` is None exactly when ``error`` is set (only with ``errors="report"``).
    """

    index: int
    offset: int
    length: int
    data: bytes | None
    error: TFRecordError | None = None


def _read_header(f: BinaryIO, path: str, index: int, offset: int, file_size: int) -> int:
    """Read and check one header at the current position; returns the data length."""
    head = f.read(_HEADER.size)
    if len(head) < _HEADER.size:
        raise TruncatedRecordError(
            f"file ends inside the record header ({len(head)} of {_HEADER.size} bytes)",
            path=path, index=index, offset=offset)
    length, length_crc = _HEADER.unpack(head)
    if masked_crc32c(head[:8]) != length_crc:
        raise RecordCRCError(
            f"length CRC mismatch (stored {length_crc:#010x}, computed "
            f"{masked_crc32c(head[:8]):#010x}); framing of the rest of the file is lost",
            in_header=True, path=path, index=index, offset=offset)
    end = offset + _HEADER.size + length + _FOOTER.size
    if end > file_size:
        raise TruncatedRecordError(
            f"record of {length} data bytes needs {end - offset} bytes but the file has "
            f"{file_size - offset} left", path=path, index=index, offset=offset)
    return length


def _read_body(f: BinaryIO, path: str, index: int, offset: int, length: int,
               check_crc: bool) -> bytes:
    data = f.read(length)
    foot = f.read(_FOOTER.size)
    if len(data) < length or len(foot) < _FOOTER.size:
        raise TruncatedRecordError("file ends inside the record data", path=path, index=index,
                                   offset=offset)
    if check_crc:
        (stored,) = _FOOTER.unpack(foot)
        computed = masked_crc32c(data)
        if stored != computed:
            raise RecordCRCError(
                f"data CRC mismatch (stored {stored:#010x}, computed {computed:#010x})",
                path=path, index=index, offset=offset)
    return data


def index_records(path: str | os.PathLike) -> list[tuple[int, int]]:
    """(offset, length) of every record, reading only the 12-byte headers (data CRCs unchecked).

    ``offset`` is the position of the record's header, ``length`` the size of its data.
    Raises :class:`RecordCRCError` (bad length CRC) or :class:`TruncatedRecordError`, with the
    records indexed before the break in the exception's ``partial_index``.
    """
    path = os.fspath(path)
    out = []
    size = os.path.getsize(path)
    with open(path, "rb", buffering=0) as f:
        offset = 0
        while offset < size:
            f.seek(offset)
            try:
                length = _read_header(f, path, len(out), offset, size)
            except TFRecordError as exc:
                exc.partial_index = out  # the records before the break are still readable
                raise
            out.append((offset, length))
            offset += _HEADER.size + length + _FOOTER.size
    return out


def iter_records(
    path: str | os.PathLike,
    start: int = 0,
    stop: int | None = None,
    *,
    start_offset: int | None = None,
    check_crc: bool = True,
    errors: Literal["raise", "report"] = "raise",
) -> Iterator[Record]:
    """Yield records ``start <= index < stop`` of one TFRecord file, one at a time.

    ``start_offset``: byte offset of record ``start`` (from :func:`index_records`); without it
    the records before ``start`` are skipped by reading their headers only.

    ``errors="raise"`` raises the first :class:`TFRecordError`. ``errors="report"`` yields a
    :class:`Record` with ``error`` set instead: after a bad *data* CRC the next record is still
    found (the length was verified) and iteration goes on; after a bad length CRC or a
    truncation the framing is lost, so that error record is the last one yielded.
    """
    if errors not in ("raise", "report"):
        raise ValueError(f"errors must be 'raise' or 'report', not {errors!r}")
    if start < 0 or (stop is not None and stop < start):
        raise ValueError(f"bad record range [{start}, {stop})")
    path = os.fspath(path)
    size = os.path.getsize(path)
    with open(path, "rb") as f:
        index, offset = 0, 0
        if start_offset is not None:
            index, offset = start, int(start_offset)
        try:
            while index < start and offset < size:  # skip by headers
                f.seek(offset)
                length = _read_header(f, path, index, offset, size)
                offset += _HEADER.size + length + _FOOTER.size
                index += 1
        except TFRecordError as exc:
            if errors == "raise":
                raise
            yield Record(index, offset, 0, None, exc)
            return
        if index < start:
            return  # file has fewer than `start` records
        f.seek(offset)
        while offset < size and (stop is None or index < stop):
            try:
                length = _read_header(f, path, index, offset, size)
            except TFRecordError as exc:
                if errors == "raise":
                    raise
                yield Record(index, offset, 0, None, exc)
                return
            try:
                data = _read_body(f, path, index, offset, length, check_crc)
            except TFRecordError as exc:
                if errors == "raise":
                    raise
                yield Record(index, offset, length, None, exc)
                if isinstance(exc, TruncatedRecordError):
                    return
                f.seek(offset + _HEADER.size + length + _FOOTER.size)
            else:
                yield Record(index, offset, length, data)
            offset += _HEADER.size + length + _FOOTER.size
            index += 1


def read_record(path: str | os.PathLike, offset: int, *, index: int | None = None,
                check_crc: bool = True) -> bytes:
    """The data of the one record whose header starts at byte ``offset``."""
    path = os.fspath(path)
    size = os.path.getsize(path)
    with open(path, "rb") as f:
        f.seek(offset)
        length = _read_header(f, path, index, offset, size)
        return _read_body(f, path, index, offset, length, check_crc)


# --------------------------------------------------------------------------------------------
# tf.train.Example


def _build_example_classes():
    fdp = descriptor_pb2.FileDescriptorProto(
        name="sm4rt/tf_example.proto", package="sm4rt.tfexample", syntax="proto3")
    F = descriptor_pb2.FieldDescriptorProto
    pkg = ".sm4rt.tfexample."

    def add(msg, name, number, ftype, label=F.LABEL_OPTIONAL, type_name=None, packed=None,
            oneof_index=None):
        fld = msg.field.add(name=name, number=number, type=ftype, label=label)
        if type_name:
            fld.type_name = pkg + type_name
        if packed is not None:
            fld.options.packed = packed
        if oneof_index is not None:
            fld.oneof_index = oneof_index

    # feature.proto
    add(fdp.message_type.add(name="BytesList"), "value", 1, F.TYPE_BYTES, F.LABEL_REPEATED)
    add(fdp.message_type.add(name="FloatList"), "value", 1, F.TYPE_FLOAT, F.LABEL_REPEATED,
        packed=True)
    add(fdp.message_type.add(name="Int64List"), "value", 1, F.TYPE_INT64, F.LABEL_REPEATED,
        packed=True)
    feature = fdp.message_type.add(name="Feature")
    feature.oneof_decl.add(name="kind")
    add(feature, "bytes_list", 1, F.TYPE_MESSAGE, type_name="BytesList", oneof_index=0)
    add(feature, "float_list", 2, F.TYPE_MESSAGE, type_name="FloatList", oneof_index=0)
    add(feature, "int64_list", 3, F.TYPE_MESSAGE, type_name="Int64List", oneof_index=0)
    features = fdp.message_type.add(name="Features")
    entry = features.nested_type.add(name="FeatureEntry")
    entry.options.map_entry = True
    add(entry, "key", 1, F.TYPE_STRING)
    add(entry, "value", 2, F.TYPE_MESSAGE, type_name="Feature")
    add(features, "feature", 1, F.TYPE_MESSAGE, F.LABEL_REPEATED, type_name="Features.FeatureEntry")
    # example.proto
    add(fdp.message_type.add(name="Example"), "features", 1, F.TYPE_MESSAGE,
        type_name="Features")

    pool = descriptor_pool.DescriptorPool()
    pool.Add(fdp)
    return message_factory.GetMessageClass(pool.FindMessageTypeByName("sm4rt.tfexample.Example"))


#: The ``tf.train.Example`` message class (same wire format as TensorFlow's).
Example = _build_example_classes()


def parse_example(data: bytes) -> dict[str, list[bytes] | np.ndarray]:
    """Parse a serialized ``tf.train.Example`` into ``{key: values}``.

    ``bytes_list`` -> ``list[bytes]``; ``float_list`` -> float32 array; ``int64_list`` -> int64
    array. A feature with no list set (legal in the proto) maps to an empty float32 array.
    Raises :class:`MalformedExampleError` (location fields unset: the caller knows them).
    """
    try:
        ex = Example.FromString(data)
    except message.DecodeError as exc:
        raise MalformedExampleError(f"not a tf.train.Example: {exc}") from None
    out: dict[str, list[bytes] | np.ndarray] = {}
    for key, feat in ex.features.feature.items():
        kind = feat.WhichOneof("kind")
        if kind == "bytes_list":
            out[key] = list(feat.bytes_list.value)
        elif kind == "float_list":
            out[key] = np.array(feat.float_list.value, dtype=np.float32)
        elif kind == "int64_list":
            out[key] = np.array(feat.int64_list.value, dtype=np.int64)
        else:
            out[key] = np.zeros((0,), np.float32)
    return out


def make_example(features: dict[str, list[bytes] | np.ndarray | list]) -> bytes:
    """Serialize ``{key: values}`` as a ``tf.train.Example`` (bytes -> bytes_list, floating ->
    float_list, integer/bool -> int64_list). For writing test data and fixtures."""
    ex = Example()
    for key, vals in features.items():
        feat = ex.features.feature[key]
        if isinstance(vals, (bytes, str)):
            vals = [vals]
        if isinstance(vals, list) and vals and isinstance(vals[0], (bytes, str)):
            feat.bytes_list.value.extend(v.encode() if isinstance(v, str) else v for v in vals)
            continue
        arr = np.asarray(vals)
        if arr.dtype.kind == "f":
            feat.float_list.value.extend(arr.astype(np.float32).ravel().tolist())
        elif arr.dtype.kind in "iub":
            feat.int64_list.value.extend(arr.astype(np.int64).ravel().tolist())
        elif arr.size == 0:
            feat.float_list.SetInParent()
        else:
            raise TypeError(f"feature {key!r}: cannot store dtype {arr.dtype}")
    return ex.SerializeToString()
