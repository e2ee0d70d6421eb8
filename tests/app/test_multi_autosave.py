"""A multi-trial study's list edits are autosaved (issue 13): trials added or removed,
labels, shared settings; debounced, atomic, only in KneeMKO's session folder, never over
the study file; after a crash the next start recovers the list with its labels."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap

import pytest

from solver.resources import resource_path
from solver.study.study_file import FORMAT

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
DEMO_DIR = os.path.dirname(str(resource_path("demo", "study.json")))


def _demo(name, crop, **labels):
    return {"name": name, "trial": os.path.join(DEMO_DIR, "dynamic.c3d"),
            "static": os.path.join(DEMO_DIR, "static.c3d"),
            "reference": os.path.join(DEMO_DIR, "reference_poses.csv"),
            "static_reference": os.path.join(DEMO_DIR, "static_reference_poses.csv"),
            "marker_set": os.path.join(DEMO_DIR, "markerset.json"), "crop": crop,
            "labels": labels}


@pytest.fixture
def study_file(tmp_path):
    """The user's multi-trial study: two demo stretches."""
    path = tmp_path / "mine" / "two.json"
    path.parent.mkdir()
    path.write_text(json.dumps({"format": FORMAT, "name": "two stairs",
                                "models": ["none", "hinge"],
                                "trials": [_demo("a", [0, 40], subject="S1", task="stair"),
                                           _demo("b", [40, 90], subject="S2", task="stair")]},
                               indent=2))
    return path


CRASHING = textwrap.dedent("""
    import os, signal, sys
    os.environ["QT_QPA_PLATFORM"] = "offscreen"
    from app.environment import headless_environment
    headless_environment()
    from PySide6.QtCore import QTimer
    from PySide6.QtWidgets import QApplication
    from app.main_window import MainWindow
    app = QApplication([])
    win = MainWindow(session_folder=sys.argv[1])
    win.autosave.start()
    tl = win.panels["trial_list"]
    win.open_path(sys.argv[2])
    assert tl.active
    tl.set_label("a", "task", "stair up")
    tl.set_label("b", "subject", "S9")
    assert tl.add_files([sys.argv[3]])
    # Killed without any chance to clean up, after the autosave delay; never saved.
    QTimer.singleShot(1500, lambda: os.kill(os.getpid(), signal.SIGKILL))
    app.exec()
""")


def test_after_a_crash_the_list_comes_back_with_its_labels_and_added_trial(
        qtbot, tmp_path, study_file):
    folder = tmp_path / "session"
    before = study_file.read_bytes()
    added = os.path.join(DEMO_DIR, "dynamic.c3d")
    proc = subprocess.run([sys.executable, "-c", CRASHING, str(folder), str(study_file), added],
                          cwd=ROOT, capture_output=True, text=True, timeout=180)
    assert proc.returncode != 0, proc.stderr[-2000:]  # killed
    assert study_file.read_bytes() == before  # the user's file: untouched
    from app.dialogs.recovery_dialog import describe
    from app.main import _recovery
    from app.main_window import MainWindow

    win = MainWindow(session_folder=str(folder))
    qtbot.addWidget(win)
    entries = win.autosave.pending_recoveries()
    assert len(entries) == 1 and entries[0]["source"] == str(study_file)
    line = describe(entries[0])
    assert "two stairs (3 trials)" in line and "unsaved changes" in line
    crashed = entries[0]["path"]
    # As app.main starts: recover, take the lock, load what recovery gives.
    study = _recovery(win, "yes")
    assert study is not None
    win.autosave.start()
    tl = win.panels["trial_list"]
    with qtbot.waitSignal(win.state.sig_study_loaded, timeout=60000):
        win.state.load(study)
    assert tl.active and tl.trial_names() == ["a", "b", "dynamic"]
    assert [e.labels for e in tl.entries] == [
        {"subject": "S1", "task": "stair up", "condition": None},
        {"subject": "S9", "task": "stair", "condition": None},
        {"subject": None, "task": None, "condition": None}]
    assert tl.entries[2].study.resolve("trial") == added
    assert win.state.trial_name() == "a" and tl.path == str(study_file)
    assert study_file.read_bytes() == before
    # The recovered work is in this window's own autosave now; the crashed one goes.
    qtbot.waitUntil(lambda: not os.path.exists(crashed), timeout=5000)
    doc = json.load(open(win.autosave.path))
    assert [t["name"] for t in doc["settings"]["trials"]] == ["a", "b", "dynamic"]
    # Save writes the recovered list to the study file it came from.
    assert win.save_study() == str(study_file)
    saved = json.loads(study_file.read_text())
    assert [t.get("labels", {}).get("task") for t in saved["trials"]] == ["stair up", "stair",
                                                                          None]
    win.autosave.clean_exit()


def test_list_edits_are_autosaved_once_per_burst_and_never_over_the_study_file(
        qtbot, tmp_path, study_file, demo_path, monkeypatch):
    import app.session
    from app.main_window import MainWindow

    before = study_file.read_bytes()
    writes = []
    real = app.session.atomic_write_text
    monkeypatch.setattr(app.session, "atomic_write_text",
                        lambda path, text: (writes.append(path), real(path, text))[1])
    win = MainWindow(session_folder=str(tmp_path / "session"))
    qtbot.addWidget(win)
    win.autosave.start()
    tl = win.panels["trial_list"]
    win.open_path(str(study_file))
    qtbot.waitUntil(lambda: win.state.trial_name() == "a", timeout=60000)
    path = win.autosave.path

    def saved():
        return json.load(open(path))

    assert saved()["source"] == str(study_file) and saved()["dirty"] is False
    assert [t["name"] for t in saved()["settings"]["trials"]] == ["a", "b"]
    del writes[:]
    for k in range(5):  # a burst of edits: one write, a moment after the last
        tl.set_label("a", "condition", f"c{k}")
    assert writes == []
    qtbot.waitUntil(lambda: bool(writes), timeout=5000)
    qtbot.wait(700)
    assert writes == [path]
    doc = saved()
    assert doc["dirty"] is True
    trials = doc["settings"]["trials"]
    assert trials[0]["labels"]["condition"] == "c4"
    assert all(os.path.isabs(t["trial"]) for t in trials)  # opens again from anywhere
    # Removing a trial and an edit of a shared setting are autosaved too.
    tl.table.selectRow(1)
    tl.remove_selected()
    qtbot.waitUntil(lambda: [t["name"] for t in saved()["settings"]["trials"]] == ["a"],
                    timeout=5000)
    win.state.set_w(3e-9)
    qtbot.waitUntil(lambda: saved()["settings"].get("elastic", {}).get("w") == 3e-9,
                    timeout=5000)
    assert study_file.read_bytes() == before  # only ever the session folder
    assert all(os.path.dirname(p) == str(tmp_path / "session") for p in writes)
    # Another (single-trial) study opened: the autosave holds that one again.
    with qtbot.waitSignal(win.state.sig_study_loaded, timeout=60000):
        win.open_path(demo_path)
    qtbot.waitUntil(lambda: "trials" not in saved()["settings"], timeout=5000)
    assert not tl.active
    win.autosave.clean_exit()


def test_the_files_a_multi_trial_autosave_names_are_kept_at_start(tmp_path):
    # The start removes dead sessions' temporary folders except those an autosave names.
    from app.session import autosave_files

    doc = {"format": "kneemko-autosave", "saved": 1.0, "source": None, "settings": {
        "format": FORMAT, "marker_set": "/tmp/shared.json",
        "trials": [{"trial": "/tmp/kneemko_synthetic_1_a/dynamic.c3d",
                    "static": "/tmp/kneemko_synthetic_1_a/static.c3d"},
                   {"trial": "/x/b.mat", "reference": "trial"}]}}
    (tmp_path / "autosave-1-1.json").write_text(json.dumps(doc))
    got = autosave_files(str(tmp_path))
    for p in ("/tmp/shared.json", "/tmp/kneemko_synthetic_1_a/dynamic.c3d",
              "/tmp/kneemko_synthetic_1_a/static.c3d", "/x/b.mat"):
        assert p in got
