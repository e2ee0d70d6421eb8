"""Whether the solver's compiled kernels (numba) are used.

The kernels (:mod:`solver.kkt_kernel`, :mod:`solver.kinematics_numba`) compute what the
numpy code beside them computes, frame by frame in one compiled loop; the numpy code is
the reference the tests compare them with. ``KNEEMKO_JIT=0`` in the environment turns
them off (the numpy paths: slower, no numba import), e.g. to tell a kernel's fault from
the method's. numba is imported, and each kernel loaded from numba's on-disk cache
(compiled on the machine's first use), when a kernel is first called, never at import
of the solver.
"""

import importlib
import os

#: Read by the solver at each call, so tests can switch it.
ENABLED = os.environ.get("KNEEMKO_JIT", "1") != "0"

_LOADED = {}


def kernel(module, name):
    """The compiled function ``name`` of ``solver.<module>``, imported on first use.

    A dictionary lookup afterwards: an import statement in a function costs about 10 us
    a call, which the solver's loop would pay several times an iteration."""
    f = _LOADED.get((module, name))
    if f is None:
        f = _LOADED[module, name] = getattr(importlib.import_module(f"solver.{module}"), name)
    return f
