"""A saved copy of the whole solver package and the current one, side by side (issue 12).

``speed_regression.py compare --before-solver`` swaps solve.py alone; a change that also
touches the joint models (their curvature hooks) or the kinematics then times the old
solve.py with the new models. This loads a copy of the whole ``solver/`` folder (taken
before the change: ``cp -r solver /tmp/solver_before/``) as a package of its own, gives
each case's joint model the class of the same name from that copy, and times both on
the cases saved by ``speed_regression.py save`` (CPU time, interleaved, median of the
repeats; each solve of the current package on a trial it has not solved since the cache
was cleared, cold, and again, warm: the marker start is shared by a trial's solves).

Usage::

    cp -r solver /tmp/solver_before/                                   # before
    .venv/bin/python benchmarks/speed_regression.py save /tmp/speedreg  # before
    .venv/bin/python benchmarks/solver_side_by_side.py /tmp/speedreg /tmp/solver_before/solver

Prints per ISB case and per model (median over the ISB trials): us/frame before, cold and
warm after, mean iterations before and after, whether the same frames converge and the
largest |dU| (deg, mm) against the saved results; exit code 1 if a case differs.
"""

from __future__ import annotations

import argparse
import copy
import importlib.util
import os
import pickle
import sys
import time
from pathlib import Path

import numpy as np

import solver.solve as current

MODELS = ("none", "spherical", "hinge", "parallel", "parallel_soft", "coupling", "elastic")


def load_package(folder, name="solver_before"):
    """The solver package in ``folder`` imported as ``name`` (its own modules throughout)."""
    folder = Path(folder)
    spec = importlib.util.spec_from_file_location(
        name, folder / "__init__.py", submodule_search_locations=[str(folder)])
    pkg = importlib.util.module_from_spec(spec)
    sys.modules[name] = pkg
    spec.loader.exec_module(pkg)
    return (importlib.import_module(f"{name}.solve"),
            importlib.import_module(f"{name}.joint_models"))


def as_old(joint, old_models):
    """A copy of a joint model whose class is the old package's class of the same name."""
    cls = getattr(old_models, type(joint).__name__, None)
    if cls is None:
        return joint
    j = copy.copy(joint)
    j.__class__ = cls
    return j


def clear_caches():
    """Forget what the current solver shares between solves of a trial."""
    for name in ("_STARTS",):
        cache = getattr(current, name, None)
        if cache is not None:
            cache.clear()


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("cases", help="folder written by speed_regression.py save")
    ap.add_argument("before", help="a copy of the solver/ folder")
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--tol", type=float, default=1e-6)
    ap.add_argument("--all", action="store_true", help="also walk.c3d and the synthetic trial")
    a = ap.parse_args(argv)
    old_solve, old_models = load_package(a.before)
    with open(Path(a.cases) / "cases.pkl", "rb") as f:
        cases = pickle.load(f)
    saved = np.load(Path(a.cases) / "results.npz")
    print(f"load average {os.getloadavg()[0]:.1f}; CPU time, median of {a.repeats}")
    print(f"{'case':<44} {'before':>7} {'cold':>7} {'warm':>7} {'it before':>9} "
          f"{'it after':>8} {'same':>5} {'max|dU|':>8}")
    rows, bad = [], 0
    for name, (mb, joint, markers) in cases.items():
        trial, code = name.split(":")
        if not (a.all or trial.endswith((".mat", ".xml"))):
            continue
        oj = as_old(joint, old_models)
        t_old, t_cold, t_warm = [], [], []
        for _ in range(a.repeats):
            t = time.process_time()
            ro = old_solve.solve(mb, oj, markers)
            t_old.append(time.process_time() - t)
            clear_caches()
            t = time.process_time()
            current.solve(mb, joint, markers)
            t_cold.append(time.process_time() - t)
            t = time.process_time()
            rn = current.solve(mb, joint, markers)
            t_warm.append(time.process_time() - t)
        c0, c1 = saved[f"{name}|status"] == 0, rn.status == 0
        same = bool(np.array_equal(c0, c1))
        both = c0 & c1
        dU = float(np.max(np.abs(rn.U[both] - saved[f"{name}|U"][both]))) if both.any() else 0.0
        bad += not (same and dU <= a.tol)
        F = markers.shape[0]
        us = [np.median(t) / F * 1e6 for t in (t_old, t_cold, t_warm)]
        its = [r.iterations[r.iterations > 0].mean() for r in (ro, rn)]
        rows.append((trial, code, *us, *its))
        print(f"{name:<44} {us[0]:7.1f} {us[1]:7.1f} {us[2]:7.1f} {its[0]:9.2f} {its[1]:8.2f} "
              f"{str(same):>5} {dU:8.1e}")
    print(f"\nISB trials, per model: median us/frame before -> cold, warm (worst/median of "
          f"warm); mean iterations before -> after (load average {os.getloadavg()[0]:.1f})")
    for code in MODELS:
        sel = [r for r in rows if r[1] == code and r[0].endswith((".mat", ".xml"))]
        if not sel:
            continue
        b, c, w = (np.median([r[k] for r in sel]) for k in (2, 3, 4))
        worst = max(r[4] for r in sel) / w
        print(f"  {code:<14} {b:7.1f} -> {c:7.1f}, {w:7.1f} [x{worst:.2f}]   "
              f"x{b / c:.2f} cold, x{b / w:.2f} warm   it {np.mean([r[5] for r in sel]):.2f}"
              f" -> {np.mean([r[6] for r in sel]):.2f}")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
