"""Per-sample KSG mutual-information estimates between two embeddings, in random batches.

Follows ``ksg_estimator`` in jhejna/demonstration-information
(``scripts/quality/quality_estimators.py``), re-derived here in torch:

* within a batch of B samples, Euclidean distances in each marginal space; the joint
  distance is their maximum (the max-norm over the two spaces, KSG's first estimator);
* r_k(i) = the distance from sample i to its k-th nearest joint neighbour (self excluded);
* n_x(i), n_y(i) = how many batch samples lie strictly closer than r_k(i) in each marginal
  space, the sample itself included (so n = "neighbours + 1");
* the per-sample score is -(psi(n_x) + psi(n_y)), averaged over k in ``ks``.

The constant terms of the estimator (psi(k) + psi(B)) are dropped: they are the same for
every sample and vanish in the later z-scoring. As in the original (which repeats the data
4 times through a shuffled loader), every sample is scored in ``repeats`` different random
batches and the scores of one sample are kept separately for the normalisation.
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence
from typing import Any

import numpy as np

__all__: list[str] = []


def ksg_batch_scores(zx: Any, zy: Any, ks: Sequence[int]) -> Any:
    """Per-sample KSG scores of one batch (torch tensors ``(B, dx)``, ``(B, dy)``) -> ``(B,)``."""
    import torch

    dx = torch.cdist(zx, zx)
    dy = torch.cdist(zy, zy)
    joint = torch.maximum(dx, dy)
    kmax = max(ks)
    # k+1 smallest distances per row; column 0 is the sample itself (distance 0).
    nearest = torch.topk(joint, kmax + 1, dim=1, largest=False).values
    radii = nearest[:, list(ks)]  # (B, len(ks))
    nx = (dx[:, :, None] < radii[:, None, :]).sum(dim=1).to(torch.float64)
    ny = (dy[:, :, None] < radii[:, None, :]).sum(dim=1).to(torch.float64)
    # n >= 1 always (the sample itself is at distance 0 < r unless r == 0, i.e. ties).
    nx = nx.clamp_min(1.0)
    ny = ny.clamp_min(1.0)
    return -(torch.special.digamma(nx) + torch.special.digamma(ny)).mean(dim=1)


def ksg_scores(
    zx: np.ndarray,
    zy: np.ndarray,
    *,
    ks: Sequence[int],
    batch_size: int,
    repeats: int,
    rng: np.random.Generator,
) -> np.ndarray:
    """Scores of every sample in every repeat: float64 ``(repeats, n)``.

    Each repeat is one random permutation of the samples cut into batches of
    ``batch_size`` (the last, short batch is merged into the one before it so every batch
    has more than ``max(ks)`` samples)."""
    import torch

    n = zx.shape[0]
    if n <= max(ks):
        raise ValueError(f"KSG needs more than {max(ks)} samples, got {n}")
    tx = torch.from_numpy(np.ascontiguousarray(zx, dtype=np.float32))
    ty = torch.from_numpy(np.ascontiguousarray(zy, dtype=np.float32))
    bs = min(batch_size, n)
    out = np.empty((repeats, n), dtype=np.float64)
    with torch.no_grad():
        for r in range(repeats):
            perm = rng.permutation(n)
            bounds = [*list(range(0, n, bs)), n]
            if len(bounds) > 2 and bounds[-1] - bounds[-2] <= max(ks):
                bounds.pop(-2)
            for a, b in itertools.pairwise(bounds):
                idx = perm[a:b]
                ti = torch.from_numpy(idx)
                out[r, idx] = ksg_batch_scores(tx[ti], ty[ti], ks).numpy()
    return out
