"""The bilinear and linear rows of every frame and their Jacobian in one compiled loop.

What :meth:`solver.solve._Structure.rows` computes with numpy for the rows shared by
every model (the rigid-body rows and a joint's bilinear and linear ones): for a bilinear
row j, ``(alpha_j . X) . (delta_j . X) - target_j`` and its gradient with respect to the
3-vector k, ``alpha_jk (delta_j . X) + delta_jk (alpha_j . X)``; for a linear row,
``lin_j . x - target_j`` and ``lin_j``. Written straight into the solver's buffers (row
values ``r`` (P, nr) and the transposed Jacobian ``At`` (P, 24, nr), of which the
leading nb + nl columns are filled here), where numpy needs a dozen passes and a
transposed copy. Imported only when first used; ``KNEEMKO_JIT=0`` keeps the numpy code.
"""

import numpy as np
from numba import njit


@njit(cache=True, nogil=True, error_model="numpy")
def rows_frames(x, alpha, alphaT, deltaT, target, lin, lin_target, r, At):
    """Fill r[:, :nb + nl] and At[:, :, :nb + nl] for the frames x (P, 24); alphaT and
    deltaT (8, nb) are the coefficients transposed (the Jacobian is written row by row
    of At, contiguous over the rows j)."""
    P = x.shape[0]
    nb, nl = alpha.shape[0], lin.shape[0]
    aX = np.empty((3, nb))
    dX = np.empty((3, nb))
    for p in range(P):
        for c in range(3):
            for j in range(nb):
                aX[c, j] = 0.0
                dX[c, j] = 0.0
            for k in range(8):
                v = x[p, 3 * k + c]
                for j in range(nb):
                    aX[c, j] += alphaT[k, j] * v
                    dX[c, j] += deltaT[k, j] * v
        for j in range(nb):
            r[p, j] = aX[0, j] * dX[0, j] + aX[1, j] * dX[1, j] + aX[2, j] * dX[2, j] \
                - target[j]
        for k in range(8):
            for c in range(3):
                for j in range(nb):
                    At[p, 3 * k + c, j] = alphaT[k, j] * dX[c, j] + deltaT[k, j] * aX[c, j]
        for j in range(nl):
            s = 0.0
            for i in range(24):
                s += lin[j, i] * x[p, i]
            r[p, nb + j] = s - lin_target[j]
        for i in range(24):
            for j in range(nl):
                At[p, i, nb + j] = lin[j, i]
