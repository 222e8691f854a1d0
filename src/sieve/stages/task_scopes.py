"""Task scopes from the task annotations users have.

With ``task_scope`` the budget is split over tasks and patterns are compared within a
task. Real annotations make "the task" hard to read off: the LeRobot conversion of
BridgeData V2 has 22,199 task strings for 50,415 episodes, strings differ in case and
punctuation, and many Open X-Embodiment episodes carry none. Used as they are, every
one-episode string becomes a scope with a budget share of a fraction of an episode, and
the split of the remainders decides which tasks are kept at all.

:func:`resolve_scopes` turns the strings into scopes:

``exact``
    one scope per distinct string, as given (what the first version did);
``auto``
    1. strings are normalised: Unicode NFKC, lower case, punctuation dropped, filler
       words ("please", "the", "robot", ...) dropped, spaces collapsed;
    2. a normalised string held by at least ``min_scope`` episodes
       (``max(2, ceil(1%`` of the pool``))``) is a trusted scope;
    3. if the trusted scopes hold at least half of the annotated episodes, every other
       episode (a rare string, an empty one) joins the trusted scope whose episodes it is
       closest to in structure (cosine between its mean segment feature and the scope's);
    4. otherwise the annotation does not group the episodes (it is near unique), and the
       scopes come from structure alone: k-means over the episodes' mean segment
       features, K chosen by the silhouette score (at most 20, at least 2 episodes per
       scope on average x 10), the candidates tried in order and stopped once
       ``STRUCTURE_PATIENCE`` in a row have not improved the score. Above
       ``STRUCTURE_FIT_ROWS`` episodes K is chosen and the clusters fitted on a seeded
       sample of that many, and every episode joins its nearest centre.

``none`` puts every episode into one scope. The result says which case applied, so that
``selection.json`` records how the scopes were made.
"""

from __future__ import annotations

import logging
import math
import re
import unicodedata
from collections import Counter
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from sieve.errors import ConfigError

__all__ = [
    "SCOPE_MODES",
    "STRUCTURE_FIT_ROWS",
    "STRUCTURE_PATIENCE",
    "Scopes",
    "episode_vectors",
    "normalise_task",
    "resolve_scopes",
    "structural_scopes",
    "structural_scopes_at",
    "text_groups",
]

log = logging.getLogger(__name__)

SCOPE_MODES = ("exact", "auto", "none")

_FILLER = frozenset(
    [
        "please",
        "kindly",
        "now",
        "then",
        "robot",
        "can",
        "could",
        "you",
        "go",
        "and",
        "the",
        "a",
        "an",
        "just",
        "to",
    ]
)
_PUNCT = re.compile(r"[^\w\s]+", re.UNICODE)
_SPACE = re.compile(r"\s+")


def normalise_task(text: str) -> str:
    """The comparable form of a task string ("" for an empty or filler-only one)."""
    text = unicodedata.normalize("NFKC", str(text)).lower()
    text = _PUNCT.sub(" ", text).replace("_", " ")
    words = [w for w in _SPACE.split(text) if w and w not in _FILLER]
    return " ".join(words)


@dataclass
class Scopes:
    """Scope id per episode position, a name per scope, and how they were made."""

    scope: np.ndarray
    names: list[str]
    info: dict[str, Any] = field(default_factory=dict)


def episode_vectors(z: np.ndarray, offsets: np.ndarray, block: int = 65_536) -> np.ndarray:
    """Unit mean segment feature of each episode (float64, (N, d)), ``block`` episodes at
    a time (z is never converted to float64 whole: 6 GB for 3M segments x 256)."""
    n = offsets.size - 1
    out = np.zeros((n, z.shape[1]), dtype=np.float64)
    lengths = np.diff(offsets)
    for first in range(0, n, block):
        last = min(first + block, n)
        lo, hi = int(offsets[first]), int(offsets[last])
        if hi == lo:
            continue
        has = np.flatnonzero(lengths[first:last] > 0)  # an empty episode's vector stays 0
        # summed in float64 row by row, as after a float64 copy, without making the copy
        sums = np.add.reduceat(z[lo:hi], offsets[first + has] - lo, axis=0, dtype=np.float64)
        norms = np.linalg.norm(sums, axis=1, keepdims=True)
        unit = np.divide(sums, norms, out=np.zeros_like(sums), where=norms > 0)
        out[first + has] = unit
    return out


# Above this many episodes the structural K is chosen, and the clusters fitted, on a
# seeded sample; every episode then joins its nearest centre. At most 20 scopes are
# looked for, which a sample of this size resolves; fitting 19 candidate K with 4 starts
# each on every episode took most of sieve-plus's time at 100K episodes.
STRUCTURE_FIT_ROWS = 10_000

# The candidates K = 2, 3, ... stop once this many in a row have not beaten the best
# silhouette so far. On pools without task structure the score falls from K = 2 on, and
# the larger K cost the most (more Lloyd iterations): at 100K episodes the 19 candidates
# took 5.6 s of the session check's 7.9 s, the first six 0.9 s.
STRUCTURE_PATIENCE = 4


def _silhouette(distances: np.ndarray, labels: np.ndarray) -> float:
    """Mean silhouette coefficient of ``labels`` (at least two clusters) under the square
    matrix ``distances`` with a zero diagonal: the value of
    ``sklearn.metrics.silhouette_score(distances, labels, metric="precomputed")`` up to
    float rounding, from one product with the cluster-indicator matrix instead of a pass
    over row chunks per call."""
    _, codes = np.unique(labels, return_inverse=True)
    n = codes.size
    sizes = np.bincount(codes).astype(np.float64)
    indicator = np.zeros((n, sizes.size))
    indicator[np.arange(n), codes] = 1.0
    sums = distances @ indicator  # (n, k): each point's summed distance to each cluster
    own = sizes[codes]
    rows = np.arange(n)
    intra = sums[rows, codes] / np.maximum(own - 1.0, 1.0)
    means = sums / sizes
    means[rows, codes] = np.inf
    inter = means.min(axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        coef = (inter - intra) / np.maximum(intra, inter)
    coef[own == 1] = 0.0
    return float(np.nan_to_num(coef).mean())


def _structural_fit(
    n: int, rows_of: Callable[[np.ndarray | None], np.ndarray], seed: int, fit_rows: int
) -> tuple[Any, int, float, bool]:
    """The k-means model of the best structural K for ``n`` episodes (None where no K
    splits the sample), that K, its silhouette, and whether it was fitted on every
    episode. ``rows_of(idx)`` gives the episode vectors of the episodes ``idx`` (None:
    every episode); above ``fit_rows`` episodes only a seeded sample of them is asked for."""
    from sklearn.cluster import KMeans
    from sklearn.metrics.pairwise import cosine_distances

    rng = np.random.default_rng(seed)
    whole = n <= fit_rows
    fit = rows_of(None if whole else np.sort(rng.choice(n, size=fit_rows, replace=False)))
    m = fit.shape[0]
    k_max = max(2, min(20, n // 10))
    sample = rng.choice(m, size=min(m, 4000), replace=False)
    # the silhouette of every candidate K is scored on the same sample: its distances once
    distances = cosine_distances(fit[sample])
    best: tuple[float, int, Any] | None = None
    since_best = 0
    for k in range(2, k_max + 1):
        model = KMeans(n_clusters=k, n_init=4, random_state=seed).fit(fit)
        labels = model.labels_
        if len(np.unique(labels[sample])) < 2:
            continue
        score = _silhouette(distances, labels[sample])
        if best is None or score > best[0] + 1e-12:
            best, since_best = (score, k, model), 0
        else:
            since_best += 1
            if since_best >= STRUCTURE_PATIENCE:
                break
    if best is None:
        return None, 1, 0.0, whole
    score, k, model = best
    return model, k, score, whole


def _assigned(
    n: int,
    rows_of: Callable[[np.ndarray | None], np.ndarray],
    positions: np.ndarray | None,
    seed: int,
    fit_rows: int,
) -> tuple[np.ndarray, int, float]:
    """The structural scope of the episodes at ``positions`` (None: every episode) of a
    pool of ``n``, its K and silhouette; ``rows_of`` as for :func:`_structural_fit`."""
    size = n if positions is None else positions.size
    if n < 4:
        return np.zeros(size, dtype=np.int64), 1, 0.0
    model, k, score, whole = _structural_fit(n, rows_of, seed, fit_rows)
    if model is None:
        return np.zeros(size, dtype=np.int64), 1, 0.0
    if whole:
        labels: np.ndarray = np.asarray(model.labels_, np.int64)
        return (labels if positions is None else labels[positions]), k, score
    return _nearest_centre(rows_of(positions), model.cluster_centers_), k, score


def _structural_clusters(
    vectors: np.ndarray, seed: int, fit_rows: int = STRUCTURE_FIT_ROWS
) -> tuple[np.ndarray, int, float]:
    return _assigned(
        vectors.shape[0], lambda idx: vectors if idx is None else vectors[idx], None, seed, fit_rows
    )


def structural_scopes(vectors: np.ndarray, seed: int = 0) -> np.ndarray:
    """The scope of every episode found from structure alone (step 4 of the module
    docstring), as ``auto`` makes them where the text does not group the episodes."""
    return _structural_clusters(vectors, seed)[0]


def _episode_vectors_at(z: np.ndarray, offsets: np.ndarray, idx: np.ndarray) -> np.ndarray:
    """:func:`episode_vectors` of the episodes ``idx`` alone (the same values: each
    episode's rows are summed in their order either way)."""
    lengths = offsets[idx + 1] - offsets[idx]
    inner = np.concatenate([[0], np.cumsum(lengths)]).astype(np.int64)
    rows = np.repeat(offsets[idx] - inner[:-1], lengths) + np.arange(int(inner[-1]))
    return episode_vectors(z[rows], inner)


def structural_scopes_at(
    z: np.ndarray,
    offsets: np.ndarray,
    positions: np.ndarray,
    seed: int = 0,
    fit_rows: int = STRUCTURE_FIT_ROWS,
) -> np.ndarray:
    """The structural scopes :func:`structural_scopes` gives the episodes at ``positions``
    (``z``: segment features, episode ``i`` owning rows ``offsets[i]:offsets[i + 1]``),
    from the vectors of those episodes and of the fitting sample alone: what the session
    check needs of a large pool, without every episode's vector."""
    offsets = np.asarray(offsets, np.int64)

    def rows_of(idx: np.ndarray | None) -> np.ndarray:
        return episode_vectors(z, offsets) if idx is None else _episode_vectors_at(z, offsets, idx)

    where = np.asarray(positions, np.int64)
    return _assigned(offsets.size - 1, rows_of, where, seed, fit_rows)[0]


def _nearest_centre(vectors: np.ndarray, centres: np.ndarray, block: int = 65_536) -> np.ndarray:
    """Index of the closest centre (squared Euclidean) of every row, a block at a time."""
    centres = np.asarray(centres, dtype=np.float64)
    c_sq = np.einsum("ij,ij->i", centres, centres)
    out = np.empty(vectors.shape[0], dtype=np.int64)
    for start in range(0, vectors.shape[0], block):
        rows = np.asarray(vectors[start : start + block], dtype=np.float64)
        out[start : start + block] = np.argmin(c_sq[None, :] - 2.0 * rows @ centres.T, axis=1)
    return out


def _normalise_all(tasks: Sequence[str]) -> list[str]:
    """:func:`normalise_task` of every string, each distinct string normalised once."""
    normalised: dict[str, str] = {}
    return [
        normalised[t] if t in normalised else normalised.setdefault(t, normalise_task(t))
        for t in tasks
    ]


def _display_names(tasks: Sequence[str], norm: Sequence[str], keys: list[str]) -> list[str]:
    """A name for each scope of normalised string ``keys[s]``: the original string most of
    its episodes carry (ties: the first in sorted order), so that a user reads the text
    they wrote ("Pick up the cube." rather than "pick up cube")."""
    wanted = set(keys)
    raw: dict[str, Counter[str]] = {key: Counter() for key in keys}
    for text, key in zip(tasks, norm, strict=True):
        if key in wanted:
            raw[key][str(text)] += 1
    return [min(raw[key].items(), key=lambda kv: (-kv[1], kv[0]))[0] for key in keys]


def _trusted_strings(norm: Sequence[str]) -> tuple[list[int], Counter[str], int, list[str]]:
    """The annotated positions of the normalised strings ``norm``, each string's count, the
    smallest count of a trusted scope, and the trusted strings (step 2 of the module
    docstring)."""
    annotated = [i for i, t in enumerate(norm) if t]
    counts = Counter(norm[i] for i in annotated)
    min_scope = max(2, math.ceil(0.01 * len(norm)))
    return annotated, counts, min_scope, sorted(t for t, c in counts.items() if c >= min_scope)


def _groups(annotated: list[int], counts: Counter[str], trusted: list[str]) -> bool:
    """Whether the trusted strings hold at least half of the annotated episodes."""
    return bool(trusted) and sum(counts[t] for t in trusted) >= 0.5 * max(len(annotated), 1)


def text_groups(tasks: Sequence[str]) -> bool | None:
    """Whether the task strings group the episodes (``auto`` takes its scopes from the
    text), False where they are annotated but do not (``auto`` takes its scopes from
    structure), None where no episode has a string (no text to judge)."""
    annotated, counts, _, trusted = _trusted_strings(_normalise_all(tasks))
    if not annotated:
        return None
    return _groups(annotated, counts, trusted)


def _structure_names(norm: Sequence[str], labels: np.ndarray, k: int) -> list[str]:
    """A name for each structural scope: "structure S: " and the three words most of its
    annotated episodes' normalised strings hold (a word counts once per episode; ties in
    the order the words first occur in the scope's episodes), or "structure S".

    Each distinct string is split once, its words counted with the number of the scope's
    episodes that carry it, the strings taken in the order they first occur in the scope:
    the counts and their order are those of counting every episode's words in turn."""
    index: dict[str, int] = {}
    ids = np.fromiter((index.setdefault(t, len(index)) for t in norm), np.int64, len(norm))
    distinct = list(index)
    labels = np.asarray(labels)
    names = []
    for s in range(k):
        members = ids[labels == s]
        uniq, first, counts = np.unique(members, return_index=True, return_counts=True)
        order = np.argsort(first, kind="stable")
        words: Counter[str] = Counter()
        for i, c in zip(uniq[order].tolist(), counts[order].tolist(), strict=True):
            for w in set(distinct[i].split()):  # "" (no annotation) holds no words
                words[w] += c
        common = words.most_common(3)
        names.append(
            f"structure {s}: " + " ".join(w for w, _ in common) if common else f"structure {s}"
        )
    return names


def resolve_scopes(
    tasks: Sequence[str],
    vectors: np.ndarray | None,
    *,
    mode: str = "auto",
    seed: int = 0,
) -> Scopes:
    """Scopes for the episodes whose task strings are ``tasks`` (see the module docstring).

    ``vectors``: (N, d) unit structural vectors (:func:`episode_vectors`), needed by
    ``auto`` to place rare or empty strings and for structural scopes.
    """
    if mode not in SCOPE_MODES:
        raise ConfigError(f"task scope mode must be one of {SCOPE_MODES}, got {mode!r}")
    n = len(tasks)
    if mode == "none" or n == 0:
        return Scopes(np.zeros(n, dtype=np.int64), ["(all)"], {"mode": "none", "scopes": 1})
    if mode == "exact":
        names_arr, scope = np.unique(np.asarray(list(tasks), dtype=object), return_inverse=True)
        return Scopes(
            scope.astype(np.int64),
            [str(x) for x in names_arr],
            {"mode": "exact", "scopes": len(names_arr), "distinct_strings": len(names_arr)},
        )
    if vectors is None:
        raise ConfigError("automatic task scopes need the episodes' structural vectors")
    norm = _normalise_all(tasks)
    annotated, counts, min_scope, trusted = _trusted_strings(norm)
    covered = sum(counts[t] for t in trusted)
    info: dict[str, Any] = {
        "mode": "auto",
        "distinct_strings": len(set(tasks)),
        "distinct_normalised": len(counts),
        "empty": n - len(annotated),
        "min_scope": min_scope,
        "trusted_coverage": round(covered / max(len(annotated), 1), 4),
    }
    if _groups(annotated, counts, trusted):
        index = {t: i for i, t in enumerate(trusted)}
        scope = np.array([index.get(t, -1) for t in norm], dtype=np.int64)
        centroids = np.stack([vectors[scope == s].mean(axis=0) for s in range(len(trusted))])
        centroids /= np.maximum(np.linalg.norm(centroids, axis=1, keepdims=True), 1e-12)
        loose = np.flatnonzero(scope < 0)
        if loose.size:
            scope[loose] = np.argmax(vectors[loose] @ centroids.T, axis=1)
        info.update(
            {"source": "text", "scopes": len(trusted), "placed_by_structure": int(loose.size)}
        )
        log.info(
            "task scopes: %d from the task text (%d distinct strings); %d episodes with a rare"
            " or empty string placed by structure",
            len(trusted),
            info["distinct_strings"],
            loose.size,
        )
        return Scopes(scope, _display_names(tasks, norm, trusted), info)
    labels, k, score = _structural_clusters(vectors, seed)
    names = _structure_names(norm, labels, k)
    info.update({"source": "structure", "scopes": k, "silhouette": round(score, 4)})
    if n > STRUCTURE_FIT_ROWS:
        info["structure_fit_rows"] = STRUCTURE_FIT_ROWS
    log.warning(
        "task scopes: the task text does not group the episodes (%d distinct strings for %d"
        " episodes, %d empty); using %d scopes found from the episodes' structure instead",
        info["distinct_strings"],
        n,
        info["empty"],
        k,
    )
    return Scopes(labels, names, info)
