"""Which episodes' videos can be read, decided from the metadata and the mp4 headers.

The rules (docs/lerobot_io.md, "Videos"):

- Frames are taken by index: frame ``i`` of an episode is the one at
  ``from_timestamp + i / fps`` in its mp4, for ``i`` in ``0..length-1`` (``length`` from
  the episodes table, which agrees with the parquet rows).
- ``to_timestamp`` (v3.0) or the mp4's frame count (v2.x, one file per episode) only has
  to agree with ``length`` within one frame: converted datasets often store a window one
  frame short or long. A larger difference is a metadata problem, named with the field
  that disagrees; ``sieve export --reencode`` works round it (it decodes by index).
- The frames taken by index must exist (the file must not end before the last one) and,
  in a file shared by several episodes, must not reach into the next episode's window.

:func:`probe_videos` checks every asked episode this way without decoding a frame: it
opens each mp4 once and reads its header (frame count, duration). A missing file, one
that does not open, or one too short is a problem no flag fixes; ``sieve export
--skip-missing-video`` leaves those episodes out, ``--no-video`` leaves out the cameras.
"""

from __future__ import annotations

import weakref
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from sieve.errors import DatasetError

if TYPE_CHECKING:
    from sieve.io.episodes import VideoRef
    from sieve.io.protocol import DatasetReader


__all__ = [
    "WINDOW_SLACK_FRAMES",
    "VideoProblem",
    "end_problem",
    "header_of",
    "missing_videos",
    "missing_videos_line",
    "next_window_start",
    "overlap_problem",
    "probe_videos",
    "problem_fixes",
    "problems_summary",
    "window_problem",
]

#: how many frames ``to_timestamp`` (or a v2.x file's frame count) may be off by
WINDOW_SLACK_FRAMES = 1

#: the problem kinds: ``missing`` (no file), ``unreadable`` (does not open as an mp4),
#: ``short`` (the file ends before the episode's last frame, or the frames by index reach
#: into the next episode) and ``window`` (metadata that ``--reencode`` works round)
KINDS = ("missing", "unreadable", "short", "window")


@dataclass(frozen=True)
class VideoProblem:
    """Why one camera of one episode cannot be read as the metadata says."""

    episode: int
    camera: str
    path: str  # relative to the dataset root
    kind: str  # one of KINDS
    detail: str

    def line(self) -> str:
        return f"episode {self.episode} {self.camera}: {self.detail}"


def window_problem(
    ep: int, camera: str, ref: VideoRef, length: int, fps: float, *, file_frames: int = 0
) -> VideoProblem | None:
    """The metadata problem of one episode's video window, or None within one frame.

    v3.0 compares ``to_timestamp - from_timestamp`` with ``length``; v2.x (no
    ``to_timestamp``) compares the mp4's ``file_frames`` (its header; 0: unknown) with it.
    """
    if ref.to_timestamp is not None:
        span = round((ref.to_timestamp - ref.from_timestamp) * fps)
        if abs(span - length) <= WINDOW_SLACK_FRAMES:
            return None
        detail = (
            f"meta/episodes says videos/{camera}/to_timestamp {ref.to_timestamp:.4f}s,"
            f" {span} frames after from_timestamp {ref.from_timestamp:.4f}s at {fps:g} fps,"
            f" but the episode's length is {length} frames; fix to_timestamp, or export"
            " with --reencode (it decodes the frames by index)"
        )
        return VideoProblem(ep, camera, ref.path, "window", detail)
    if file_frames <= 0 or abs(file_frames - length) <= WINDOW_SLACK_FRAMES:
        return None
    if file_frames < length:
        return VideoProblem(
            ep,
            camera,
            ref.path,
            "short",
            f"the video {ref.path} has {file_frames} frames but the episode has {length} rows;"
            " re-download or re-encode the video",
        )
    detail = (
        f"{ref.path} holds {file_frames} frames but the episode's length in the metadata"
        f" is {length}; fix the length, or export with --reencode (it decodes the first"
        f" {length} frames)"
    )
    return VideoProblem(ep, camera, ref.path, "window", detail)


# per reader, per camera, per mp4: the sorted from_timestamp of the episodes in that file
_STARTS: weakref.WeakKeyDictionary[Any, dict[str, dict[str, np.ndarray]]] = (
    weakref.WeakKeyDictionary()
)


def next_window_start(reader: DatasetReader, ep: int, camera: str) -> float | None:
    """Where the next episode stored in the same mp4 as ``ep``'s ``camera`` starts (None:
    none does). Built once per reader and camera from the metadata."""
    per_camera = _STARTS.setdefault(reader, {})
    starts = per_camera.get(camera)
    if starts is None:
        lists: dict[str, list[float]] = {}
        for e in reader.episode_indices.tolist():
            ref = reader.episode(e).videos.get(camera)
            if ref is not None:
                lists.setdefault(ref.path, []).append(ref.from_timestamp)
        starts = per_camera[camera] = {p: np.sort(np.array(v)) for p, v in lists.items()}
    ref = reader.episode(ep).videos[camera]
    here = starts.get(ref.path)
    if here is None:
        return None
    pos = int(np.searchsorted(here, ref.from_timestamp, side="right"))
    return float(here[pos]) if pos < len(here) else None


def overlap_problem(
    reader: DatasetReader, ep: int, camera: str, ref: VideoRef, length: int
) -> VideoProblem | None:
    """A problem when frames ``0..length-1`` by index reach into the next episode's window."""
    following = next_window_start(reader, ep, camera)
    stop = ref.from_timestamp + length / reader.fps
    if following is None or following >= stop - 0.5 / reader.fps:
        return None
    detail = (
        f"its {length} frames from {ref.from_timestamp:.4f}s run to {stop:.4f}s, past the"
        f" start of the next episode in {ref.path} at {following:.4f}s; the video lacks"
        " frames of this episode or from_timestamp is wrong: fix meta/episodes or re-encode"
    )
    return VideoProblem(ep, camera, ref.path, "short", detail)


@dataclass(frozen=True)
class _Header:
    frames: int  # 0: the header does not say
    end_s: float  # where the last frame ends, in seconds (inf: unknown)


def header_of(container: Any) -> _Header:
    """An open mp4's frame count and end time, from its header."""
    from sieve.io.lerobot.video import time_base_of

    stream = container.streams.video[0]
    end = float("inf")
    if stream.duration:
        end = float((int(stream.start_time or 0) + int(stream.duration)) * time_base_of(stream))
    return _Header(frames=int(stream.frames or 0), end_s=end)


def _read_header(path: Path) -> _Header | str:
    """The mp4's frame count and end time from its header, or why it cannot be opened."""
    from sieve.io.lerobot.video import open_video

    try:
        container = open_video(path)
    except DatasetError as exc:
        return str(exc)
    try:
        return header_of(container)
    except (DatasetError, ValueError, TypeError) as exc:
        return f"video file {path} has an unreadable header ({exc})"
    finally:
        container.close()


def end_problem(
    ep: int, camera: str, ref: VideoRef, length: int, fps: float, header: _Header
) -> VideoProblem | None:
    """A problem when the mp4 ends before the episode's last frame by index."""
    last = ref.from_timestamp + (length - 1) / fps
    if last <= header.end_s - 0.5 / fps:
        return None
    there = max(0, round((header.end_s - ref.from_timestamp) * fps))
    detail = (
        f"the video {ref.path} ends at {header.end_s:.4f}s, before the episode's frame"
        f" {length - 1} at {last:.4f}s ({there} of its {length} frames are there);"
        " re-download or re-encode the video"
    )
    return VideoProblem(ep, camera, ref.path, "short", detail)


def _check_one(
    reader: DatasetReader,
    ep: int,
    camera: str,
    headers: dict[str, _Header | str],
    *,
    windows: bool,
) -> VideoProblem | None:
    try:
        ref = reader.episode(ep).videos[camera]
    except KeyError:
        return VideoProblem(ep, camera, "", "missing", "the episode metadata has no video entry")
    path = reader.root / ref.path
    if ref.path not in headers:
        headers[ref.path] = _read_header(path) if path.is_file() else ""
    header = headers[ref.path]
    if header == "":
        return VideoProblem(ep, camera, ref.path, "missing", f"{ref.path} is missing")
    if isinstance(header, str):
        return VideoProblem(ep, camera, ref.path, "unreadable", header)
    length = reader.episode_length(ep)
    problem = window_problem(ep, camera, ref, length, reader.fps, file_frames=header.frames)
    if problem is not None and (windows or problem.kind != "window"):
        return problem
    problem = end_problem(ep, camera, ref, length, reader.fps, header)
    return problem or overlap_problem(reader, ep, camera, ref, length)


def probe_videos(
    reader: DatasetReader,
    episodes: Iterable[int],
    *,
    windows: bool = True,
    max_files: int | None = None,
) -> list[VideoProblem]:
    """Every video problem of ``episodes`` (all cameras), without decoding: one header
    read per mp4. ``windows=False`` leaves out the metadata problems ``--reencode`` works
    round (a to_timestamp or length off by more than a frame). After ``max_files`` headers
    the remaining files are only checked to exist."""
    headers: dict[str, _Header | str] = {}
    seen: dict[str, bool] = {}
    problems = []
    for ep in episodes:
        for camera in reader.cameras:
            if max_files is not None and len(headers) >= max_files:
                problem = _missing_one(reader, int(ep), camera, seen)
            else:
                problem = _check_one(reader, int(ep), camera, headers, windows=windows)
            if problem is not None:
                problems.append(problem)
    return problems


def _missing_one(
    reader: DatasetReader, ep: int, camera: str, seen: dict[str, bool]
) -> VideoProblem | None:
    """A ``missing`` problem when the camera's mp4 does not exist (``seen``: per file)."""
    ref = reader.episode(ep).videos.get(camera)
    if ref is None:
        return VideoProblem(ep, camera, "", "missing", "the episode metadata has no video entry")
    if ref.path not in seen:
        seen[ref.path] = (reader.root / ref.path).is_file()
    if not seen[ref.path]:
        return VideoProblem(ep, camera, ref.path, "missing", f"{ref.path} is missing")
    return None


def missing_videos(reader: DatasetReader) -> list[VideoProblem]:
    """The cameras of ``reader``'s episodes whose mp4 does not exist (one ``stat`` per
    file; nothing is opened). Empty for a dataset without video files (RLDS images)."""
    if reader.frames_are_images or not reader.cameras:
        return []
    seen: dict[str, bool] = {}
    problems = []
    for ep in reader.episode_indices.tolist():
        for camera in reader.cameras:
            problem = _missing_one(reader, int(ep), camera, seen)
            if problem is not None:
                problems.append(problem)
    return problems


def missing_videos_line(reader: DatasetReader, problems: Sequence[VideoProblem]) -> str:
    """One line saying which episodes have no video and what that means."""
    episodes = sorted({p.episode for p in problems})
    shown = ", ".join(str(e) for e in episodes[:5]) + (", ..." if len(episodes) > 5 else "")
    files = sorted({p.path for p in problems if p.path})
    return (
        f"{len(episodes)} of {reader.num_episodes} episodes have missing video files"
        f" ({len(files)} files, e.g. {files[0] if files else '-'}; episodes {shown}):"
        " the proprio encoder does not need them; encoders that read frames, the report's"
        " gallery and `sieve export` do (it takes --skip-missing-video or --no-video)"
    )


def problems_summary(problems: Sequence[VideoProblem], *, first: int = 3) -> str:
    """``N episodes (M videos): episode 3 cam: why; ...; and K more``: one line."""
    episodes = sorted({p.episode for p in problems})
    shown = "; ".join(p.line() for p in problems[:first])
    more = f"; and {len(problems) - first} more" if len(problems) > first else ""
    return f"{len(episodes)} episode(s) ({len(problems)} video(s)): {shown}{more}"


def problem_fixes(problems: Sequence[VideoProblem]) -> str:
    """What to do about ``problems``, by their kinds."""
    kinds = {p.kind for p in problems}
    fixes = []
    if kinds & {"missing", "unreadable", "short"}:
        fixes.append("re-download the videos")
    if "window" in kinds:
        fixes.append("pass --reencode (decodes by frame index, for the metadata problems)")
    fixes.append("pass --skip-missing-video to export the other episodes")
    fixes.append("or --no-video to export without cameras")
    return ", ".join(fixes)
