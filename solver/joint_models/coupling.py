"""Coupling-curve knee (R2017; Walker, Rovick, Robertson 1988, J Biomech 21:965).

Walker's polynomials give adduction, internal rotation, proximal and anterior
displacement as functions of flexion ``th`` (degrees, flexion positive). The
project's sign reading (R2017's own adaptation is not published), with
``th = -theta1`` since theta1 is extension-positive:

    theta2 = f_AA(-theta1)      theta3 = f_IER(-theta1)      d1 = 0
    d2 = -f_AP(-theta1)         d3 = -f_PD(-theta1)

Walker's translations describe the femur relative to the tibia, hence the minus
signs for the tibia relative to the femur. U already carries clinical signs for
both sides, so a left knee uses the same curves. At 45 deg of flexion this gives
adduction +1.9 deg, internal rotation +11.3 deg, anterior +4.8 mm, proximal +1.6 mm.

By default ("calibrated", METHOD Sections 5 and 10 revised) the curves are shifted to
pass through the calibration pose U_cal, since lab bone frames differ from Walker's:

    secondary_k(theta1) = f_k(theta1) - f_k(theta1_cal) + U_cal,k

The "absolute" mode keeps Walker's values.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.polynomial import polynomial as P

from .. import jit
from ..kinematics import U_TO_SI
from .base import FREE, IMPOSED, KneeModel
from .curvature import kinematics_curvature

#: Walker 1988 polynomial coefficients, lowest order first, in flexion degrees.
WALKER = {
    "AA": (0.0, 0.0791, -5.733e-4, -7.682e-6, 5.759e-8),  # deg
    "IER": (0.0, 0.3695, -2.958e-3, 7.666e-6),  # deg
    "PD": (0.0, -0.0683, 8.804e-4, -3.75e-6),  # mm, femur relative to tibia
    "AP": (0.0, -0.1283, 4.796e-4),  # mm, femur relative to tibia
}
# U index, curve, sign applied to the curve value.
_MAP = ((1, "AA", 1.0), (2, "IER", 1.0), (4, "AP", -1.0), (5, "PD", -1.0))


_DERIV = {name: P.polyder(c) for name, c in WALKER.items()}


def _coefficients(curves, sign):
    """(5 orders, 5 DoFs) coefficients of [AA, IER, LM, AP, PD], each curve's sign
    applied (LM: none), lowest order first."""
    C = np.zeros((5, 5))
    for idx, name, s in _MAP:
        c = curves[name]
        C[:len(c), idx - 1] = sign * s * np.asarray(c)
    return C


# The four curves as one matrix, evaluated for every frame by one Horner scheme on
# (frames, 5) arrays: the same operations as numpy's polyval curve by curve (bitwise
# equal: the zero leading coefficients of the shorter curves add exact zeros), in 8
# array operations instead of 4 polyval calls (issue 12).
_SECONDARY = _coefficients(WALKER, 1.0)
_SLOPES = _coefficients(_DERIV, -1.0)  # d/d(theta1) = -d/d(-theta1)
_SI = np.ascontiguousarray(U_TO_SI[1:])
for _a in (_SECONDARY, _SLOPES, _SI):
    _a.flags.writeable = False


def _horner(th, C):
    out = C[-1] + th[..., None] * 0.0
    for k in range(C.shape[0] - 2, -1, -1):
        out = C[k] + out * th[..., None]
    return out


def coupled_secondary(theta1):
    """Secondary DoFs [AA, IER, LM, AP, PD] (deg, mm) imposed at extension angle theta1 (deg)."""
    return _horner(-np.asarray(theta1, dtype=float), _SECONDARY)


def _derivative(theta1):
    """d(secondary)/d(theta1) (..., 5)."""
    return _horner(-np.asarray(theta1, dtype=float), _SLOPES)


MODES = ("calibrated", "absolute")


@dataclass
class CouplingCurves(KneeModel):
    """Model C: LM impeded and AA, IER, AP, PD functions of flexion (5 hard equations).

    Parameters
    ----------
    mode : {"calibrated", "absolute"}
        "calibrated" (default): the curves shifted to pass through the calibration pose;
        "absolute": Walker's values as they are.
    offset : array (5,) or None
        Secondary DoFs (deg, mm) added to Walker's curves; measured by :meth:`calibrate`
        (zero in the absolute mode).
    """

    mode: str = "calibrated"
    offset: np.ndarray | None = field(default=None, repr=False)

    code = "coupling"
    label = "Coupling curves (Walker 1988)"
    dof_status = (FREE, IMPOSED, IMPOSED, IMPOSED, IMPOSED, IMPOSED)
    relative_dofs = 1
    source = "R2017; Walker, Rovick, Robertson 1988 (J Biomech 21:965)."
    n_general = 5

    def __post_init__(self):
        if self.mode not in MODES:
            raise ValueError(f"coupling mode {self.mode!r}; expected one of {', '.join(MODES)}")

    def calibrate(self, kinematics, x_calibration):
        """Return a copy whose curves pass through the calibration pose (mode "calibrated").

        Parameters
        ----------
        kinematics : KneeKinematics
        x_calibration : array (n, 24)
            Calibration pose(s); several poses give their mean kinematics U_cal.

        Returns
        -------
        CouplingCurves
            With ``offset = U_cal[1:] - f(theta1_cal)`` (zero in the absolute mode).

        Raises
        ------
        ValueError
            If no calibration pose is finite.
        """
        if self.mode == "absolute":
            return CouplingCurves(self.mode, np.zeros(5))
        x = np.atleast_2d(np.asarray(x_calibration, float))
        x = x[np.all(np.isfinite(x), axis=1)]
        if len(x) == 0:
            raise ValueError(f"{self.label}: no finite calibration pose")
        U_cal = kinematics.U(x).mean(axis=0)
        return CouplingCurves(self.mode, U_cal[1:] - coupled_secondary(U_cal[0]))

    def secondary(self, theta1):
        """Secondary DoFs [AA, IER, LM, AP, PD] (deg, mm) imposed at theta1 (deg)."""
        off = np.zeros(5) if self.offset is None else self.offset
        return coupled_secondary(theta1) + off

    def needs_kinematics(self):
        return True

    def start_kinematics(self, U):
        """The marker start's flexion with the curves' secondary DoFs: a start satisfying
        the five rows (0.13-0.5 fewer iterations on the shared ISB trials, walk.c3d and the
        bench's synthetic trial than the marker start, same solutions; issue 12)."""
        out = np.array(U, float)
        out[:, 1:] = self.secondary(out[:, 0])
        return out

    def general_rows(self, kinematics, x, U=None, J=None):
        """Values (rad, m) and, when J is given or computed here, the Jacobian; with U
        given and J None, only the values (the Jacobian entry is None)."""
        if U is None:
            U, J = kinematics.U_and_jacobian(x)
        if jit.ENABLED and J is not None:
            # Compiled frame by frame (coupling_numba.py), the same operations.
            P = U.shape[0]
            val, jac = np.empty((P, 5)), np.empty((P, 5, 24))
            off = np.zeros(5) if self.offset is None else np.asarray(self.offset, float)
            if jit.run("joint_models.coupling_numba", "coupling_rows_frames",
                       np.ascontiguousarray(U), np.ascontiguousarray(J), _SECONDARY, _SLOPES,
                       off, _SI, val, jac):
                return val, jac
        val = (U[:, 1:] - self.secondary(U[:, 0])) * U_TO_SI[1:]
        if J is None:
            return val, None
        jac = (J[:, 1:, :] - _derivative(U[:, 0])[..., None] * J[:, 0:1, :]) \
            * U_TO_SI[1:, None]
        return val, jac

    def general_curvature(self, kinematics, x, nu):
        """Kronecker part of the rows' curvature ``sum_k nu_k d2g_k/dx2`` (P, 8, 8), nu the
        multipliers of the five rows (P, 5): with ``g_k = s_k (U_k - f_k(U_EF))`` (s_k to
        SI units) that is U's curvature weighted by ``s_k nu_k`` and, on EF, by
        ``-sum_k s_k nu_k f_k'`` (:func:`.curvature.kinematics_curvature`); the term in
        ``f_k''`` (an outer product of EF's gradient) is left out."""
        w = nu * U_TO_SI[1:]
        return kinematics_curvature(
            kinematics, x, np.concatenate([np.zeros((x.shape[0], 1)), w], axis=1),
            ef_weight=lambda ef: -np.sum(w * _derivative(ef), axis=1))
