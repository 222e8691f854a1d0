"""Primitives across the datasets of a mixture: one vocabulary, or one per dataset.

``--primitives per-dataset``: every dataset keeps the primitives its own run found; a
primitive of one dataset is never the same term as one of another, so the budget moves
by how saturated each dataset's own structure is.

``--primitives shared``: the segment features of every dataset (as their runs cached them
in ``embeddings/``) are pooled, reduced and clustered once, with the K search of a single
run (:func:`sieve.pipeline.run.select_from_arrays`); a "grasp" in one dataset and in
another is then one primitive, and a dataset whose primitives and transitions the others
already show gains little. It needs one feature space: the same encoder and feature width
in every dataset.

``--primitives auto`` (the default) chooses shared when every dataset was embedded by the
same encoder into features of the same width and, for the proprio encoder, when nothing
separates their spaces that the encoder's standardisation leaves in (:func:`choose_space`):
the same state/action columns, the same robot type (where both datasets name one) and the
same gripper polarity. Per dataset otherwise.

Why units do not separate them: the proprio encoder standardises every feature dimension
on its own dataset's mean and spread, and every feature is linear in its dimension's
values within a segment (values at the start, middle and end, mean, spread, displacement
and path length), so a dataset that stores a dimension multiplied by a positive factor
(other units: ``state_scale``, ``action_scale`` in a benchmark source) or shifted by a
constant gets the same standardised features; the frame rate only shifts the log frame
count, which the centring removes too. A sign is not removed: a gripper stored with the
other polarity (``gripper_invert``) gives its dimensions' features the opposite sign, so
"closing" in one dataset would sit where "opening" sits in the other. Two robots whose
layouts merely have the same width do not share a space either, unless asked (``shared``).
"""

from __future__ import annotations

import itertools
import json
import logging
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from sieve.errors import ConfigError
from sieve.pipeline.mixture_exposure import RunStructure

__all__ = ["SharedPrimitives", "choose_space", "feature_store", "shared_primitives"]

log = logging.getLogger(__name__)

_ONE_SPACE_ENCODERS = ("vjepa2", "image")


def feature_store(
    folder: str | Path, selection: dict[str, Any]
) -> tuple[Path, dict[str, Any]] | None:
    """The embedding store under a run folder that holds the features its selection used
    (same dataset fingerprint, encoder and segmentation), and its key; None if absent."""
    import pyarrow.parquet as pq

    from sieve.encoders.store import segmentation_hash

    root = Path(folder) / "embeddings"
    if not root.is_dir():
        return None
    segments = pq.read_table(Path(folder) / "segments.parquet")
    spans: dict[int, list[tuple[int, int]]] = {}
    for ep, start, end in zip(
        segments.column("episode_index").to_pylist(),
        segments.column("start_frame").to_pylist(),
        segments.column("end_frame").to_pylist(),
        strict=True,
    ):
        if start is None or end is None:
            return None
        spans.setdefault(int(ep), []).append((int(start), int(end)))
    wanted = {
        "dataset_fingerprint": selection.get("dataset", {}).get("fingerprint"),
        "encoder": selection.get("config", {}).get("encoder"),
        "segmentation": segmentation_hash(spans),
    }
    # a run of --proprio-features auto that switched keeps both encodings: the one its
    # config names (motion) is the one it selected with
    features = selection.get("config", {}).get("encoder_options", {}).get("features")
    for key_file in sorted(root.glob("*/key.json")):
        key = json.loads(key_file.read_text(encoding="utf-8"))
        if all(key.get(k) == v for k, v in wanted.items()) and _same_features(key, features):
            return key_file.parent, key
    return None


def _same_features(key: dict[str, Any], features: Any) -> bool:
    """Whether a store's key holds the proprio feature set ``features`` (the run config's
    ``features`` option: ``motion``, or pose where it is ``pose``, ``auto`` or not given).
    Other encoders have no feature sets."""
    settings = key.get("settings") or {}
    if settings.get("name") != "proprio":
        return True
    wanted = "motion" if features == "motion" else "pose"
    return bool(settings.get("features", "pose") == wanted)


def _layout(selection: dict[str, Any], key: dict[str, Any] | None) -> tuple[Any, ...]:
    encoder = selection.get("config", {}).get("encoder")
    columns = None if key is None else tuple(key.get("settings", {}).get("columns") or ())
    return (encoder, selection.get("feature_dim"), columns)


#: What separates two proprio feature spaces beyond the columns (see the module doc): the
#: key of each dataset's conventions and how the reason names it.
_CONVENTIONS = (("robot_type", "robot types"), ("gripper_invert", "gripper polarities"))


def _conventions_differ(conventions: Sequence[Mapping[str, Any]]) -> str | None:
    """Why the datasets' recording conventions keep their proprio features apart (None:
    nothing does). A robot type that a dataset does not record matches any."""
    for key, what in _CONVENTIONS:
        values = [c.get(key) for c in conventions]
        if key == "gripper_invert":
            values = [bool(v) for v in values]
        known = {v for v in values if v is not None}
        if len(known) > 1:
            found = ", ".join(sorted(str(v) for v in known))
            return f"different {what} ({found})"
    return None


def choose_space(
    asked: str,
    selections: Sequence[dict[str, Any]],
    keys: Sequence[dict[str, Any] | None],
    conventions: Sequence[Mapping[str, Any]] | None = None,
) -> tuple[str, str]:
    """``per-dataset`` or ``shared`` for ``--primitives asked`` (see the module doc), and
    the reason; ``conventions``: per dataset its ``robot_type`` and ``gripper_invert``."""
    layouts = [_layout(s, k) for s, k in zip(selections, keys, strict=True)]
    one_width = len({(enc, dim) for enc, dim, _ in layouts}) == 1
    if asked == "shared":
        if not one_width:
            found = ", ".join(f"{enc} ({dim} dims)" for enc, dim, _ in layouts)
            raise ConfigError(
                "--primitives shared needs one feature space, the same encoder and feature"
                f" width in every dataset; the datasets have {found}: use --primitives"
                " per-dataset"
            )
        return "shared", "asked"
    if asked == "per-dataset":
        return "per-dataset", "asked"
    if any(k is None for k in keys):
        return "per-dataset", "no cached segment features to pool"
    if not one_width:
        return "per-dataset", "different encoders or feature widths"
    encoder = layouts[0][0]
    if encoder in _ONE_SPACE_ENCODERS:
        return "shared", f"one {encoder} feature space"
    if len(set(layouts)) != 1:
        return "per-dataset", "different state/action columns"
    differ = _conventions_differ(conventions or [{} for _ in layouts])
    if differ is not None:
        return "per-dataset", differ
    return "shared", "the same columns, robot type and gripper polarity"


@dataclass(frozen=True)
class SharedPrimitives:
    """One primitive vocabulary over every dataset's segments."""

    labels: list[np.ndarray]  # per dataset, the shared id of each segment (sorted order)
    k: int


def shared_primitives(
    folders: Sequence[Path],
    runs: Sequence[RunStructure],
    selections: Sequence[dict[str, Any]],
    stores: Sequence[tuple[Path, dict[str, Any]] | None],
    *,
    seed: int,
) -> SharedPrimitives:
    """Cluster the union of the datasets' cached segment features into one vocabulary: the
    PCA and K search of a single ``sieve`` run, with the first dataset's K-search options."""
    from sieve.encoders.store import EmbeddingStore
    from sieve.pipeline.config import SelectConfig
    from sieve.pipeline.run import select_from_arrays
    from sieve.stages.configs import EncodeConfig, PrimitiveConfig

    values, episode, segment, sizes = [], [], [], []
    shift = 0
    for folder, structure, store in zip(folders, runs, stores, strict=True):
        if store is None:
            raise ConfigError(
                f"{folder}: no cached segment features (embeddings/) to share primitives"
                " across datasets; rerun without --no-cache, or use --primitives per-dataset"
            )
        wanted = set(structure.episodes.tolist())
        chunks = list(EmbeddingStore(store[0], store[1]).iter_chunks(episodes=wanted))
        ep = np.concatenate([c[0] for c in chunks])
        if ep.size != structure.labels.size:
            raise ConfigError(
                f"{store[0]} holds {ep.size} segments of the run's episodes, the run has"
                f" {structure.labels.size}; rerun the mixture (or use --primitives per-dataset)"
            )
        seg = np.concatenate([c[1] for c in chunks])
        vec = np.concatenate([c[2] for c in chunks], axis=0)
        order = np.lexsort((seg, ep))
        dense = np.unique(ep, return_inverse=True)[1].reshape(-1)
        values.append(vec[order])
        episode.append(dense[order] + shift)
        segment.append(seg[order])
        sizes.append(int(order.size))
        shift += int(dense.max()) + 1
    options = dict(selections[0].get("config", {}))
    primitives: dict[str, Any] = {
        k: tuple(v) if k == "k_list" and v is not None else v
        for k, v in dict(options.get("primitives", {})).items()
    }
    config = SelectConfig(
        primitives=PrimitiveConfig(**primitives),
        encode=EncodeConfig(n_components=int(options.get("n_components", 256))),
        seed=int(seed),
    )
    run = select_from_arrays(
        np.concatenate(values, axis=0), np.concatenate(episode), np.concatenate(segment), 1,
        config=config,
    )  # fmt: skip
    labels = np.asarray(run.segments.column("primitive").to_numpy(), dtype=np.int64)
    bounds = np.cumsum([0, *sizes])
    log.info("shared primitives: K = %d over %d datasets' segments", run.k, len(folders))
    return SharedPrimitives([labels[a:b] for a, b in itertools.pairwise(bounds)], run.k)
