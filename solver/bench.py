"""``kneemko bench``: solver speed measured side by side with a per-frame SLSQP baseline.

For each knee model, a 1000-frame synthetic trial (2 mm marker noise) is solved by
the batched solver (median of 5 runs, wall time / frames) and 50 of its frames by
scipy's SLSQP one frame at a time (same tolerance; time per frame extrapolated).
Both run in the same process, one after the other, so their ratio is meaningful
on a noisy machine even when the absolute times are not.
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


def bench_gui():
    """GUI timings from ``python -m app.bench_gui`` in a fresh, headless process."""
    import os
    import subprocess
    import sys

    env = dict(os.environ)
    if not env.get("DISPLAY"):
        env.setdefault("QT_QPA_PLATFORM", "offscreen")
    proc = subprocess.run([sys.executable, "-m", "app.bench_gui"], capture_output=True,
                          text=True, env=env, timeout=600)
    lines = [ln for ln in proc.stdout.splitlines() if ln.startswith("{")]
    if proc.returncode != 0 or not lines:
        return {"skipped": f"GUI bench failed: {proc.stderr.strip()[-300:]}"}
    return json.loads(lines[-1])


def run_bench(models=None, as_json=False, out=print, frames=1000, baseline_frames=50,
              repeats=5, study=True, gui=True):
    """Run the benchmark and print a table (or one JSON object)."""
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
        g = bench_gui()
        result["gui"] = g
        if not as_json:
            if "skipped" in g:
                out(f"GUI bench skipped: {g['skipped']}")
            else:
                out(f"GUI: start to demo loaded {g['start_to_demo_loaded_s']:.2f} s (goal < 3 s); "
                    f"elastic re-solve + redraw after a w change "
                    f"{g['elastic_resolve_redraw_ms']:.0f} ms (goal < 150 ms); Cancel to idle "
                    f"during a sensitivity run {g['cancel_to_gui_idle_s'] * 1e3:.0f} ms (GUI), "
                    f"{g['cancel_to_worker_stopped_s'] * 1e3:.0f} ms (worker stopped; goal "
                    "< 0.5 s)")
    if as_json:
        out(json.dumps(result, indent=1))
    return result
