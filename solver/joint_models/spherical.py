"""Spherical knee: thigh D and shank P coincide (METHOD Section 5, model S)."""

import numpy as np

from .base import FREE, IMPOSED, RDT, RPS, KneeModel, Rows


class Spherical(KneeModel):
    """Model S: ``rD_thigh - rP_shank = 0`` (3 linear equations); displacements are zero."""

    code = "spherical"
    label = "Spherical"
    dof_status = (FREE, FREE, FREE, IMPOSED, IMPOSED, IMPOSED)
    relative_dofs = 3
    source = "Duprey, Cheze, Dumas 2010 (J Biomech 43:2858); R2016; R2017."

    def linear_rows(self, kinematics):
        L = np.zeros((3, 24))
        for d in range(3):
            L[d, 3 * RDT + d] = 1.0
            L[d, 3 * RPS + d] = -1.0
        return Rows(L, None, np.zeros(3), np.ones(3), ("knee x", "knee y", "knee z"))
