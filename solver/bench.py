"""``kneemko bench``: solver speed measured side by side with a per-frame SLSQP baseline.

For each knee model, a 1000-frame synthetic trial (2 mm marker noise) is solved by
the batched solver (median of 5 runs, wall time / frames) and 50 of its frames by
scipy's SLSQP one frame at a time (same tolerance; time per frame extrapolated).
Both run in the same process, one after the other, so their ratio is meaningful
on a noisy machine even when the absolute times are not.

The same run times every model on each shared ISB trial (``../shared/data/isb_sta``
beside the checkout; the OTTAWA walking trial, stored as .mat and .xml, counted once):
the median wall time of ``solve()`` over the repeats divided by the frames, with the
joint model's calibration timed apart, as a study runs them.
"""

from __future__ import annotations

import json
import platform
import time

import numpy as np

from .joint_models import MODELS
from .solve import solve
from .synthetic import make_trial

GOAL_US_PER_FRAME = 50.0
GOAL_SPEEDUP = 100.0
#: Issue 12's goal on real trials: per model, the median over the ISB trials <= 50
#: us/frame and the worst trial within 3x that median.
GOAL_REAL_WORST_RATIO = 3.0


def _median_time(fn, repeats):
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return float(np.median(times))


def bench_model(code, n_frames=1000, n_baseline=50, repeats=5, seed=3):
    """Time one model; returns a dict of measurements."""
    from .reference_solution import solve_frame_slsqp

    trial = make_trial(code, n_frames, seed=seed, noise_mm=2.0)
    solve(trial.model, trial.joint, trial.markers[:8])  # warm caches and imports
    res = None

    def run():
        nonlocal res
        res = solve(trial.model, trial.joint, trial.markers)

    t_batch = _median_time(run, repeats)
    from .solve import initial_guess

    x0 = initial_guess(trial.model, trial.markers[:n_baseline])
    t = time.perf_counter()
    for f in range(n_baseline):
        solve_frame_slsqp(trial.model, trial.joint, trial.markers[f], x0[f])
    t_base = (time.perf_counter() - t) / n_baseline
    us = t_batch / n_frames * 1e6
    return {
        "model": code,
        "frames": n_frames,
        "us_per_frame": us,
        "slsqp_us_per_frame": t_base * 1e6,
        "speedup": t_base * 1e6 / us,
        "converged": int(np.sum(res.converged)),
        "mean_iterations": float(np.mean(res.iterations)),
        "meets_goal": bool(us <= GOAL_US_PER_FRAME and t_base * 1e6 / us >= GOAL_SPEEDUP),
    }


def _shared_data():
    from pathlib import Path

    return Path(__file__).resolve().parents[2] / "shared" / "data"


def isb_trials(folder=None):
    """The shared ISB trials, one file per trial: a trial stored as both .mat and .xml
    (OTTAWA walking) is counted once, the .mat kept."""
    folder = folder or _shared_data() / "isb_sta"
    by_stem = {}
    for f in sorted(folder.glob("*")):
        if f.suffix.lower() in (".mat", ".xml") and f.is_file():
            keep = by_stem.get(f.stem)
            if keep is None or (keep.suffix.lower() == ".xml" and f.suffix.lower() == ".mat"):
                by_stem[f.stem] = f
    return [by_stem[k] for k in sorted(by_stem)]


def bench_real(models, repeats=5, folder=None):
    """Every model on every shared ISB trial.

    Returns
    -------
    rows : list of dict
        {"model", "trial", "frames", "us_per_frame", "calibration_ms", "iterations",
        "converged_share", "us_per_frame_warm"}: us_per_frame is the median wall time of
        ``solve()`` over ``repeats`` divided by the trial's frames, each solve computing
        the trial's marker start itself (cold: a study's first model); us_per_frame_warm
        the same with the start shared (the study's other models, a re-solve);
        calibration_ms the joint model's calibration as a study does it (the parallel
        models share one assembly path, so parallel_soft after parallel reuses it);
        iterations the mean Newton iterations of
        the frames the solver worked on; converged_share the converged frames over the
        frames with marker data.
    note : str or None
        Why there are no rows (no shared data).
    """
    from .solve import NO_DATA, clear_trial_starts
    from .study.run import elastic_weight, joint_for, prepare
    from .study.study_file import Study

    folder = folder or _shared_data() / "isb_sta"
    trials = isb_trials(folder) if folder.is_dir() else []
    if not trials:
        return [], f"real trials skipped: no ISB trial in {folder}"
    rows = []
    for path in trials:
        study = Study.for_trial(path)
        p = prepare(study)
        kin, F = p.model.kinematics, int(p.markers.shape[0])
        w = None
        if "elastic" in models and study.settings["elastic"]["w"] == "auto":
            w = elastic_weight(study, p)[0]  # a solve of its own: not the calibration
        for code in models:
            t = time.perf_counter()
            joint = joint_for(study, code, kin, p.x_calibration, p.x_motion, w=w)
            t_cal = time.perf_counter() - t
            # Cold: every timed solve computes the trial's start itself, as a study's
            # first model does (solve() shares it between the models of one trial);
            # warm: what the study's other models and a re-solve after an edit pay.
            times, warm = [], []
            for _ in range(repeats):
                clear_trial_starts()
                t = time.perf_counter()
                res = solve(p.model, joint, p.markers)
                times.append(time.perf_counter() - t)
                t = time.perf_counter()
                solve(p.model, joint, p.markers)
                warm.append(time.perf_counter() - t)
            t_solve, t_warm = float(np.median(times)), float(np.median(warm))
            worked = res.iterations > 0
            with_data = res.status != NO_DATA
            rows.append({
                "model": code, "trial": path.name, "frames": F,
                "us_per_frame": t_solve / F * 1e6, "us_per_frame_warm": t_warm / F * 1e6,
                "calibration_ms": t_cal * 1e3,
                "iterations": float(np.mean(res.iterations[worked])) if worked.any() else 0.0,
                "converged_share": float(np.sum(res.converged) / max(int(with_data.sum()), 1)),
            })
    return rows, None


def real_summary(rows):
    """Per model: the median us/frame over the trials and the worst trial's ratio to it."""
    out = {}
    for code in dict.fromkeys(r["model"] for r in rows):
        us = np.array([r["us_per_frame"] for r in rows if r["model"] == code])
        med = float(np.median(us))
        out[code] = {"median_us_per_frame": med, "worst_ratio": float(us.max() / med),
                     "meets_goal": bool(med <= GOAL_US_PER_FRAME
                                        and us.max() <= GOAL_REAL_WORST_RATIO * med)}
    return out


def bench_study(path=None):
    """Wall times of the 6-model study and of 511 sensitivity runs on a real trial.

    Uses ../shared/data/isb_sta/dataSample_NTU_stepUp.mat (145 frames); returns None
    with a message when it is absent.
    """
    from .study.run import joint_for, prepare, run_study
    from .study.sensitivity import SensitivitySettings, run_sensitivity
    from .study.study_file import Study

    path = path or _shared_data() / "isb_sta" / "dataSample_NTU_stepUp.mat"
    if not path.exists():
        return {"skipped": f"{path} not found"}
    study = Study.for_trial(path)
    p = prepare(study)
    t = time.perf_counter()
    res = run_study(study, prepared=p)
    t_study = time.perf_counter() - t
    nominal = joint_for(study, "elastic", p.model.kinematics, p.x_calibration)
    t = time.perf_counter()
    sens = run_sensitivity(p.model, nominal, p.markers, SensitivitySettings(),
                           x_nominal=res.runs["elastic"].result.x)
    t_sens = time.perf_counter() - t
    return {"trial": path.name, "frames": int(p.markers.shape[0]),
            "study_models": len(res.runs), "study_s": t_study,
            "sensitivity_runs": int(sens.U_runs.shape[0]), "sensitivity_s": t_sens,
            "sensitivity_converged_share": sens.converged_share,
            "sensitivity_goal_s": 10.0, "sensitivity_meets_goal": bool(t_sens < 10.0)}


def bench_gui(load=0):
    """GUI timings from ``python -m app.bench_gui`` in a fresh, headless process; ``load``
    busy processes run beside it (``--load``: issue 12's "loaded 2-core machine")."""
    import os
    import subprocess
    import sys

    env = dict(os.environ)
    if not env.get("DISPLAY"):
        env.setdefault("QT_QPA_PLATFORM", "offscreen")
    cmd = [sys.executable, "-m", "app.bench_gui"] + (["--load", str(load)] if load else [])
    proc = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=1200)
    lines = [ln for ln in proc.stdout.splitlines() if ln.startswith("{")]
    if proc.returncode != 0 or not lines:
        return {"skipped": f"GUI bench failed: {proc.stderr.strip()[-300:]}"}
    return json.loads(lines[-1])


def run_bench(models=None, as_json=False, out=print, frames=1000, baseline_frames=50,
              repeats=5, study=True, gui=True, real=True, gui_load=0):
    """Run the benchmark and print a table (or one JSON object).

    ``real``: also time every model on the shared ISB trials (:func:`bench_real`; the
    JSON's top-level list "real", with a per-model "real_summary"). ``gui_load``: busy
    processes beside the GUI timings (:func:`bench_gui`).
    """
    models = list(models or MODELS)
    rows = []
    for code in models:
        rows.append(bench_model(code, frames, baseline_frames, repeats))
        if not as_json:
            r = rows[-1]
            out(f"{r['model']:<14} {r['us_per_frame']:8.1f} us/frame   SLSQP "
                f"{r['slsqp_us_per_frame']:9.0f} us/frame   x{r['speedup']:7.0f}   "
                f"converged {r['converged']}/{r['frames']}  iterations "
                f"{r['mean_iterations']:.2f}  {'ok' if r['meets_goal'] else 'MISSES GOAL'}")
    result = {
        "machine": {"python": platform.python_version(), "processor": platform.machine(),
                    "numpy": np.__version__},
        "goal": {"us_per_frame": GOAL_US_PER_FRAME, "speedup": GOAL_SPEEDUP},
        "solver": rows,
    }
    if real:
        rrows, note = bench_real(models, repeats)
        result["real"] = rrows
        result["real_summary"] = real_summary(rrows) if rrows else {}
        if note:
            result["real_note"] = note
        if not as_json:
            if note:
                out(note)
            for r in rrows:
                out(f"{r['trial']:<32} {r['model']:<14} {r['frames']:5d} frames "
                    f"{r['us_per_frame']:8.1f} us/frame (warm {r['us_per_frame_warm']:6.1f})"
                    f"   calibration "
                    f"{r['calibration_ms']:7.1f} ms   iterations {r['iterations']:5.2f}   "
                    f"converged {100 * r['converged_share']:5.1f}%")
            for code, sm in result["real_summary"].items():
                out(f"real trials, {code:<14} median {sm['median_us_per_frame']:7.1f} us/frame, "
                    f"worst trial x{sm['worst_ratio']:.2f} the median (goal <= "
                    f"{GOAL_US_PER_FRAME:.0f} and x{GOAL_REAL_WORST_RATIO:.0f}: "
                    f"{'ok' if sm['meets_goal'] else 'MISSES GOAL'})")
    if study:
        st = bench_study()
        result["study"] = st
        if not as_json:
            if "skipped" in st:
                out(f"study bench skipped: {st['skipped']}")
            else:
                out(f"{st['study_models']}-model study on {st['trial']} ({st['frames']} frames): "
                    f"{st['study_s']:.2f} s")
                out(f"{st['sensitivity_runs']} sensitivity runs on {st['trial']}: "
                    f"{st['sensitivity_s']:.2f} s (goal < 10 s, "
                    f"{'ok' if st['sensitivity_meets_goal'] else 'MISSES GOAL'}; converged "
                    f"{100 * st['sensitivity_converged_share']:.1f}%)")
    if gui:
        g = bench_gui(gui_load)
        result["gui"] = g
        if not as_json:
            if "skipped" in g:
                out(f"GUI bench skipped: {g['skipped']}")
            else:
                out(f"GUI: start to demo loaded {g['start_to_demo_loaded_s']:.2f} s (median of "
                    f"{len(g.get('start_runs_s', [0]))} fresh processes; goal < "
                    f"{g.get('start_goal_s', 3):g} s); elastic re-solve + redraw after a w "
                    f"change {g['elastic_resolve_redraw_ms']:.0f} ms (median of "
                    f"{len(g.get('elastic_resolve_runs_ms', [0]))}; goal < "
                    f"{g.get('elastic_goal_ms', 100):g} ms); Cancel to idle "
                    f"during a sensitivity run {g['cancel_to_gui_idle_s'] * 1e3:.0f} ms (GUI), "
                    f"{g['cancel_to_worker_stopped_s'] * 1e3:.0f} ms (worker stopped; goal "
                    "< 0.5 s)")
                view = g.get("elastic_resolve_redraw_view_ms")
                if view is not None:
                    out(f"GUI: elastic re-solve + redraw with the 3D view and the curves in "
                        f"front {view:.0f} ms")
                load = g.get("load_average") or {}
                out(f"GUI: {gui_load} busy processes beside it; load average before "
                    f"{load.get('before')}, after {load.get('after')}")
    if as_json:
        out(json.dumps(result, indent=1))
    return result
