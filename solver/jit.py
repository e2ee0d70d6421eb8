"""Whether the solver's compiled kernels (numba) are used.

The kernels (:mod:`solver.kkt_kernel`, :mod:`solver.kinematics_numba`) compute what the
numpy code beside them computes, frame by frame in one compiled loop; the numpy code is
the reference the tests compare them with. ``KNEEMKO_JIT=0`` in the environment turns
them off (the numpy paths: slower, no numba import), e.g. to tell a kernel's fault from
the method's. numba is imported, and each kernel loaded from numba's on-disk cache
(compiled on the machine's first use), when a kernel is first called, never at import
of the solver.
"""

import os

#: Read by the solver at each call, so tests can switch it.
ENABLED = os.environ.get("KNEEMKO_JIT", "1") != "0"
