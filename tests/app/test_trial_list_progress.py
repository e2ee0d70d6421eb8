"""Each trial's bar in the list follows every planned task of it (issue 13): on local
workers it rises through the trial's sensitivity slices instead of waiting near the end."""

from __future__ import annotations

import json
import os

from solver.resources import resource_path
from solver.study.study_file import FORMAT

DEMO_DIR = os.path.dirname(str(resource_path("demo", "study.json")))


def _demo(name):
    return {"name": name, "trial": os.path.join(DEMO_DIR, "dynamic.c3d"),
            "static": os.path.join(DEMO_DIR, "static.c3d"),
            "reference": os.path.join(DEMO_DIR, "reference_poses.csv"),
            "static_reference": os.path.join(DEMO_DIR, "static_reference_poses.csv"),
            "marker_set": os.path.join(DEMO_DIR, "markerset.json")}


def _track(tl):
    """(name, kind, fraction) after each per-trial report the list took."""
    seen = []
    tl.sig_trial_progress.connect(lambda token, name, f, m: seen.append(
        (name, tl.status[name]["kind"], tl.status[name]["fraction"])))
    return seen


def test_per_trial_bars_rise_through_the_sensitivity_slices_on_local_workers(
        qtbot, window, tmp_path):
    from solver.study.multi_trial import chunk_bounds

    path = tmp_path / "study.json"
    path.write_text(json.dumps({
        "format": FORMAT, "name": "progress", "models": ["none", "elastic"],
        "sensitivity": {"enabled": True, "runs": 400, "candidates": 3000},
        "trials": [_demo("a"), _demo("b")]}))
    tl = window.panels["trial_list"]
    window.open_path(str(path))
    qtbot.waitUntil(lambda: window.state.trial_name() == "a", timeout=60000)
    frames = len(window.state.prepared.time_solve)
    slices = len(chunk_bounds(400, frames))
    assert slices >= 3  # the point of the test: several sensitivity tasks a trial
    seen = _track(tl)
    tl.set_run_on("local", workers=2)
    window.act_run.trigger()
    qtbot.waitUntil(lambda: not window.state.runner.is_running("trials"), timeout=240000)
    assert tl.results is not None and not tl.results.errors
    for name in ("a", "b"):
        running = [f for n, kind, f in seen if n == name and kind == "running"]
        # Never back; one step at least per task (prepare, 2 models, every slice); the
        # old count of model tasks stopped at 0.99 with 3 values whatever the slices.
        assert running == sorted(running)
        assert len(set(running)) >= 1 + slices, (name, running)
        assert all(0.0 < f < 1.0 for f in running)
        assert [k for n, k, f in seen if n == name][-1] == "finished"
        assert tl.status_text(name) == "done"


def test_a_previous_runs_report_is_dropped(qtbot, window, tmp_path):
    """A report from a run that was replaced (its token) changes no bar."""
    path = tmp_path / "study.json"
    path.write_text(json.dumps({"format": FORMAT, "name": "p", "models": ["none"],
                                "trials": [_demo("a"), _demo("b")]}))
    tl = window.panels["trial_list"]
    window.open_path(str(path))
    qtbot.waitUntil(lambda: window.state.trial_name() == "a", timeout=60000)
    tl.set_run_on("process")
    window.act_run.trigger()
    token = tl._plan["token"]
    tl.sig_trial_progress.emit(token - 1, "b", 0.5, "b: old")
    qtbot.wait(20)
    assert tl.status_text("b") in ("pending", "finished", "done")
    assert tl.status["b"].get("message") != "b: old"
    qtbot.waitUntil(lambda: not window.state.runner.is_running("trials"), timeout=120000)
    assert tl.status_text("a") == tl.status_text("b") == "done"
