"""One autosave per window: a clean exit or another window never removes a crashed
window's work; stale temporary folders of killed processes are cleaned; a full disk
turns autosave off instead of stopping the application."""

import errno
import json
import os
import subprocess
import sys
import tempfile
import textwrap

import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


def _dead_pid():
    """The pid of a process that has exited (and been reaped)."""
    p = subprocess.Popen([sys.executable, "-c", "pass"])
    p.wait()
    return p.pid


def _fake_crashed_session(folder, settings, pid, n=1, saved=1000.0, name=None):
    """The files a window of process ``pid`` leaves when it is killed."""
    settings = dict(settings, name=name or settings.get("name"))
    doc = {"format": "kneemko-autosave", "saved": saved, "source": None, "dirty": True,
           "settings": settings}
    os.makedirs(folder, exist_ok=True)
    path = os.path.join(folder, f"autosave-{pid}-{n}.json")
    with open(path, "w", encoding="utf-8") as fh:
        json.dump(doc, fh)
    with open(os.path.join(folder, f"session-{pid}-{n}.lock"), "w", encoding="utf-8") as fh:
        json.dump({"pid": pid, "since": saved}, fh)
    return path


def _window(qtbot, folder, demo_path=None):
    from app.main_window import MainWindow

    w = MainWindow(session_folder=str(folder))
    qtbot.addWidget(w)
    w.autosave.start()
    if demo_path:
        with qtbot.waitSignal(w.state.sig_study_loaded, timeout=60000):
            w.open_path(demo_path)
    return w


@pytest.fixture
def demo_settings(demo_path):
    from app.session import absolute_settings
    from solver.study.study_file import Study

    return absolute_settings(Study.load(demo_path))


def test_two_windows_have_two_autosaves_and_a_clean_exit_removes_only_its_own(
        qtbot, tmp_path, demo_path):
    a = _window(qtbot, tmp_path, demo_path)
    b = _window(qtbot, tmp_path, demo_path)
    assert a.autosave.path != b.autosave.path
    assert os.path.exists(a.autosave.path) and os.path.exists(b.autosave.path)
    b.state.set_w(4e-9)
    qtbot.waitUntil(lambda: json.load(open(b.autosave.path))["settings"]["elastic"]["w"]
                    == pytest.approx(4e-9), timeout=5000)
    a.close()
    assert not os.path.exists(a.autosave.path) and not os.path.exists(a.autosave.lock)
    assert os.path.exists(b.autosave.path) and os.path.exists(b.autosave.lock)
    b.close()
    assert os.listdir(tmp_path) == []


def test_a_killed_sessions_work_survives_another_windows_clean_exit(qtbot, tmp_path,
                                                                     demo_path, demo_settings):
    # Before: every window wrote <folder>/autosave.json and a clean exit deleted it.
    dead = _dead_pid()
    crashed = _fake_crashed_session(tmp_path, dict(demo_settings, models=["hinge"]), dead)
    w = _window(qtbot, tmp_path, demo_path)
    w.state.set_w(2e-9)
    qtbot.wait(700)  # past the autosave delay
    w.close()
    assert os.path.exists(crashed)
    from app.main import _recovery
    from app.main_window import MainWindow

    nxt = MainWindow(session_folder=str(tmp_path))
    qtbot.addWidget(nxt)
    found = nxt.autosave.pending_recoveries()
    assert [e["path"] for e in found] == [crashed] and found[0]["pid"] == dead
    study = _recovery(nxt, "yes")
    assert study.settings["models"] == ["hinge"]
    # The recovered autosave goes once the new window's own autosave holds the study.
    assert os.path.exists(crashed)
    nxt.autosave.start()
    with qtbot.waitSignal(nxt.state.sig_study_loaded, timeout=60000):
        nxt.state.load(study)
    assert not os.path.exists(crashed)
    assert json.load(open(nxt.autosave.path))["settings"]["models"] == ["hinge"]


def test_a_dead_process_that_had_our_pid_is_recovered_not_overwritten(qtbot, tmp_path,
                                                                     demo_path,
                                                                     demo_settings):
    # Pids are reused (in a container KneeMKO may get the same pid at every start).
    from app.session import _counter

    n = next(_counter) + 1
    crashed = _fake_crashed_session(tmp_path, demo_settings, os.getpid(), n=n,
                                    name="before the crash")
    before = open(crashed, "rb").read()
    w = _window(qtbot, tmp_path, demo_path)
    assert w.autosave.path != crashed
    assert [e["path"] for e in w.autosave.pending_recoveries()] == [crashed]
    w.close()
    assert open(crashed, "rb").read() == before


def test_a_running_sessions_autosave_is_not_offered(qtbot, tmp_path, demo_settings):
    # A live process (this one's parent) owns the autosave: not a crash.
    _fake_crashed_session(tmp_path, demo_settings, os.getppid())
    from app.main_window import MainWindow

    w = MainWindow(session_folder=str(tmp_path))
    qtbot.addWidget(w)
    assert w.autosave.pending_recoveries() == []


def test_recovery_lists_every_dead_session_and_yes_takes_the_newest(qtbot, tmp_path,
                                                                    demo_settings,
                                                                    monkeypatch):
    import app.main as main
    from app.dialogs.recovery_dialog import RecoveryDialog
    from app.main_window import MainWindow

    old = _fake_crashed_session(tmp_path, demo_settings, _dead_pid(), saved=1000.0,
                                name="older work")
    new = _fake_crashed_session(tmp_path, demo_settings, _dead_pid(), n=2, saved=2000.0,
                                name="newer work")
    w = MainWindow(session_folder=str(tmp_path))
    qtbot.addWidget(w)
    entries = w.autosave.pending_recoveries()
    assert [e["path"] for e in entries] == [new, old]
    dialog = RecoveryDialog(entries)
    qtbot.addWidget(dialog)
    texts = [dialog.list.item(i).text() for i in range(dialog.list.count())]
    assert len(texts) == 2 and "newer work" in texts[0] and "older work" in texts[1]
    assert dialog.selected() is entries[0]
    assert main._recovery(w, "yes").settings["name"] == "newer work"
    # "ask": the user picks the older one in the list; the other stays for later.
    w2 = MainWindow(session_folder=str(tmp_path))
    qtbot.addWidget(w2)
    monkeypatch.setattr(main, "choose_recovery", lambda win, e: ("recover", e[1]))
    assert main._recovery(w2, "ask").settings["name"] == "older work"
    monkeypatch.setattr(main, "choose_recovery", lambda win, e: ("later", None))
    assert main._recovery(w2, "ask") is None and os.path.exists(old) and os.path.exists(new)
    assert main._recovery(w2, "no") is None and os.path.exists(old) and os.path.exists(new)
    monkeypatch.setattr(main, "choose_recovery", lambda win, e: ("discard", None))
    assert main._recovery(w2, "ask") is None
    assert not os.path.exists(old) and not os.path.exists(new)


def test_damaged_autosaves_do_not_stop_the_start(qtbot, tmp_path, demo_settings):
    from app.dialogs.recovery_dialog import RecoveryDialog
    from app.main_window import MainWindow

    dead = _dead_pid()
    odd = _fake_crashed_session(tmp_path, demo_settings, dead, n=1)
    doc = json.load(open(odd))
    doc["saved"] = "yesterday"
    json.dump(doc, open(odd, "w"))
    huge = _fake_crashed_session(tmp_path, demo_settings, dead, n=2, saved=1e300)
    cut = tmp_path / f"autosave-{dead}-3.json"
    cut.write_text('{"format": "kneemko-autosave", "sett')
    (tmp_path / f"autosave-{dead}-4.json").write_text("[1, 2]")
    w = MainWindow(session_folder=str(tmp_path))
    qtbot.addWidget(w)
    entries = w.autosave.pending_recoveries()
    assert [e["path"] for e in entries] == [huge, odd]
    dialog = RecoveryDialog(entries)
    qtbot.addWidget(dialog)
    assert "unknown time" in dialog.list.item(0).text()
    assert cut.exists()  # unreadable: not offered, not deleted either


def test_an_autosave_of_the_previous_version_is_still_recovered(qtbot, tmp_path,
                                                                demo_settings):
    from app.main import _recovery
    from app.main_window import MainWindow

    with open(tmp_path / "autosave.json", "w", encoding="utf-8") as fh:
        json.dump({"format": "kneemko-autosave", "saved": 5.0, "source": None,
                   "settings": dict(demo_settings, name="legacy")}, fh)
    with open(tmp_path / "session.lock", "w", encoding="utf-8") as fh:
        json.dump({"pid": _dead_pid()}, fh)
    w = MainWindow(session_folder=str(tmp_path))
    qtbot.addWidget(w)
    assert _recovery(w, "yes").settings["name"] == "legacy"


BENCH_LIKE = textwrap.dedent("""
    import os, sys
    os.environ["QT_QPA_PLATFORM"] = "offscreen"
    os.environ["KNEEMKO_SESSION_DIR"] = sys.argv[1]
    import app.bench_gui as bench
    folders = []
    def only_open_and_close(session_folder):
        from app.environment import demo_study_path
        from PySide6.QtWidgets import QApplication
        from app.main_window import MainWindow
        app = QApplication.instance() or QApplication([])
        win = MainWindow(session_folder=session_folder)
        folders.append(win.autosave.folder)
        win.show()
        win.open_path(demo_study_path())
        import time
        t = time.time()
        while win.state.prepared is None and time.time() - t < 60:
            app.processEvents()
        win.autosave.save_now()
        win.close()
    bench._bench = only_open_and_close
    bench.main()
    print(folders[0])
""")


def test_the_gui_benchmark_never_touches_the_users_autosaves(tmp_path, demo_settings):
    crashed = _fake_crashed_session(tmp_path, demo_settings, _dead_pid())
    (tmp_path / "autosave.json").write_text("{}")  # the name every window used before
    before = {n: open(tmp_path / n, "rb").read() for n in os.listdir(tmp_path)}
    proc = subprocess.run([sys.executable, "-c", BENCH_LIKE, str(tmp_path)], cwd=ROOT,
                          capture_output=True, text=True, timeout=180)
    assert proc.returncode == 0, proc.stderr[-2000:]
    used = proc.stdout.strip().splitlines()[-1]
    assert os.path.realpath(used) != os.path.realpath(tmp_path)
    assert not os.path.exists(used)  # its own folder, removed at the end
    assert {n: open(tmp_path / n, "rb").read() for n in os.listdir(tmp_path)} == before
    assert os.path.exists(crashed)


# -------------------------------------------------------------- temporary folders
def test_stale_synthetic_folders_of_dead_processes_are_cleaned_at_start(tmp_path,
                                                                        monkeypatch):
    from app.dialogs import synthetic_dialog as sd

    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))
    dead, alive = _dead_pid(), os.getppid()
    stale = tmp_path / f"kneemko_synthetic_{dead}_abcd1234"
    running = tmp_path / f"kneemko_synthetic_{alive}_abcd1234"
    needed = tmp_path / f"kneemko_synthetic_{dead}_zzzz9999"
    old_style = tmp_path / "kneemko_synthetic_abcd1234"  # no pid: not certainly dead
    lookalike = tmp_path / f"kneemko_synthetic_{dead}_user-notes"
    for d in (stale, running, needed, old_style, lookalike):
        d.mkdir()
        (d / "study.json").write_text("{}")
    users = tmp_path / "elsewhere"
    users.mkdir()
    link = tmp_path / f"kneemko_synthetic_{dead}_link0000"
    link.symlink_to(users, target_is_directory=True)
    same_pid = tmp_path / f"kneemko_synthetic_{os.getpid()}_abcd1234"  # an earlier process
    same_pid.mkdir()
    mine = sd.session_dir()
    assert os.path.basename(mine).startswith(f"kneemko_synthetic_{os.getpid()}_")
    removed = sd.clean_stale_session_dirs(keep=[str(needed / "study.json")])
    assert sorted(removed) == sorted([str(stale), str(same_pid)])
    assert not stale.exists() and not same_pid.exists()
    for d in (running, needed, old_style, lookalike, users, link):
        assert d.exists()
    assert os.path.isdir(mine)
    assert sd.is_session_path(os.path.join(mine, "study.json"))
    assert not sd.is_session_path(str(users))


def test_the_start_cleans_them_but_keeps_what_an_autosave_still_needs(qtbot, tmp_path,
                                                                      monkeypatch,
                                                                      demo_settings):
    import app.main as main
    from app.main_window import MainWindow

    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path / "tmp"))
    (tmp_path / "tmp").mkdir()
    dead = _dead_pid()
    stale = tmp_path / "tmp" / f"kneemko_synthetic_{dead}_abcd1234"
    needed = tmp_path / "tmp" / f"kneemko_synthetic_{dead}_efgh5678"
    for d in (stale, needed):
        d.mkdir()
    _fake_crashed_session(tmp_path / "session", dict(demo_settings,
                                                     trial=str(needed / "dynamic.c3d")), dead)
    w = MainWindow(session_folder=str(tmp_path / "session"))
    qtbot.addWidget(w)
    main._clean_temporary_folders(w)
    assert not stale.exists() and needed.exists()


# -------------------------------------------------------------------- full disk
def _full_disk(monkeypatch):
    import app.session

    def full(path, text):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(app.session, "atomic_write_text", full)


def test_a_full_disk_turns_autosave_off_and_the_window_says_so(qtbot, tmp_path, demo_path,
                                                               monkeypatch):
    _full_disk(monkeypatch)
    from app.main_window import MainWindow

    w = MainWindow(session_folder=str(tmp_path / "session"))
    qtbot.addWidget(w)
    w.show()
    assert w.autosave.start() is False
    assert "autosave is off" in w.autosave.error.lower()
    assert "autosave is off" in w.message.text().lower() and w.autosave_label.isVisible()
    with qtbot.waitSignal(w.state.sig_study_loaded, timeout=60000):
        w.open_path(demo_path)  # loading autosaves: no exception either
    assert w.state.study is not None
    monkeypatch.undo()  # space again: autosave comes back
    assert w.autosave.save_now() and not w.autosave_label.isVisible()
    assert os.path.exists(w.autosave.path)


def test_a_session_folder_that_cannot_be_created_does_not_stop_the_window(qtbot, tmp_path):
    from app.main_window import MainWindow

    blocker = tmp_path / "not-a-folder"
    blocker.write_text("a file where the session folder should be")
    w = MainWindow(session_folder=str(blocker / "session"))
    qtbot.addWidget(w)
    assert w.autosave.start() is False and not w.autosave.enabled


FULL_DISK_START = textwrap.dedent("""
    import errno, os, sys
    os.environ["QT_QPA_PLATFORM"] = "offscreen"
    os.environ["KNEEMKO_SESSION_DIR"] = sys.argv[1]
    import solver.files
    def full(*args, **kwargs):
        raise OSError(errno.ENOSPC, "No space left on device")
    solver.files.atomic_write_text = full
    import app.session
    app.session.atomic_write_text = full
    from app.main import run_gui
    sys.exit(run_gui(["--screenshot", sys.argv[2]]))
""")


def test_the_application_starts_on_a_full_disk(tmp_path):
    # Before: writing the session lock raised and the application died at start.
    png = tmp_path / "w.png"
    proc = subprocess.run([sys.executable, "-c", FULL_DISK_START, str(tmp_path / "s"),
                           str(png)], cwd=ROOT, capture_output=True, text=True, timeout=180)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert png.exists() and "autosave is off" in proc.stderr
