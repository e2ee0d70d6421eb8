"""Proven lower bounds on sigma_min (solver/sigma_min.py): never above the true smallest
singular value, tight where they decide, 0 where they prove nothing."""

import numpy as np
import pytest

from solver import sigma_min as SM


def matrices(rng, ratios, n=41, symmetric=True):
    """(len(ratios), n, n) matrices with sigma_min / sigma_max = ratios, symmetric
    indefinite or general."""
    P = len(ratios)
    Q = np.linalg.qr(rng.standard_normal((P, n, n)))[0]
    s = np.exp(np.linspace(0, 1, n))[None, :] * np.ones((P, 1))
    s[:, 0] = ratios * s[:, -1]
    if symmetric:
        K = np.einsum("pij,pj,pkj->pik", Q, rng.choice([-1.0, 1.0], (P, n)) * s, Q)
        return 0.5 * (K + np.swapaxes(K, 1, 2))
    V = np.linalg.qr(rng.standard_normal((P, n, n)))[0]
    return np.einsum("pij,pj,pkj->pik", Q, s, V)


@pytest.mark.parametrize("n", [18, 41])
def test_bounds_never_exceed_the_smallest_singular_value(n):
    rng = np.random.default_rng(11)
    ratio = 10.0 ** rng.uniform(-14, 0, 300)
    K = matrices(rng, ratio, n)
    s = np.linalg.svd(K, compute_uv=False)
    # Within the SVD's own error (a small multiple of n u sigma_max).
    slack = 100 * n * SM.U * s[:, 0]
    chol, f = SM.cholesky_bound(K)
    inv = SM.inverse_bound(K)
    assert np.all(chol <= s[:, -1] + slack) and np.all(inv <= s[:, -1] + slack)
    np.testing.assert_allclose(f, np.sqrt(np.sum(s**2, axis=1)), rtol=1e-12)
    # Both decide something, the inverse bound far more (it does not square kappa).
    assert (chol > 0).sum() > 50 and (inv > 0).sum() > (chol > 0).sum() + 50


@pytest.mark.parametrize("skew", [1e-16, 1e-9, 1e-3])
def test_cholesky_bound_holds_for_nearly_symmetric_matrices(skew):
    """K K is not K^T K when K is not quite symmetric (the scaled KKT matrix's two
    off-diagonal blocks are rounded differently): the bound accounts for it."""
    rng = np.random.default_rng(8)
    K = matrices(rng, 10.0 ** rng.uniform(-9, 0, 300), 41)
    K = K + skew * np.abs(K) * rng.standard_normal(K.shape)
    s = np.linalg.svd(K, compute_uv=False)
    chol, _ = SM.cholesky_bound(K)
    assert np.all(chol <= s[:, -1] + 100 * 41 * SM.U * s[:, 0])
    # An asymmetry well above rounding outweighs the shift: no bound, never a wrong one.
    assert (chol > 0).any() == (skew < 1e-12)


def test_inverse_bound_is_tight_in_the_band_the_cholesky_cannot_decide():
    """sigma_min / sigma_max from 1e-10 to 3e-7: the Cholesky proves nothing, the inverse
    bound is within a factor of sqrt(n) of sigma_min (||X||_F against ||X||_2)."""
    rng = np.random.default_rng(3)
    n = 41
    K = matrices(rng, 10.0 ** rng.uniform(-10, -6.5, 200), n)
    s = np.linalg.svd(K, compute_uv=False)
    assert not np.any(SM.cholesky_bound(K)[0] > 0)
    inv = SM.inverse_bound(K)
    assert np.all(inv > s[:, -1] / np.sqrt(n) / 1.01)


def test_general_matrices_too():
    """The inverse bound does not need symmetry."""
    rng = np.random.default_rng(5)
    K = matrices(rng, 10.0 ** rng.uniform(-12, 0, 200), 30, symmetric=False)
    s = np.linalg.svd(K, compute_uv=False)
    inv = SM.inverse_bound(K)
    assert np.all(inv <= s[:, -1] * (1 + 1e-6)) and np.all(inv > 0)


def test_singular_and_non_finite_matrices_prove_nothing():
    rng = np.random.default_rng(2)
    K = matrices(rng, np.ones(6), 12)
    K[0] = 0.0
    K[1, :, 3] = K[1, :, 4]  # two equal columns
    K[1, 3, :] = K[1, 4, :]
    K[2, 0, 0] = np.nan
    K[3, 1, 2] = K[3, 2, 1] = np.inf
    K[4] *= 1e200  # its norm overflows
    chol, _ = SM.cholesky_bound(K)
    inv = SM.inverse_bound(K)
    assert np.all(chol[:5] == 0) and np.all(inv[:5] == 0)
    assert chol[5] > 0 and inv[5] > 0  # the one well-conditioned matrix


def test_batched_isolates_failures_without_the_gufuncs(monkeypatch):
    """Where numpy's gufuncs are not importable, the batch is halved until the failures
    are isolated: the same factors, NaN where it fails."""
    rng = np.random.default_rng(4)
    K = matrices(rng, 10.0 ** rng.uniform(-3, 0, 37), 9, symmetric=False)
    B = K @ np.swapaxes(K, 1, 2)
    B[[3, 17, 18, 30]] *= -1.0  # not positive definite
    K[[5, 6, 36]] = 0.0  # singular
    fast = SM.batched("cholesky", B), SM.batched("inv", K)
    monkeypatch.setattr(SM, "_lapack", None)
    slow = SM.batched("cholesky", B), SM.batched("inv", K)
    for a, b in zip(fast, slow):
        np.testing.assert_array_equal(a, b)
    assert np.isnan(slow[0][[3, 17, 18, 30]]).all() and np.isnan(slow[1][[5, 6, 36]]).all()
    assert np.isfinite(np.delete(slow[0], [3, 17, 18, 30], axis=0)).all()
