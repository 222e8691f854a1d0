"""PCA: centred, not whitened, exact against numpy's SVD; incremental close to exact."""

from __future__ import annotations

import logging

import numpy as np
import pytest

import sieve.stages.reduction as reduction
from sieve.errors import ConfigError, FeaturesError
from sieve.stages.reduction import reduce_dimensions


def _features(n: int, d: int, seed: int = 0) -> np.ndarray:
    """Anisotropic data with a clear spectrum gap and an offset (so centring matters)."""
    rng = np.random.default_rng(seed)
    scales = np.geomspace(20.0, 0.5, d)
    basis, _ = np.linalg.qr(rng.normal(size=(d, d)))
    x = (rng.normal(size=(n, d)) * scales) @ basis.T + 7.0
    return x.astype(np.float32)


def _reference(x: np.ndarray, c: int) -> tuple[np.ndarray, np.ndarray]:
    xc = x.astype(np.float64) - x.astype(np.float64).mean(axis=0)
    _, s, vt = np.linalg.svd(xc, full_matrices=False)
    return xc @ vt[:c].T, (s**2 / (s**2).sum())[:c]


def _match_signs(z: np.ndarray, ref: np.ndarray) -> np.ndarray:
    signs = np.sign(np.sum(z * ref, axis=0))
    return z * signs


@pytest.mark.parametrize("method", ["covariance", "svd"])
def test_exact_pca_matches_numpy_svd(method, monkeypatch):
    x = _features(500, 24)
    if method == "svd":  # what incremental=False picks above the covariance width
        monkeypatch.setattr(reduction, "COVARIANCE_MAX_FEATURES", 8)
    res = reduce_dimensions(x, n_components=10, batch_size=64, incremental=False)
    assert res.method == method
    assert res.z.dtype == np.float32
    assert res.z.shape == (500, 10)
    ref_z, ref_ratio = _reference(x, 10)
    np.testing.assert_allclose(_match_signs(res.z, ref_z), ref_z, atol=1e-4, rtol=1e-5)
    np.testing.assert_allclose(res.explained_variance_ratio, ref_ratio, rtol=1e-6)
    # centred: every component has mean 0; not whitened: variances are the eigenvalues
    np.testing.assert_allclose(res.z.mean(axis=0), 0.0, atol=1e-3)
    var = res.z.astype(np.float64).var(axis=0)
    np.testing.assert_allclose(var, ref_z.var(axis=0), rtol=1e-4)
    assert var[0] > 10 * var[-1]  # whitening would make them all equal


def test_full_rank_rotation_keeps_distances():
    x = _features(300, 16)
    res = reduce_dimensions(x, n_components=256)
    assert res.z.shape == (300, 16)
    assert res.explained_variance_ratio.sum() == pytest.approx(1.0)
    d_x = np.linalg.norm(x[:50, None, :].astype(np.float64) - x[None, :50, :], axis=-1)
    d_z = np.linalg.norm(res.z[:50, None, :].astype(np.float64) - res.z[None, :50, :], axis=-1)
    np.testing.assert_allclose(d_z, d_x, rtol=1e-4, atol=1e-3)


def test_fewer_samples_than_components_is_logged(caplog):
    x = _features(5, 40)
    with caplog.at_level(logging.INFO, logger="sieve.stages.reduction"):
        res = reduce_dimensions(x, n_components=256)
    assert res.z.shape == (5, 5)
    assert "PCA keeps 5 components, fewer than the 256 asked for" in caplog.text


def test_incremental_is_close_to_exact():
    x = _features(3000, 32, seed=1)
    exact = reduce_dimensions(x, n_components=8)
    inc = reduce_dimensions(x, n_components=8, incremental=True, batch_size=500)
    assert inc.method == "incremental"
    np.testing.assert_allclose(
        inc.explained_variance_ratio, exact.explained_variance_ratio, rtol=1e-2
    )
    z_inc = _match_signs(inc.z, exact.z)
    rel = np.linalg.norm(z_inc - exact.z, axis=0) / np.linalg.norm(exact.z, axis=0)
    assert rel[:4].max() < 1e-2  # leading axes (wide eigen-gaps) agree closely
    assert rel.max() < 0.2


def test_incremental_folds_a_short_last_batch():
    x = _features(1030, 12)  # last batch of 30 rows < 10 components
    res = reduce_dimensions(x, n_components=10, incremental=True, batch_size=250)
    assert res.z.shape == (1030, 10)
    assert np.all(np.isfinite(res.z))


def test_memory_mapped_input(tmp_path):
    x = _features(400, 20)
    path = tmp_path / "feats.npy"
    np.save(path, x)
    mm = np.load(path, mmap_mode="r")
    a = reduce_dimensions(mm, n_components=6, batch_size=100)
    b = reduce_dimensions(x, n_components=6, batch_size=100)
    np.testing.assert_array_equal(a.z, b.z)


def test_block_size_changes_only_rounding():
    """The covariance pass is exact in any blocking: other block sizes move z by rounding."""
    x = _features(2000, 20, seed=3)
    a = reduce_dimensions(x, n_components=8, batch_size=64)
    b = reduce_dimensions(x, n_components=8, batch_size=1999)  # a 1-row last block
    assert a.block_rows == 64
    assert b.block_rows == 1999
    np.testing.assert_allclose(a.z, b.z, rtol=1e-5, atol=1e-4)


def test_shifted_scatter_survives_a_large_offset():
    """Rows far from the origin (offset 1e4, spread 1): the one-pass scatter about the first
    block's mean stays exact where the raw sum of squares would lose every digit in float32."""
    rng = np.random.default_rng(5)
    x = (rng.normal(size=(3000, 6)) * [3.0, 2.0, 1.0, 0.5, 0.2, 0.1] + 1e4).astype(np.float32)
    res = reduce_dimensions(x, n_components=6, batch_size=128)
    ref_z, ref_ratio = _reference(x, 6)
    np.testing.assert_allclose(res.explained_variance_ratio, ref_ratio, rtol=1e-6)
    np.testing.assert_allclose(_match_signs(res.z, ref_z), ref_z, atol=1e-3)


def _sorted_clusters(n: int, d: int, seed: int = 0) -> np.ndarray:
    """Rows sorted by cluster (as a features file sorted by episode of task after task):
    the first block is one cluster, far from the overall mean, and a large common offset."""
    rng = np.random.default_rng(seed)
    centres = rng.normal(size=(6, d)) * 8.0 + 300.0
    labels = np.sort(rng.integers(0, 6, size=n))
    scales = np.geomspace(2.0, 0.05, d)
    return (centres[labels] + rng.normal(size=(n, d)) * scales).astype(np.float32)


def test_float32_products_match_float64():
    """Per-block float32 products about each block's own mean, summed in float64: the
    leading subspace, the spectrum and the distances in z agree with float64 products."""
    from scipy.linalg import subspace_angles

    x = _sorted_clusters(4000, 40)
    blocks = reduction._ArrayBlocks(x)
    f64 = reduction.reduce_features(blocks, n_components=12, rows=300, products="float64")
    f32 = reduction.reduce_features(blocks, n_components=12, rows=300, products="float32")
    assert (f32.products, f64.products) == ("float32", "float64")
    assert f32.z.dtype == np.float32
    _ref_z, ref_ratio = _reference(x, 12)
    np.testing.assert_allclose(f64.explained_variance_ratio, ref_ratio, rtol=1e-6)
    np.testing.assert_allclose(f32.explained_variance_ratio, ref_ratio, rtol=1e-5)
    # five cluster axes, well separated from the rest: the same subspace
    angles = subspace_angles(f32.components[:5].T, f64.components[:5].T)
    assert angles.max() < 1e-5
    np.testing.assert_allclose(f32.mean, f64.mean, rtol=0, atol=1e-6)
    pairs = np.random.default_rng(1).integers(0, x.shape[0], size=(500, 2))
    dist = {
        name: np.linalg.norm(r.z[pairs[:, 0], :5] - r.z[pairs[:, 1], :5], axis=1)
        for name, r in (("f32", f32), ("f64", f64))
    }
    np.testing.assert_allclose(dist["f32"], dist["f64"], rtol=1e-4, atol=1e-4)


def test_float32_products_fall_back_for_extreme_values():
    """Finite values whose squares overflow float32 (1e30): that block runs in float64, so
    the result stays finite and equals the float64 products'."""
    x = _features(600, 8).astype(np.float64)
    x[350, 2] = 1e30
    x = x.astype(np.float32)
    blocks = reduction._ArrayBlocks(x)
    f32 = reduction.reduce_features(blocks, n_components=4, rows=100, products="float32")
    f64 = reduction.reduce_features(blocks, n_components=4, rows=100, products="float64")
    assert np.isfinite(f32.explained_variance_ratio).all()
    assert np.isfinite(f32.z).all()
    # the outlier's axis holds all the variance; the other axes lie below float64's
    # resolution of a 1e60 spectrum (in either arithmetic), so only the first is compared
    np.testing.assert_allclose(f32.explained_variance_ratio[0], 1.0, rtol=1e-9)
    np.testing.assert_allclose(f32.z[:, 0], f64.z[:, 0], rtol=1e-5)


def test_products_are_checked():
    with pytest.raises(ConfigError, match="products must be one of"):
        reduction.reduce_features(reduction._ArrayBlocks(_features(50, 4)), products="float16")


def test_named_methods_and_wide_default(monkeypatch):
    x = _features(600, 24)
    for method in ("covariance", "svd", "incremental"):
        assert reduce_dimensions(x, n_components=4, method=method).method == method
    assert reduce_dimensions(x, n_components=4).method == "covariance"
    monkeypatch.setattr(reduction, "COVARIANCE_MAX_FEATURES", 16)
    assert reduce_dimensions(x, n_components=4).method == "incremental"
    with pytest.raises(ConfigError, match="PCA method must be one of"):
        reduce_dimensions(x, method="randomized")


def test_deterministic():
    x = _features(200, 10)
    a = reduce_dimensions(x, n_components=4)
    b = reduce_dimensions(x, n_components=4)
    np.testing.assert_array_equal(a.z, b.z)


def test_bad_input():
    x = _features(20, 4)
    x[13, 2] = np.nan
    with pytest.raises(FeaturesError, match="row 13 contains NaN or inf"):
        reduce_dimensions(x)
    with pytest.raises(FeaturesError, match="2-D"):
        reduce_dimensions(np.zeros(5, np.float32))
    with pytest.raises(FeaturesError, match="empty"):
        reduce_dimensions(np.zeros((0, 4), np.float32))
    with pytest.raises(ConfigError, match="n_components must be a positive integer, got 0"):
        reduce_dimensions(_features(20, 4), n_components=0)
    with pytest.raises(ConfigError, match="batch_size must be >= 1"):
        reduce_dimensions(_features(20, 4), batch_size=0)


def test_a_sampled_fit_is_checked():
    x = np.random.default_rng(0).normal(size=(300, 20))
    with pytest.raises(ConfigError, match="fewer than the 8 components"):
        reduction.reduce_features(reduction._ArrayBlocks(x), n_components=8, fit_rows=5)
    with pytest.raises(ConfigError, match="SVD method fits on every segment"):
        reduction.reduce_features(
            reduction._ArrayBlocks(x), n_components=8, method="svd", fit_rows=100
        )
    with pytest.raises(ConfigError, match="segment count"):
        reduction.reduce_features(reduction._ArrayBlocks(x), n_components=8, fit_rows=1.5)
    # NaN outside the sample is still found: every block is read and checked
    x[299, 3] = np.nan
    with pytest.raises(FeaturesError, match="row 299"):
        reduction.reduce_features(reduction._ArrayBlocks(x), n_components=8, fit_rows=10)


def test_the_per_axis_variance_of_z_is_taken_in_blocks(monkeypatch: pytest.MonkeyPatch) -> None:
    """For axes fitted on a sample the explained variance is measured on every row of z;
    taking it a block at a time gives numpy's whole-array variance (which held two float64
    copies of z: 12 GB at 3M x 256)."""
    monkeypatch.setattr(reduction, "_VARIANCE_BLOCK_ROWS", 7)
    rng = np.random.default_rng(3)
    z = (rng.normal(size=(100, 5)) * [4.0, 2.0, 1.0, 0.5, 1e-3] + 10.0).astype(np.float32)
    want = z.astype(np.float64).var(axis=0)
    np.testing.assert_allclose(reduction._column_variance(z), want, rtol=1e-12)
    assert reduction._column_variance(z[:0]).tolist() == [0.0] * 5


def test_the_projection_cuts_each_block_into_a_part_per_thread() -> None:
    """Under a limit of two threads the product runs as two parts (counted before BLAS is
    limited to one thread for them), each the product of its rows, and the variance
    partials are each part's sums."""
    import os

    from threadpoolctl import threadpool_limits

    from sieve.stages.reduction import _PartedProduct

    rng = np.random.default_rng(0)
    w = rng.standard_normal((101, 12)).astype(np.float32)
    comp_t = rng.standard_normal((12, 5)).astype(np.float32)
    correction = rng.standard_normal(5).astype(np.float32)
    cores = len(os.sched_getaffinity(0))
    with threadpool_limits(2), _PartedProduct(comp_t, correction, True) as product:
        assert product.threads == min(2, cores)
        with threadpool_limits(1):
            o = np.empty((101, 5), dtype=np.float32)
            parts = product(w, o)
    assert len(parts) == product.threads
    cuts = [101 * t // product.threads for t in range(product.threads + 1)]
    for (sums, squares), a, b in zip(parts, cuts, cuts[1:], strict=False):
        np.testing.assert_allclose(sums, w[a:b].sum(axis=0), rtol=1e-5)
        assert squares == pytest.approx(float((w[a:b].astype(np.float64) ** 2).sum()), rel=1e-5)
        with threadpool_limits(1):
            np.testing.assert_array_equal(o[a:b], w[a:b] @ comp_t + correction)
