"""No knee constraint: each segment is fitted to its own markers (single-body optimisation)."""

from .base import FREE, KneeModel


class NoConstraint(KneeModel):
    """Model N: no joint constraint (R2016, R2017)."""

    code = "none"
    label = "No constraint"
    dof_status = (FREE,) * 6
    relative_dofs = 6
    source = "Single-body optimisation; baseline of R2016 and R2017."
