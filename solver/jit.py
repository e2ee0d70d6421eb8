"""Whether the solver's compiled kernels (numba) are used.

The kernels (:mod:`solver.kkt_kernel` with :mod:`solver.kkt_numba`,
:mod:`solver.rows_numba`, :mod:`solver.kinematics_numba`,
:mod:`solver.joint_models.curvature_numba`, :mod:`solver.joint_models.ligaments_numba`,
:mod:`solver.trial_start_kernel`, :mod:`solver.rank_kernel` with :mod:`solver.rank_numba`)
compute what the numpy code beside them computes, frame by frame in one compiled loop; the numpy code is
the reference the tests compare them with. ``KNEEMKO_JIT=0`` in the environment turns
them off (the numpy paths: slower, no numba import), e.g. to tell a kernel's fault from
the method's. numba is imported, and each kernel loaded from numba's on-disk cache
(compiled on the machine's first use), when a kernel is first called, never at import
of the solver.
"""

import importlib
import importlib.util
import os

#: Read by the solver at each call, so tests can switch it. Off without numba (a core
#: dependency, but an environment may lack it: the numpy paths then, never an error);
#: ``find_spec`` looks for it without importing it (0.3 s).
ENABLED = (os.environ.get("KNEEMKO_JIT", "1") != "0"
           and importlib.util.find_spec("numba") is not None)

_LOADED = {}


def kernel(module, name):
    """The compiled function ``name`` of ``solver.<module>``, imported on first use.

    A dictionary lookup afterwards: an import statement in a function costs about 10 us
    a call, which the solver's loop would pay several times an iteration."""
    f = _LOADED.get((module, name))
    if f is None:
        f = _LOADED[module, name] = getattr(importlib.import_module(f"solver.{module}"), name)
    return f


def warm_up():
    """Compile (on this machine's first use) or load every kernel the solver uses.

    Solves a few frames of each kind of problem (every knee model; a segment with three
    markers, whose frames take the rank test), so that each kernel is compiled for the
    argument types the solver really passes. The compiled code goes to numba's on-disk
    cache: ``.ci/install`` runs this (``python -m solver.jit``), so a user's first solve
    loads the kernels (about 0.8 s in a fresh process, once) instead of compiling them
    (10-20 s). Returns the seconds it took; does nothing when the kernels are off.
    """
    import time

    t = time.perf_counter()
    if not ENABLED:
        return 0.0
    import numpy as np

    from .joint_models import MODELS
    from .model import MultibodyModel
    from .solve import solve
    from .synthetic import make_trial

    for code in MODELS:
        trial = make_trial(code, 12, seed=1, noise_mm=1.0)
        solve(trial.model, trial.joint, trial.markers)
    # Three markers on the shank: its frames are "weak", the rank test runs.
    trial = make_trial("hinge", 12, seed=1, noise_mm=1.0)
    mb = trial.model
    keep = np.flatnonzero(mb.marker_segment == 0).tolist() + \
        np.flatnonzero(mb.marker_segment == 1)[:3].tolist()
    three = MultibodyModel(mb.kinematics, [mb.marker_names[i] for i in keep],
                           mb.marker_segment[keep], mb.marker_local[keep])
    solve(three, trial.joint, trial.markers[:, keep])
    return time.perf_counter() - t


if __name__ == "__main__":
    print(f"solver kernels ready ({warm_up():.1f} s)")
