"""The data parquet and the per-camera mp4 that :class:`~sieve.io.lerobot.writer.LeRobotV3Writer`
is filling, and when each rolls over to the next file.

A file is full once it reaches its size limit or holds ``episodes_per_file`` episodes; the
next file is ``file_index + 1`` in the same chunk, or file 0 of the next chunk after
``chunks_size`` files. A camera also starts a new mp4 when an episode's video cannot go
into the current one (encoded frames after copied packets, or packets of another stream).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from sieve.io.lerobot import layout
from sieve.io.lerobot.video import PacketCopyWriter, PacketRun, VideoFileEncoder

__all__ = ["CameraFiles", "DataFiles", "next_file"]


def next_file(chunk: int, file: int, chunks_size: int) -> tuple[int, int]:
    """The (chunk, file) after ``(chunk, file)``."""
    file += 1
    if file >= chunks_size:
        return chunk + 1, 0
    return chunk, file


@dataclass
class DataFiles:
    """The data parquet currently being filled (one row group per episode)."""

    writer: pq.ParquetWriter | None = None
    chunk_index: int = 0
    file_index: int = -1
    bytes_in_file: int = 0
    episodes_in_file: int = 0
    schema: pa.Schema | None = None

    def write(
        self,
        root: Path,
        table: pa.Table,
        *,
        file_size_mb: float,
        episodes_per_file: int | None,
        chunks_size: int,
    ) -> tuple[int, int]:
        """Append one episode's rows under ``root``; return the (chunk, file) they went to."""
        full = self.writer is not None and (
            self.bytes_in_file >= file_size_mb * 1e6
            or (episodes_per_file is not None and self.episodes_in_file >= episodes_per_file)
        )
        if self.writer is None or full:
            if self.writer is not None:
                self.writer.close()
            self.chunk_index, self.file_index = (
                (0, 0)
                if self.file_index < 0
                else next_file(self.chunk_index, self.file_index, chunks_size)
            )
            path = root / layout.data_path_v3(self.chunk_index, self.file_index)
            path.parent.mkdir(parents=True, exist_ok=True)
            self.schema = table.schema
            self.writer = pq.ParquetWriter(str(path), table.schema, compression="snappy")
            self.bytes_in_file = 0
            self.episodes_in_file = 0
        self.writer.write_table(table)  # one row group per episode
        self.bytes_in_file += table.nbytes
        self.episodes_in_file += 1
        return self.chunk_index, self.file_index


@dataclass
class CameraFiles:
    """The mp4 currently being filled for one camera."""

    key: str
    sink: VideoFileEncoder | PacketCopyWriter | None = None
    chunk_index: int = 0
    file_index: int = -1
    episodes_in_file: int = 0
    codec: str | None = None
    first_path: Path | None = None

    def write(
        self,
        root: Path,
        clip: np.ndarray | PacketRun,
        *,
        fps: int,
        shape: list[int],
        vcodec: str | None,
        crf: int,
        file_size_mb: float,
        episodes_per_file: int | None,
        chunks_size: int,
    ) -> tuple[int, int, float, float]:
        """Append one episode's video: frames to encode (``shape`` [H, W, 3]) or packets to copy.

        Returns (chunk, file, from_timestamp, to_timestamp) of the episode in its mp4.
        """
        sink = self.sink
        need_new = sink is None
        if sink is not None:
            size_mb = sink.path.stat().st_size / 1e6 if sink.path.exists() else 0.0
            if size_mb >= file_size_mb or (
                episodes_per_file is not None and self.episodes_in_file >= episodes_per_file
            ):
                need_new = True
            elif isinstance(clip, PacketRun):
                need_new = not (isinstance(sink, PacketCopyWriter) and sink.accepts(clip))
            else:
                need_new = not isinstance(sink, VideoFileEncoder)
        if need_new:
            if sink is not None:
                sink.close()
            self.chunk_index, self.file_index = (
                (0, 0)
                if self.file_index < 0
                else next_file(self.chunk_index, self.file_index, chunks_size)
            )
            path = root / layout.video_path_v3(self.key, self.chunk_index, self.file_index)
            if self.first_path is None:
                self.first_path = path
            if isinstance(clip, PacketRun):
                sink = PacketCopyWriter(path, clip.stream, fps=fps)
            else:
                h, w, _ = shape
                sink = VideoFileEncoder(path, fps=fps, width=w, height=h, vcodec=vcodec, crf=crf)
            self.sink = sink
            self.episodes_in_file = 0
        assert sink is not None
        if isinstance(clip, PacketRun):
            assert isinstance(sink, PacketCopyWriter)
            t0, t1 = sink.add_run(clip)
        else:
            assert isinstance(sink, VideoFileEncoder)
            t0, t1 = sink.add_frames(clip)
        self.episodes_in_file += 1
        return self.chunk_index, self.file_index, t0, t1
