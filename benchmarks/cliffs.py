"""Cliffs of the solver (issue 12): a trial with near-coplanar clusters against one without,
before and after the rank certificate, side by side in one run.

A segment whose markers are nearly coplanar (det / (tr/4)^4 of its marker block below
1e-8, common for 4-marker shank clusters) is "weak": uniqueness rests on the
constraints, so every converged frame gets the KKT rank test, and Gauss-Newton steps
whose 8x8 block is near-singular fail the structured step's verification and take the
dense KKT solve. BEFORE sends all of those to the SVD (the certificate switched off,
which is exactly the old code path); AFTER certifies most of them by one batched
Cholesky and solves the dense steps by LU (solver/solve.py, ``_certified_nonsingular``).

Rows, per model: us/frame of the synthetic trial of ``kneemko bench`` (1000 frames, 2
mm noise) with its usual clusters and with the shank's 4 markers moved 0.5 mm from a
plane (det / (tr/4)^4 = 5e-9), median of 5 solves, and their ratio (goal <= 2); then
the same on the shared C3D trials with 3-marker (walk.c3d, Plug-in Gait) and
near-coplanar 4-marker clusters (Walking_Hybrid_1_1.c3d with its static), when present.
Frames that reach the SVD are counted (rank test at the solution + dense steps).

Times are CPU times of the process (the machine is shared). Usage:
``.venv/bin/python benchmarks/cliffs.py [--frames N] [--repeats R] [--models a,b]
[--synthetic-only]``
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

import solver.solve as S
from solver.joint_models import make_model
from solver.model import MultibodyModel
from solver.synthetic.poses import make_trial

MODELS = ("none", "spherical", "hinge", "parallel", "parallel_soft", "coupling", "elastic")
DATA = Path(__file__).resolve().parents[2] / "shared" / "data"


def near_coplanar(model, offset=5e-4):
    """``model`` with the shank's four markers in the plane n_x = 0.08 but one."""
    n = model.marker_local.copy()
    shank = np.flatnonzero(model.marker_segment == 1)
    n[shank, 0] = 0.08
    n[shank[-1], 0] += offset
    return MultibodyModel(model.kinematics, model.marker_names, model.marker_segment, n)


def block_ratio(mb):
    """det / (tr/4)^4 of the shank's marker block, all markers visible."""
    st = S._Structure(mb, make_model("none"))
    M = (np.ones((1, len(mb.marker_names))) @ st.amark_outer).reshape(8, 8)[4:, 4:]
    return float(np.linalg.det(M) / (np.trace(M) / 4) ** 4)


class Counter:
    """Frames reaching the SVD, and the switch that restores the old path."""

    def __init__(self):
        self.frames = 0
        self._kkt, self._svd, self._cert = S._kkt_singular, S._svd_solve, S._certified_nonsingular

        def kkt(G, *a):
            self.frames += G.shape[0]
            return self._kkt(G, *a)

        def svd(Ks, *a):
            self.frames += Ks.shape[0]
            return self._svd(Ks, *a)

        S._kkt_singular, S._svd_solve = kkt, svd

    def certificate(self, on):
        S._certified_nonsingular = self._cert if on else (
            lambda Ks: np.zeros(Ks.shape[0], bool))


def timed(counter, mb, joint, markers, repeats):
    """Median us/frame of solve(), frames sent to the SVD per solve, the result.

    CPU time of this process (BLAS runs on one thread), not wall time: on a shared,
    loaded machine it is what the other users' load disturbs least."""
    times = []
    for _ in range(repeats):
        counter.frames = 0
        t = time.process_time()
        res = S.solve(mb, joint, markers)
        times.append(time.process_time() - t)
    return float(np.median(times)) / markers.shape[0] * 1e6, counter.frames, res


def real_trials():
    """(name, prepared study, study) of the shared C3D trials with weak segments."""
    from solver.study.run import prepare
    from solver.study.study_file import Study

    c3d = DATA / "c3d"
    cases = [("walk.c3d (3-marker segments)", c3d / "kineticstoolkit" / "walk.c3d", {}),
             ("Walking_Hybrid_1_1.c3d (near-coplanar shank)",
              c3d / "c3d_org" / "Walking_Hybrid_1_1.c3d",
              {"static": str(c3d / "c3d_org" / "Standing_Hybrid_1.c3d")})]
    out = []
    for name, path, kw in cases:
        if path.exists():
            study = Study.for_trial(path, **kw)
            out.append((name, prepare(study), study))
        else:
            print(f"{name}: skipped, {path} not found")
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=1000)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--models", default=",".join(MODELS))
    ap.add_argument("--synthetic-only", action="store_true", help="skip the shared C3D trials")
    args = ap.parse_args(argv)
    models = args.models.split(",")
    counter = Counter()
    print(f"synthetic trial, {args.frames} frames, 2 mm noise; us/frame (median of "
          f"{args.repeats}), [frames sent to the SVD per solve]")
    print(f"{'model':<14} {'usual':>18} {'near-coplanar':>18} {'ratio':>6} | "
          f"{'usual':>18} {'near-coplanar':>18} {'ratio':>6}")
    print(f"{'':<14} {'BEFORE (SVD)':^45} | {'AFTER (certificate)':^45}")
    for code in models:
        tr = make_trial(code, args.frames, seed=3, noise_mm=2.0)
        mb = near_coplanar(tr.model)
        rng = np.random.default_rng(3)
        weak = mb.markers_from_x(tr.x_true) + rng.normal(0, 2e-3, tr.markers.shape)
        S.solve(tr.model, tr.joint, tr.markers[:8])  # imports and caches warm
        cells, results = [], {}
        for on in (False, True):
            counter.certificate(on)
            us0, n0, _ = timed(counter, tr.model, tr.joint, tr.markers, args.repeats)
            us1, n1, res = timed(counter, mb, tr.joint, weak, args.repeats)
            results[on] = res
            cells.append(f"{us0:9.1f} [{n0:5d}] {us1:9.1f} [{n1:5d}] {us1 / us0:6.2f}")
        same = (np.array_equal(results[False].status, results[True].status)
                and np.array_equal(results[False].iterations, results[True].iterations))
        dU = np.nanmax(np.abs(results[False].U - results[True].U))
        print(f"{code:<14} {cells[0]} | {cells[1]}   same status/iterations: {same}, "
              f"max |dU| {dU:.1e}")
    print(f"(shank block det/(tr/4)^4: usual {block_ratio(tr.model):.1e}, "
          f"near-coplanar {block_ratio(mb):.1e})")
    from solver.study.run import joint_for

    for name, p, study in ([] if args.synthetic_only else real_trials()):
        F = p.markers.shape[0]
        print(f"\n{name}, {F} frames: us/frame BEFORE -> AFTER [SVD frames per solve]")
        for code in models:
            joint = joint_for(study, code, p.model.kinematics, p.x_calibration, p.x_motion)
            row = []
            for on in (False, True):
                counter.certificate(on)
                us, n, _ = timed(counter, p.model, joint, p.markers, args.repeats)
                row.append((us, n))
            print(f"  {code:<14} {row[0][0]:8.1f} [{row[0][1]:5d}] -> {row[1][0]:8.1f} "
                  f"[{row[1][1]:5d}]   x{row[0][0] / row[1][0]:.1f} faster")
    counter.certificate(True)


if __name__ == "__main__":
    main()
