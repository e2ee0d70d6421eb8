"""Export never blocks the window (issue 13): the results folder and the report are
written off the GUI thread, the figures drawn in short steps; a cancel at any point
leaves nothing written (any previous report and results as they were); a second export
or a run meanwhile is refused with a message; a normal export writes what the
synchronous route (write_results + write_report) writes."""

from __future__ import annotations

import json
import os
import re
import threading
import time

import pytest

from solver.resources import resource_path
from solver.study.study_file import FORMAT

DEMO_DIR = os.path.dirname(str(resource_path("demo", "study.json")))
#: Ticks of a 10 ms timer a window must see during an export. The old export blocked
#: the event loop from start to end; its only turns were the processEvents of each
#: figure's grab (5 figures for one trial, 2 for the pooled grid): it saw 1-2 in 1.6-4.5
#: s. This one sees 46-61 at a load of 9-14 on 2 cores (a figure's picture, drawn at
#: once on the GUI thread, is the longest step: 0.5-0.9 s at that load).
MIN_TICKS = 15


def _demo(name, crop, **labels):
    return {"name": name, "trial": os.path.join(DEMO_DIR, "dynamic.c3d"),
            "static": os.path.join(DEMO_DIR, "static.c3d"),
            "reference": os.path.join(DEMO_DIR, "reference_poses.csv"),
            "static_reference": os.path.join(DEMO_DIR, "static_reference_poses.csv"),
            "marker_set": os.path.join(DEMO_DIR, "markerset.json"), "crop": crop,
            "labels": labels}


@pytest.fixture
def single(qtbot, tmp_path, demo_path):
    """A window with the demo study and two quick models solved."""
    from app.main_window import MainWindow

    w = MainWindow(session_folder=str(tmp_path / "session"))
    qtbot.addWidget(w)
    w.show()
    with qtbot.waitSignal(w.state.sig_study_loaded, timeout=60000):
        w.open_path(demo_path)
    w.state.set_models(["none", "spherical"])
    pending = set(w.state.models())
    w.state.sig_result.connect(lambda code: pending.discard(code))
    w.state.run_models()
    qtbot.waitUntil(lambda: not pending, timeout=120000)
    yield w
    _close(w)


@pytest.fixture
def multi(qtbot, tmp_path):
    """A window with a multi-trial study of three demo stretches run from its list."""
    from app.main_window import MainWindow

    study = tmp_path / "study" / "three.json"
    study.parent.mkdir()
    study.write_text(json.dumps({"format": FORMAT, "name": "three", "models": ["none", "hinge"],
                                 "trials": [_demo("a", [0, 60], subject="S1", task="up"),
                                            _demo("b", [30, 90], subject="S2", task="up"),
                                            _demo("c", [60, 120], subject="S3", task="down")]}))
    w = MainWindow(session_folder=str(tmp_path / "session"))
    qtbot.addWidget(w)
    w.show()
    tl = w.panels["trial_list"]
    w.open_path(str(study))
    qtbot.waitUntil(lambda: w.state.trial_name() == "a", timeout=60000)
    tl.set_run_on("process")
    w.act_run.trigger()
    qtbot.waitUntil(lambda: tl.results is not None, timeout=180000)
    yield w
    _close(w)


def _close(w):
    from app.export import export_of

    export_of(w.state).cancel()
    export_of(w.state).runner.wait(10000)
    w.state.cancel()
    w.state.runner.wait(5000)


def _ask(monkeypatch, path):
    import app.main_window as mw
    import app.panels.trial_list as tlm

    for module in (mw, tlm):
        monkeypatch.setattr(module.QFileDialog, "getSaveFileName",
                            lambda *a, **k: (str(path), ""))


def _files(folder):
    """{relative path: bytes} of every file under ``folder``."""
    out = {}
    for root, _dirs, names in os.walk(folder):
        for n in names:
            p = os.path.join(root, n)
            out[os.path.relpath(p, folder)] = open(p, "rb").read()
    return out


def _export_counting_ticks(qtbot, w, report, monkeypatch):
    """File > Export report with a 10 ms timer running; (ticks, seconds)."""
    from PySide6.QtCore import QTimer

    _ask(monkeypatch, report)
    ticks = []
    timer = QTimer()
    timer.setInterval(10)
    timer.timeout.connect(lambda: ticks.append(time.monotonic()))
    timer.start()
    t0 = time.monotonic()
    w.act_export.trigger()
    qtbot.waitUntil(lambda: "Report written" in w.message.text(), timeout=180000)
    timer.stop()
    gaps = [b - a for a, b in zip([t0] + ticks, ticks + [time.monotonic()])]
    return len(ticks), time.monotonic() - t0, max(gaps)


@pytest.mark.parametrize("kind", ["single", "multi"])
def test_the_window_keeps_turning_while_an_export_runs(qtbot, request, tmp_path, monkeypatch,
                                                      kind):
    w = request.getfixturevalue(kind)
    report = tmp_path / "report.pdf"
    n, seconds, gap = _export_counting_ticks(qtbot, w, report, monkeypatch)
    print(f"{kind}: {n} ticks of 10 ms in {seconds:.2f} s of export, longest gap {gap:.3f} s")
    assert n >= MIN_TICKS, f"the event loop turned {n} times in {seconds:.1f} s"
    assert report.read_bytes().startswith(b"%PDF")
    folder = tmp_path / "report_results"
    assert (folder / ".kneemko-results").is_file()
    assert (folder / ("trials.json" if kind == "multi" else "statistics.csv")).is_file()
    assert "Report written to" in w.message.text()
    assert [n for n in os.listdir(tmp_path) if n.startswith(".")] == []  # no temporary


class _Gate:
    """Holds a worker inside a function until the test lets it go."""

    def __init__(self):
        self.inside, self.go = threading.Event(), threading.Event()

    def wrap(self, fn, before=False):
        def held(*args, **kwargs):
            out = None if before else fn(*args, **kwargs)
            self.inside.set()
            assert self.go.wait(60)
            return fn(*args, **kwargs) if before else out
        return held


def _hold(monkeypatch, owner, name, before=False):
    """Hold the worker in ``owner.name`` (after it, or with ``before`` before it)."""
    gate = _Gate()
    monkeypatch.setattr(owner, name, gate.wrap(getattr(owner, name), before))
    return gate


def test_a_cancel_at_any_point_leaves_nothing_and_the_previous_export_as_it_was(
        qtbot, multi, tmp_path, monkeypatch):
    import solver.study.results as results
    from app.export import _Job, export_of

    w = multi
    export = export_of(w.state)
    report = tmp_path / "report.pdf"
    # A first export: the report and results folder a cancelled one must leave alone.
    assert w.export_report(str(report)) == str(report)
    before = {n: (_files(tmp_path / n) if os.path.isdir(tmp_path / n)
                  else open(tmp_path / n, "rb").read())
              for n in os.listdir(tmp_path) if n.startswith("report")}
    assert set(before) == {"report.pdf", "report_results"}

    def unchanged():
        now = {n: (_files(tmp_path / n) if os.path.isdir(tmp_path / n)
                   else open(tmp_path / n, "rb").read())
               for n in os.listdir(tmp_path) if n.startswith("report")}
        assert now == before
        assert [n for n in os.listdir(tmp_path) if n.startswith(".")] == []

    # 1. While the results folder is being written (the worker held just after it).
    gate = _hold(monkeypatch, results, "write_multi_results")
    assert w.export_report(str(report), wait=False) == str(report)
    assert gate.inside.wait(60)
    w.act_cancel.trigger()
    assert not export.running and export.last.status == "cancelled"
    gate.go.set()
    export.runner.wait(30000)
    unchanged()
    assert "Export cancelled" in w.message.text()
    monkeypatch.undo()

    # 2. While the figures are drawn on the GUI thread.
    drawing = []
    export.sig_progress.connect(lambda f, m: drawing.append(m) if "figure" in m else None)
    w.export_report(str(report), wait=False)
    qtbot.waitUntil(lambda: bool(drawing), timeout=60000)
    w.act_cancel.trigger()
    assert export.last.status == "cancelled"
    export.runner.wait(30000)
    unchanged()

    # 3. The report file complete in its temporary place, the results not yet moved
    # into place: the last moment a cancel can stop it.
    gate = _hold(monkeypatch, _Job, "commit", before=True)
    w.export_report(str(report), wait=False)
    qtbot.waitUntil(gate.inside.is_set, timeout=120000)
    w.act_cancel.trigger()
    gate.go.set()
    export.runner.wait(30000)
    assert export.last.status == "cancelled"
    unchanged()
    monkeypatch.undo()

    # Nothing is stuck: the next export writes.
    other = tmp_path / "again.html"
    assert w.export_report(str(other)) == str(other)
    assert (tmp_path / "again_results" / "trials.json").is_file()


def test_an_export_refuses_a_second_one_and_a_run_and_keeps_what_was_shown(
        qtbot, multi, tmp_path, monkeypatch):
    import solver.study.results as results
    from app.export import export_of

    w = multi
    tl = w.panels["trial_list"]
    export = export_of(w.state)
    said = []
    w.state.sig_message.connect(lambda level, text: said.append(text))
    gate = _hold(monkeypatch, results, "write_multi_results")
    report = tmp_path / "r.html"
    w.export_report(str(report), wait=False)
    assert gate.inside.wait(60)
    assert w.export_report(str(tmp_path / "second.html")) is None
    assert "an export is running" in (said[-1] if said else w.message.text()).lower()
    w.act_run.trigger()
    assert not w.state.runner.is_running("trials")
    assert "an export is running" in w.message.text().lower()
    tl.set_label("c", "task", "edited meanwhile")  # the list stays editable
    gate.go.set()
    outcome = export.wait(120)
    assert outcome.status == "done" and report.is_file()
    assert not (tmp_path / "second.html").exists()
    index = json.loads((tmp_path / "r_results" / "trials.json").read_text())["trials"]
    assert [t["labels"]["task"] for t in index] == ["up", "up", "down"]  # as when asked
    assert tl.entries[2].labels["task"] == "edited meanwhile"
    # The report names the results folder where they are, not the temporary one it read.
    text = report.read_text(encoding="utf-8")
    assert f'kneemko report "{tmp_path / "r_results" / "trials" / "a"}"' in text
    assert ".kneemko-results-" not in text


def _without_dates(text):
    return re.sub(r"\d{4}-\d\d-\d\d[T ]\d\d:\d\d(:\d\d)?(\+00:00| UTC)?", "DATE", text)


def test_a_normal_export_writes_what_the_synchronous_route_writes(qtbot, single, tmp_path):
    from app.report import write_report
    from solver.study.results import write_results

    w = single
    s = w.state
    # The automatic w arrives after the load (method.json has it): the same for both.
    qtbot.waitUntil(lambda: not s.auto_w_pending and (s.auto_w is not None
                                                      or bool(s.auto_w_error)), timeout=60000)
    report = tmp_path / "new.html"
    assert w.export_report(str(report)) == str(report)
    old = tmp_path / "old"
    old.mkdir()
    write_results(w._results_to_export(), str(old / "new_results"))
    write_report(str(old / "new_results"), str(old / "new.html"))
    new_files, old_files = _files(tmp_path / "new_results"), _files(old / "new_results")
    assert sorted(new_files) == sorted(old_files)
    for name, data in old_files.items():
        got = new_files[name]
        if name.endswith(".json") or name == ".kneemko-results":
            a, b = json.loads(got), json.loads(data)
            for d in (a, b):
                d.pop("date", None)
            assert a == b, name
        else:
            assert got == data, name
    assert _without_dates(report.read_text(encoding="utf-8")) == \
        _without_dates((old / "new.html").read_text(encoding="utf-8"))


def test_closing_the_window_during_an_export_leaves_nothing(qtbot, single, tmp_path):
    from app.export import export_of

    w = single
    export = export_of(w.state)
    drawing = []
    export.sig_progress.connect(lambda f, m: drawing.append(m) if "figure" in m else None)
    report = tmp_path / "closing.pdf"
    w.export_report(str(report), wait=False)
    qtbot.waitUntil(lambda: bool(drawing), timeout=60000)
    w.close()
    assert not export.running and export.last.status == "cancelled"
    export.runner.wait(30000)
    assert sorted(n for n in os.listdir(tmp_path) if n != "session") == []


def test_a_cancel_inside_the_last_figure_writes_no_report(qtbot, multi, tmp_path, monkeypatch):
    """The pooled grid is a multi-trial report's last figure: a Cancel taken while its
    picture turns the event loop ends the export there (no report rendered for nothing,
    the 'cancelled' message not overwritten by a later progress)."""
    import app.report as report_module
    from app.export import WRITE_TASK, export_of

    w = multi
    export = export_of(w.state)
    started, grabs = [], []
    real_start = export.runner.start
    monkeypatch.setattr(export.runner, "start",
                        lambda name, fn, *a, **k: (started.append(name),
                                                   real_start(name, fn, *a, **k))[1])
    real_grab = report_module._grab

    def grab(widget):
        grabs.append(widget)
        if export.running:
            w.act_cancel.trigger()  # as a Cancel handled in the grab's processEvents
        return real_grab(widget)

    monkeypatch.setattr(report_module, "_grab", grab)
    report = tmp_path / "report.pdf"
    w.export_report(str(report), wait=False)
    qtbot.waitUntil(lambda: not export.running, timeout=120000)
    qtbot.wait(300)  # a step or a write that would still come
    export.runner.wait(30000)
    assert grabs and export.last.status == "cancelled"
    assert WRITE_TASK not in started
    assert "Export cancelled" in w.message.text(), w.message.text()
    assert not report.exists() and not (tmp_path / "report_results").exists()
    assert [n for n in os.listdir(tmp_path) if n.startswith(".")] == []
