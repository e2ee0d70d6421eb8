"""The window's File menu never loses a user's work: export and save."""

import errno
import json
import os
import shutil

import pytest

from solver.study.study_file import Study


@pytest.fixture
def solved_window(qtbot, tmp_path, demo_path):
    """A main window with the demo study loaded and two quick models solved."""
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
    w.state.cancel()
    w.state.runner.wait(5000)


def _dialog_returns(monkeypatch, path, chosen=""):
    """Monkeypatch the save-file dialog; returns the list of its calls."""
    import app.main_window as mw

    calls = []

    def ask(*args, **kwargs):
        calls.append(args)
        return (str(path) if path else "", chosen)

    monkeypatch.setattr(mw.QFileDialog, "getSaveFileName", ask)
    return calls


def test_file_export_action_asks_for_a_file_and_writes_the_report(qtbot, solved_window,
                                                                  tmp_path, monkeypatch):
    # Before: triggered(bool) called export_report(False): a TypeError, nothing written.
    w = solved_window
    calls = _dialog_returns(monkeypatch, tmp_path / "r", "HTML (*.html)")
    w.act_export.trigger()
    assert len(calls) == 1
    out = tmp_path / "r.html"
    # The export runs in the background (app/export.py): wait for its end.
    from app.export import export_of

    qtbot.waitUntil(lambda: not export_of(w.state).running, timeout=120000)
    assert out.exists() and "KneeMKO report" in out.read_text(encoding="utf-8")
    assert (tmp_path / "r_results" / "statistics.csv").exists()
    assert "Report written" in w.message.text()


def test_export_never_replaces_a_results_folder_kneemko_did_not_write(qtbot, solved_window,
                                                                     tmp_path):
    w = solved_window
    mine = tmp_path / "thesis_results"
    mine.mkdir()
    (mine / "thesis.txt").write_text("three years of work", encoding="utf-8")
    out = tmp_path / "thesis.pdf"
    assert w.export_report(str(out)) == str(out)
    assert sorted(os.listdir(mine)) == ["thesis.txt"]
    assert (mine / "thesis.txt").read_text(encoding="utf-8") == "three years of work"
    beside = tmp_path / "thesis_results-2"
    assert (beside / "statistics.csv").exists()
    assert out.read_bytes().startswith(b"%PDF")
    assert "thesis_results-2" in w.message.text() and "left as it is" in w.message.text()
    # A second export replaces KneeMKO's own folder beside it, not the user's.
    assert w.export_report(str(out)) == str(out)
    assert sorted(os.listdir(mine)) == ["thesis.txt"]
    assert not (tmp_path / "thesis_results-3").exists()


@pytest.mark.parametrize("where", ["results", "report"])
def test_a_failed_export_shows_one_message_and_the_app_lives(qtbot, solved_window, tmp_path,
                                                           monkeypatch, where):
    import app.report
    import solver.study.results

    w = solved_window

    def full(*args, **kwargs):
        raise OSError(errno.ENOSPC, "No space left on device")

    if where == "results":
        monkeypatch.setattr(solver.study.results, "write_results", full)
    else:  # the report file cannot be written (the export no longer calls write_report)
        monkeypatch.setattr(app.report, "atomic_write", full)
    out = tmp_path / "r.pdf"
    assert w.export_report(str(out)) is None
    assert str(out) in w.last_error and "No space left" in w.last_error
    assert not out.exists()
    monkeypatch.undo()
    assert w.export_report(str(out)) == str(out)  # still usable


def _synthetic_study(qtbot, window, demo_path):
    """The demo study placed in a KneeMKO temporary folder (as the synthetic dialog does)."""
    from app.dialogs.synthetic_dialog import session_dir

    folder = session_dir()
    for name in os.listdir(os.path.dirname(demo_path)):
        src = os.path.join(os.path.dirname(demo_path), name)
        if os.path.isfile(src):
            shutil.copy(src, folder)
    with qtbot.waitSignal(window.state.sig_study_loaded, timeout=60000):
        window.open_path(os.path.join(folder, "study.json"))
    return folder


def test_saving_a_synthetic_study_asks_where_and_keeps_its_files(qtbot, window, tmp_path,
                                                                 demo_path, monkeypatch):
    # Before: Save wrote into the temporary folder, removed when the application exits.
    folder = _synthetic_study(qtbot, window, demo_path)
    before = sorted(os.listdir(folder))
    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "dynamic.c3d").write_bytes(b"the user's own trial")
    calls = _dialog_returns(monkeypatch, mine / "synthetic")
    saved = window.save_study()
    assert len(calls) == 1 and saved == str(mine / "synthetic.json")
    assert sorted(os.listdir(folder)) == before  # nothing written in the temporary folder
    assert (mine / "dynamic.c3d").read_bytes() == b"the user's own trial"
    shutil.rmtree(folder)  # what happens at exit
    study = Study.load(saved)
    for key in ("trial", "static", "reference", "static_reference", "marker_set"):
        p = study.resolve(key)
        if p and p != "trial" and not str(p).startswith("preset:"):
            assert os.path.exists(p) and os.path.dirname(p) == str(mine), (key, p)
    assert study.resolve("trial") != str(mine / "dynamic.c3d")
    doc = json.loads(open(saved, encoding="utf-8").read())
    assert not os.path.isabs(doc["trial"])  # relative: the folder can be moved
    # Save again: the chosen file, no question.
    assert window.save_study() == saved and len(calls) == 1


def test_save_as_into_a_temporary_folder_is_refused(qtbot, window, demo_path, monkeypatch):
    folder = _synthetic_study(qtbot, window, demo_path)
    _dialog_returns(monkeypatch, os.path.join(folder, "again.json"))
    assert window.save_study(ask=True) is None
    assert "temporary" in window.last_error
    assert not os.path.exists(os.path.join(folder, "again.json"))


def test_saving_a_synthetic_study_keeps_its_truth_and_sta_free_markers(qtbot, window,
                                                                       tmp_path, monkeypatch):
    """A synthetic trial's truth (poses and the STA-free markers beside them) is copied
    with the study's other temporary files: the saved study showed no truth (it named a
    file removed at exit) before."""
    from app.dialogs.synthetic_dialog import session_dir
    from solver.synthetic.demo import make_demo

    folder = session_dir()
    make_demo(folder, truth=True, n_cycles=1)
    with qtbot.waitSignal(window.state.sig_study_loaded, timeout=60000):
        window.open_path(os.path.join(folder, "study.json"))
    truth = window.state.study.resolve("truth")
    assert truth and os.path.dirname(truth) == folder
    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "truth_poses.csv").write_text("the user's own file")  # never replaced
    _dialog_returns(monkeypatch, mine / "synthetic")
    saved = window.save_study()
    shutil.rmtree(folder)  # what happens at exit
    assert (mine / "truth_poses.csv").read_text() == "the user's own file"
    study = Study.load(saved)
    kept = study.resolve("truth")
    assert kept == str(mine / "truth_poses-2.csv") and os.path.isfile(kept)
    assert os.path.isfile(mine / "truth_poses-2.markers.json")  # the same new name
