"""The vectors of a features parquet read straight from its data pages.

A pass over a large features file (1,000,000 episodes x 3 segments x 3072 dims is 37 GB)
is bound by memory copies on a small machine: pyarrow reads each column chunk into a
buffer, decompresses it, rebuilds the list offsets from the repetition and definition
levels and copies the values out, each a full pass over the bytes. For the layout SIEVE
writes (float values PLAIN-encoded in version-1 data pages, no dictionary, no nulls,
every row the same length), the values of a page are one contiguous run of little-endian
floats, so :class:`PlainPageReader` copies each run straight into the row block the
caller gets. The bytes come from a read-only map of the file, with a thread reading the
disk ahead; a file larger than half the machine's memory is read around the page cache
instead (``O_DIRECT``), since one pass over it cannot be served from the cache and filling
the cache costs the kernel time the caller's products then lack.

Nothing is assumed about a file: the column must be a list of FLOAT or DOUBLE with one
repetition level, and every page's header and levels are checked, so a page whose levels
say "null", "empty list" or "row of another length" is never read as vectors. The levels
of a page are decoded in full the first time a given byte pattern is met; pages of a
regular file repeat a handful of patterns, so later pages are checked by comparing bytes.
A page whose header holds a CRC-32 (SIEVE writes one) is checked against it when asked, and
a mismatch raises :class:`DamagedPage`.
Anything else (a dictionary page, another encoding or codec, version-2 pages, a header
that does not parse) makes :meth:`PlainPageReader.batches` return None for that row
group, and the caller reads it with pyarrow, which also names any damage.

The page header is Thrift's compact protocol (parquet-format's ``PageHeader``); only the
fields needed here are kept, the others are skipped by their wire type.
"""

from __future__ import annotations

import contextlib
import mmap
import os
import queue
import threading
from collections.abc import Iterator
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from sieve.io.varint import read_varint

try:  # zlib-ng's CRC-32 (extra ``fast``) runs at about 13 GB/s here, zlib's at 3.4 GB/s
    from zlib_ng.zlib_ng import crc32 as _crc32
except ImportError:  # the same checksum, slower
    from zlib import crc32 as _crc32

__all__ = ["BlockRing", "DamagedPage", "PlainPageReader", "plain_feature_leaf"]

# parquet-format enums
_DATA_PAGE = 0
_PLAIN = 0
_RLE = 3
_CODECS = {"UNCOMPRESSED": None, "SNAPPY": "snappy", "ZSTD": "zstd"}
_DTYPES: dict[str, np.dtype] = {"FLOAT": np.dtype("<f4"), "DOUBLE": np.dtype("<f8")}

#: Files at least this share of the machine's memory are read around the page cache.
DIRECT_MIN_FRACTION = 0.5

#: How far ahead of the chunk being copied the disk is read (bytes of column chunks).
PREFETCH_BYTES = 256 << 20

#: Distinct level patterns remembered per file (a regular file needs a few dozen).
_MAX_PATTERNS = 4096


#: What a damaged file can make the page parsing raise; the group then goes to pyarrow,
#: whose error names the file and the episode.
_DAMAGE = (ValueError, IndexError, OverflowError, RecursionError, OSError, pa.ArrowException)


class DamagedPage(Exception):
    """A page's bytes do not match the CRC-32 its writer stored: the file is damaged."""


class _Unsupported(Exception):
    """The row group is not in the layout this reader handles: read it with pyarrow."""


@dataclass(frozen=True, slots=True)
class PlainLeaf:
    """The leaf column that holds a list column's values, as the footer describes it."""

    index: int  # leaf column number in the file
    max_def: int
    dtype: np.dtype


def plain_feature_leaf(footer: pq.FileMetaData, name: str = "feature") -> PlainLeaf | None:
    """The one leaf of list column ``name`` if it can be read page by page, else None."""
    schema = footer.schema
    leaves = [i for i in range(len(schema)) if schema.column(i).path.split(".")[0] == name]
    if len(leaves) != 1:
        return None
    col = schema.column(leaves[0])
    dtype = _DTYPES.get(col.physical_type)
    if dtype is None or col.max_repetition_level != 1 or col.max_definition_level < 1:
        return None
    return PlainLeaf(leaves[0], int(col.max_definition_level), dtype)


class PlainPageReader:
    """Row blocks of one file's list column, copied from its mapped data pages.

    ``dim``: the length every row must have. Use as a context manager (it holds the file
    open); :meth:`batches` gives the blocks of one row group, or None when that group must
    be read another way.
    """

    def __init__(
        self,
        path: str | os.PathLike[str],
        footer: pq.FileMetaData,
        leaf: PlainLeaf,
        dim: int,
        *,
        ring: BlockRing | None = None,
    ) -> None:
        self._footer = footer
        self._leaf = leaf
        self._dim = int(dim)
        self._ring = ring if ring is not None else BlockRing(0)
        self._file = open(path, "rb")  # noqa: SIM115 - closed by close()
        self._verified: set[tuple[int, int, bytes, bytes]] = set()
        self._ahead: _DiskAhead | None = None
        self._direct = _DirectReader.open(path)

    def __enter__(self) -> PlainPageReader:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        if self._ahead is not None:
            self._ahead.stop()
        if self._direct is not None:
            self._direct.close()
        self._file.close()

    def prefetch_ahead(self, groups: list[int], current: int, asked: int) -> int:
        """Have the column chunks of ``groups[current:]`` read from disk up to
        :data:`PREFETCH_BYTES` ahead, in a background thread (those before ``asked`` were
        queued already); return the new ``asked``."""
        if self._direct is not None:  # the next chunk is read while this one is copied
            following = groups[current + 1] if current + 1 < len(groups) else None
            self._direct.next_range = None if following is None else self._chunk_range(following)
            return len(groups)
        if not hasattr(os, "preadv"):
            return len(groups)
        if self._ahead is None:
            self._ahead = _DiskAhead(self._file.fileno())
        ahead = sum(self._chunk_range(g)[1] for g in groups[current + 1 : asked])
        asked = max(asked, current + 1)
        while asked < len(groups) and ahead < PREFETCH_BYTES:
            start, length = self._chunk_range(groups[asked])
            self._ahead.read(start, length)
            ahead += length
            asked += 1
        return asked

    def batches(
        self, group: int, rows: int, *, verify: bool = True, shift: np.ndarray | None = None
    ) -> Iterator[np.ndarray] | None:
        """Row group ``group`` as float32 blocks of ``rows`` rows (the last may be
        shorter), or None when the group's layout is not handled. Each block is a new
        array, or one of the reader's ``ring`` buffers (see :class:`BlockRing`).
        ``shift``: a float32 ``(dim,)`` vector subtracted from every row as the values are
        copied (the same floats as ``np.subtract(block, shift)`` afterwards, without
        another pass over the block).

        The whole chunk is checked before the first block is made (headers, levels, value
        counts), so a None never comes after blocks were handed out. ``verify``: check
        the pages' CRC-32 where the writer stored one (raises :class:`DamagedPage`).
        Finish (or close) one group's blocks before asking for the next group: direct
        reads reuse one buffer for every chunk.
        """
        try:
            pages = self._pages(group, verify)
        except (_Unsupported, *_DAMAGE):
            return None
        if shift is not None:
            shift = np.ascontiguousarray(shift, dtype=np.float32)
            if shift.shape != (self._dim,):
                raise ValueError(f"shift must have shape ({self._dim},), got {shift.shape}")
        return self._blocks(pages, group, max(1, int(rows)), shift)

    # ---- internals ------------------------------------------------------------------------

    def _chunk_range(self, group: int) -> tuple[int, int]:
        col = self._footer.row_group(group).column(self._leaf.index)
        start = col.dictionary_page_offset if col.has_dictionary_page else col.data_page_offset
        return int(start), int(col.total_compressed_size)

    def _pages(self, group: int, verify: bool) -> tuple[Any, int, list[tuple[int, int, int, int]]]:
        """Map the chunk and check every page: ``(map, shift, pages)``, a page being
        ``(offset, values, compressed size, size)`` with the offset in the map (of its values
        when uncompressed, of its body otherwise). Raises _Unsupported."""
        meta = self._footer.row_group(group)
        col = meta.column(self._leaf.index)
        if col.has_dictionary_page or col.compression not in _CODECS:
            raise _Unsupported
        start, length = self._chunk_range(group)
        rows = int(meta.num_rows)
        if length <= 0 or rows == 0 or col.num_values != rows * self._dim:
            raise _Unsupported
        mm, shift = self._chunk_bytes(start, length)
        try:
            pages = self._check_pages(
                mm, shift, shift + length, col.compression, verify, rows * self._dim, start
            )
        except BaseException:
            _close(mm)
            raise
        return mm, shift, pages

    def _chunk_bytes(self, start: int, length: int) -> tuple[Any, int]:
        """The bytes ``[start, start + length)`` of the file and where they begin in what
        is returned: a read-only map of the file, or, for a file larger than the page cache
        could hold (:data:`DIRECT_MIN_FRACTION`), a buffer the disk writes into directly."""
        if self._direct is not None:
            got = self._direct.read(start, length)
            if got is not None:
                return got
            self._direct.close()
            self._direct = None  # the file system refused: use the page cache from now on
        aligned = start - start % mmap.ALLOCATIONGRANULARITY
        mm = mmap.mmap(
            self._file.fileno(), start - aligned + length, offset=aligned, access=mmap.ACCESS_READ
        )
        return mm, start - aligned

    def _check_pages(
        self,
        mm: Any,
        at: int,
        end: int,
        compression: str,
        verify: bool,
        values: int,
        file_offset: int,
    ) -> list[tuple[int, int, int, int]]:
        codec = _CODECS[compression]
        d = self._dim
        phase = 0  # values since the last row start
        at0 = at  # where the chunk starts in ``mm`` (file offset ``file_offset``)
        pages: list[tuple[int, int, int, int]] = []
        # a page holds at most all the chunk's values and a byte or two of levels for each
        limit = int(values * (self._leaf.dtype.itemsize + 2)) + (1 << 16)
        while at < end:
            h = _page_header(mm, at)
            body, nv, size, raw_size = h.body, h.num_values, h.size, h.raw_size
            if h.kind != _DATA_PAGE or nv <= 0 or size < 0 or body + size > end:
                raise _Unsupported
            if raw_size < 0 or raw_size > limit:  # levels and values can take no more
                raise _Unsupported
            if h.encoding != _PLAIN or h.def_encoding != _RLE or h.rep_encoding != _RLE:
                raise _Unsupported
            if (
                verify
                and h.crc is not None
                and _crc32(memoryview(mm)[body : body + size]) != (h.crc & 0xFFFFFFFF)
            ):
                raise DamagedPage(f"page at byte {file_offset + body - at0} fails its CRC-32 check")
            if codec is None:
                if raw_size != size:
                    raise _Unsupported
                page: memoryview | pa.Buffer = memoryview(mm)[body : body + size]
            else:
                page = pa.decompress(memoryview(mm)[body : body + size], raw_size, codec=codec)
            values_at = self._check_levels(page, nv, phase)
            if len(page) - values_at != nv * self._leaf.dtype.itemsize:
                raise _Unsupported
            # uncompressed: where the values are; compressed: the body, decompressed again
            pages.append(
                (body + values_at, nv, 0, 0) if codec is None else (body, nv, size, raw_size)
            )
            del page
            phase = (phase + nv) % d
            at = body + size
        if at != end or phase != 0 or sum(nv for _, nv, _, _ in pages) != values:
            raise _Unsupported
        return pages

    def _check_levels(self, page: memoryview | pa.Buffer, nv: int, phase: int) -> int:
        """Check a page's repetition and definition levels; return where its values
        start. Repetition 0 must fall exactly at every ``dim``-th value (a new row),
        every definition level must be the maximum (a present value)."""
        buf = memoryview(page)
        rep_len = int.from_bytes(buf[0:4], "little")
        rep = bytes(buf[4 : 4 + rep_len])
        p = 4 + rep_len
        def_len = int.from_bytes(buf[p : p + 4], "little")
        dfn = bytes(buf[p + 4 : p + 4 + def_len])
        key = (phase, nv, rep, dfn)
        if key not in self._verified:
            want_rep = ((np.arange(nv) + phase) % self._dim != 0).astype(np.uint8)
            if not np.array_equal(_hybrid_levels(rep, nv, 1), want_rep):
                raise _Unsupported
            bits = max(1, int(self._leaf.max_def).bit_length())
            if not np.all(_hybrid_levels(dfn, nv, bits) == self._leaf.max_def):
                raise _Unsupported
            if len(self._verified) < _MAX_PATTERNS:
                self._verified.add(key)
        return p + 4 + def_len

    def _blocks(
        self,
        checked: tuple[Any, int, list[tuple[int, int, int, int]]],
        group: int,
        rows: int,
        shift: np.ndarray | None,
    ) -> Iterator[np.ndarray]:
        mm, _, pages = checked
        d = self._dim
        col = self._footer.row_group(group).column(self._leaf.index)
        codec = _CODECS[col.compression]
        dtype = self._leaf.dtype
        left = int(self._footer.row_group(group).num_rows)
        try:
            full = min(rows, left)  # the group's blocks but its last
            out = self._ring.take(full, d, full)
            flat = out.reshape(-1)
            fill = 0
            for at, nv, size, raw_size in pages:
                if codec is None:
                    values = np.frombuffer(mm, dtype=dtype, count=nv, offset=at)
                else:
                    page = pa.decompress(memoryview(mm)[at : at + size], raw_size, codec=codec)
                    values = np.frombuffer(
                        page, dtype=dtype, count=nv, offset=len(page) - nv * dtype.itemsize
                    )
                a = 0
                while a < nv:
                    b = min(nv, a + flat.size - fill)
                    if shift is None:
                        flat[fill : fill + b - a] = values[a:b]
                    elif dtype == np.float32:
                        _subtract_tiled(values[a:b], shift, flat, fill)
                    else:  # doubles: rounded to float32 first, as a block would be
                        flat[fill : fill + b - a] = values[a:b]
                        _subtract_tiled(flat[fill : fill + b - a], shift, flat, fill)
                    fill += b - a
                    a = b
                    if fill == flat.size:
                        left -= out.shape[0]
                        yield out
                        if left:
                            out = self._ring.take(min(rows, left), d, full)
                            flat = out.reshape(-1)
                        fill = 0
                del values
        finally:
            # views of the map must go before it closes
            values = page = None  # type: ignore[assignment]  # noqa: F841
            _close(mm)


def _subtract_tiled(src: np.ndarray, shift: np.ndarray, dest: np.ndarray, at: int) -> None:
    """``dest[at : at + len(src)] = src - shift`` with ``shift`` repeated along the rows
    of ``dest`` (flat, whole rows of ``len(shift)`` values; ``at`` may fall inside a row)."""
    d, n = shift.size, src.size
    i = 0
    phase = at % d
    if phase:  # the end of a row begun by the previous page
        i = min(n, d - phase)
        np.subtract(src[:i], shift[phase : phase + i], out=dest[at : at + i])
    whole = (n - i) // d
    if whole:
        span = slice(at + i, at + i + whole * d)
        np.subtract(
            src[i : i + whole * d].reshape(whole, d), shift, out=dest[span].reshape(whole, d)
        )
        i += whole * d
    if i < n:  # the start of a row the next page ends
        np.subtract(src[i:], shift[: n - i], out=dest[at + i : at + n])


class BlockRing:
    """``size`` float32 block buffers handed out in turn (0: a new array every time): a
    block's memory is written again ``size`` blocks later, so ``size`` must exceed the
    blocks alive at any time. One ring can serve the readers of several files in turn.

    A pass over a large file makes one block per 32 MB; fresh arrays that size are mapped
    and unmapped by the allocator every time, and first touching their pages cost a fifth
    of the projection's time on the VM measured (with numpy's huge-page advice off, as a
    selection runs). Reused buffers are touched once."""

    def __init__(self, size: int) -> None:
        self._size = max(0, size)
        self._buffers: list[np.ndarray] = []
        self._next = 0

    def take(self, rows: int, dim: int, capacity: int) -> np.ndarray:
        """A ``(rows, dim)`` block in the next buffer, which holds at least ``capacity``
        rows (the size of the blocks to come, so that a short last block does not make
        a buffer that the next full one must replace)."""
        if self._size == 0:
            return np.empty((rows, dim), dtype=np.float32)
        if self._buffers and self._buffers[0].shape[1] != dim:
            self._buffers = []
        size = max(rows, capacity)
        if len(self._buffers) < self._size:
            self._buffers.append(np.empty((size, dim), dtype=np.float32))
            return self._buffers[-1][:rows]
        slot = self._next
        self._next = (slot + 1) % self._size
        if self._buffers[slot].shape[0] < rows:
            self._buffers[slot] = np.empty((size, dim), dtype=np.float32)
        return self._buffers[slot][:rows]


def _close(mm: Any) -> None:
    """Unmap ``mm`` (a direct-read buffer needs nothing); if a view of a map is still
    alive (a traceback holding a frame), leave the unmapping to the garbage collector."""
    if isinstance(mm, mmap.mmap):
        with contextlib.suppress(BufferError):
            mm.close()


class _DirectReader:
    """Reads that bypass the kernel's page cache (``O_DIRECT``), into two reused aligned
    buffers: while the caller copies the pages of one chunk out of one buffer, a thread
    reads the next chunk (:attr:`next_range`) into the other. A single pass over a file
    larger than the cache gains nothing from caching it and pays for it: 1M x 3 x 3072
    (37 GB) spent 35 s of kernel time and 6 s of page reclaim on 2 cores, time the
    products then lack. Read one after the other, the disk's time and the copying's
    added up (the projection waited 18 s for its blocks)."""

    _ALIGN = 4096

    def __init__(self, fd: int) -> None:
        self._fd = fd
        self._buffers = [np.empty(0, dtype=np.uint8), np.empty(0, dtype=np.uint8)]
        self._current = 0  # the buffer the last chunk was handed out in
        self._pending: tuple[tuple[int, int], Future[tuple[memoryview, int] | None]] | None = None
        self._pool: ThreadPoolExecutor | None = None
        #: ``(start, length)`` of the chunk the caller will ask for next, if it knows
        self.next_range: tuple[int, int] | None = None

    @classmethod
    def open(cls, path: str | os.PathLike[str]) -> _DirectReader | None:
        flag = getattr(os, "O_DIRECT", 0)
        if not flag:
            return None
        try:
            size = os.stat(path).st_size
            memory = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
        except (OSError, ValueError):
            return None
        if size < DIRECT_MIN_FRACTION * memory:
            return None
        try:
            return cls(os.open(path, os.O_RDONLY | flag))
        except OSError:
            return None

    def read(self, start: int, length: int) -> tuple[memoryview, int] | None:
        """``(bytes, shift)`` with the range at ``shift``, valid until the next call;
        None when the file system refuses direct reads. Starts reading
        :attr:`next_range` into the other buffer before it returns."""
        got: tuple[memoryview, int] | None
        pending, self._pending = self._pending, None
        if pending is not None and pending[0] == (start, length):
            got = pending[1].result()
            self._current = 1 - self._current
        else:
            if pending is not None:
                pending[1].result()  # a read nobody wants: let it finish first
            got = self._read_into(self._current, start, length)
        following, self.next_range = self.next_range, None
        if got is not None and following is not None:
            if self._pool is None:
                self._pool = ThreadPoolExecutor(1, thread_name_prefix="sieve-direct-read")
            spare = 1 - self._current
            self._pending = (following, self._pool.submit(self._read_into, spare, *following))
        return got

    def _read_into(self, which: int, start: int, length: int) -> tuple[memoryview, int] | None:
        a = self._ALIGN
        first = start - start % a
        size = -(-(start + length - first) // a) * a
        if self._buffers[which].size < size + a:
            self._buffers[which] = np.empty(size + a, dtype=np.uint8)
        buffer = self._buffers[which]
        skip = -buffer.ctypes.data % a
        view = buffer[skip : skip + size].data
        done = 0
        try:
            while done < start + length - first:
                got = os.preadv(self._fd, [view[done:]], first + done)
                if got <= 0:
                    return None
                done += got
        except OSError:
            return None
        return view, start - first

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=True)  # a read in flight writes into our buffer
        os.close(self._fd)


class _DiskAhead:
    """A thread that reads byte ranges of a file into a small scratch buffer, so that the
    pages are in the kernel's cache when the mapping touches them (a mapping's page
    faults read from disk one small window at a time, and the kernel's own advice calls
    did not help on the VM measured)."""

    _PIECE = 1 << 20

    def __init__(self, fd: int) -> None:
        self._fd = fd
        self._ranges: queue.SimpleQueue[tuple[int, int] | None] = queue.SimpleQueue()
        self._stopped = threading.Event()
        self._thread = threading.Thread(target=self._run, name="sieve-disk-ahead", daemon=True)
        self._thread.start()

    def read(self, start: int, length: int) -> None:
        self._ranges.put((start, length))

    def stop(self) -> None:
        self._stopped.set()
        self._ranges.put(None)
        self._thread.join()

    def _run(self) -> None:
        scratch = memoryview(bytearray(self._PIECE))
        while not self._stopped.is_set():
            item = self._ranges.get()
            if item is None:
                return
            at, end = item[0], item[0] + item[1]
            while at < end and not self._stopped.is_set():
                try:
                    got = os.preadv(self._fd, [scratch[: min(self._PIECE, end - at)]], at)
                except OSError:
                    return  # only a hint: the reading itself reports any error
                if got <= 0:
                    break
                at += got


# ---- Thrift compact protocol (the page header) ---------------------------------------------

_I16, _I32, _I64 = 4, 5, 6
_STRUCT = 12

#: Field ids kept: PageHeader 1 type, 2 uncompressed size, 3 compressed size, 4 CRC-32,
#: 5 DataPageHeader (1 num_values, 2 encoding, 3 definition level encoding,
#: 4 repetition level encoding). Everything else is skipped.
_DATA_PAGE_FIELDS: dict[int, object] = {1: None, 2: None, 3: None, 4: None}
_PAGE_FIELDS: dict[int, object] = {1: None, 2: None, 3: None, 4: None, 5: _DATA_PAGE_FIELDS}


@dataclass(frozen=True, slots=True)
class _PageHeader:
    """What a data page's header says (-1: the field is absent)."""

    kind: int
    raw_size: int
    size: int
    num_values: int
    encoding: int
    def_encoding: int
    rep_encoding: int
    crc: int | None  # CRC-32 of the page body as stored, when the writer added one
    body: int  # where the page body starts


def _page_header(buf: mmap.mmap, at: int) -> _PageHeader:
    """The page header that starts at ``at``."""
    fields, body = _struct(buf, at, _PAGE_FIELDS)
    data = fields.get(5)
    dph: dict[int, object] = data if isinstance(data, dict) else {}

    def num(d: dict[int, object], key: int) -> int:
        value = d.get(key, -1)
        return value if isinstance(value, int) else -1

    return _PageHeader(
        kind=num(fields, 1),
        raw_size=num(fields, 2),
        size=num(fields, 3),
        num_values=num(dph, 1),
        encoding=num(dph, 2),
        def_encoding=num(dph, 3),
        rep_encoding=num(dph, 4),
        crc=fields[4] if isinstance(fields.get(4), int) else None,  # type: ignore[arg-type]
        body=body,
    )


def _struct(buf: mmap.mmap, at: int, keep: dict[int, object]) -> tuple[dict[int, object], int]:
    out: dict[int, object] = {}
    field = 0
    while True:
        head = buf[at]
        at += 1
        if head == 0:
            return out, at
        kind, delta = head & 0x0F, head >> 4
        if delta:
            field += delta
        else:
            raw, at = read_varint(buf, at)
            field = (raw >> 1) ^ -(raw & 1)
        sub = keep.get(field, False)
        if sub is None and kind in (_I16, _I32, _I64):
            raw, at = read_varint(buf, at)
            out[field] = (raw >> 1) ^ -(raw & 1)
        elif isinstance(sub, dict) and kind == _STRUCT:
            out[field], at = _struct(buf, at, sub)
        else:
            at = _skip(buf, at, kind)


def _skip(buf: mmap.mmap, at: int, kind: int) -> int:
    if kind in (1, 2):  # bool, stored in the type nibble
        return at
    if kind == 3:  # byte
        return at + 1
    if kind in (_I16, _I32, _I64):
        return read_varint(buf, at)[1]
    if kind == 7:  # double
        return at + 8
    if kind == 8:  # binary
        n, at = read_varint(buf, at)
        return at + n
    if kind in (9, 10):  # list, set
        head = buf[at]
        at += 1
        n, item = head >> 4, head & 0x0F
        if n == 15:
            n, at = read_varint(buf, at)
        for _ in range(n):
            at = at + 1 if item in (1, 2) else _skip(buf, at, item)
        return at
    if kind == 11:  # map
        n, at = read_varint(buf, at)
        if n:
            types = buf[at]
            at += 1
            for _ in range(n):
                at = _skip(buf, _skip(buf, at, types >> 4), types & 0x0F)
        return at
    if kind == _STRUCT:
        return _struct(buf, at, {})[1]
    raise ValueError(f"unknown thrift type {kind}")


def _hybrid_levels(data: bytes, count: int, bits: int) -> np.ndarray:
    """``count`` levels of ``bits`` bits from parquet's RLE / bit-packed hybrid encoding."""
    out = np.empty(count, dtype=np.uint8)
    width = (bits + 7) // 8
    done = at = 0
    while done < count:
        if at >= len(data):
            raise ValueError("levels end early")
        head, at = read_varint(data, at)
        if head & 1:  # bit-packed: head >> 1 groups of 8 values
            nbytes = (head >> 1) * bits
            raw = np.frombuffer(data, dtype=np.uint8, count=nbytes, offset=at)
            at += nbytes
            unpacked = np.unpackbits(raw, bitorder="little").reshape(-1, bits)
            values = (unpacked << np.arange(bits, dtype=np.uint8)).sum(axis=1, dtype=np.uint8)
        else:  # a run: head >> 1 repeats of one value
            n = head >> 1
            value = int.from_bytes(data[at : at + width], "little")
            at += width
            values = np.full(n, value, dtype=np.uint8)
        take = min(count - done, values.size)
        out[done : done + take] = values[:take]
        done += take
    return out
