"""The primitive gallery: for each primitive, a few member segments' start/middle/end frames.

Frames come from the dataset's camera through :func:`sieve.io.dispatch.open_dataset`
and are embedded as small JPEG data URIs, encoded with PyAV's MJPEG encoder (a core
dependency, so no imaging library is needed). Anything that keeps the gallery from being
drawn (no dataset, no camera, unreadable video) becomes a notice in the report rather
than a failed report.
"""

from __future__ import annotations

import base64
import logging
from dataclasses import dataclass, field
from fractions import Fraction
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import pyarrow.compute as pc

from sieve.errors import ConfigError, SieveError
from sieve.report.data import RunData

if TYPE_CHECKING:
    from sieve.io.protocol import DatasetReader

__all__ = ["Gallery", "GalleryExample", "GalleryPrimitive", "build_gallery", "encode_jpeg"]

log = logging.getLogger(__name__)


@dataclass
class GalleryExample:
    episode: int
    segment: int
    start: int
    end: int
    """Exclusive, as in segments.parquet."""
    kept: bool
    frames: list[tuple[int, str]] = field(default_factory=list)
    """(frame index, data URI) for the start, middle and last frame."""


@dataclass
class GalleryPrimitive:
    primitive: int
    segments: int
    episodes: int
    mean_length: float
    examples: list[GalleryExample] = field(default_factory=list)


@dataclass
class Gallery:
    primitives: list[GalleryPrimitive]
    notice: str = ""
    """Why the gallery is empty or partial ("" when complete)."""
    camera: str | None = None
    dataset: str | None = None


def encode_jpeg(image: np.ndarray, *, width: int, quality: int = 4) -> str:
    """An (H, W, 3) uint8 image scaled to ``width`` px as a ``data:image/jpeg`` URI.

    ``quality`` is the MJPEG quantiser scale (2 = best ... 31 = worst).
    """
    av = __import__("av")
    if image.ndim != 3 or image.shape[2] != 3 or image.dtype != np.uint8:
        raise ValueError(f"expected an (H, W, 3) uint8 image, got {image.shape} {image.dtype}")
    h, w = image.shape[:2]
    out_w = max(2, min(width, w) // 2 * 2)
    out_h = max(2, round(h * out_w / w) // 2 * 2)
    frame = av.VideoFrame.from_ndarray(np.ascontiguousarray(image), format="rgb24")
    frame = frame.reformat(width=out_w, height=out_h, format="yuvj420p", interpolation="AREA")
    codec = av.CodecContext.create("mjpeg", "w")
    codec.width, codec.height = out_w, out_h
    codec.pix_fmt = "yuvj420p"
    codec.time_base = Fraction(1, 25)
    codec.options = {"qmin": str(quality), "qmax": str(quality)}
    data = b"".join(bytes(p) for p in [*codec.encode(frame), *codec.encode(None)])
    return "data:image/jpeg;base64," + base64.b64encode(data).decode("ascii")


def _pick_examples(run: RunData, per_primitive: int, seed: int) -> list[GalleryPrimitive]:
    """Up to ``per_primitive`` segments per primitive, from distinct episodes, seeded."""
    assert run.segments is not None
    seg = run.segments
    eps = seg.column("episode_index").to_numpy().astype(np.int64)
    idx = seg.column("segment_index").to_numpy().astype(np.int64)
    # Runs from `--features` alone know no frame spans (null): such segments are counted
    # but never shown.
    start = pc.fill_null(seg.column("start_frame"), -1).to_numpy().astype(np.int64)
    end = pc.fill_null(seg.column("end_frame"), -1).to_numpy().astype(np.int64)
    has_span = (start >= 0) & (end > start)
    prim = seg.column("primitive").to_numpy().astype(np.int64)
    kept_eps = set(run.episode_index[run.selected].tolist())
    rng = np.random.default_rng(seed)
    out = []
    k = run.k or 0
    for c in sorted(set(prim.tolist()) | set(range(k))):
        rows = np.flatnonzero(prim == c)
        entry = GalleryPrimitive(
            primitive=c,
            segments=len(rows),
            episodes=len(np.unique(eps[rows])),
            mean_length=(
                float(np.mean(end[shown] - start[shown]))
                if len(shown := rows[has_span[rows]])
                else 0.0
            ),
        )
        # one segment per episode (its first of this primitive), then a seeded sample
        _, first = np.unique(eps[shown], return_index=True)
        candidates = shown[np.sort(first)]
        if len(candidates) > per_primitive:
            candidates = np.sort(rng.choice(candidates, size=per_primitive, replace=False))
        for r in candidates.tolist():
            entry.examples.append(
                GalleryExample(
                    episode=int(eps[r]),
                    segment=int(idx[r]),
                    start=int(start[r]),
                    end=int(end[r]),
                    kept=int(eps[r]) in kept_eps,
                )
            )
        out.append(entry)
    return out


def _open_reader(path: Path) -> DatasetReader:
    from sieve.io.dispatch import open_dataset

    return open_dataset(path)


def build_gallery(
    run: RunData,
    dataset: str | Path | None,
    *,
    camera: str | None = None,
    per_primitive: int = 3,
    thumb_width: int = 160,
    progress: Any = None,
) -> Gallery:
    """Read the frames for the gallery; problems become ``Gallery.notice``.

    ``dataset`` overrides the path recorded in selection.json. ``camera`` defaults to the
    dataset's first camera; naming one the dataset lacks is a :class:`ConfigError`.
    """
    if run.segments is None or run.segments.num_rows == 0:
        return Gallery(
            [],
            notice=(
                f"This run has no segments.parquet with primitive ids (the method {run.method!r} "
                "does not discover primitives), so there is no gallery."
            ),
        )
    seed = run.seed if isinstance(run.seed, int) else 0
    primitives = _pick_examples(run, per_primitive, seed)
    if not any(p.examples for p in primitives):
        return Gallery(
            primitives,
            notice=(
                "The segments of this run have no frame spans (it was selected from "
                "`--features` without `--segments`), so there are no frames to show."
            ),
        )
    opened = _open_gallery_dataset(run, dataset, primitives)
    if isinstance(opened, Gallery):
        return opened
    reader, path = opened
    cameras = list(reader.cameras)
    if camera is not None and camera not in cameras:
        raise ConfigError(
            f"camera {camera!r} is not in the dataset {path}; its cameras are: "
            f"{', '.join(cameras) or '(none)'}"
        )
    if not cameras:
        return Gallery(
            primitives,
            dataset=str(path),
            notice=(
                f"The dataset {path} has no camera (video) features, so there are no frames "
                "to show."
            ),
        )
    cam = camera or cameras[0]
    notices: list[str] = []
    mismatch = _fingerprint_notice(run, reader, path)
    if mismatch is not None:
        notices.append(mismatch)
    failed = _fill_frames(reader, cam, primitives, thumb_width=thumb_width, progress=progress)
    if failed:
        log.warning(  # one line for all of them (each is logged at debug level)
            "gallery: frames of %d episode(s) cannot be read and are left out (%s%s)",
            len(failed),
            "; ".join(failed[:3]),
            " ..." if len(failed) > 3 else "",
        )
        notices.append(
            f"Frames of {len(failed)} episode(s) could not be read and are left out: "
            + "; ".join(failed[:3])
            + (" ..." if len(failed) > 3 else "")
        )
    return Gallery(primitives, notice=" ".join(notices), camera=cam, dataset=str(path))


def _open_gallery_dataset(
    run: RunData, dataset: str | Path | None, primitives: list[GalleryPrimitive]
) -> tuple[DatasetReader, Path] | Gallery:
    """The dataset's reader and path, or the frameless :class:`Gallery` saying why there
    is none (no dataset known, not found, or not readable)."""
    path = Path(dataset) if dataset is not None else run.dataset_path()
    if path is None:
        return Gallery(
            primitives,
            notice=(
                "No dataset is known for this run (selection.json names none): pass the dataset "
                "with `sieve report DIR --dataset PATH` to see frames of each primitive."
            ),
        )
    if not path.exists():
        return Gallery(
            primitives,
            dataset=str(path),
            notice=(
                f"The dataset {path} does not exist here: pass its location with "
                "`sieve report DIR --dataset PATH` to see frames of each primitive."
            ),
        )
    try:
        reader = _open_reader(path)
    except ImportError as exc:
        return Gallery(
            primitives,
            dataset=str(path),
            notice=(f"The dataset reader could not be loaded ({exc}), so no frames are shown."),
        )
    except SieveError as exc:
        return Gallery(
            primitives, dataset=str(path), notice=f"The dataset {path} cannot be read: {exc}"
        )
    return reader, path


def _fingerprint_notice(run: RunData, reader: DatasetReader, path: Path) -> str | None:
    """A notice when the dataset's fingerprint differs from the one the run recorded
    (None when they match or either is unknown)."""
    fingerprint = run.dataset_fingerprint()
    if fingerprint is None:
        return None
    try:
        actual = reader.fingerprint()
    except SieveError:
        actual = None
    if actual is not None and actual != fingerprint:
        return (
            f"The dataset at {path} is not the one this run selected from (fingerprint "
            f"{actual} ≠ {fingerprint}); the frames below may not match the segments."
        )
    return None


def _fill_frames(
    reader: DatasetReader,
    cam: str,
    primitives: list[GalleryPrimitive],
    *,
    thumb_width: int,
    progress: Any,
) -> list[str]:
    """Read and encode every example's start, middle and last frame from camera ``cam``,
    one episode at a time; return why each unreadable episode was left out. Where the
    episode's frames cannot be read together, each is tried alone, and the examples whose
    three frames decode are kept."""
    by_episode: dict[int, list[GalleryExample]] = {}
    for entry in primitives:
        for ex in entry.examples:
            by_episode.setdefault(ex.episode, []).append(ex)
    failed: list[str] = []
    for n_done, (ep, examples) in enumerate(sorted(by_episode.items()), start=1):
        wanted: list[int] = []
        for ex in examples:
            last = max(ex.start, ex.end - 1)
            wanted += [ex.start, (ex.start + last) // 2, last]
        order = sorted(set(wanted))
        decoded, error = _read_what_decodes(reader, ep, cam, order)
        if error is not None:
            failed.append(f"episode {ep}{' (some frames)' if decoded else ''}: {error}")
            log.debug("gallery: cannot read frames of episode %d: %s", ep, error)
        for ex in examples:
            last = max(ex.start, ex.end - 1)
            spans = (ex.start, (ex.start + last) // 2, last)
            if all(f in decoded for f in spans):
                for f in spans:
                    ex.frames.append((f, encode_jpeg(decoded[f], width=thumb_width)))
        if progress is not None:
            progress(n_done, len(by_episode))
    return failed


def _read_what_decodes(
    reader: DatasetReader, ep: int, cam: str, order: list[int]
) -> tuple[dict[int, np.ndarray], str | None]:
    """The frames of ``order`` that decode ({frame: image}) and, when some do not, why
    (``None`` when all do). Tries them together first, then one at a time."""
    try:
        frames = reader.read_frames(ep, cam, order)
        return {f: np.asarray(frames[i]) for i, f in enumerate(order)}, None
    except (SieveError, OSError, ValueError) as exc:
        error = str(exc)
    decoded: dict[int, np.ndarray] = {}
    for f in order:
        try:
            decoded[f] = np.asarray(reader.read_frames(ep, cam, [f])[0])
        except (SieveError, OSError, ValueError):
            continue
    return decoded, error
