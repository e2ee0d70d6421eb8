"""Serial vs local dask workers on a multi-trial study with sensitivity runs (issue 13).

    .venv/bin/python benchmarks/multi_trial_speed.py [--runs N] [--workers K] [--repeat R]
                                                     [--synthetic] [--models all|a,b]

The study: the five shared ISB trials (../shared/data/isb_sta; ``--synthetic`` or without
them: five long synthetic trials of other tasks, written to a temporary folder), every
model, N sensitivity runs a trial. It is run through :func:`run_many` as ``kneemko run``
runs it (``--workers 1``: in this process; ``--workers K``: a LocalCluster started and
closed inside the timing; each run probes its .mat files again, as a new command does),
alternately serial and parallel R times; the best time of each is kept (the machine is
shared: the other users' load only ever adds time). ``benchmarks/multi_trial_breakdown.py``
says where a parallel run's time goes. Printed side
by side: both times, their ratio, the CPU seconds every process used (this one plus the
workers), the load average, and whether the results are bitwise the same.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

ISB = ["dataSample_CSUOHIO_running", "dataSample_NTU_kneeFlex", "dataSample_NTU_stepUp",
       "dataSample_NTU_walking", "dataSample_OTTAWA_walking"]
SYNTHETIC = ["running", "hopping", "sit_to_stand", "walking", "cutting"]


def isb_files():
    folder = ROOT.parent / "shared" / "data" / "isb_sta"
    files = [folder / f"{s}.mat" for s in ISB]
    return [str(f) for f in files] if all(f.is_file() for f in files) else None


def synthetic_files(folder):
    """Five long synthetic trials (other tasks, 3 cycles at 100 Hz) as ISB .mat files."""
    import scipy.io

    from solver.synthetic.generator import generate_trial

    out = []
    for k, task in enumerate(SYNTHETIC):
        gt = generate_trial(task=task, seed=k, n_cycles=3)
        tr, ref = gt.trial, gt.trial.reference
        trial = {}
        for seg in ("thigh", "shank"):
            R, t = ref.rotation[seg], ref.origin[seg]
            node = {"warning": "none", "gRa": R.reshape(-1, 9), "gta": t * 1000.0, "mrk": {}}
            labels = [lab for lab in tr.labels if tr.segment_of[lab] == seg]
            for j, lab in enumerate(labels):
                m = tr.markers[:, tr.labels.index(lab)]
                node["mrk"][f"M{j + 1:02d}"] = np.einsum("fji,fj->fi", R, m - t) * 1000.0
            trial[f"R_{seg}"] = node
        name = f"dataSample_SYNTH_{task}"
        content = {"info": {"Motor_task_description": task, "sampling_frequency": "100 Hz",
                            "Reference_data_source": "synthetic"},
                   "subj01": {"trial01": trial}}
        path = os.path.join(folder, f"{name}.mat")
        scipy.io.savemat(path, {name: content})
        out.append(path)
    return out


def entries(files, runs, models):
    from solver.study.multi_trial import from_files

    es = from_files(files)
    for e in es:
        e.study.settings["models"] = list(models)
        e.study.settings["sensitivity"].update(enabled=True, runs=runs)
    return es


def cpu_seconds():
    """CPU seconds of this process and of its children that have ended (the workers)."""
    t = os.times()
    return t.user + t.system + t.children_user + t.children_system


def timed(files, runs, models, workers):
    from solver.study.multi_trial import run_many
    from solver.trials import isb_sta

    es = entries(files, runs, models)
    # Each run reads its files as a new `kneemko run` would: a .mat is probed in a child
    # process once per process (forked workers would inherit this one's probes).
    isb_sta._PROBED.clear()
    c0, t0 = cpu_seconds(), time.perf_counter()
    res = run_many(es, workers=workers)
    wall = time.perf_counter() - t0
    if workers > 1:
        time.sleep(0.5)  # let the closed cluster's worker processes be reaped
    if res.errors:
        raise SystemExit(f"failed trials: {res.errors}")
    return wall, cpu_seconds() - c0, res


def same(a, b):
    """Whether two MultiTrialResults are bitwise the same (models and sensitivity)."""
    for n, r in a.trials.items():
        q = b.trials[n]
        for c, run in r.runs.items():
            if not np.array_equal(run.U, q.runs[c].U, equal_nan=True):
                return False
        if not np.array_equal(r.sensitivity.U_runs, q.sensitivity.U_runs, equal_nan=True):
            return False
    return True


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--runs", type=int, default=511,
                   help="sensitivity runs a trial (default: R2016's 511)")
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--repeat", type=int, default=2, help="serial/parallel pairs")
    p.add_argument("--synthetic", action="store_true", help="synthetic trials, not ISB")
    p.add_argument("--models", default="all")
    a = p.parse_args(argv)
    from solver.joint_models import MODELS

    models = list(MODELS) if a.models == "all" else a.models.split(",")
    with tempfile.TemporaryDirectory() as tmp:
        files = None if a.synthetic else isb_files()
        kind = "5 shared ISB trials"
        if files is None:
            files, kind = synthetic_files(tmp), "5 synthetic trials (3 cycles, 100 Hz)"
        print(f"{kind}, {len(models)} models, {a.runs} sensitivity runs a trial; "
              f"{os.cpu_count()} cores; best of {a.repeat}")
        best = {1: None, a.workers: None}
        loads = []
        for _ in range(a.repeat):
            for w in (1, a.workers):
                loads.append(os.getloadavg()[0])
                wall, cpu, res = timed(files, a.runs, models, w)
                print(f"  workers={w}: {wall:6.2f} s wall, {cpu:6.2f} CPU s "
                      f"(load before: {loads[-1]:.2f})", flush=True)
                if best[w] is None or wall < best[w][0]:
                    best[w] = (wall, cpu, res)
        s, q = best[1], best[a.workers]
        print(f"serial {s[0]:.2f} s | {a.workers} workers {q[0]:.2f} s | ratio "
              f"{s[0] / q[0]:.2f}x | CPU s {s[1]:.1f} vs {q[1]:.1f} | load average "
              f"{min(loads):.2f}-{max(loads):.2f} | results bitwise equal: "
              f"{same(s[2], q[2])}")


if __name__ == "__main__":
    main()
