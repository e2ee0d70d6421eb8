"""Hinge knee: spherical plus a fixed flexion axis in the shank (METHOD Section 5, model H)."""

from dataclasses import dataclass

import numpy as np

from .base import FREE, IMPOSED, RDS, RPS, US, WT, KneeModel, Rows, unit
from .spherical import Spherical


@dataclass
class Hinge(KneeModel):
    """Model H: spherical + ``w_t . v_s = L_s cos(thK1)`` + ``w_t . u_s = cos(thK2)``.

    Parameters
    ----------
    thK1, thK2 : float or None
        Angles (rad) between the thigh's w and the shank's v and u; measured in the
        calibration pose by :meth:`calibrate` when None.
    """

    thK1: float | None = None
    thK2: float | None = None

    code = "hinge"
    label = "Hinge"
    dof_status = (FREE, IMPOSED, IMPOSED, IMPOSED, IMPOSED, IMPOSED)
    relative_dofs = 1
    source = "Duprey, Cheze, Dumas 2010 (J Biomech 43:2858); R2017."

    @staticmethod
    def _vectors():
        w_t = unit(WT)
        return (w_t, unit(RPS) - unit(RDS)), (w_t, unit(US))

    def calibrate(self, kinematics, x_calibration):
        X = np.atleast_2d(x_calibration).reshape(-1, 8, 3)
        (a1, d1), (a2, d2) = self._vectors()
        Ls = kinematics.shank.length
        c1 = np.mean(np.sum((a1 @ X) * (d1 @ X), -1)) / Ls
        c2 = np.mean(np.sum((a2 @ X) * (d2 @ X), -1))
        return Hinge(float(np.arccos(np.clip(c1, -1, 1))), float(np.arccos(np.clip(c2, -1, 1))))

    def linear_rows(self, kinematics):
        return Spherical().linear_rows(kinematics)

    def bilinear_rows(self, kinematics):
        if self.thK1 is None or self.thK2 is None:
            raise ValueError("the hinge model must be calibrated (thK1, thK2) before solving")
        (a1, d1), (a2, d2) = self._vectors()
        Ls = kinematics.shank.length
        return Rows(
            np.array([a1, a2]),
            np.array([d1, d2]),
            np.array([Ls * np.cos(self.thK1), np.cos(self.thK2)]),
            np.array([Ls, 1.0]),
            ("w_t.v_s", "w_t.u_s"),
        )
