"""Trials: the Trial model and the readers of real data formats (METHOD Section 9)."""

from .trial import Provenance, ReferencePoses, Trial, TrialError, interpolate_to

__all__ = ["Provenance", "ReferencePoses", "Trial", "TrialError", "interpolate_to"]
