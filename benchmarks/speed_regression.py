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


def compare(folder, tol=1e-6, repeats=3):
    folder = Path(folder)
    with open(folder / "cases.pkl", "rb") as f:
        cases = pickle.load(f)
    before = np.load(folder / "results.npz")
    bad = 0
    print(f"{'case':<44} {'same conv':>9} {'conv':>9} {'max|dU|':>9} {'it before':>9} "
          f"{'it after':>9} {'us/frame':>9}")
    for name, case in cases.items():
        res, t = run(case, repeats)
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
              f"{t / frames * 1e6:9.1f}{'' if ok else '   DIFFERS'}")
        if not same:
            print(f"    converged before only: {np.flatnonzero(c0 & ~c1)[:10]}, after only: "
                  f"{np.flatnonzero(c1 & ~c0)[:10]}")
    print(f"{len(cases) - bad}/{len(cases)} cases unchanged (tolerance {tol:g} deg/mm)")
    return bad


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("action", choices=("save", "compare"))
    ap.add_argument("folder")
    ap.add_argument("--tol", type=float, default=1e-6)
    ap.add_argument("--repeats", type=int, default=3)
    a = ap.parse_args(argv)
    if a.action == "save":
        save(a.folder)
        return 0
    return 1 if compare(a.folder, a.tol, a.repeats) else 0


if __name__ == "__main__":
    sys.exit(main())
