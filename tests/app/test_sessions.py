"""Sessions: autosave and crash recovery, atomic saves, moved files, preferences."""

import json
import os
import shutil
import subprocess
import sys
import textwrap

import pytest

from solver.study.study_file import Study

CRASHING_SESSION = textwrap.dedent("""
    import os, signal, sys
    os.environ["QT_QPA_PLATFORM"] = "offscreen"
    os.environ["KNEEMKO_SESSION_DIR"] = sys.argv[1]
    from app.environment import demo_study_path, headless_environment
    headless_environment()
    from PySide6.QtCore import QTimer
    from PySide6.QtWidgets import QApplication
    from app.main_window import MainWindow
    app = QApplication([])
    win = MainWindow()
    win.autosave.start()
    def edit():
        s = win.state
        s.set_models(["none", "hinge", "elastic"])
        s.set_w(3e-9)
        s.set_stiffness_value(4, 5, 1.5)
        # Killed without any chance to clean up, after the autosave delay.
        QTimer.singleShot(1500, lambda: os.kill(os.getpid(), signal.SIGKILL))
    win.state.sig_study_loaded.connect(edit)
    win.open_path(demo_study_path())
    app.exec()
""")

RECOVERING_SESSION = textwrap.dedent("""
    import json, os, sys
    os.environ["QT_QPA_PLATFORM"] = "offscreen"
    os.environ["KNEEMKO_SESSION_DIR"] = sys.argv[1]
    from app.main import _recovery, headless_environment
    headless_environment()
    from PySide6.QtWidgets import QApplication
    from app.main_window import MainWindow
    app = QApplication([])
    win = MainWindow()
    study = _recovery(win, "yes")
    print(json.dumps(None if study is None else study.settings))
""")


def _python(code, *args):
    return subprocess.run([sys.executable, "-c", code, *args], capture_output=True, text=True,
                          timeout=180, cwd=os.path.dirname(os.path.dirname(__file__)))


def test_killed_session_is_recovered_with_its_unsaved_edits(tmp_path):
    crashed = _python(CRASHING_SESSION, str(tmp_path))
    assert crashed.returncode != 0  # killed by SIGKILL
    names = sorted(os.listdir(tmp_path))  # the killed window's own autosave and lock
    assert len(names) == 2 and names[0].startswith("autosave-") and names[1].startswith(
        "session-")
    out = _python(RECOVERING_SESSION, str(tmp_path))
    assert out.returncode == 0, out.stderr
    settings = json.loads(out.stdout.strip().splitlines()[-1])
    assert settings["models"] == ["none", "hinge", "elastic"]
    assert settings["elastic"]["w"] == pytest.approx(3e-9)
    S = settings["elastic"]["stiffness"]
    assert S["upper_triangle"][4][1] == pytest.approx(1.5)  # AP-PD
    assert S["provenance_upper_triangle"][4][1] == "user"
    assert os.path.isabs(settings["trial"]) and os.path.exists(settings["trial"])


def test_clean_exit_leaves_nothing_to_recover(qtbot, tmp_path, demo_path):
    from app.main_window import MainWindow

    win = MainWindow(session_folder=str(tmp_path))
    qtbot.addWidget(win)
    win.autosave.start()
    with qtbot.waitSignal(win.state.sig_study_loaded, timeout=60000):
        win.open_path(demo_path)
    assert os.path.exists(win.autosave.path) and os.path.exists(win.autosave.lock)
    win.close()
    assert os.listdir(tmp_path) == []
    assert MainWindow(session_folder=str(tmp_path)).autosave.pending_recoveries() == []


def test_interrupted_save_leaves_the_previous_study_intact(tmp_path, demo_path, monkeypatch):
    import solver.trials.poses_csv as pc

    study = Study.load(demo_path)
    target = tmp_path / "study.json"
    study.save(target)
    before = target.read_text()
    study.settings["elastic"]["w"] = 5e-9

    def crash(*a, **k):
        raise OSError("power cut")

    monkeypatch.setattr(pc.os, "replace", crash)
    with pytest.raises(OSError):
        study.save(target)
    assert target.read_text() == before
    assert [p for p in os.listdir(tmp_path) if p.startswith(".tmp-")] == []


def test_a_study_whose_files_moved_asks_for_them(qtbot, tmp_path, demo_path):
    from app.main_window import MainWindow

    folder = tmp_path / "study"
    shutil.copytree(os.path.dirname(demo_path), folder)
    moved = tmp_path / "elsewhere" / "walk.c3d"
    moved.parent.mkdir()
    shutil.move(str(folder / "dynamic.c3d"), moved)
    win = MainWindow(session_folder=str(tmp_path / "session"))
    qtbot.addWidget(win)
    asked = []
    win.locate_file = lambda key, path: asked.append((key, path)) or None
    win.open_path(str(folder / "study.json"))
    assert asked and asked[0][0] == "trial" and asked[0][1].endswith("dynamic.c3d")
    assert "dynamic.c3d" in win.last_error and win.state.study is None
    win.locate_file = lambda key, path: str(moved)
    with qtbot.waitSignal(win.state.sig_study_loaded, timeout=60000):
        win.open_path(str(folder / "study.json"))
    assert win.state.study.resolve("trial") == str(moved)
    saved = win.save_study(path=str(folder / "study.json"))
    assert json.loads(open(saved).read())["trial"] == os.path.relpath(moved, folder)


def test_window_layout_persists_in_qsettings(qtbot, tmp_path):
    from PySide6.QtCore import QSettings

    from app.main_window import MainWindow

    QSettings.setDefaultFormat(QSettings.IniFormat)
    QSettings.setPath(QSettings.IniFormat, QSettings.UserScope, str(tmp_path))
    win = MainWindow(session_folder=str(tmp_path / "s"))
    qtbot.addWidget(win)
    win.resize(1234, 777)
    win.close()
    st = QSettings("KneeMKO", "KneeMKO")
    assert st.value("window/geometry") is not None and st.value("window/state") is not None
