"""Long work off the GUI thread: tasks on QThreadPool with progress and a working cancel.

A task is a plain function ``fn(progress, cancel)`` (so it stays testable without Qt):
``progress(fraction, message)`` reports, ``cancel()`` returns True once the user asked
to stop (the solver checks it between iterations and raises ``SolveCancelled``).
Results and errors come back to the GUI thread as signals. Starting a task under a
name that is already running cancels the old one, and results of a superseded task
are dropped (each start gets a new generation number).
"""

from __future__ import annotations

import gc
import threading
import time
import traceback

from PySide6.QtCore import QObject, QRunnable, QThreadPool, QTimer, Signal


class _GuiThreadGC(QObject):
    """Automatic garbage collection off while worker threads run Python; the GUI thread
    collects instead (a timer), as the collector's thresholds decide.

    A collection started by an allocation in a worker would destroy there the Qt objects
    the panels left for the collector (a rebuilt grid's items), and PySide's deletion of
    such objects can deadlock with the GUI thread (seen in a test run: a worker in
    ``~QObject`` waiting for the GIL, the GUI thread holding the GIL and waiting for that
    object's mutex).
    """

    INTERVAL_MS = 250
    sig_release = Signal()
    """Emitted by a worker when its task is done; the GUI thread releases."""

    def __init__(self):
        super().__init__()
        self.sig_release.connect(self.release)
        self.holds = 0
        self.was_enabled = False
        self.timer = QTimer(self)
        self.timer.setInterval(self.INTERVAL_MS)
        self.timer.timeout.connect(self.collect)

    def hold(self):
        """A task starts (GUI thread)."""
        self.holds += 1
        if self.holds == 1:
            self.was_enabled = gc.isenabled()
            gc.disable()
            self.timer.start()

    def release(self):
        """A task's thread is done with it (GUI thread)."""
        self.holds = max(0, self.holds - 1)
        if self.holds == 0:
            self.timer.stop()
            if self.was_enabled:
                gc.enable()

    @staticmethod
    def collect():
        counts, limits = gc.get_count(), gc.get_threshold()
        for gen in (2, 1, 0):
            if limits[gen] and counts[gen] > limits[gen]:
                gc.collect(gen)
                return


_GC = []


def _gui_gc():
    """The process's :class:`_GuiThreadGC` (made on first use, on the GUI thread)."""
    if not _GC:
        _GC.append(_GuiThreadGC())
    return _GC[0]


class _Signals(QObject):
    sig_progress = Signal(str, float, str)
    """(task name, fraction 0..1, message)"""
    sig_done = Signal(str, int, object)
    """(task name, generation, result)"""
    sig_failed = Signal(str, int, str)
    """(task name, generation, message for the user)"""
    sig_cancelled = Signal(str, int)
    """(task name, generation)"""


class _Task(QRunnable):
    def __init__(self, name, generation, fn, signals, progress_interval=None):
        super().__init__()
        self.name, self.generation, self.fn, self.signals = name, generation, fn, signals
        self.stop = threading.Event()
        self.interval = progress_interval
        self.setAutoDelete(True)

    def run(self):
        try:
            self._run()
        finally:
            _gui_gc().sig_release.emit()  # queued: the GUI thread releases

    def _run(self):
        from solver.solve import SolveCancelled
        from solver.trials import TrialError

        last = {"t": None, "held": None}

        def emit(fraction, message):
            self.signals.sig_progress.emit(self.name, float(fraction), str(message))

        def progress(fraction, message=""):
            if self.stop.is_set():
                return
            if self.interval:
                # Each report wakes the GUI thread, which then takes the GIL from this
                # worker: a short solve reports a few times, not at every iteration.
                now = time.monotonic()
                if last["t"] is not None and now - last["t"] < self.interval:
                    last["held"] = (fraction, message)
                    return
                last["t"], last["held"] = now, None
            emit(fraction, message)

        try:
            result = self.fn(progress, self.stop.is_set)
            if last["held"] is not None and not self.stop.is_set():
                emit(*last["held"])  # the bars end where the task ended
        except SolveCancelled:
            self.signals.sig_cancelled.emit(self.name, self.generation)
            return
        except (TrialError, ValueError) as err:  # bad input: the message is for the user
            self.signals.sig_failed.emit(self.name, self.generation, str(err))
            return
        except Exception as err:  # noqa: BLE001 - never lose an error in a thread
            self.signals.sig_failed.emit(
                self.name, self.generation,
                f"unexpected error: {err}\n\n{traceback.format_exc(limit=6)}")
            return
        if self.stop.is_set():
            self.signals.sig_cancelled.emit(self.name, self.generation)
        else:
            self.signals.sig_done.emit(self.name, self.generation, result)


class TaskRunner(QObject):
    """Runs named tasks on a thread pool; the GUI connects to its signals.

    Signals carry the task name; stale results (from a task that was restarted or
    cancelled) are filtered out before they are emitted.
    """

    sig_progress = Signal(str, float, str)
    """Progress of a running task: (name, fraction, message)."""
    sig_done = Signal(str, object)
    """A task finished: (name, result)."""
    sig_failed = Signal(str, str)
    """A task failed: (name, message)."""
    sig_cancelled = Signal(str)
    """A task stopped after a cancel: (name)."""
    sig_idle = Signal()
    """No task is running any more."""

    def __init__(self, parent=None, max_threads=None):
        super().__init__(parent)
        self.pool = QThreadPool(self)
        if max_threads:
            self.pool.setMaxThreadCount(max_threads)
        self._signals = _Signals()
        self._signals.sig_progress.connect(self._on_progress)
        self._signals.sig_done.connect(self._on_done)
        self._signals.sig_failed.connect(self._on_failed)
        self._signals.sig_cancelled.connect(self._on_cancelled)
        _gui_gc()  # made here, on the GUI thread
        self._tasks = {}  # name -> _Task (current generation)
        self._generation = 0

    # ---------------------------------------------------------------- control
    def start(self, name, fn, progress_interval=None):
        """Start ``fn(progress, cancel)`` as task ``name`` (cancelling a running one).

        ``progress_interval`` (s): report progress at most that often (the last report
        is always delivered, before the result); for tasks whose reports are only a
        fraction, such as a solve's iterations, not for those whose every message counts.
        """
        self.cancel(name)
        self._generation += 1
        task = _Task(name, self._generation, fn, self._signals, progress_interval)
        self._tasks[name] = task
        _gui_gc().hold()
        self.pool.start(task)
        return self._generation

    def cancel(self, name):
        """Ask task ``name`` to stop; its result, if it still comes, is dropped."""
        task = self._tasks.pop(name, None)
        if task is not None:
            task.stop.set()
            self.sig_cancelled.emit(name)
            self._check_idle()

    def cancel_all(self):
        for name in list(self._tasks):
            self.cancel(name)

    def running(self):
        """Names of the tasks still running."""
        return sorted(self._tasks)

    def is_running(self, name=None):
        return bool(self._tasks) if name is None else name in self._tasks

    def wait(self, msecs=-1):
        """Block until the pool is idle (tests and shutdown only)."""
        return self.pool.waitForDone(msecs)

    # ------------------------------------------------------------------ relay
    def _current(self, name, generation):
        task = self._tasks.get(name)
        return task is not None and task.generation == generation

    def _on_progress(self, name, fraction, message):
        if name in self._tasks:
            self.sig_progress.emit(name, fraction, message)

    def _on_done(self, name, generation, result):
        if self._current(name, generation):
            del self._tasks[name]
            self.sig_done.emit(name, result)
            self._check_idle()

    def _on_failed(self, name, generation, message):
        if self._current(name, generation):
            del self._tasks[name]
            self.sig_failed.emit(name, message)
            self._check_idle()

    def _on_cancelled(self, name, generation):
        if self._current(name, generation):
            del self._tasks[name]
            self.sig_cancelled.emit(name)
            self._check_idle()

    def _check_idle(self):
        if not self._tasks:
            self.sig_idle.emit()
