"""Synthetic trials: known-answer poses for tests and benchmarks (grown into the STA
generator and the demo by later work)."""

from .poses import SyntheticTrial, make_trial

__all__ = ["SyntheticTrial", "make_trial"]
