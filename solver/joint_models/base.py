"""The interface every knee joint model implements (METHOD Section 5).

A model contributes rows to the constrained least-squares problem the solver
solves; it never runs the optimisation itself. Rows come in four kinds, chosen
so the solver can keep the Hessian of the Lagrangian in its cheap Kronecker form:

- *bilinear* hard rows ``(alpha . X) . (delta . X) - target = 0`` over the eight
  3-vectors X of ``x = [Q_thigh, Q_shank]`` (hinge, contacts, ligaments): their
  Hessians are constant and exact;
- *linear* hard rows ``L x - target = 0`` (spherical joint);
- *general* hard rows with a Jacobian and no Hessian (coupling curves, which go
  through U(Q)): Gauss-Newton on their curvature;
- *soft* rows: residuals ``e`` with a weight matrix ``W`` adding ``1/2 e^T W e``
  to the objective (elastic knee, R2017 ligaments). The solver treats them as
  compliant constraints with compliance ``W^-1``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..kinematics import DOF_NAMES

#: Status of a DoF under a model.
FREE, IMPOSED, PENALISED = "free", "imposed", "penalised"


@dataclass
class Rows:
    """Hard constraint rows of one kind. ``scale`` turns a violation into metres or radians."""

    alpha: np.ndarray  # (k, 8) bilinear, or (k, 24) linear
    delta: np.ndarray | None  # (k, 8) bilinear, None for linear
    target: np.ndarray  # (k,)
    scale: np.ndarray  # (k,)
    names: tuple = ()

    @property
    def count(self):
        return len(self.target)

    @classmethod
    def empty(cls, width=8):
        return cls(np.zeros((0, width)), np.zeros((0, width)), np.zeros(0), np.ones(0))


class KneeModel:
    """Base class of the knee joint models.

    Attributes
    ----------
    code : str
        Short code used in results and on the command line.
    label : str
        Human-readable name.
    dof_status : tuple of str
        For each DoF of U (EF, AA, IER, LM, AP, PD): "free", "imposed" or "penalised".
    relative_dofs : int
        DoFs of the shank relative to the thigh left undetermined by the model's
        hard and soft terms (used to decide whether a frame can be solved).
    source : str
        Where the model comes from.
    """

    code = "base"
    label = "base"
    dof_status = (FREE,) * 6
    relative_dofs = 6
    source = ""
    n_runs = 1

    def calibrate(self, kinematics, x_calibration):
        """Return a copy with the model's constants measured in the calibration pose(s).

        Parameters
        ----------
        kinematics : KneeKinematics
        x_calibration : array (n, 24)
            Calibration pose(s); constants are averaged over them.
        """
        return self

    def bilinear_rows(self, kinematics) -> Rows:
        """Hard bilinear rows (constant once calibrated)."""
        return Rows.empty(8)

    def linear_rows(self, kinematics) -> Rows:
        """Hard linear rows (constant)."""
        return Rows(np.zeros((0, 24)), None, np.zeros(0), np.ones(0))

    def general_rows(self, kinematics, x, U=None, J=None):
        """Hard nonlinear rows: values (P, k) in SI units and Jacobian (P, k, 24), or None.

        Given U but no J, a model may return the values only (Jacobian None).
        """
        return None

    n_general = 0
    n_soft = 0
    #: Trust radius (m) of the solver's steps, if the model needs a tighter one.
    trust_radius = None

    def soft_rows(self, kinematics, x, run, U=None, J=None):
        """Soft rows: residuals (P, r), Jacobian (P, r, 24), compliance ``W^-1`` (P, r, r)
        and the soft energy ``1/2 e^T W e`` (P,).

        ``run`` (P,) says which parameter set each problem uses. Returns None if the
        model has no soft term.
        """
        return None

    def needs_kinematics(self):
        """Whether general or soft rows need U(x) and dU/dx (computed once by the solver)."""
        return False

    def start_kinematics(self, U):
        """Knee kinematics to start the solver from, given those of the marker-based start.

        Parameters
        ----------
        U : array (P, 6)
            Kinematics (deg, mm) of the marker-based start (a rigid fit per segment).

        Returns
        -------
        array (P, 6) or None
            The solver places the shank at these kinematics relative to the start's thigh;
            None (the default) keeps the marker-based start.
        """
        return None

    def imposed_dofs(self):
        """Names of the DoFs the model imposes (hard)."""
        return [n for n, s in zip(DOF_NAMES, self.dof_status) if s == IMPOSED]

    def describe(self):
        """One-line description for reports and the GUI."""
        return f"{self.label} ({self.code})"

    def __repr__(self):
        return f"<{type(self).__name__} {self.code}>"


def unit(i, width=8):
    """The i-th unit 8-vector (selects one of the eight 3-vectors of x)."""
    e = np.zeros(width)
    e[i] = 1.0
    return e


# Indices of the eight 3-vectors of x = [Q_thigh, Q_shank].
UT, RPT, RDT, WT, US, RPS, RDS, WS = range(8)
