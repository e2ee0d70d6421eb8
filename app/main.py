"""Start the desktop application: ``kneemko [FILE] [--screenshot PNG [--run]]``.

With no file the bundled demo study opens. ``--screenshot`` opens the file, with
``--run`` solves every chosen model and waits for the results, saves a picture of the
whole window (3D view included) and exits: used by tests and for documentation.

At start, the autosaves left by windows that did not close properly are offered for
recovery (``--recover ask``: one question, or a list to choose from when there are
several; ``yes``: the newest is recovered, the others are kept; ``no``: none is
recovered and all are kept for a later start). Then the temporary folders of synthetic
trials left by killed KneeMKO processes are removed (except those an autosave still
names). A full disk does not stop the start: autosave is off and the window says so.
"""

from __future__ import annotations

import argparse
import os
import sys

from .environment import demo_study_path, headless_environment


def _parser():
    p = argparse.ArgumentParser(prog="kneemko", description="KneeMKO desktop application")
    p.add_argument("file", nargs="?", help="study (.json) or trial file; default: the demo")
    p.add_argument("--screenshot", metavar="PNG", help="save a screenshot of the window and exit")
    p.add_argument("--run", action="store_true", help="with --screenshot: run all models first")
    p.add_argument("--timeout", type=float, default=300.0, help="with --screenshot: seconds")
    p.add_argument("--recover", choices=("ask", "yes", "no"), default="ask",
                   help="after a crash: recover unsaved work (ask: choose, from a list when "
                        "several windows crashed; yes: the newest; no: none, all kept for "
                        "later; default: ask)")
    return p


def run_gui(argv):
    """Open the main window; returns the exit code."""
    args = _parser().parse_args(argv)
    path = args.file or demo_study_path()
    if not os.path.exists(path):  # before any window: a mistyped name costs nothing
        print(f"kneemko: {path}: file not found", file=sys.stderr)
        return 1
    # The demo is prepared while the window is built (not for --screenshot, which
    # opens the file itself once it listens for the result).
    app, win, early = start_window(path if args.file is None and not args.screenshot else None)
    recovered = None if args.screenshot else _recovery(win, args.recover)
    if not win.autosave.start():
        print(f"kneemko: {win.autosave.error}", file=sys.stderr)
    _clean_temporary_folders(win)
    win.interactive = None if not args.screenshot else False  # nobody answers a question
    if args.screenshot:
        win.resize(1920, 1200)  # a fixed size: documentation images look the same
    else:
        win.restore_layout()
    win.show()
    if not args.screenshot:
        if recovered is not None:
            win.autosave.source = recovered.path or None
            win.state.load(recovered)  # the demo's preparation, if still running, stops
        elif not early:
            win.open_path(path)
        return app.exec()
    from PySide6.QtCore import QTimer

    return _screenshot(app, win, path, args.screenshot, args.run, args.timeout, QTimer)


def start_window(early=None, session_folder=None, on_step=None):
    """The application and its main window, not shown yet.

    Parameters
    ----------
    early : str, optional
        The bundled demo study (or any study every file of which is present): it is read
        at once and prepared in a worker while the window and its panels are built (the
        trial's C3D files are read in child processes: that time overlaps the imports of
        the panels), so that it is on screen as soon as the window is. A study that
        cannot be read this way is left for ``MainWindow.open_path``.
    session_folder : str, optional
        Where the window autosaves (``MainWindow``'s default: the user's).
    on_step : callable(str), optional
        Told each step as it ends (``app.bench_gui`` times them).

    Returns
    -------
    app : QApplication
    win : MainWindow
    early : bool
        Whether ``early`` is being prepared (else nothing is opened yet).
    """
    step = on_step or (lambda name: None)
    headless_environment()
    from PySide6.QtWidgets import QApplication

    app = QApplication.instance() or QApplication([sys.argv[0]])
    app.setApplicationName("KneeMKO")
    app.setOrganizationName("KneeMKO")
    step("QApplication created")
    state = _early_state(early) if early else None
    step("study read, its preparation started")
    from .main_window import MainWindow

    step("main window imported")
    win = MainWindow(state=state, session_folder=session_folder)
    if state is not None:
        state.setParent(win)
        _opened_early(win, early)
        if state.runner.is_running():
            state.sig_busy.emit(True)  # said before the window listened: Cancel enabled
    step("window built")
    return app, win, state is not None


def _early_state(path):
    """A StudyState already preparing the study at ``path``, or None to open it later."""
    from solver.study.study_file import Study

    from .session import missing_files
    from .state import StudyState

    try:
        study = Study.load(path)
    except (ValueError, OSError):  # several trials, a bad file: open_path says why
        return None
    if missing_files(study):
        return None  # a moved file: open_path asks where it is
    # What the preparation imports on first use is imported here, in this thread: two
    # threads importing the same modules at once could meet in an import cycle while
    # this one imports the panels.
    import queue  # noqa: F401

    import solver.trials.c3d  # noqa: F401
    import solver.trials.reference  # noqa: F401

    state = StudyState()
    _numpy_solves_while_preparing(state)
    state.load(study)
    return state


def _numpy_solves_while_preparing(state):
    """The solver's compiled kernels (:mod:`solver.jit`) are not loaded during the start.

    Loading them (numba's import, the cached kernels) took 0.7 s of the demo's
    preparation in its worker, most of it holding the GIL the window's build needs, for
    one short marker-only solve that the numpy paths do in a few milliseconds. Until
    ``state``'s worker is idle (the study prepared, or its preparation failed or was
    cancelled) solves take the numpy paths (the same arithmetic, to rounding: the
    solver's tests compare them); then the automatic w, started once the window has
    painted the study, is the first to load the kernels, in its worker.
    """
    from solver import jit

    if not jit.suspend():  # off already (KNEEMKO_JIT=0, no numba): nothing to give back
        return

    def release():
        jit.resume()  # unless numba failed meanwhile
        state.runner.sig_idle.disconnect(release)

    state.runner.sig_idle.connect(release)


def _opened_early(win, path):
    """What ``MainWindow.open_path`` does beside loading, for a study loaded early."""
    try:
        from PySide6.QtCore import QSettings

        from .recent import add_recent

        folder = os.path.dirname(os.path.abspath(path))
        QSettings("KneeMKO", "KneeMKO").setValue("last_folder", folder)
        add_recent(path)
    except Exception:  # noqa: BLE001 - recent files are a convenience
        pass
    win.autosave.source = os.path.abspath(path)
    win.message.setText(f"Loading {path}…")


def _clean_temporary_folders(win):
    """Remove synthetic-trial folders of killed processes that no autosave needs."""
    from .dialogs.synthetic_dialog import clean_stale_session_dirs
    from .session import autosave_files

    try:
        clean_stale_session_dirs(keep=autosave_files(win.autosave.folder))
    except OSError as err:  # cleaning is a courtesy; never a reason not to start
        print(f"kneemko: temporary folders not cleaned ({err})", file=sys.stderr)


def choose_recovery(win, entries):
    """Ask which autosave to recover: ("recover", entry), ("discard", None) or ("later", None)."""
    from .dialogs.recovery_dialog import RecoveryDialog

    dialog = RecoveryDialog(entries, win)
    dialog.exec()
    return dialog.choice, (dialog.selected() if dialog.choice == "recover" else None)


def _recovery(win, mode):
    """The study to recover after a crash, if there is one and the user agrees.

    ``mode`` "yes" takes the newest autosave, "no" none, "ask" lets the user choose
    (:func:`choose_recovery`). Autosaves not recovered stay for a later start unless the
    user discards them; the recovered one is removed once this window's own autosave
    holds the study.
    """
    from .session import discard

    entries = win.autosave.pending_recoveries()
    if not entries or mode == "no":
        return None
    if mode == "yes":
        entry = entries[0]
    else:
        choice, entry = choose_recovery(win, entries)
        if choice == "discard":
            for e in entries:
                discard(e)
            return None
        if entry is None:
            return None
    try:
        study = win.autosave.recovered_study(entry["doc"])
    except Exception as err:  # noqa: BLE001 - a bad autosave must not stop the start
        print(f"kneemko: could not recover the autosaved study {entry['path']} ({err}); "
              "it is kept", file=sys.stderr)
        return None
    win.autosave.adopt(entry)
    print(f"kneemko: recovered the autosaved study ({entry['path']})", file=sys.stderr)
    return study


def save_window(app, win, png):
    """Grab the window to ``png`` once every panel has drawn what it shows (the 3D scene
    renders offscreen on request); returns whether the file was written."""
    app.processEvents()
    for panel in win.panels.values():
        refresh = getattr(panel, "render_now", None)
        if refresh:
            refresh()
    app.processEvents()
    return win.grab().save(str(png))


def _screenshot(app, win, path, png, run, timeout, QTimer):
    """Load, optionally run, wait for the results, grab the window to ``png``."""
    state = win.state
    status = {"code": None}

    def fail(message):
        print(f"kneemko --screenshot: {message}", file=sys.stderr)
        status["code"] = 1
        app.quit()

    def grab():
        view = getattr(win, "docks", {}).get("view")
        if view is not None:
            view.raise_()  # the 3D scene and the curves, not the trial's details
        if not save_window(app, win, png):
            fail(f"could not write {png}")
            return
        print(f"screenshot written to {png}")
        status["code"] = 0
        app.quit()

    def when_loaded():
        if run:
            pending = set(state.models())

            def on_result(code):
                pending.discard(code)
                if not pending:
                    QTimer.singleShot(300, grab)

            state.sig_result.connect(on_result)
            state.run_models()
        else:
            QTimer.singleShot(300, grab)

    state.sig_study_loaded.connect(when_loaded)
    state.sig_message.connect(lambda level, text: level == "error" and fail(text))
    QTimer.singleShot(int(timeout * 1000), lambda: fail(f"timed out after {timeout:g} s"))
    win.open_path(path)
    app.exec()
    return status["code"] if status["code"] is not None else 1
