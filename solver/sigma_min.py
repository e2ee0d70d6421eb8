"""Proven lower bounds on the smallest singular value of a batch of matrices.

The solver's rank test (:func:`solver.solve._rank_check`) flags a scaled KKT matrix
singular when its SVD gives ``sigma_min <= RANK_TOL sigma_max``. The bounds here let its
certificate (:func:`solver.solve._certified_nonsingular`) skip the SVD wherever they
prove ``sigma_min`` far above that. Each returns, per
matrix, a number that ``sigma_min`` provably exceeds, every rounding error of its own
computation included, or 0 where it proves nothing (never a wrong bound: a poor one at
worst). Two, cheapest first:

- :func:`cholesky_bound` (nearly symmetric matrices): one product and one Cholesky; it
  squares the condition number, so it decides only ``sigma_min >~ 2e-7 ||K||_F`` (41
  rows).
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

    _lapack.cholesky_lo, _lapack.inv  # noqa: B018 - both present, or the fallback
except (ImportError, AttributeError):  # pragma: no cover - another numpy: public functions
    _lapack = None

#: Unit roundoff of float64.
U = np.finfo(float).eps / 2


def gamma(k):
    """Higham's ``gamma_k = k u / (1 - k u)``: the bound of ``k`` compounded roundings.

    Parameters
    ----------
    k : int
        Number of roundings (``k u < 1``).

    Returns
    -------
    float
    """
    return k * U / (1.0 - k * U)


def batched(name, B):
    """``np.linalg.<name>`` ("cholesky" or "inv") of each matrix of B (P, n, n), NaN where
    the factorisation fails.

    numpy's public functions raise when any matrix of a batch fails and do not say
    which; the gufuncs behind them fill a failed matrix with NaN (the raise comes from
    the error state), so they are called directly with errors ignored: one pass however
    many fail. Without them the batch is halved until the failures are isolated
    (O(P log k) work for k failures).

    Parameters
    ----------
    name : {"cholesky", "inv"}
    B : (P, n, n) float array

    Returns
    -------
    (P, n, n) float array
        The lower Cholesky factors or the inverses; NaN-filled where one fails.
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
    square root).

    Parameters
    ----------
    K : (P, n, n) float array

    Returns
    -------
    (P,) float array
    """
    return np.sqrt(np.einsum("pij,pij->p", K, K))


def skew(K):
    """``||K - K^T||_F`` of each matrix of K (P, n, n), as computed (as :func:`frobenius`).

    Parameters
    ----------
    K : (P, n, n) float array

    Returns
    -------
    (P,) float array
    """
    return frobenius(K - np.swapaxes(K, 1, 2))


def cholesky_bound(K, nu=None):
    """Lower bounds on ``sigma_min`` of (nearly) symmetric K (P, n, n) from the Cholesky
    factorisation of ``K K - t I`` where it completes, else 0 (``t = tau trace(K K)``,
    ``tau = 5 (n + 1) u``). Returns the bounds and an upper bound on ``||K||_F`` (sharp to
    about ``gamma_(2n)``). ``nu``: the computed ``||K - K^T||_F`` if known (:func:`skew`).

    Cost: one batched product and one Cholesky (12-17 us for a 41x41 matrix, measured,
    against 70-110 us for its singular values; :mod:`solver.rank_kernel` has a compiled
    one). It squares the condition number: it decides ``sigma_min >~ 2e-7 f`` for 41
    rows, and proves ``sigma_min >~ 1e-7 f``.

    Proof. Let ``N = K - K^T`` (0 for a symmetric K; the scaled KKT matrix's two
    off-diagonal blocks are scaled in different orders, so it may not quite be) and
    ``f = ||K||_F``. ``sigma_min(K)^2 = lambda_min(K^T K)``, ``K K = K^T K + N K`` and
    ``f^2 = trace(K K) + ||N||_F^2 / 2``. The computed product is ``K K + E1`` with
    ``|E1| <= gamma_n |K| |K|``, so ``||E1||_2 <= gamma_n f^2`` (Higham, Accuracy and
    Stability of Numerical Algorithms, 2nd ed., Sec. 3.5), and its trace ``T`` is within
    ``gamma_(2n) f^2`` of ``trace(K K)``: ``f^2 <= (T + ||N||_F^2 / 2) / (1 - gamma_(2n))``.
    The Cholesky reads one triangle of the shifted product: the symmetric matrix it
    factors is ``Bl = K^T K - t I + Z + E3``, with Z that triangle of ``N K + E1``
    mirrored (``||Z||_2 <= sqrt(2) (||N||_F f + gamma_n f^2)``) and E3 the shift's
    rounding (diagonal, ``|E3_ii| <= u ((1 + gamma_n) f^2 + t)``). A Cholesky that
    completes gives R with ``R^T R = Bl + E2``, ``|E2| <= gamma_(n+1) |R^T| |R|`` (Thm
    10.3, any order of the sums), so ``||E2||_2 <= gamma_(n+1) ||R||_F^2``, and
    ``||R||_F^2 = trace(Bl + E2) <= trace(Bl) / (1 - gamma_(n+1))``, Bl's diagonal being
    the numbers the Cholesky read. As ``R^T R`` is positive semi-definite,
    ``sigma_min^2 >= t - sqrt(2) (||N||_F f + gamma_n f^2) - u ((1 + gamma_n) f^2 + t)
    - gamma_(n+1) ||R||_F^2``: about ``t - 2.4 (n + 1) u f^2``. The norms and sums are
    computed within ``rho = 1 / (1 - gamma_(n^2 + 1))`` of the exact ones, the bound's
    own operations (at most 16 roundings deep) are covered by ``1 + gamma_16`` on the
    error terms and ``1 - gamma_6`` on what is left of t (and its square root); a shift
    fused into a multiply-add moves the diagonal by at most ``u t`` more, which the
    first factor covers. A NaN or an infinity anywhere (a non-finite K, an overflow, a
    failed factorisation) gives 0.

    Parameters
    ----------
    K : (P, n, n) float array
    nu : (P,) float array, optional
        The computed ``||K - K^T||_F`` (computed here when not given).

    Returns
    -------
    bound : (P,) float array
        Proven lower bounds on each ``sigma_min(K)`` (0: nothing proven).
    f : (P,) float array
        Upper bounds on each ``||K||_F``.
    """
    P, n = K.shape[:2]
    with np.errstate(all="ignore"):  # a non-finite K proves nothing (below)
        nu = skew(K) if nu is None else nu
        B = K @ K
        diag = B.reshape(P, n * n)[:, ::n + 1]  # a view of the diagonals
        T = np.sum(diag, axis=1)
        diag -= (cholesky_shift(n) * T)[:, None]
        S = np.sum(diag, axis=1)
        done = np.zeros(P, bool)
        ok = np.isfinite(T) & (T > 0)
        if ok.any():
            L = batched("cholesky", B if ok.all() else B[ok])
            # A factorisation that completes on finite numbers is finite; a failed one NaN.
            done[ok] = np.all(np.isfinite(np.diagonal(L, axis1=1, axis2=2)), axis=1)
    return bound_from_cholesky(n, T, S, nu, done)


def cholesky_shift(n):
    """``tau`` of :func:`cholesky_bound` for n rows: ``5 (n + 1) u``.

    Parameters
    ----------
    n : int

    Returns
    -------
    float
    """
    return 5.0 * (n + 1) * U


def bound_from_cholesky(n, T, S, nu, done):
    """The bounds of :func:`cholesky_bound` from what its factorisation of ``K K - t I``
    gave, however computed (any ordering of the standard algorithm): ``T``, the trace of
    the computed ``K K``; ``S``, the trace of the shifted matrix the Cholesky read (``t =
    cholesky_shift(n) T``); ``nu``, the computed ``||K - K^T||_F``; ``done``, whether it
    completed.

    Parameters
    ----------
    n : int
        Rows of the matrices.
    T, S, nu : (P,) float arrays
    done : (P,) bool array

    Returns
    -------
    bound : (P,) float array
        Proven lower bounds on each ``sigma_min`` (0: nothing proven).
    f : (P,) float array
        Upper bounds on each ``||K||_F``.
    """
    with np.errstate(all="ignore"):
        t = cholesky_shift(n) * T
        rho = 1.0 / (1.0 - gamma(n * n + 1))
        nr = nu * rho
        f2 = (T + 0.5 * nr * nr) * rho / (1.0 - gamma(2 * n))  # >= ||K||_F^2
        r2 = S * rho / (1.0 - gamma(n + 1))  # >= ||R||_F^2
        err = (np.sqrt(2.0) * (nr * np.sqrt(f2) + gamma(n) * f2)
               + U * ((1.0 + gamma(n)) * f2 + t) + gamma(n + 1) * r2) * (1.0 + gamma(16))
        low = (t - err) * (1.0 - gamma(6))
        # NaN anywhere fails the comparisons: 0.
        good = done & (low > 0) & np.isfinite(f2) & (t > 0)
        bound = np.where(good, np.sqrt(np.where(good, low, 0.0)), 0.0)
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

    Parameters
    ----------
    K : (P, n, n) float array

    Returns
    -------
    (P,) float array
        Proven lower bounds on each ``sigma_min(K)`` (0: nothing proven).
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
