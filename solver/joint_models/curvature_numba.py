""":func:`.curvature.dot_coefficients` frame by frame in one compiled loop (numba).

The same formulas (see :mod:`.curvature` for their derivation) with the flexion weight
already added to ``m``: numpy spends the 0.1-0.25 ms that call takes for 145 frames on
dispatching about 60 operations on arrays of one number per frame. Imported only when
first used; ``KNEEMKO_JIT=0`` keeps the numpy code.
"""

import math

import numpy as np
from numba import njit


@njit(cache=True, nogil=True, error_model="numpy")
def dot_coefficients_frames(x, L, m, units, c):
    """c (P, 9) from x (P, 24), the linear map L (7, 8), weights m (P, 6) in U's units
    and ``units`` (6,) (U's units times the side's signs), in place."""
    P = x.shape[0]
    W = np.empty((7, 3))
    w = np.empty(6)
    for f in range(P):
        for v in range(7):
            for k in range(3):
                s = 0.0
                for j in range(8):
                    s += L[v, j] * x[f, 3 * j + k]
                W[v, k] = s
        f0, f1, f2, t1, t0, t2, p = W[0], W[1], W[2], W[4], W[3], W[5], W[6]
        R01 = f0[0] * t1[0] + f0[1] * t1[1] + f0[2] * t1[2]
        R11 = f1[0] * t1[0] + f1[1] * t1[1] + f1[2] * t1[2]
        aa = f2[0] * f2[0] + f2[1] * f2[1] + f2[2] * f2[2]
        R20 = f2[0] * t0[0] + f2[1] * t0[1] + f2[2] * t0[2]
        ab = f2[0] * t1[0] + f2[1] * t1[1] + f2[2] * t1[2]
        R22 = f2[0] * t2[0] + f2[1] * t2[1] + f2[2] * t2[2]
        ap = f2[0] * p[0] + f2[1] * p[1] + f2[2] * p[2]
        bb = t1[0] * t1[0] + t1[1] * t1[1] + t1[2] * t1[2]
        bp = t1[0] * p[0] + t1[1] * p[1] + t1[2] * p[2]
        den = aa * bb - ab * ab
        for k in range(6):
            w[k] = m[f, k] * units[k]
        s1 = R01 * R01 + R11 * R11
        s3 = R20 * R20 + R22 * R22
        d1, d3 = w[3] / den, w[5] / den
        g1, g3 = (ap * bb - bp * ab) / den, (bp * aa - ap * ab) / den
        T = ((t1[1] * f2[2] - t1[2] * f2[1]) * p[0] + (t1[2] * f2[0] - t1[0] * f2[2]) * p[1]
             + (t1[0] * f2[1] - t1[1] * f2[0]) * p[2])
        k2 = w[4] * (-0.5 * T / (den * math.sqrt(den)))
        q = 1.0 - ab * ab
        c[f, 0] = w[0] * (-R11 / s1)
        c[f, 1] = w[0] * (R01 / s1)
        c[f, 2] = (w[1] / math.sqrt(1e-300 if q < 1e-300 else q)
                   + d1 * (2.0 * ab * g1 - bp) + d3 * (2.0 * ab * g3 - ap) - 2.0 * ab * k2)
        c[f, 3] = w[2] * (-R22 / s3)
        c[f, 4] = w[2] * (R20 / s3)
        c[f, 5] = -d1 * g1 * bb + d3 * (bp - g3 * bb) + k2 * bb
        c[f, 6] = d1 * (ap - g1 * aa) - d3 * g3 * aa + k2 * aa
        c[f, 7] = d1 * bb - d3 * ab
        c[f, 8] = d3 * aa - d1 * ab
