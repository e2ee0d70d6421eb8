"""The GUI benchmark's medians, its isolation from the user's settings, and the early
start of the demo (app.main.start_window)."""

import json
import os
import subprocess
import sys
import textwrap
import time

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


def _child_json(start, total=None):
    phases = {"python started, bench imported": 0.1, "first paint": start - 0.1}
    out = {"start_to_demo_loaded_s": start, "start_phases_s": phases, "prepare_s": 0.5,
           "prepare_started_s": 0.4, "process_spawn_counted": True}
    if total is not None:
        out.update({"elastic_resolve_redraw_ms": total[len(total) // 2],
                    "elastic_resolve_runs_ms": total,
                    "elastic_resolve_parts_ms": {"total": 50.0},
                    "cancel_to_gui_idle_s": 0.01, "cancel_to_worker_stopped_s": 0.02})
    return json.dumps(out)


def test_the_bench_reports_the_median_of_three_fresh_starts(monkeypatch):
    import app.bench_gui as bench

    calls = []
    starts = iter([4.0, 2.0, 3.0])

    def fake_run(cmd, env, **kwargs):
        calls.append((cmd, dict(env)))
        full = env[bench.ENV_MODE] == "full"
        line = _child_json(next(starts), [90.0, 120.0, 80.0] if full else None)
        return subprocess.CompletedProcess(cmd, 0, stdout="noise\n" + line + "\n", stderr="")

    monkeypatch.setattr(subprocess, "run", fake_run)
    r = bench.run()
    assert [c[1][bench.ENV_MODE] for c in calls] == ["start", "start", "full"]
    assert all(c[0][1:] == ["-m", "app.bench_gui"] for c in calls)
    assert all(float(c[1][bench.ENV_SPAWNED]) > 0 for c in calls)
    assert r["start_runs_s"] == [4.0, 2.0, 3.0] and r["start_to_demo_loaded_s"] == 3.0
    assert r["start_phases_s"]["first paint"] == 2.9
    assert r["elastic_resolve_runs_ms"] == [90.0, 120.0, 80.0]
    assert r["elastic_resolve_redraw_ms"] == 120.0 and r["elastic_goal_ms"] == 100.0


def test_a_failed_child_is_reported_not_averaged(monkeypatch):
    import app.bench_gui as bench

    def fake_run(cmd, env, **kwargs):
        return subprocess.CompletedProcess(cmd, 1, stdout="", stderr="Traceback...\nboom")

    monkeypatch.setattr(subprocess, "run", fake_run)
    assert "boom" in bench.run()["skipped"]


def test_median():
    from app.bench_gui import _median

    assert _median([3.0, 1.0, 2.0]) == 2.0 and _median([4.0, 1.0, 2.0, 3.0]) == 2.5


SETTINGS_CHILD = textwrap.dedent("""
    import os, sys
    os.environ["QT_QPA_PLATFORM"] = "offscreen"
    import app.bench_gui as bench
    def write_settings(session_folder):
        from PySide6.QtCore import QSettings
        from PySide6.QtWidgets import QApplication
        app = QApplication.instance() or QApplication([])
        app.setOrganizationName("KneeMKO")
        app.setApplicationName("KneeMKO")
        st = QSettings()
        st.setValue("recent_files", ["/somewhere/study.json"])
        st.sync()
        print(st.fileName())
    bench._bench = write_settings
    bench.main()
""")


def test_the_bench_keeps_its_qt_settings_out_of_the_users(tmp_path):
    # Before: the bench's window wrote recent files and its layout into the user's
    # settings (QSettings under ~/.config).
    home = tmp_path / "home"
    home.mkdir()
    env = {k: v for k, v in os.environ.items() if k != "XDG_CONFIG_HOME"}
    env["HOME"] = str(home)
    proc = subprocess.run([sys.executable, "-c", SETTINGS_CHILD], cwd=ROOT, env=env,
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr[-2000:]
    written = proc.stdout.strip().splitlines()[-1]
    assert not written.startswith(str(home)) and not os.path.exists(written)
    assert list(home.rglob("*")) == []


def test_start_window_prepares_the_demo_while_the_window_is_built(qtbot, demo_path):
    from app.main import start_window

    steps = []

    def step(name):
        # The preparation is under way before the main window's module is imported.
        steps.append((name, _state_loading()))

    import app.state

    loading = []
    real_load = app.state.StudyState.load

    def load(self, study):
        loading.append(self)
        real_load(self, study)

    def _state_loading():
        return bool(loading) and loading[0].runner.is_running("load")

    app.state.StudyState.load = load
    try:
        _, win, early = start_window(demo_path, on_step=step)
    finally:
        app.state.StudyState.load = real_load
    qtbot.addWidget(win)
    assert early and win.state is loading[0]
    assert dict(steps)["main window imported"] is True
    assert win.autosave.source == os.path.abspath(demo_path)
    assert win.act_cancel.isEnabled()  # busy, said before the window listened
    with qtbot.waitSignal(win.state.sig_study_loaded, timeout=60000):
        pass
    assert win.state.prepared is not None and "Loaded" in win.message.text()
    win.state.cancel()
    win.state.runner.wait(5000)


def test_start_window_leaves_a_study_it_cannot_read_to_open_path(qtbot, tmp_path):
    from app.main import start_window

    bad = tmp_path / "study.json"
    bad.write_text("{not json")
    _, win, early = start_window(str(bad))
    qtbot.addWidget(win)
    assert not early and win.state.study is None and not win.state.runner.is_running()


def _progress_seen(qtbot, interval):
    from app.workers import TaskRunner

    runner = TaskRunner()
    seen = []
    runner.sig_progress.connect(lambda name, f, m: seen.append((f, m)))

    took = []

    def task(progress, cancel):
        t = time.monotonic()
        for i in range(1, 201):  # 200 reports in about 0.1 s, as a short solve's iterations
            progress(i / 200, f"iteration {i}")
            time.sleep(0.0005)
        took.append(time.monotonic() - t)
        return "done"

    with qtbot.waitSignal(runner.sig_done, timeout=10000) as done:
        runner.start("solve:x", task, progress_interval=interval)
    assert done.args == ["solve:x", "done"]
    return seen, took[0]


def test_a_progress_interval_thins_the_reports_and_keeps_the_last(qtbot):
    # Each report wakes the GUI thread (which then takes the GIL from the solver):
    # before, a re-solve sent every iteration's report.
    every, _ = _progress_seen(qtbot, None)
    assert len(every) == 200
    thin, took = _progress_seen(qtbot, 0.05)
    assert 2 <= len(thin) <= took / 0.05 + 2  # one per interval, and the last
    assert thin[0] == (1 / 200, "iteration 1") and thin[-1] == (1.0, "iteration 200")
