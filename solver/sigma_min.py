"""Proven lower bounds on the smallest singular value of a batch of matrices.

The solver's rank test (:func:`solver.solve._certified_nonsingular`) flags a scaled KKT
matrix singular when its SVD gives ``sigma_min <= RANK_TOL sigma_max``. The bounds here
let it skip the SVD wherever they prove ``sigma_min`` far above that. Each returns, per
matrix, a number that ``sigma_min`` provably exceeds, every rounding error of its own
computation included, or 0 where it proves nothing (never a wrong bound: a poor one at
worst). Two, cheapest first:

- :func:`cholesky_bound` (symmetric matrices): one product and one Cholesky; it squares
  the condition number, so it proves at most ``sigma_min >~ 1e-6 ||K||_F``.
- :func:`inverse_bound`: an approximate inverse by LU and its residual; the condition
  number is not squared, it proves ``sigma_min`` within a factor of about
  ``sqrt(n)`` up to condition numbers of about ``1e13``, for about three times the cost.

Rounding: ``u`` is the unit roundoff and ``gamma_k = k u / (1 - k u)`` (Higham, Accuracy
and Stability of Numerical Algorithms, 2nd ed., Lemma 3.1); a computed dot product of
length ``k`` is within ``gamma_k |a|.|b|`` of the exact one whatever the order of its
sums (Section 3.1), hence ``|fl(A B) - A B| <= gamma_k |A| |B|`` for any BLAS that does
not use fast (Strassen-like) products, which OpenBLAS does not.
"""

from __future__ import annotations

import numpy as np

try:  # the batched LAPACK gufuncs behind np.linalg (NaN where a factorisation fails)
    from numpy.linalg import _umath_linalg as _lapack
except ImportError:  # pragma: no cover - another numpy layout: the public functions
    _lapack = None

#: Unit roundoff of float64.
U = np.finfo(float).eps / 2


def gamma(k):
    """Higham's ``gamma_k = k u / (1 - k u)``: the bound of ``k`` compounded roundings."""
    return k * U / (1.0 - k * U)


def batched(name, B):
    """``np.linalg.<name>`` ("cholesky" or "inv") of each matrix of B (P, n, n), NaN where
    the factorisation fails.

    numpy's public functions raise when any matrix of a batch fails and do not say
    which; the gufuncs behind them fill a failed matrix with NaN (the raise comes from
    the error state), so they are called directly with errors ignored: one pass however
    many fail. Without them the batch is halved until the failures are isolated
    (O(P log k) work for k failures).
    """
    if _lapack is not None:
        with np.errstate(all="ignore"):
            return getattr(_lapack, "cholesky_lo" if name == "cholesky" else name)(
                B, signature="d->d")
    fn = getattr(np.linalg, name)

    def split(B):
        try:
            with np.errstate(all="ignore"):
                return fn(B)
        except np.linalg.LinAlgError:
            if B.shape[0] == 1:
                return np.full(B.shape, np.nan)
        h = B.shape[0] // 2
        return np.concatenate([split(B[:h]), split(B[h:])])

    return split(B)


def frobenius(K):
    """``||K||_F`` of each matrix of K (P, n, n) as computed: within a factor
    ``1 / (1 - gamma_(n^2 + 1))`` of the exact norm either way (n^2 squares summed, one
    square root)."""
    return np.sqrt(np.einsum("pij,pij->p", K, K))


def cholesky_bound(K):
    """Lower bounds on ``sigma_min`` of symmetric K (P, n, n): ``0.88 sqrt(tau) f`` where the
    Cholesky factorisation of ``K K - t I`` completes, else 0 (``f^2 = trace(K K)``,
    ``t = tau f^2``, ``tau = 5 (n + 1)^2 u``). Returns the bounds and f.

    Cost: one batched product and one Cholesky (12-17 us for a 41x41 matrix, measured,
    against 70-110 us for its singular values).

    Proof. K is symmetric, so ``K K = K^T K`` and ``lambda_min(K K) = sigma_min(K)^2``;
    and ``sigma_max(K) <= ||K||_F``, with ``f`` within ``gamma_n`` of it. In floating
    point the computed product is ``K K + E1`` with ``||E1||_2 <= gamma_n f^2``, the shift
    adds at most ``u (f^2 + t)``, and a Cholesky that completes on the computed ``B``
    factors ``B + E2`` exactly with ``||E2||_2 <= n gamma_(n+1) ||B||_2`` (Higham, Thm 10.3
    and the remark after it). ``R^T R = B + E2`` is positive semi-definite, hence
    ``sigma_min^2 >= t - (n + 1)^2 u f^2 (1 + o(1))``. With ``tau = 5 (n + 1)^2 u``
    (9.7e-13 for 41 rows) that is ``sigma_min >= 0.88 sqrt(tau) f``: 7e-7 ``f`` for 41
    rows. A worse conditioned matrix (about ``sigma_min < 1e-6 f``) makes the Cholesky
    fail, since the product squares its condition number: its bound is 0.
    """
    P, n = K.shape[:2]
    tau = 5.0 * (n + 1) ** 2 * U
    with np.errstate(all="ignore"):  # a non-finite K proves nothing (below)
        B = K @ K
        diag = B.reshape(P, n * n)[:, ::n + 1]  # a view of the diagonals
        f2 = np.sum(diag, axis=1)  # trace(K K) = ||K||_F^2 (to within gamma_n)
        diag -= (tau * f2)[:, None]
    ok = np.isfinite(f2) & (f2 > 0)
    bound = np.zeros(P)
    if ok.any():
        L = batched("cholesky", B if ok.all() else B[ok])
        # A factorisation that completes on finite B is finite; a failed one is NaN.
        done = np.all(np.isfinite(np.diagonal(L, axis1=1, axis2=2)), axis=1)
        bound[ok] = np.where(done, 0.88 * np.sqrt(tau * f2[ok]), 0.0)
    return bound, np.sqrt(f2)


def inverse_bound(K):
    """Lower bounds on ``sigma_min`` of K (P, n, n) that do not square its condition number:
    ``(1 - eps) / ||X||_F`` with X an approximate inverse (LU, partial pivoting) and
    ``eps`` a proven bound on ``||I - X K||_2``, where ``eps < 1/2``; else 0.

    Cost: a batched inverse and one product (about 50 us for a 41x41 matrix, measured,
    against 70-110 us for its singular values).

    Proof. Let ``E = I - X K`` (exact, for the X computed, whatever its accuracy). If
    ``||E||_2 < 1``, ``X K = I - E`` is invertible, hence so is K, and
    ``K^-1 = (I - E)^-1 X``, so ``||K^-1||_2 <= ||X||_2 / (1 - ||E||_2)`` (Neumann series)
    and ``sigma_min(K) = 1 / ||K^-1||_2 >= (1 - ||E||_2) / ||X||_F``.
    Rounding: the computed ``R = fl(X K)`` is ``X K + D`` with
    ``|D| <= gamma_n |X| |K|``, so ``||D||_F <= gamma_n ||X||_F ||K||_F``; subtracting 1
    on the diagonal gives ``Eh`` with ``|R - I| <= |Eh| / (1 - u)`` elementwise. Hence
    ``||E||_2 <= ||E||_F <= ||Eh||_F / (1 - u) + gamma_n ||X||_F ||K||_F``. Each
    Frobenius norm computed is within a factor ``rho = 1 / (1 - gamma_(n^2 + 1))`` of
    the exact one (:func:`frobenius`), and the bound's own few operations are covered
    by ``1 + gamma_8`` (up) and ``1 - gamma_4`` (down). Every quantity is nonnegative,
    so a NaN or an infinity anywhere (a singular K, an overflow) fails ``eps < 1/2``
    and gives 0.
    """
    P, n = K.shape[:2]
    with np.errstate(all="ignore"):
        X = batched("inv", K)
        E = X @ K
        E.reshape(P, n * n)[:, ::n + 1] -= 1.0
        e, x, f = frobenius(E), frobenius(X), frobenius(K)
        rho = 1.0 / (1.0 - gamma(n * n + 1))
        eps = (rho * e / (1.0 - U) + gamma(n) * (rho * x) * (rho * f)) * (1.0 + gamma(8))
        bound = (1.0 - eps) / (rho * x) * (1.0 - gamma(4))
    return np.where(eps < 0.5, bound, 0.0)
