"""PCA of the segment features to (at most) 256 dimensions (docs/method.md, section 2).

The projection is centred and NOT whitened: ``z = (x - mean) @ V[:, :c]`` with V the
principal axes, so distances in z are distances in the original feature space restricted
to the top-c subspace. ``c = min(n_components, n_segments, n_features)``.

The features are read in blocks of rows (:func:`block_rows`: about 64 MB of float64
each), from memory (:class:`~sieve.features.table.SegmentFeatures`, an array) or from disk
(:class:`~sieve.features.stream.StreamedFeatures`), so only the (n, c) output, one block
and the d x d covariance are ever held. Methods (``ReductionResult.method``):

* ``"covariance"`` (the default up to :data:`COVARIANCE_MAX_FEATURES` dims): one pass
  accumulates the sum and the scatter matrix in float64. Each block is centred on its
  own mean and multiplied by BLAS syrk, in float32 by default (``products``; see
  :data:`PCA_PRODUCTS`): float32 sums of up to :data:`FLOAT32_FOLD_ROWS` rows go into
  the float64 matrix, and each block mean's share is added there exactly (a rank-two
  update), so the float32 products only see deviations within a block. With
  ``products="float64"`` every row is multiplied in float64 about the first block's
  mean (which keeps the cancellation in ``scatter - n * mean mean^T`` small). LAPACK
  computes only the top-c eigenpairs; a second pass projects every block (centred on the
  mean, then float32 arithmetic: the output is float32). At d = 3072 the covariance is
  75 MB, and the fit costs n * d^2 multiply-adds.
* ``"svd"`` (exact, on request): LAPACK SVD of the centred data, in memory only.
* ``"incremental"``: :class:`sklearn.decomposition.IncrementalPCA` over the blocks; close
  to, not identical with, the exact projection. The default only above
  :data:`COVARIANCE_MAX_FEATURES` dims, where a d x d matrix gets large.

The same blocks in the same order, with the same thread count, give the same floats: a
sorted features file streamed from disk and the same file loaded into memory reduce to
bit-identical z (BLAS rounds a product by how its rows are cut between threads). Component signs
are fixed (largest-magnitude loading of each axis positive) so the output is deterministic.
"""

from __future__ import annotations

import itertools
import logging
import time
from collections.abc import Callable, Iterator
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from sieve._threads import numeric_threads
from sieve.errors import ConfigError, FeaturesError
from sieve.stages.configs import PCA_PRODUCTS

__all__ = [
    "COVARIANCE_MAX_FEATURES",
    "PCA_METHODS",
    "PCA_PRODUCTS",
    "ReductionResult",
    "block_rows",
    "reduce_dimensions",
    "reduce_features",
]

logger = logging.getLogger(__name__)

#: Up to this many input features the exact covariance method is the default (a float64
#: d x d matrix: 75 MB at 3072 = V-JEPA 2 ViT-L x 3 frames, 143 MB at 4224 = ViT-g x 3).
COVARIANCE_MAX_FEATURES = 8192
#: The in-memory SVD (on request) refuses data whose float64 copy exceeds this.
EXACT_SVD_MAX_BYTES = 2 * 1024**3
#: Float64 bytes of one block of rows.
BLOCK_BYTES = 64 * 1024**2
PCA_METHODS = ("auto", "covariance", "svd", "incremental")
#: (PCA_PRODUCTS, declared with EncodeConfig: the arithmetic of each block's scatter product
#: in the covariance method; the sum over blocks is float64 either way.)
#: With float32 products, the rows whose scatter is summed in float32 before it is added
#: to the float64 total (the adding costs a d x d pass; the float32 sum's rounding grows
#: with its length).
FLOAT32_FOLD_ROWS = 8192
#: A block whose deviations from its mean exceed this magnitude is multiplied in float64
#: instead (summing ~10^4 squares of it would overflow float32's 3.4e38).
FLOAT32_PRODUCT_MAX = 1e16

#: ``progress(phase, rows_done, rows_total)``, phase "fit" or "project".
PcaProgress = Callable[[str, int, int], None]


class FeatureBlocks(Protocol):
    """What the PCA reads: a row count, a width, and the rows in blocks."""

    @property
    def num_segments(self) -> int: ...

    @property
    def dim(self) -> int: ...

    def blocks(
        self, rows: int, *, check: bool = False
    ) -> Iterator[tuple[slice | np.ndarray, np.ndarray]]: ...


@dataclass(frozen=True)
class ReductionResult:
    """The reduced features and how they were obtained."""

    z: np.ndarray  # (n, c) float32
    explained_variance_ratio: np.ndarray  # (c,) float64, share of total variance per axis
    method: str  # "covariance" | "svd" | "incremental"
    mean: np.ndarray | None = None  # (d,) float64 the centre that was subtracted
    components: np.ndarray | None = None  # (c, d) float64 principal axes (rows)
    timings: dict[str, float] = field(default_factory=dict)  # fit / eig / project seconds
    block_rows: int = 0
    products: str = ""  # covariance method: "float32" | "float64" block products
    fit_rows: int = 0  # segments the axes were fitted on (all of them unless sampled)
    fit_sample: str = "all"  # "all" | "segments" (a row sample) | "row groups" (whole groups)


def block_rows(dim: int) -> int:
    """Rows per block: :data:`BLOCK_BYTES` of float64, at least 256."""
    return max(256, BLOCK_BYTES // (8 * max(1, int(dim))))


class _ArrayBlocks:
    """An (n, d) array (or memory map) as :class:`FeatureBlocks`, checked row by row."""

    def __init__(self, values: Any) -> None:
        self.values = values

    @property
    def num_segments(self) -> int:
        return int(self.values.shape[0])

    @property
    def dim(self) -> int:
        return int(self.values.shape[1])

    def blocks(
        self, rows: int, *, check: bool = False
    ) -> Iterator[tuple[slice | np.ndarray, np.ndarray]]:
        n = self.num_segments
        for a in range(0, n, rows):
            block = np.asarray(self.values[a : a + rows])
            if check:
                if not np.issubdtype(block.dtype, np.number):
                    raise FeaturesError(
                        f"segment features must be numeric, got dtype {block.dtype}"
                    )
                bad = ~np.isfinite(block)
                if bad.any():
                    row = a + int(np.argwhere(bad)[0][0])
                    raise FeaturesError(
                        f"segment feature row {row} contains NaN or inf: fix or drop that segment"
                    )
            yield slice(a, a + block.shape[0]), block


class _SampledBlocks:
    """The rows ``keep`` (sorted positions) of ``features``, in their order, as blocks.

    Every block of ``features`` is still read (and checked), so a sampled fit sees the
    same NaN / dtype errors a full one would; only the kept rows reach the fit."""

    reads_every_row = True

    def __init__(self, features: FeatureBlocks, keep: np.ndarray) -> None:
        self.features = features
        self.keep = keep

    @property
    def num_segments(self) -> int:
        return int(self.keep.size)

    @property
    def dim(self) -> int:
        return self.features.dim

    def blocks(
        self, rows: int, *, check: bool = False
    ) -> Iterator[tuple[slice | np.ndarray, np.ndarray]]:
        done = 0
        for pos, block in self.features.blocks(rows, check=check):
            if isinstance(pos, slice):
                start, stop = int(pos.start), int(pos.start) + block.shape[0]
                lo, hi = np.searchsorted(self.keep, [start, stop])
                if hi > lo:
                    yield slice(done, done + hi - lo), block[self.keep[lo:hi] - start]
                    done += int(hi - lo)
            else:  # positions: keep the block rows whose position is sampled
                mask = np.isin(pos, self.keep)
                if mask.any():
                    yield slice(done, done + int(mask.sum())), block[mask]
                    done += int(mask.sum())


def sample_rows(n: int, fit_rows: int, seed: int) -> np.ndarray:
    """The sorted positions of a seeded uniform sample of ``fit_rows`` of ``n`` rows."""
    rng = np.random.default_rng([seed, n, fit_rows, 0x5CA])
    return np.sort(rng.choice(n, size=fit_rows, replace=False)).astype(np.int64)


def _fix_signs(components: np.ndarray) -> np.ndarray:
    """Flip each row so that its largest-magnitude entry is positive."""
    idx = np.argmax(np.abs(components), axis=1)
    signs = np.sign(components[np.arange(components.shape[0]), idx])
    signs[signs == 0] = 1.0
    fixed: np.ndarray = components * signs[:, None]
    return fixed


def _project(
    features: FeatureBlocks,
    mean: np.ndarray,
    components: np.ndarray,
    rows: int,
    progress: PcaProgress | None,
    variance: list[float] | None = None,
    check: bool = False,
) -> np.ndarray:
    """``z = (x - mean) @ components.T`` block by block, in float32 arithmetic after
    centring on the float32-rounded mean (the output is float32; a float64 correction
    vector puts the centre back on the exact mean). Buffers are reused across blocks.

    Each block's rows are cut into one part per thread (:func:`numeric_threads`), each
    part multiplied by single-threaded BLAS in its own thread: on 2 cores beside the
    thread that reads the file, BLAS's own threads waited for each other and spun (the
    projection of 1M x 3 x 3072 took about a fifth longer). BLAS rounds a row's products
    by how the rows are cut, so the floats depend on the thread count, as they did with
    BLAS's threads.

    ``variance``: a list that receives the total variance of all rows (sum over features),
    for axes fitted on a sample. ``check``: validate every block (when the fit did not
    read every row)."""
    from threadpoolctl import threadpool_limits

    n, d = features.num_segments, features.dim
    c = components.shape[0]
    z = np.empty((n, c), dtype=np.float32)
    mean32 = mean.astype(np.float32)
    comp_t = np.ascontiguousarray(components.T, dtype=np.float32)
    correction = ((mean32.astype(np.float64) - mean) @ components.T).astype(np.float32)
    # A features file subtracts the mean while it copies the vectors out of its pages
    # (the same float32 differences, without another pass over every block).
    shifted = bool(getattr(features, "subtracts_shift", False))
    work = np.empty((0 if shifted else rows, d), dtype=np.float32)
    out = np.empty((rows, c), dtype=np.float32)
    sums, squares = np.zeros(d, dtype=np.float64), 0.0  # for ``variance``
    done = 0
    # the parts are counted before BLAS is limited to one thread for them
    with _PartedProduct(comp_t, correction, variance is not None) as product, threadpool_limits(1):
        blocks = (
            features.blocks(rows, check=check, shift=mean32)  # type: ignore[call-arg]
            if shifted
            else features.blocks(rows, check=check)
        )
        for pos, block in blocks:
            m = block.shape[0]
            if shifted:
                w = block
            else:
                w = work[:m]
                np.subtract(block, mean32, out=w, casting="unsafe")
            for part_sums, part_squares in product(w, out[:m]):
                sums += part_sums
                squares += part_squares
            z[pos] = out[:m]
            done += m
            if progress is not None:
                progress("project", done, n)
    if variance is not None and n:
        # about the mean of all rows: sum |x - m32|^2 - n |mean(x) - m32|^2
        variance.append((squares - float(sums @ sums) / n) / n)
    return z


class _PartedProduct:
    """``o = w @ comp_t + correction`` with the rows of ``w`` cut into one part per thread
    (:func:`numeric_threads`), each part in its own thread; calling it returns each part's
    column sums and sum of squares of ``w`` (float32 within a part, as float64) when
    ``sums`` is set, else nothing. A context manager: it owns the threads."""

    def __init__(self, comp_t: np.ndarray, correction: np.ndarray, sums: bool) -> None:
        self.comp_t, self.correction, self.sums = comp_t, correction, sums
        self.threads = numeric_threads()
        self.pool = (
            ThreadPoolExecutor(self.threads - 1, "sieve-project") if self.threads > 1 else None
        )
        self.ones = np.ones((1, 0), dtype=np.float32)

    def __enter__(self) -> _PartedProduct:
        return self

    def __exit__(self, *exc: object) -> None:
        if self.pool is not None:
            self.pool.shutdown(wait=True)

    def _part(self, w: np.ndarray, o: np.ndarray) -> tuple[np.ndarray, float] | None:
        np.matmul(w, self.comp_t, out=o)
        o += self.correction
        if not self.sums:
            return None
        ones = self.ones[:, : w.shape[0]]
        return (ones @ w)[0].astype(np.float64), float(
            np.einsum("ij,ij->i", w, w).sum(dtype=np.float64)
        )

    def __call__(self, w: np.ndarray, o: np.ndarray) -> list[tuple[np.ndarray, float]]:
        m = w.shape[0]
        if self.sums and self.ones.shape[1] < m:
            self.ones = np.ones((1, m), dtype=np.float32)
        cuts = [m * t // self.threads for t in range(self.threads + 1)]
        parts = [(w[a:b], o[a:b]) for a, b in itertools.pairwise(cuts)]
        later = [self.pool.submit(self._part, *p) for p in parts[1:]] if self.pool else []
        results = [self._part(*parts[0]), *(f.result() for f in later)]
        return [r for r in results if r is not None]


def _top_eigen_upper(scatter: np.ndarray, c: int) -> tuple[np.ndarray, np.ndarray]:
    """The ``c`` largest eigenpairs of a symmetric matrix of which only the upper
    triangle is filled, largest first (LAPACK evr on the requested range only)."""
    from scipy.linalg import eigh

    d = scatter.shape[0]
    eigval, eigvec = eigh(
        scatter, lower=False, subset_by_index=[d - c, d - 1], driver="evr", overwrite_a=True
    )
    order = np.argsort(eigval)[::-1][:c]
    return eigval[order], eigvec[:, order]


def _covariance_pca(
    features: FeatureBlocks,
    c: int,
    rows: int,
    progress: PcaProgress | None,
    timings: dict[str, float],
    products: str = "float32",
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    from scipy.linalg.blas import dsyr, dsyr2, dsyrk, ssyrk

    n, d = features.num_segments, features.dim
    t0 = time.perf_counter()
    shift: np.ndarray | None = None
    total = np.zeros(d, dtype=np.float64)
    # upper triangle only, updated in place (BLAS syrk: half the flops of x.T @ x)
    scatter = np.zeros((d, d), dtype=np.float64, order="F")
    single = products == "float32"
    work = np.empty((rows, d), dtype=np.float32 if single else np.float64)
    # float32 scatter of the last few blocks, each about its own mean (upper triangle)
    part = np.zeros((d, d), dtype=np.float32, order="F") if single else None
    pending = 0  # rows summed in `part` and not yet added to `scatter`
    done = 0
    for _, block in features.blocks(rows, check=True):
        m = block.shape[0]
        x = work[:m]
        if part is None:  # float64: every row about the first block's mean
            np.copyto(x, block)
            if shift is None:
                shift = x.mean(axis=0)
            x -= shift
            total += x.sum(axis=0)
            scatter = dsyrk(1.0, x.T, beta=1.0, c=scatter, trans=0, overwrite_c=1)
        else:
            # float32 products see only deviations from the block's own mean; the block
            # mean's share goes to the float64 scatter exactly: with y = x + delta (x the
            # stored deviations, s their sum, delta = block mean - shift),
            # sum y y^T = sum x x^T + delta s^T + s delta^T + m delta delta^T.
            block_mean = block.mean(axis=0, dtype=np.float64)
            if shift is None:
                shift = block_mean
            np.subtract(block, block_mean, out=x, casting="unsafe")
            if max(float(x.max()), -float(x.min())) <= FLOAT32_PRODUCT_MAX:
                dev_sum = x.sum(axis=0, dtype=np.float64)
                part = ssyrk(1.0, x.T, beta=1.0 if pending else 0.0, c=part, trans=0, overwrite_c=1)
                pending += m
                if pending >= FLOAT32_FOLD_ROWS:
                    scatter += part
                    pending = 0
            else:  # squares would overflow float32 (extreme values): this block in float64
                x64 = np.subtract(block, block_mean, dtype=np.float64)
                dev_sum = x64.sum(axis=0)
                scatter = dsyrk(1.0, x64.T, beta=1.0, c=scatter, trans=0, overwrite_c=1)
                del x64
            delta = block_mean - shift
            total += dev_sum + m * delta
            scatter = dsyr2(1.0, delta, dev_sum + 0.5 * m * delta, a=scatter, overwrite_a=1)
        done += m
        if progress is not None:
            progress("fit", done, n)
    assert shift is not None
    assert done == n
    if part is not None and pending:
        scatter += part
    del work, part
    offset = total / n
    mean = shift + offset
    # scatter about the mean = scatter about the shift - n * offset offset^T (rank one)
    scatter = dsyr(-float(n), offset, a=scatter, lower=0, overwrite_a=1)
    total_var = float(np.trace(scatter))
    timings["fit"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    eigval, eigvec = _top_eigen_upper(scatter, c)
    timings["eig"] = time.perf_counter() - t0
    eigval = np.clip(eigval, 0.0, None)
    components = _fix_signs(eigvec.T)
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
    features: FeatureBlocks, c: int, rows: int, progress: PcaProgress | None
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    from sklearn.decomposition import IncrementalPCA

    n = features.num_segments
    batch = max(rows, c)
    if batch != rows:
        logger.info("PCA block raised from %d to %d rows (it must be >= n_components)", rows, c)
    ipca = IncrementalPCA(n_components=c, whiten=False)
    # IncrementalPCA needs >= c rows per batch: a short last block joins the one before.
    held: np.ndarray | None = None
    done = 0
    for _, block in features.blocks(batch, check=True):
        x = np.array(block, dtype=np.float64)  # a copy: blocks reuse their memory
        if held is not None:
            if x.shape[0] < c:
                x = np.concatenate([held, x])
            else:
                ipca.partial_fit(held)
        held = x
        done += block.shape[0]
        if progress is not None:
            progress("fit", done, n)
    assert held is not None
    ipca.partial_fit(held)
    components = np.asarray(ipca.components_, dtype=np.float64)
    mean = np.asarray(ipca.mean_, dtype=np.float64)
    return mean, _fix_signs(components), np.asarray(ipca.explained_variance_ratio_, np.float64)


def _check_options(n_components: int, method: str, products: str) -> None:
    """Raise :class:`ConfigError` for an invalid component count, method or products."""
    if not isinstance(n_components, int | np.integer) or n_components < 1:
        raise ConfigError(f"n_components must be a positive integer, got {n_components!r}")
    if method not in PCA_METHODS:
        raise ConfigError(f"PCA method must be one of {PCA_METHODS}, got {method!r}")
    if products not in PCA_PRODUCTS:
        raise ConfigError(f"PCA products must be one of {PCA_PRODUCTS}, got {products!r}")


def _kept_components(n_components: int, n: int, d: int) -> int:
    """``min(n_components, n, d)``: the components an ``n x d`` input keeps (logged when
    fewer than asked for)."""
    c = int(min(n_components, n, d))
    if c < n_components:
        logger.info(
            "PCA keeps %d components, fewer than the %d asked for (%d segments x %d features)",
            c,
            n_components,
            n,
            d,
        )
    return c


def _fit_features(
    features: FeatureBlocks, method: str, c: int, fit_rows: int | None, seed: int
) -> FeatureBlocks:
    """The rows the axes are fitted on: ``features`` itself, or a seeded sample of about
    ``fit_rows`` of them when that is fewer than all. Features on disk with enough row
    groups give whole row groups spread over the file
    (:meth:`~sieve.features.stream.StreamedFeatures.row_group_sample`: only the sample is
    read); otherwise the sample is ``fit_rows`` rows (:func:`sample_rows`), and every
    block is read to pick them out."""
    n = features.num_segments
    if fit_rows is not None:
        if isinstance(fit_rows, bool) or not isinstance(fit_rows, int | np.integer):
            raise ConfigError(f"fit_rows must be a segment count, got {fit_rows!r}")
        if fit_rows < c:
            raise ConfigError(
                f"fit_rows={fit_rows} is fewer than the {c} components: fit on at least {c}"
                " segments"
            )
    if fit_rows is not None and fit_rows < n:
        if method == "svd":
            raise ConfigError("the SVD method fits on every segment; drop fit_rows or use"
                              " the covariance method")  # fmt: skip
        by_groups = getattr(features, "row_group_sample", None)
        if by_groups is not None:  # on disk: read only whole row groups of the sample
            grouped: FeatureBlocks | None = by_groups(int(fit_rows), seed, min_rows=c)
            if grouped is not None:
                return grouped
        return _SampledBlocks(features, sample_rows(n, int(fit_rows), seed))
    return features


def _fit_sample_kind(features: FeatureBlocks, fitted: FeatureBlocks) -> str:
    """What the axes were fitted on: "all", "segments" or "row groups"."""
    if fitted is features:
        return "all"
    return "segments" if getattr(fitted, "reads_every_row", True) else "row groups"


def _exact_svd_fit(
    features: FeatureBlocks, c: int, rows: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:func:`_svd_pca` of in-memory ``features`` (every block checked first); refuses
    features read from disk or too large for a float64 copy."""
    n, d = features.num_segments, features.dim
    values = getattr(features, "values", None)
    if values is None:
        raise ConfigError(
            "the SVD method needs the features in memory; for features read from disk"
            " use the covariance method (the default), which is exact too"
        )
    if n * d * 8 > EXACT_SVD_MAX_BYTES:
        raise ConfigError(
            f"an exact SVD of {n} x {d} needs {n * d * 8 / 1024**3:.1f} GB of float64;"
            " use the covariance method (the default), which is exact and streams"
        )
    for _ in features.blocks(rows, check=True):
        pass
    return _svd_pca(values, c)


def _fit_axes(
    method: str,
    features: FeatureBlocks,
    fitted: FeatureBlocks,
    c: int,
    rows: int,
    progress: PcaProgress | None,
    timings: dict[str, float],
    products: str,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(mean, components, explained_variance_ratio)`` of the ``fitted`` rows by
    ``method`` (the SVD reads all of ``features``); records the fit time in ``timings``."""
    t0 = time.perf_counter()
    if method == "covariance":
        return _covariance_pca(fitted, c, rows, progress, timings, products)
    if method == "svd":
        fit = _exact_svd_fit(features, c, rows)
    else:
        fit = _incremental_pca(fitted, c, rows, progress)
    timings["fit"] = time.perf_counter() - t0
    return fit


#: Rows of z per float64 block when its per-axis variance is taken (16 MB at 256 axes).
_VARIANCE_BLOCK_ROWS = 8192


def _column_variance(z: np.ndarray) -> np.ndarray:
    """``z.astype(np.float64).var(axis=0)`` (to rounding), a block of rows at a time: the
    whole-array form holds two float64 copies of z (12 GB at 3M x 256)."""
    n, c = z.shape
    if n == 0:
        return np.zeros(c)
    total = np.zeros(c)
    for a in range(0, n, _VARIANCE_BLOCK_ROWS):
        total += z[a : a + _VARIANCE_BLOCK_ROWS].sum(axis=0, dtype=np.float64)
    mean = total / n
    squares = np.zeros(c)
    for a in range(0, n, _VARIANCE_BLOCK_ROWS):
        dev = z[a : a + _VARIANCE_BLOCK_ROWS].astype(np.float64) - mean
        squares += np.einsum("ij,ij->j", dev, dev)
    variance: np.ndarray = squares / n
    return variance


def _explained_by_sample(z: np.ndarray, total_variance: float) -> np.ndarray:
    """For axes fitted on a sample: the share of all rows' variance (``total_variance``)
    each axis of ``z`` explains."""
    axis_var = _column_variance(z)
    ratio: np.ndarray = axis_var / total_variance if total_variance > 0 else np.zeros_like(axis_var)
    return ratio


def reduce_features(
    features: FeatureBlocks,
    *,
    n_components: int = 256,
    method: str = "auto",
    rows: int | None = None,
    progress: PcaProgress | None = None,
    products: str = "float32",
    fit_rows: int | None = None,
    seed: int = 0,
) -> ReductionResult:
    """Centred (not whitened) PCA of ``features`` to ``min(n_components, n, d)`` dims.

    ``features``: :class:`~sieve.features.table.SegmentFeatures`,
    :class:`~sieve.features.stream.StreamedFeatures` or anything with ``num_segments``,
    ``dim`` and ``blocks(rows, check=...)``. ``method``: one of :data:`PCA_METHODS`;
    ``"auto"`` is ``"covariance"`` up to :data:`COVARIANCE_MAX_FEATURES` dims and
    ``"incremental"`` above. ``rows``: rows per block (default :func:`block_rows`); the
    same rows and thread count give the same floats. ``z`` comes back in the features'
    sorted row order.

    ``fit_rows``: fit the axes (mean, components) on a seeded sample of about this many
    segments (``seed``) and project every segment on them; None or >= n: all segments.
    The fit costs n x d^2, the projection n x d x c: at d = 3072 a sample of a tenth of
    the rows makes the fit ten times cheaper. From a file with enough row groups the
    sample is whole row groups spread over the file, and only they are read for the fit;
    the projection then checks every row. ``ReductionResult.fit_sample`` says which
    (:func:`_fit_features`); docs/scale.md measures what it changes.
    """
    _check_options(n_components, method, products)
    n, d = features.num_segments, features.dim
    if n == 0 or d == 0:
        raise FeaturesError(f"segment features are empty ({n} x {d}): nothing to reduce")
    rows = block_rows(d) if rows is None else int(rows)
    if rows < 1:
        raise ConfigError(f"PCA block rows must be >= 1, got {rows}")
    c = _kept_components(n_components, n, d)
    if method == "auto":
        method = "covariance" if d <= COVARIANCE_MAX_FEATURES else "incremental"
    fitted = _fit_features(features, method, c, fit_rows, seed)
    sample = _fit_sample_kind(features, fitted)
    logger.info(
        "PCA (%s): %d x %d -> %d, fitted on %d segments (%s), blocks of %d rows",
        method,
        n,
        d,
        c,
        fitted.num_segments,
        sample,
        rows,
    )
    timings: dict[str, float] = {}
    mean, components, ratio = _fit_axes(
        method, features, fitted, c, rows, progress, timings, products
    )
    t0 = time.perf_counter()
    total: list[float] | None = [] if fitted is not features else None
    unchecked = not getattr(fitted, "reads_every_row", True)
    z = _project(features, mean, components, rows, progress, total, check=unchecked)
    timings["project"] = time.perf_counter() - t0
    if total:  # axes from a sample: the share of all rows' variance they explain
        ratio = _explained_by_sample(z, total[0])
    return ReductionResult(
        z=z,
        explained_variance_ratio=ratio,
        method=method,
        mean=mean,
        components=components,
        timings=timings,
        block_rows=rows,
        products=products if method == "covariance" else "",
        fit_rows=fitted.num_segments,
        fit_sample=sample,
    )


def reduce_dimensions(
    values: np.ndarray,
    *,
    n_components: int = 256,
    seed: int = 0,
    incremental: bool | None = None,
    batch_size: int | None = None,
    method: str | None = None,
) -> ReductionResult:
    """:func:`reduce_features` of an ``(n, d)`` array (or memory map).

    ``incremental``: ``None`` the default method, ``True`` IncrementalPCA, ``False`` an
    exact method (covariance up to :data:`COVARIANCE_MAX_FEATURES` dims, SVD above);
    ``method`` names one directly. ``batch_size``: rows per block (default
    :func:`block_rows`). ``seed`` is accepted for API stability; every method here is
    deterministic.
    """
    del seed  # all methods are deterministic
    if batch_size is not None and batch_size < 1:
        raise ConfigError(f"batch_size must be >= 1, got {batch_size}")
    if not hasattr(values, "shape") or len(values.shape) != 2:
        raise FeaturesError(
            f"segment features must be a 2-D (segments, dims) array, got shape"
            f" {getattr(values, 'shape', None)}"
        )
    if values.shape[0] == 0 or values.shape[1] == 0:
        raise FeaturesError(f"segment features are empty (shape {values.shape}): nothing to reduce")
    if method is None:
        method = pca_method(incremental, int(values.shape[1]))
    return reduce_features(
        _ArrayBlocks(values), n_components=n_components, method=method, rows=batch_size
    )


def pca_method(incremental: bool | None, dim: int) -> str:
    """The method ``SelectConfig.incremental_pca`` asks for at width ``dim``."""
    if incremental is True:
        return "incremental"
    if incremental is False:
        return "covariance" if dim <= COVARIANCE_MAX_FEATURES else "svd"
    return "auto"
