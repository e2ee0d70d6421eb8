"""The cold start of a solve (issue 12): the trial's marker start, old and new, side by side.

Two parts, each timing the old and the current code alternately in this one process (CPU
time of the process, BLAS on one thread: what other users' load disturbs least), medians of
``--repeats``:

1. the start alone, per trial: what a study's first solve pays and the others share (the
   cache's key, the marker fit, U of the start, the weak frames), the old solve.py's
   (``--before-solver``, numpy) against the current one's (compiled), and the lookup a
   warm solve pays;
2. solve() per trial and knee model, cold (the shared starts forgotten first, as
   ``kneemko bench`` times it) and warm, old and new: us/frame.

Usage::

    git show REV:solver/solve.py > /tmp/solve_before.py
    .venv/bin/python benchmarks/trial_start_speed.py /tmp/solve_before.py [--repeats 7]
        [--models hinge,none] [--no-solves]
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import speed_regression as sr  # noqa: E402  (the cases and the old solver's loader)

import solver.solve as S  # noqa: E402


def _start(mod, mb, markers, amark_outer, cold=True):
    """What one solve of ``mod`` pays for the trial's start: all of it when cold."""
    if cold:
        mod.clear_trial_starts()
    entry = mod._trial_start(mb, markers)
    entry.x, entry.U, entry.weak(amark_outer)


def _cpu(n, fn, *args):
    """CPU time (s) of one call of fn(*args), over n calls (the process clock ticks in
    1-10 ms steps)."""
    t = time.process_time()
    for _ in range(n):
        fn(*args)
    return (time.process_time() - t) / n


def _cold_solve(mod, mb, joint, markers):
    mod.clear_trial_starts()
    mod.solve(mb, joint, markers)


def time_starts(cases, old, repeats):
    """Per trial: (frames, old cold, new cold, old warm, new warm) start times in us."""
    rows = {}
    for name, (mb, joint, markers) in cases.items():
        trial = name.split(":")[0]
        if trial in rows:
            continue
        amo = S._Structure(mb, joint).amark_outer
        for mod in (old, S):  # compiled and cached before timing
            _start(mod, mb, markers, amo)
        ts = {k: [] for k in ("old", "new", "old_warm", "new_warm")}
        for _ in range(repeats):
            for key, mod in (("old", old), ("new", S)):
                ts[key].append(_cpu(20, _start, mod, mb, markers, amo))
                ts[key + "_warm"].append(_cpu(20, _start, mod, mb, markers, amo, False))
        rows[trial] = (markers.shape[0],) + tuple(float(np.median(ts[k])) * 1e6 for k in ts)
    return rows


def time_solves(cases, old, repeats, models):
    """Per case: (frames, old cold, old warm, new cold, new warm) solve() times in us."""
    rows = {}
    for name, (mb, joint, markers) in cases.items():
        if name.split(":")[1] not in models:
            continue
        ts = {k: [] for k in ("old", "old_warm", "new", "new_warm")}
        for mod in (old, S):
            mod.solve(mb, joint, markers)
        for _ in range(repeats):
            for key, mod in (("old", old), ("new", S)):
                ts[key].append(_cpu(2, _cold_solve, mod, mb, joint, markers))
                ts[key + "_warm"].append(_cpu(2, mod.solve, mb, joint, markers))
        rows[name] = (markers.shape[0],) + tuple(float(np.median(ts[k])) * 1e6 for k in ts)
    return rows


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("before_solver", help="the old solve.py (git show REV:solver/solve.py)")
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--models", default=",".join(sr.MODELS))
    ap.add_argument("--no-solves", action="store_true", help="the start alone")
    a = ap.parse_args(argv)
    S.pin_blas_threads()
    print(f"solver: {Path(S.__file__).parent}")
    old = sys.modules[sr.load_solver(a.before_solver).__module__]
    models = tuple(a.models.split(","))
    cases = sr.build_cases(models)
    print(f"load average before: {os.getloadavg()[0]:.2f} {os.getloadavg()[1]:.2f}")
    print("\nThe start alone (us; CPU time, median of "
          f"{a.repeats}): cold = what a study's first solve pays, warm = the lookup")
    print(f"{'trial':<34} {'frames':>6} {'old cold':>9} {'new cold':>9} {'ratio':>6} "
          f"{'us/fr old':>9} {'us/fr new':>9} {'old warm':>9} {'new warm':>9}")
    for trial, (F, oc, nc, ow, nw) in time_starts(cases, old, a.repeats).items():
        print(f"{trial:<34} {F:>6} {oc:9.0f} {nc:9.0f} {oc / nc:6.1f} {oc / F:9.2f} "
              f"{nc / F:9.2f} {ow:9.0f} {nw:9.0f}")
    if not a.no_solves:
        print(f"\nsolve() us/frame (CPU time, median of {a.repeats}): cold and warm, "
              "old and new")
        print(f"{'case':<40} {'old cold':>9} {'old warm':>9} {'diff':>6} {'new cold':>9} "
              f"{'new warm':>9} {'diff':>6}")
        rows = time_solves(cases, old, a.repeats, models)
        for name, (F, oc, ow, nc, nw) in rows.items():
            print(f"{name:<40} {oc / F:9.1f} {ow / F:9.1f} {(oc - ow) / F:6.1f} "
                  f"{nc / F:9.1f} {nw / F:9.1f} {(nc - nw) / F:6.1f}")
        print("\nISB trials, per model: median us/frame, old cold -> new cold "
              "(old warm, new warm)")
        for code in models:
            sel = [r for n, r in rows.items() if n.split(":")[1] == code
                   and n.split(":")[0].endswith((".mat", ".xml"))]
            if sel:
                med = [float(np.median([r[k] / r[0] for r in sel])) for k in range(1, 5)]
                print(f"  {code:<14} {med[0]:6.1f} -> {med[2]:6.1f}   ({med[1]:6.1f}, "
                      f"{med[3]:6.1f})")
    print(f"\nload average after: {os.getloadavg()[0]:.2f} {os.getloadavg()[1]:.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
