"""Export selected episodes of a LeRobot dataset (any version) as a new LeRobot dataset.

The format: ``version=None`` keeps the source's (v2.1 and v2.0 give v2.1, v3.0 gives
v3.0, RLDS gives v3.0); ``"v2.1"`` or ``"v3.0"`` chooses one. v2.0 becomes v2.1 because
v2.1 is v2.0 with per-episode stats added (``meta/episodes_stats.jsonl``): every reader of
v2.0 reads it, and lerobot's v2.1 code reads v2.0 only with a warning to convert it.

What happens, exactly:

- Episodes are written in ascending order of their original index and renumbered
  0..n-1; ``meta/sieve_export.json`` records ``original_episode_index[new] = old`` (and the
  source path, version and fingerprint).
- Parquet rows are copied value for value. ``episode_index`` becomes the new index,
  ``index`` is renumbered to run 0..N-1 over the new dataset, ``frame_index`` and
  ``timestamp`` restart at 0 per episode (``frame_index / fps``), ``task_index`` points into
  the new task table (only the tasks of the kept episodes, numbered in the order the kept
  episodes list them). An episode keeps every task it has: its ``tasks`` list and each
  frame's task (the source's per-frame ``task_index``, which may change within an episode).
- Video is not re-encoded where the format allows: an episode's compressed packets are
  demuxed from the source mp4 (v2.x: its own file; v3.0: the time range
  ``[from_timestamp, to_timestamp)`` of the shared file) and muxed into the new shared
  mp4 with shifted timestamps. This needs the episode to start on a keyframe (true for
  files lerobot and SIEVE write) and its packet count to equal its length. A v2.1
  export writes one mp4 per episode: from a v2.x source whose mp4 holds exactly the
  episode, the file is copied byte for byte; from a v3.0 source the episode's packets
  go into a file of their own. Otherwise
  that one episode is decoded and re-encoded (logged as a warning and listed in
  ``sieve_export.json``), and it goes into a file of its own, since one mp4 cannot mix
  codec settings. Episodes whose copied packets come from files with different codec
  parameters likewise start a new mp4.
- Before anything is written, every selected episode's videos are checked from the
  metadata and the mp4 headers (:mod:`sieve.io.lerobot.video_check`): all problems are
  listed in one error. ``skip_missing_video=True`` leaves those episodes out (listed in
  ``sieve_export.json`` under ``skipped_episodes``); ``no_video=True`` writes no cameras.
  Frames are taken by index from ``from_timestamp``; a ``to_timestamp`` off by one frame
  is accepted, a larger difference needs ``reencode=True``.
- Numeric per-frame features are kept; non-numeric ones (``image`` columns, strings)
  cannot be copied by this exporter and are dropped with a warning (listed in
  ``sieve_export.json``).
- Files of the source the export does not interpret (``meta/modality.json``, per-episode
  annotations, ...) are carried over by :mod:`sieve.io.lerobot.carry`: JSON Lines keyed
  by ``episode_index`` are cut to the kept episodes and renumbered, the rest copied as
  they are; ``sieve_export.json`` lists which is which under ``carried_files``.
- Stats (``meta/stats.json``, and the per-episode stats of either format) are computed
  from the rows written, not copied from the source.
- Everything is written to a temporary directory next to ``out`` and renamed at the end:
  an error or interrupt leaves no partial dataset.
"""

from __future__ import annotations

import json
import logging
import os
import re
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, cast

import numpy as np

from sieve._version import __version__
from sieve.errors import ConfigError, DatasetFormatError, EpisodeDataError, VideoError
from sieve.io.lerobot import layout
from sieve.io.lerobot.carry import CarriedFiles, carry_files
from sieve.io.lerobot.video import PacketRun, time_base_of
from sieve.io.lerobot.video_check import probe_videos, problem_fixes, problems_summary
from sieve.io.lerobot.writer import LeRobotV3Writer
from sieve.io.lerobot.writer_v2 import CODEBASE_V21, LeRobotV2Writer, VideoFileCopy
from sieve.io.output_guard import check_dataset_output
from sieve.io.protocol import DatasetReader

__all__ = [
    "OUTPUT_VERSIONS",
    "ExportResult",
    "SelectionFile",
    "check_selection_dataset",
    "export_subset",
    "load_selection",
    "output_version",
    "read_selection_file",
    "training_episodes_arg",
]

logger = logging.getLogger(__name__)

#: the LeRobot versions an export can write
OUTPUT_VERSIONS = (layout.CODEBASE_V3, CODEBASE_V21)

_WRITABLE = {"float16", "float32", "float64", "int8", "int16", "int32", "int64", "uint8", "bool"}


@dataclass
class ExportResult:
    """What :func:`export_subset` wrote."""

    root: Path
    original_episode_index: list[int]
    num_frames: int
    videos_copied: int = 0
    videos_reencoded: list[dict[str, Any]] = field(default_factory=list)
    dropped_features: list[str] = field(default_factory=list)
    #: episodes left out by ``skip_missing_video``: ``{"episode", "camera", "reason"}``
    skipped_episodes: list[dict[str, Any]] = field(default_factory=list)
    #: the cameras left out by ``no_video``
    dropped_cameras: list[str] = field(default_factory=list)
    #: the LeRobot version written
    version: str = layout.CODEBASE_V3
    #: the source's files carried over (None: the source is not LeRobot)
    carried: CarriedFiles | None = None

    @property
    def num_episodes(self) -> int:
        return len(self.original_episode_index)


@dataclass(frozen=True)
class SelectionFile:
    """What a ``--selection`` file holds: the episodes, and the dataset it was made on."""

    path: Path
    episodes: list[int]
    #: ``dataset.fingerprint`` of a ``selection.json`` (None for plain lists)
    dataset_fingerprint: str | None = None
    dataset_path: str | None = None


_INTEGER = re.compile(r"^[+]?\d+$")


def read_selection_file(path: str | os.PathLike[str]) -> SelectionFile:
    """Parse a selection strictly.

    Accepted: a ``selection.json`` from ``sieve select`` (its ``selected_episodes``), a JSON
    list of integers, or a text file of non-negative integers separated by whitespace,
    commas or newlines (``#`` starts a comment). Anything else (a truncated JSON document,
    a binary file, a token that is not an integer, no episodes at all) is a
    :class:`ConfigError` naming the file and the problem.
    """
    path = Path(path)
    if not path.exists():
        raise ConfigError(f"selection file {path} does not exist")
    if not path.is_file():
        raise ConfigError(f"selection {path} is not a file; pass selection.json or a list file")
    raw = path.read_bytes()
    try:
        text = raw.decode("utf-8-sig")  # a byte-order mark (Windows editors) is fine
    except UnicodeDecodeError:
        text = None
    if text is None or "\x00" in text:
        raise ConfigError(
            f"{path} is not a text file; pass the selection.json written by `sieve select`,"
            " a JSON list of episode indices, or one index per line"
        )
    stripped = text.lstrip()
    fingerprint = dataset_path = None
    values: Any
    if stripped[:1] in ("[", "{"):
        try:
            values = json.loads(text)
        except json.JSONDecodeError as exc:
            raise ConfigError(
                f"{path} starts like JSON but is not valid JSON ({exc.msg} at line {exc.lineno},"
                f" column {exc.colno}); is the file truncated? Write it again"
            ) from None
        except RecursionError:
            raise ConfigError(
                f"{path} is JSON nested too deeply to be a selection; pass the selection.json"
                " written by `sieve select` or a flat list of episode indices"
            ) from None
        if isinstance(values, dict):
            if "selected_episodes" not in values:
                raise ConfigError(
                    f"{path} is a JSON object without 'selected_episodes' (keys:"
                    f" {sorted(values)}); pass the selection.json written by `sieve select` or"
                    " a list of episode indices"
                )
            dataset = values.get("dataset")
            if isinstance(dataset, dict):
                fingerprint = dataset.get("fingerprint")
                dataset_path = dataset.get("path")
            values = values["selected_episodes"]
        if not isinstance(values, list):
            raise ConfigError(
                f"{path}: expected a list of episode indices, got {type(values).__name__}"
            )
    else:
        values = []
        for line in text.splitlines():
            line = line.split("#", 1)[0]
            values += [t for t in line.replace(",", " ").split() if t]
    episodes = []
    for v in values:
        ok = (isinstance(v, int) and not isinstance(v, bool) and v >= 0) or (
            isinstance(v, str) and _INTEGER.match(v) is not None
        )
        if not ok:
            raise ConfigError(f"{path}: {v!r} is not an episode index (a non-negative integer)")
        episodes.append(int(v))
    if not episodes:
        raise ConfigError(f"{path} lists no episodes; nothing to export")
    return SelectionFile(
        path=path,
        episodes=episodes,
        dataset_fingerprint=str(fingerprint) if fingerprint else None,
        dataset_path=str(dataset_path) if dataset_path else None,
    )


def load_selection(path: str | os.PathLike[str]) -> list[int]:
    """The episode indices of a selection file (see :func:`read_selection_file`)."""
    return read_selection_file(path).episodes


def check_selection_dataset(
    selection: SelectionFile, reader: DatasetReader, *, force: bool = False
) -> None:
    """Refuse a selection made on another dataset (its recorded fingerprint differs)."""
    if selection.dataset_fingerprint is None:
        return
    actual = reader.fingerprint()
    if selection.dataset_fingerprint == actual:
        return
    where = f" ({selection.dataset_path})" if selection.dataset_path else ""
    message = (
        f"{selection.path} was made on another dataset{where}: its fingerprint"
        f" {selection.dataset_fingerprint} differs from {reader.root}'s {actual}"
    )
    if force:
        logger.warning("%s; exporting anyway (--force)", message)
        return
    raise ConfigError(f"{message}; pass the dataset it was made on, or --force to export anyway")


def training_episodes_arg(episodes: Iterable[int]) -> str:
    """The lerobot training flag that trains on these episodes of the original dataset."""
    return "--dataset.episodes=[" + ",".join(str(int(e)) for e in episodes) + "]"


def _sample_indices(length: int, n: int = 8) -> np.ndarray:
    return np.unique(np.linspace(0, length - 1, num=min(n, length)).round().astype(np.int64))


def output_version(source_version: str, asked: str | None = None) -> str:
    """The LeRobot version an export of a ``source_version`` dataset writes: ``asked``
    (one of :data:`OUTPUT_VERSIONS`), or by default the source's (v2.0 -> v2.1, RLDS ->
    v3.0)."""
    if asked is None:
        return CODEBASE_V21 if source_version in ("v2.0", "v2.1") else layout.CODEBASE_V3
    if asked not in OUTPUT_VERSIONS:
        raise ConfigError(
            f"cannot export as LeRobot {asked!r}; choose one of {list(OUTPUT_VERSIONS)}"
        )
    return asked


def export_subset(
    dataset: DatasetReader | str | os.PathLike[str],
    episodes: Sequence[int],
    out: str | os.PathLike[str],
    *,
    overwrite: bool = False,
    reencode: bool = False,
    vcodec: str | None = None,
    progress: Callable[[Iterable[int]], Iterable[int]] | None = None,
    skip_missing_video: bool = False,
    no_video: bool = False,
    version: str | None = None,
) -> ExportResult:
    """Write the ``episodes`` of ``dataset`` as a new LeRobot dataset at ``out``.

    ``version`` is the LeRobot version to write (``"v3.0"`` or ``"v2.1"``; None: the
    source's, see :func:`output_version`). ``reencode=True`` decodes and re-encodes every
    video (with ``vcodec``) instead of copying, taking frames by index whatever
    ``to_timestamp`` says. ``skip_missing_video=True`` leaves out the episodes whose
    videos cannot be read; ``no_video=True`` writes the numeric data only. See the
    module docstring.
    """
    reader = _export_reader(dataset)
    target = output_version(reader.version, version)
    out = Path(out)
    wanted = _wanted_episodes(reader, episodes)
    out = check_dataset_output(out, inputs=[reader.root], overwrite=overwrite)  # links followed

    keep, dropped = _export_features(reader, no_video=no_video)
    fps = reader.fps
    if fps != int(fps):
        raise DatasetFormatError(
            f"{reader.root}: fps {fps} is not an integer; LeRobot {target} needs one"
        )
    images = reader.frames_are_images
    cameras = [k for k, v in keep.items() if v["dtype"] == "video"]
    result = ExportResult(
        root=out,
        original_episode_index=wanted,
        num_frames=0,
        dropped_features=dropped,
        version=target,
    )
    result.dropped_cameras = [c for c in reader.cameras if c not in cameras]
    if cameras and not images:
        wanted = _drop_video_problems(reader, wanted, result, reencode, skip_missing_video)
    writer_class = LeRobotV2Writer if target == CODEBASE_V21 else LeRobotV3Writer
    with writer_class(
        out,
        fps=int(fps),
        features=keep,
        robot_type=reader.robot_type,
        vcodec=vcodec,
        overwrite=overwrite,
        command="export",
    ) as writer:
        iterator: Iterable[int] = progress(wanted) if progress is not None else wanted
        _write_episodes(reader, writer, iterator, result, cameras, reencode=reencode)
        if reader.version in layout.SUPPORTED_VERSIONS:  # RLDS has no files to carry
            result.carried = carry_files(reader.root, reader.info, wanted, writer)
        writer.add_meta_file(layout.SIEVE_EXPORT_PATH, _export_meta(reader, wanted, result))
    logger.info(
        "exported %d episodes (%d frames) to %s as LeRobot %s; %d videos copied, %d re-encoded",
        len(wanted),
        result.num_frames,
        out,
        target,
        result.videos_copied,
        len(result.videos_reencoded),
    )
    return result


def _write_episodes(
    reader: DatasetReader,
    writer: LeRobotV3Writer,
    episodes: Iterable[int],
    result: ExportResult,
    cameras: list[str],
    *,
    reencode: bool,
) -> None:
    """Hand each of ``episodes`` to ``writer`` (numeric rows and videos); count them in
    ``result``."""
    images = reader.frames_are_images
    data_columns = list(writer.data_columns)
    codecs: dict[str, tuple[str, int]] = {}  # camera -> (codec of the copied packets, episode)
    by_index = reader.decode_by_index
    reader.decode_by_index = by_index or reencode  # --reencode: the window is not needed
    # the per-frame task of a LeRobot source (RLDS has an episode's task only)
    frame_tasks = reader.version in layout.SUPPORTED_VERSIONS and "task_index" in reader.features
    read_columns = [*data_columns, "task_index"] if frame_tasks else data_columns
    try:
        for ep in episodes:
            data = reader.read_episode(ep, read_columns)
            source_tasks = data.pop("task_index") if frame_tasks else None
            length = reader.episode_length(ep)
            videos, samples = _episode_videos(
                reader,
                ep,
                length,
                result,
                codecs,
                cameras,
                images=images,
                reencode=reencode,
                own_files=isinstance(writer, LeRobotV2Writer),
            )
            tasks, positions = _episode_tasks(reader, ep, source_tasks)
            if isinstance(writer, LeRobotV2Writer):
                writer.add_episode(
                    data, task=tasks, videos=videos, frame_samples=samples, frame_tasks=positions
                )
            else:  # whole files are handed only to a writer of one mp4 per episode
                clips = cast(dict[str, np.ndarray | PacketRun], videos)
                writer.add_episode(
                    data, task=tasks, videos=clips, frame_samples=samples, frame_tasks=positions
                )
            result.num_frames += length
    finally:
        reader.decode_by_index = by_index


def _episode_tasks(
    reader: DatasetReader, ep: int, task_index: np.ndarray | None
) -> tuple[list[str], np.ndarray | None]:
    """Episode ``ep``'s tasks (those its metadata lists, then any other a frame has, by
    first frame) and each frame's position among them, from the source's per-frame
    ``task_index`` (None: every frame has the first task)."""
    tasks = list(dict.fromkeys(reader.episode(ep).tasks)) or [reader.episode_task(ep)]
    if task_index is None:
        return tasks, None
    source = np.asarray(task_index).reshape(-1).astype(np.int64)
    values, first = np.unique(source, return_index=True)
    texts = []
    for value, frame in zip(values.tolist(), first.tolist(), strict=True):
        text = reader.task_by_index.get(value)
        if text is None:
            raise EpisodeDataError(
                f"episode {ep}: task_index {value} at frame {frame} is not in the task table"
                f" of {reader.root} (task indices {sorted(reader.task_by_index)[:10]}); add the"
                f" task to meta/tasks, or leave episode {ep} out of the selection"
            )
        texts.append(text)
    for k in np.argsort(first, kind="stable"):
        if texts[k] not in tasks:
            tasks.append(texts[k])
    lookup = np.array([tasks.index(text) for text in texts], dtype=np.int64)
    return tasks, lookup[np.searchsorted(values, source)]


def _export_reader(dataset: DatasetReader | str | os.PathLike[str]) -> DatasetReader:
    """``dataset`` itself if it is a reader, else the dataset opened at that path."""
    if not isinstance(dataset, str | os.PathLike):
        return dataset
    # imported here: sieve.io.dispatch builds on this package (its __init__ imports export)
    from sieve.io.dispatch import open_dataset

    return open_dataset(dataset)


def _wanted_episodes(reader: DatasetReader, episodes: Sequence[int]) -> list[int]:
    """The selected episodes, sorted and without repeats; refuses an empty selection and
    episodes that do not exist in ``reader`` or have no frames."""
    if not episodes:
        raise ConfigError("the selection is empty: nothing to export")
    wanted = sorted(set(int(e) for e in episodes))
    if len(wanted) != len(episodes):
        logger.warning(
            "the selection lists %d episodes more than once", len(episodes) - len(wanted)
        )
    unknown = [e for e in wanted if e not in set(reader.episode_indices.tolist())]
    if unknown:
        lo, hi = int(reader.episode_indices[0]), int(reader.episode_indices[-1])
        raise EpisodeDataError(
            f"selected episode(s) {unknown[:10]} do not exist in {reader.root}"
            f" ({reader.num_episodes} episodes, indices {lo}..{hi}); was the selection made"
            " on another dataset?"
        )
    empty = [e for e in wanted if reader.episode_length(e) == 0]
    if empty:
        raise EpisodeDataError(f"selected episode(s) {empty[:10]} are empty (0 frames); drop them")
    return wanted


def _drop_video_problems(
    reader: DatasetReader,
    wanted: list[int],
    result: ExportResult,
    reencode: bool,
    skip: bool,
) -> list[int]:
    """``wanted`` less the episodes whose videos cannot be read (``skip``), recorded in
    ``result``; without ``skip`` a :class:`VideoError` that lists every problem."""
    problems = probe_videos(reader, wanted, windows=not reencode)
    if not problems:
        return wanted
    summary = problems_summary(problems)
    if not skip:
        raise VideoError(
            f"{reader.root}: video problems in {summary} (of {len(wanted)} selected episodes);"
            f" {problem_fixes(problems)}"
        )
    bad = sorted({p.episode for p in problems})
    kept = [e for e in wanted if e not in set(bad)]
    if not kept:
        raise VideoError(
            f"{reader.root}: every selected episode has a video problem ({summary});"
            " re-download the videos or pass --no-video to export without cameras"
        )
    logger.warning("leaving out %s (--skip-missing-video)", summary)
    result.skipped_episodes = [
        {"episode": p.episode, "camera": p.camera, "reason": p.detail} for p in problems
    ]
    result.original_episode_index = kept
    return kept


def _export_features(
    reader: DatasetReader, *, no_video: bool = False
) -> tuple[dict[str, dict[str, Any]], list[str]]:
    """The features the export writes (cameras unless ``no_video``, and numeric columns;
    index columns are left to the writer) and the names of the non-numeric ones it drops
    (logged as a warning)."""
    keep: dict[str, dict[str, Any]] = {}
    dropped = []
    for name, feat in reader.features.items():
        if feat.is_video:
            if no_video:
                continue
            keep[name] = {"dtype": "video", "shape": list(feat.shape), "names": feat.names}
        elif name in layout.INDEX_COLUMNS:
            continue
        elif feat.dtype in _WRITABLE:
            keep[name] = {"dtype": feat.dtype, "shape": list(feat.shape), "names": feat.names}
        else:
            dropped.append(name)
    if dropped:
        logger.warning("dropping non-numeric features %s (not supported by the exporter)", dropped)
    return keep, dropped


def _episode_videos(
    reader: DatasetReader,
    ep: int,
    length: int,
    result: ExportResult,
    codecs: dict[str, tuple[str, int]],
    cameras: list[str],
    *,
    images: bool,
    reencode: bool,
    own_files: bool = False,
) -> tuple[dict[str, np.ndarray | PacketRun | VideoFileCopy], dict[str, np.ndarray]]:
    """Episode ``ep``'s video per camera of ``cameras`` (copied packets, decoded frames to
    re-encode or, for a writer of one mp4 per episode (``own_files``), the source's own
    mp4 when it holds just this episode) and the sample frames of the copied ones; counts
    each in ``result``."""
    videos: dict[str, np.ndarray | PacketRun | VideoFileCopy] = {}
    samples: dict[str, np.ndarray] = {}
    for cam in cameras:
        if images:
            clip, reason = None, "the source stores images (RLDS): encoded to video"
        elif reencode:
            clip, reason = None, "re-encoding was asked for"
        else:
            clip, reason = _copyable(reader, ep, cam)
        if clip is not None and not own_files:  # one mp4 per episode may change codec
            _check_one_codec(codecs, reader, ep, cam, clip)
        if clip is None:
            if not images:
                logger.warning("episode %d, camera %s: re-encoding (%s)", ep, cam, reason)
            videos[cam] = reader.read_frames(ep, cam, np.arange(length))
            result.videos_reencoded.append({"episode": ep, "camera": cam, "reason": reason})
        else:
            whole = own_files and _whole_file(reader, ep, cam, length)
            videos[cam] = VideoFileCopy(reader.video_path(ep, cam), length) if whole else clip
            samples[cam] = reader.read_frames(ep, cam, _sample_indices(length))
            result.videos_copied += 1
    return videos, samples


def _whole_file(reader: DatasetReader, ep: int, cam: str, length: int) -> bool:
    """Whether episode ``ep``'s mp4 of ``cam`` is its own (v2.x) and holds just its
    ``length`` frames, so that the file can be copied as it is."""
    if reader.version == layout.CODEBASE_V3:
        return False
    ref = reader.episode(ep).videos[cam]
    if ref.from_timestamp != 0.0:
        return False
    return reader.video_frame_count(ep, cam) == length


def _export_meta(reader: DatasetReader, wanted: list[int], result: ExportResult) -> dict[str, Any]:
    """The content of ``meta/sieve_export.json``."""
    return {
        "sieve_version": __version__,
        "source": os.path.realpath(reader.root),
        "source_version": reader.version,
        "source_fingerprint": reader.fingerprint(),
        **({"source_split": reader.split} if reader.split else {}),
        **_tfds_ids(reader, wanted),
        "version": result.version,
        "num_episodes": len(wanted),
        "original_episode_index": wanted,
        "videos_copied": result.videos_copied,
        "videos_reencoded": result.videos_reencoded,
        "dropped_features": result.dropped_features,
        "skipped_episodes": result.skipped_episodes,
        "dropped_cameras": result.dropped_cameras,
        "carried_files": (result.carried or CarriedFiles()).as_json(),
    }


def _tfds_ids(reader: DatasetReader, wanted: list[int]) -> dict[str, list[str]]:
    """``source_tfds_id``: each exported episode's TFDS id, where the source has them."""
    ids = [reader.tfds_id(e) for e in wanted]
    if not ids or any(i is None for i in ids):  # not a TFDS source (LeRobot)
        return {}
    return {"source_tfds_id": [str(i) for i in ids]}


def _check_one_codec(
    codecs: dict[str, tuple[str, int]], reader: DatasetReader, ep: int, cam: str, run: PacketRun
) -> None:
    """One camera of a LeRobot v3.0 dataset has one codec: refuse to copy a mix."""
    codec = run.stream.codec_context.codec
    name = str(getattr(codec, "canonical_name", None) or codec.name)  # "av1", not "libdav1d"
    first = codecs.setdefault(cam, (name, ep))
    if first[0] != name:
        raise ConfigError(
            f"camera {cam!r} of {reader.root} mixes video codecs: episode {first[1]} is"
            f" {first[0]}, episode {ep} is {name} ({reader.video_path(ep, cam)}); a LeRobot"
            " v3.0 camera has one codec, so the packets cannot be copied as they are. Pass"
            " --reencode (optionally --vcodec) to re-encode the selection with one codec"
        )


def _copyable(reader: DatasetReader, ep: int, cam: str) -> tuple[PacketRun | None, str]:
    """The episode's packets if they can be copied as they are, else (None, why not).

    The packets are those of the frames by index (``length`` frames from
    ``from_timestamp``), whatever ``to_timestamp`` says within the reader's rules."""
    run = reader.video_packets(ep, cam)
    if run is None:  # frames are images (the caller encodes those)
        return None, "the source stores images: encoded to video"
    path = reader.video_path(ep, cam)
    length = reader.episode_length(ep)
    if run.num_frames != length:
        return None, f"{run.num_frames} packets in the source time range, {length} frames expected"
    if not run.starts_on_keyframe:
        return None, f"the episode does not start on a keyframe in {path.relative_to(reader.root)}"
    tb = time_base_of(run.stream)
    pts = np.sort(np.array([int(p.pts or 0) for p in run.packets], dtype=np.int64))
    times = (pts - run.first_pts) * float(tb)
    expected = np.arange(length) / reader.fps
    if np.abs(times - expected).max(initial=0.0) > 0.5 / reader.fps:
        return None, "the source frame times are not evenly spaced at the dataset fps"
    return run, ""
