"""The compiled loops of :mod:`solver.rank_kernel` (numba): imported only when first used.

Plain loops over each frame's small matrices (the scaling), or over a batch of them with
the batch innermost (the Cholesky certificate); see :mod:`solver.rank_kernel` for what
is computed and why.
"""

import numpy as np
from numba import njit

#: Cached on disk (compiled once per machine), no GIL held (solves run in threads),
#: numpy's division semantics (x/0 is inf or nan, never an exception).
_jit = njit(cache=True, nogil=True, error_model="numpy")


@_jit
def _nanmax(m, v):
    """max(m, v) propagating NaN, as numpy's max and maximum do."""
    if v > m or v != v:
        return v
    return m


@_jit
def scaled_kkt_frames(G, At, C, K, d):
    """The scaled KKT matrix of every frame into K (P, n, n, zeros on entry) and the
    scale into d (P, n): the operations of :func:`solver.solve._scaled_kkt_numpy`, in its
    order, so the same numbers bit for bit. C (P, ns, ns): the soft rows' compliance
    (ns = 0: none)."""
    P, k, nr, ns = G.shape[0], G.shape[1], At.shape[2], C.shape[1]
    nx = 3 * k
    n = nx + nr
    for p in range(P):
        # Row maxima: of G's row (each of its 3 rows of G (x) I3) and of A^T's row; of
        # A's row (A^T's column); of C's row for the soft rows.
        for a in range(k):
            m = 0.0
            for b in range(k):
                m = _nanmax(m, abs(G[p, a, b]))
            for c in range(3):
                i = 3 * a + c
                mi = 0.0
                for j in range(nr):
                    mi = _nanmax(mi, abs(At[p, i, j]))
                d[p, i] = _nanmax(m, mi)
        for j in range(nr):
            m = 0.0
            for i in range(nx):
                m = _nanmax(m, abs(At[p, i, j]))
            d[p, nx + j] = m
        for a in range(ns):
            m = 0.0
            for b in range(ns):
                v = C[p, a, b]
                m = _nanmax(m, abs(v if (v < 1e12 or v != v) else 1e12))
            d[p, n - ns + a] = _nanmax(d[p, n - ns + a], m)
        for i in range(n):
            d[p, i] = 1.0 / np.sqrt(_nanmax(d[p, i], 1e-300))
        # Each block scaled as (d_i K_ij) d_j.
        for a in range(k):
            for b in range(k):
                g = G[p, a, b]
                for c in range(3):
                    K[p, 3 * a + c, 3 * b + c] = g * d[p, 3 * a + c] * d[p, 3 * b + c]
        for i in range(nx):
            for j in range(nr):
                v = At[p, i, j]
                K[p, i, nx + j] = v * d[p, i] * d[p, nx + j]
                K[p, nx + j, i] = v * d[p, nx + j] * d[p, i]
        for a in range(ns):
            for b in range(ns):
                v = C[p, a, b]
                v = v if (v < 1e12 or v != v) else 1e12
                K[p, n - ns + a, n - ns + b] = -v * d[p, n - ns + a] * d[p, n - ns + b]


@_jit
def cholesky_frames(Kt, B, tau, T, S, nu, done):
    """What :func:`solver.sigma_min.bound_from_cholesky` needs, for every matrix of Kt
    (n, n, P: the batch last, so that each operation below is one vector operation over
    the batch, as in a SIMD register): ``T = trace(K K)``, ``S`` the trace of
    ``K K - t I`` (``t = tau T``), ``nu = ||K - K^T||_F`` and whether the Cholesky of
    ``K K - t I`` completes.

    The product's lower triangle skips the structural zeros of K (entries zero in every
    matrix of the batch: most of the scaled KKT matrix); the Cholesky is the standard
    right-looking one (each element by its usual formula: a division, a square root), as
    Higham's Theorem 10.3 assumes. A failed matrix goes on with NaN, harmlessly. B (n, n,
    P): work space, overwritten.
    """
    n, P = Kt.shape[0], Kt.shape[2]
    # Structural nonzeros: a sum of absolute values is 0 only if every term is (NaN and
    # infinity count as nonzero), and the sum vectorises where a test-and-break does not.
    nz = np.zeros((n, n), np.bool_)
    for i in range(n):
        for k in range(n):
            a = 0.0
            for p in range(P):
                a += abs(Kt[i, k, p])
            nz[i, k] = not a == 0.0
    # Row k's nonzero columns, in order (the product's inner loop runs over them only).
    cols = np.empty((n, n), np.int64)
    count = np.zeros(n, np.int64)
    for k in range(n):
        for j in range(n):
            if nz[k, j]:
                cols[k, count[k]] = j
                count[k] += 1
    for p in range(P):
        nu[p] = 0.0
    for i in range(n):
        for j in range(i):
            if nz[i, j] or nz[j, i]:
                for p in range(P):
                    v = Kt[i, j, p] - Kt[j, i, p]
                    nu[p] += v * v
    for p in range(P):
        nu[p] = np.sqrt(2.0 * nu[p])
    for i in range(n):
        for j in range(i + 1):
            for p in range(P):
                B[i, j, p] = 0.0
    for i in range(n):
        for k in range(n):
            if nz[i, k]:
                for c in range(count[k]):
                    j = cols[k, c]
                    if j > i:
                        break
                    for p in range(P):
                        B[i, j, p] += Kt[i, k, p] * Kt[k, j, p]
    for p in range(P):
        T[p] = 0.0
        done[p] = True
    for i in range(n):
        for p in range(P):
            T[p] += B[i, i, p]
    for p in range(P):
        S[p] = 0.0
    for i in range(n):
        for p in range(P):
            B[i, i, p] -= tau * T[p]
            S[p] += B[i, i, p]
    for j in range(n):
        for p in range(P):
            d = B[j, j, p]
            if not d > 0.0:
                done[p] = False
            B[j, j, p] = np.sqrt(d)
        for i in range(j + 1, n):
            for p in range(P):
                B[i, j, p] = B[i, j, p] / B[j, j, p]
        for k in range(j + 1, n):
            for i in range(k, n):
                for p in range(P):
                    B[i, k, p] -= B[i, j, p] * B[k, j, p]
