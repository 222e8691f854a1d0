"""SCIZOR's duplicate filter: chunk embeddings, spherical k-means, SemDeDup within clusters.

Follows UT-Austin-RPL/SCIZOR (``curation/semdedup``, itself adapted from Meta's SemDeDup):

* every episode is cut into consecutive chunks of ``chunk_seconds`` (2 s; the last chunk of
  an episode may be shorter); each modality of a chunk is sampled at 8 evenly spaced frames
  (``np.linspace(start, end - 1, 8)`` truncated to int) and flattened;
* each modality is shifted by 1e-6, L2-normalised and multiplied by sqrt(weight)
  (image 0.8, action 0.2), then the modalities are concatenated, so the dot product of two
  chunks is the weighted sum of the per-modality cosine similarities;
* spherical k-means on the chunk embeddings (faiss ``spherical=True``, 100 iterations);
* in each cluster the items are ordered by distance to the centroid, farthest first
  ("keep hard"); for item j, M_j = max(0, max over earlier items i of cos(i, j)); items
  whose M_j is above the cluster's (1 - eps) percentile are duplicates.

What differs here is said where it happens (ties at the threshold, k-means seeding).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

__all__: list[str] = []

SAMPLES_PER_CHUNK = 8


def chunk_bounds(lengths: np.ndarray, chunk_len: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Chunks of every episode: ``(episode_position, start, end)`` (episode-relative, end
    exclusive), in episode order."""
    pos, starts, ends = [], [], []
    for i, n in enumerate(np.asarray(lengths).tolist()):
        s = np.arange(0, n, chunk_len)
        pos.append(np.full(len(s), i))
        starts.append(s)
        ends.append(np.minimum(s + chunk_len, n))
    return (
        np.concatenate(pos).astype(np.int64),
        np.concatenate(starts).astype(np.int64),
        np.concatenate(ends).astype(np.int64),
    )


def chunk_sample_frames(starts: np.ndarray, ends: np.ndarray) -> np.ndarray:
    """``(n_chunks, 8)`` episode-relative frame indices sampled in each chunk."""
    t = np.linspace(0.0, 1.0, SAMPLES_PER_CHUNK)[None, :]
    out: np.ndarray = (starts[:, None] + t * (ends - 1 - starts)[:, None]).astype(np.int64)
    return out


def combine_modalities(parts: Sequence[tuple[np.ndarray, float]]) -> np.ndarray:
    """Normalise each ``(n, d)`` modality, weight it by sqrt(weight), concatenate."""
    out = []
    for x, w in parts:
        x = x.astype(np.float64) + 1e-6
        x /= np.maximum(np.linalg.norm(x, axis=1, keepdims=True), 1e-12)
        out.append(x * math.sqrt(w))
    emb = np.concatenate(out, axis=1)
    total = sum(w for _, w in parts)
    return (emb / math.sqrt(total)).astype(np.float32)


def spherical_kmeans(
    x: np.ndarray, k: int, *, niter: int, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray]:
    """Cosine k-means on unit rows of ``x``: ``(labels, unit centroids)``.

    Seeded with k-means++ on the cosine distance (faiss samples random points); stops early
    when no assignment changes. An emptied cluster is re-seeded with the point farthest from
    its centroid."""
    n = x.shape[0]
    k = max(1, min(k, n))
    x64 = x.astype(np.float64)
    centers = np.empty((k, x.shape[1]))
    first = int(rng.integers(n))
    centers[0] = x64[first]
    dist = np.clip(1.0 - x64 @ centers[0], 0.0, None)
    for c in range(1, k):
        total = dist.sum()
        nxt = int(rng.choice(n, p=dist / total)) if total > 0 else int(rng.integers(n))
        centers[c] = x64[nxt]
        dist = np.minimum(dist, np.clip(1.0 - x64 @ centers[c], 0.0, None))
    labels = np.full(n, -1, dtype=np.int64)
    for _ in range(max(1, niter)):
        sims = x64 @ centers.T
        new = sims.argmax(axis=1)
        if np.array_equal(new, labels):
            break
        labels = new
        sums = np.zeros_like(centers)
        np.add.at(sums, labels, x64)
        counts = np.bincount(labels, minlength=k)
        best = sims[np.arange(n), labels]
        for empty in np.flatnonzero(counts == 0).tolist():
            far = int(best.argmin())
            sums[empty] = x64[far]
            best[far] = np.inf
        norms = np.linalg.norm(sums, axis=1, keepdims=True)
        centers = np.where(norms > 0, sums / np.maximum(norms, 1e-12), centers)
    labels = (x64 @ centers.T).argmax(axis=1)
    return labels, centers.astype(np.float32)


def _max_sim_to_earlier(xc: np.ndarray, block: int = 2048) -> np.ndarray:
    """For each row j: max(0, max_{i<j} x_i . x_j) (SemDeDup's upper-triangle column max)."""
    n = xc.shape[0]
    out = np.zeros(n, dtype=np.float64)
    for a in range(0, n, block):
        b = min(n, a + block)
        sims = xc[:b] @ xc[a:b].T  # (b, b - a): rows i, columns j in [a, b)
        rows = np.arange(b)[:, None]
        cols = np.arange(a, b)[None, :]
        sims = np.where(rows < cols, sims, 0.0)
        out[a:b] = np.maximum(sims.max(axis=0), 0.0)
    return out


def _top_count(n: int, eps: float) -> int:
    """How many of n distinct values lie strictly above their np.percentile(100 (1 - eps))."""
    pos = (n - 1) * (1.0 - eps)
    return int(n - 1 - math.floor(pos + 1e-9))


def semdedup(
    x: np.ndarray,
    labels: np.ndarray,
    centers: np.ndarray,
    *,
    eps: float,
    order: str,
    scope: str,
    rng: np.random.Generator,
) -> tuple[np.ndarray, np.ndarray]:
    """``(max_sim, duplicate)`` for every chunk.

    ``scope="cluster"`` (SemDeDup, ``semdedup.py``): in each cluster of two or more items,
    flag the items whose M_j lies above the cluster's (1 - eps) percentile. We flag exactly
    as many items as that rule flags on distinct values, choosing the highest M_j (ties: the
    later item), so a group of exact duplicates tied at the top is not spared by the strict
    inequality. ``scope="global"`` (SCIZOR's robomimic loader): rank all chunks by M_j and
    flag the top ``n - int((1 - eps) n)``."""
    x64 = x.astype(np.float64)
    n = x.shape[0]
    max_sim = np.zeros(n, dtype=np.float64)
    dup = np.zeros(n, dtype=bool)
    for c in np.unique(labels):
        members = np.flatnonzero(labels == c)
        if len(members) < 2:
            continue
        if order == "hard":
            sim_c = x64[members] @ centers[c].astype(np.float64)
            members = members[np.argsort(sim_c, kind="stable")]  # farthest first
        elif order == "random":
            members = members[rng.permutation(len(members))]
        m = _max_sim_to_earlier(x64[members])
        max_sim[members] = m
        if scope == "cluster":
            count = _top_count(len(members), eps)
            pick = np.lexsort((-np.arange(len(members)), -m))[:count]
            dup[members[pick]] = True
    if scope == "global":
        keep = int((1.0 - eps) * n)
        order_all = np.lexsort((np.arange(n), max_sim))
        dup[order_all[keep:]] = True
    return max_sim, dup
