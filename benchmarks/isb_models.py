"""Before/after table of the seven knee models on the shared ISB trials (issue 10).

BEFORE is the behaviour of earlier versions: coupling curves at Walker's absolute
values, the parallel mechanisms calibrated at the trial-mean pose ("mean"). AFTER:
coupling curves through the calibration pose, parallel mechanisms calibrated by "range"
on the reference poses (the motion poses ``prepare`` keeps) whose assembly path spans
the trial's flexion range (METHOD Sections 5, 10). The other models are the same in
both. Per trial and model: converged frames (of the frames with marker data) and bias /
RMSE of each DoF against the reference (deg, mm, angle differences wrapped to
(-180, 180]) over the frames each model solved; for the parallel mechanisms also the
"range" calibration on the poses of a marker-only solve (model None) instead of the
reference (N), each scored again on the frames BEFORE solved (a, n: issue 10's
criterion), and the calibration times.

Usage: ``.venv/bin/python benchmarks/isb_models.py [DATA_FOLDER]`` (default
../shared/data/isb_sta beside the checkout).
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np

from solver.joint_models import make_model
from solver.kinematics import DOF_NAMES
from solver.solve import solve
from solver.study.run import joint_for, prepare
from solver.study.study_file import ALL_MODELS, Study

DEFAULT = Path(__file__).resolve().parents[2] / "shared" / "data" / "isb_sta"


def wrap(d):
    """Angle differences (deg) wrapped to (-180, 180]."""
    return -((-d + 180.0) % 360.0 - 180.0)


def joints(study, p, code):
    """(before, after) calibrated joint models; the same object where nothing changed."""
    kin, x_cal = p.model.kinematics, p.x_calibration
    if code == "coupling":
        return (make_model(code, mode="absolute").calibrate(kin, x_cal),
                make_model(code, mode="calibrated").calibrate(kin, x_cal))
    if code in ("parallel", "parallel_soft"):
        scale = float(study.settings["parallel"]["scale"])
        ok = np.all(np.isfinite(p.U_reference), axis=1)
        poses = kin.pose_at(p.U_reference[ok])
        return (make_model(code, scale=scale, calibration="mean").calibrate(kin, x_cal),
                make_model(code, scale=scale, calibration="range", poses=poses)
                .calibrate(kin, x_cal))
    j = joint_for(study, code, kin, x_cal)
    return j, j


def marker_only_poses(p):
    """Poses of a marker-only solve (model None), on the frames it converged."""
    res = solve(p.model, make_model("none"), p.markers)
    return res.x[res.converged]


def timed_range(study, p, code, poses):
    """The "range" calibration on ``poses``, and its time (s) without the shared cache."""
    from solver.joint_models import parallel

    parallel._SHARED.clear()
    t0 = time.perf_counter()
    j = make_model(code, scale=float(study.settings["parallel"]["scale"]),
                   calibration="range", poses=poses).calibrate(p.model.kinematics,
                                                               p.x_calibration)
    return j, time.perf_counter() - t0


def scores(p, joint, frames=None):
    """Converged count, frames with data, bias (6,), RMSE (6,) on the converged frames (or
    on those of them in ``frames``), and the converged frames."""
    res = solve(p.model, joint, p.markers)
    U = p.to_compare(res.U)
    ok = res.converged & np.all(np.isfinite(U), axis=1) & np.all(
        np.isfinite(p.U_reference), axis=1)
    used = ok if frames is None else ok & frames
    e = U[used] - p.U_reference[used]
    e[:, :3] = wrap(e[:, :3])
    data = int(np.sum(np.any(np.isfinite(p.markers).all(-1), axis=1)))
    return (int(res.converged.sum()), data, e.mean(axis=0), np.sqrt(np.mean(e**2, axis=0)),
            ok)


def main(folder=DEFAULT):
    files = sorted(Path(folder).glob("*.mat"))
    if not files:
        sys.exit(f"no ISB .mat trials in {folder}")
    head = " ".join(f"{n:>17}" for n in DOF_NAMES)
    print("bias / RMSE per DoF (deg, mm) vs the reference, on each model's converged frames;")
    print("B = before (coupling absolute, parallel trial-mean), A = after; a = after on the "
          "frames B solved; N (n) = parallel range calibration on marker-only poses (on the "
          "frames B solved); conv = converged / frames with marker data")
    for f in files:
        t0 = time.perf_counter()
        study = Study.for_trial(f)
        p = prepare(study)
        print(f"\n{f.stem.replace('dataSample_', '')} ({p.model.kinematics.side} knee, "
              f"reference flexion {-np.nanmax(p.U_reference[:, 0]):.0f}.."
              f"{-np.nanmin(p.U_reference[:, 0]):.0f} deg)")
        print(f"{'model':<14}   {'conv':>7} {head}")
        x_none = marker_only_poses(p)
        for code in ALL_MODELS:
            before, after = joints(study, p, code)
            rows = [("B", scores(p, before))]
            rows.append(("A", rows[0][1] if after is before else scores(p, after)))
            if after is not before and not np.array_equal(rows[0][1][4], rows[1][1][4]):
                # After, scored on the frames that converged before (issue 10's criterion).
                rows.append(("a", scores(p, after, frames=rows[0][1][4])))
            times = ""
            if code in ("parallel", "parallel_soft"):
                ref, t_ref = timed_range(study, p, code, after.poses)
                none, t_none = timed_range(study, p, code, x_none)
                rows.append(("N", scores(p, none)))
                rows.append(("n", scores(p, none, frames=rows[0][1][4])))
                times = (f"; range calibration {t_ref:.2f} s (reference poses), {t_none:.2f} s "
                         f"(marker-only poses: flexion {-none.calibration_U[0]:.1f} deg)")
            for tag, (n, data, bias, rmse, _) in rows:
                cells = " ".join(f"{b:+7.1f} / {r:6.1f}  " for b, r in zip(bias, rmse))
                print(f"{code:<14} {tag} {n:>3}/{data:<3} {cells}")
            if after is not before and hasattr(after, "calibration_U") \
                    and after.calibration_U is not None:
                print(f"{'':<14}   calibration pose B flexion {-before.calibration_U[0]:.1f} "
                      f"deg, path {-before.flexion_range[1]:.0f}..{-before.flexion_range[0]:.0f}"
                      f"; A flexion {-after.calibration_U[0]:.1f} deg, path "
                      f"{-after.flexion_range[1]:.0f}..{-after.flexion_range[0]:.0f} deg flexion"
                      f"{times}")
        print(f"({time.perf_counter() - t0:.1f} s)")


if __name__ == "__main__":
    main(*sys.argv[1:2])
