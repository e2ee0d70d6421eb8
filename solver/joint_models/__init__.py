"""The knee joint models of METHOD Section 5, one small class each behind one interface."""

from .base import FREE, IMPOSED, PENALISED, KneeModel, Rows
from .coupling import CouplingCurves, coupled_secondary
from .elastic import Elastic
from .hinge import Hinge
from .none import NoConstraint
from .parallel import KneeGeometry, ParallelMechanism, ParallelMechanismSoft
from .spherical import Spherical

#: Every model, by its code.
MODELS = {
    m.code: m
    for m in (NoConstraint, Spherical, Hinge, ParallelMechanism, ParallelMechanismSoft,
              CouplingCurves, Elastic)
}


def make_model(code, **params):
    """Instantiate a knee model from its code ("none", "spherical", "hinge", "parallel",
    "parallel_soft", "coupling", "elastic")."""
    try:
        cls = MODELS[code]
    except KeyError:
        raise ValueError(
            f"unknown knee model {code!r}; expected one of {', '.join(MODELS)}") from None
    return cls(**params)


__all__ = ["FREE", "IMPOSED", "PENALISED", "KneeModel", "Rows", "CouplingCurves", "Elastic",
           "Hinge", "NoConstraint", "ParallelMechanism", "ParallelMechanismSoft", "Spherical",
           "KneeGeometry", "MODELS", "make_model", "coupled_secondary"]
