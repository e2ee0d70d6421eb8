"""The rank test's scaled KKT matrix and Cholesky certificate in compiled loops (numba).

Where a segment's markers alone do not fix its pose (near-coplanar or 3-marker
clusters), every converged frame gets the rank test of :func:`solver.solve._rank_check`:
the KKT matrix scaled by rows and columns (:func:`solver.solve._scaled_kkt`), then a
certificate that its smallest singular value is far from zero (:mod:`solver.sigma_min`).
With numpy the scaling costs mostly dispatch, some twenty small array operations: 6-7
us a frame for a 41x41 matrix and 3 us for an 18x18 segment block, measured, half of
the certificate's cost and a third of a usual frame's whole solve on the bench's synthetic
trial (issue 12, "no cliffs"). :func:`scaled_kkt` does the same operations in the same
order frame by frame in one compiled call (2 us for a 41x41 matrix), so the same matrix
bit for bit (tests/test_rank_kernel.py checks it).

:func:`cholesky_bound`: the certificate of :func:`solver.sigma_min.cholesky_bound`
(the Cholesky of ``K K - t I``) with the batch as the innermost axis, so that each step
of the product and of the factorisation is one vector operation over the batch: no
pivoting, hence no per-matrix branch, and the product over the structural nonzeros of the
scaled KKT matrix only (a third of its entries). numpy's batched product and LAPACK
Cholesky cost 2.4 + 6.8 us for a 41x41 matrix and plain compiled loops frame by frame
13 + 9 us; this 5-8 us, the asymmetry ``||K - K^T||_F`` the proof needs included (3.9 us
more with numpy), measured; 1 us for an 18x18 segment block against 2.3-2.7. Its bound
is computed by the same function from the same kind of numbers; only the order of some
sums differs, which the proof allows, so a matrix at the very edge of the Cholesky's
reach may be decided by one and not the other (it then goes on to the inverse bound,
whose decision does not depend on it).

The numpy paths stay the reference and the fallback: ``KNEEMKO_JIT=0`` in the
environment selects them (:mod:`solver.jit`, the one switch of the solver's kernels, whose
``warm_up`` compiles these too: its three-marker trial takes the rank test).
"""

from __future__ import annotations

import threading

import numpy as np

from . import jit, sigma_min


def scaled_kkt(G, At, Winv):
    """The scaled KKT matrix and its scale, as :func:`solver.solve._scaled_kkt`.

    Parameters
    ----------
    G : (P, k, k) Hessian blocks of k 3-vectors
    At : (P, 3 k, nr) the rows' Jacobian, transposed
    Winv : (P, ns, ns) compliance of the trailing ns soft rows, or None

    Returns
    -------
    K : (P, n, n), n = 3 k + nr
    d : (P, n)
    """
    P, k, nr = G.shape[0], G.shape[1], At.shape[2]
    n = 3 * k + nr
    C = np.zeros((P, 0, 0)) if Winv is None else np.ascontiguousarray(Winv, dtype=float)
    K = np.zeros((P, n, n))
    d = np.empty((P, n))
    jit.kernel("rank_numba", "scaled_kkt_frames")(
        np.ascontiguousarray(G, dtype=float), np.ascontiguousarray(At, dtype=float), C, K, d)
    return K, d


def _work(size):
    """Two work arrays of at least ``size`` values, kept per thread (solves run in threads).

    Fresh arrays of this size (0.2-1.7 MB) cost more than the kernel itself: the C
    allocator returns such blocks to the system when they are freed and faults them in
    again, zeroed, at the next call (12.0 against 6.3 us a 41x41 matrix, measured)."""
    w = getattr(_local, "work", None)
    if w is None or w.shape[1] < size:
        w = _local.work = np.empty((2, size))
    return w[0, :size], w[1, :size]


_local = threading.local()


def cholesky_bound(K):
    """:func:`solver.sigma_min.cholesky_bound` of each matrix of K (P, n, n), with the
    asymmetry, the product and the Cholesky in one compiled call over the batch (the
    batch the innermost axis: one vector operation per element of the algorithm).

    Parameters
    ----------
    K : (P, n, n) float array

    Returns
    -------
    bound : (P,) float array
        Proven lower bounds on each ``sigma_min(K)`` (0: nothing proven).
    f : (P,) float array
        Upper bounds on each ``||K||_F``.
    """
    P, n = K.shape[:2]
    T, S, nu = np.empty(P), np.empty(P), np.empty(P)
    done = np.empty(P, np.bool_)
    # Chunks that stay in cache (a dense step may bring a whole chunk of frames at once).
    chunk = 64 if n > 24 else 256
    kern = jit.kernel("rank_numba", "cholesky_frames")
    tau = sigma_min.cholesky_shift(n)
    for i in range(0, P, chunk):
        j = slice(i, min(i + chunk, P))
        m = j.stop - i
        a, b = _work(n * n * m)
        Kt, B = a.reshape(n, n, m), b.reshape(n, n, m)
        np.copyto(Kt, np.transpose(K[j], (1, 2, 0)))
        kern(Kt, B, tau, T[j], S[j], nu[j], done[j])
    return sigma_min.bound_from_cholesky(n, T, S, nu, done)
