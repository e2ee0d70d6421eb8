"""Multi-trial studies (issue 13): the study format, run_many on dask.distributed, pooled
statistics, the results folder and ``kneemko run`` with several inputs."""

from __future__ import annotations

import contextlib
import io
import json
import os
import signal
import threading
import time

import numpy as np
import pytest

from kneemko.cli import main
from solver.resources import resource_path
from solver.study.multi_trial import (
    folder_trials,
    from_files,
    load_multi_trial,
    run_many,
)
from solver.study.results import read_marker, read_results
from solver.study.run import run_study
from solver.study.study_file import FORMAT, Study, trial_entries
from solver.trials.trial import TrialError

MODELS = ["none", "hinge"]
DEMO = str(resource_path("demo", "study.json"))
DEMO_DIR = os.path.dirname(DEMO)
ISB = ["dataSample_CSUOHIO_running", "dataSample_NTU_kneeFlex", "dataSample_NTU_stepUp",
       "dataSample_NTU_walking", "dataSample_OTTAWA_walking"]
TASKS = {"CSUOHIO_running": "running", "NTU_kneeFlex": "knee flexion",
         "NTU_stepUp": "step-up", "NTU_walking": "walking", "OTTAWA_walking": "walking"}


def _demo_entry(**over):
    d = {"name": "demo", "trial": os.path.join(DEMO_DIR, "dynamic.c3d"),
         "static": os.path.join(DEMO_DIR, "static.c3d"),
         "reference": os.path.join(DEMO_DIR, "reference_poses.csv"),
         "static_reference": os.path.join(DEMO_DIR, "static_reference_poses.csv"),
         "marker_set": os.path.join(DEMO_DIR, "markerset.json"),
         "labels": {"subject": "synthetic", "task": "stair ascent"}}
    d.update(over)
    return d


def _isb_entry(data, stem):
    key = stem.removeprefix("dataSample_")
    return {"name": key, "trial": str(data / "isb_sta" / f"{stem}.mat"), "reference": "trial",
            "labels": {"subject": key.split("_")[0], "task": TASKS[key]}}


def _run_cli(argv):
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        rc = main(argv)
    return rc, out.getvalue(), err.getvalue()


def _wrap(d):
    return (d + 180.0) % 360.0 - 180.0  # numpy's own wrap (equal away from +-180 exactly)


# --- the study format -----------------------------------------------------------------

def test_trials_format_shares_settings_and_names_the_entry_at_fault(tmp_path):
    doc = {"format": FORMAT, "name": "two", "models": ["none"], "statistics": {"frames": "own"},
           "trials": [_demo_entry(), _demo_entry(name="demo cropped", crop=[0, 80],
                                                 labels={"condition": "short"})]}
    entries = trial_entries(doc, str(tmp_path), "s.json")
    assert [e.name for e in entries] == ["demo", "demo cropped"]
    a, b = (e.study.settings for e in entries)
    assert a["models"] == b["models"] == ["none"]  # shared
    assert a["statistics"]["frames"] == "own"
    assert a["conditioning"]["crop"] is None and b["conditioning"]["crop"] == [0, 80]
    # An entry's labels are its own (not merged with another entry's).
    assert entries[1].labels == {"subject": None, "task": None, "condition": "short"}
    assert entries[0].labels["task"] == "stair ascent"
    assert a["name"] == "demo"
    bad = [({"side": "up"}, "trials[1].side"), ({"rate": -3}, "trials[1].rate"),
           ({"speed": 2}, "trials[1].speed"), ({"labels": {"task": 5}}, "trials[1].labels.task"),
           ({"labels": {"age": "x"}}, "trials[1].labels.age"), ({"name": "demo"},
                                                                  "trials[1].name"),
           ({"crop": [9, 2]}, "trials[1].conditioning.crop"), ({"trial": None}, "trials[1].trial")]
    for over, field in bad:
        d = {"format": FORMAT, "trials": [_demo_entry(), _demo_entry(**{"name": "b", **over})]}
        with pytest.raises(TrialError) as e:
            trial_entries(d, str(tmp_path), "s.json")
        assert e.value.field == field and e.value.file == "s.json", (over, str(e.value))
    with pytest.raises(TrialError, match=r"\[trials\]"):
        trial_entries({"format": FORMAT, "trials": []}, ".", "s.json")


def test_single_trial_study_loads_and_runs_as_before(tmp_path):
    """A study without "trials" is today's study: same settings, same CLI JSON and layout."""
    doc = json.load(open(DEMO))
    st = Study.load(DEMO)
    assert "trials" not in st.settings and st.settings["trial"] == doc["trial"]
    with pytest.raises(TrialError, match=r"\[trials\]: a study of several trials: run it "
                       "with kneemko run"):
        Study.from_dict({**doc, "trials": [_demo_entry()]})  # the single-trial API refuses
    rc, out, _ = _run_cli(["run", DEMO, "--models", "none", "--json", "--out",
                           str(tmp_path / "r")])
    assert rc == 0
    got = json.loads(out)
    assert set(got) == {"compared_with", "basis", "method", "statistics", "converged_share",
                        "results"}
    st.settings["models"] = ["none"]
    assert got["statistics"] == json.loads(json.dumps(run_study(st).statistics()))
    assert os.path.isfile(tmp_path / "r" / "statistics.json")
    assert not os.path.exists(tmp_path / "r" / "trials")


def test_folder_pairs_mat_xml_and_one_static(tmp_path):
    for n in ("b.mat", "b.xml", "a.c3d", "a_static.c3d", "notes.txt"):
        (tmp_path / n).write_bytes(b"")
    (tmp_path / "sub.c3d").mkdir()
    trials, static = folder_trials(tmp_path)
    assert [os.path.basename(t) for t in trials] == ["a.c3d", "b.mat"]
    assert static == str(tmp_path / "a_static.c3d")
    (tmp_path / "b_static.c3d").write_bytes(b"")
    with pytest.raises(TrialError, match="2 static trials"):
        folder_trials(tmp_path)


# --- running --------------------------------------------------------------------------

def test_isb_trials_and_demo_as_one_study(shared_data, tmp_path):
    """Per-trial statistics equal single-trial run_study's; pooled statistics equal numpy on
    the concatenated differences of every trial's common frames; the results folder."""
    doc = {"format": FORMAT, "name": "ISB and demo", "models": MODELS,
           "trials": [_isb_entry(shared_data, s) for s in ISB] + [_demo_entry()]}
    path = tmp_path / "study.json"
    path.write_text(json.dumps(doc))
    out = tmp_path / "results"
    rc, text, err = _run_cli(["run", str(path), "--workers", "1", "--json", "--out", str(out)])
    assert rc == 0, err
    got = json.loads(text)
    names = [e.name for e in load_multi_trial(path)]
    assert list(got["trials"]) == names and len(names) == 6
    diffs = {c: [] for c in MODELS}
    by_task = {}
    for e in load_multi_trial(path):
        single = run_study(e.study)
        assert got["trials"][e.name]["statistics"] == json.loads(
            json.dumps(single.statistics())), e.name
        assert single.compared_with == "reference"
        mask = np.all(np.isfinite(single.U_reference), axis=1)
        for c in MODELS:
            mask &= np.all(np.isfinite(single.runs[c].U), axis=1)
        for c in MODELS:
            d = single.runs[c].U[mask] - single.U_reference[mask]
            d[:, :3] = _wrap(d[:, :3])
            diffs[c].append(d)
            by_task.setdefault((e.labels["task"], c), []).append(d)
    for c in MODELS:
        d = np.concatenate(diffs[c])
        cells = got["pooled"]["statistics"][c]
        for k, dof in enumerate(("EF", "AA", "IER", "LM", "AP", "PD")):
            assert cells[dof]["n"] == len(d)
            assert cells[dof]["bias"] == pytest.approx(d[:, k].mean(), abs=1e-12)
            assert cells[dof]["sd"] == pytest.approx(d[:, k].std(ddof=1), abs=1e-12)
            assert cells[dof]["rmse"] == pytest.approx(np.sqrt((d[:, k] ** 2).mean()), abs=1e-12)
    assert got["pooled"]["trials"] == names
    rows = {(r["task"], r["model"]): r for r in got["table_by_task"]}
    assert set(rows) == set(by_task)  # walking pools NTU and OTTAWA
    assert rows[("walking", "hinge")]["trials"] == 2
    d = np.concatenate(by_task[("walking", "hinge")])
    assert rows[("walking", "hinge")]["EF_bias"] == pytest.approx(d[:, 0].mean(), abs=1e-12)
    assert rows[("walking", "hinge")]["EF_ci"] == pytest.approx(1.96 * d[:, 0].std(ddof=1),
                                                                abs=1e-12)
    # The folder: a marker over the summary and the trials' folders, each a results folder.
    top = read_marker(out)
    assert set(top["files"]) == {"trials.json", "pooled_statistics.json",
                                 "pooled_statistics.csv", "table_by_task.csv", "trials"}
    for n in names:
        sub = read_results(out / "trials" / n)
        assert sub["statistics"]["statistics"]["hinge"]["EF"]["bias"] == \
            got["trials"][n]["statistics"]["hinge"]["EF"]["bias"]
        assert read_marker(out / "trials" / n) is not None
    # Run again: KneeMKO's own folder is replaced; a user's file in it stops it.
    assert _run_cli(["run", str(path), "--workers", "1", "--out", str(out)])[0] == 0
    (out / "mine.txt").write_text("keep")
    rc, _, err = _run_cli(["run", str(path), "--workers", "1", "--out", str(out)])
    assert rc == 1 and "mine.txt" in err and (out / "mine.txt").read_text() == "keep"


def test_two_workers_equal_one(shared_data):
    entries = from_files([str(shared_data / "isb_sta" / f"{s}.mat") for s in ISB[:3]])
    one = run_many(entries, models=MODELS, workers=1)
    two = run_many(entries, models=MODELS, workers=2)
    assert not one.errors and not two.errors and two.workers == "2 local workers"
    assert list(one.trials) == list(two.trials)
    for n in one.trials:
        for c in MODELS:
            a, b = one.trials[n].runs[c], two.trials[n].runs[c]
            np.testing.assert_allclose(a.U, b.U, rtol=0, atol=1e-9, equal_nan=True)
            for dof, cell in a.agreement.items():
                for key in ("n", "bias", "sd", "rmse"):
                    assert getattr(b.agreement[dof], key) == pytest.approx(
                        getattr(cell, key), abs=1e-9, nan_ok=True)
    pa, pb = one.pooled()["all"]["statistics"], two.pooled()["all"]["statistics"]
    for c in MODELS:
        for dof in pa[c]:
            assert pb[c][dof]["bias"] == pytest.approx(pa[c][dof]["bias"], abs=1e-9)
            assert pb[c][dof]["sd"] == pytest.approx(pa[c][dof]["sd"], abs=1e-9)


def test_failing_trials_get_their_entry_and_the_others_complete(tmp_path):
    (tmp_path / "broken.mat").write_bytes(b"not a mat file at all")
    doc = {"format": FORMAT, "models": ["none"],
           "trials": [_demo_entry(), {"trial": str(tmp_path / "missing.c3d")},
                      {"trial": str(tmp_path / "broken.mat"), "reference": "trial"}]}
    path = tmp_path / "study.json"
    path.write_text(json.dumps(doc))
    out = tmp_path / "r"
    rc, text, err = _run_cli(["run", str(path), "--workers", "1", "--json", "--out", str(out)])
    assert rc == 1
    got = json.loads(text)
    assert "statistics" in got["trials"]["demo"] and "error" not in got["trials"]["demo"]
    assert "missing.c3d" in got["trials"]["missing"]["error"]
    assert "broken.mat" in got["trials"]["broken"]["error"]
    assert "Traceback" not in err and "missing.c3d" in err
    index = json.loads((out / "trials.json").read_text())["trials"]
    assert [t["status"] for t in index] == ["ok", "failed", "failed"]
    assert sorted(os.listdir(out / "trials")) == ["demo"]
    # Every trial failing: one message, nothing written.
    doc["trials"] = doc["trials"][1:]
    path.write_text(json.dumps(doc))
    rc, _, err = _run_cli(["run", str(path), "--workers", "1", "--out", str(tmp_path / "r2")])
    assert rc == 1 and "no trial completed" in err and not os.path.exists(tmp_path / "r2")


def test_static_with_several_files_refused(tmp_path):
    dyn = os.path.join(DEMO_DIR, "dynamic.c3d")
    out = tmp_path / "r"
    rc, text, err = _run_cli(["run", dyn, dyn, "--static", os.path.join(DEMO_DIR, "static.c3d"),
                              "--out", str(out)])
    assert rc == 1 and text == "" and "--static" in err and err.count("\n") == 1
    assert not os.path.exists(out)


def test_a_killed_worker_is_replaced_and_the_study_completes(shared_data):
    """SIGKILL a worker while it runs a task: dask reruns the task, nothing is lost."""
    from distributed import Client, LocalCluster

    entries = from_files([str(shared_data / "isb_sta" / f"{s}.mat") for s in ISB])
    serial = run_many(entries, models=MODELS, workers=1)
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                      dashboard_address=None) as cluster, Client(cluster) as watcher:
        box, killed = {}, []
        # A daemon: a run that stalls fails this test, it cannot keep CI from exiting.
        th = threading.Thread(target=lambda: box.setdefault("r", run_many(
            entries, models=MODELS, scheduler=cluster.scheduler_address)), daemon=True)
        th.start()
        deadline = time.monotonic() + 60
        while not killed and time.monotonic() < deadline and th.is_alive():
            # A worker solving a model (after the trials were prepared): it holds
            # prepared trials other tasks still need, and its own task is lost.
            busy = [w for w, keys in watcher.processing().items()
                    if any(not str(k).startswith("prepare-") for k in keys)]
            for nanny in cluster.workers.values():
                if busy and nanny.worker_address == busy[0]:
                    pid = nanny.process.process.pid
                    os.kill(pid, signal.SIGKILL)
                    killed.append(pid)
                    break
            time.sleep(0.01)
        th.join(120)
    assert killed, "no worker was busy: nothing was killed"
    assert not th.is_alive(), "the study did not complete within 120 s of the kill"
    res = box["r"]
    assert not res.errors and list(res.trials) == list(serial.trials)
    for n in serial.trials:
        for c in MODELS:
            np.testing.assert_allclose(res.trials[n].runs[c].U, serial.trials[n].runs[c].U,
                                       rtol=0, atol=1e-9, equal_nan=True)


def test_cancel_stops_the_study(shared_data):
    """Cancel raises SolveCancelled in this process and on a cluster (tasks cancelled)."""
    from solver.solve import SolveCancelled

    entries = from_files([str(shared_data / "isb_sta" / f"{s}.mat") for s in ISB])
    for workers in (1, 2):
        seen = []

        def cancel(seen=seen):
            return bool(seen)  # once any progress was reported

        t0 = time.monotonic()
        with pytest.raises(SolveCancelled):
            run_many(entries, models=MODELS, workers=workers, cancel=cancel,
                     progress=lambda f, m, seen=seen: seen.append(f))
        assert seen and max(seen) < 1.0 and time.monotonic() - t0 < 60


def test_bad_scheduler_address_is_one_message(tmp_path):
    dyn = os.path.join(DEMO_DIR, "dynamic.c3d")
    out = tmp_path / "r"
    rc, text, err = _run_cli(["run", dyn, dyn, "--models", "none", "--scheduler", "nonsense",
                              "--out", str(out)])
    assert rc == 1 and text == "" and "[--scheduler]" in err and "tcp://HOST:PORT" in err
    assert "Traceback" not in err and not os.path.exists(out)


def test_a_trial_compared_with_the_baseline_model_is_scored_as_alone(shared_data):
    """No reference: the baseline (not among the models asked for) is solved as its own
    task and every model scored against it, as run_study scores them."""
    walk = str(shared_data / "c3d" / "kineticstoolkit" / "walk.c3d")
    res = run_many(from_files([walk], comparison="baseline"), models=["hinge"], workers=1)
    st = Study.for_trial(walk, comparison="baseline")
    st.settings["models"] = ["hinge"]
    single = run_study(st)
    got = res.trials["walk"]
    assert got.compared_with == single.compared_with == "model:none"
    assert list(got.runs) == ["hinge"]  # the baseline is compared with, not reported
    assert json.dumps(got.statistics()) == json.dumps(single.statistics())
    assert got.notes == single.notes and got.basis == single.basis


def test_run_sensitivity_option_runs_it_per_trial(shared_data, tmp_path):
    files = [str(shared_data / "isb_sta" / f"{s}.mat") for s in ISB[3:]]
    out = tmp_path / "r"
    rc, _, err = _run_cli(["run", *files, "--models", "none", "--sensitivity", "3",
                           "--candidates", "200", "--workers", "1", "--out", str(out)])
    assert rc == 0, err
    for stem in ISB[3:]:
        sens = json.loads((out / "trials" / stem / "sensitivity.json").read_text())
        assert sens["runs"] == 3
        assert read_results(out / "trials" / stem)["settings"]["models"] == ["none", "elastic"]
    rc, _, err = _run_cli(["run", files[0], "--sensitivity", "0", "--out", str(tmp_path / "x")])
    assert rc == 1 and "sensitivity.runs" in err and not os.path.exists(tmp_path / "x")


# --- the results folder: failures and partly failed runs -------------------------------

@pytest.fixture(scope="module")
def demo_two():
    """Two completed trials of the demo (model none), for the writers."""
    doc = {"format": FORMAT, "models": ["none"],
           "trials": [_demo_entry(), _demo_entry(name="short", crop=[0, 80])]}
    return run_many(trial_entries(doc, DEMO_DIR, "s.json"), workers=1)


def _listing(folder):
    """Every entry under a folder with its content (files) or None (folders)."""
    out = {}
    for root, dirs, files in os.walk(folder):
        for d in dirs:
            out[os.path.relpath(os.path.join(root, d), folder)] = None
        for f in files:
            p = os.path.join(root, f)
            out[os.path.relpath(p, folder)] = open(p, "rb").read()
    return out


def _partly_failed(res, failed="short"):
    import copy

    part = copy.copy(res)
    part.trials = {n: r for n, r in res.trials.items() if n != failed}
    part.scores = {n: s for n, s in res.scores.items() if n != failed}
    part.errors = {failed: "failed on purpose"}
    return part


@pytest.mark.parametrize("where", ["replace", "refill"])
def test_a_partly_failed_run_leaves_no_stale_trial_folder(demo_two, tmp_path, monkeypatch,
                                                          where):
    """Re-running into an earlier results folder (renamed away, or the current folder,
    which stays) with one trial failed now: its old sub-folder does not linger."""
    from solver.study.results import check_results_folder, write_multi_results

    out = tmp_path / "r"
    write_multi_results(demo_two, out)
    assert sorted(os.listdir(out / "trials")) == ["demo", "short"]
    if where == "refill":
        monkeypatch.chdir(out)
    assert check_results_folder(out) == where
    write_multi_results(_partly_failed(demo_two), out)
    assert sorted(os.listdir(out / "trials")) == ["demo"]
    assert set(read_marker(out)["files"]) | {".kneemko-results"} == set(os.listdir(out))
    index = json.loads((out / "trials.json").read_text())["trials"]
    assert [(t["name"], t["status"]) for t in index] == [("demo", "ok"), ("short", "failed")]
    assert not [n for n in os.listdir(tmp_path) if n.startswith(".")]  # no temporary left


@pytest.mark.parametrize("where", ["fill", "refill"])
def test_a_write_failing_midway_changes_nothing(demo_two, tmp_path, monkeypatch, where):
    """The last step of the move into place fails (the new trials/ already moved in): the
    folder is as before (empty, or the previous results), no trials/ left behind."""
    import solver.study.results as results_mod
    from solver.study.results import write_multi_results

    out = tmp_path / "r"
    out.mkdir()
    if where == "refill":
        write_multi_results(_partly_failed(demo_two), out)
        monkeypatch.chdir(out)
    before = _listing(out)
    real_rmdir, failed = os.rmdir, []

    def rmdir(path, *a, **k):
        # Every file is in place; removing the emptied temporary folder fails (once).
        if not failed and os.path.basename(path).startswith(".kneemko-results"):
            failed.append(path)
            raise OSError(5, "Input/output error")
        return real_rmdir(path, *a, **k)

    monkeypatch.setattr(results_mod.os, "rmdir", rmdir)
    with pytest.raises(TrialError, match="nothing was changed"):
        write_multi_results(demo_two, out)
    monkeypatch.undo()
    assert _listing(out) == before
    assert not [n for n in os.listdir(tmp_path) if n != "r"]


# --- sensitivity runs and the w sweep as tasks ------------------------------------------

def _with_analyses(entries, runs=150, n_w=120):
    for e in entries:
        s = e.study.settings
        s["models"] = ["none", "elastic"]
        s["sensitivity"].update(enabled=True, runs=runs, candidates=3000)
        s["w_sweep"].update(enabled=True, n=n_w)
    return entries


def test_sensitivity_and_sweep_tasks_equal_serial_and_the_single_trial_run(shared_data):
    """A trial's runs and values of w are split into several tasks; 2 workers give
    bitwise the serial run's results, and both the single-trial analysis's (sensitivity
    to 1e-9; the sweep's slices are solved in other solver batches: within the solver's
    tolerance, 1e-6); progress names the trial and each task."""
    from solver.study.multi_trial import chunk_bounds

    files = [str(shared_data / "isb_sta" / f"{s}.mat") for s in ISB[3:]]
    messages = []
    one = run_many(_with_analyses(from_files(files)), workers=1)
    two = run_many(_with_analyses(from_files(files)), workers=2,
                   progress=lambda f, m: messages.append(m))
    assert not one.errors and not two.errors
    for e in _with_analyses(from_files(files)):
        a, b = one.trials[e.name], two.trials[e.name]
        frames = len(a.time_solve)
        assert len(chunk_bounds(150, frames)) >= 2 and len(chunk_bounds(120, frames)) >= 2
        for x in (lambda r: r.sensitivity.U_runs, lambda r: r.sensitivity.mean,
                  lambda r: r.sensitivity.sd, lambda r: r.sensitivity.U_nominal,
                  lambda r: r.sweep.U, lambda r: r.sweep.rms_mm, lambda r: r.sweep.marker_term,
                  lambda r: r.runs["elastic"].U):
            assert np.array_equal(x(a), x(b), equal_nan=True)
        single = run_study(e.study)
        assert a.sensitivity.U_runs.shape == (150, frames, 6)
        np.testing.assert_array_equal(a.sensitivity.sample.matrices,
                                      single.sensitivity.sample.matrices)  # drawn once
        for x in (lambda r: r.sensitivity.U_runs, lambda r: r.sensitivity.sd,
                  lambda r: r.sensitivity.U_nominal):
            np.testing.assert_allclose(x(a), x(single), rtol=0, atol=1e-9, equal_nan=True)
        assert a.sensitivity.converged_share == single.sensitivity.converged_share
        np.testing.assert_array_equal(a.sweep.w, single.sweep.w)
        np.testing.assert_allclose(a.sweep.U, single.sweep.U, rtol=0, atol=1e-6,
                                   equal_nan=True)
        assert [s["rotations"]["mean_rmse"] for s in a.sweep.summary] == pytest.approx(
            [s["rotations"]["mean_rmse"] for s in single.sweep.summary], abs=1e-6)
        assert json.dumps(a.statistics()) == json.dumps(single.statistics())
        for what in ("sensitivity runs 1-", "w sweep", "elastic", "none"):
            assert any(m.startswith(f"{e.name}: {what}") for m in messages), (what, messages)


def _workers_alive():
    import psutil

    alive, me = [], psutil.Process()
    for p in me.children(recursive=True):
        try:  # spawned or forked (this process's command) worker processes, not
            # multiprocessing's resource tracker
            cmd = p.cmdline()
            if p.status() != psutil.STATUS_ZOMBIE and ("spawn_main" in " ".join(cmd)
                                                      or cmd == me.cmdline()):
                alive.append(p)
        except psutil.NoSuchProcess:
            pass
    return alive


def test_interrupt_and_cancel_stop_a_distributed_run_and_write_nothing(shared_data, tmp_path,
                                                                       monkeypatch):
    """Ctrl-C (KeyboardInterrupt) during the sensitivity tasks of a 2-worker run: the
    command stops at once, says nothing was written and writes nothing; the workers are
    gone. A cancel callback stops run_many as promptly (SolveCancelled)."""
    import kneemko.cli as cli
    from solver.solve import SolveCancelled

    files = [str(shared_data / "isb_sta" / f"{s}.mat") for s in ISB[3:]]
    when = []

    def interrupt(self, fraction, message):
        if "sensitivity runs" in message:
            when.append(time.monotonic())
            raise KeyboardInterrupt

    monkeypatch.setattr(cli._ProgressBar, "__call__", interrupt)
    out = tmp_path / "r"
    rc, text, err = _run_cli(["run", *files, "--models", "none", "--sensitivity", "400",
                              "--candidates", "5000", "--workers", "2", "--out", str(out)])
    stopped = time.monotonic()
    assert when, "no sensitivity task was reported"
    assert rc == 130 and "nothing was written" in err and "Traceback" not in err
    assert text == "" and not os.path.exists(out) and os.listdir(tmp_path) == []
    assert stopped - when[0] < 15
    deadline = time.monotonic() + 10
    while _workers_alive() and time.monotonic() < deadline:
        time.sleep(0.2)
    assert not _workers_alive()
    monkeypatch.undo()
    seen = []
    with pytest.raises(SolveCancelled):
        run_many(_with_analyses(from_files(files), runs=400), workers=2,
                 cancel=lambda: bool(seen),
                 progress=lambda f, m: "sensitivity runs" in m and seen.append(
                     time.monotonic()))
    assert seen and time.monotonic() - seen[0] < 15


# --- trials nobody here tried: other tasks and labs, several formats -------------------

def _isb_content(gt, side):
    """An ISB STA tree of a synthetic trial (markers in the bone frames, no landmarks)."""
    tr, ref = gt.trial, gt.trial.reference
    trial = {}
    for seg in ("thigh", "shank"):
        R, t = ref.rotation[seg], ref.origin[seg]
        node = {"warning": "none", "gRa": R.reshape(-1, 9), "gta": t * 1000.0, "mrk": {}}
        labels = [lab for lab in tr.labels if tr.segment_of[lab] == seg]
        for k, lab in enumerate(labels):
            m = tr.markers[:, tr.labels.index(lab)]
            node["mrk"][f"M{k + 1:02d}"] = np.einsum("fji,fj->fi", R, m - t) * 1000.0
        trial[f"{'L' if side == 'left' else 'R'}_{seg}"] = node
    return {"info": {"Motor_task_description": gt.settings.task, "sampling_frequency":
                     "100 Hz", "Reference_data_source": "synthetic"},
            "subj01": {"trial01": trial}}


def _write_trc(path, labels, markers_m, rate):
    rows = ["PathFileType\t4\t(X/Y/Z)\t" + os.path.basename(path),
            "DataRate\tCameraRate\tNumFrames\tNumMarkers\tUnits",
            f"{rate}\t{rate}\t{len(markers_m)}\t{len(labels)}\tmm",
            "Frame#\tTime\t" + "\t\t\t".join(labels),
            "\t\t" + "\t".join(f"X{k + 1}\tY{k + 1}\tZ{k + 1}" for k in range(len(labels)))]
    for f, frame in enumerate(markers_m * 1000.0):
        cells = ["" if not np.isfinite(v) else repr(float(v)) for v in frame.ravel()]
        rows.append(f"{f + 1}\t{f / rate!r}\t" + "\t".join(cells))
    path.write_text("\n".join(rows) + "\n")


@pytest.fixture(scope="module")
def other_labs(tmp_path_factory):
    """A folder of synthetic trials of tasks and layouts the shared data lack: ISB .mat
    (hopping) and .xml only (sit-to-stand, left knee), C3D with statics and reference
    poses of two subjects (stair ascent, cutting), TRC with its static (running)."""
    import scipy.io
    from fuzz_corpus import _xml_of

    from solver.synthetic.generator import _poses, generate_trial
    from solver.trials.c3d import write_c3d
    from solver.trials.poses_csv import write_poses_csv

    d = tmp_path_factory.mktemp("other_labs")
    hop = generate_trial(task="hopping", seed=3)
    scipy.io.savemat(d / "LABX_hopping.mat", {"LABX_hopping": _isb_content(hop, "right")})
    sit = generate_trial(task="sit_to_stand", seed=4, side="left")
    (d / "LABY_sitToStand.xml").write_text('<?xml version="1.0" encoding="utf-8"?>\n' + "".join(
        _xml_of("data", _isb_content(sit, "left"), [])), encoding="utf-8")
    for subject, task, seed in (("S01", "stair_ascent", 5), ("S02", "cutting", 6)):
        gt = generate_trial(task=task, seed=seed)
        tr = gt.trial
        write_c3d(d / f"{subject}_{task}.c3d", tr.labels, tr.markers, tr.rate)
        write_c3d(d / f"{subject}_static.c3d", tr.static.labels, tr.static.markers, tr.rate)
        write_poses_csv(d / f"{subject}_{task}_reference_poses.csv", tr.reference, unit="mm")
        n = tr.static.n_frames
        write_poses_csv(d / f"{subject}_static_reference_poses.csv", _poses(
            gt.kinematics, np.repeat(np.atleast_2d(gt.x_static), n, 0), tr.static.time,
            "static"), unit="mm")
    run = generate_trial(task="running", seed=8, rate=200.0)
    _write_trc(d / "S03_running.trc", run.trial.labels, run.trial.markers, 200.0)
    _write_trc(d / "S03_running_static.trc", run.trial.static.labels,
               run.trial.static.markers, 200.0)
    return d


def test_folder_pairs_statics_and_references_by_name(other_labs, tmp_path):
    from solver.study.multi_trial import folder_pairs

    d = str(other_labs)
    pairs = {os.path.basename(p["trial"]): p for p in folder_pairs(d)}
    assert list(pairs) == ["LABX_hopping.mat", "LABY_sitToStand.xml", "S01_stair_ascent.c3d",
                           "S02_cutting.c3d", "S03_running.trc"]
    assert pairs["LABX_hopping.mat"] == {"trial": os.path.join(d, "LABX_hopping.mat"),
                                         "static": None, "reference": None,
                                         "static_reference": None}
    for subject, task in (("S01", "stair_ascent"), ("S02", "cutting")):
        p = pairs[f"{subject}_{task}.c3d"]
        assert p["static"] == os.path.join(d, f"{subject}_static.c3d")
        assert p["reference"] == os.path.join(d, f"{subject}_{task}_reference_poses.csv")
        assert p["static_reference"] == os.path.join(d, f"{subject}_static_reference_poses.csv")
    assert pairs["S03_running.trc"]["static"] == os.path.join(d, "S03_running_static.trc")
    assert pairs["S03_running.trc"]["reference"] is None
    # A trial no static is named for, or two equally: one message naming the trial.
    for n in ("walk.c3d", "S0_static.c3d"):
        (tmp_path / n).write_bytes(b"")
    (tmp_path / "S1_static.c3d").write_bytes(b"")
    with pytest.raises(TrialError) as e:
        folder_pairs(tmp_path)
    assert e.value.field == "static" and e.value.file.endswith("walk.c3d")
    (tmp_path / "walk.c3d").unlink()
    (tmp_path / "S0_walk.c3d").write_bytes(b"")
    (tmp_path / "S0_Static.trc").write_bytes(b"")
    with pytest.raises(TrialError, match="equally"):
        folder_pairs(tmp_path)


def test_a_study_of_trials_nobody_here_tried(other_labs, tmp_path):
    """kneemko run FOLDER solves every trial of every format; a study file over the same
    files labels them by subject and task, and the pooled groups follow the labels."""
    d = str(other_labs)
    out = tmp_path / "r"
    rc, text, err = _run_cli(["run", d, "--models", "none,hinge", "--workers", "1", "--json",
                              "--out", str(out)])
    assert rc == 0, err
    got = json.loads(text)
    assert list(got["trials"]) == ["LABX_hopping", "LABY_sitToStand", "S01_stair_ascent",
                                   "S02_cutting", "S03_running"]
    kinds = {n: t["compared_with"] for n, t in got["trials"].items()}
    assert kinds == {"LABX_hopping": "reference", "LABY_sitToStand": "reference",
                     "S01_stair_ascent": "reference", "S02_cutting": "reference",
                     "S03_running": "model:none"}  # no reference: the baseline model
    for n, t in got["trials"].items():
        assert min(t["converged_share"].values()) > 0.95, (n, t["converged_share"])
        if kinds[n] == "reference":  # synthetic artefact: a few degrees, not tens
            assert abs(t["statistics"]["hinge"]["EF"]["bias"]) < 10, n
    method = json.loads((out / "trials" / "S01_stair_ascent" / "method.json").read_text())
    assert method["route"] == "static"
    sit = read_results(out / "trials" / "LABY_sitToStand")["settings"]["settings"]
    assert sit["trial"].endswith("LABY_sitToStand.xml") and sit["static"] is None
    labels = {"LABX_hopping.mat": ("LABX", "hopping"), "LABY_sitToStand.xml": ("LABY", "sit"),
              "S01_stair_ascent.c3d": ("S01", "stairs"), "S02_cutting.c3d": ("S02", "cutting"),
              "S03_running.trc": ("S03", "running")}
    trials = []
    for f, (subject, task) in labels.items():
        stem = os.path.splitext(f)[0]
        e = {"name": stem, "trial": os.path.join(d, f),
             "labels": {"subject": subject, "task": task}}
        if f.endswith(".mat") or f.endswith(".xml"):
            e["reference"] = "trial"
        else:
            sub = stem.split("_")[0]
            e["static"] = os.path.join(d, f"{sub}_running_static.trc" if sub == "S03"
                                       else f"{sub}_static.c3d")
            if sub != "S03":
                e["reference"] = os.path.join(d, f"{stem}_reference_poses.csv")
                e["static_reference"] = os.path.join(d, f"{sub}_static_reference_poses.csv")
        trials.append(e)
    study = tmp_path / "study.json"
    study.write_text(json.dumps({"format": FORMAT, "name": "other labs",
                                 "models": ["none", "hinge"], "trials": trials}))
    res = run_many(load_multi_trial(study), workers=1)
    assert not res.errors
    for n in res.trials:  # the same trials as the folder's, labelled
        assert json.dumps(res.trials[n].statistics()) == json.dumps(
            got["trials"][n]["statistics"]), n
    by_subject = res.pooled("subject")
    assert sorted(by_subject) == ["LABX", "LABY", "S01", "S02", "S03"]
    assert by_subject["S03"]["compared_with"] == ["model:none"]
    assert set(res.pooled("task")) == {"hopping", "sit", "stairs", "cutting", "running"}
