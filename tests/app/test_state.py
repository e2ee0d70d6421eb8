"""The observed study state and the task runner (no panels)."""

import threading
import time

import numpy as np
import pytest


def test_demo_loads_and_every_model_solves(solved):
    s = solved
    assert set(s.runs) == set(s.models())
    for run in s.runs.values():
        assert run.result.converged.all()
        assert run.agreement is not None  # the demo has a reference
    # The GUI's statistics are the solver's.
    from solver.study.bland_altman import agreement_table

    ref = s.prepared.U_reference
    a = agreement_table(s.runs["hinge"].U, ref)
    assert s.runs["hinge"].agreement["EF"].rmse == pytest.approx(a["EF"].rmse)


def test_w_edit_resolves_the_elastic_model_only(qtbot, solved):
    s = solved
    before = {c: r.result for c, r in s.runs.items()}
    U_before = s.runs["elastic"].U.copy()
    with qtbot.waitSignal(s.sig_result, timeout=30000) as blocker:
        s.set_w(1e-6)
    assert blocker.args == ["elastic"]
    assert s.runs["hinge"].result is before["hinge"]
    assert not np.allclose(s.runs["elastic"].U, U_before)
    s.undo()
    assert s.settings["elastic"]["w"] == pytest.approx(1e-8)


def test_non_spd_stiffness_is_refused_with_the_reason(qtbot, solved):
    s = solved
    messages = []
    s.sig_message.connect(lambda level, text: messages.append((level, text)))
    s.set_stiffness_value(4, 4, -50.0)  # AP-AP negative: reduced block not SPD
    assert any("positive definite" in t for _, t in messages)
    assert not s.runner.is_running("solve:elastic")


def test_cancel_stops_a_running_task_quickly(qtbot):
    from app.workers import TaskRunner
    from solver.solve import SolveCancelled

    runner = TaskRunner()

    def slow(progress, cancel):
        for _ in range(1000):
            if cancel():
                raise SolveCancelled()
            time.sleep(0.01)
        return "finished"

    done = []
    runner.sig_done.connect(lambda name, r: done.append(r))
    runner.start("slow", slow)
    time.sleep(0.05)
    t = time.perf_counter()
    with qtbot.waitSignal(runner.sig_idle, timeout=2000):
        runner.cancel("slow")
    runner.wait(2000)
    # Cancel works (the 0.5 s goal is measured by kneemko bench, not asserted here).
    assert time.perf_counter() - t < 5.0
    assert done == []


def test_a_restarted_task_drops_the_stale_result(qtbot):
    from app.workers import TaskRunner

    runner = TaskRunner()
    gate = threading.Event()
    results = []
    runner.sig_done.connect(lambda name, r: results.append(r))
    runner.start("t", lambda p, c: (gate.wait(5), "old")[1])
    runner.start("t", lambda p, c: "new")
    gate.set()
    qtbot.waitUntil(lambda: bool(results), timeout=5000)
    runner.wait(5000)
    assert results == ["new"]


def test_bad_file_gives_a_message_and_changes_nothing(qtbot, state, tmp_path):
    bad = tmp_path / "broken.c3d"
    bad.write_bytes(b"\x00" * 600)
    before = state.prepared
    with qtbot.waitSignal(state.sig_message, timeout=30000) as blocker:
        state.load_path(str(bad))
    level, text = blocker.args
    assert level == "error" and "broken.c3d" in text
    assert state.prepared is before


def test_settings_made_invalid_after_loading_are_refused_before_any_work(state):
    """The GUI validates as run_study does: no task starts on invalid or oversized settings."""
    s = state
    messages = []
    s.sig_message.connect(lambda level, text: messages.append((level, text)))
    started = []
    s.runner.start = lambda name, fn, **kw: started.append(name)  # nothing may reach the pool
    s.study.settings["solver"]["max_iterations"] = 0
    s.run_models()
    assert started == [] and messages[-1][0] == "error"
    assert "solver.max_iterations" in messages[-1][1]
    s.study.settings["solver"]["max_iterations"] = 60
    frames = len(s.prepared.time_solve)
    s.run_sensitivity(runs=5_000_000 // frames + 1)  # over the batch bound
    assert started == [] and "sensitivity.runs" in messages[-1][1]
    s.run_sweep(n=5_000_000 // frames + 1)
    assert started == [] and "w_sweep.n" in messages[-1][1]
    s.run_sweep(lo=1e-5, hi=1e-11, n=1)
    assert started == [] and messages[-1][0] == "error"
    s.run_models(["hinge"])
    assert started == ["solve:hinge"]


def test_implausible_results_reach_the_user(qtbot, state, monkeypatch):
    """A model's implausibility note (plausibility.py) is shown as a warning."""
    import solver.study.run as run_mod

    monkeypatch.setattr(run_mod, "implausibility_notes",
                        lambda code, *a, **k: [f"warning: {code}: implausible results (test)"])
    messages = []
    state.sig_message.connect(lambda level, text: messages.append((level, text)))
    with qtbot.waitSignal(state.sig_result, timeout=60000):
        state.run_models(["none"])
    assert ("warning", "warning: none: implausible results (test)") in messages
    assert state.runs["none"].warnings == ["warning: none: implausible results (test)"]
