"""The observed state of one study: the panels read it and listen to its signals.

Panels never talk to each other: a change goes through the state (``set_w``,
``select_frames``, ``set_time`` ...), which emits a signal every interested panel
redraws from. All biomechanics comes from ``solver``; the state only asks for it,
through the task runner, off the GUI thread.
"""

from __future__ import annotations

import copy

import numpy as np
from PySide6.QtCore import QObject, QTimer, Signal

from solver.joint_models import MODELS
from solver.kinematics import DOF_NAMES
from solver.stiffness import StiffnessMatrix, StiffnessMatrixError
from solver.study.bland_altman import agreement_table, r2016_summary
from solver.study.run import (
    ModelRun,
    calibration_record,
    check_batch,
    joint_for,
    prepare,
    scoring_basis,
)
from solver.study.study_file import Study

from .workers import TaskRunner

#: Order in which models are listed everywhere.
MODEL_ORDER = ["none", "spherical", "hinge", "parallel", "parallel_soft", "coupling", "elastic"]
#: Short labels for panel titles.
#: Task name of the automatic w (:mod:`solver.study.auto_w`) in the runner.
AUTO_W = "auto_w"
#: Pause after an edit of S or U0 before the automatic w is computed again (ms): a drag
#: of a coefficient restarts it once, not at every step.
AUTO_W_DELAY_MS = 300
MODEL_SHORT = {"none": "None", "spherical": "Spherical", "hinge": "Hinge",
               "parallel": "Parallel (R2016)", "parallel_soft": "Parallel (R2017)",
               "coupling": "Coupling", "elastic": "Elastic"}


class StudyState(QObject):
    """State of the study shown in the window."""

    sig_study_loaded = Signal()
    """A study is loaded and prepared (trial, model): every panel resets."""
    sig_settings_changed = Signal(str)
    """A setting changed: "models", "elastic.w", "elastic.U0", "stiffness", "display"..."""
    sig_result = Signal(str)
    """A model's solution (and agreement) is available: the model code."""
    sig_results_cleared = Signal()
    """All results were dropped (new trial, new calibration)."""
    sig_selection = Signal(object)
    """Frames highlighted everywhere (numpy array of comparison-frame indices)."""
    sig_time = Signal(int)
    """The time cursor moved (comparison-frame index)."""
    sig_progress = Signal(str, float, str)
    """(task name, fraction, message) of running work."""
    sig_busy = Signal(bool)
    """Whether any task is running."""
    sig_message = Signal(str, str)
    """(level "info" | "warning" | "error", text) for the status area or a dialog."""
    sig_analysis = Signal(str)
    """"sensitivity" or "sweep" results are available."""
    sig_auto_w = Signal()
    """The automatic w (``auto_w``) was computed, is being computed or is unavailable."""
    sig_stale = Signal(str)
    """A model's shown results no longer match the settings, or match them again: the
    model code; :attr:`stale` says why (absent: up to date)."""
    sig_pooled = Signal()
    """The pooled view of a multi-trial study (``pooled``) was shown or left."""
    sig_pick = Signal(str, int)
    """A point of a pooled cell was clicked: (trial name, comparison frame) to show."""

    def __init__(self, parent=None):
        super().__init__(parent)
        self.runner = TaskRunner(self)
        self.runner.sig_progress.connect(self.sig_progress)
        self.runner.sig_done.connect(self._on_done)
        self.runner.sig_failed.connect(self._on_failed)
        self.runner.sig_cancelled.connect(self._on_cancelled)
        self.runner.sig_idle.connect(lambda: self.sig_busy.emit(False))
        self.study: Study | None = None
        self.prepared = None
        self.runs: dict[str, ModelRun] = {}
        #: Model code -> why its shown results no longer match the settings (a run that
        #: could not be redone: a stiffness matrix that is not SPD, options used at the
        #: next run). Cleared by the model's next result.
        self.stale: dict[str, str] = {}
        #: Which frames the runs' statistics cover (:meth:`_update_basis`): {} until a run.
        self.basis: dict = {}
        self.sensitivity = None
        self.sweep = None
        #: The pooled view (:class:`app.pooled.PooledView`) the Bland-Altman grid shows
        #: instead of the loaded trial, or None.
        self.pooled = None
        #: A baseline model's kinematics compared with but not among the runs (a trial of
        #: a multi-trial study shown with :meth:`show_trial`), else None.
        self._baseline_U = None
        self.selection = np.zeros(0, dtype=int)
        self.time_index = 0
        self.flexion_positive = False
        self._undo: list = []
        self._redo: list = []
        self.live_elastic = True
        # Dragging w or a coefficient re-solves the elastic model; coalesce the events.
        self._elastic_timer = QTimer(self)
        self._elastic_timer.setSingleShot(True)
        self._elastic_timer.setInterval(15)
        self._elastic_timer.timeout.connect(lambda: self.run_models(["elastic"]))
        #: The automatic w of the current S and U0 (an AutoWeight), None until computed;
        #: ``auto_w_pending`` while its worker runs, ``auto_w_error`` why there is none.
        self.auto_w = None
        self.auto_w_pending = False
        self.auto_w_error = ""
        self._auto_key = None  # (S, U0) of the value shown or being computed
        self._auto_known = {}  # (S, U0) -> AutoWeight of this study: undo is instant
        self._auto_timer = QTimer(self)
        self._auto_timer.setSingleShot(True)
        self._auto_timer.setInterval(AUTO_W_DELAY_MS)
        self._auto_timer.timeout.connect(self.compute_auto_w)
        # At a load the automatic w starts once the window has painted the new study:
        # its worker would otherwise take the GIL from the first paint.
        self._auto_after_load = QTimer(self)
        self._auto_after_load.setSingleShot(True)
        self._auto_after_load.setInterval(0)
        self._auto_after_load.timeout.connect(self.compute_auto_w)

    # ----------------------------------------------------------------- loading
    def load(self, study: Study):
        """Prepare a study in a worker; ``sig_study_loaded`` when done.

        A study that cannot be prepared leaves the one loaded as it was (its message
        comes as ``sig_message("error", "load: ...")``).
        """
        self.runner.cancel_all()
        self.sig_busy.emit(True)

        def task(progress, cancel):
            progress(0.0, "preparing the study")
            out = (study, prepare(study))
            progress(1.0, "prepared")
            return out

        self.runner.start("load", task)

    def load_path(self, path):
        """Open a study file (.json) or a trial file with default settings."""
        from solver.trials import TrialError

        try:
            study = (Study.load(path) if str(path).lower().endswith(".json")
                     else Study.for_trial(path))
        except TrialError as err:
            self.sig_message.emit("error", str(err))
            return
        self.load(study)

    def _set_loaded(self, study, prepared, runs=None, baseline_U=None):
        self.study, self.prepared = study, prepared
        self.runs, self.sensitivity, self.sweep = dict(runs or {}), None, None
        self.stale = {}
        self.basis = {}
        self._baseline_U = None if baseline_U is None else np.asarray(baseline_U, float)
        if self.runs:
            # The common frames' mask the grid plots, as run_study decided them; the
            # runs keep the statistics they were scored with.
            self._update_basis()
        self.selection = np.zeros(0, dtype=int)
        self.time_index = 0
        self._undo.clear()
        self._redo.clear()
        self.auto_w, self.auto_w_pending, self.auto_w_error = None, False, ""
        self._auto_key = None
        self._auto_known.clear()
        self.sig_results_cleared.emit()
        self.sig_study_loaded.emit()
        for note in prepared.notes:
            if note.startswith("warning"):
                self.sig_message.emit("warning", note)
        self._auto_after_load.start()

    def show_trial(self, study, prepared, runs=None, baseline_U=None, sensitivity=None,
                   sweep=None):
        """Show a trial already prepared, with results already solved (a trial of a
        multi-trial study): every panel resets as after :meth:`load`, then each run
        arrives as a result; nothing is solved and no running task is cancelled.

        Parameters
        ----------
        study : Study
            The trial's single-trial study (its ``models`` should name the runs).
        prepared : solver.study.run.Prepared
        runs : dict code -> ModelRun, optional
            Scored already (``run.agreement``): they are shown as they are.
        baseline_U : array (Fc, 6), optional
            What the runs were compared with when that is a baseline model that is not
            among ``runs`` (``MultiTrialResults.scores``).
        sensitivity, sweep : optional
            The trial's analyses, if any.
        """
        runs = dict(runs or {})
        n = len(prepared.time_compare)
        bad = [c for c, r in runs.items() if len(r.U) != n]
        if bad:
            raise ValueError(f"{study.settings.get('name') or study.path}: the results of "
                             f"{', '.join(bad)} do not have the prepared trial's {n} frames")
        self._set_loaded(study, prepared, runs, baseline_U)
        self.sensitivity, self.sweep = sensitivity, sweep
        for code in self.models():
            if code in self.runs:
                self.sig_result.emit(code)
        for kind, value in (("sensitivity", sensitivity), ("sweep", sweep)):
            if value is not None:
                self.sig_analysis.emit(kind)

    def set_pooled(self, view):
        """Show a pooled view of a multi-trial study in the Bland-Altman grid (None: the
        loaded trial again); ``sig_pooled``."""
        self.pooled = view
        self.sig_pooled.emit()

    def pick(self, trial, frame):
        """Ask for a trial and one of its comparison frames to be shown (a click on a
        point of a pooled cell); the trial list answers ``sig_pick``."""
        self.sig_pick.emit(str(trial), int(frame))

    def trial_name(self):
        """The loaded trial's name (the study's ``name``, else its file), "" if none."""
        if self.study is None:
            return ""
        return self.settings.get("name") or str(self.study.resolve("trial") or "")

    # --------------------------------------------------------------- settings
    @property
    def settings(self):
        return self.study.settings if self.study else None

    def models(self):
        """Chosen model codes, in display order."""
        chosen = set(self.settings["models"]) if self.study else set()
        return [m for m in MODEL_ORDER if m in chosen]

    def set_models(self, codes):
        codes = [c for c in MODEL_ORDER if c in set(codes)]
        if codes == self.models():
            return
        self.settings["models"] = codes
        dropped = [code for code in self.runs if code not in codes]
        for code in dropped:
            del self.runs[code]
            self.stale.pop(code, None)
        # A model left: the others may gain frames; score them again.
        rescored = bool(dropped) and self.prepared is not None and self._update_basis()
        if rescored:
            for run in self.runs.values():
                self._agree(run)
        self.sig_settings_changed.emit("models")
        if rescored:
            for code in self.runs:
                self.sig_result.emit(code)

    def stiffness(self) -> StiffnessMatrix:
        return self.study.stiffness()

    def _push_undo(self):
        self._undo.append(copy.deepcopy(self.settings["elastic"]))
        self._redo.clear()

    def set_stiffness(self, S: StiffnessMatrix, record=True):
        """Replace the stiffness matrix (undoable); re-solves the elastic model if SPD."""
        if record:
            self._push_undo()
        self.settings["elastic"]["stiffness"] = S.to_dict()
        self.sig_settings_changed.emit("stiffness")
        self._elastic_changed()
        self._auto_inputs_changed()

    def set_stiffness_value(self, i, j, value):
        """Edit one coefficient (and its mirror); provenance becomes "user"."""
        self.set_stiffness(self.stiffness().with_value(i, j, float(value)))

    def set_w(self, w, record=True):
        if not (np.isfinite(w) and w >= 0):
            raise ValueError("w must be a finite number >= 0")
        if record:
            self._push_undo()
        self.settings["elastic"]["w"] = float(w)
        self.sig_settings_changed.emit("elastic.w")
        self._elastic_changed()

    def set_U0(self, k, value, record=True):
        if k == 0:
            raise ValueError("the EF component of U0 is not used by the elastic model")
        if not np.isfinite(value):
            raise ValueError("U0 values must be finite numbers")
        if record:
            self._push_undo()
        U0 = self.U0()
        U0[k] = float(value)
        self.settings["elastic"]["U0"] = [float(v) for v in U0]
        self.sig_settings_changed.emit("elastic.U0")
        self._elastic_changed()
        self._auto_inputs_changed()

    def set_neutral_pose(self, U0, record=True):
        """Set the whole neutral pose (undoable like any U0 edit): ``"calibration"`` (the
        prepared trial's calibration pose, :func:`solver.study.run.neutral_pose`) or six
        numbers (deg, mm), e.g. R2016's :func:`solver.stiffness.r2016_neutral_pose`.
        The elastic model is solved again; nothing changes when U0 is already that."""
        from solver.schema import Invalid
        from solver.study.study_file import SCHEMA

        rule = SCHEMA["elastic.U0"][0]  # the study file's own check
        try:
            value = rule(U0 if isinstance(U0, str) else [float(v) for v in U0])
        except (Invalid, TypeError, ValueError):
            raise ValueError(f"U0 must be {rule.expected}") from None
        if not isinstance(value, str):
            value = [float(v) for v in value]
        if value == self.settings["elastic"]["U0"]:
            return
        if record:
            self._push_undo()
        self.settings["elastic"]["U0"] = value
        self.sig_settings_changed.emit("elastic.U0")
        self._elastic_changed()
        self._auto_inputs_changed()

    def U0_from_calibration(self):
        """Whether U0 is the calibration pose's (the study's ``elastic.U0`` "calibration")."""
        return self.study is not None and self.settings["elastic"]["U0"] == "calibration"

    def U0(self):
        """The neutral pose in use (deg, mm), resolving "calibration"."""
        from solver.study.run import neutral_pose

        p = self.prepared
        return neutral_pose(self.settings["elastic"]["U0"], p and p.model.kinematics,
                            p and p.x_calibration)

    def can_undo(self):
        return bool(self._undo)

    def can_redo(self):
        return bool(self._redo)

    def _restored(self):
        # An undo may restore S, w or U0: tell every listener.
        for key in ("stiffness", "elastic.w", "elastic.U0"):
            self.sig_settings_changed.emit(key)
        self._elastic_changed()
        self._auto_inputs_changed()  # computed again only if S or U0 differ

    def undo(self):
        if self._undo:
            self._redo.append(copy.deepcopy(self.settings["elastic"]))
            self.settings["elastic"] = self._undo.pop()
            self._restored()

    def redo(self):
        if self._redo:
            self._undo.append(copy.deepcopy(self.settings["elastic"]))
            self.settings["elastic"] = self._redo.pop()
            self._restored()

    def set_parallel(self, scale=None, calibration=None):
        """Parallel mechanism options, used at its next run: geometry scale (> 0) and
        calibration pose ("range", "mean", "study" = "mean", or "extension")."""
        p = self.settings["parallel"]
        if scale is not None:
            if not (np.isfinite(scale) and scale > 0):
                raise ValueError("the parallel mechanism's scale must be a positive number")
            p["scale"] = float(scale)
        if calibration is not None:
            from solver.schema import Invalid
            from solver.study.study_file import SCHEMA

            rule = SCHEMA["parallel.calibration"][0]  # the study file's choices
            try:
                p["calibration"] = rule(calibration)
            except Invalid:
                raise ValueError(f"the calibration pose must be {rule.expected}") from None
        for code in ("parallel", "parallel_soft"):
            self.mark_stale(code, "solved with the previous mechanism options: press Run")
        self.sig_settings_changed.emit("parallel")

    def set_flexion_positive(self, on):
        self.flexion_positive = bool(on)
        self.sig_settings_changed.emit("display")

    def display_U(self, U):
        """U as displayed: EF negated when the "flexion +" switch is on."""
        U = np.array(U, float, copy=True)
        if self.flexion_positive:
            U[..., 0] *= -1.0
        return U

    def mark_stale(self, code, why):
        """Say that ``code``'s shown results no longer match the settings (``why``, one
        short sentence); ``sig_stale``. Nothing happens for a model without results."""
        shown = {"sensitivity": self.sensitivity, "sweep": self.sweep}.get(
            code, self.runs.get(code))
        if shown is not None and self.stale.get(code) != why:
            self.stale[code] = why
            self.sig_stale.emit(code)

    def _fresh(self, code):
        if self.stale.pop(code, None) is not None:
            self.sig_stale.emit(code)

    #: Why the analyses shown no longer match the elastic settings.
    STALE_SENSITIVITY = "run with other elastic settings (w, U0 or the stiffness): run it again"
    STALE_SWEEP = "run with another stiffness matrix or U0: run it again"

    def _elastic_changed(self):
        self.mark_stale("sensitivity", self.STALE_SENSITIVITY)
        if self.settings and self.sweep is not None:
            key = (self.settings["elastic"]["stiffness"], self.settings["elastic"]["U0"])
            if getattr(self, "_sweep_key", None) is not None and key != self._sweep_key:
                self.mark_stale("sweep", self.STALE_SWEEP)
        if self.prepared is None or "elastic" not in self.models():
            return
        try:
            self.stiffness().check_spd()
        except StiffnessMatrixError as err:
            self.sig_message.emit("warning", str(err))
            # The elastic results shown are those of the last SPD matrix: say so.
            self.mark_stale("elastic", "solved with the previous stiffness matrix (the "
                                       "edited one is not SPD)")
            return
        if not self.live_elastic:
            self.mark_stale("elastic", "w, U0 or the stiffness changed since this run: "
                                       "press Run")
            return
        if self.runner.is_running("solve:elastic") or self._elastic_timer.isActive():
            self._elastic_timer.start()  # a drag: the edits meanwhile, solved once
        else:
            self.run_models(["elastic"])  # at once: nothing to coalesce with

    # ---------------------------------------------------------------- auto w
    def _auto_inputs(self):
        """(elastic joint, key of its S and U0) of the current settings; ValueError or
        StiffnessMatrixError when they cannot be used."""
        p = self.prepared
        joint = joint_for(self.study, "elastic", p.model.kinematics, p.x_calibration)
        return joint, (joint.S[0].tobytes(), joint.U0[0, 1:].tobytes())

    def _auto_inputs_changed(self):
        """S or U0 may have changed: the value shown is out of date at once (stopped if
        it was being computed), and computed again after :data:`AUTO_W_DELAY_MS`."""
        if self.prepared is None:
            return
        try:
            _, key = self._auto_inputs()
        except (ValueError, StiffnessMatrixError):
            self.compute_auto_w()  # says why there is no value
            return
        if key == self._auto_key:
            return
        if key in self._auto_known:
            self.compute_auto_w()  # shown at once
            return
        self.runner.cancel(AUTO_W)
        self.auto_w, self.auto_w_pending, self.auto_w_error = None, True, ""
        self._auto_key = None
        self.sig_auto_w.emit()
        self._auto_timer.start()

    def compute_auto_w(self):
        """Compute the automatic w of the current S and U0 in a worker (R2016's rule,
        :func:`solver.study.auto_w.auto_weight`); ``sig_auto_w`` when it changes.

        Nothing is started when the value for the same S and U0 is shown, under way or
        known from before (an undo); a result computed for other S or U0 is dropped (the
        runner keeps only the latest task's).
        """
        from solver.solve import SolverOptions

        self._auto_timer.stop()
        self._auto_after_load.stop()
        if self.prepared is None:
            return
        try:
            joint, key = self._auto_inputs()
            opts = SolverOptions(**self.settings["solver"]).check()
        except (ValueError, StiffnessMatrixError) as err:
            self.runner.cancel(AUTO_W)
            self.auto_w, self.auto_w_pending, self._auto_key = None, False, None
            self.auto_w_error = str(err)
            self.sig_auto_w.emit()
            return
        if key == self._auto_key and (self.auto_w is not None or
                                      self.runner.is_running(AUTO_W)):
            return
        if key in self._auto_known:
            self.runner.cancel(AUTO_W)
            self.auto_w, self.auto_w_pending, self.auto_w_error = self._auto_known[key], \
                False, ""
            self._auto_key = key
            self.sig_auto_w.emit()
            return
        p = self.prepared

        def task(progress, cancel):
            # Imported in the worker: scipy.optimize would hold the GUI thread at a load.
            from solver.study.auto_w import auto_weight

            return key, auto_weight(p.model, joint, p.markers, options=opts, cancel=cancel,
                                    progress=progress)

        self.runner.start(AUTO_W, task)
        self.auto_w, self.auto_w_pending, self.auto_w_error = None, True, ""
        self._auto_key = key
        self.sig_auto_w.emit()

    def use_auto_w(self):
        """Set w to the automatic value (undoable like any change of w); False if none."""
        if self.auto_w is None:
            return False
        self.set_w(self.auto_w.w)
        return True

    # ------------------------------------------------------------------ solving
    def run_models(self, codes=None):
        """Solve the given (default: chosen) models, one task each."""
        if self.prepared is None:
            self.sig_message.emit("warning", "open a trial or study first")
            return
        codes = codes or self.models()
        p, study = self.prepared, self.study
        if not self._settings_valid():
            return
        from solver.solve import SolverOptions, solve

        opts = SolverOptions(**study.settings["solver"])
        self.sig_busy.emit(True)
        for code in codes:
            joint = None
            if code == "elastic":
                # Cheap, and a stiffness matrix it cannot use is refused at once, in the
                # stiffness editor's words; the others calibrate in the worker (the
                # parallel mechanism's range calibration takes a second or two).
                try:
                    joint = joint_for(study, code, p.model.kinematics, p.x_calibration)
                except (ValueError, StiffnessMatrixError) as err:
                    self.sig_message.emit("error", f"{MODEL_SHORT[code]}: {err}")
                    continue
            warm = self.runs[code].result.x if (code == "elastic" and code in self.runs) \
                else None

            def task(progress, cancel, code=code, joint=joint, warm=warm):
                if joint is None:
                    joint = joint_for(study, code, p.model.kinematics, p.x_calibration,
                                      p.x_motion)
                res = solve(p.model, joint, p.markers, x0=warm, options=opts,
                            progress=progress, cancel=cancel)
                return joint, res

            # A re-solve of the elastic knee takes tens of ms: 20 reports a second at most.
            self.runner.start(f"solve:{code}", task, progress_interval=0.05)

    def cancel(self):
        """Stop every running task, and those about to start (a re-solve or an automatic
        w waiting for edits to settle)."""
        self._elastic_timer.stop()
        self._auto_after_load.stop()
        if self._auto_timer.isActive():
            self._auto_timer.stop()
            self.auto_w_pending, self._auto_key = False, None
            self.sig_auto_w.emit()
        self.runner.cancel_all()

    def comparison(self):
        """(U to compare with at the comparison times, what it is) or (None, "").

        What it is, as ``kneemko run`` says it (``StudyResults.compared_with``):
        "reference" (reference bone poses), "lab" (the lab's own knee angles in the trial
        file, :mod:`solver.trials.lab_angles`) or "model:<baseline>" (no reference, or
        the study's ``comparison`` is "baseline").
        """
        p = self.prepared
        if p is None:
            return None, ""
        if p.U_reference is not None and self.settings["comparison"] != "baseline":
            return p.U_reference, ("lab" if p.comparison.get("kind") == "lab"
                                   else "reference")
        base = self.settings["baseline"]
        if base in self.runs:
            return self.runs[base].U, f"model:{base}"
        if self._baseline_U is not None:  # solved with a multi-trial study's trial
            return self._baseline_U, f"model:{base}"
        return None, f"model:{base}"

    def comparison_label(self):
        """What the models are compared with, in words (``kneemko run``'s
        ``comparison_label``): the lab model's label ("lab model (...), not a bone
        reference"), "reference bone poses" or "model none (no reference)"; "" when
        nothing is loaded."""
        if self.prepared is None:
            return ""
        what = self.comparison()[1]
        if what.startswith("model:"):
            base = what.split(":", 1)[1]
            why = ("no reference" if self.prepared.U_reference is None
                   else "the study's comparison is \"baseline\"")
            return f"model {base} ({why})"
        label = self.prepared.comparison.get("label") or ""
        if what == "lab":
            return label or "lab model, not a bone reference"
        return label or "reference bone poses"

    def _settings_valid(self, **batch):
        """Check the settings as ``run_study`` does (edits may have made them invalid),
        and with ``runs=`` / ``n_w=`` the size of an analysis (``check_batch``); False
        after telling the user why."""
        from solver.trials.trial import TrialError

        try:
            self.study.check()
            if batch:
                check_batch(self.study, len(self.prepared.time_solve), **batch)
        except (TrialError, ValueError) as err:
            self.sig_message.emit("error", str(err))
            return False
        return True

    def _agree(self, run):
        """Score ``run`` on the frames of the current basis (:meth:`_update_basis`)."""
        run.compare(*self.comparison(), self.basis.get("mask"))

    def _update_basis(self):
        """Which frames the chosen models are scored on, as ``run_study`` decides
        (:func:`solver.study.run.scoring_basis`; ``statistics.frames``: "common" = the
        frames every model solved so far, or "own"); ``basis`` is its record plus
        "mask" (the common frames, bool (Fc,), or None).

        Returns
        -------
        bool
            Whether the scored frames changed: every model must then be scored again.
        """
        U_cmp, what = self.comparison()
        scored = {c: self.runs[c].U for c in self.models()
                  if c in self.runs and what != f"model:{c}"}
        frames, basis = scoring_basis(scored, U_cmp, self.settings["statistics"]["frames"])
        old = self.basis.get("mask")
        self.basis = {**basis, "mask": frames}
        if old is None or frames is None:
            return (old is None) != (frames is None)
        return not np.array_equal(old, frames)

    # ------------------------------------------------------------- analyses
    def run_sensitivity(self, runs=None, seed=None):
        from solver.study.sensitivity import SensitivitySettings, run_sensitivity

        if self.prepared is None:
            return
        p, study = self.prepared, self.study
        cfg = study.settings["sensitivity"]
        if not self._settings_valid(runs=int(runs or cfg["runs"])):
            return
        st = SensitivitySettings(runs=int(runs or cfg["runs"]), candidates=int(cfg["candidates"]),
                                 spread=float(cfg["spread"]),
                                 zero_spread=float(cfg["zero_spread"]),
                                 seed=int(cfg["seed"] if seed is None else seed))
        try:
            nominal = joint_for(study, "elastic", p.model.kinematics, p.x_calibration)
        except (ValueError, StiffnessMatrixError) as err:
            self.sig_message.emit("error", f"{MODEL_SHORT['elastic']}: {err}")
            return
        x_nom = self.runs["elastic"].result.x if "elastic" in self.runs else None
        self.sig_busy.emit(True)
        self._sensitivity_started = copy.deepcopy(self.settings["elastic"])  # what it solves
        self.runner.start("sensitivity", lambda progress, cancel: run_sensitivity(
            p.model, nominal, p.markers, st, x_nominal=x_nom, progress=progress, cancel=cancel))

    def run_sweep(self, lo=None, hi=None, n=None):
        from solver.study.w_sweep import log_range, sweep_w

        if self.prepared is None:
            return
        p, study = self.prepared, self.study
        cfg = study.settings["w_sweep"]
        if not self._settings_valid(n_w=int(n or cfg["n"])):
            return
        try:
            w = log_range(float(lo or cfg["lo"]), float(hi or cfg["hi"]), int(n or cfg["n"]))
        except ValueError as err:
            self.sig_message.emit("error", f"w sweep: {err}")
            return
        try:
            nominal = joint_for(study, "elastic", p.model.kinematics, p.x_calibration)
        except (ValueError, StiffnessMatrixError) as err:
            self.sig_message.emit("error", f"{MODEL_SHORT['elastic']}: {err}")
            return

        U_cmp, what = self.comparison()

        def task(progress, cancel):
            res = sweep_w(p.model, nominal, p.markers, w, progress=progress, cancel=cancel)
            if U_cmp is not None and not what.startswith("model:"):
                res.agreement = [agreement_table(p.to_compare(res.U[k]), U_cmp)
                                 for k in range(len(res.w))]
                res.summary = [r2016_summary(a) for a in res.agreement]
            return res

        self.sig_busy.emit(True)
        el = self.settings["elastic"]
        self._sweep_started = copy.deepcopy((el["stiffness"], el["U0"]))  # what it solves
        self.runner.start("sweep", task)

    # -------------------------------------------------------- linked views
    def select_frames(self, frames):
        """Highlight comparison frames everywhere (empty: clear)."""
        self.selection = np.unique(np.asarray(frames, dtype=int).ravel())
        self.sig_selection.emit(self.selection)

    def set_time(self, index):
        if self.prepared is None:
            return
        n = len(self.prepared.time_compare)
        index = int(np.clip(index, 0, max(n - 1, 0)))
        if index != self.time_index:
            self.time_index = index
            self.sig_time.emit(index)

    def n_frames(self):
        return 0 if self.prepared is None else len(self.prepared.time_compare)

    # ---------------------------------------------------------- task results
    def _on_done(self, name, result):
        if name == AUTO_W:
            key, self.auto_w = result
            self.auto_w_pending, self._auto_key = False, key
            self._auto_known[key] = self.auto_w
            self.sig_auto_w.emit()
            return
        if name == "load":
            study, prepared = result
            self._set_loaded(study, prepared)
            return
        if name.startswith("solve:"):
            code = name.split(":", 1)[1]
            joint, res = result
            run = ModelRun(code, joint.label, joint.dof_status, res,
                           self.prepared.to_compare(res.U),
                           calibration=calibration_record(code, joint))
            run.joint = joint
            self.runs[code] = run
            self._fresh(code)
            # On common frames a model that solved fewer frames changes every model's
            # (a re-solve of the elastic knee while w is dragged usually does not), and
            # a new baseline result changes what every model is compared with.
            changed = self._update_basis() or self.comparison()[1] == f"model:{code}"
            self._agree(run)
            for note in run.warnings:
                self.sig_message.emit("warning", note)
            if changed:
                for other in self.runs.values():
                    if other.code != code:
                        self._agree(other)
                        self.sig_result.emit(other.code)
            self.sig_result.emit(code)
            return
        if name == "sensitivity":
            self.sensitivity = result
            self._fresh("sensitivity")
            if getattr(self, "_sensitivity_started", None) not in (None,
                                                                   self.settings["elastic"]):
                self.mark_stale("sensitivity", self.STALE_SENSITIVITY)  # edited while it ran
            self.sig_analysis.emit("sensitivity")
        elif name == "sweep":
            self.sweep = result
            self._sweep_key = getattr(self, "_sweep_started", None)
            self._fresh("sweep")
            el = self.settings["elastic"]
            if self._sweep_key is not None and (el["stiffness"], el["U0"]) != self._sweep_key:
                self.mark_stale("sweep", self.STALE_SWEEP)  # edited while it ran
            self.sig_analysis.emit("sweep")

    def _on_failed(self, name, message):
        if name == AUTO_W:  # a side value: the study itself is still usable
            self.auto_w, self.auto_w_pending, self._auto_key = None, False, None
            self.auto_w_error = message
            self.sig_auto_w.emit()
            self.sig_message.emit("warning", f"automatic w: {message}")
            return
        self.sig_message.emit("error", f"{name}: {message}")

    def _on_cancelled(self, name):
        if name == AUTO_W:
            # Restarted (a newer S or U0) or stopped with everything else: no message.
            if self.auto_w_pending and not self.runner.is_running(AUTO_W):
                self.auto_w_pending, self._auto_key = False, None
                self.sig_auto_w.emit()
            return
        if name.startswith("trial:"):
            return  # the trial panel's background reads: superseded, nothing to tell
        self.sig_message.emit("info", f"{name}: cancelled")

    # -------------------------------------------------------------- helpers
    @staticmethod
    def dof_names():
        return DOF_NAMES

    @staticmethod
    def known_models():
        return [m for m in MODEL_ORDER if m in MODELS]
