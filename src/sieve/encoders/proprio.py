"""A weight-free segment encoder from proprioception (docs/method.md, section 2).

For each segment ``[start, end)`` and each configured column (by default
``observation.state`` and ``action``, whichever the dataset has) the raw feature vector holds

* the values at the segment's first, middle (``(start + end - 1) // 2``) and last frame,
* the per-dimension mean and standard deviation over the segment's frames,

followed by the segment's duration (seconds, and the log of its frame count), the net
displacement of the end effector (xyz, its norm, and the path length travelled) when a
position is known, and the end-effector signal at start/end and its mean when a gripper
spec is given.

With ``features="motion"`` (``--proprio-features motion``) each column's values are
described relative to the segment's first frame instead: the middle, last and mean value
less the first, and the standard deviation. A constant added to a dimension over a
segment (an idle joint resting elsewhere in another recording session) changes none of
them. Their scale is each feature's spread over the dataset but never less than the root
mean square of that spread over the column's dimensions, so that a dimension that hardly
moves within segments stays small instead of being standardised up to unit variance.

``fit`` streams the dataset once and computes, per dimension, the mean and standard
deviation of the raw features over all segments (Chan's parallel update, float64); a
dimension that is constant over the dataset gets standard deviation 1 so it encodes as 0.
``encode_episode`` returns the standardised features as float32. Nothing is learned besides
those statistics and no weights are downloaded, so this encoder is the default where no
video model is available.
"""

from __future__ import annotations

import hashlib
import logging
import re
from collections.abc import Iterator, Mapping, Sequence
from typing import TYPE_CHECKING, Any

import numpy as np

from sieve.encoders._moments import SegmentMoments
from sieve.encoders._raw_cache import RawFeatureCache
from sieve.encoders.base import SegmentSpan, register_encoder
from sieve.encoders.spans import SpanArrays, SpanMap, span_arrays
from sieve.errors import ConfigError, EncoderError, EpisodeDataError
from sieve.io.protocol import EpisodeBlock, iter_blocks
from sieve.stages.columns import ACTION_ALIASES, STATE_ALIASES, state_action_columns
from sieve.stages.gripper import (
    GripperSpec,
    IndexRange,
    extract_signal,
    feature_dim_names,
    join_specs,
    parse_gripper_spec,
    parse_gripper_specs,
)
from sieve.stages.grouped_sums import positions_by_value

if TYPE_CHECKING:
    from sieve.io.protocol import DatasetReader

__all__ = [
    "ACTION_ALIASES",
    "DEFAULT_COLUMNS",
    "FEATURE_CHOICES",
    "FEATURE_SETS",
    "STATE_ALIASES",
    "ProprioEncoder",
    "state_action_columns",
]

logger = logging.getLogger(__name__)

DEFAULT_COLUMNS = ("observation.state", "action")


_VERSION = 1
_STAT_NAMES = ("start", "middle", "end", "mean", "std")
#: Per-dimension statistics of ``features="motion"``: all relative to the segment's start.
_MOTION_STAT_NAMES = ("middle-start", "end-start", "mean-start", "std")
FEATURE_SETS = ("pose", "motion")
#: What ``features`` accepts: a set, or ``"auto"`` (encodes ``pose``; ``sieve select``
#: switches to ``motion`` where the pose primitives follow recording sessions, see
#: sieve.pipeline.auto_features).
FEATURE_CHOICES = ("auto", *FEATURE_SETS)
# Raw features of up to this many bytes are kept from ``fit`` so that encoding does not
# read and compute them again (sieve.encoders._raw_cache): 2 GiB holds 1M episodes x 3
# segments x 77 dims (float64), and computing them twice was 45% of the encoder's time at
# that size. A dataset whose raw features are larger keeps none: encoding reads it again.
_CACHE_MAX_BYTES = 2 * 2**30
_XYZ_RE = re.compile(r"^(?P<prefix>.*?)[\s_.\-/]?(?P<axis>[xyz])$")


class ProprioEncoder:
    """Segment features from state/action at start/middle/end plus segment statistics.

    Parameters
    ----------
    columns:
        Numeric columns to describe; default: the state and the action column (see
        ``state`` and ``action``).
    state, action:
        The state and the action column (``--state`` / ``--action``); each one not named
        is the first of :data:`STATE_ALIASES` / :data:`ACTION_ALIASES` the dataset has
        (``observation.state`` and ``action`` in LeRobot, ``state`` and ``actions`` in
        openpi conversions). Not together with ``columns``.
    gripper:
        Optional end-effector spec (``--gripper`` syntax, several signals joined with
        ``|``) whose start/end/mean value per segment is appended, per signal.
    position:
        End-effector xyz as a spec such as ``observation.state[0:3]`` (exactly 3 dims);
        ``"auto"`` (default) looks for three consecutive dimension names ending in x, y, z
        in the first configured column (e.g. ``hand_x, hand_y, hand_z``); ``None`` disables.
    features:
        ``"pose"`` (default): values at start/middle/end, mean and std per dimension.
        ``"motion"``: the same relative to the segment's first frame (see the module
        docstring), unchanged by a constant offset of any dimension within a segment; the
        end-effector signal of ``gripper``, if given, keeps its absolute start/end/mean.
        ``"auto"``: encodes as ``"pose"``; the choice is ``sieve select``'s, which encodes
        again with ``"motion"`` where the pose primitives follow recording sessions
        (sieve.pipeline.auto_features; the default there).
    """

    name = "proprio"

    def __init__(
        self,
        *,
        columns: Sequence[str] | None = None,
        gripper: str | None = None,
        position: str | None = "auto",
        state: str | None = None,
        action: str | None = None,
        features: str = "pose",
    ) -> None:
        if features not in FEATURE_CHOICES:
            raise ConfigError(
                f"proprio features must be one of {', '.join(FEATURE_CHOICES)}, got {features!r}"
            )
        # "auto" encodes pose, with pose's settings (and embedding-store key)
        self.features = "pose" if features == "auto" else features
        if columns is not None:
            if isinstance(columns, str):
                columns = [c.strip() for c in columns.split(",") if c.strip()]
            columns = list(columns)
            if not columns or not all(isinstance(c, str) and c for c in columns):
                raise ConfigError(
                    f"columns must be a non-empty list of column names, got {columns!r}"
                )
        for flag, value in (("state", state), ("action", action)):
            if value is not None and (not isinstance(value, str) or not value.strip()):
                raise ConfigError(f"{flag} must be a column name, got {value!r}")
        if columns is not None and (state is not None or action is not None):
            raise ConfigError("give columns or state/action, not both")
        self.columns = columns
        self.state = state
        self.action = action
        self.gripper = None if gripper is None else join_specs(parse_gripper_specs(gripper))
        if position is not None and position != "auto":
            position = str(parse_gripper_spec(position))
        self.position = position
        self.dim = 0  # set by fit
        self._cache = RawFeatureCache()

    # -- contract ---------------------------------------------------------------------------
    @property
    def settings(self) -> dict[str, Any]:
        out: dict[str, Any] = {
            "name": self.name,
            "version": _VERSION,
            "columns": getattr(self, "columns_", self.columns),
            "gripper": self.gripper,
            "position": getattr(self, "position_", self.position),
        }
        if self.features != "pose":  # the default's settings (and digests) stay as they were
            out["features"] = self.features
        if hasattr(self, "mean_"):
            digest = hashlib.sha256(self.mean_.tobytes() + self.scale_.tobytes()).hexdigest()
            out["dim"] = self.dim
            out["stats_sha256"] = digest[:16]
        return out

    def fit(
        self, reader: DatasetReader, spans: Mapping[int, Sequence[SegmentSpan]]
    ) -> ProprioEncoder:
        """Resolve the columns on ``reader`` and compute the standardisation statistics."""
        self._resolve(reader)
        self._cache = RawFeatureCache(_CACHE_MAX_BYTES)
        if isinstance(spans, SpanMap):  # sorted episodes, as iterating over it gives them
            episodes = spans.arrays.episodes[spans.arrays.counts > 0].tolist()
        else:
            episodes = [int(e) for e in spans if len(spans[e])]
        moments = SegmentMoments()
        for raw in self._fit_blocks(reader, spans, episodes):
            moments.merge_block(raw)
        self._cache.seal()
        if moments.mean is None or moments.m2 is None or moments.count == 0:
            raise EncoderError(f"proprio encoder: no segments to fit on in {reader.root}")
        count, mean, m2 = moments.count, moments.mean, moments.m2
        std = np.sqrt(m2 / count)
        # Constant (to rounding) over the dataset: leave centred at 0 instead of dividing
        # rounding noise up to unit variance.
        constant = std <= 1e-9 * np.maximum(1.0, np.abs(mean))
        if self.features == "motion":
            std = self._motion_scale(std)
        self.mean_ = mean
        self.scale_ = np.where(constant, 1.0, std)
        self.constant_dims_ = np.flatnonzero(constant)
        self.n_segments_ = count
        logger.info(
            "proprio encoder fitted on %d segments: %d dims (%d constant)",
            count,
            self.dim,
            int(constant.sum()),
        )
        return self

    def encode_episode(
        self, reader: DatasetReader, episode_index: int, spans: Sequence[SegmentSpan]
    ) -> np.ndarray:
        """Standardised features of ``spans`` of one episode: ``(len(spans), dim)`` float32."""
        if not hasattr(self, "mean_"):
            raise EncoderError(
                "proprio encoder is not fitted: call fit(reader, spans) before encode_episode"
            )
        ep = int(episode_index)
        key = tuple((int(s), int(e)) for s, e in spans)
        if not key:
            return np.zeros((0, self.dim), np.float32)
        raw = self._cache.take(ep, key)
        if raw is None:
            data = reader.read_episode(ep, columns=self._read_columns)
            raw = self._raw_features(data, ep, key, reader.fps)
        out = self._standardise(raw)
        if not np.isfinite(out).all():  # pragma: no cover - inputs are checked finite
            raise EncoderError(f"proprio encoder produced non-finite features for episode {ep}")
        return out

    def encode_episodes(
        self,
        reader: DatasetReader,
        spans: Mapping[int, Sequence[SegmentSpan]],
        episodes: Sequence[int],
    ) -> Iterator[tuple[int, np.ndarray]]:
        """:meth:`encode_episode` of every episode of ``episodes`` (in that order), reading
        the dataset a block of episodes at a time: the same values, without a loop over
        episodes for the reading and the raw features."""
        for eps, counts, out in self.encode_blocks(reader, spans, episodes):
            yield from zip(eps.tolist(), _split_rows(out, counts), strict=True)

    def encode_blocks(
        self,
        reader: DatasetReader,
        spans: Mapping[int, Sequence[SegmentSpan]],
        episodes: Sequence[int],
    ) -> Iterator[tuple[np.ndarray, np.ndarray, np.ndarray]]:
        """:meth:`encode_episodes` a block at a time: ``(episodes, segments of each,
        their rows one after the other)``, the same values."""
        if not hasattr(self, "mean_"):
            raise EncoderError(
                "proprio encoder is not fitted: call fit(reader, spans) before encode_episodes"
            )
        order = np.asarray(episodes, dtype=np.int64).reshape(-1)
        if self._cache.covers_in_order(order):
            yield from self._encode_cached_blocks(reader, spans, order)
            return
        if order.size and all(e in self._cache for e in order.tolist()):
            for ep in order.tolist():
                one = self.encode_episode(reader, ep, spans[ep])
                yield np.array([ep], np.int64), np.array([len(one)], np.int64), one
            return
        arrays = span_arrays(spans)
        for block in iter_blocks(reader, self._read_columns, episodes=order.tolist()):
            counts, _, raw = self._raw_block(block, arrays, spans, reader.fps)
            out = self._standardise(raw)
            if len(self._cache):
                for ep in block.episodes.tolist():
                    self._cache.take(ep, ())  # computed again: let go of a kept copy, if any
            yield block.episodes, counts, out

    def _encode_cached_blocks(
        self,
        reader: DatasetReader,
        spans: Mapping[int, Sequence[SegmentSpan]],
        order: np.ndarray,
    ) -> Iterator[tuple[np.ndarray, np.ndarray, np.ndarray]]:
        """The cache's blocks standardised a block at a time (the cache covers the order);
        a block whose spans are not the ones asked for is computed episode by episode."""
        arrays = span_arrays(spans)
        for block in self._cache.take_in_order(order):
            eps = block.episodes
            counts = np.diff(block.offsets)
            asked = arrays.rows_of(eps)
            same = (
                asked is not None
                and np.array_equal(asked[1], counts)
                and np.array_equal(arrays.starts[asked[0]], block.spans[:, 0])
                and np.array_equal(arrays.ends[asked[0]], block.spans[:, 1])
            )
            if same:
                out = self._standardise(block.raw())
                del block  # the raw block is freed once its rows are standardised
                yield eps, counts, out
            else:
                del block
                for ep in eps.tolist():
                    one = self.encode_episode(reader, ep, spans[ep])
                    yield np.array([ep], np.int64), np.array([len(one)], np.int64), one

    def _motion_scale(self, std: np.ndarray) -> np.ndarray:
        """Each motion feature's scale: its spread, or the root mean square of the spreads
        of that statistic over the column's dimensions where that is larger."""
        out = std.copy()
        at = 0
        for c in self.columns_:
            width = self._widths[c]
            for _ in _MOTION_STAT_NAMES:
                block = std[at : at + width]
                out[at : at + width] = np.maximum(block, np.sqrt(np.mean(block * block)))
                at += width
        return out

    def _standardise(self, raw: np.ndarray) -> np.ndarray:
        """Raw features as the encoder's output: standardised, float32."""
        out: np.ndarray = ((raw - self.mean_) / self.scale_).astype(np.float32)
        return out

    @property
    def feature_names_(self) -> list[str]:
        """One name per output dimension (after ``fit``), e.g. ``action[3]@end``."""
        if not hasattr(self, "_names"):
            raise EncoderError("proprio encoder is not fitted: feature names are set by fit")
        return list(self._names)

    # -- internals --------------------------------------------------------------------------
    def _resolve(self, reader: DatasetReader) -> None:
        numeric = list(reader.numeric_columns)
        described = ", ".join(f"{c} {list(reader.features[c].shape)}" for c in numeric)
        columns = self._choose_columns(reader, numeric, described)
        widths = {c: _width(reader.features[c].shape) for c in columns}
        names: list[str] = []
        for c in columns:
            for stat in _MOTION_STAT_NAMES if self.features == "motion" else _STAT_NAMES:
                names.extend(f"{c}[{i}]@{stat}" for i in range(widths[c]))
        names += ["duration_s", "log_frames"]

        position: GripperSpec | None = None
        if self.position == "auto":
            position = _detect_position(reader, columns[0])
        elif self.position is not None:
            position = parse_gripper_spec(self.position)
            if position.column not in numeric:
                raise ConfigError(
                    f"proprio encoder: position column {position.column!r} not in {reader.root};"
                    f" numeric columns: {described}"
                )
        if position is not None:
            idx = position.resolve(_width(reader.features[position.column].shape))
            if len(idx) != 3:
                raise ConfigError(
                    f"proprio encoder: position {position} must select exactly 3 dimensions "
                    f"(x, y, z), it selects {len(idx)}"
                )
            names += ["ee_dx", "ee_dy", "ee_dz", "ee_displacement", "ee_path_length"]
        grippers = () if self.gripper is None else parse_gripper_specs(self.gripper)
        for i, gripper in enumerate(grippers):
            if gripper.column not in numeric:
                raise ConfigError(
                    f"proprio encoder: gripper column {gripper.column!r} not in {reader.root};"
                    f" numeric columns: {described}"
                )
            gripper.resolve(_width(reader.features[gripper.column].shape))
            tag = "gripper" if len(grippers) == 1 else f"gripper{i}"
            names += [f"{tag}@start", f"{tag}@end", f"{tag}@mean"]

        self.columns_ = columns
        self._widths = widths
        self.position_ = None if position is None else str(position)
        self._position = position
        self._grippers = grippers
        self._names = names
        self._read_columns = list(
            dict.fromkeys(
                columns + ([position.column] if position else []) + [g.column for g in grippers]
            )
        )
        self.dim = len(names)

    def _choose_columns(
        self, reader: DatasetReader, numeric: list[str], described: str
    ) -> list[str]:
        """The columns to describe: ``columns``, or the state and the action column (named,
        or the first alias the dataset has)."""
        if self.columns is not None:
            missing = [c for c in self.columns if c not in numeric]
            if missing:
                raise ConfigError(
                    f"proprio encoder: column(s) {', '.join(missing)} not in {reader.root}; "
                    f"numeric columns: {described or '(none)'}"
                )
            return list(self.columns)
        chosen: list[str] = []
        for flag, given, aliases in (
            ("--state", self.state, STATE_ALIASES),
            ("--action", self.action, ACTION_ALIASES),
        ):
            if given is not None and given not in numeric:
                raise ConfigError(
                    f"proprio encoder: {flag} {given!r} is not a numeric column of "
                    f"{reader.root}; numeric columns: {described or '(none)'}"
                )
            found = given if given is not None else next((a for a in aliases if a in numeric), None)
            if found is not None and found not in chosen:
                chosen.append(found)
        if not chosen:
            raise ConfigError(
                f"proprio encoder: {reader.root} has no state or action column under a usual"
                f" name ({', '.join(STATE_ALIASES[:4])}, ...; {', '.join(ACTION_ALIASES[:2])},"
                f" ...); numeric columns: {described or '(none)'}. Name them with"
                " --state COLUMN and --action COLUMN"
            )
        if chosen != [c for c in DEFAULT_COLUMNS if c in numeric]:
            logger.info("proprio encoder: describing %s", " and ".join(chosen))
        return chosen

    def _fit_blocks(
        self, reader: DatasetReader, spans: Mapping[int, Sequence[SegmentSpan]], episodes: list[int]
    ) -> Iterator[np.ndarray]:
        """Each block's raw features (one row per segment), computed a block at a time and
        kept in the cache while it has room."""
        arrays = span_arrays(spans)
        for block in iter_blocks(reader, self._read_columns, episodes=episodes):
            counts, flat, raw = self._raw_block(block, arrays, spans, reader.fps)
            self._cache.add(block.episodes, flat, counts, raw)
            yield raw

    def _raw_block(
        self,
        block: EpisodeBlock,
        arrays: SpanArrays,
        spans: Mapping[int, Sequence[SegmentSpan]],
        fps: float,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Each episode's number of spans in ``block``, all the spans as ``(rows, 2)``, and
        the raw features of all of them (one row per span, in order).

        Computed for the whole block at once; a block with anything irregular (a bad span,
        NaN, a column of another length) is computed episode by episode instead, so that
        the error names the episode, as :meth:`_raw_features` does."""
        found = arrays.rows_of(block.episodes)
        if found is None:  # an episode the arrays lack: look it up as a mapping would
            per = [tuple(spans[ep]) for ep in block.episodes.tolist()]
            counts = np.array([len(p) for p in per], dtype=np.int64)
            flat = np.array([x for p in per for x in p], np.int64).reshape(-1, 2)
        else:
            rows, counts = found
            flat = np.stack([arrays.starts[rows], arrays.ends[rows]], axis=1)
        raw = None
        if not (counts == 0).any():
            raw = self._raw_features_block(block, flat[:, 0], flat[:, 1], counts, fps)
        if raw is None:
            bounds = np.concatenate(([0], np.cumsum(counts))).tolist()
            raws = [
                self._raw_features(
                    block.episode(i), ep, [tuple(x) for x in flat[lo:hi].tolist()], fps
                )
                if hi > lo
                else np.zeros((0, self.dim), np.float64)
                for i, (ep, lo, hi) in enumerate(
                    zip(block.episodes.tolist(), bounds[:-1], bounds[1:], strict=True)
                )
            ]
            raw = np.concatenate(raws, axis=0) if raws else np.zeros((0, self.dim), np.float64)
        return counts, flat, raw

    def _raw_features_block(
        self,
        block: EpisodeBlock,
        starts: np.ndarray,
        ends: np.ndarray,
        counts: np.ndarray,
        fps: float,
    ) -> np.ndarray | None:
        """:meth:`_raw_features` of every span of ``block`` (``starts``/``ends``, episode
        after episode), row for row the same values; None when the block must go episode by
        episode (see :meth:`_raw_block`)."""
        rows = int(block.offsets[-1])
        lengths = block.lengths
        if (lengths == 0).any() or any(len(block.columns[c]) != rows for c in self._read_columns):
            return None
        position = np.repeat(np.arange(len(counts)), counts)
        if ((starts < 0) | (ends <= starts) | (ends > lengths[position])).any():
            return None
        base = block.offsets[:-1][position]
        spans = _BlockSpans(base + starts, base + ends, rows)
        parts: list[np.ndarray] = []
        checked: set[str] = set()  # columns known finite on every row
        for c in self.columns_:
            stats = self._column_stats_block(block.columns[c], spans)
            if stats is None:
                return None
            parts += stats
            if spans.tiled:  # every row is in a span, so the sums checked every value
                checked.add(c)
        seg_lengths = ends - starts
        duration = seg_lengths / float(fps) if fps and fps > 0 else seg_lengths.astype(np.float64)
        parts += [duration[:, None], np.log(seg_lengths.astype(np.float64))[:, None]]
        if self._position is not None:
            extra = self._position_block(block, spans, starts, ends, counts, checked)
            if extra is None:
                return None
            parts += extra
        first, last = spans.first, spans.stop - 1
        for gripper in self._grippers:
            extra = self._gripper_block(block, gripper, first, last, starts, ends, counts)
            if extra is None:
                return None
            parts += extra
        return np.concatenate(parts, axis=1)

    def _column_stats_block(
        self, values: np.ndarray, spans: _BlockSpans
    ) -> list[np.ndarray] | None:
        """:meth:`_column_stats` of one block column for every span, the same values; None
        when the column is not numeric or holds a NaN/inf (on a row of a span, or on any row
        when the spans leave rows out)."""
        arr = np.asarray(values)
        if arr.dtype.kind not in "biuf":
            return None
        x = arr.reshape(arr.shape[0], -1)
        if not spans.tiled and not np.isfinite(x).all():
            return None
        stats = _span_mean_std(x, spans.first, spans.stop, tiled=spans.tiled)
        if stats is None:
            return None
        mean, std = stats
        start = x[spans.first].astype(np.float64)
        middle = x[spans.middle].astype(np.float64)
        end = x[spans.stop - 1].astype(np.float64)
        if self.features == "motion":
            return [middle - start, end - start, mean - start, std]
        return [start, middle, end, mean, std]

    def _position_block(
        self,
        block: EpisodeBlock,
        spans: _BlockSpans,
        starts: np.ndarray,
        ends: np.ndarray,
        counts: np.ndarray,
        checked: set[str],
    ) -> list[np.ndarray] | None:
        """Net displacement and path length of every span (the position part)."""
        assert self._position is not None
        column = self._position.column
        arr = np.asarray(block.columns[column])
        if arr.dtype.kind not in "biuf":
            return None
        pm = arr.reshape(arr.shape[0], -1)
        if column not in checked and not np.isfinite(pm).all():
            return None
        xyz = pm[:, self._position.resolve(pm.shape[1])].astype(np.float64)
        disp = xyz[spans.stop - 1] - xyz[spans.first]
        steps = np.zeros(len(xyz))
        steps[1:] = np.linalg.norm(np.diff(xyz, axis=0), axis=1)
        steps[block.offsets[:-1]] = 0.0  # no step across an episode boundary
        # each episode's own running sum (as per episode), with a 0 before each episode
        cum, base = _running_sums(steps, block.offsets)
        at = base[np.repeat(np.arange(len(counts)), counts)]
        path = cum[at + ends] - cum[at + starts + 1]
        return [disp, np.linalg.norm(disp, axis=1)[:, None], path[:, None]]

    def _gripper_block(
        self,
        block: EpisodeBlock,
        gripper: GripperSpec,
        first: np.ndarray,
        last: np.ndarray,
        starts: np.ndarray,
        ends: np.ndarray,
        counts: np.ndarray,
    ) -> list[np.ndarray] | None:
        """An end-effector signal at start and end of every span, and its mean."""
        try:
            g = extract_signal(block.columns, gripper)
        except EpisodeDataError:
            return None
        # each episode's own mean and running sum, as per episode
        position = np.repeat(np.arange(len(counts)), counts)
        centre = _row_means(g, block.offsets)
        cum, base = _running_sums(g, block.offsets, centre)
        at = base[position]
        gmean = (cum[at + ends] - cum[at + starts]) / (ends - starts) + centre[position]
        return [g[first][:, None], g[last][:, None], gmean[:, None]]

    def _raw_features(
        self,
        data: Mapping[str, np.ndarray],
        ep: int,
        spans: Sequence[SegmentSpan],
        fps: float,
    ) -> np.ndarray:
        starts = np.fromiter((s for s, _ in spans), np.int64, len(spans))
        ends = np.fromiter((e for _, e in spans), np.int64, len(spans))
        length = _episode_length(data, self._read_columns, ep)
        bad = (starts < 0) | (ends <= starts) | (ends > length)
        if bad.any():
            i = int(np.flatnonzero(bad)[0])
            raise EpisodeDataError(
                f"episode {ep}: segment {i} spans frames [{starts[i]}, {ends[i]}) but the "
                f"episode has {length} frames; re-run `sieve segment` on this dataset"
            )
        lengths = ends - starts
        middles = (starts + ends - 1) // 2
        last = ends - 1
        blocks: list[np.ndarray] = []
        for c in self.columns_:
            x = _finite_matrix(data[c], c, ep)
            blocks += self._column_stats(x, starts, middles, last, ends)
        duration = lengths / float(fps) if fps and fps > 0 else lengths.astype(np.float64)
        blocks += [duration[:, None], np.log(lengths.astype(np.float64))[:, None]]
        if self._position is not None:
            pm = _finite_matrix(data[self._position.column], self._position.column, ep)
            xyz = pm[:, self._position.resolve(pm.shape[1], episode_index=ep)]
            disp = xyz[last] - xyz[starts]
            steps = np.zeros(len(xyz))
            steps[1:] = np.linalg.norm(np.diff(xyz, axis=0), axis=1)
            cum = np.concatenate(([0.0], np.cumsum(steps)))
            # Path within the segment: steps between consecutive frames start..end-1.
            path = cum[ends] - cum[starts + 1]
            blocks += [disp, np.linalg.norm(disp, axis=1)[:, None], path[:, None]]
        for gripper in self._grippers:
            g = extract_signal(data, gripper, episode_index=ep)
            gcum = np.concatenate(([0.0], np.cumsum(g - g.mean())))
            gmean = (gcum[ends] - gcum[starts]) / lengths + g.mean()
            blocks += [g[starts][:, None], g[last][:, None], gmean[:, None]]
        return np.concatenate(blocks, axis=1)

    def _column_stats(
        self,
        x: np.ndarray,
        first: np.ndarray,
        middles: np.ndarray,
        last: np.ndarray,
        stop: np.ndarray,
    ) -> list[np.ndarray]:
        """One column's per-dimension statistics of the spans ``[first, stop)`` (rows of
        ``x``): absolute (``pose``) or relative to each span's first row (``motion``)."""
        stats = _span_mean_std(x, first, stop)
        assert stats is not None  # x is finite (checked by _finite_matrix)
        mean, std = stats
        start = x[first]
        if self.features == "motion":
            return [x[middles] - start, x[last] - start, mean - start, std]
        return [start, x[middles], x[last], mean, std]


def _row_means(values: np.ndarray, offsets: np.ndarray) -> np.ndarray:
    """Each episode's mean of the 1-D ``values`` (episode ``i`` is rows
    ``offsets[i]:offsets[i + 1]``), bit for bit ``values[lo:hi].mean()``: the episodes of
    one length are stacked and reduced along their rows, which sums each row as a 1-D
    array is summed."""
    means = np.empty(len(offsets) - 1)
    for length, idx in positions_by_value(np.diff(offsets)):
        means[idx] = values[offsets[idx][:, None] + np.arange(length)].mean(axis=1)
    return means


def _running_sums(
    values: np.ndarray, offsets: np.ndarray, centre: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Each episode's running sum of the 1-D ``values`` (less that episode's ``centre``),
    bit for bit ``np.cumsum`` of the episode alone, in one flat array with a 0 before each
    episode: episode ``i``'s sums are ``out[base[i] : base[i] + length_i + 1]``."""
    n = len(offsets) - 1
    base = offsets[:-1] + np.arange(n)
    out = np.zeros(int(offsets[-1]) + n)
    for length, idx in positions_by_value(np.diff(offsets)):
        rows = values[offsets[idx][:, None] + np.arange(length)]
        if centre is not None:
            rows = rows - centre[idx][:, None]
        out[base[idx][:, None] + 1 + np.arange(length)] = np.cumsum(rows, axis=1)
    return out, base


def _split_rows(rows: np.ndarray, counts: np.ndarray) -> list[np.ndarray]:
    """``rows`` cut into consecutive pieces of ``counts`` rows (views)."""
    return np.split(rows, np.cumsum(counts)[:-1]) if len(counts) else []


def _width(shape: Sequence[int]) -> int:
    return int(np.prod(tuple(shape))) if len(tuple(shape)) else 1


def _episode_length(data: Mapping[str, np.ndarray], columns: Sequence[str], ep: int) -> int:
    lengths = {c: int(np.asarray(data[c]).shape[0]) for c in columns if c in data}
    missing = [c for c in columns if c not in data]
    if missing:
        raise EpisodeDataError(f"episode {ep}: column(s) {', '.join(missing)} were not read")
    if len(set(lengths.values())) > 1:
        raise EpisodeDataError(f"episode {ep}: columns have different lengths {lengths}")
    length = next(iter(lengths.values()))
    if length == 0:
        raise EpisodeDataError(f"episode {ep} has no frames; remove it before encoding")
    return length


def _finite_matrix(values: np.ndarray, column: str, ep: int) -> np.ndarray:
    arr = np.asarray(values)
    if arr.dtype.kind not in "biuf":
        raise EpisodeDataError(f"episode {ep}: column {column!r} is not numeric ({arr.dtype})")
    x = arr.reshape(arr.shape[0], -1).astype(np.float64, copy=False)
    finite = np.isfinite(x).all(axis=1)
    if not finite.all():
        frame = int(np.flatnonzero(~finite)[0])
        raise EpisodeDataError(
            f"episode {ep}: column {column!r} holds NaN/inf at frame {frame} "
            f"({int((~finite).sum())} bad frame(s)); clean the data or leave the episode out"
            f" with --exclude-episodes {ep}"
        )
    return x


class _BlockSpans:
    """A block's spans as rows of the block: ``[first, stop)``, the middle row, and whether
    they tile the block (each span starts where the one before ends, from row 0 to the
    last row), in which case the span rows are the block's rows as they lie."""

    __slots__ = ("first", "middle", "stop", "tiled")

    def __init__(self, first: np.ndarray, stop: np.ndarray, rows: int) -> None:
        self.first, self.stop = first, stop
        self.middle = (first + stop - 1) // 2
        self.tiled = bool(
            len(first)
            and first[0] == 0
            and stop[-1] == rows
            and np.array_equal(first[1:], stop[:-1])
        )


def _span_mean_std(
    x: np.ndarray, starts: np.ndarray, ends: np.ndarray, *, tiled: bool = False
) -> tuple[np.ndarray, np.ndarray] | None:
    """Per-span mean and (population) std of the rows of ``x``, two-pass, in float64
    whatever the dtype of ``x``; None when a span holds a NaN/inf.

    ``x`` is cast to float64 transposed, so that each dimension's frames lie next to each
    other (the spans' frames gathered first unless they ``tiled`` ``x``), and reduced with
    ``reduceat`` along the frames: the same bits as reducing the rows of ``x`` (a span's
    values are summed in the same order whatever the stride), in about half the time. A
    dimension that is constant within a span (no frame differs from the one before) gets a
    std of exactly 0, not rounding noise, which the dataset standardisation would
    otherwise blow up to unit scale.
    """
    lengths = ends - starts
    if tiled:
        offsets = starts
        g = np.empty((x.shape[1], x.shape[0]))  # (dims, frames): a dimension's frames in a row
        g[...] = x.T
    else:
        offsets = np.concatenate(([0], np.cumsum(lengths)[:-1])).astype(np.int64)
        rows = np.repeat(starts - offsets, lengths) + np.arange(int(lengths.sum()))
        g = np.ascontiguousarray(x.T)[:, rows].astype(np.float64)
    n = lengths.astype(np.float64)
    mean = np.add.reduceat(g, offsets, axis=1)
    if not np.isfinite(mean).all():  # a NaN or inf in some span
        return None
    # constant within the span: no frame differs from the one before it (in float64, as
    # 0.3 compared the span's minimum with its maximum)
    changed = np.empty(g.shape, bool)
    changed[:, 0] = False
    np.not_equal(g[:, 1:], g[:, :-1], out=changed[:, 1:])
    changed[:, offsets] = False  # the step into a span's first frame is not in the span
    flat = ~np.logical_or.reduceat(changed, offsets, axis=1)
    mean /= n
    g -= np.repeat(mean, lengths, axis=1)
    np.multiply(g, g, out=g)
    std = np.add.reduceat(g, offsets, axis=1)
    std /= n
    np.sqrt(std, out=std)
    std[flat] = 0.0
    return mean.T, std.T


def _detect_position(reader: DatasetReader, column: str) -> GripperSpec | None:
    """Three consecutive dimensions named ``<prefix>x, <prefix>y, <prefix>z`` in ``column``."""
    info = reader.features[column]
    names = feature_dim_names(info.names, _width(info.shape))
    if not names:
        return None
    parsed = [_XYZ_RE.match(n.strip().lower()) for n in names]
    for i in range(len(names) - 2):
        a, b, c = parsed[i : i + 3]
        if (
            a is not None
            and b is not None
            and c is not None
            and (a["axis"], b["axis"], c["axis"]) == ("x", "y", "z")
            and a["prefix"] == b["prefix"] == c["prefix"]
        ):
            logger.info(
                "proprio encoder: end-effector position %s[%d:%d] (%s)",
                column,
                i,
                i + 3,
                ", ".join(names[i : i + 3]),
            )
            return GripperSpec(column, (IndexRange(i, i + 3),))
    return None


register_encoder("proprio", ProprioEncoder)
