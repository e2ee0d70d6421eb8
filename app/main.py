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
    headless_environment()
    from PySide6.QtCore import QTimer
    from PySide6.QtWidgets import QApplication

    from .main_window import MainWindow

    app = QApplication.instance() or QApplication([sys.argv[0]])
    app.setApplicationName("KneeMKO")
    app.setOrganizationName("KneeMKO")
    win = MainWindow()
    path = args.file or demo_study_path()
    if not os.path.exists(path):
        print(f"kneemko: {path}: file not found", file=sys.stderr)
        return 1
    recovered = None if args.screenshot else _recovery(win, args.recover)
    if not win.autosave.start():
        print(f"kneemko: {win.autosave.error}", file=sys.stderr)
    _clean_temporary_folders(win)
    if args.screenshot:
        win.resize(1920, 1200)  # a fixed size: documentation images look the same
    else:
        win.restore_layout()
    win.show()
    if not args.screenshot:
        if recovered is not None:
            win.autosave.source = recovered.path or None
            win.state.load(recovered)
        else:
            win.open_path(path)
        return app.exec()
    return _screenshot(app, win, path, args.screenshot, args.run, args.timeout, QTimer)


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


def _screenshot(app, win, path, png, run, timeout, QTimer):
    """Load, optionally run, wait for the results, grab the window to ``png``."""
    state = win.state
    status = {"code": None}

    def fail(message):
        print(f"kneemko --screenshot: {message}", file=sys.stderr)
        status["code"] = 1
        app.quit()

    def grab():
        app.processEvents()
        for panel in win.panels.values():
            refresh = getattr(panel, "render_now", None)
            if refresh:
                refresh()
        app.processEvents()
        ok = win.grab().save(png)
        if not ok:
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
