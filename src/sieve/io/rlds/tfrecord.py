"""TFRecord files and ``tf.train.Example`` records, read (and written) without TensorFlow.

A TFRecord file is a run of records, each framed as::

    uint64 length (little endian) | uint32 masked crc32c(length) | data | uint32 masked crc32c(data)

with ``masked(c) = ((c >> 15 | c << 17) + 0xA282EAD8) mod 2**32``. The length CRC is always
checked; the data CRC too when ``google-crc32c`` (the ``rlds`` extra) is installed.

A ``tf.train.Example`` is the protobuf ``Example{Features features = 1}``,
``Features{map<string, Feature> feature = 1}``, ``Feature{oneof: BytesList bytes_list = 1;
FloatList float_list = 2; Int64List int64_list = 3}``, each list ``repeated ... value = 1``
(packed or not). :func:`parse_example` decodes it with a small hand-written protobuf reader:
values come back as numpy arrays (``float32``, ``int64``) or lists of ``bytes``, exactly as
TensorFlow's parser returns them.
"""

from __future__ import annotations

import struct
from collections.abc import Iterator
from pathlib import Path
from typing import Any, BinaryIO

import numpy as np

from sieve.errors import DatasetFormatError
from sieve.io.varint import read_varint

__all__ = [
    "Feature",
    "crc32c",
    "encode_example",
    "iter_record_offsets",
    "masked_crc",
    "parse_example",
    "read_record",
    "write_records",
]

_MASK_DELTA = 0xA282EAD8


def _make_table() -> list[int]:
    table = []
    for n in range(256):
        c = n
        for _ in range(8):
            c = (c >> 1) ^ 0x82F63B78 if c & 1 else c >> 1
        table.append(c)
    return table


_TABLE = _make_table()

try:  # the C implementation (rlds extra); the pure-Python one is for short inputs only
    import google_crc32c as _gcrc

    def crc32c(data: bytes | memoryview) -> int:
        """CRC-32C (Castagnoli) of ``data``."""
        return int(_gcrc.value(bytes(data)))

    HAVE_FAST_CRC = True
except ImportError:  # pragma: no cover - depends on the environment

    def crc32c(data: bytes | memoryview) -> int:
        """CRC-32C (Castagnoli) of ``data`` (pure Python: slow on long inputs)."""
        c = 0xFFFFFFFF
        for b in bytes(data):
            c = _TABLE[(c ^ b) & 0xFF] ^ (c >> 8)
        return c ^ 0xFFFFFFFF

    HAVE_FAST_CRC = False


def _crc_py(data: bytes) -> int:
    c = 0xFFFFFFFF
    for b in data:
        c = _TABLE[(c ^ b) & 0xFF] ^ (c >> 8)
    return c ^ 0xFFFFFFFF


def masked_crc(data: bytes | memoryview) -> int:
    """The masked CRC-32C that TFRecord framing stores."""
    c = crc32c(data) if len(data) > 16 or HAVE_FAST_CRC else _crc_py(bytes(data))
    return (((c >> 15) | (c << 17)) + _MASK_DELTA) & 0xFFFFFFFF


def iter_record_offsets(path: Path) -> Iterator[tuple[int, int]]:
    """``(offset of the data, length)`` of every record of a TFRecord file (headers only)."""
    size = path.stat().st_size
    with open(path, "rb") as fh:
        pos = 0
        while pos < size:
            header = fh.read(12)
            if len(header) < 12:
                raise DatasetFormatError(
                    f"{path}: truncated record header at byte {pos} (file size {size})"
                )
            (length,) = struct.unpack("<Q", header[:8])
            (crc,) = struct.unpack("<I", header[8:])
            if masked_crc(header[:8]) != crc:
                raise DatasetFormatError(
                    f"{path}: corrupt record header at byte {pos} (length CRC mismatch);"
                    " the file is not a TFRecord file or is damaged: re-download it"
                )
            if pos + 16 + length > size:
                raise DatasetFormatError(
                    f"{path}: the record at byte {pos} runs past the end of the file"
                    f" ({length} bytes); the file is truncated: re-download it"
                )
            yield pos + 12, length
            pos += 16 + length
            fh.seek(pos)


def read_record(fh: BinaryIO, offset: int, length: int, *, what: str, check: bool = True) -> bytes:
    """The data of the record at ``offset`` (from :func:`iter_record_offsets`)."""
    fh.seek(offset)
    blob = fh.read(length + 4)
    if len(blob) != length + 4:
        raise DatasetFormatError(f"{what}: the record is truncated; re-download the file")
    data = blob[:length]
    if check and HAVE_FAST_CRC:
        (crc,) = struct.unpack("<I", blob[length:])
        if masked_crc(data) != crc:
            raise DatasetFormatError(
                f"{what}: data CRC mismatch, the record is corrupt; re-download the file"
            )
    return data


def write_records(path: Path, records: list[bytes]) -> None:
    """Write ``records`` as a TFRecord file (for tests and small exports)."""
    with open(path, "wb") as fh:
        for rec in records:
            head = struct.pack("<Q", len(rec))
            fh.write(head)
            fh.write(struct.pack("<I", masked_crc(head)))
            fh.write(rec)
            fh.write(struct.pack("<I", masked_crc(rec)))


# --- protobuf ---------------------------------------------------------------------------

#: one decoded Feature: ("bytes", [b"..."]) | ("float", float32 array) | ("int64", int64 array)
Feature = tuple[str, Any]


def _fields(buf: bytes, start: int, stop: int) -> Iterator[tuple[int, int, int, int]]:
    """``(field number, wire type, value start, value stop or varint value)``."""
    pos = start
    while pos < stop:
        key, pos = read_varint(buf, pos)
        field, wire = key >> 3, key & 7
        if wire == 2:
            n, pos = read_varint(buf, pos)
            if pos + n > stop:
                raise ValueError("length-delimited field runs past its message")
            yield field, wire, pos, pos + n
            pos += n
        elif wire == 0:
            value, pos = read_varint(buf, pos)
            yield field, wire, value, pos
        elif wire == 5:
            yield field, wire, pos, pos + 4
            pos += 4
        elif wire == 1:
            yield field, wire, pos, pos + 8
            pos += 8
        else:
            raise ValueError(f"unsupported wire type {wire}")


def _packed_varints(raw: bytes) -> np.ndarray:
    """Packed varints -> int64 (two's complement, as protobuf stores int64)."""
    b = np.frombuffer(raw, dtype=np.uint8)
    if not len(b):
        return np.zeros(0, dtype=np.int64)
    ends = np.flatnonzero(b < 0x80)
    if not len(ends) or ends[-1] != len(b) - 1:
        raise ValueError("truncated packed varints")
    starts = np.concatenate([[0], ends[:-1] + 1])
    if (ends - starts).max() <= 0:  # every value one byte: the common case (flags, small ints)
        return b.astype(np.int64)
    group = np.repeat(np.arange(len(ends)), ends - starts + 1)
    shift = ((np.arange(len(b)) - starts[group]) * 7).astype(np.uint64)
    parts = (b & 0x7F).astype(np.uint64) << shift
    return np.add.reduceat(parts, starts).view(np.int64)


def _decode_feature(buf: bytes, start: int, stop: int) -> Feature:
    for field, wire, s, e in _fields(buf, start, stop):
        if wire != 2:
            continue
        if field == 1:
            return "bytes", [buf[a:b] for f, w, a, b in _fields(buf, s, e) if f == 1 and w == 2]
        if field == 2:
            chunks: list[np.ndarray] = []
            for f, w, a, b in _fields(buf, s, e):
                if f == 1 and w == 2:
                    chunks.append(np.frombuffer(buf, dtype="<f4", count=(b - a) // 4, offset=a))
                elif f == 1 and w == 5:
                    chunks.append(np.frombuffer(buf, dtype="<f4", count=1, offset=a))
            if not chunks:
                return "float", np.zeros(0, dtype=np.float32)
            arr = np.concatenate(chunks) if len(chunks) != 1 else chunks[0]
            return "float", arr.astype(np.float32, copy=False)
        if field == 3:
            parts: list[np.ndarray] = []
            for f, w, a, b in _fields(buf, s, e):
                if f == 1 and w == 2:
                    parts.append(_packed_varints(buf[a:b]))
                elif f == 1 and w == 0:
                    parts.append(np.array([a], dtype=np.uint64).view(np.int64))
            if not parts:
                return "int64", np.zeros(0, dtype=np.int64)
            return "int64", np.concatenate(parts) if len(parts) != 1 else parts[0]
    return "empty", None


def parse_example(
    buf: bytes, keys: set[str] | None = None, *, lazy: bool = False
) -> dict[str, Any]:
    """The features of a serialized ``tf.train.Example``: ``{key: (kind, values)}``.

    ``keys`` limits decoding to those features (the others are skipped unparsed). With
    ``lazy=True`` the values are ``(start, stop)`` byte ranges, for :func:`decode_feature`.
    """
    out: dict[str, Any] = {}
    try:
        for field, wire, s, e in _fields(buf, 0, len(buf)):
            if field != 1 or wire != 2:
                continue
            for f, w, a, b in _fields(buf, s, e):
                if f != 1 or w != 2:
                    continue
                key = None
                value: tuple[int, int] | None = None
                for f2, w2, a2, b2 in _fields(buf, a, b):
                    if f2 == 1 and w2 == 2:
                        key = buf[a2:b2].decode("utf-8")
                    elif f2 == 2 and w2 == 2:
                        value = (a2, b2)
                if key is None or (keys is not None and key not in keys):
                    continue
                if value is None:
                    out[key] = (0, 0) if lazy else ("empty", None)
                else:
                    out[key] = value if lazy else _decode_feature(buf, *value)
    except (ValueError, IndexError, UnicodeDecodeError) as exc:
        raise DatasetFormatError(f"not a valid tf.train.Example ({exc})") from exc
    return out


def decode_feature(buf: bytes, span: tuple[int, int]) -> Feature:
    """Decode one feature from the ``(start, stop)`` range a lazy :func:`parse_example` gave."""
    try:
        return _decode_feature(buf, *span)
    except (ValueError, IndexError) as exc:
        raise DatasetFormatError(f"not a valid tf.train.Example feature ({exc})") from exc


# --- writing (tests, and tools that make small RLDS datasets) -----------------------------


def _enc_varint(n: int) -> bytes:
    n &= (1 << 64) - 1
    out = bytearray()
    while True:
        b = n & 0x7F
        n >>= 7
        if n:
            out.append(b | 0x80)
        else:
            out.append(b)
            return bytes(out)


def _len_field(field: int, payload: bytes) -> bytes:
    return _enc_varint(field << 3 | 2) + _enc_varint(len(payload)) + payload


def encode_example(features: dict[str, Feature]) -> bytes:
    """Serialize ``{key: (kind, values)}`` as a ``tf.train.Example`` (kinds as parsed)."""
    entries = []
    for key in sorted(features):
        kind, values = features[key]
        if kind == "bytes":
            body = b"".join(_len_field(1, bytes(v)) for v in values)
            feat = _len_field(1, body)
        elif kind == "float":
            raw = np.asarray(values, dtype="<f4").tobytes()
            feat = _len_field(2, _len_field(1, raw) if raw else b"")
        elif kind == "int64":
            ints = np.asarray(values).astype(np.int64).reshape(-1).tolist()
            raw = b"".join(_enc_varint(int(v)) for v in ints)
            feat = _len_field(3, _len_field(1, raw) if raw else b"")
        else:
            raise ValueError(f"unknown feature kind {kind!r}")
        entry = _len_field(1, key.encode("utf-8")) + _len_field(2, feat)
        entries.append(_len_field(1, entry))
    return _len_field(1, b"".join(entries))
