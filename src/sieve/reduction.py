"""PCA of the segment features to (at most) 256 dimensions (docs/method.md, section 2).

The projection is centred and NOT whitened: ``z = (x - mean) @ V[:, :c]`` with V the
principal axes, so distances in z are distances in the original feature space restricted
to the top-c subspace. ``c = min(n_components, n_segments, n_features)``.

Methods (``ReductionResult.method``):

* ``"covariance"`` (exact): the d x d covariance accumulated in float64 over row chunks,
  then a symmetric eigendecomposition. Memory O(d² + chunk·d), one pass to fit and one
  to project; the default while d <= :data:`COVARIANCE_MAX_FEATURES`.
* ``"svd"`` (exact): LAPACK SVD of the centred data, for wide features that fit in memory.
* ``"incremental"``: :class:`sklearn.decomposition.IncrementalPCA` over batches of
  ``batch_size`` rows, for wide features that do not fit in memory, or on request
  (``incremental=True``). Close to, not identical with, the exact projection.

Component signs are fixed (largest-magnitude loading of each axis positive) so the output
is deterministic.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from sieve.errors import ConfigError, FeaturesError

__all__ = ["COVARIANCE_MAX_FEATURES", "ReductionResult", "reduce_dimensions"]

logger = logging.getLogger(__name__)

#: Up to this many input features the exact covariance method is used.
COVARIANCE_MAX_FEATURES = 2048
#: Wide data whose float64 copy exceeds this many bytes goes incremental.
EXACT_SVD_MAX_BYTES = 2 * 1024**3


@dataclass(frozen=True)
class ReductionResult:
    """The reduced features and how they were obtained."""

    z: np.ndarray  # (n, c) float32
    explained_variance_ratio: np.ndarray  # (c,) float64, share of total variance per axis
    method: str  # "covariance" | "svd" | "incremental"
    mean: np.ndarray | None = None  # (d,) float64 the centre that was subtracted
    components: np.ndarray | None = None  # (c, d) float64 principal axes (rows)


def _fix_signs(components: np.ndarray) -> np.ndarray:
    """Flip each row so that its largest-magnitude entry is positive."""
    idx = np.argmax(np.abs(components), axis=1)
    signs = np.sign(components[np.arange(components.shape[0]), idx])
    signs[signs == 0] = 1.0
    fixed: np.ndarray = components * signs[:, None]
    return fixed


def _project(
    values: np.ndarray, mean: np.ndarray, components: np.ndarray, chunk: int
) -> np.ndarray:
    n = values.shape[0]
    z = np.empty((n, components.shape[0]), dtype=np.float32)
    comp_t = components.T
    for start in range(0, n, chunk):
        block = np.asarray(values[start : start + chunk], dtype=np.float64) - mean
        z[start : start + chunk] = block @ comp_t
    return z


def _covariance_pca(
    values: np.ndarray, c: int, chunk: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    n, d = values.shape
    total = np.zeros(d, dtype=np.float64)
    for start in range(0, n, chunk):
        total += np.asarray(values[start : start + chunk], dtype=np.float64).sum(axis=0)
    mean = total / n
    scatter = np.zeros((d, d), dtype=np.float64)
    for start in range(0, n, chunk):
        block = np.asarray(values[start : start + chunk], dtype=np.float64) - mean
        scatter += block.T @ block
    eigval, eigvec = np.linalg.eigh(scatter)  # ascending
    order = np.argsort(eigval)[::-1][:c]
    eigval = np.clip(eigval[order], 0.0, None)
    components = _fix_signs(eigvec[:, order].T)
    total_var = float(np.trace(scatter))
    ratio = eigval / total_var if total_var > 0 else np.zeros(c, dtype=np.float64)
    return mean, components, ratio


def _svd_pca(values: np.ndarray, c: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    x = np.asarray(values, dtype=np.float64)
    mean = x.mean(axis=0)
    x = x - mean
    _, s, vt = np.linalg.svd(x, full_matrices=False)
    var = s**2
    total_var = float(var.sum())
    ratio = var[:c] / total_var if total_var > 0 else np.zeros(c, dtype=np.float64)
    return mean, _fix_signs(vt[:c]), ratio


def _incremental_pca(
    values: np.ndarray, c: int, batch_size: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    from sklearn.decomposition import IncrementalPCA

    n = values.shape[0]
    batch = max(batch_size, c)
    if batch != batch_size:
        logger.info("batch_size raised from %d to %d (it must be >= n_components)", batch_size, c)
    ipca = IncrementalPCA(n_components=c, whiten=False)
    starts = list(range(0, n, batch))
    # IncrementalPCA needs >= c rows per batch: fold a short last batch into the one before.
    if len(starts) > 1 and n - starts[-1] < c:
        starts.pop()
    bounds = [*starts[1:], n]
    for start, stop in zip(starts, bounds, strict=True):
        ipca.partial_fit(np.asarray(values[start:stop], dtype=np.float64))
    components = np.asarray(ipca.components_, dtype=np.float64)
    mean = np.asarray(ipca.mean_, dtype=np.float64)
    return mean, _fix_signs(components), np.asarray(ipca.explained_variance_ratio_, np.float64)


def reduce_dimensions(
    values: np.ndarray,
    *,
    n_components: int = 256,
    seed: int = 0,
    incremental: bool | None = None,
    batch_size: int = 65536,
) -> ReductionResult:
    """Centred (not whitened) PCA of ``values`` (n, d) to ``min(n_components, n, d)`` dims.

    ``incremental``: ``None`` picks the exact covariance or SVD method where it fits and
    IncrementalPCA otherwise; ``True`` forces IncrementalPCA; ``False`` forces an exact
    method. ``values`` may be a memory-mapped array (read in ``batch_size`` row chunks).
    ``seed`` is accepted for API stability; every method here is deterministic.
    """
    del seed  # all methods are deterministic
    if not isinstance(n_components, int | np.integer) or n_components < 1:
        raise ConfigError(f"n_components must be a positive integer, got {n_components!r}")
    if batch_size < 1:
        raise ConfigError(f"batch_size must be >= 1, got {batch_size}")
    if not hasattr(values, "shape") or len(values.shape) != 2:
        raise FeaturesError(
            f"segment features must be a 2-D (segments, dims) array, got shape"
            f" {getattr(values, 'shape', None)}"
        )
    n, d = values.shape
    if n == 0 or d == 0:
        raise FeaturesError(f"segment features are empty (shape {values.shape}): nothing to reduce")
    for start in range(0, n, batch_size):
        block = np.asarray(values[start : start + batch_size])
        if not np.issubdtype(block.dtype, np.number):
            raise FeaturesError(f"segment features must be numeric, got dtype {block.dtype}")
        bad = ~np.isfinite(block)
        if bad.any():
            row = start + int(np.argwhere(bad)[0][0])
            raise FeaturesError(
                f"segment feature row {row} contains NaN or inf: fix or drop that segment"
            )
    c = int(min(n_components, n, d))
    if c < n_components:
        logger.info(
            "PCA keeps %d components, fewer than the %d asked for (%d segments x %d features)",
            c,
            n_components,
            n,
            d,
        )
    if incremental is True:
        method = "incremental"
    elif d <= COVARIANCE_MAX_FEATURES:
        method = "covariance"
    elif incremental is False or n * d * 8 <= EXACT_SVD_MAX_BYTES:
        method = "svd"
    else:
        method = "incremental"
    logger.info("PCA (%s): %d x %d -> %d", method, n, d, c)
    if method == "covariance":
        mean, components, ratio = _covariance_pca(values, c, batch_size)
    elif method == "svd":
        mean, components, ratio = _svd_pca(values, c)
    else:
        mean, components, ratio = _incremental_pca(values, c, batch_size)
    z = _project(values, mean, components, batch_size)
    return ReductionResult(
        z=z, explained_variance_ratio=ratio, method=method, mean=mean, components=components
    )
