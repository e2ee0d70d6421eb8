"""Natural coordinates of a rigid segment (METHOD Section 2; Dumas & Cheze 2007).

A segment is described by ``Q = [u, rP, rD, w]`` (12 numbers, metres), with
``v = rP - rD``. Every function here is vectorised: ``Q`` has shape ``(..., 12)``
and the leading dimensions (frames, runs) are carried through.

Besides the per-segment helpers, this module gives the *interpolation
vectors* the solver works with: a point fixed in a segment is
``r = rP + n1 u + n2 v + n3 w = sum_k a_k X_k`` where ``X = (u, rP, rD, w)``
are the four 3-vectors of Q and ``a = [n1, 1 + n2, -n2, n3]``. A direction
(plane normal, axis) uses ``a = [n1, n2, -n2, n3]``. Writing points this way
keeps every marker and every quadratic constraint in the form
``(alpha . X) . (delta . X)``, whose Hessian is ``(alpha delta^T + delta alpha^T) (x) I3``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

#: Index of each 3-vector inside a segment's Q (times 3 gives the slice start).
U, RP, RD, W = 0, 1, 2, 3


def split(Q):
    """Return ``u, rP, rD, w`` (each ``(..., 3)``) from ``Q`` of shape ``(..., 12)``."""
    Q = np.asarray(Q, dtype=float)
    return Q[..., 0:3], Q[..., 3:6], Q[..., 6:9], Q[..., 9:12]


def assemble(u, rP, rD, w):
    """Stack the four 3-vectors back into ``Q`` of shape ``(..., 12)``."""
    return np.concatenate(np.broadcast_arrays(u, rP, rD, w), axis=-1)


@dataclass(frozen=True)
class SegmentParameters:
    """Constant geometry of a segment in natural coordinates.

    Attributes
    ----------
    length : float
        ``L = |v| = |rP - rD|`` (m).
    alpha, beta, gamma : float
        Angles (rad) between (v, w), (u, w) and (u, v).
    """

    length: float
    alpha: float = np.pi / 2
    beta: float = np.pi / 2
    gamma: float = np.pi / 2

    @classmethod
    def from_Q(cls, Q):
        """Segment parameters measured on one ``Q`` (or the mean over frames of ``(n, 12)``)."""
        u, rP, rD, w = split(np.atleast_2d(Q))
        v = rP - rD
        L = np.linalg.norm(v, axis=-1)

        def angle(a, b):
            c = np.sum(a * b, -1) / (np.linalg.norm(a, axis=-1) * np.linalg.norm(b, axis=-1))
            return np.arccos(np.clip(c, -1.0, 1.0))

        return cls(
            length=float(np.nanmean(L)),
            alpha=float(np.nanmean(angle(v, w))),
            beta=float(np.nanmean(angle(u, w))),
            gamma=float(np.nanmean(angle(u, v))),
        )

    # B maps SCS coordinates to the (u, v, w) basis: [u v w] = [X Y Z] B.
    def B(self):
        """The matrix B of METHOD Section 2 (segment frame origin P, X = u)."""
        L, ca, cb, cg = self.length, np.cos(self.alpha), np.cos(self.beta), np.cos(self.gamma)
        sg = np.sin(self.gamma)
        b23 = (ca - cb * cg) / sg
        b33 = np.sqrt(1.0 - cb**2 - b23**2)
        return np.array([[1.0, L * cg, cb], [0.0, L * sg, b23], [0.0, 0.0, b33]])

    def B_prime(self):
        """The matrix B' of METHOD Section 2 (frame of a proximal segment: Z = w, origin D).

        Element (0, 1) is ``L (cos gamma - cos alpha cos beta) / sin beta``; a public
        implementation misplaces a bracket there.
        """
        L, ca, cb, cg = self.length, np.cos(self.alpha), np.cos(self.beta), np.cos(self.gamma)
        sb = np.sin(self.beta)
        b12 = L * (cg - ca * cb) / sb
        b22 = L * np.sqrt(1.0 - ca**2 - ((cg - ca * cb) / sb) ** 2)
        return np.array([[sb, b12, 0.0], [0.0, b22, 0.0], [cb, L * ca, 1.0]])

    def rigid_targets(self):
        """Values of ``u.u, u.v, u.w, v.v, v.w, w.w`` on a rigid segment (6,)."""
        L = self.length
        return np.array(
            [1.0, L * np.cos(self.gamma), np.cos(self.beta), L**2, L * np.cos(self.alpha), 1.0]
        )


def rigid_constraints(Q, params: SegmentParameters):
    """Rigid-body constraints ``Phi_r`` (..., 6) of METHOD Section 2 (zero on a rigid segment)."""
    u, rP, rD, w = split(Q)
    v = rP - rD
    dots = np.stack(
        [
            np.sum(u * u, -1),
            np.sum(u * v, -1),
            np.sum(u * w, -1),
            np.sum(v * v, -1),
            np.sum(v * w, -1),
            np.sum(w * w, -1),
        ],
        axis=-1,
    )
    return dots - params.rigid_targets()


def rigid_constraints_jacobian(Q):
    """Analytic Jacobian ``dPhi_r/dQ`` (..., 6, 12), rows as in METHOD Section 2."""
    u, rP, rD, w = split(Q)
    v = rP - rD
    z = np.zeros_like(u)
    rows = [
        (2 * u, z, z, z),
        (v, u, -u, z),
        (w, z, z, u),
        (z, 2 * v, -2 * v, z),
        (z, w, -w, v),
        (z, z, z, 2 * w),
    ]
    return np.stack([np.concatenate(r, axis=-1) for r in rows], axis=-2)


def _basis(Q):
    """``[u v w]`` as columns, shape (..., 3, 3)."""
    u, rP, rD, w = split(Q)
    return np.stack([u, rP - rD, w], axis=-1)


def frame(Q, params: SegmentParameters):
    """Segment coordinate system (origin P, X = u): rotation (..., 3, 3) and origin (..., 3)."""
    R = _basis(Q) @ np.linalg.inv(params.B())
    return R, split(Q)[1]


def proximal_frame(Q, params: SegmentParameters):
    """Frame used for the proximal segment of a joint (Z = w, origin D; Dumas 2012)."""
    R = _basis(Q) @ np.linalg.inv(params.B_prime())
    return R, split(Q)[2]


def Q_from_frame(R, origin, params: SegmentParameters):
    """Natural coordinates of a segment whose SCS (origin P, X = u) is ``(R, origin)``.

    Parameters
    ----------
    R : array (..., 3, 3)
        Rotation of the segment frame (columns X, Y, Z in global).
    origin : array (..., 3)
        Global position of P.
    params : SegmentParameters

    Returns
    -------
    Q : array (..., 12)
    """
    uvw = np.asarray(R) @ params.B()
    u, v, w = uvw[..., 0], uvw[..., 1], uvw[..., 2]
    origin = np.asarray(origin, dtype=float)
    return assemble(u, origin, origin - v, w)


def local_coordinates(Q, points):
    """Non-orthogonal projection of global points on a segment's (u, v, w) basis.

    Parameters
    ----------
    Q : array (..., 12)
    points : array (..., 3)
        Global positions (broadcast against Q's leading dimensions).

    Returns
    -------
    n : array (..., 3)
        ``(n1, n2, n3)`` such that ``point = rP + n1 u + n2 v + n3 w``.
    """
    u, rP, rD, w = split(Q)
    v = rP - rD
    d = np.asarray(points, dtype=float) - rP
    vol = np.sum(np.cross(u, v) * w, -1)[..., None]
    n1 = np.sum(np.cross(v, w) * d, -1)[..., None]
    n2 = np.sum(np.cross(w, u) * d, -1)[..., None]
    n3 = np.sum(np.cross(u, v) * d, -1)[..., None]
    return np.concatenate([n1, n2, n3], -1) / vol


def local_from_scs(r_local, params: SegmentParameters):
    """Interpolation coefficients n from SCS coordinates (origin P): ``n = B^-1 r_local``."""
    return np.asarray(r_local, dtype=float) @ np.linalg.inv(params.B()).T


def point_vector(n):
    """Interpolation vector ``a = [n1, 1 + n2, -n2, n3]`` (..., 4) of a point: ``r = a . X``."""
    n = np.asarray(n, dtype=float)
    return np.stack([n[..., 0], 1.0 + n[..., 1], -n[..., 1], n[..., 2]], axis=-1)


def direction_vector(n):
    """Interpolation vector ``[n1, n2, -n2, n3]`` (..., 4) of a direction (no translation)."""
    n = np.asarray(n, dtype=float)
    return np.stack([n[..., 0], n[..., 1], -n[..., 1], n[..., 2]], axis=-1)


def interpolation_matrix(n, direction=False):
    """The 3x12 interpolation matrix ``N`` with ``r = N Q`` (METHOD Section 2).

    Parameters
    ----------
    n : array (..., 3)
    direction : bool
        ``True`` for ``N_dir = [n1 I3, n2 I3, -n2 I3, n3 I3]``.

    Returns
    -------
    N : array (..., 3, 12)
    """
    a = direction_vector(n) if direction else point_vector(n)
    return np.einsum("...k,ij->...ikj", a, np.eye(3)).reshape(a.shape[:-1] + (3, 12))


def points_from_Q(Q, n):
    """Global positions of points with local coordinates ``n`` (m, 3) on segments ``Q`` (..., 12).

    Returns an array (..., m, 3).
    """
    a = point_vector(n)  # (m, 4)
    Q = np.asarray(Q, dtype=float)
    X = Q.reshape(Q.shape[:-1] + (4, 3))
    return np.einsum("mk,...kd->...md", a, X)


def Q_from_proximal_frame(R, origin_D, params: SegmentParameters):
    """Natural coordinates of a segment whose proximal-joint frame (Z = w, origin D, B') is
    ``(R, origin_D)``; the inverse of :func:`proximal_frame`."""
    uvw = np.asarray(R) @ params.B_prime()
    u, v, w = uvw[..., 0], uvw[..., 1], uvw[..., 2]
    oD = np.asarray(origin_D, dtype=float)
    return assemble(u, oD + v, oD, w)


def Q_from_bone_frame(R, origin, P_local, D_local):
    """Natural coordinates from a bone's anatomical frame (u = X, w = Z; METHOD Section 10).

    Parameters
    ----------
    R : array (..., 3, 3)
        Bone rotation (columns X, Y, Z in global).
    origin : array (..., 3)
        Bone frame origin in global.
    P_local, D_local : array (3,)
        Proximal and distal points in the bone frame.

    Returns
    -------
    Q : array (..., 12)
    """
    R = np.asarray(R, dtype=float)
    o = np.asarray(origin, dtype=float)
    rP = np.einsum("...ij,j->...i", R, np.asarray(P_local, float)) + o
    rD = np.einsum("...ij,j->...i", R, np.asarray(D_local, float)) + o
    return assemble(R[..., :, 0], rP, rD, R[..., :, 2])
