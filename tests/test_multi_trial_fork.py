"""Local workers forked from this process (issue 13: no interpreter start and imports a
worker, no slow close): used where safe, and a forked worker lost mid-run is replaced by
its nanny (spawned: dask's configured method), its tasks run again, and the study gives
the serial run's results."""

from __future__ import annotations

import sys
import threading

import pytest

from solver.study import multi_trial

ISB = ["dataSample_NTU_walking", "dataSample_OTTAWA_walking"]
linux = pytest.mark.skipif(not sys.platform.startswith("linux"), reason="fork on Linux only")


# Run in a new interpreter: threads other tests leave in this one (Qt's pool threads
# once they ran Python) rightly make run_many spawn its workers instead.
SCRIPT = """
import json, os, signal, sys
import numpy as np
import psutil
import distributed
from solver.study import multi_trial
from solver.study.multi_trial import from_files, run_many

files, models = sys.argv[1:3], ["none", "elastic"]
def entries():
    es = from_files(files)
    for e in es:
        e.study.settings["sensitivity"].update(enabled=True, runs=150)
    return es

def forked():
    me, out = psutil.Process(), []
    for p in me.children():
        try:  # a killed worker is a zombie (ZombieProcess) or gone until reaped
            if p.status() != psutil.STATUS_ZOMBIE and p.cmdline() == me.cmdline():
                out.append(p)
        except psutil.NoSuchProcess:
            pass
    return out

method = multi_trial._start_method()
serial = run_many(entries(), models=models, workers=1)
killed, seen = [], []
def progress(fraction, message):
    # In the main thread, between tasks: kill a worker once the first trial is planned,
    # while its models and sensitivity slices are still to run.
    workers = forked()
    seen.append(len(workers))
    if not killed and "prepare" in message and workers:
        os.kill(workers[0].pid, signal.SIGKILL)
        killed.append(workers[0].pid)

two = run_many(entries(), models=models, workers=2, progress=progress)
same = all(np.array_equal(a.runs[c].U, two.trials[n].runs[c].U, equal_nan=True)
           for n, a in serial.trials.items() for c in models)
same = same and all(np.array_equal(a.sensitivity.U_runs, two.trials[n].sensitivity.U_runs,
                                   equal_nan=True) for n, a in serial.trials.items())
print(json.dumps({"method": method, "killed": len(killed), "seen": max(seen),
                  "errors": two.errors, "trials": sorted(two.trials), "same": bool(same),
                  "left": len(forked())}))
"""


@linux
def test_a_forked_worker_killed_mid_run_is_replaced_with_the_serial_results(shared_data):
    import json
    import subprocess

    files = [str(shared_data / "isb_sta" / f"{s}.mat") for s in ISB]
    done = subprocess.run([sys.executable, "-c", SCRIPT, *files], capture_output=True,
                          text=True, timeout=600)
    assert done.returncode == 0, done.stderr[-3000:]
    got = json.loads(done.stdout.strip().splitlines()[-1])
    assert got["method"] == "fork"  # the main thread of a process without other threads
    assert got["killed"] == 1 and got["seen"] == 2, "the local workers were not forked"
    assert got["errors"] == {} and len(got["trials"]) == 2
    assert got["same"], "results differ from the serial run's"
    assert got["left"] == 0  # closed with the run


@linux
def test_fork_only_from_the_main_thread_without_other_threads():
    import distributed  # noqa: F401 (dask's defaults for the workers)

    got = []
    th = threading.Thread(target=lambda: got.append(multi_trial._start_method()))
    th.start()
    th.join()
    assert got == [None]  # another thread (the GUI's task runner): dask's own, spawn
    stop = threading.Event()
    other = threading.Thread(target=stop.wait, name="not dask's")
    other.start()
    try:
        assert multi_trial._start_method() is None  # a thread that could hold a lock
    finally:
        stop.set()
        other.join()
    import dask

    with dask.config.set({"distributed.worker.multiprocessing-method": "forkserver"}):
        assert multi_trial._start_method() is None  # the user's dask setting is kept
