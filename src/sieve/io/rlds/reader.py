"""Read RLDS / TFDS builder directories (Open X-Embodiment, Bridge, Fractal, ...) without
TensorFlow, as a :class:`sieve.io.protocol.DatasetReader` (the LeRobot reader's interface).

A builder directory is ``<name>/<version>/`` holding ``dataset_info.json``, ``features.json``
and the shards ``<name>-<split>.tfrecord-XXXXX-of-YYYYY``. Each example of the split is one
episode, a ``tf.train.Example`` whose per-step features are stored flattened
(``steps/observation/state`` holds the T steps' values end to end). How they map to SIEVE:

- episodes are the split's examples in file order: shard 0 first, records in file order
  (episode ``i`` has the tfds id ``<shard file name>__<position in shard>``, see
  :meth:`RLDSReader.tfds_id`);
- numeric step features become columns named with dots (``steps/observation/state`` ->
  ``observation.state``, ``steps/action`` -> ``action``), so gripper specs such as
  ``action[-1]`` and ``observation.state[7]`` work as for LeRobot. Values are what TFDS's own
  decoder gives: float features are stored as float32 (float64 features are widened after
  reading, like TFDS does), bools and integers as int64 (cast back to the declared dtype);
- image step features (``steps/observation/image_0``) are the cameras
  ``observation.image_0``; their JPEG/PNG frames are decoded with Pillow;
- the episode's task is its first step's ``language_instruction`` (or
  ``natural_language_instruction``, Fractal's name), wherever it sits in the step;
- ``episode_metadata/*`` is kept per episode (:meth:`RLDSReader.episode_metadata`).

RLDS stores no frame rate: ``fps`` is the known control rate of the Open X-Embodiment
datasets in :data:`KNOWN_FPS` or, failing that, 10 (pass ``fps=`` / ``--fps``).
"""

from __future__ import annotations

import io
import json
import logging
import math
import os
import re
import zlib
from collections.abc import Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from types import TracebackType
from typing import TYPE_CHECKING, Any

import numpy as np

from sieve.errors import ConfigError, DatasetFormatError, EpisodeDataError
from sieve.io.episodes import (
    NUMERIC_DTYPES,
    EpisodeInfo,
    EpisodeTable,
    FeatureInfo,
    fingerprint_of,
)
from sieve.io.names import check_component
from sieve.io.protocol import BLOCK_FRAMES, EpisodeBlock, GripperConvention, blocks_from_episodes
from sieve.io.rlds import tfrecord

if TYPE_CHECKING:
    from sieve.io.lerobot.video import PacketRun

__all__ = ["KNOWN_FPS", "RLDSReader", "find_builder_dir", "is_rlds_dir", "open_rlds"]

logger = logging.getLogger(__name__)

#: control rates (Hz) of Open X-Embodiment datasets, by builder name
KNOWN_FPS: dict[str, float] = {
    "bridge": 5.0,
    "bridge_dataset": 5.0,
    "bridge_orig": 5.0,
    "fractal20220817_data": 3.0,
    "droid": 15.0,
}
DEFAULT_FPS = 10.0

#: step features whose text is the episode's task
TASK_KEYS = ("language_instruction", "natural_language_instruction")

_VERSION_RE = re.compile(r"^\d+\.\d+\.\d+$")


@dataclass(frozen=True)
class Leaf:
    """One leaf feature of ``features.json``."""

    key: str  # the key in the tf.train.Example, e.g. "steps/observation/state"
    kind: str  # "tensor", "image", "text"
    dtype: str
    shape: tuple[int, ...]
    encoding: str = "none"  # tensors: "none", "bytes", "zlib"; images: "jpeg", "png"
    in_steps: bool = True

    @property
    def name(self) -> str:
        """The SIEVE column name: the key below ``steps/`` with dots."""
        rest = self.key.split("/", 1)[1] if self.in_steps else self.key
        return rest.replace("/", ".")


@dataclass
class _Record:
    shard: str  # file name inside the builder directory
    position: int  # index inside the shard
    offset: int
    size: int
    metadata: dict[str, Any] = field(default_factory=dict)


def is_rlds_dir(path: str | os.PathLike[str]) -> bool:
    """True when ``path`` is (or holds exactly the versions of) a TFDS builder directory."""
    try:
        find_builder_dir(Path(path))
    except DatasetFormatError:
        return False
    return True


def _version_key(p: Path) -> tuple[int, ...]:
    return tuple(int(x) for x in p.name.split("."))


def find_builder_dir(path: Path) -> Path:
    """``path`` itself if it holds ``dataset_info.json`` and ``features.json``, else its
    newest ``X.Y.Z`` version subdirectory that does."""
    if (path / "dataset_info.json").is_file() and (path / "features.json").is_file():
        return path
    if path.is_dir():
        versions = [
            p
            for p in path.iterdir()
            if p.is_dir() and _VERSION_RE.match(p.name) and (p / "dataset_info.json").is_file()
        ]
        if versions:
            best = max(versions, key=_version_key)
            if len(versions) > 1:
                logger.info(
                    "%s has versions %s; reading %s",
                    path,
                    sorted(v.name for v in versions),
                    best.name,
                )
            return best
    raise DatasetFormatError(f"{path} is not a TFDS builder directory (no dataset_info.json)")


def _shape(spec: dict[str, Any]) -> tuple[int, ...]:
    return tuple(int(d) for d in spec.get("dimensions", []))


def _walk(node: dict[str, Any], prefix: str, in_steps: bool, out: list[Leaf]) -> None:
    if "featuresDict" in node:
        for key, child in node["featuresDict"].get("features", {}).items():
            _walk(child, f"{prefix}/{key}" if prefix else key, in_steps, out)
    elif "sequence" in node:
        if in_steps:
            raise DatasetFormatError(f"feature {prefix!r}: nested sequences are not supported")
        _walk(node["sequence"]["feature"], prefix, True, out)
    elif "image" in node:
        img = node["image"]
        out.append(
            Leaf(prefix, "image", img.get("dtype", "uint8"), _shape(img.get("shape", {})),
                 img.get("encodingFormat", "png") or "png", in_steps)
        )  # fmt: skip
    elif "text" in node:
        out.append(Leaf(prefix, "text", "string", (), "none", in_steps))
    elif "tensor" in node:
        t = node["tensor"]
        dtype = t.get("dtype", "float32")
        kind = "text" if dtype == "string" else "tensor"
        shape = _shape(t.get("shape", {}))
        out.append(Leaf(prefix, kind, dtype, shape, t.get("encoding", "none"), in_steps))
    else:
        cls = node.get("pythonClassName", "?")
        logger.warning("feature %r (%s) is not supported by the RLDS reader; ignored", prefix, cls)


def _leaves(features_json: dict[str, Any]) -> list[Leaf]:
    out: list[Leaf] = []
    _walk(features_json, "", False, out)
    return out


def _decode_values(leaf: Leaf, feat: tfrecord.Feature, n: int | None, what: str) -> Any:
    """A decoded Example feature as ``(n, *shape)`` numpy (tensors) or list (text)."""
    kind, values = feat
    if leaf.kind == "text" or leaf.kind == "image":
        return [] if kind == "empty" else values
    if leaf.encoding in ("bytes", "zlib"):
        raws = [] if kind == "empty" else values
        if leaf.encoding == "zlib":
            raws = [zlib.decompress(r) for r in raws]
        arr = np.stack([np.frombuffer(r, dtype=np.dtype(leaf.dtype)) for r in raws]) if raws else (
            np.zeros(0, dtype=leaf.dtype)
        )  # fmt: skip
    elif kind == "empty":
        arr = np.zeros(0, dtype=np.float32)
    elif kind == "bytes":
        raise EpisodeDataError(f"{what}: feature {leaf.key!r} holds bytes, not numbers")
    else:
        arr = values
        if leaf.dtype == "bool":
            arr = arr != 0
        elif leaf.dtype == "uint64":
            arr = arr.view(np.uint64)
        else:
            arr = arr.astype(leaf.dtype, copy=False)
    width = math.prod(leaf.shape)
    if n is None:
        n = arr.size // width if width else 0
    if arr.size != n * width:
        raise EpisodeDataError(
            f"{what}: feature {leaf.key!r} has {arr.size} values, expected {n} steps x {width}"
        )
    return arr.reshape((n, *leaf.shape))


class RLDSReader:
    """An RLDS / TFDS builder directory around its :class:`EpisodeTable`; it implements
    :class:`sieve.io.protocol.DatasetReader`, as the LeRobot reader does. Use
    :func:`open_rlds` (or :func:`sieve.io.dispatch.open_dataset`)."""

    #: RLDS frames are images, taken by step: there is no video window to disagree with
    decode_by_index: bool = False

    def __init__(
        self,
        table: EpisodeTable,
        *,
        name: str,
        builder_version: str,
        split: str,
        leaves: list[Leaf],
        records: dict[int, _Record],
    ) -> None:
        #: the episodes, tasks and features (shared with the views)
        self.table = table
        self.name = name
        self.builder_version = builder_version
        self._split = split
        self._leaves = {leaf.name: leaf for leaf in leaves if leaf.in_steps}
        self._meta_leaves = [leaf for leaf in leaves if not leaf.in_steps]
        self._records = records
        self.version = "rlds"
        self.info: dict[str, Any] = {
            "fps": table.fps, "robot_type": None, "codebase_version": "rlds", "name": name,
        }  # fmt: skip
        self.robot_type: str | None = None
        self._cache: tuple[int, bytes, dict[str, Any]] | None = None
        #: episodes left out by ``--skip-bad`` and why (set by the command line)
        self.skipped_bad: dict[int, str] = {}
        #: the repo id the dataset was named by, if it was
        self.source_id: str | None = None
        #: examples are decoded in the caller's thread whatever this says (no read threads)
        self.read_workers = 0

    # --- metadata (the table's) -----------------------------------------------------
    @property
    def root(self) -> Path:
        return self.table.root

    @property
    def fps(self) -> float:
        return self.table.fps

    @property
    def features(self) -> dict[str, FeatureInfo]:
        return self.table.features

    @property
    def tasks(self) -> list[str]:
        return self.table.tasks

    @property
    def task_by_index(self) -> Mapping[int, str]:
        return self.table.task_by_index

    @property
    def cameras(self) -> list[str]:
        return self.table.cameras

    @property
    def numeric_columns(self) -> list[str]:
        return self.table.numeric_columns

    @property
    def episode_indices(self) -> np.ndarray:
        return self.table.episode_indices

    @property
    def num_episodes(self) -> int:
        return self.table.num_episodes

    @property
    def num_frames(self) -> int:
        return self.table.num_frames

    @property
    def restricted_from(self) -> int | None:
        """The whole dataset's number of episodes, for a view made by :meth:`restrict`."""
        return self.table.restricted_from

    def episode(self, ep: int) -> EpisodeInfo:
        """Episode ``ep``'s length and tasks (its ``data_path`` is the shard)."""
        return self.table.episode(ep)

    def episode_length(self, ep: int) -> int:
        return self.table.episode(ep).length

    def episode_task(self, ep: int) -> str:
        return self.table.episode_task(ep)

    # --- provenance -----------------------------------------------------------------
    @property
    def split(self) -> str | None:
        """The split read (``train`` unless ``split=`` / ``--split`` said)."""
        return self._split

    def tfds_id(self, ep: int) -> str | None:
        """The id TFDS gives this example (``ReadConfig(add_tfds_id=True)``)."""
        self.episode(ep)
        rec = self._records[int(ep)]
        return f"{rec.shard}__{rec.position}"

    def episode_metadata(self, ep: int) -> dict[str, Any]:
        """The episode's ``episode_metadata/*`` values (text as str, scalars unwrapped)."""
        self.episode(ep)
        return dict(self._records[int(ep)].metadata)

    def summary(self) -> dict[str, Any]:
        """A JSON-able description of the dataset."""
        return self.table.summary(
            version=f"rlds ({self.name} {self.builder_version}, split {self.split})",
            robot_type=self.robot_type,
            fingerprint=self.fingerprint(),
        )

    def fingerprint(self) -> str:
        """A stable hash of the metadata (builder, split, fps, features, episodes)."""
        if self.table.whole_fingerprint is not None:
            return self.table.whole_fingerprint
        payload = {
            "format": "rlds",
            "name": self.name,
            "builder_version": self.builder_version,
            "split": self.split,
            "fps": self.fps,  # RLDS stores none: the rate assumed (--fps) is part of the input
            "features": {k: [f.dtype, list(f.shape)] for k, f in sorted(self.features.items())},
            "episodes": [
                [e.index, e.length, list(e.tasks), self._records[i].shard]
                for i, e in sorted(self.table.episodes.items())
            ],
        }
        return fingerprint_of(payload)

    # --- restriction and lifetime ---------------------------------------------------
    def restrict(self, episodes: Iterable[int]) -> RLDSReader:
        """A view with only ``episodes``; its fingerprint stays the whole dataset's."""
        return self._with_table(self.table.restrict(episodes, self.fingerprint()))

    def reopen(self) -> RLDSReader:
        """The same dataset (and restriction) with its own open files (one per thread)."""
        return self._with_table(self.table.same_restriction(self.table.episodes))

    def _with_table(self, table: EpisodeTable) -> RLDSReader:
        return RLDSReader(
            table,
            name=self.name,
            builder_version=self.builder_version,
            split=self._split,
            leaves=[*self._leaves.values(), *self._meta_leaves],
            records=self._records,
        )

    def close(self) -> None:
        self._cache = None

    def __enter__(self) -> RLDSReader:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()

    def holds(self, columns: Sequence[str]) -> bool:
        """A reader of files holds no columns in memory."""
        return False

    def block_plan(
        self, episodes: Iterable[int] | None = None, max_frames: int = BLOCK_FRAMES
    ) -> list[np.ndarray] | None:
        """None: an example's length is known only once it is decoded."""
        return None

    # --- records --------------------------------------------------------------------
    def _example(self, ep: int) -> tuple[bytes, dict[str, Any]]:
        info = self.episode(ep)
        if self._cache is not None and self._cache[0] == info.index:
            return self._cache[1], self._cache[2]
        rec = self._records[info.index]
        path = self.root / rec.shard
        if not path.is_file():
            raise DatasetFormatError(f"shard {path} is missing; re-download the dataset")
        what = f"episode {info.index} ({rec.shard}, record {rec.position})"
        # one open per episode (no handle outlives the call; the record is cached)
        with open(path, "rb") as fh:
            data = tfrecord.read_record(fh, rec.offset, rec.size, what=what)
        spans = tfrecord.parse_example(data, lazy=True)
        self._cache = (info.index, data, spans)
        return data, spans

    def _feature(self, ep: int, leaf: Leaf, n: int | None) -> Any:
        data, spans = self._example(ep)
        what = f"episode {ep} ({self._records[int(ep)].shard})"
        span = spans.get(leaf.key)
        feat = tfrecord.decode_feature(data, span) if span is not None else ("empty", None)
        return _decode_values(leaf, feat, n, what)

    def iter_blocks(
        self,
        columns: Sequence[str],
        *,
        episodes: Iterable[int] | None = None,
        max_frames: int = BLOCK_FRAMES,
    ) -> Iterator[EpisodeBlock]:
        """Blocks of episodes decoded one by one (each is one TFRecord example)."""
        yield from blocks_from_episodes(self, columns, episodes=episodes, max_frames=max_frames)

    def iter_episodes(
        self, columns: Sequence[str] | None = None, episodes: Iterable[int] | None = None
    ) -> Iterator[tuple[int, dict[str, np.ndarray]]]:
        """Yield ``(episode_index, columns)`` one episode at a time (sorted unless given)."""
        order = self.episode_indices.tolist() if episodes is None else [int(e) for e in episodes]
        for ep in order:
            yield ep, self.read_episode(ep, columns)

    def read_episode(self, ep: int, columns: Sequence[str] | None = None) -> dict[str, np.ndarray]:
        info = self.episode(ep)
        if info.length == 0:
            raise EpisodeDataError(
                f"episode {info.index} is empty (0 steps); leave it out with"
                f" --exclude-episodes {info.index}"
            )
        cols = list(self.numeric_columns) if columns is None else (
            [columns] if isinstance(columns, str) else list(columns)
        )  # fmt: skip
        missing = [c for c in cols if c not in self.numeric_columns]
        if missing:
            raise EpisodeDataError(
                f"episode {ep}: column(s) {missing} do not exist in {self.root}; the numeric"
                f" columns are {self.numeric_columns}"
            )
        out: dict[str, np.ndarray] = {}
        for c in cols:
            arr = self._feature(ep, self._leaves[c], info.length)
            out[c] = arr.reshape(len(arr)) if self._leaves[c].shape in ((), (1,)) else arr
        return out

    # --- frames ---------------------------------------------------------------------
    @property
    def frames_are_images(self) -> bool:
        """RLDS images are decoded from the records: export encodes them to video."""
        return True

    def video_packets(self, ep: int, camera: str) -> PacketRun | None:
        """No mp4 to copy packets from: the frames are images."""
        return None

    def video_frame_count(self, ep: int, camera: str) -> int:
        self._check_camera(camera)
        return len(self._feature(ep, self._leaves[camera], None))

    def video_path(self, ep: int, camera: str) -> Path:
        self._check_camera(camera)
        return self.root / self._records[int(self.episode(ep).index)].shard

    def _check_camera(self, camera: str) -> None:
        if camera not in self.cameras:
            raise EpisodeDataError(
                f"camera {camera!r} does not exist in {self.root}; the cameras are {self.cameras}"
            )

    def read_frames(
        self, ep: int, camera: str, frame_indices: Sequence[int] | np.ndarray
    ) -> np.ndarray:
        """Decoded frames ``uint8 (n, H, W, 3)`` at episode-relative ``frame_indices``."""
        from sieve._deps import require

        image = require("PIL.Image", extra="rlds", purpose="decoding RLDS image observations")
        self._check_camera(camera)
        length = self.episode_length(ep)
        idx = np.asarray(frame_indices, dtype=np.int64).reshape(-1)
        bad = idx[(idx < 0) | (idx >= length)]
        if len(bad):
            raise EpisodeDataError(
                f"episode {ep}: frame indices {bad[:5].tolist()} are outside 0..{length - 1}"
            )
        encoded = self._feature(ep, self._leaves[camera], None)
        if len(encoded) != length:
            raise EpisodeDataError(
                f"episode {ep}, camera {camera!r}: {len(encoded)} images for {length} steps"
            )
        frames = []
        for i in idx.tolist():
            try:
                with image.open(io.BytesIO(encoded[i])) as im:
                    frames.append(np.asarray(im.convert("RGB"), dtype=np.uint8))
            except (OSError, ValueError) as exc:
                raise EpisodeDataError(
                    f"episode {ep}, camera {camera!r}, step {i}: the image cannot be decoded"
                    f" ({exc})"
                ) from exc
        if not frames:
            h, w = (*self.features[camera].shape, 0, 0)[:2]
            return np.zeros((0, h, w, 3), dtype=np.uint8)
        return np.stack(frames)

    # --- gripper --------------------------------------------------------------------
    def gripper_convention(self) -> GripperConvention | None:
        """The end-effector signal by Open X-Embodiment conventions (docs/rlds.md)."""
        cols = self.numeric_columns
        name = self.name.lower()
        if "observation.gripper_closed" in cols:
            return GripperConvention(
                "observation.gripper_closed",
                "using observation.gripper_closed (Open X-Embodiment / RT-1 convention: absolute,"
                " 1 = closed; action.gripper_closedness_action is relative, +1 close / -1 open)",
            )
        if name.startswith("bridge") and "action" in cols and self.features["action"].shape == (7,):
            return GripperConvention(
                "action[-1]",
                "using action[-1] (Bridge convention: absolute gripper command, 1 = open,"
                " 0 = closed; pass --gripper-invert to make 'closed' the low side)",
            )
        return None

    def __repr__(self) -> str:
        return (
            f"RLDSReader({str(self.root)!r}, {self.name} {self.builder_version},"
            f" split={self.split}, episodes={self.num_episodes}, frames={self.num_frames},"
            f" cameras={self.cameras})"
        )


def _step_features(leaves: list[Leaf]) -> dict[str, FeatureInfo]:
    """The features SIEVE reads of the step leaves: images as cameras ("video"), numeric
    tensors of a fixed shape as columns (text and other leaves are left out)."""
    features: dict[str, FeatureInfo] = {}
    for leaf in leaves:
        if not leaf.in_steps:
            continue
        if leaf.kind == "image":
            features[leaf.name] = FeatureInfo(
                leaf.name, "video", leaf.shape, ["height", "width", "channels"]
            )
        elif (
            leaf.kind == "tensor"
            and leaf.dtype in NUMERIC_DTYPES
            and all(d > 0 for d in leaf.shape)
        ):
            features[leaf.name] = FeatureInfo(leaf.name, leaf.dtype, leaf.shape or (1,), None)
    return features


def _shard_names(name: str, split: dict[str, Any], file_format: str) -> list[str]:
    template = split.get("filepathTemplate") or "{DATASET}-{SPLIT}.{FILEFORMAT}-{SHARD_X_OF_Y}"
    n = len(split.get("shardLengths", []))
    names = []
    for i in range(n):
        names.append(
            template.replace("{DATASET}", name)
            .replace("{SPLIT}", split["name"])
            .replace("{FILEFORMAT}", file_format)
            .replace("{SHARD_X_OF_Y}", f"{i:05d}-of-{n:05d}")
            .replace("{SHARD_INDEX}", f"{i:05d}")
            .replace("{NUM_SHARDS}", f"{n:05d}")
        )
    return names


def _text(values: list[bytes]) -> str:
    return values[0].decode("utf-8", errors="replace") if values else ""


def open_rlds(
    root: str | os.PathLike[str], *, split: str | None = None, fps: float | None = None
) -> RLDSReader:
    """Open the RLDS / TFDS builder directory ``root`` (``<name>/<version>/`` or ``<name>/``).

    Every record header of the split is read and each episode's step count, task and
    ``episode_metadata`` decoded (the images are not decoded).
    """
    builder = find_builder_dir(Path(root))
    info, features_json = _read_tfds_metadata(builder)
    name = str(info.get("name") or builder.parent.name)
    file_format = str(info.get("fileFormat") or "tfrecord")
    if file_format != "tfrecord":
        raise DatasetFormatError(
            f"{builder}: file format {file_format!r} is not supported (only tfrecord)"
        )
    split = split or "train"
    splits = {s["name"]: s for s in info.get("splits", [])}
    if split not in splits:
        raise ConfigError(
            f"{builder} has no split {split!r}; its splits are {sorted(splits)} (pass --split)"
        )
    leaves = _leaves(features_json)
    plan = _scan_plan(builder, leaves)
    fps = _resolve_fps(fps, name, builder)
    scan = _SplitScan()
    lengths = [int(x) for x in splits[split].get("shardLengths", [])]
    for shard, expected in zip(
        _shard_names(name, splits[split], file_format), lengths, strict=True
    ):
        # a shard is a file of the builder folder, never a path elsewhere
        check_component(shard, "the shard file name", builder / "dataset_info.json")
        path = builder / shard
        if not path.is_file():
            raise DatasetFormatError(f"shard {path} of split {split!r} is missing; re-download it")
        position = _scan_shard(path, shard, plan, scan)
        if position != expected:
            raise DatasetFormatError(
                f"{path} holds {position} records, dataset_info.json says {expected};"
                " the shard is incomplete: re-download it"
            )
    table = EpisodeTable(
        builder,
        fps=float(fps),
        features=_step_features(leaves),
        episodes=scan.episodes,
        tasks=scan.tasks,
    )
    reader = RLDSReader(
        table,
        name=name,
        builder_version=str(info.get("version") or builder.name),
        split=split,
        leaves=leaves,
        records=scan.records,
    )
    logger.debug("opened %r", reader)
    return reader


def _read_tfds_metadata(builder: Path) -> tuple[dict[str, Any], dict[str, Any]]:
    """The builder's ``dataset_info.json`` and ``features.json``, parsed."""
    try:
        info = json.loads((builder / "dataset_info.json").read_text(encoding="utf-8"))
        features_json = json.loads((builder / "features.json").read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:
        raise DatasetFormatError(f"{builder}: unreadable TFDS metadata ({exc})") from exc
    return info, features_json


@dataclass(frozen=True)
class _ScanPlan:
    """Which features of each record :func:`open_rlds` decodes, and what for."""

    counter: Leaf  # the feature whose length is the episode's step count
    task_keys: list[str]  # step text features that hold the task
    meta_leaves: list[Leaf]  # the episode_metadata features
    wanted: set[str]  # every key above


def _scan_plan(builder: Path, leaves: list[Leaf]) -> _ScanPlan:
    """The features to decode per episode (refuses a builder with no ``steps``)."""
    step_leaves = [leaf for leaf in leaves if leaf.in_steps]
    if not step_leaves:
        raise DatasetFormatError(f"{builder}: no 'steps' sequence in features.json; not RLDS")
    by_key = {leaf.key: leaf for leaf in leaves}
    # the step count: from a scalar flag, else from any fixed-shape step feature
    counter = next(
        (by_key[k] for k in ("steps/is_first", "steps/is_last") if k in by_key),
        next(
            (lf for lf in step_leaves if lf.kind == "tensor" and all(d > 0 for d in lf.shape)),
            step_leaves[0],
        ),
    )
    task_keys = [
        lf.key for lf in step_leaves if lf.kind == "text" and lf.key.rsplit("/", 1)[-1] in TASK_KEYS
    ]
    meta_leaves = [lf for lf in leaves if not lf.in_steps]
    wanted = {counter.key, *task_keys, *(lf.key for lf in meta_leaves)}
    return _ScanPlan(counter, task_keys, meta_leaves, wanted)


def _resolve_fps(fps: float | None, name: str, builder: Path) -> float:
    """``fps`` checked, or the known rate of dataset ``name``, or :data:`DEFAULT_FPS`
    (with a warning)."""
    if fps is not None and (
        isinstance(fps, bool) or not isinstance(fps, int | float) or not 0 < fps <= 10_000
    ):
        raise ConfigError(
            f"fps must be a positive, finite control rate in Hz (at most 10000), got {fps!r}"
        )
    if fps is None:
        fps = KNOWN_FPS.get(name)
        if fps is None:
            fps = DEFAULT_FPS
            logger.warning(
                "%s: RLDS stores no frame rate and %r is not a known Open X-Embodiment dataset;"
                " assuming %g fps (pass --fps)", builder, name, fps,
            )  # fmt: skip
    return fps


@dataclass
class _SplitScan:
    """What :func:`open_rlds` has gathered so far, episode by episode in file order."""

    records: dict[int, _Record] = field(default_factory=dict)
    episodes: dict[int, EpisodeInfo] = field(default_factory=dict)
    tasks: list[str] = field(default_factory=list)  # distinct, in order of first use
    seen: set[str] = field(default_factory=set)


def _scan_shard(path: Path, shard: str, plan: _ScanPlan, scan: _SplitScan) -> int:
    """Add every record of the shard at ``path`` to ``scan``; return how many there were."""
    with open(path, "rb") as fh:
        position = 0
        for offset, size in tfrecord.iter_record_offsets(path):
            ep = len(scan.records)
            what = f"episode {ep} ({shard}, record {position})"
            data = tfrecord.read_record(fh, offset, size, what=what)
            feats = tfrecord.parse_example(data, plan.wanted)
            counter = plan.counter
            length = len(
                _decode_values(counter, feats.get(counter.key, ("empty", None)), None, what)
            )
            task = next(
                (
                    _text(feats[k][1])
                    for k in plan.task_keys
                    if feats.get(k, ("empty",))[0] == "bytes"
                ),
                "",
            )
            meta = _episode_meta(feats, plan.meta_leaves, what)
            scan.records[ep] = _Record(shard, position, offset, size, meta)
            scan.episodes[ep] = EpisodeInfo(ep, length, (task,) if task else (), shard, 0, length)
            if task and task not in scan.seen:
                scan.seen.add(task)
                scan.tasks.append(task)
            position += 1
    return position


def _episode_meta(feats: dict[str, Any], meta_leaves: list[Leaf], what: str) -> dict[str, Any]:
    """The ``episode_metadata`` values of one parsed record (text as str, scalars unwrapped)."""
    meta: dict[str, Any] = {}
    for lf in meta_leaves:
        kind, values = feats.get(lf.key, ("empty", None))
        if kind == "bytes":
            meta[lf.name] = _text(values) if lf.kind == "text" else values[0]
        elif kind in ("float", "int64"):
            v = _decode_values(lf, (kind, values), 1, what)[0]
            meta[lf.name] = v.item() if v.ndim == 0 else v.tolist()
    return meta
