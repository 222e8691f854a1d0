"""Unsigned base-128 varints, the integer encoding protobuf (TFRecord's ``tf.Example``,
:mod:`sieve.io.rlds.tfrecord`) and Thrift's compact protocol (parquet page headers,
:mod:`sieve.features._plain_pages`) share: seven bits a byte, low bits first, the high bit
set on every byte but the last."""

from __future__ import annotations

import mmap

__all__ = ["read_varint"]


def read_varint(buf: bytes | bytearray | memoryview | mmap.mmap, at: int) -> tuple[int, int]:
    """The varint starting at ``buf[at]`` and the position after it. Raises IndexError
    when ``buf`` ends inside it, ValueError when it runs past 64 bits."""
    value = shift = 0
    while True:
        byte = buf[at]
        at += 1
        value |= (byte & 0x7F) << shift
        if byte < 0x80:
            return value, at
        shift += 7
        if shift > 63:
            raise ValueError("varint too long")
