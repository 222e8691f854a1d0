"""Scoped allocation: the budget spent per task, and the guard's tiers (SIEVE+ options
beyond the paper; ``--method sieve-plus``, each option also works alone as an ablation).

The paper's method (``--method sieve``) treats the pool as one population of composition
patterns. Measured on Meta-World pools (docs/sieve_plus.md), that lets a task's long
patterns take another task's slots, and rare broken demonstrations get filled first. The
two options here answer those:

``task_scope`` (task starvation, length bias across tasks)
    Patterns are built and the exposure objective is maximised *per task* (the dataset's
    task annotation), with the budget split over tasks in proportion to their episode
    counts (largest remainder; :func:`split_budget`, or :func:`sqrt_split`). One task's
    long patterns then cannot take the slots of another task whose primitives they happen
    to share.
``min_support`` (rare broken demonstrations filled first)
    A bucket whose pattern is rare in its scope -- fewer than ``max(2, min_support * n)``
    of the scope's ``n`` episodes -- is usually the product of a degraded demonstration
    (a spurious flip, a hesitation). The greedy fills the common buckets first and gives
    rare ones only what is left when the common ones are exhausted
    (:func:`guarded_allocate`; flagged episodes form the last tier).

Both are deterministic and need no labels. The near-duplicate deferral inside a bucket
(``dedup``) and the demotion of flagged episodes live with the bucket order
(:mod:`sieve.stages.within_bucket`); the flags themselves with
:mod:`sieve.stages.episode_quality`. See :func:`scoped_allocation`.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Sequence
from dataclasses import dataclass, replace
from typing import Any, NamedTuple

import numpy as np
import scipy.sparse as sp

from sieve.stages.allocation import ExposureTerms, allocate, exposure_terms
from sieve.stages.patterns import Patterns, build_patterns

__all__ = [
    "ScopedBuckets",
    "cross_scope_fill",
    "guarded_allocate",
    "scoped_allocation",
    "split_budget",
    "sqrt_split",
]

log = logging.getLogger(__name__)


class ScopedBuckets(NamedTuple):
    """What :func:`scoped_allocation` gives per episode position (it still unpacks as the
    four values of 0.3)."""

    bucket: np.ndarray
    """(N,) int64 bucket id: a (scope, pattern) pair, numbered scope by scope."""
    size: np.ndarray
    """(N,) episodes in the episode's bucket."""
    budget: np.ndarray
    """(N,) episodes that bucket keeps."""
    scopes: list[dict[str, Any]]
    """One row per scope: its episodes, budget and buckets."""


def split_budget(counts: Sequence[int], budget: int, *, tie_seed: int | None = None) -> np.ndarray:
    """Split ``budget`` over groups in proportion to ``counts`` (largest remainder).

    Ties of the remainder go to the larger group, then (``tie_seed`` None) the earlier one
    or (an int) a seeded random one, so that the order of the groups decides nothing. No
    group gets more than its count.
    """
    counts_arr = np.asarray(counts, dtype=np.int64)
    total = int(counts_arr.sum())
    if budget > total:
        raise ValueError(f"budget {budget} exceeds the {total} episodes of the groups")
    exact = counts_arr * (budget / total) if total else np.zeros(len(counts_arr))
    return _round_shares(exact, counts_arr, budget, tie_seed=tie_seed)


def _round_shares(
    exact: np.ndarray, counts: np.ndarray, budget: int, *, tie_seed: int | None
) -> np.ndarray:
    """Whole shares that sum to ``budget`` from the real-valued ``exact`` ones: each group
    gets the floor of its share, the rest goes by largest remainder (ties as in
    :func:`split_budget`); no group gets more than its count."""
    share: np.ndarray = np.minimum(np.floor(exact).astype(np.int64), counts)
    left = budget - int(share.sum())
    last = (
        np.arange(len(counts))
        if tie_seed is None
        else np.random.default_rng(tie_seed).permutation(len(counts))
    )
    digits = 12 if tie_seed is not None else 17  # seeded: equal up to rounding is a tie
    order = sorted(
        range(len(counts)),
        key=lambda i: (-round(float(exact[i] - share[i]), digits), -counts[i], last[i]),
    )
    while left > 0:
        for i in order:
            if left == 0:
                break
            if share[i] < counts[i]:
                share[i] += 1
                left -= 1
    return share


#: ``split="sqrt"``: the share of a scope grows as the square root of its episode count.
SQRT_POWER = 0.5
#: ``split="sqrt"``: no scope gets less than this x its proportional share.
SQRT_FLOOR = 0.5


def sqrt_split(counts: Sequence[int], budget: int, *, tie_seed: int | None = None) -> np.ndarray:
    """Split ``budget`` over groups in proportion to the square root of their ``counts``,
    with every group between half its proportional share and its count.

    A proportional split weights each group by how many episodes happen to have been
    recorded for it; a policy that is judged task by task needs a few episodes of every
    task more than a few more of a task it already has many of. The square root sits
    between the proportional split and an equal one (square-root sampling of long-tailed
    classes; Mahajan et al. 2018, Kang et al. 2020). The exact shares are
    ``clip(lam * sqrt(count), low, count)`` with ``lam`` set so that they sum to
    ``budget`` (``low``: half the proportional share, rounded up where those sum to at most
    the budget), rounded as :func:`split_budget` rounds.
    """
    counts_arr = np.asarray(counts, dtype=np.int64)
    total = int(counts_arr.sum())
    if budget > total:
        raise ValueError(f"budget {budget} exceeds the {total} episodes of the groups")
    if total == 0 or budget == 0:
        return np.zeros(len(counts_arr), dtype=np.int64)
    proportional = counts_arr * (budget / total)
    low = np.minimum(np.ceil(SQRT_FLOOR * proportional - 1e-9), counts_arr)
    if low.sum() > budget:
        low = SQRT_FLOOR * proportional
    high = counts_arr.astype(np.float64)
    weight = counts_arr.astype(np.float64) ** SQRT_POWER

    def filled(lam: float) -> float:
        return float(np.clip(lam * weight, low, high).sum())

    lo_lam, hi_lam = 0.0, float(counts_arr.max()) / max(float(weight[counts_arr > 0].min()), 1e-12)
    for _ in range(200):  # bisection: ``filled`` is continuous and non-decreasing in lam
        mid = 0.5 * (lo_lam + hi_lam)
        if filled(mid) < budget:
            lo_lam = mid
        else:
            hi_lam = mid
    exact = np.clip(hi_lam * weight, low, high)
    exact *= budget / max(float(exact.sum()), 1e-12)  # the bisection's last rounding error
    return _round_shares(np.minimum(exact, high), counts_arr, budget, tie_seed=tie_seed)


def guarded_allocate(
    patterns: Patterns,
    budget: int,
    *,
    min_support: float,
    scope_size: int,
    flagged_counts: np.ndarray | None = None,
    **options: Any,
) -> np.ndarray:
    """:func:`~sieve.stages.allocation.allocate` in tiers: the common buckets first, then the rare
    ones (``min_support``), then the flagged episodes (``flagged_counts`` per bucket).

    Flagged episodes do not count towards a bucket's size or its support: a bucket made
    only of flagged demonstrations (slow attempts that time out and form a pattern of their
    own) gets budget only once the clean episodes of every bucket are used up.
    """
    sizes = patterns.bucket_sizes
    flagged = np.zeros_like(sizes) if flagged_counts is None else np.minimum(flagged_counts, sizes)
    clean = sizes - flagged
    if min_support > 0:
        floor = max(2, math.ceil(min_support * scope_size))
        rare = clean < floor
    else:
        floor, rare = 0, np.zeros(sizes.shape, dtype=bool)
    tiers = [np.where(rare, 0, clean), np.where(rare, clean, 0), flagged]
    if flagged_counts is None and not (rare.any() and (~rare).any()):
        return allocate(patterns, budget, **options)  # one tier: the paper's allocation
    alloc = np.zeros(sizes.shape, dtype=np.int64)
    left = budget
    for tier in tiers:
        capacity = int(tier.sum())
        if left <= 0 or capacity == 0:
            continue
        take = min(left, capacity)
        alloc = alloc + allocate(replace(patterns, bucket_sizes=tier), take, **options)
        left -= take
    log.debug(
        "%d of %d buckets are rare (< %d clean episodes), %d episodes flagged: filled after"
        " the others",
        int(rare.sum()),
        rare.size,
        floor,
        int(flagged.sum()),
    )
    return alloc


@dataclass(frozen=True)
class _ScopeBuckets:
    """One scope's buckets: each episode's scope-local bucket and what each bucket keeps."""

    local: np.ndarray  # (scope episodes,) scope-local bucket of each of the scope's episodes
    sizes: np.ndarray  # (buckets,) episodes per bucket
    budget: np.ndarray  # (buckets,) episodes each bucket keeps
    num_buckets: int

    def summary_row(
        self, sid: int, count: int | np.integer[Any], share: int | np.integer[Any]
    ) -> dict[str, Any]:
        """The scope's entry in the ``scopes`` list of :func:`scoped_allocation`."""
        return {
            "scope": int(sid),
            "episodes": int(count),
            "budget": int(share),
            "buckets": self.num_buckets,
            "buckets_kept": int((self.budget > 0).sum()),
        }


@dataclass(frozen=True)
class _Pool:
    """The segments and patterns of all N episodes, which each scope's allocation reads."""

    labels: np.ndarray  # primitive id per segment
    offsets: np.ndarray  # (N+1,) segment offsets of the episodes
    lengths: np.ndarray  # (N,) segments per episode
    episodes: np.ndarray  # (N,) episode indices
    patterns: Patterns  # the patterns of all N episodes
    num_primitives: int

    def scope_patterns(self, pos: np.ndarray) -> Patterns:
        """The patterns of the episodes at positions ``pos`` (one scope), built from their
        segments alone."""
        if pos.size == self.episodes.size:
            return self.patterns
        lengths = self.lengths[pos]
        sub_offsets = np.concatenate([[0], np.cumsum(lengths)]).astype(self.offsets.dtype)
        # the scope's segment rows: each episode's run offsets[p] .. offsets[p + 1]
        seg = np.repeat(self.offsets[pos] - sub_offsets[:-1], lengths) + np.arange(
            int(sub_offsets[-1])
        )
        return build_patterns(
            self.labels[seg], sub_offsets, self.episodes[pos], num_primitives=self.num_primitives
        )


def _scope_shares(
    scope_counts: np.ndarray,
    budget: int,
    *,
    tie_seed: int | None,
    floor: float,
    cap: str = "none",
    split: str = "proportional",
) -> np.ndarray:
    """The budget each scope gets from its own allocation: its proportional share (or with
    ``split="sqrt"`` its :func:`sqrt_split` share), or with ``floor`` below 1 or
    ``cap="equal"`` the guaranteed part of it (see :func:`scoped_allocation`)."""
    if split == "sqrt":
        if floor < 1.0 or cap != "none":
            raise ValueError("split='sqrt' does not combine with a floor below 1 or a cap")
        return sqrt_split(scope_counts.tolist(), budget, tie_seed=tie_seed)
    if split != "proportional":
        raise ValueError(f"split must be 'proportional' or 'sqrt', got {split!r}")
    shares = split_budget(scope_counts.tolist(), budget, tie_seed=tie_seed)
    if floor < 1.0 or cap == "equal":
        # floor x the exact proportional share (capped at the equal share), rounded up, but
        # never above the scope's integer share (so the guaranteed parts never exceed the
        # budget)
        exact = scope_counts * (budget / max(int(scope_counts.sum()), 1))
        if cap == "equal":
            exact = np.minimum(exact, budget / max(scope_counts.size, 1))
        shares = np.minimum(np.ceil(floor * exact - 1e-9).astype(np.int64), shares)
    elif cap != "none":
        raise ValueError(f"cap must be 'none' or 'equal', got {cap!r}")
    return shares


def _trivial_scope(
    global_of_scope: np.ndarray, share: int | np.integer[Any], count: int | np.integer[Any]
) -> _ScopeBuckets | None:
    """The buckets of a scope whose allocation needs no greedy (nothing to keep,
    everything, or a single bucket), or None when it needs one.

    ``global_of_scope``: the global pattern bucket of each of the scope's episodes. The
    scope's buckets are its distinct global patterns, in the global (lexicographic) order
    build_patterns would give them.
    """
    uniq, local_ids = np.unique(global_of_scope, return_inverse=True)
    if not (share == 0 or share >= count or uniq.size == 1):
        return None
    sizes = np.bincount(local_ids, minlength=uniq.size).astype(np.int64)
    kept = (
        np.zeros(uniq.size, dtype=np.int64)
        if share == 0
        else (sizes if share >= count else np.array([share], dtype=np.int64))
    )
    return _ScopeBuckets(local=local_ids, sizes=sizes, budget=kept, num_buckets=int(uniq.size))


def _allocate_scope(
    pool: _Pool,
    pos: np.ndarray,
    flagged: np.ndarray | None,
    share: int | np.integer[Any],
    count: int | np.integer[Any],
    *,
    min_support: float,
    options: dict[str, Any],
) -> _ScopeBuckets:
    """The buckets of the scope at positions ``pos`` and the budget each keeps of the
    scope's ``share``: :func:`_trivial_scope` when it applies (never to a scope of every
    episode), else :func:`guarded_allocate` over the scope's own patterns."""
    if pos.size < pool.episodes.size:
        trivial = _trivial_scope(pool.patterns.bucket_of_episode[pos], share, count)
        if trivial is not None:
            return trivial
    pats = pool.scope_patterns(pos)
    local = pats.bucket_of_episode
    flagged_counts = (
        None if flagged is None else np.bincount(local[flagged[pos]], minlength=pats.num_patterns)
    )
    alloc = (
        guarded_allocate(
            pats,
            int(share),
            min_support=min_support,
            scope_size=int(count),
            flagged_counts=flagged_counts,
            **options,
        )
        if share > 0
        else np.zeros(pats.num_patterns, dtype=np.int64)
    )
    return _ScopeBuckets(
        local=local, sizes=pats.bucket_sizes, budget=alloc, num_buckets=pats.num_patterns
    )


def _fill_across_scopes(
    patterns: Patterns,
    bucket: np.ndarray,
    bucket_budget: np.ndarray,
    scope: np.ndarray,
    rest: int,
    summary: list[dict[str, Any]],
    *,
    min_support: float,
    flagged: np.ndarray | None,
    options: dict[str, Any],
) -> np.ndarray:
    """Each episode's bucket budget after :func:`cross_scope_fill` spends the ``rest`` of
    the budget over every scope's buckets; each ``summary`` row gets its ``guaranteed``
    budget and its new ``budget`` and ``buckets_kept``."""
    added = cross_scope_fill(
        patterns,
        bucket,
        bucket_budget,
        scope,
        rest,
        min_support=min_support,
        flagged=flagged,
        **options,
    )
    bucket_budget = bucket_budget + added[bucket]
    scope_of = np.zeros(added.size, dtype=np.int64)
    scope_of[bucket] = scope
    top = int(scope.max()) + 1
    gained = np.bincount(scope_of, weights=added, minlength=top).astype(np.int64)
    kept = np.zeros(added.size, dtype=np.int64)
    kept[bucket] = bucket_budget
    buckets_kept = np.bincount(scope_of[kept > 0], minlength=top)
    for row in summary:
        sid = int(row["scope"])
        row["guaranteed"] = row["budget"]
        row["budget"] += int(gained[sid])
        row["buckets_kept"] = int(buckets_kept[sid])
    return bucket_budget


def _allocate_scopes(
    pool: _Pool,
    scope: np.ndarray,
    scope_ids: np.ndarray,
    scope_counts: np.ndarray,
    shares: np.ndarray,
    flagged: np.ndarray | None,
    min_support: float,
    options: dict[str, Any],
) -> tuple[np.ndarray, np.ndarray, np.ndarray, list[dict[str, Any]]]:
    """Each scope's own allocation of its share: ``(bucket, bucket_size, bucket_budget)``
    per episode position (buckets numbered scope by scope) and one summary row per scope.

    One pass over the episodes sorted by scope (not one scan of all N per scope), so that
    50K one-episode scopes cost what one scope does.
    """
    n = pool.episodes.size
    bucket = np.empty(n, dtype=np.int64)
    bucket_size = np.empty(n, dtype=np.int64)
    bucket_budget = np.empty(n, dtype=np.int64)
    next_id = 0
    summary = []
    by_scope = np.argsort(scope, kind="stable")  # positions grouped by scope, in order
    ends = np.cumsum(scope_counts)
    for j, (sid, count, share) in enumerate(
        zip(scope_ids.tolist(), scope_counts, shares, strict=True)
    ):
        pos = by_scope[ends[j] - count : ends[j]]
        scoped = _allocate_scope(
            pool, pos, flagged, share, count, min_support=min_support, options=options
        )
        bucket[pos] = scoped.local + next_id
        bucket_size[pos] = scoped.sizes[scoped.local]
        bucket_budget[pos] = scoped.budget[scoped.local]
        summary.append(scoped.summary_row(sid, count, share))
        next_id += scoped.num_buckets
    return bucket, bucket_size, bucket_budget, summary


def scoped_allocation(
    labels: np.ndarray,
    offsets: np.ndarray,
    episodes: np.ndarray,
    scope: np.ndarray,
    budget: int,
    *,
    num_primitives: int,
    min_support: float = 0.0,
    patterns: Patterns | None = None,
    flagged: np.ndarray | None = None,
    tie_seed: int | None = None,
    floor: float = 1.0,
    floor_cap: str = "none",
    cross_exposure: str = "pool",
    split: str = "proportional",
    **options: Any,
) -> ScopedBuckets:
    """Allocate ``budget`` per scope (task): patterns, split and greedy inside each scope.

    ``labels``: primitive id per segment; ``offsets``: (N+1,) segment offsets of the
    episodes; ``scope``: (N,) int scope id per episode. ``patterns``: the patterns of all
    N episodes, when the caller has them (used as they are when one scope holds every
    episode). Returns the :class:`ScopedBuckets` of every episode position. ``flagged``:
    (N,) episodes that count last (:func:`guarded_allocate`); ``tie_seed``: see
    :func:`split_budget`.

    ``floor`` (0..1): each scope is guaranteed ``floor`` x its exact proportional share,
    rounded up, at most its integer share (1: the proportional split); with
    ``floor_cap="equal"`` that share is first capped at budget / number of scopes, so only
    scopes larger than average give budget away. The guaranteed part is allocated per
    scope, the rest by one greedy over every scope's buckets that continues from it
    (:func:`cross_scope_fill`, which ``cross_exposure`` "pool" or "task" is passed to).

    ``split``: "proportional" (the shares above) or "sqrt" (:func:`sqrt_split`: shares
    that grow as the square root of a scope's episodes, at least half the proportional
    share; with floor 1 and no cap). Each summary row then also holds the scope's
    ``proportional`` share. The scopes are allocated in one pass
    (:func:`_allocate_scopes`).
    """
    if not 0.0 <= floor <= 1.0:
        raise ValueError(f"floor must be in [0, 1], got {floor!r}")
    scope_ids, scope_counts = np.unique(scope, return_counts=True)
    shares = _scope_shares(
        scope_counts, budget, tie_seed=tie_seed, floor=floor, cap=floor_cap, split=split
    )
    if patterns is None:
        patterns = build_patterns(labels, offsets, episodes, num_primitives=num_primitives)
    pool = _Pool(labels, offsets, np.diff(offsets), episodes, patterns, num_primitives)
    bucket, bucket_size, bucket_budget, summary = _allocate_scopes(
        pool, scope, scope_ids, scope_counts, shares, flagged, min_support, options
    )
    if split != "proportional":
        proportional = split_budget(scope_counts.tolist(), budget, tie_seed=tie_seed)
        for row, value in zip(summary, proportional.tolist(), strict=True):
            row["proportional"] = int(value)
    rest = budget - int(shares.sum())
    if rest > 0:
        bucket_budget = _fill_across_scopes(
            patterns,
            bucket,
            bucket_budget,
            scope,
            rest,
            summary,
            min_support=min_support,
            flagged=flagged,
            options={**options, "exposure": cross_exposure},
        )
    return ScopedBuckets(bucket, bucket_size, bucket_budget, summary)


def cross_scope_fill(
    patterns: Patterns,
    bucket: np.ndarray,
    bucket_budget: np.ndarray,
    scope: np.ndarray,
    budget: int,
    *,
    min_support: float = 0.0,
    flagged: np.ndarray | None = None,
    weights: str = "paper",
    primitives: bool = True,
    transitions: bool = True,
    backend: str = "auto",
    exposure: str = "pool",
    held: np.ndarray | None = None,
) -> np.ndarray:
    """Spend ``budget`` more episodes over the (scope, pattern) buckets of every scope at
    once, continuing the exposure objective from what each bucket already keeps.

    ``exposure="pool"``: a primitive (or transition) is one term of the objective whatever
    the task it occurs in, so a task whose primitives other tasks' kept episodes already
    show gains little. ``exposure="task"``: every (scope, term) pair is a term of its own,
    with the pool's weight of the term, so the budget goes to the tasks whose *own*
    exposure is least saturated, and tasks that share primitives do not compete for them.

    ``patterns``: the patterns of all episodes (their primitive and transition counts and
    weights are the pool's, as in the paper); ``bucket``/``bucket_budget``: per episode
    position, its (scope, pattern) bucket and that bucket's budget so far. The same tiers
    as :func:`guarded_allocate`: clean episodes of common buckets first, then those of
    buckets rare in their scope, then flagged episodes. ``held``: (B,) bool, buckets that
    take no more episodes (what they keep still counts in the objective). Returns the
    episodes added per bucket.
    """
    num_b = int(bucket.max()) + 1 if bucket.size else 0
    pattern_of = np.zeros(num_b, dtype=np.int64)
    pattern_of[bucket] = patterns.bucket_of_episode
    sizes = np.bincount(bucket, minlength=num_b).astype(np.int64)
    kept = np.zeros(num_b, dtype=np.int64)
    kept[bucket] = bucket_budget
    scope_size = np.zeros(num_b, dtype=np.int64)
    scope_size[bucket] = np.bincount(scope)[scope]
    bad = (
        np.zeros(num_b, dtype=np.int64)
        if flagged is None
        else np.bincount(bucket[flagged], minlength=num_b).astype(np.int64)
    )
    clean = sizes - bad
    if min_support > 0:
        rare = clean < np.maximum(2, np.ceil(min_support * scope_size - 1e-9))
    else:
        rare = np.zeros(num_b, dtype=bool)
    clean_left = clean - np.minimum(kept, clean)
    bad_left = bad - (kept - np.minimum(kept, clean))
    if held is not None:
        clean_left = np.where(held, 0, clean_left)
        bad_left = np.where(held, 0, bad_left)
    pool = exposure_terms(patterns, weights=weights, primitives=primitives, transitions=transitions)
    terms = ExposureTerms(
        m=pool.m[pattern_of], w=pool.w, sizes=sizes, kinds=pool.kinds, w_int=pool.w_int
    )
    if exposure == "task":
        bucket_scope = np.zeros(num_b, dtype=np.int64)
        bucket_scope[bucket] = scope
        terms = _terms_per_scope(terms, bucket_scope)
    elif exposure != "pool":
        raise ValueError(f"exposure must be 'pool' or 'task', got {exposure!r}")
    total = kept.copy()
    left = budget
    for tier in (np.where(rare, 0, clean_left), np.where(rare, clean_left, 0), bad_left):
        take = min(left, int(tier.sum()))
        if take <= 0:
            continue
        capacity = replace(terms, sizes=total + tier)
        total = allocate(capacity, take, start=total, backend=backend)
        left -= take
    return total - kept


def _terms_per_scope(terms: ExposureTerms, bucket_scope: np.ndarray) -> ExposureTerms:
    """The objective's terms with one copy of every term per scope: bucket ``b``'s term
    ``t`` becomes column ``scope(b) * T + t``; every copy keeps the term's weight. Only the
    (scope, term) pairs that occur become columns."""
    m = terms.m.tocsr()
    num_t = m.shape[1]
    rows = np.repeat(np.arange(m.shape[0]), np.diff(m.indptr))
    wide = m.indices.astype(np.int64) + bucket_scope[rows] * num_t
    used, cols = np.unique(wide, return_inverse=True)
    local = sp.csr_matrix((m.data, cols.reshape(-1), m.indptr), shape=(m.shape[0], used.size))
    local.sort_indices()
    base = used % num_t
    return ExposureTerms(
        m=local,
        w=terms.w[base],
        sizes=terms.sizes,
        kinds=terms.kinds[base],
        w_int=None if terms.w_int is None else terms.w_int[base],
    )
