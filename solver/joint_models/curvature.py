"""The Kronecker part of the curvature of the knee kinematics U(x) (issue 12).

Rows through U(x) (the elastic knee's penalty, the coupling curves) enter the solver by
their Jacobian; their curvature ``sum_k m_k d2U_k/dx2`` (m their multipliers) is what
makes such problems converge linearly. Part of it keeps the solver's Kronecker form
``G (x) I3``: every DoF of U is a function of dot products ``v_i . v_j`` of the JCS vectors
``v = L X`` (rows of ``KneeKinematics.linear_map``: f0 f1 f2 t0 t1 t2 p), linear in the
eight 3-vectors X of x, and the Hessian of such a dot product is
``(L_i L_j^T + L_j L_i^T) (x) I3``. This module gives the first-order part of the chain
rule, ``sum_k m_k sum_(dots) dU_k/d(dot) d2(dot)/dx2``; the second-order part (outer
products of the dots' gradients, not Kronecker) is left out, Gauss-Newton on it.

With e1 = f2, e3 = t1, the DoFs (before the degree/millimetre units and the side's signs):

    EF  = atan2(-f0.t1, f1.t1)      AA = asin(f2.t1)      IER = atan2(-f2.t0, f2.t2)
    LM  = (ap bb - bp ab) / D       PD = (bp aa - ap ab) / D      AP = T / sqrt(D)

with aa = f2.f2, bb = t1.t1, ab = f2.t1, ap = f2.p, bp = t1.p, D = |e3 x e1|^2 =
aa bb - ab^2 and T = (e3 x e1).p, a triple product whose own Hessian is not Kronecker
(only AP's dependence through D is kept). Measured on the shared ISB trials (elastic):
5.50 -> 4.82 mean iterations, the slowest frames 9 -> 7, same solutions.
"""

from __future__ import annotations

import numpy as np

from .. import jit
from ..kinematics import M2MM, RAD2DEG

#: The dot products (pairs of rows of the linear map) U depends on, in the order of the
#: coefficients of :func:`kinematics_curvature`: f0.t1, f1.t1, f2.t1, f2.t0, f2.t2,
#: f2.f2, t1.t1, f2.p, t1.p.
DOT_PAIRS = ((0, 4), (1, 4), (2, 4), (2, 3), (2, 5), (2, 2), (4, 4), (2, 6), (4, 6))
#: U's units per radian and metre.
_UNITS = np.array([RAD2DEG] * 3 + [M2MM] * 3)
_PAIR_HESSIANS = {}


def kinematics_curvature(kinematics, x, m, ef_weight=None):
    """Kronecker part of ``sum_k m_k d2U_k/dx2`` at x (P, 24), for weights m (P, 6) of the
    six DoFs of U (in U's units, degrees and millimetres).

    Parameters
    ----------
    kinematics : KneeKinematics
    x : array (P, 24)
    m : array (P, 6)
    ef_weight : callable, optional
        ``ef_weight(EF)`` (P,) is added to the weight of EF, given EF at x (degrees): a
        weight that depends on the flexion (the coupling curves' slopes); the numpy path
        takes EF from the dot products it computes anyway, the compiled one from U.

    Returns
    -------
    array (P, 8, 8)
        The 8x8 factor K of ``K (x) I3``, to be added to the solver's Hessian block G.
    """
    c = dot_coefficients(kinematics, x, m, ef_weight)
    return (c @ pair_hessians(kinematics.linear_map)).reshape(x.shape[0], 8, 8)


def dot_coefficients(kinematics, x, m, ef_weight=None):
    """``sum_k m_k dU_k/d(dot)`` (P, 9) for each dot product of :data:`DOT_PAIRS` at x
    (P, 24), AP counted through D only (the part of its gradient that is not
    ``D^-1/2 dT/dx``); ``ef_weight`` as in :func:`kinematics_curvature`."""
    P = x.shape[0]
    L = kinematics.linear_map
    if jit.ENABLED:
        # Compiled frame by frame (curvature_numba.py); the flexion weight from U's EF,
        # the same atan2 as below; m broadcast to (P, 6) as numpy would.
        mk = np.array(np.broadcast_to(np.asarray(m, float), (P, 6)))
        if ef_weight is not None:
            mk[:, 0] += ef_weight(kinematics.U(x)[:, 0])
        c = np.empty((P, len(DOT_PAIRS)))
        if jit.run("joint_models.curvature_numba", "dot_coefficients_frames",
                   np.ascontiguousarray(x), L, mk, kinematics.signs * _UNITS, c):
            return c
    W = L @ x.reshape(P, 8, 3)  # f0 f1 f2 t0 t1 t2 p
    gram = W @ np.swapaxes(W, 1, 2)  # every dot product, one batched product
    R01, R11 = gram[:, 0, 4], gram[:, 1, 4]
    aa, R20, ab, R22, ap = (gram[:, 2, k] for k in range(2, 7))
    bb, bp = gram[:, 4, 4], gram[:, 4, 6]
    den = aa * bb - ab * ab
    if ef_weight is not None:
        m = np.array(m, float)
        m[:, 0] += ef_weight(np.arctan2(-R01, R11) * (RAD2DEG * kinematics.signs[0]))
    w = m * (kinematics.signs * _UNITS)  # per raw quantity (rad, m)
    s1 = R01 * R01 + R11 * R11
    s3 = R20 * R20 + R22 * R22
    # LM = N1 / D and PD = N3 / D (dD/d(ab, aa, bb) = -2 ab, bb, aa): w / D times
    # dN/d(dot) - (N / D) dD/d(dot).
    d1, d3 = w[:, 3] / den, w[:, 5] / den
    g1, g3 = (ap * bb - bp * ab) / den, (bp * aa - ap * ab) / den  # LM and PD
    # AP = T D^-1/2, the part through D: T d(D^-1/2) = -T / 2 D^-3/2 dD.
    f2, t1, p = W[:, 2], W[:, 4], W[:, 6]
    T = np.sum(np.cross(t1, f2) * p, axis=1)
    k2 = w[:, 4] * (-0.5 * T / (den * np.sqrt(den)))
    c = np.stack([
        w[:, 0] * (-R11 / s1),  # EF = atan2(-R01, R11)
        w[:, 0] * (R01 / s1),
        w[:, 1] / np.sqrt(np.maximum(1.0 - ab * ab, 1e-300))  # AA = asin(ab)
        + d1 * (2.0 * ab * g1 - bp) + d3 * (2.0 * ab * g3 - ap) - 2.0 * ab * k2,
        w[:, 2] * (-R22 / s3),  # IER = atan2(-R20, R22)
        w[:, 2] * (R20 / s3),
        -d1 * g1 * bb + d3 * (bp - g3 * bb) + k2 * bb,  # aa
        d1 * (ap - g1 * aa) - d3 * g3 * aa + k2 * aa,  # bb
        d1 * bb - d3 * ab,  # ap
        d3 * aa - d1 * ab,  # bp
    ], axis=1)
    return c


def pair_hessians(L):
    """``L_i L_j^T + L_j L_i^T`` (flattened, (9, 64), read only) of each of
    :data:`DOT_PAIRS`: the 8x8 factor of the Hessian of ``(L_i X).(L_j X)``; cached by the
    bytes of L (a few kinematics at a time)."""
    key = L.tobytes()
    out = _PAIR_HESSIANS.get(key)
    if out is not None:
        return out
    out = np.empty((len(DOT_PAIRS), 64))
    for n, (i, j) in enumerate(DOT_PAIRS):
        o = np.outer(L[i], L[j])
        out[n] = (o + o.T).ravel()
    out.flags.writeable = False
    if len(_PAIR_HESSIANS) >= 16:
        _PAIR_HESSIANS.clear()
    _PAIR_HESSIANS[key] = out
    return out
