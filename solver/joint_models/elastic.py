"""Elastic knee (R2016 Eq 3): the deformation energy of a stiffness matrix as a penalty.

Soft term ``1/2 w (U - U0)^T S (U - U0)`` with U in degrees and millimetres and the
EF component of U0 replaced by the current theta1 (flexion is not penalised), so
only the reduced 5x5 block of S enters. Being a penalty, it recovers noise-free
truth exactly only where the secondary DoFs equal U0 (or w = 0, which is model None).

Several parameter sets (S, w, U0) can be given at once (leading run dimension):
the solver then solves every frame for every set in one batched call, which is
how the sensitivity analysis runs hundreds of stiffness matrices.
"""

from __future__ import annotations

import numpy as np

from ..stiffness import StiffnessMatrix, StiffnessMatrixError, r2016_neutral_pose, r2016_weight
from .base import FREE, PENALISED, KneeModel
from .curvature import kinematics_curvature


class Elastic(KneeModel):
    """Model M (elastic).

    Parameters
    ----------
    stiffness : StiffnessMatrix or array (6, 6) or (R, 6, 6)
        Default: the R2016 preset.
    w : float or array (R,)
        Weight of the penalty (default 1e-8, R2016).
    U0 : array (6,) or (R, 6)
        Neutral pose (deg, mm); U0[0] is never used.
    """

    code = "elastic"
    label = "Elastic (stiffness matrix)"
    dof_status = (FREE, PENALISED, PENALISED, PENALISED, PENALISED, PENALISED)
    source = "R2016 (Richard et al., PLoS ONE 11(6): e0157010), Eq 3."
    n_soft = 5

    def __init__(self, stiffness=None, w=None, U0=None):
        if stiffness is None:
            stiffness = StiffnessMatrix.r2016()
        self.stiffness = stiffness
        S = stiffness.values if isinstance(stiffness, StiffnessMatrix) else np.asarray(
            stiffness, float)
        S = np.atleast_3d(S) if S.ndim == 2 else S
        if S.ndim == 3 and S.shape[1:] != (6, 6):
            S = S.reshape(-1, 6, 6)
        self.S = S.reshape(-1, 6, 6)
        self.w = np.atleast_1d(np.asarray(r2016_weight() if w is None else w, float))
        self.U0 = np.atleast_2d(np.asarray(r2016_neutral_pose() if U0 is None else U0, float))
        R = max(len(self.S), len(self.w), len(self.U0))
        for name, arr in (("S", self.S), ("w", self.w), ("U0", self.U0)):
            if len(arr) not in (1, R):
                raise ValueError(f"elastic model: {name} has {len(arr)} sets, expected 1 or {R}")
        self.n_runs = R
        if np.any(self.w < 0) or not np.all(np.isfinite(self.w)):
            raise ValueError("elastic model: the weight w must be finite and >= 0")
        if self.U0.shape[1] != 6 or not np.all(np.isfinite(self.U0[:, 1:])):
            raise ValueError("elastic model: U0 must have 6 finite values (EF may be anything)")
        reduced = self.S[:, 1:, 1:]
        if not np.allclose(reduced, np.swapaxes(reduced, 1, 2)):
            raise StiffnessMatrixError("elastic model: the stiffness matrix must be symmetric")
        ev = np.linalg.eigvalsh(reduced)[:, 0]
        if np.any(ev <= 0):
            bad = int(np.argmin(ev))
            raise StiffnessMatrixError(
                "elastic model: the reduced 5x5 stiffness matrix (EF removed) is not positive "
                f"definite (smallest eigenvalue {ev[bad]:.4g}"
                + (f", parameter set {bad}" if R > 1 else "") + ")")
        # Compliance W^-1 = S5^-1 / w per run. A run with w = 0 has no penalty: its soft
        # rows get a zero residual, a zero Jacobian and a unit compliance, which makes
        # their multipliers exactly zero (the run is then model None).
        w_safe = np.where(self.w > 0, self.w, 1.0)
        self._Winv = np.linalg.inv(reduced) / w_safe[:, None, None]  # broadcasts (R, 5, 5)
        self._Winv[np.broadcast_to(self.w == 0, (len(self._Winv),))] = np.eye(5)
        self.relative_dofs = 6 if np.all(self.w == 0) else 1

    def needs_kinematics(self):
        return True

    def soft_rows(self, kinematics, x, run, U=None, J=None):
        if np.all(self.w == 0):
            return None
        if U is None:
            U, J = kinematics.U_and_jacobian(x)
        P = x.shape[0]
        single = self.n_runs == 1
        U0 = self.U0[0] if len(self.U0) == 1 else self.U0[run]
        e = U[:, 1:] - U0[..., 1:]
        if single:
            Winv = np.broadcast_to(self._Winv[0], (P, 5, 5))
            energy = 0.5 * self.w[0] * np.sum((e @ self.S[0, 1:, 1:]) * e, axis=1)
        else:
            pick = lambda arr: arr[0 if len(arr) == 1 else run]  # noqa: E731
            Winv = np.broadcast_to(pick(self._Winv), (P, 5, 5))
            S5 = np.broadcast_to(pick(self.S)[..., 1:, 1:], (P, 5, 5))
            w = np.broadcast_to(pick(self.w), (P,))
            energy = 0.5 * w * np.einsum("pi,pij,pj->p", e, S5, e)
            off = w == 0
            if off.any():
                e, J = e.copy(), J.copy()
                e[off], J[off] = 0.0, 0.0
        return e, J[:, 1:, :], Winv, energy

    def soft_curvature(self, kinematics, x, mu):
        """Kronecker part of the soft term's curvature, ``sum_k mu_k d2U_k/dx2`` (P, 8, 8)
        over the penalised DoFs (AA, IER, LM, AP, PD), mu the soft multipliers (P, 5)
        (:func:`.curvature.kinematics_curvature`)."""
        return kinematics_curvature(kinematics, x,
                                    np.concatenate([np.zeros((x.shape[0], 1)), mu], axis=1))

    def energy(self, U, run=0):
        """Deformation energy ``1/2 w (U - U0)^T S (U - U0)`` (EF excluded) of U (..., 6)."""
        e = np.asarray(U)[..., 1:] - self.U0[min(run, len(self.U0) - 1), 1:]
        S5 = self.S[min(run, len(self.S) - 1), 1:, 1:]
        w = self.w[min(run, len(self.w) - 1)]
        return 0.5 * w * np.einsum("...i,ij,...j->...", e, S5, e)
