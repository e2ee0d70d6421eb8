"""Knee kinematics U(x) and its Jacobian frame by frame in one compiled loop (numba).

The same formulas as :meth:`solver.kinematics.KneeKinematics.U_and_jacobian` (see its
comments for the derivation), for one frame at a time: numpy spends most of the 0.2 ms
that call takes for 145 frames in dispatching about 60 small array operations. Imported
only when first used (numba's load); ``KNEEMKO_JIT=0`` keeps the numpy code.
"""

import math

import numpy as np
from numba import njit

_jit = njit(cache=True, nogil=True, error_model="numpy")


@_jit
def _cross(a, b, out):
    out[0] = a[1] * b[2] - a[2] * b[1]
    out[1] = a[2] * b[0] - a[0] * b[2]
    out[2] = a[0] * b[1] - a[1] * b[0]


@_jit
def _dot(a, b):
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


@_jit
def u_and_jacobian_frames(x, L, scale, U, J, jacobian):
    """U (n, 6) and, if ``jacobian``, J (n, 6, 24) of x (n, 24), in place.

    L (7, 8) is the kinematics' linear map, scale (6,) the units times the side's signs.
    """
    n = x.shape[0]
    V = np.empty((7, 3))
    c = np.empty(3)
    axc = np.empty(3)
    cxb = np.empty(3)
    cp = np.empty(3)
    bp = np.empty(3)
    pa = np.empty(3)
    t = np.empty(3)
    Gd = np.empty((6, 7, 3))  # gradients w.r.t. the seven vectors
    gc = np.empty((3, 3))
    for f in range(n):
        for v in range(7):
            for k in range(3):
                s = 0.0
                for j in range(8):
                    s += L[v, j] * x[f, 3 * j + k]
                V[v, k] = s
        f0, f1, f2, t0, t1, t2, p = V[0], V[1], V[2], V[3], V[4], V[5], V[6]
        R01, R11, R21 = _dot(f0, t1), _dot(f1, t1), _dot(f2, t1)
        R20, R22 = _dot(f2, t0), _dot(f2, t2)
        th1 = math.atan2(-R01, R11)
        r21 = R21  # clipped; NaN stays NaN (as np.clip keeps it)
        if r21 > 1.0:
            r21 = 1.0
        elif r21 < -1.0:
            r21 = -1.0
        th2 = math.asin(r21)
        th3 = math.atan2(-R20, R22)
        a, b = f2, t1  # e1, e3
        _cross(b, a, c)
        cn = math.sqrt(_dot(c, c))
        _cross(a, c, axc)
        _cross(c, b, cxb)
        den = _dot(axc, b)
        N1, N3, N2 = _dot(cxb, p), _dot(axc, p), _dot(c, p)
        d1 = N1 / den
        d3 = N3 / den
        d2 = N2 * cn / den
        U[f, 0] = th1 * scale[0]
        U[f, 1] = th2 * scale[1]
        U[f, 2] = th3 * scale[2]
        U[f, 3] = d1 * scale[3]
        U[f, 4] = d2 * scale[4]
        U[f, 5] = d3 * scale[5]
        if not jacobian:
            continue
        s1 = R01 * R01 + R11 * R11
        s3 = R20 * R20 + R22 * R22
        q2 = 1.0 - R21 * R21
        k2 = 1.0 / math.sqrt(1e-300 if q2 < 1e-300 else q2)
        c0, c1, c3, c4 = -R11 / s1, R01 / s1, -R22 / s3, R20 / s3
        Gd[:] = 0.0
        for k in range(3):
            Gd[0, 0, k] = c0 * t1[k]
            Gd[0, 1, k] = c1 * t1[k]
            Gd[0, 4, k] = c0 * f0[k] + c1 * f1[k]
            Gd[1, 2, k] = k2 * t1[k]
            Gd[1, 4, k] = k2 * f2[k]
            Gd[2, 2, k] = c3 * t0[k] + c4 * t2[k]
            Gd[2, 3, k] = c3 * f2[k]
            Gd[2, 5, k] = c4 * f2[k]
        iD = 1.0 / den
        _cross(c, p, cp)
        _cross(b, p, bp)
        _cross(p, a, pa)
        W = (d1, d3, d2)
        rows = (3, 5, 4)  # d1 -> LM (3), d3 -> PD (5), d2 -> AP (4)
        for q in range(3):
            for k in range(3):
                if q == 0:
                    e = bp[k]
                elif q == 1:
                    e = pa[k]
                else:
                    e = cn * p[k] + N2 * c[k] / cn
                gc[q, k] = (e - W[q] * c[k]) * iD
        for q in range(3):
            u = rows[q]
            _cross(gc[q], b, t)
            for k in range(3):
                Gd[u, 2, k] = ((cp[k] if q == 1 else 0.0) - W[q] * cxb[k]) * iD + t[k]
            _cross(a, gc[q], t)
            for k in range(3):
                Gd[u, 4, k] = ((-cp[k] if q == 0 else 0.0) - W[q] * axc[k]) * iD + t[k]
            for k in range(3):
                if q == 0:
                    Gd[u, 6, k] = cxb[k] * iD
                elif q == 1:
                    Gd[u, 6, k] = axc[k] * iD
                else:
                    Gd[u, 6, k] = cn * c[k] * iD
        # Back to x: J[u, 3 j + k] = scale_u sum_v L[v, j] Gd[u, v, k].
        for u in range(6):
            for j in range(8):
                for k in range(3):
                    s = 0.0
                    for v in range(7):
                        s += L[v, j] * Gd[u, v, k]
                    J[f, u, 3 * j + k] = s * scale[u]
