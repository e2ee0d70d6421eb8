"""GUI timings for ``kneemko bench`` (measured, never asserted in tests).

Run as ``python -m app.bench_gui`` in a fresh process (so start-up is real); prints
one JSON object: start-up to the demo loaded, elastic re-solve plus redraw after a w
change, and Cancel to idle during a sensitivity run. The window autosaves into a
temporary session folder of its own, removed at the end: the user's autosaves (and a
crashed window's work waiting there to be recovered) are never touched.
"""

from __future__ import annotations

import json
import time

T0 = time.perf_counter()


def main():
    import tempfile

    with tempfile.TemporaryDirectory(prefix="kneemko-bench-session-") as folder:
        _bench(folder)


def _bench(session_folder):
    from .environment import demo_study_path, headless_environment

    headless_environment()
    from PySide6.QtCore import QEventLoop, QTimer
    from PySide6.QtWidgets import QApplication

    from .main_window import MainWindow

    app = QApplication.instance() or QApplication(["kneemko-bench"])
    win = MainWindow(session_folder=session_folder)
    win.show()
    s = win.state

    def wait(signal, timeout=120.0, condition=None):
        loop = QEventLoop()
        done = {"args": None}

        def hit(*args):
            if condition is None or condition(*args):
                done["args"] = args
                loop.quit()

        signal.connect(hit)
        QTimer.singleShot(int(timeout * 1000), loop.quit)
        loop.exec()
        signal.disconnect(hit)
        return done["args"]

    win.open_path(demo_study_path())
    wait(s.sig_study_loaded)
    app.processEvents()
    t_loaded = time.perf_counter() - T0
    pending = set(s.models())

    def all_solved(code):
        # Counted in the condition: several results can arrive in one loop iteration,
        # and waiting for them one by one lost all but the first (a 120 s time-out).
        pending.discard(code)
        return not pending

    s.run_models()
    wait(s.sig_result, timeout=300.0, condition=all_solved)
    app.processEvents()
    times = []
    for w in (2e-8, 5e-9, 1e-8, 3e-8, 1e-8):
        t = time.perf_counter()
        s.set_w(w, record=False)
        wait(s.sig_result, condition=lambda code: code == "elastic")
        app.processEvents()  # the panels redraw
        win.repaint()
        times.append(time.perf_counter() - t)
    s.run_sensitivity(runs=511)
    time.sleep(1.0)
    app.processEvents()
    t = time.perf_counter()
    s.cancel()
    app.processEvents()
    t_gui_idle = time.perf_counter() - t
    s.runner.wait(30000)
    t_thread_stop = time.perf_counter() - t
    win.close()
    print(json.dumps({
        "start_to_demo_loaded_s": t_loaded, "start_goal_s": 3.0,
        "elastic_resolve_redraw_ms": sorted(times)[len(times) // 2] * 1e3,
        "elastic_goal_ms": 150.0,
        "cancel_to_gui_idle_s": t_gui_idle, "cancel_to_worker_stopped_s": t_thread_stop,
        "cancel_goal_s": 0.5}))


if __name__ == "__main__":
    main()
