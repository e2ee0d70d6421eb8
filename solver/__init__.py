"""KneeMKO computational core: trials, knee models, optimisation, kinematics (no Qt)."""

__version__ = "0.1.0"
