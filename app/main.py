"""Start the desktop application: ``kneemko [FILE] [--screenshot PNG [--run]]``.

With no file the bundled demo study opens. ``--screenshot`` opens the file, with
``--run`` solves every chosen model and waits for the results, saves a picture of the
whole window (3D view included) and exits: used by tests and for documentation.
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
                   help="after a crash: recover the unsaved study (default: ask)")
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
    win.autosave.start()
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


def _recovery(win, mode):
    """The study to recover after a crash, if there is one and the user agrees."""
    from PySide6.QtWidgets import QMessageBox

    doc = win.autosave.pending_recovery()
    if doc is None or mode == "no":
        if doc is not None:
            win.autosave.discard()
        return None
    if mode == "ask":
        import time

        when = time.strftime("%Y-%m-%d %H:%M:%S", time.localtime(doc.get("saved", 0)))
        answer = QMessageBox.question(
            win, "KneeMKO", f"KneeMKO did not close properly. Recover the study you were "
            f"working on (autosaved {when})?", QMessageBox.Yes | QMessageBox.No)
        if answer != QMessageBox.Yes:
            win.autosave.discard()
            return None
    try:
        study = win.autosave.recovered_study(doc)
    except Exception as err:  # noqa: BLE001 - a bad autosave must not stop the start
        print(f"kneemko: could not recover the autosaved study ({err})", file=sys.stderr)
        return None
    print("kneemko: recovered the autosaved study", file=sys.stderr)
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
