"""Results unchanged by a solver speed-up (issue 12): save, then compare, U and converged masks.

``save DIR`` builds every case once (each shared ISB trial, walk.c3d and the synthetic
trial of ``kneemko bench``, for every knee model), pickles the inputs of each solve
(multi-body model, calibrated joint model, markers) to ``DIR/cases.pkl`` and saves the
solver's results (U, status, iterations) to ``DIR/results.npz``. ``compare DIR`` loads
the same inputs, solves them with the current code and prints, per case, whether the
same frames converge, the largest |dU| (deg, mm) over them, the mean iterations before
and after, and us/frame (median of ``--repeats``). Pickling the inputs keeps the
comparison about the solver alone: readers, conditioning and calibration may change
in the meantime without moving it.

Usage::

    .venv/bin/python benchmarks/speed_regression.py save /tmp/speedreg     # before
    .venv/bin/python benchmarks/speed_regression.py compare /tmp/speedreg  # after
    git show REV:solver/solve.py > /tmp/speedreg/solve_before.py
    .venv/bin/python benchmarks/speed_regression.py compare /tmp/speedreg \
        --before-solver /tmp/speedreg/solve_before.py     # and old/new times side by side

Exit code 1 when a case differs (other converged frames, or |dU| > ``--tol``).
"""

from __future__ import annotations

import argparse
import pickle
import sys
import time
from pathlib import Path

import numpy as np

from solver.solve import solve

MODELS = ("none", "spherical", "hinge", "parallel", "parallel_soft", "coupling", "elastic")
DATA = Path(__file__).resolve().parents[2] / "shared" / "data"


def build_cases(models=MODELS, synthetic_frames=1000):
    """{name: (mb, joint, markers)} for every trial x model."""
    from solver.bench import isb_trials
    from solver.study.run import elastic_weight, joint_for, prepare
    from solver.study.study_file import Study
    from solver.synthetic import make_trial

    cases = {}
    trials = isb_trials(DATA / "isb_sta") if (DATA / "isb_sta").is_dir() else []
    walk = DATA / "c3d" / "kineticstoolkit" / "walk.c3d"
    if walk.exists():
        trials.append(walk)
    for path in trials:
        study = Study.for_trial(path)
        p = prepare(study)
        w = None
        if study.settings["elastic"]["w"] == "auto":
            w = elastic_weight(study, p)[0]
        for code in models:
            joint = joint_for(study, code, p.model.kinematics, p.x_calibration, p.x_motion,
                              w=w)
            cases[f"{path.name}:{code}"] = (p.model, joint, p.markers)
    for code in models:
        tr = make_trial(code, synthetic_frames, seed=3, noise_mm=2.0)
        cases[f"synthetic:{code}"] = (tr.model, tr.joint, tr.markers)
    return cases


def run(case, repeats=1, options=None):
    """The result of solve() on a case and its median wall time (s)."""
    mb, joint, markers = case
    times, res = [], None
    for _ in range(repeats):
        t = time.perf_counter()
        res = solve(mb, joint, markers, options=options)
        times.append(time.perf_counter() - t)
    return res, float(np.median(times))


def save(folder):
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    cases = build_cases()
    with open(folder / "cases.pkl", "wb") as f:
        pickle.dump(cases, f)
    arrays = {}
    for name, case in cases.items():
        res, _ = run(case)
        arrays[f"{name}|U"] = res.U
        arrays[f"{name}|status"] = res.status
        arrays[f"{name}|iterations"] = res.iterations
    np.savez(folder / "results.npz", **arrays)
    print(f"saved {len(cases)} cases to {folder}")


def load_solver(path):
    """``solve`` of another version of solver/solve.py (e.g. the commit before a change,
    ``git show REV:solver/solve.py > FILE``), imported inside the package beside the current
    one so that both are timed in the same process."""
    import importlib.util

    spec = importlib.util.spec_from_file_location("solver._solve_before", path)
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod
    spec.loader.exec_module(mod)
    return mod.solve


def side_by_side(case, old_solve, repeats):
    """Median times (s) of the old and the current solve() on a case, interleaved, and
    the old solve's mean iterations (over the frames it worked on).

    CPU time of this process (BLAS runs on one thread), not wall time: on a shared,
    loaded machine it is what the other users' load disturbs least."""
    mb, joint, markers = case
    t_old, t_new = [], []
    it_old = 0.0
    for _ in range(repeats):
        for fn, ts in ((old_solve, t_old), (solve, t_new)):
            t = time.process_time()
            res = fn(mb, joint, markers)
            ts.append(time.process_time() - t)
            if fn is old_solve:
                worked = res.iterations > 0
                it_old = float(np.mean(res.iterations[worked])) if worked.any() else 0.0
    return float(np.median(t_old)), float(np.median(t_new)), it_old


def compare(folder, tol=1e-6, repeats=3, before_solver=None):
    folder = Path(folder)
    old_solve = load_solver(before_solver) if before_solver else None
    with open(folder / "cases.pkl", "rb") as f:
        cases = pickle.load(f)
    before = np.load(folder / "results.npz")
    bad, rows = 0, []
    print(f"{'case':<44} {'same conv':>9} {'conv':>9} {'max|dU|':>9} {'it before':>9} "
          f"{'it after':>9} {'us/frame':>9}" + (f" {'us before':>9} {'ratio':>6} {'it old':>6}"
                                                if old_solve else ""))
    for name, case in cases.items():
        res, t = run(case, 1 if old_solve else repeats)
        t_old = it_old = None
        if old_solve:
            t_old, t, it_old = side_by_side(case, old_solve, repeats)
        U0, s0, it0 = (before[f"{name}|{k}"] for k in ("U", "status", "iterations"))
        c0, c1 = s0 == 0, res.status == 0
        same = bool(np.array_equal(c0, c1))
        both = c0 & c1
        dU = float(np.max(np.abs(res.U[both] - U0[both]))) if both.any() else 0.0
        worked0, worked1 = it0 > 0, res.iterations > 0
        ok = same and dU <= tol
        bad += not ok
        frames = case[2].shape[0]
        print(f"{name:<44} {str(same):>9} {int(c1.sum()):>4}/{c1.size:<4} {dU:9.1e} "
              f"{np.mean(it0[worked0]) if worked0.any() else 0:9.2f} "
              f"{np.mean(res.iterations[worked1]) if worked1.any() else 0:9.2f} "
              f"{t / frames * 1e6:9.1f}"
              + (f" {t_old / frames * 1e6:9.1f} {t_old / t:6.2f} {it_old:6.2f}" if old_solve
                 else "")
              + ("" if ok else "   DIFFERS"))
        if not same:
            print(f"    converged before only: {np.flatnonzero(c0 & ~c1)[:10]}, after only: "
                  f"{np.flatnonzero(c1 & ~c0)[:10]}")
        # Iterations before: the old solver's when it was timed, else the saved results'.
        it_before = it_old if it_old is not None else (np.mean(it0[worked0]) if worked0.any()
                                                       else 0.0)
        rows.append((name, t / frames * 1e6, None if t_old is None else t_old / frames * 1e6,
                     it_before, np.mean(res.iterations[worked1]) if worked1.any() else 0.0))
    print(f"{len(cases) - bad}/{len(cases)} cases unchanged (tolerance {tol:g} deg/mm)")
    summary(rows)
    return bad


def summary(rows):
    """Per model over the ISB trials (.mat/.xml cases): median us/frame, worst trial over
    the median, mean iterations; before and after when both were timed (then the
    iterations before are the old solver's); then walk.c3d and the synthetic trial."""
    print(f"\nISB trials, per model: median us/frame [worst/median] iterations, "
          f"{'before -> ' if rows and rows[0][2] is not None else ''}after")
    for code in MODELS:
        sel = [r for r in rows if r[0].split(":")[1] == code
               and r[0].split(":")[0].endswith((".mat", ".xml"))]
        if not sel:
            continue
        cells = []
        for col, itcol in ((2, 3), (1, 4)):
            us = np.array([r[col] for r in sel if r[col] is not None])
            if us.size:
                med = float(np.median(us))
                its = np.mean([r[itcol] for r in sel])
                cells.append(f"{med:7.1f} [x{us.max() / med:.2f}] {its:5.2f}")
        print(f"  {code:<14} " + "  ->  ".join(cells))
    for trial in ("walk.c3d", "synthetic"):
        sel = [r for r in rows if r[0].split(":")[0] == trial]
        if not sel:
            continue
        print(f"\n{trial}, per model: us/frame iterations, "
              f"{'before -> ' if sel[0][2] is not None else ''}after")
        for r in sel:
            cells = [f"{r[col]:7.1f} {r[itcol]:5.2f}" for col, itcol in ((2, 3), (1, 4))
                     if r[col] is not None]
            print(f"  {r[0].split(':')[1]:<14} " + "  ->  ".join(cells))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("action", choices=("save", "compare"))
    ap.add_argument("folder")
    ap.add_argument("--tol", type=float, default=1e-6)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--before-solver", help="another solve.py, timed side by side")
    a = ap.parse_args(argv)
    if a.action == "save":
        save(a.folder)
        return 0
    return 1 if compare(a.folder, a.tol, a.repeats, a.before_solver) else 0


if __name__ == "__main__":
    sys.exit(main())
