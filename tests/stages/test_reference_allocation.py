"""The allocation against an independent greedy on the true objective.

The reference below shares no code with :mod:`sieve.stages.allocation` or
:mod:`sieve.stages.patterns`: it reads the raw patterns, counts primitives and transitions
itself, evaluates F with ``math.log1p`` and decides exact ties (equal true gains) by the
documented rule: the bucket with more episodes left, then the smaller bucket id (the
lexicographic rank of the pattern).
Gains closer than 1e-9 are compared exactly, as products of rationals, so float rounding
never decides anything in the reference either.
"""

from __future__ import annotations

import itertools
import math
from collections import Counter
from fractions import Fraction

import numpy as np
import pytest

from sieve.stages.allocation import allocate, allocate_naive, numba_available
from sieve.stages.patterns import build_patterns

BACKENDS = ["python", "naive"] + (["numba"] if numba_available() else [])
OPTIONS = [{}, {"weights": "mean"}, {"transitions": False}, {"primitives": False}]


def reference_allocation(buckets, budget, *, primitives=True, transitions=True, weights="paper"):
    """{pattern: episodes kept} by the greedy on F (see the module docstring)."""
    patterns = sorted(buckets)  # bucket id = lexicographic rank of the pattern
    occ = []
    for p in patterns:
        terms = Counter()
        if primitives:
            terms.update(("c", c) for c in p)
        if transitions:
            terms.update(
                [("e", p[0], "END")]
                if len(p) == 1
                else [("e", *ab) for ab in itertools.pairwise(p)]
            )
        occ.append(terms)
    q = Counter(t for terms in occ for t in terms)  # patterns containing each term
    if weights == "paper":
        w = {t: Fraction(v, len(patterns)) for t, v in q.items()}
    else:  # q / mean(q) within each kind
        mean = {
            k: Fraction(sum(v for t, v in q.items() if t[0] == k), sum(t[0] == k for t in q))
            for k in {t[0] for t in q}
        }
        w = {t: v / mean[t[0]] for t, v in q.items()}
    denom = math.lcm(*(x.denominator for x in w.values()))
    n, left, kept = Counter(), [buckets[p] for p in patterns], [0] * len(patterns)

    def gain(b):
        return math.fsum(
            float(w[t]) * (math.log1p(n[t] + m) - math.log1p(n[t])) for t, m in occ[b].items()
        )

    def exact(b):  # exp(denom * gain), a rational: equal iff the true gains are equal
        return math.prod(
            Fraction(1 + n[t] + m, 1 + n[t]) ** int(w[t] * denom) for t, m in occ[b].items()
        )

    for _ in range(budget):
        best, best_gain = -1, -math.inf
        for b in range(len(patterns)):
            if left[b] == 0:
                continue
            g = gain(b)
            if g > best_gain + 1e-9:
                best, best_gain = b, g
            elif g > best_gain - 1e-9:  # too close for floats: compare exactly
                this, that = exact(b), exact(best)
                if this > that or (this == that and left[b] > left[best]):
                    best, best_gain = b, g
        kept[best] += 1
        left[best] -= 1
        n.update(occ[best])
    return dict(zip(patterns, kept, strict=True))


def patterns_of(buckets):
    labels, lengths = [], []
    for pattern, size in buckets.items():
        labels += list(pattern) * size
        lengths += [len(pattern)] * size
    offsets = np.r_[0, np.cumsum(lengths)].astype(np.int64)
    return build_patterns(np.asarray(labels, dtype=np.int64), offsets, np.arange(len(lengths)))


def allocation_of(buckets, budget, backend, **options):
    """{pattern: episodes kept} from sieve.stages.allocation."""
    pats = patterns_of(buckets)
    if backend == "naive":
        alloc = allocate_naive(pats, budget, **options)
    else:
        alloc = allocate(pats, budget, backend=backend, **options)
    return {p: int(a) for p, a in zip(pats.patterns, alloc, strict=True)}


def random_buckets(rng):
    """Small alphabets and short patterns: equal gains are frequent."""
    k = int(rng.integers(1, 5))
    out = {}
    for _ in range(int(rng.integers(1, 10))):
        pattern = tuple(int(v) for v in rng.integers(0, k, int(rng.integers(1, 5))))
        out[pattern] = int(rng.integers(1, 6))
    return out


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("seed", range(4))
def test_random_instances_match_the_reference(backend, seed):
    rng = np.random.default_rng(1000 + seed)
    for i in range(150):
        buckets = random_buckets(rng)
        budget = int(rng.integers(0, sum(buckets.values()) + 1))
        options = OPTIONS[i % len(OPTIONS)]
        expected = reference_allocation(buckets, budget, **options)
        got = allocation_of(buckets, budget, backend, **options)
        assert got == expected, f"{backend} {options} budget={budget} buckets={buckets}"


# Instances whose first choice is an exact tie in true gain. The old float comparison
# decided each of them by rounding against the tie rule.
EXACT_TIES = [
    # No transitions, every weight 1/2: (0, 1) gains log 2 + log 2 = log 4 and (3, 3, 3)
    # gains log 4. Equal; (3, 3, 3) has more episodes left.
    ({(0, 1): 1, (3, 3, 3): 3}, {"transitions": False}, (3, 3, 3)),
    ({(0, 1): 1, (3, 3, 3): 3}, {"transitions": False, "weights": "mean"}, (3, 3, 3)),
    # Full objective, |P| = 2: q(1) = q(1->1) = 2, the other terms 1. (0, 1, 1) gains
    # (log 2 + 2 log 3 + log 2 + 2 log 2) / 2 = log 12, (1, 1, 1) gains
    # (2 log 4 + 2 log 3) / 2 = log 12. Equal; (1, 1, 1) has more episodes left.
    ({(0, 1, 1): 1, (1, 1, 1): 2}, {}, (1, 1, 1)),
    # (2, 2, 3) and (3, 2, 3) mirror each other: the same weights and counts, met in a
    # different column order, so their float sums differed by one ULP. Both gain
    # (3 log 3 + 3 log 2 + log 2 + 2 log 2) / 5 = log 1728 / 5, more than any other
    # bucket; (3, 2, 3) has more episodes left.
    ({(1, 1): 4, (2,): 3, (2, 2, 3): 1, (3, 0): 5, (3, 2, 3): 4}, {}, (3, 2, 3)),
    # Equal gains and equal sizes: the smaller pattern id, (0,).
    ({(0,): 3, (1,): 3}, {}, (0,)),
]


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize(("buckets", "options", "first"), EXACT_TIES)
def test_exact_ties_follow_the_tie_rule(backend, buckets, options, first):
    got = allocation_of(buckets, 1, backend, **options)
    assert got == {p: int(p == first) for p in buckets}
    for budget in range(sum(buckets.values()) + 1):
        expected = reference_allocation(buckets, budget, **options)
        assert allocation_of(buckets, budget, backend, **options) == expected, budget


# Each ablation on an instance where it changes the first choice (budget 1). Every term
# occurs in one pattern unless said otherwise, so q = 1 and all paper weights are equal.
ABLATIONS = [
    # (0,0,0,0,0,0): primitive 0 six times, (0->0) five times: log 7 + log 6 = log 42.
    # (1, 2, 3): log 2 three times + log 2 twice = log 32. Full: (0,)*6.
    # Without transitions: log 7 < log 8 = 3 log 2, so (1, 2, 3).
    ({(0,) * 6: 2, (1, 2, 3): 2}, {}, (0,) * 6),
    ({(0,) * 6: 2, (1, 2, 3): 2}, {"transitions": False}, (1, 2, 3)),
    # (0,0,0,0,0): log 6 + log 5 = log 30 < log 32 of (1, 2, 3). Full: (1, 2, 3).
    # Without primitives: log 5 > log 4 = 2 log 2, so (0,0,0,0,0).
    ({(0,) * 5: 2, (1, 2, 3): 2}, {}, (1, 2, 3)),
    ({(0,) * 5: 2, (1, 2, 3): 2}, {"primitives": False}, (0,) * 5),
    # (0, 1) and (1, 0) share both primitives: q(0) = q(1) = 2, q(2) = 1, every transition
    # 1. Paper (x |P| = 3): (0, 1) and (1, 0) gain 2 log 2 + 2 log 2 + log 2 = 5 log 2 =
    # 3.466, (2,)*5 gains log 6 + log 5 = 3.401: the tie of (0, 1) and (1, 0) goes to the
    # smaller id, (0, 1). Mean weights: w_c = q / (5/3) = (1.2, 1.2, 0.6), w_e = 1:
    # (0, 1) gains 3.4 log 2 = 2.357, (2,)*5 gains 0.6 log 6 + log 5 = 2.685: (2,)*5.
    ({(0, 1): 2, (1, 0): 2, (2,) * 5: 2}, {}, (0, 1)),
    ({(0, 1): 2, (1, 0): 2, (2,) * 5: 2}, {"weights": "mean"}, (2,) * 5),
]


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize(("buckets", "options", "first"), ABLATIONS)
def test_ablations_change_the_allocation(backend, buckets, options, first):
    expected = {p: int(p == first) for p in buckets}
    assert reference_allocation(buckets, 1, **options) == expected
    assert allocation_of(buckets, 1, backend, **options) == expected
