"""PyAV helpers: encode episodes into (shared) mp4 files, decode frames at timestamps,
and copy an episode's packets from one mp4 into another without re-encoding.

Frames are identified by presentation time (pts x time_base, in seconds). A frame at
episode-relative index ``i`` of an episode whose video starts at ``from_ts`` inside its
file lives at ``from_ts + i / fps``; it is matched within half a frame period.
"""

from __future__ import annotations

import logging
from collections import OrderedDict
from dataclasses import dataclass, field
from fractions import Fraction
from pathlib import Path
from typing import Any, cast

import av
import av.error
import numpy as np

from sieve.errors import VideoError

__all__ = [
    "DEFAULT_VCODEC",
    "PacketCopyWriter",
    "PacketRun",
    "VideoFileEncoder",
    "VideoReaderCache",
    "decode_at_timestamps",
    "open_video",
    "pick_codec",
    "probe_video_info",
    "read_packet_run",
    "time_base_of",
]

logger = logging.getLogger(__name__)

# H.264 (libx264): fast to encode at small sizes, quiet, and decoded by PyAV, torchcodec
# and every ffmpeg build lerobot uses. AV1 (libsvtav1, lerobot's own default) can be
# chosen with ``vcodec="libsvtav1"``.
DEFAULT_VCODEC = "libx264"
_FALLBACK_CODECS = ("libx264", "libsvtav1", "libaom-av1", "mpeg4")


def pick_codec(preferred: str | None = None) -> str:
    """The encoder to use: ``preferred`` if PyAV has it, else the first available fallback."""
    available = av.codecs_available
    if preferred is not None:
        if preferred in available:
            return preferred
        raise VideoError(
            f"video codec {preferred!r} is not available in this PyAV build;"
            f" available choices: {[c for c in _FALLBACK_CODECS if c in available]}"
        )
    for codec in _FALLBACK_CODECS:
        if codec in available:
            return codec
    raise VideoError("PyAV has none of the encoders " + ", ".join(_FALLBACK_CODECS))


def open_video(path: Path) -> av.container.InputContainer:
    """Open an mp4 for reading, turning PyAV failures into :class:`VideoError`."""
    if not path.is_file():
        raise VideoError(f"video file {path} is missing; re-download or re-export the dataset")
    try:
        container = av.open(str(path), "r")
    except (av.error.FFmpegError, OSError) as exc:
        raise VideoError(
            f"video file {path} cannot be opened ({exc}); it is corrupt or not an mp4:"
            " re-download or re-encode it"
        ) from exc
    if not container.streams.video:
        container.close()
        raise VideoError(f"video file {path} has no video stream")
    return container


def _encoder_options(codec: str, *, crf: int, gop: int) -> dict[str, str]:
    if codec in ("libx264", "libx265"):
        # No B-frames: packets come in presentation order, which keeps remuxing simple.
        return {"crf": str(crf), "preset": "veryfast", "bf": "0", "g": str(gop), "forced-idr": "1"}
    if codec == "libsvtav1":
        return {"crf": str(crf), "preset": "10", "g": str(gop), "svtav1-params": "log-level=1"}
    if codec == "libaom-av1":
        return {"crf": str(crf), "cpu-used": "8", "g": str(gop)}
    return {"g": str(gop)}


class VideoFileEncoder:
    """Encode one mp4 that holds one or more episodes back to back.

    Every episode starts on a keyframe (forced), so its packets can later be copied into
    another file without decoding. Frame ``k`` of the file has pts ``k / fps`` seconds.
    ``options`` are extra encoder options (they override the defaults).
    """

    def __init__(
        self,
        path: Path,
        *,
        fps: int,
        width: int,
        height: int,
        vcodec: str | None = None,
        crf: int = 18,
        gop: int | None = None,
        pix_fmt: str = "yuv420p",
        options: dict[str, str] | None = None,
    ) -> None:
        self.path = path
        self.fps = int(fps)
        self.width = int(width)
        self.height = int(height)
        self.codec = pick_codec(vcodec)
        path.parent.mkdir(parents=True, exist_ok=True)
        self._container = av.open(str(path), "w")
        self._stream: Any = cast(Any, self._container.add_stream(self.codec, rate=self.fps))
        self._stream.width = self.width
        self._stream.height = self.height
        self._stream.pix_fmt = pix_fmt
        self._stream.codec_context.time_base = Fraction(1, self.fps)
        opts = _encoder_options(
            self.codec, crf=crf, gop=gop if gop is not None else max(2, 2 * self.fps)
        )
        opts.update(options or {})
        self._stream.options = opts
        self.frames_written = 0
        self._closed = False

    @property
    def duration_s(self) -> float:
        return self.frames_written / self.fps

    def add_frames(self, frames: np.ndarray) -> tuple[float, float]:
        """Append one episode's frames ``(T, H, W, 3) uint8``; return its (from, to) seconds."""
        frames = np.asarray(frames)
        if frames.ndim != 4 or frames.shape[-1] != 3 or frames.dtype != np.uint8:
            raise VideoError(
                f"video frames for {self.path.name} must be uint8 (T, H, W, 3), got"
                f" {frames.dtype} {frames.shape}"
            )
        if frames.shape[1:3] != (self.height, self.width):
            raise VideoError(
                f"video frames for {self.path.name} are {frames.shape[2]}x{frames.shape[1]},"
                f" the file was opened for {self.width}x{self.height}"
            )
        start = self.frames_written
        for i, image in enumerate(frames):
            frame = av.VideoFrame.from_ndarray(np.ascontiguousarray(image), format="rgb24")
            frame.pts = start + i
            frame.time_base = Fraction(1, self.fps)
            if i == 0:
                frame.pict_type = av.video.frame.PictureType.I
            for packet in self._stream.encode(frame):
                self._container.mux(packet)
        self.frames_written += len(frames)
        return start / self.fps, self.frames_written / self.fps

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        for packet in self._stream.encode():
            self._container.mux(packet)
        self._container.close()


def probe_video_info(path: Path) -> dict[str, object]:
    """The ``info`` block lerobot stores for a video feature in ``meta/info.json``."""
    container = open_video(path)
    try:
        stream = container.streams.video[0]
        pix_fmt = stream.codec_context.pix_fmt or "yuv420p"
        return {
            "video.height": int(stream.height),
            "video.width": int(stream.width),
            "video.codec": stream.codec_context.codec.canonical_name,
            "video.pix_fmt": pix_fmt,
            "video.fps": round(float(stream.base_rate or stream.average_rate or 0)),
            "video.channels": 3,
            "has_audio": False,
            "is_depth_map": False,
        }
    finally:
        container.close()


def time_base_of(stream: Any) -> Fraction:
    """The stream's time base (PyAV types it as optional; mp4 streams always have one)."""
    tb = stream.time_base
    if tb is None:
        raise VideoError(f"video stream {stream!r} has no time base")
    return Fraction(tb)


def _frame_time(frame: av.VideoFrame) -> float:
    return float((frame.pts or 0) * (frame.time_base or 0))


def decode_at_timestamps(
    container: av.container.InputContainer,
    timestamps: np.ndarray,
    *,
    fps: float,
    what: str,
) -> np.ndarray:
    """Decode the frames at ``timestamps`` (seconds) as uint8 ``(n, H, W, 3)``, in the order given.

    Seeks to the keyframe at or before the first wanted time, then decodes forward; seeks
    again only when the next wanted time is more than two seconds ahead. ``what`` names the
    episode and file in error messages.
    """
    timestamps = np.asarray(timestamps, dtype=np.float64)
    out: list[np.ndarray | None] = [None] * len(timestamps)
    if len(timestamps) == 0:
        stream = container.streams.video[0]
        return np.zeros((0, stream.height, stream.width, 3), dtype=np.uint8)
    stream = container.streams.video[0]
    tol = 0.5 / fps
    order = np.argsort(timestamps, kind="stable")
    pos = 0
    time_base = time_base_of(stream)
    last_time = -np.inf
    allow_reseek = True
    try:
        while pos < len(order):
            target = timestamps[order[pos]]
            container.seek(max(0, int(target / time_base)), stream=stream, backward=True)
            reached = last_time
            last_time = -np.inf
            reseek = False
            first = True
            for frame in container.decode(stream):
                t = _frame_time(frame)
                if first:
                    first = False
                    # Landed on a keyframe no later than where we were: seeking does not
                    # help in this file (long GOPs), so just decode forward from here on.
                    if t <= reached:
                        allow_reseek = False
                last_time = t
                image: np.ndarray | None = None
                while pos < len(order) and t >= timestamps[order[pos]] - tol:
                    want = timestamps[order[pos]]
                    if abs(t - want) > tol:
                        raise VideoError(
                            f"{what}: no video frame at t={want:.4f}s (next frame at {t:.4f}s);"
                            " the video and the parquet disagree about this episode's frames"
                        )
                    if image is None:
                        image = frame.to_ndarray(format="rgb24")
                    out[order[pos]] = image
                    pos += 1
                if pos >= len(order):
                    break
                if allow_reseek and timestamps[order[pos]] - t > 2.0:
                    reseek = True
                    break
            if pos < len(order) and not reseek:
                want = timestamps[order[pos]]
                raise VideoError(
                    f"{what}: the video ends at {last_time:.4f}s, before the frame at"
                    f" t={want:.4f}s; the video has fewer frames than the parquet rows"
                )
    except av.error.FFmpegError as exc:
        raise VideoError(f"{what}: decoding failed ({exc}); the mp4 is corrupt") from exc
    return np.stack(out)  # type: ignore[arg-type]


@dataclass
class PacketRun:
    """An episode's packets demuxed out of an mp4, ready to be copied into another one.

    ``stream`` is the source stream (codec parameters and time base of the packets);
    ``first_pts`` is the pts (in the stream's time base) of the episode's first frame.
    """

    stream: av.video.stream.VideoStream
    packets: list[Any] = field(default_factory=list)
    starts_on_keyframe: bool = False
    first_pts: int = 0

    @property
    def num_frames(self) -> int:
        return len(self.packets)


def read_packet_run(
    container: av.container.InputContainer, from_ts: float, to_ts: float, *, fps: float
) -> PacketRun:
    """Demux (without decoding) the packets whose pts lie in ``[from_ts, to_ts)``."""
    stream = container.streams.video[0]
    tol = 0.5 / fps
    time_base = time_base_of(stream)
    run = PacketRun(stream=stream)
    container.seek(max(0, int(from_ts / time_base)), stream=stream, backward=True)
    for packet in container.demux(stream):
        if packet.pts is None or packet.size == 0:
            continue
        t = float(packet.pts * time_base)
        if t < from_ts - tol:
            continue
        if t >= to_ts - tol:
            # Packets arrive in decode order; without B-frames the first one past the end
            # ends the run. With B-frames a later packet may still belong: keep scanning a
            # little further.
            if packet.dts is not None and float(packet.dts * time_base) >= to_ts + 1.0:
                break
            continue
        if not run.packets:
            run.starts_on_keyframe = bool(packet.is_keyframe) and abs(t - from_ts) <= tol
            run.first_pts = int(packet.pts)
        run.packets.append(packet)
    if run.packets:
        run.first_pts = min(int(p.pts or 0) for p in run.packets)
    return run


def _codec_signature(stream: av.video.stream.VideoStream) -> tuple[object, ...]:
    ctx = stream.codec_context
    return (ctx.name, ctx.width, ctx.height, ctx.pix_fmt, bytes(ctx.extradata or b""))


class PacketCopyWriter:
    """An mp4 filled with packets copied from other mp4s of identical codec parameters."""

    def __init__(self, path: Path, template: av.video.stream.VideoStream, *, fps: int) -> None:
        self.path = path
        self.fps = int(fps)
        path.parent.mkdir(parents=True, exist_ok=True)
        self._container = av.open(str(path), "w")
        # opaque=True copies the codec parameters as they are, without opening an encoder
        # (the template's codec may be a decoder only, e.g. libdav1d for AV1).
        self._stream = self._container.add_stream_from_template(template, opaque=True)
        self._signature = _codec_signature(template)
        self.codec = template.codec_context.name
        self.frames_written = 0
        self._closed = False

    @property
    def duration_s(self) -> float:
        return self.frames_written / self.fps

    def accepts(self, run: PacketRun) -> bool:
        return _codec_signature(run.stream) == self._signature

    def add_run(self, run: PacketRun) -> tuple[float, float]:
        """Append an episode's packets; return its (from, to) seconds in this file."""
        start = self.frames_written
        src_tb = time_base_of(run.stream)
        offset = round(Fraction(start, self.fps) / src_tb)
        for packet in run.packets:
            shift = offset - run.first_pts
            packet.pts = int(packet.pts or 0) + shift
            if packet.dts is not None:
                packet.dts = int(packet.dts) + shift
            packet.stream = self._stream
            packet.time_base = src_tb
            self._container.mux(packet)
        self.frames_written += run.num_frames
        return start / self.fps, self.frames_written / self.fps

    def close(self) -> None:
        if not self._closed:
            self._closed = True
            self._container.close()


class VideoReaderCache:
    """A few open input containers, least recently used closed first."""

    def __init__(self, max_open: int = 4) -> None:
        self._max_open = max_open
        self._open: OrderedDict[Path, av.container.InputContainer] = OrderedDict()

    def get(self, path: Path) -> av.container.InputContainer:
        container = self._open.get(path)
        if container is not None:
            self._open.move_to_end(path)
            return container
        container = open_video(path)
        self._open[path] = container
        while len(self._open) > self._max_open:
            _, old = self._open.popitem(last=False)
            old.close()
        return container

    def discard(self, path: Path) -> None:
        container = self._open.pop(path, None)
        if container is not None:
            container.close()

    def close(self) -> None:
        while self._open:
            _, container = self._open.popitem()
            container.close()
