"""The compiled loops of :mod:`solver.rank_kernel` (numba): imported only when first used.

Plain loops over each frame's small matrices; see :mod:`solver.rank_kernel` for what is
computed and why.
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
def skew_frames(K, nu):
    """``||K - K^T||_F`` of every matrix of K (P, n, n) into nu, from its strict lower
    triangle (each difference once, counted twice): one pass, no temporary."""
    P, n = K.shape[0], K.shape[1]
    for p in range(P):
        s = 0.0
        for i in range(n):
            for j in range(i):
                v = K[p, i, j] - K[p, j, i]
                s += v * v
        nu[p] = np.sqrt(2.0 * s)
