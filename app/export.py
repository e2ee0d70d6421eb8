"""Export of the results shown (a results folder and its report), off the GUI thread.

An export has three parts (:class:`Export`):

1. a worker writes the results folder into a KneeMKO temporary folder beside the
   report (``solver.study.results``' own atomic writer) and reads it back for the
   report (:class:`app.report.ReportPlan`);
2. the GUI thread draws the figures (pyqtgraph widgets can only live there), one short
   step at a time, the event loop turning between steps;
3. a worker writes the report (HTML, or a ``QTextDocument`` printed by ``QPdfWriter``)
   to a temporary file; then, once it is complete and the export was not cancelled, the
   results folder is moved into place (by the rules of ``write_results``: new, empty, or
   one KneeMKO wrote) and the report renamed over its path.

A cancel or a failure at any point before that last step leaves nothing: no report file,
no results folder, any previous report and results folder as they were, the temporary
folder removed. The results are those shown when Export was asked: the runs are copied
at the start, so a re-solve meanwhile changes nothing that is written. One export at a
time per window (:func:`export_of` finds the window's).
"""

from __future__ import annotations

import copy
import dataclasses
import json
import os
import shutil
import threading

from PySide6.QtCore import QEventLoop, QObject, QTimer, Signal

from solver.trials.trial import TrialError

from .workers import TaskRunner

#: Task names in the export's runner.
STAGE_TASK, WRITE_TASK = "export:results", "export:report"
#: Shares of the progress bar: results folder, figures, report file.
SHARES = (0.15, 0.55, 0.30)


def choose_results_folder(report_path):
    """The results folder for a report: ``<report>_results``, or the first of
    ``<report>_results-2``, ``-3``... when a folder of that name was not written by
    KneeMKO (it is never replaced). Writes nothing.

    Returns
    -------
    (str, str or None)
        The folder, and the foreign folder it goes beside (or None).

    Raises
    ------
    TrialError
        When no folder may be written (the parent is not writable...), naming it.
    """
    from solver.study.results import check_results_folder

    base = os.path.splitext(os.path.abspath(os.fspath(report_path)))[0] + "_results"
    for n in range(1, 100):
        folder = base if n == 1 else f"{base}-{n}"
        try:
            check_results_folder(folder)
        except TrialError:
            if not os.path.lexists(folder):
                raise  # not about an existing folder: a real failure
            continue  # a folder KneeMKO did not write: go beside it
        return folder, (base if n > 1 else None)
    raise TrialError(base, "", "too many folders of this name exist; choose another "
                     "report name")


def snapshot_single(results):
    """A StudyResults whose runs no later re-scoring in the window can change.

    ``ModelRun.compare`` replaces a run's attributes (it never edits its arrays): a
    shallow copy of each run keeps the ones exported.
    """
    return dataclasses.replace(results, runs={c: copy.copy(r) for c, r in results.runs.items()},
                               notes=list(results.notes), settings=copy.deepcopy(results.settings))


def snapshot_multi(results):
    """A MultiTrialResults the trial list's edits (labels, removed trials) cannot change."""
    return dataclasses.replace(results, order=list(results.order),
                               labels=copy.deepcopy(results.labels), trials=dict(results.trials),
                               errors=dict(results.errors), scores=dict(results.scores))


@dataclasses.dataclass
class Outcome:
    """How an export ended: ``status`` "done", "failed" or "cancelled"."""

    status: str
    report: str
    folder: str
    beside: str | None = None  #: the foreign folder the results went beside
    error: BaseException | None = None
    #: Whether the results folder was moved into place (a failure after that: the
    #: report is missing but the results are there).
    committed: bool = False


class _Job:
    """One export's data, shared by the GUI thread and its workers."""

    def __init__(self, kind, results, report, folder, beside, done):
        self.kind, self.results, self.report = kind, results, report
        self.folder, self.beside, self.done = folder, beside, done
        self.staging = None  # the temporary folder holding the staged results
        self.plan = None  # the ReportPlan, once the results are staged
        self.steps = None  # the figure steps (GUI thread)
        self.failure = None  # what a worker raised
        # A cancel, the commit and a worker's end exclude each other: whoever comes
        # last removes the temporary folder, and nothing is committed after a cancel.
        self.lock = threading.Lock()
        self.cancelled = threading.Event()
        self.committed = False
        self.in_worker = False

    def check(self):
        from solver.solve import SolveCancelled

        if self.cancelled.is_set():
            raise SolveCancelled()

    def worker(self, fn, last):
        """``fn`` as a runner task; the temporary folder goes when the task ends after a
        cancel or a failure, or when it was the ``last`` one."""
        def task(progress, cancel):
            with self.lock:
                self.in_worker = True
            failed = False
            try:
                return fn(progress)
            except BaseException as err:
                # Without its traceback: its frames would keep the worker's Qt objects
                # (the report's QTextDocument) alive until the GUI thread drops them.
                failed, self.failure = True, err.with_traceback(None)
                raise
            finally:
                with self.lock:
                    self.in_worker = False
                    if failed or last or self.cancelled.is_set():
                        self.remove_staging()
        return task

    # ---------------------------------------------------------------- worker 1
    def stage(self, progress):
        """Write the results into a temporary folder beside the report; plan the report."""
        from solver.files import make_temporary_folder
        from solver.study import results as results_module

        from .report import ReportPlan

        progress(0.0, "writing the results")
        self.staging = make_temporary_folder(os.path.dirname(self.report), "kneemko-results")
        write = (results_module.write_multi_results if self.kind == "multi"
                 else results_module.write_results)
        write(self.results, self.staging)  # "fill": the empty folder is filled in place
        self.check()
        progress(1.0, "reading the results back")
        self.plan = ReportPlan(self.staging, self.report, named_folder=self.folder)
        return self.plan.n_figures()

    # ---------------------------------------------------------------- worker 2
    def write(self, progress):
        """Write the report; at its last moment move the results folder into place."""
        progress(0.0, "writing the report file")
        self.plan.write(before_commit=self.commit)
        progress(1.0, "written")
        return self.report

    def commit(self):
        """The report file is complete: the results folder into place (unless cancelled)."""
        # write_results' own rules and atomic swap (create, fill, replace, refill), with
        # the staged files moved in instead of written again.
        from solver.files import atomic_write_text
        from solver.study.results import MARKER, _write_folder, read_marker

        def move_in(tmp):
            for name in os.listdir(self.staging):
                if name != MARKER:  # written again, under the folder's own name
                    shutil.move(os.path.join(self.staging, name), os.path.join(tmp, name))

        staged = read_marker(self.staging)
        with self.lock:
            self.check()
            _write_folder(self.folder, "results folder", move_in)
            self.committed = True
        final = read_marker(self.folder)
        if staged and final and final.get("date") != staged.get("date"):
            # The report says when the results were written: the staged marker's time.
            final["date"] = staged.get("date")
            try:
                atomic_write_text(os.path.join(self.folder, MARKER),
                                  json.dumps(final, indent=1) + "\n")
            except OSError:
                pass  # a few seconds apart; the results are in place either way

    # ---------------------------------------------------------------- ending
    def cancel(self):
        """Ask the export to stop (the temporary folder goes now or when the worker
        ends); False when it is too late (the results are in place)."""
        with self.lock:
            if self.committed:
                return False
            self.cancelled.set()
            if not self.in_worker:
                self.remove_staging()
        return True

    def remove_staging(self):
        if self.staging and os.path.isdir(self.staging):
            shutil.rmtree(self.staging, ignore_errors=True)

    def close_steps(self):
        """Delete the figure being drawn (GUI thread, never from inside a step)."""
        steps, self.steps = self.steps, None
        if steps is not None:
            steps.close()


class Export(QObject):
    """The window's export: at most one at a time, progress, cancel (module docstring).

    Made by :func:`export_of` as a child of the window's StudyState, so that the window
    and its trial list share it.
    """

    sig_progress = Signal(float, str)
    """(fraction 0..1, what is being done) of the running export."""
    sig_running = Signal(bool)
    """An export started (True) or ended (False)."""
    sig_finished = Signal(object)
    """The export ended: its :class:`Outcome`."""

    def __init__(self, parent=None):
        super().__init__(parent)
        self.runner = TaskRunner(self, max_threads=1)
        self.runner.sig_progress.connect(self._on_progress)
        self.runner.sig_done.connect(self._on_done)
        self.runner.sig_failed.connect(self._on_failed)
        self.job = None
        self.last = None  # the last Outcome
        self._n_figures = 1
        self._in_step = False
        self._timer = QTimer(self)
        self._timer.setSingleShot(True)
        self._timer.setInterval(0)
        self._timer.timeout.connect(self._step)

    @property
    def running(self):
        return self.job is not None

    def busy_message(self):
        """Why another export or a run is refused now ("" when no export runs)."""
        if self.job is None:
            return ""
        return (f"an export is running ({os.path.basename(self.job.report)}): wait for it "
                "or cancel it first")

    def start(self, kind, results, report, folder, beside=None, done=None):
        """Start exporting ``results`` ("single": a StudyResults, "multi": a
        MultiTrialResults; snapshots, :func:`snapshot_single`) to the report ``report``
        with the results folder ``folder`` (:func:`choose_results_folder`).

        ``done(outcome)`` is called on the GUI thread when it ends (after
        :attr:`sig_finished`). Returns False (nothing started) while another export runs.
        """
        if self.job is not None:
            return False
        self.job = job = _Job(kind, results, os.path.abspath(report), folder, beside, done)
        self.sig_running.emit(True)
        self.sig_progress.emit(0.0, "writing the results")
        self.runner.start(STAGE_TASK, job.worker(job.stage, last=False))
        return True

    def cancel(self):
        """Stop the running export; nothing it wrote stays. False if none runs or it is
        too late (everything is in place and its end is on its way)."""
        job = self.job
        if job is None or not job.cancel():
            return False
        self.runner.cancel_all()  # its results, if they still come, are dropped
        self._timer.stop()
        if not self._in_step:  # else the step closes them once it returns
            job.close_steps()
        self._end(Outcome("cancelled", job.report, job.folder, job.beside))
        return True

    def wait(self, timeout_s=None):
        """Turn the event loop until the running export ends (tests, scripts); returns
        its :class:`Outcome` (the last one if none runs)."""
        if self.job is not None:
            loop = QEventLoop()
            self.sig_finished.connect(loop.quit)
            if timeout_s is not None:
                QTimer.singleShot(int(timeout_s * 1000), loop.quit)
            try:
                if self.job is not None:
                    loop.exec()
            finally:
                self.sig_finished.disconnect(loop.quit)
        return self.last

    # ----------------------------------------------------------------- steps
    def _on_progress(self, name, fraction, message):
        if self.job is None:
            return
        if name == STAGE_TASK:
            self.sig_progress.emit(SHARES[0] * fraction, message)
        elif name == WRITE_TASK:
            self.sig_progress.emit(1.0 - SHARES[2] * (1.0 - fraction), message)

    def _on_done(self, name, result):
        job = self.job
        if job is None:
            return
        if name == STAGE_TASK:
            self._n_figures = max(1, int(result))
            job.steps = job.plan.figure_steps()
            self._timer.start()
        elif name == WRITE_TASK:
            self._end(Outcome("done", job.report, job.folder, job.beside, committed=True), job)

    def _step(self):
        """One short step of the figures on the GUI thread (the event loop turns between)."""
        job = self.job
        if job is None or job.steps is None:
            return
        self._in_step = True
        try:
            k, name = next(job.steps)
        except StopIteration:
            job.steps = None
            if job.cancelled.is_set() or self.job is not job:
                return  # cancelled while the last figure turned the event loop
            self.sig_progress.emit(SHARES[0] + SHARES[1], "writing the report file")
            self.runner.start(WRITE_TASK, job.worker(job.write, last=True))
            return
        except Exception as err:  # noqa: BLE001 - one message, the window stays usable
            job.steps = None
            job.remove_staging()
            self._fail(job, err)
            return
        finally:
            self._in_step = False
        if job.cancelled.is_set() or self.job is not job:  # cancelled during this step
            job.close_steps()
            return
        self.sig_progress.emit(SHARES[0] + SHARES[1] * k / self._n_figures,
                               f"drawing figure {k + 1} of {self._n_figures} ({name})")
        self._timer.start()

    def _on_failed(self, name, message):
        job = self.job
        if job is not None:
            self._fail(job, job.failure if job.failure is not None else RuntimeError(message))

    def _fail(self, job, err):
        self._end(Outcome("failed", job.report, job.folder, job.beside, error=err,
                          committed=job.committed), job)

    def _end(self, outcome, job=None):
        """End the running export with ``outcome``; ``job``: only if it is still that one
        (a late failure of a cancelled export must not end the next)."""
        if job is not None and self.job is not job:
            return
        job, self.job = self.job, None
        self.last = outcome
        self.sig_running.emit(False)
        self.sig_finished.emit(outcome)
        if job is not None and job.done is not None:
            job.done(outcome)


def export_of(state):
    """The :class:`Export` of a window's StudyState (made on first use)."""
    found = state.findChild(Export)
    return found if found is not None else Export(state)


def outcome_message(outcome):
    """(level, text) saying where an export's report and results went, or why not."""
    if outcome.status == "done":
        note = (f"; {outcome.beside} was not written by KneeMKO and was left as it is"
                if outcome.beside else "")
        return "info", (f"Report written to {outcome.report} (results in "
                        f"{outcome.folder}{note})")
    if outcome.status == "cancelled":
        return "info", f"Export cancelled: nothing was written ({outcome.report})"
    return "error", failure_text(outcome)


def failure_text(outcome):
    """One message for a failed export, naming the file (a TrialError says it all)."""
    err = outcome.error
    if isinstance(err, TrialError):
        text = str(err)
    else:
        text = (f"{outcome.report}: the report could not be exported "
                f"({getattr(err, 'strerror', None) or err})")
    if outcome.committed:
        text += f"; the results were written to {outcome.folder}"
    return text
