"""The scaled KKT matrix of the rank test, and its asymmetry, in compiled loops (numba).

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

The certificate itself stays with numpy: its batched product and LAPACK Cholesky (2.9 +
7.3 us for a 41x41 matrix) beat plain compiled loops (13 + 9 us, measured). Only the
norm of its asymmetry ``||K - K^T||_F``, which the certificate's proof needs, is taken
here (:func:`skew`: 0.7 us against 3.9 with numpy's temporary, measured).

The numpy path stays the reference and the fallback: ``KNEEMKO_JIT=0`` in the
environment selects it. The kernel is compiled once per machine and kept in numba's
on-disk cache; numba is imported at the first rank test, never at import of the solver.
"""

from __future__ import annotations

import os

import numpy as np

#: Whether the compiled loops are used (``KNEEMKO_JIT=0`` turns them off: the numpy path).
ENABLED = os.environ.get("KNEEMKO_JIT", "1") != "0"


def _kernels():
    """The compiled module: numba imported and the kernels loaded on first use."""
    from . import rank_numba

    return rank_numba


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
    _kernels().scaled_kkt_frames(np.ascontiguousarray(G, dtype=float),
                                 np.ascontiguousarray(At, dtype=float), C, K, d)
    return K, d


def skew(K):
    """``||K - K^T||_F`` of each matrix of K (P, n, n), as :func:`solver.sigma_min.skew`
    (one pass, no temporary; the sums in another order, as rigorous a number)."""
    nu = np.empty(K.shape[0])
    _kernels().skew_frames(np.ascontiguousarray(K, dtype=float), nu)
    return nu
