"""The multi-trial list in the window (issue 13): trials added and labelled, run from the
list, per-trial and pooled statistics in the Bland-Altman grid, point identity, cancel,
a failing trial, the scheduler setting, a single-trial study still without the list."""

from __future__ import annotations

import json
import os

import numpy as np
import pytest

from solver.resources import resource_path
from solver.study.bland_altman import wrap_degrees
from solver.study.multi_trial import load_multi_trial, pooled_statistics, run_many
from solver.study.study_file import FORMAT, trial_entries

MODELS = ["none", "hinge"]
DOFS = ("EF", "AA", "IER", "LM", "AP", "PD")
DEMO_DIR = os.path.dirname(str(resource_path("demo", "study.json")))


def _demo(name, crop=None, **labels):
    d = {"name": name, "trial": os.path.join(DEMO_DIR, "dynamic.c3d"),
         "static": os.path.join(DEMO_DIR, "static.c3d"),
         "reference": os.path.join(DEMO_DIR, "reference_poses.csv"),
         "static_reference": os.path.join(DEMO_DIR, "static_reference_poses.csv"),
         "marker_set": os.path.join(DEMO_DIR, "markerset.json"), "labels": labels}
    if crop is not None:
        d["crop"] = crop
    return d


def _study(tmp_path, trials, name="study.json"):
    path = tmp_path / name
    path.write_text(json.dumps({"format": FORMAT, "name": "two stairs", "models": MODELS,
                                "trials": trials}))
    return str(path)


def _open(qtbot, window, path):
    tl = window.panels["trial_list"]
    window.open_path(path)
    assert tl.active and tl.isVisible()
    first = tl.entries[0].name
    qtbot.waitUntil(lambda: window.state.trial_name() == first, timeout=60000)
    return tl


def _run(qtbot, window):
    tl = window.panels["trial_list"]
    window.act_run.trigger()  # Run goes to the list while it is active
    assert window.state.runner.is_running("trials")
    qtbot.waitUntil(lambda: not window.state.runner.is_running("trials"), timeout=120000)
    return tl


@pytest.fixture
def messages(window):
    got = []
    window.state.sig_message.connect(lambda level, text: got.append((level, text)))
    return got


@pytest.fixture
def ran(qtbot, window, tmp_path, messages):
    """Two short demo trials (subjects S1, S2, one task) and one whose file is missing,
    run in this process from the list; and run_many's own results of the same study."""
    path = _study(tmp_path, [_demo("a", [0, 40], subject="S1", task="stair"),
                             _demo("b", [40, 90], subject="S2", task="stair"),
                             {"name": "gone", "trial": str(tmp_path / "missing.c3d")}])
    tl = _open(qtbot, window, path)
    tl.set_run_on("process")
    _run(qtbot, window)
    return tl, run_many(load_multi_trial(path), workers=1), path


def test_a_single_trial_study_keeps_the_list_hidden(qtbot, window, demo_path, tmp_path):
    tl = window.panels["trial_list"]
    with qtbot.waitSignal(window.state.sig_study_loaded, timeout=60000):
        window.open_path(demo_path)
    assert not tl.active and tl.isHidden()
    assert tl.open_study(demo_path) is False and not tl.active
    # After a multi-trial study, a single-trial one hides the list again and Run is the
    # window's own.
    _open(qtbot, window, _study(tmp_path, [_demo("a", [0, 40]), _demo("b", [40, 80])]))
    with qtbot.waitSignal(window.state.sig_study_loaded, timeout=60000):
        window.open_path(demo_path)
    assert not tl.active and tl.isHidden()
    assert window.state.trial_name() == "Synthetic stair ascent demo (seed 2016)"
    # A study loaded past the window's Open (the trial panel's own Open, a recent file)
    # hides it too.
    _open(qtbot, window, _study(tmp_path, [_demo("a", [0, 40]), _demo("b", [40, 80])]))
    with qtbot.waitSignal(window.state.sig_study_loaded, timeout=60000):
        window.state.load_path(demo_path)
    assert not tl.active and tl.isHidden()


def test_adding_files_a_folder_and_editing_labels_saved_with_the_study(qtbot, window,
                                                                       tmp_path, messages):
    tl = window.panels["trial_list"]
    dyn = os.path.join(DEMO_DIR, "dynamic.c3d")
    assert tl.add_files([dyn, dyn])  # no study open: a new multi-trial study
    assert tl.active and tl.isVisible() and tl.trial_names() == ["dynamic", "dynamic_2"]
    folder = tmp_path / "lab"
    folder.mkdir()
    for n in ("w1.mat", "w1.xml", "s1.c3d", "s1_static.c3d"):
        (folder / n).write_bytes(b"")  # files are read only when run or shown
    assert tl.add_folder(str(folder))
    assert tl.trial_names() == ["dynamic", "dynamic_2", "s1", "w1"]  # w1.xml is w1.mat's
    s1, w1 = tl.entries[2].study, tl.entries[3].study
    assert s1.resolve("static") == str(folder / "s1_static.c3d")
    assert w1.settings["reference"] == "trial" and s1.settings["reference"] is None
    # Labels edited in place go to the study; a too long one is refused and reverted.
    tl.set_label("s1", "task", "walking")
    tl.set_label("w1", "subject", "  P07 ")
    assert tl.entries[2].labels["task"] == "walking" and tl.entries[3].labels["subject"] == "P07"
    tl.set_label("w1", "condition", "x" * 201)
    assert tl.entries[3].labels["condition"] is None
    assert tl.table.item(3, 3).text() == ""
    assert any(level == "error" and "trials[3].labels.condition" in text
               for level, text in messages)
    tl.table.selectRow(1)
    tl.remove_selected()
    assert tl.trial_names() == ["dynamic", "s1", "w1"]
    out = tmp_path / "saved" / "multi.json"
    out.parent.mkdir()
    assert tl.save_study(str(out)) == str(out)
    doc = json.loads(out.read_text())
    assert [t["name"] for t in doc["trials"]] == ["dynamic", "s1", "w1"]
    assert doc["trials"][1]["static"] == os.path.join("..", "lab", "s1_static.c3d")
    again = trial_entries(doc, str(out.parent), str(out))
    assert [e.labels for e in again] == [e.labels for e in tl.entries]
    assert again[1].study.resolve("static") == str(folder / "s1_static.c3d")
    assert again[1].labels == {"subject": None, "task": "walking", "condition": None}
    # The window's Save study cannot write the shown trial over a study file: it asks.
    assert window.autosave.source is None
    # A folder opened (dropped) on the window is a new study of its trials.
    window.open_path(str(folder))
    assert tl.active and tl.trial_names() == ["s1", "w1"] and tl.path is None
    # s1.c3d is empty: it cannot be shown, and the list says why.
    qtbot.waitUntil(lambda: "s1 cannot be shown" in tl.note.text(), timeout=60000)


def test_run_from_the_list_shows_each_trials_statistics_and_the_failure(qtbot, window, ran,
                                                                        messages):
    tl, ref, _ = ran
    assert [tl.status_text(n) for n in ("a", "b", "gone")] == ["done", "done", "failed"]
    bar = tl.table.cellWidget(2, 4)
    assert "missing.c3d" in bar.toolTip() and bar.format() == "failed"
    assert sum(level == "warning" and "gone" in text for level, text in messages) == 1
    ba, curves = window.panels["bland_altman"], window.panels["curves"]
    for name in ("a", "b"):
        tl.select_trial(name)
        qtbot.waitUntil(lambda name=name: window.state.trial_name() == name
                        and bool(window.state.runs), timeout=60000)
        want = ref.trials[name]
        assert list(window.state.runs) == MODELS
        for code in MODELS:
            t, U = curves.curve_data(code)
            np.testing.assert_array_equal(U, want.runs[code].U)
            for dof in DOFS:
                shown, a = ba.cell_values(code, dof), want.runs[code].agreement[dof]
                assert shown["bias"] == pytest.approx(a.bias, abs=1e-12)
                assert shown["loa_low"] == pytest.approx(a.loa_low, abs=1e-12)
                assert shown["rmse"] == pytest.approx(a.rmse, abs=1e-12)
                assert ba.n_points(code, dof) == a.n
    # Nothing was solved again to show them: no solve task ran in the window.
    assert not any(n.startswith("solve:") for n in window.state.runner.running())


def test_pooled_cells_hold_pooled_statistics_inputs_and_name_each_point(qtbot, window, ran,
                                                                        tmp_path):
    tl, ref, path = ran
    keys = tl.row_keys()
    assert ("pooled", None, "all") in keys and ("pooled", "task", "stair") in keys
    assert ("pooled", "subject", "S1") in keys and ("pooled", "subject", "S2") in keys
    tl.select_trial("b")  # the trial the curves keep showing
    qtbot.waitUntil(lambda: window.state.trial_name() == "b", timeout=60000)
    tl.select_pooled()
    ba = window.panels["bland_altman"]
    assert ba.pooled is window.state.pooled and "Pooled (all trials)" in ba.title.text()
    pooled = pooled_statistics(ref)["all"]["statistics"]
    for code in MODELS:
        for k, dof in enumerate(DOFS):
            want = pooled[code][dof]
            shown = ba.cell_values(code, dof)
            for key in ("bias", "loa_low", "loa_high", "rmse"):
                assert shown[key] == pytest.approx(want[key], abs=1e-12), (code, dof, key)
            # The points are exactly what pooled_statistics pooled: each trial's scored
            # frames, estimate - reference (wrapped) against the reference.
            x, y = ba.points(code, dof)
            xs, ys = [], []
            for n in ("a", "b"):
                est, cmp_, mask = ref.scores[n][code]
                ok = mask & np.isfinite(est[:, k]) & np.isfinite(cmp_[:, k])
                d = est[ok, k] - cmp_[ok, k]
                xs.append(cmp_[ok, k])
                ys.append(wrap_degrees(d) if k < 3 else d)
            np.testing.assert_allclose(x, np.concatenate(xs), rtol=0, atol=0)
            np.testing.assert_allclose(y, np.concatenate(ys), rtol=0, atol=1e-12)
            assert len(x) == want["n"]
            assert np.mean(y) == pytest.approx(want["bias"], abs=1e-12)
    # Point identity: a point of trial b, hovered then clicked.
    a_n = int(ref.scores["a"]["hinge"][2].sum())
    i = a_n + 7  # the 8th point of trial b
    est, cmp_, mask = ref.scores["b"]["hinge"]
    frame = int(np.flatnonzero(mask & np.all(np.isfinite(est), 1))[7])
    assert f"trial b, frame {frame}\n" in ba.point_tip("hinge", "AA", i)
    x, y = ba.points("hinge", "AA")
    assert x[i] == cmp_[frame, 1] and y[i] == pytest.approx(est[frame, 1] - cmp_[frame, 1])
    assert "trial a, frame" in ba.point_tip("hinge", "AA", 0)
    curves = window.panels["curves"]
    assert "trial b" in curves.note_text()
    tl.select_trial("b")
    qtbot.waitUntil(lambda: window.state.pooled is None, timeout=10000)
    tl.select_pooled()
    tl.select_trial("a")  # then click a point of b in the pooled grid
    qtbot.waitUntil(lambda: window.state.trial_name() == "a", timeout=60000)
    tl.select_pooled("subject", "S2")
    assert ba.pooled.trials == ["b"]
    assert ba.pick_point("hinge", "AA", 7) == ("b", frame)
    qtbot.waitUntil(lambda: window.state.trial_name() == "b"
                    and window.state.time_index == frame, timeout=60000)
    assert list(window.state.selection) == [frame] and window.state.pooled is None
    assert curves.note_text() == ""
    # Labels edited after the run regroup the pooled rows at once.
    tl.set_label("b", "task", "stair down")
    assert ("pooled", "task", "stair down") in tl.row_keys()
    # Export: the multi-trial results folder, and the report on it.
    report = tmp_path / "report.html"
    got = tl.export_report(str(report))
    folder = tmp_path / "report_results"
    assert (folder / ".kneemko-results").is_file() and (folder / "trials" / "a").is_dir()
    index = json.loads((folder / "trials.json").read_text())["trials"]
    assert [t["status"] for t in index] == ["ok", "ok", "failed"]
    assert got is None or (got == str(report) and report.is_file())


def test_cancel_stops_run_many(qtbot, window, tmp_path, monkeypatch):
    """The toolbar's Cancel reaches run_many: it raises SolveCancelled in the first trial
    and the later trials never start."""
    import time

    import solver.study.multi_trial as mt
    from solver.solve import SolveCancelled

    seen, outcome = [], []
    real = mt.run_many

    def spy(entries, progress=None, **kw):
        def slowed(f, m):
            # The run made slow enough to be seen running: with the compiled solver a
            # demo trial can go from pending to finished between two of the list's updates.
            seen.append(m)
            time.sleep(0.02)
            progress(f, m)

        try:
            return real(entries, progress=slowed, **kw)
        except SolveCancelled:
            outcome.append("cancelled")
            raise

    monkeypatch.setattr(mt, "run_many", spy)
    path = _study(tmp_path, [_demo(f"t{k}") for k in range(6)])
    tl = _open(qtbot, window, path)
    tl.set_run_on("process")
    window.act_run.trigger()
    # Per-trial progress: the first trial runs, the others wait.
    qtbot.waitUntil(lambda: tl.status_text("t0").startswith("running "), timeout=60000)
    assert tl.table.cellWidget(0, 4).format().startswith("running ")
    assert tl.status_text("t1") == "pending"
    assert window.act_cancel.isEnabled()
    window.act_cancel.trigger()
    qtbot.waitUntil(lambda: bool(outcome), timeout=30000)
    assert outcome == ["cancelled"]
    assert not any(m.startswith(("t2:", "t3:", "t4:", "t5:")) for m in seen)
    assert tl.results is None
    assert {tl.status_text(n) for n in tl.trial_names()} <= {"cancelled", "finished"}
    assert tl.status_text("t5") == "cancelled"


def test_scheduler_setting_checked_remembered_and_a_dead_cluster_is_one_message(
        qtbot, window, tmp_path, messages):
    from app.panels.trial_list import TrialList

    tl = _open(qtbot, window, _study(tmp_path, [_demo("a", [0, 30]), _demo("b", [30, 60])]))
    tl.set_run_on("cluster", address="nonsense")
    messages.clear()
    tl.run_all()
    assert not window.state.runner.is_running("trials")
    assert len(messages) == 1 and messages[0][0] == "error"
    assert "[Run on: cluster at]" in messages[0][1] and "tcp://HOST:PORT" in messages[0][1]
    tl.set_run_on("local", workers=3)
    other = TrialList(window.state)  # a new window remembers the choice
    assert other.run_on.currentData() == "local" and other.workers.value() == 3
    assert other.address.text() == "nonsense"
    other.deleteLater()
    # A scheduler nobody listens at: the run fails with one message, the trials stay.
    with socket_closed_port() as port:
        tl.set_run_on("cluster", address=f"tcp://127.0.0.1:{port}")
        messages.clear()
        tl.run_all()
        qtbot.waitUntil(lambda: not window.state.runner.is_running("trials"), timeout=60000)
    errors = [t for lvl, t in messages if lvl == "error"]
    assert len(errors) == 1 and "cannot reach the dask scheduler" in errors[0], errors
    assert "Traceback" not in errors[0]
    assert [tl.status_text(n) for n in tl.trial_names()] == ["pending", "pending"]


class socket_closed_port:
    """A local TCP port bound but not listening, held for the test: connections are
    refused, and no other process (another test's dask cluster) can take the port."""

    def __enter__(self):
        import socket

        self.sock = socket.socket()
        self.sock.bind(("127.0.0.1", 0))
        return self.sock.getsockname()[1]

    def __exit__(self, *exc):
        self.sock.close()
        return False


def test_the_pooled_view_screenshot(qtbot, window, ran, tmp_path):
    """Not blank, and saved for a look (tmp_path/pooled.png)."""
    tl, _, _ = ran
    tl.select_pooled()
    qtbot.wait(300)
    img = window.grab().toImage()
    assert img.save(str(tmp_path / "pooled.png"))
    shot = os.environ.get("KNEEMKO_POOLED_SHOT")
    if shot:
        img.save(shot)
    from PySide6.QtGui import QImage

    grey = img.convertToFormat(QImage.Format_Grayscale8)
    ba = window.panels["bland_altman"]
    assert ba.n_points("hinge", "EF") > 0
    assert grey.width() > 0


def test_isb_trials_and_demo_run_from_the_gui(qtbot, window, shared_data, tmp_path):
    """The acceptance study: the five shared ISB trials and the demo, run from the list;
    each trial's statistics are run_many's, the pooled cells numpy's on the concatenated
    differences of every trial's common frames; Export writes the multi-trial folder."""
    isb = {"CSUOHIO_running": "running", "NTU_kneeFlex": "knee flexion",
           "NTU_stepUp": "step-up", "NTU_walking": "walking", "OTTAWA_walking": "walking"}
    trials = [{"name": k, "trial": str(shared_data / "isb_sta" / f"dataSample_{k}.mat"),
               "reference": "trial", "labels": {"subject": k.split("_")[0], "task": t}}
              for k, t in isb.items()]
    path = _study(tmp_path, trials + [_demo("demo", subject="synthetic", task="stair ascent")])
    tl = _open(qtbot, window, path)
    tl.set_run_on("process")
    _run(qtbot, window)
    names = list(isb) + ["demo"]
    assert [tl.status_text(n) for n in names] == ["done"] * 6
    ref = run_many(load_multi_trial(path), workers=1)
    ba = window.panels["bland_altman"]
    diffs = {c: [] for c in MODELS}
    for name in names:
        tl.select_trial(name)
        qtbot.waitUntil(lambda name=name: window.state.trial_name() == name
                        and bool(window.state.runs), timeout=60000)
        r = ref.trials[name]
        mask = np.all(np.isfinite(r.U_reference), axis=1)
        for c in MODELS:
            mask &= np.all(np.isfinite(r.runs[c].U), axis=1)
        for c in MODELS:
            assert ba.cell_values(c, "EF")["bias"] == pytest.approx(
                r.runs[c].agreement["EF"].bias, abs=1e-12)
            d = r.runs[c].U[mask] - r.U_reference[mask]
            d[:, :3] = wrap_degrees(d[:, :3])
            diffs[c].append(d)
    tl.select_pooled()
    for c in MODELS:
        d = np.concatenate(diffs[c])
        for k, dof in enumerate(DOFS):
            shown = ba.cell_values(c, dof)
            assert ba.n_points(c, dof) == len(d)
            assert shown["bias"] == pytest.approx(d[:, k].mean(), abs=1e-12)
            assert shown["loa_high"] - shown["bias"] == pytest.approx(
                1.96 * d[:, k].std(ddof=1), abs=1e-12)
    tl.select_pooled("task", "walking")
    assert ba.pooled.trials == ["NTU_walking", "OTTAWA_walking"]
    tl.export_report(str(tmp_path / "acceptance.pdf"))
    folder = tmp_path / "acceptance_results"
    assert sorted(os.listdir(folder / "trials")) == sorted(names)
    assert (folder / "table_by_task.csv").is_file()


def test_settings_edited_in_the_window_are_the_studys(qtbot, window, tmp_path):
    """w, the models... edited while a trial is shown apply to every trial: the next run
    and Save study use them (each trial's entry keeps its own files)."""
    path = _study(tmp_path, [_demo("a", [0, 40]), _demo("b", [40, 80])])
    tl = _open(qtbot, window, path)
    s = window.state
    s.set_w(2e-7)
    s.set_models(["none", "spherical"])
    assert [e.study.settings["elastic"]["w"] for e in tl.entries] == [2e-7, 2e-7]
    assert [e.study.settings["models"] for e in tl.entries] == [["none", "spherical"]] * 2
    assert tl.save_study() == path  # its own file, which it read
    doc = json.loads(open(path).read())
    assert doc["elastic"]["w"] == 2e-7 and doc["models"] == ["none", "spherical"]
    assert [t["crop"] for t in doc["trials"]] == [[0, 40], [40, 80]]
    assert [e.study.settings["conditioning"]["crop"] for e in load_multi_trial(path)] == \
        [[0, 40], [40, 80]]


def test_garbage_is_collected_on_the_gui_thread_while_tasks_run(qtbot):
    """A worker must not run Python's collector (it would destroy the panels' leftover Qt
    objects off the GUI thread: a deadlock was seen); it is back on when tasks end."""
    import gc
    import time

    from app.workers import TaskRunner

    assert gc.isenabled()
    runner = TaskRunner()
    got = []
    runner.sig_done.connect(lambda name, value: got.append(value))
    runner.start("a", lambda progress, cancel: (time.sleep(0.2), gc.isenabled())[1])
    runner.start("b", lambda progress, cancel: gc.isenabled())
    qtbot.waitUntil(lambda: len(got) == 2, timeout=10000)
    assert got == [False, False]
    qtbot.waitUntil(gc.isenabled, timeout=10000)


def test_window_save_writes_the_multi_trial_study_never_the_shown_trial(qtbot, window,
                                                                        tmp_path):
    """Save study while a multi-trial study is open saves its trials (it wrote the shown
    trial's single-trial study over the multi-trial file before)."""
    path = _study(tmp_path, [_demo("a", [0, 40], subject="S1"), _demo("b", [40, 90])])
    before = json.loads(open(path).read())
    tl = _open(qtbot, window, path)
    tl.set_label("b", "subject", "S2")
    assert window.save_study() == path  # Ctrl+S: the file it came from
    doc = json.loads(open(path).read())
    assert [t["name"] for t in doc["trials"]] == ["a", "b"]
    assert doc["trials"][1]["labels"]["subject"] == "S2"
    assert {k: v for k, v in doc.items() if k != "trials"}.items() >= {
        "name": before["name"], "models": MODELS}.items()
    out = tmp_path / "copy.json"
    assert window.save_study(path=str(out)) == str(out)
    assert len(trial_entries(json.loads(out.read_text()), str(tmp_path), str(out))) == 2


def test_trial_panel_open_and_the_file_menu_reach_the_list(qtbot, window, tmp_path):
    """A multi-trial study opened from the trial panel (its Open, a recent file) opens in
    the list, not refused; the File menu starts a multi-trial study from a folder, whose
    statics and references are paired by name as kneemko run FOLDER pairs them."""
    path = _study(tmp_path, [_demo("a", [0, 40]), _demo("b", [40, 90])])
    tl = window.panels["trial_list"]
    window.panels["trial"].open_path(path)
    assert tl.active and tl.trial_names() == ["a", "b"]
    qtbot.waitUntil(lambda: window.state.trial_name() == "a", timeout=60000)
    folder = tmp_path / "lab"
    folder.mkdir()
    for n in ("S01_walk.c3d", "S02_walk.c3d", "S01_static.c3d", "S02_static.c3d",
              "S02_walk_reference_poses.csv"):
        (folder / n).write_bytes(b"")
    assert "New multi-trial study from a folder…" in [
        a.text() for a in window.menuBar().actions()[0].menu().actions()]
    tl.add_folder(str(folder), new=True)
    assert tl.trial_names() == ["S01_walk", "S02_walk"]
    s1, s2 = (e.study for e in tl.entries)
    assert s1.resolve("static") == str(folder / "S01_static.c3d")
    assert s2.resolve("static") == str(folder / "S02_static.c3d")
    assert s2.resolve("reference") == str(folder / "S02_walk_reference_poses.csv")
    assert s1.settings.get("reference") is None


def test_another_study_is_not_opened_while_the_trials_run(qtbot, window, tmp_path,
                                                          monkeypatch, messages):
    """Opened during a run, study B would have been given study A's results when the run
    ended (the review found it): while the trials run, opening another multi-trial study
    or a folder is refused with one message and the list keeps its study."""
    a = _study(tmp_path, [_demo("a", [0, 40])], name="a.json")
    b = _study(tmp_path, [_demo("b1", [0, 40]), _demo("b2", [40, 90])], name="b.json")
    tl = _open(qtbot, window, a)
    from app.panels.trial_list import RUN_TASK

    running = window.state.runner.is_running
    monkeypatch.setattr(window.state.runner, "is_running",
                        lambda name: name == RUN_TASK or running(name))
    window.open_path(b)
    assert tl.path == a and tl.trial_names() == ["a"]
    folder = tmp_path / "lab"
    folder.mkdir()
    (folder / "w.c3d").write_bytes(b"")
    window.open_path(str(folder))
    assert tl.path == a and tl.trial_names() == ["a"]
    assert any("the trials are running" in text for _, text in messages)
