"""Knee joint kinematics U(Q) and its analytic Jacobian (METHOD Sections 1 and 4).

``U = [theta1 EF, theta2 AA, theta3 IER, d1 LM, d2 AP, d3 PD]`` in degrees and
millimetres, Grood & Suntay JCS: e1 = femur Z, e3 = tibia Y, e2 = unit(e3 x e1),
mobile ZXY sequence. Signs: extension +, adduction +, internal rotation +,
lateral +, anterior +, proximal +. For a left knee the same formulas are used
and theta2, theta3 and d1 are negated so every name keeps its clinical meaning.

The full model vector is ``x = [Q_thigh, Q_shank]`` (24 numbers), seen as the
eight 3-vectors ``X = (u_t, rP_t, rD_t, w_t, u_s, rP_s, rD_s, w_s)``. The femur
axes (frame with Z = w, origin D, B'), the tibia axes (frame with X = u,
origin P, B, optionally aligned) and the displacement ``p = rP_s - rD_t`` are all
*linear* in X, which keeps the Jacobian short: derivatives are taken with respect
to these seven 3-vectors and mapped back through one constant 7x8 matrix.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from . import jit
from .natural_coordinates import SegmentParameters, frame, proximal_frame

DOF_NAMES = ("EF", "AA", "IER", "LM", "AP", "PD")
DOF_UNITS = ("deg", "deg", "deg", "mm", "mm", "mm")
RAD2DEG = 180.0 / np.pi
M2MM = 1000.0
#: Multiplying U by this gives SI units (rad, m).
U_TO_SI = np.array([1 / RAD2DEG] * 3 + [1 / M2MM] * 3)
#: The DoFs negated for a left knee.
LEFT_SIGNS = np.array([1.0, -1.0, -1.0, -1.0, 1.0, 1.0])
#: U's units from radians and metres.
_SCALE = np.array([RAD2DEG] * 3 + [M2MM] * 3)


_NEXT, _AFTER = np.array([1, 2, 0]), np.array([2, 0, 1])


def _cross_planes(a, b):
    """Cross product of vectors stored as component planes (..., 3, n).

    Component k is ``a[k+1] b[k+2] - a[k+2] b[k+1]``: four products of whole planes (no
    stack of three results; 6 against 11 us at 120 frames)."""
    return a[..., _NEXT, :] * b[..., _AFTER, :] - a[..., _AFTER, :] * b[..., _NEXT, :]


def _dot_planes(a, b):
    """Dot product of vectors stored as component planes (..., 3, n) -> (..., n)."""
    ab = a * b
    return ab[..., 0, :] + ab[..., 1, :] + ab[..., 2, :]


def _basis_coefficients(M):
    """8-vectors of the columns of ``[u v w] M`` over one segment's (u, rP, rD, w)."""
    # column j of [u v w] M = u M0j + (rP - rD) M1j + w M2j
    return np.stack([M[0], M[1], -M[1], M[2]], axis=-1)  # (3 columns, 4)


def rotation_sequence_zxy(R):
    """Angles (rad) of ``R = Rz(t1) Rx(t2) Ry(t3)``, shape (..., 3)."""
    t1 = np.arctan2(-R[..., 0, 1], R[..., 1, 1])
    t2 = np.arcsin(np.clip(R[..., 2, 1], -1.0, 1.0))
    t3 = np.arctan2(-R[..., 2, 0], R[..., 2, 2])
    return np.stack([t1, t2, t3], axis=-1)


def rotation_from_zxy(angles):
    """Rotation matrix ``Rz(t1) Rx(t2) Ry(t3)`` from angles (rad) (..., 3) -> (..., 3, 3)."""
    a = np.asarray(angles, dtype=float)
    c, s = np.cos(a), np.sin(a)
    one, zero = np.ones_like(c[..., 0]), np.zeros_like(c[..., 0])
    Rz = np.stack([c[..., 0], -s[..., 0], zero, s[..., 0], c[..., 0], zero, zero, zero, one], -1)
    Rx = np.stack([one, zero, zero, zero, c[..., 1], -s[..., 1], zero, s[..., 1], c[..., 1]], -1)
    Ry = np.stack([c[..., 2], zero, s[..., 2], zero, one, zero, -s[..., 2], zero, c[..., 2]], -1)
    shape = a.shape[:-1] + (3, 3)
    return Rz.reshape(shape) @ Rx.reshape(shape) @ Ry.reshape(shape)


def nearest_rotation(M):
    """Closest rotation matrix to ``M`` (..., 3, 3) in the Frobenius sense (SVD)."""
    Uu, _, Vt = np.linalg.svd(M)
    d = np.sign(np.linalg.det(Uu @ Vt))
    D = np.ones(M.shape[:-2] + (3,))
    D[..., 2] = d
    return (Uu * D[..., None, :]) @ Vt


def polar_rotation(H):
    """Rotation factor of the polar decomposition of H (P, 3, 3): ``H (H^T H)^-1/2``,
    reflection removed on the weakest direction. Faster than an SVD on small matrices;
    accurate to ~1e-9, plenty for a starting guess. Rank-deficient H (three markers or
    fewer) go through the SVD."""
    lam, V = np.linalg.eigh(np.swapaxes(H, 1, 2) @ H)
    d = 1.0 / np.sqrt(np.maximum(lam, 1e-300))
    d[:, 0] *= np.where(np.linalg.det(H) < 0, -1.0, 1.0)
    R = H @ (V * d[:, None, :]) @ np.swapaxes(V, 1, 2)
    low = ~(lam[:, 0] > 1e-10 * np.maximum(lam[:, 2], 1e-300))
    if low.any():
        R[low] = nearest_rotation(H[low] + 1e-300)
    return R


def rigid_fit(local, measured, weights, fast=False):
    """Weighted least-squares rigid transform (Kabsch) of local points onto measured ones.

    Parameters
    ----------
    local : array (k, 3)
        Points in the body frame.
    measured : array (F, k, 3)
        Their measured positions; NaN rows must have zero weight.
    weights : array (F, k)
    fast : bool
        Polar decomposition by eigh (a start guess) instead of the SVD.

    Returns
    -------
    R : array (F, 3, 3), t : array (F, 3)
        ``measured ~ R local + t``.
    """
    w = np.asarray(weights, float)
    r = np.where(w[..., None] > 0, np.nan_to_num(np.asarray(measured, float)), 0.0)
    sw = np.where(w.sum(1) > 0, w.sum(1), 1.0)[:, None]
    cl = (w @ local) / sw
    cr = (w[:, None, :] @ r)[:, 0] / sw
    # Cross-covariance sum_m w (r - cr)(l - cl)^T; its polar factor is the rotation.
    H = np.swapaxes(r - cr[:, None], 1, 2) @ (w[..., None] * (local[None] - cl[:, None]))
    R = polar_rotation(H) if fast else nearest_rotation(H + 1e-300)
    return R, cr - (R @ cl[..., None])[..., 0]


@dataclass
class KneeKinematics:
    """Everything needed to turn ``x = [Q_thigh, Q_shank]`` into knee kinematics U.

    Parameters
    ----------
    thigh, shank : SegmentParameters
    side : {"right", "left"}
    alignment : array (3, 3)
        ``A`` of R2016 Eq 5: the tibia frame is ``R_t A``. Identity: no alignment.
    """

    thigh: SegmentParameters
    shank: SegmentParameters
    side: str = "right"
    alignment: np.ndarray = field(default_factory=lambda: np.eye(3))

    def __post_init__(self):
        if self.side not in ("right", "left"):
            raise ValueError(f"knee side must be 'right' or 'left', got {self.side!r}")
        self.alignment = np.asarray(self.alignment, dtype=float)
        Bp_inv = np.linalg.inv(self.thigh.B_prime())
        Mt = np.linalg.inv(self.shank.B()) @ self.alignment
        L = np.zeros((7, 8))
        L[0:3, 0:4] = _basis_coefficients(Bp_inv)  # femur X, Y, Z
        L[3:6, 4:8] = _basis_coefficients(Mt)  # tibia X, Y, Z
        L[6, 5], L[6, 2] = 1.0, -1.0  # p = rP_shank - rD_thigh
        #: Constant map from the eight 3-vectors of x to (f0, f1, f2, t0, t1, t2, p).
        self.linear_map = L
        self.signs = LEFT_SIGNS if self.side == "left" else np.ones(6)

    # ------------------------------------------------------------------ frames
    def femur_frame(self, x):
        """Femur rotation and origin (thigh D) from x (..., 24)."""
        return proximal_frame(np.asarray(x)[..., :12], self.thigh)

    def tibia_frame(self, x):
        """Tibia rotation (aligned) and origin (shank P) from x (..., 24)."""
        R, o = frame(np.asarray(x)[..., 12:], self.shank)
        return R @ self.alignment, o

    def with_alignment_from(self, x_calibration):
        """A copy whose alignment makes the tibia frame coincide with the femur frame in
        the calibration pose(s) ``x_calibration`` (..., 24) (R2016 Eq 5; mean over frames)."""
        x = np.atleast_2d(x_calibration)
        Rf, _ = proximal_frame(x[..., :12], self.thigh)
        Rt, _ = frame(x[..., 12:], self.shank)
        A = nearest_rotation(np.nanmean(np.swapaxes(Rt, -1, -2) @ Rf, axis=0))
        return KneeKinematics(self.thigh, self.shank, self.side, A)

    def jcs_axes(self, x):
        """The JCS axes (..., 3) each: e1 = femur Z, e2 = unit(e3 x e1) (floating), e3 =
        tibia Y (aligned), as used by :meth:`U_and_jacobian`."""
        Rf, _ = self.femur_frame(x)
        Rt, _ = self.tibia_frame(x)
        e1, e3 = Rf[..., :, 2], Rt[..., :, 1]
        e2 = np.cross(e3, e1)
        e2 = e2 / np.maximum(np.linalg.norm(e2, axis=-1, keepdims=True), 1e-12)
        return e1, e2, e3

    # -------------------------------------------------------------- kinematics
    def U(self, x):
        """Knee kinematics (..., 6) in degrees and millimetres."""
        return self.U_and_jacobian(x, jacobian=False)[0]

    def U_and_jacobian(self, x, jacobian=True):
        """Knee kinematics U (..., 6) and, if asked, its analytic Jacobian dU/dx (..., 6, 24).

        Parameters
        ----------
        x : array (..., 24)
        jacobian : bool

        Returns
        -------
        U : array (..., 6)
            Degrees and millimetres, clinical signs.
        J : array (..., 6, 24) or None
            In degrees and millimetres per metre of natural coordinates.
        """
        x = np.asarray(x, dtype=float)
        lead = x.shape[:-1]
        n = math.prod(lead)
        if jit.ENABLED and n:
            # The same formulas frame by frame, compiled (solver/kinematics_numba.py).
            U = np.empty((n, 6))
            J = np.empty((n, 6, 24) if jacobian else (0, 6, 24))
            if jit.run("kinematics_numba", "u_and_jacobian_frames",
                       np.ascontiguousarray(x.reshape(n, 24)), self.linear_map,
                       _SCALE * self.signs, U, J, jacobian):
                return U.reshape(lead + (6,)), J.reshape(lead + (6, 24)) if jacobian else None
        # The seven vectors as component planes (7, 3, n): every product below is on
        # contiguous rows of n numbers, and the Jacobian's map back to x is one matmul.
        V = (self.linear_map @ x.reshape(n, 8, 3).transpose(1, 2, 0).reshape(8, 3 * n)).reshape(
            7, 3, n)
        f2, t1, p = V[2], V[4], V[6]
        # R_ij = f_i . t_j for R01, R11, R21, R20, R22
        R01, R11, R21, R20, R22 = _dot_planes(V[[0, 1, 2, 2, 2]], V[[4, 4, 4, 3, 5]])
        th1 = np.arctan2(-R01, R11)
        th2 = np.arcsin(np.clip(R21, -1.0, 1.0))
        th3 = np.arctan2(-R20, R22)

        a, b = f2, t1  # e1, e3
        c = _cross_planes(b, a)
        cn = np.sqrt(_dot_planes(c, c))
        axc, cxb = _cross_planes(np.array([a, c]), np.array([c, b]))
        den, N1, N3, N2 = _dot_planes(np.array([axc, cxb, axc, c]), np.array([b, p, p, p]))
        d1 = N1 / den
        d3 = N3 / den
        d2 = N2 * cn / den

        U = np.ascontiguousarray(
            (np.array([th1, th2, th3, d1, d2, d3]) * (_SCALE * self.signs)[:, None]).T
        ).reshape(lead + (6,))
        if not jacobian:
            return U, None

        # Angle rows: th1 = atan2(-R01, R11), th2 = asin(R21), th3 = atan2(-R20, R22), so each
        # gradient block is a scalar times one of the seven vectors.
        s1 = R01**2 + R11**2
        s3 = R20**2 + R22**2
        k2 = 1.0 / np.sqrt(np.maximum(1.0 - R21**2, 1e-300))
        coef = np.array([-R11 / s1, R01 / s1, k2, -R22 / s3, R20 / s3])
        pr = coef[[0, 1, 0, 1, 2, 2, 3, 4, 3, 4], None, :] * V[[4, 4, 0, 1, 4, 2, 3, 5, 2, 2]]
        # Displacements d1, d3, d2: gradients w.r.t. (a, b, c, p), then c = b x a pushed onto
        # a and b. den = (a x c) . b has gradients c x b, a x c, b x a w.r.t. a, b, c.
        iD = 1.0 / den
        W = np.array([d1, d3, d2])[:, None, :]
        cp_, bp_, pa_ = _cross_planes(np.array([c, b, p]), np.array([p, p, a]))
        z = np.zeros((3, n))
        gc = (np.array([bp_, pa_, cn * p + N2 * c / cn]) - W * c) * iD
        ga = (np.array([z, cp_, z]) - W * cxb) * iD + _cross_planes(gc, b)
        gb = (np.array([-cp_, z, z]) - W * axc) * iD + _cross_planes(a, gc)
        gp = np.array([cxb, axc, cn * c]) * iD
        # Gradients w.r.t. the seven vectors (6 DoFs, 7 vectors, 3 components, n), zero
        # blocks included, mapped back to x and scaled in one product.
        G = np.array([
            pr[0], pr[1], z, z, pr[2] + pr[3], z, z,
            z, z, pr[4], z, pr[5], z, z,
            z, z, pr[6] + pr[7], pr[8], z, pr[9], z,
            z, z, ga[0], z, gb[0], z, gp[0],
            z, z, ga[2], z, gb[2], z, gp[2],
            z, z, ga[1], z, gb[1], z, gp[1],
        ]).reshape(6, 7, 3 * n)
        Ls = (_SCALE * self.signs)[:, None, None] * self.linear_map.T  # (6, 8, 7)
        J = (Ls @ G).reshape(6, 8, 3, n).transpose(3, 0, 1, 2)
        # Contiguous, as before: the callers' row products read it frame by frame.
        return U, np.ascontiguousarray(J).reshape(lead + (6, 24))

    def pose_at(self, U):
        """A pose (..., 24) with knee kinematics U and the thigh's femur frame at the origin
        (for quantities that only depend on the relative pose)."""
        from .natural_coordinates import Q_from_proximal_frame

        U = np.asarray(U, dtype=float)
        thigh = Q_from_proximal_frame(np.eye(3), np.zeros(3), self.thigh)
        return self.x_from_U(np.broadcast_to(thigh, U.shape[:-1] + (12,)), U)

    def x_from_U(self, x_thigh, U):
        """Shank natural coordinates placing the knee at U relative to a given thigh.

        Parameters
        ----------
        x_thigh : array (..., 12)
        U : array (..., 6), degrees and millimetres, clinical signs.

        Returns
        -------
        x : array (..., 24), ``[x_thigh, Q_shank]`` with ``U(x) == U``.
        """
        from .natural_coordinates import Q_from_frame

        U = np.asarray(U, dtype=float) * self.signs
        Rf, oD = proximal_frame(x_thigh, self.thigh)
        Rrel = rotation_from_zxy(U[..., :3] / RAD2DEG)
        Rt_aligned = Rf @ Rrel
        Rt = Rt_aligned @ self.alignment.T
        e1 = Rf[..., :, 2]
        e3 = Rt_aligned[..., :, 1]
        c = np.cross(e3, e1)
        e2 = c / np.linalg.norm(c, axis=-1, keepdims=True)
        d = U[..., 3:] / M2MM
        p = d[..., 0:1] * e1 + d[..., 1:2] * e2 + d[..., 2:3] * e3
        Qs = Q_from_frame(Rt, oD + p, self.shank)
        return np.concatenate([np.broadcast_to(x_thigh, Qs.shape), Qs], axis=-1)
