"""The coupling curves' rows (R2017, Walker 1988) frame by frame in one compiled loop.

What :meth:`.coupling.CouplingCurves.general_rows` computes with numpy from U and its
Jacobian: for the secondary DoF k, ``g_k = s_k (U_k - f_k(EF) - offset_k)`` and its
gradient ``s_k (dU_k/dx - f_k'(EF) dU_EF/dx)``, the curves by the same Horner scheme
(the same operations in the same order: bitwise equal). numpy spent about 0.1 ms a call
for 136 frames on (frames, 5, 24) temporaries. Imported only when first used;
``KNEEMKO_JIT=0`` keeps the numpy code.
"""

from numba import njit


@njit(cache=True, nogil=True, error_model="numpy")
def coupling_rows_frames(U, J, C, D, offset, si, val, jac):
    """val (P, 5) and jac (P, 5, 24) in place from U (P, 6), J (P, 6, 24); C and D the
    (orders, 5) coefficients of the curves and of their slopes, si (5,) the units."""
    P = U.shape[0]
    n = C.shape[0]
    for p in range(P):
        th = -U[p, 0]
        for k in range(5):
            f = C[n - 1, k] + th * 0.0
            d = D[n - 1, k] + th * 0.0
            for o in range(n - 2, -1, -1):
                f = C[o, k] + f * th
                d = D[o, k] + d * th
            val[p, k] = (U[p, k + 1] - (f + offset[k])) * si[k]
            for i in range(24):
                jac[p, k, i] = (J[p, k + 1, i] - d * J[p, 0, i]) * si[k]
