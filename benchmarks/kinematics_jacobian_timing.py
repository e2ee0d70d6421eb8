"""``KneeKinematics.U_and_jacobian`` before and after issue 12, side by side (CPU time).

The former code is the reference kept in ``tests/test_kinematics_jacobian.py``. Prints, for
a right and a left knee with an alignment and P non-rigid poses, the median CPU time per
call (us) of the former and current code, their ratio, and their largest difference
relative to each Jacobian row's largest entry. BLAS on one thread, as in the solver.

Usage::

    .venv/bin/python benchmarks/kinematics_jacobian_timing.py [--sizes 120 1000]
"""

from __future__ import annotations

import argparse
import functools
import os
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from solver import solve  # noqa: E402, F401  (pins BLAS to one thread)
from tests.test_kinematics_jacobian import poses, reference_U_and_jacobian  # noqa: E402


def cpu_us(fn, x, repeats=7):
    """Median CPU time (us) of one call, over ``repeats`` batches of about 0.2 s."""
    fn(x)
    t = time.process_time()
    fn(x)
    n = max(10, int(0.2 / max(time.process_time() - t, 1e-6)))
    times = []
    for _ in range(repeats):
        t = time.process_time()
        for _ in range(n):
            fn(x)
        times.append((time.process_time() - t) / n * 1e6)
    return float(np.median(times))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[120, 1000])
    args = ap.parse_args(argv)
    print(f"load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores")
    print(f"{'side':5s} {'P':>5s} {'former us':>10s} {'now us':>8s} {'ratio':>6s} {'rel diff':>9s}")
    for side in ("right", "left"):
        for P in args.sizes:
            kin, x = poses(side, P, P, 0.01)
            U0, J0 = reference_U_and_jacobian(kin, x)
            U1, J1 = kin.U_and_jacobian(x)
            diff = max(np.max(np.abs(U1 - U0) / np.maximum(np.abs(U0), 1e-300)),
                       np.max(np.abs(J1 - J0) / np.max(np.abs(J0), -1, keepdims=True)))
            old = cpu_us(functools.partial(reference_U_and_jacobian, kin), x)
            new = cpu_us(kin.U_and_jacobian, x)
            print(f"{side:5s} {P:5d} {old:10.1f} {new:8.1f} {old / new:6.2f} {diff:9.2g}")
    print(f"load average {os.getloadavg()[0]:.2f}")


if __name__ == "__main__":
    main()
