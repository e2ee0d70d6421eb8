"""Studies of many trials: every trial x knee model a task on dask.distributed, then
per-trial scoring and pooled agreement (R2017's comparison across tasks and subjects).

A multi-trial study is a list of :class:`~solver.study.study_file.TrialEntry` (a name,
labels {subject, task, condition} and a single-trial :class:`Study`): from a study file
with ``trials`` (:func:`load_multi_trial`), from trial files (:func:`from_files`) or from a
folder (:func:`from_folder`). :func:`run_many` runs it:

- ``workers=1``: in this process, one task after the other (no cluster);
- ``workers=N``: an embedded ``distributed.LocalCluster`` of N worker processes, one
  thread each (the solver is vectorised numpy: threads would share one core's BLAS),
  forked from this process where that is safe (:func:`_start_method`: no interpreter
  start and imports a worker), its dashboard's periodic work turned down;
- ``scheduler="tcp://HOST:PORT"``: an existing cluster (``dask scheduler`` and
  ``dask worker`` on other machines, which must have KneeMKO installed and see the trial
  files under the same paths).

Each trial is prepared once (a task), then each model is a task solving that one model
(:func:`~solver.study.run.run_study` with ``models=[code]``). The sensitivity runs are
slices of one stiffness sample (drawn once, a task), each slice a task warm-started from
the elastic model's solution, and a long w sweep is split the same way
(:func:`chunk_bounds`: about :data:`CHUNK_PROBLEMS` runs x frames a task, the same slices
whatever the workers); merged they are the single-trial analysis (to 1e-9; the w sweep to
the solver's tolerance, 1e-6). Without the elastic model among the trial's models, the
first model's task runs them unsplit, as run_study does. When the tasks of a trial are
done its models are scored on their common frames exactly as ``run_study`` scores them,
so a trial's statistics equal the single-trial run's. A trial
that fails (bad file, nothing solvable, a task lost more often than dask retries) gets an
entry with its message; the others complete. dask reschedules the tasks of a lost
worker on the others.

Pooled statistics (:func:`pooled_statistics`): for a group of trials (all, by task, by
subject) and a model, the agreement over the concatenation of every trial's scored
frames (estimate - comparison, rotations wrapped as :mod:`.bland_altman` does).
:func:`task_table` gives R2017's table: rows task x model, columns bias and 1.96 sd per
DoF, with R2017's envelope.

Progress (:class:`_Progress`): a trial's fraction counts every planned task, weighted by
its expected cost (runs x frames), and is 1.0 when the trial is assembled; the study's is
the trials' mean (``run_many``'s ``progress`` and ``trial_progress``).

``distributed`` is imported only when a cluster is used (never at the import of
``solver`` or ``app``: it takes about a second).
"""

from __future__ import annotations

import os
import time as _time
from dataclasses import dataclass, field, fields, replace

import numpy as np

from ..kinematics import DOF_NAMES
from ..solve import SolveCancelled
from ..trials.trial import TrialError
from .bland_altman import R2017_ENVELOPE, agreement_table, outside_envelope
from .study_file import TrialEntry

#: Times dask re-runs a task whose worker died before giving up (the trial then fails).
TASK_RETRIES = 2
#: Trial files a folder may hold (``kneemko run FOLDER``).
TRIAL_EXTENSIONS = (".c3d", ".mat", ".xml", ".trc")


@dataclass
class MultiTrialResults:
    """What :func:`run_many` returns (nothing is written here).

    ``trials``: name -> :class:`~solver.study.run.StudyResults` of the trials that
    completed; ``errors``: name -> message of those that failed; ``labels``: name ->
    {subject, task, condition}; ``scores``: name -> {model: (U estimate, U compared
    with, frames scored)} for pooling; ``order``: the trials' names as given.
    """

    name: str
    order: list
    labels: dict
    trials: dict = field(default_factory=dict)
    errors: dict = field(default_factory=dict)
    scores: dict = field(default_factory=dict)
    elapsed_s: float = 0.0
    workers: str = "in-process"

    def statistics(self):
        """{trial: {model: {dof: Agreement-as-dict}}} of the trials that completed."""
        return {n: r.statistics() for n, r in self.trials.items()}

    def pooled(self, by=None):
        """:func:`pooled_statistics` of these results (``by``: None, "task", "subject")."""
        return pooled_statistics(self, by)


def load_multi_trial(path):
    """The trials of a multi-trial study file (:func:`~.study_file.trial_entries`)."""
    from ..files import read_json
    from .study_file import MAX_FILE_BYTES, trial_entries

    path = os.fspath(path)
    doc = read_json(path, "study file", max_bytes=MAX_FILE_BYTES)
    return trial_entries(doc, os.path.dirname(os.path.abspath(path)), path)


def from_files(paths, **overrides):
    """One trial per file (``Study.for_trial``); names from the file names, made unique.

    Parameters
    ----------
    paths : sequence of str
    **overrides
        Study settings shared by every trial (as ``Study.for_trial`` takes them).
    """
    from ..files import safe_file_name
    from .study_file import Study

    out, used = [], set()
    for p in paths:
        st = Study.for_trial(p, **overrides)
        name, k = st.settings["name"], 2
        while safe_file_name(name, "trial") in used:  # a.mat and a.xml: a, a_2
            name, k = f"{st.settings['name']}_{k}", k + 1
        used.add(safe_file_name(name, "trial"))
        st.settings["name"] = name
        out.append(TrialEntry(name, {"subject": None, "task": None, "condition": None}, st))
    return out


def folder_trials(folder):
    """The trial files of a folder, as ``kneemko run FOLDER`` takes them.

    Every regular file ending in one of :data:`TRIAL_EXTENSIONS`, sorted by name; an
    ``.xml`` beside a ``.mat`` of the same name is the same ISB trial (left out);
    a file whose name contains "static" is not a trial: when the folder holds exactly
    one, it is the static trial of every C3D/TRC trial (the static route).

    Returns
    -------
    trials : list of str
    static : str or None
    """
    folder = os.path.abspath(os.fspath(folder))
    names = sorted(n for n in os.listdir(folder) if os.path.isfile(os.path.join(folder, n)))
    trials, statics = _trials_and_statics(folder, names)
    if len(statics) > 1:
        raise TrialError(folder, "", f"{len(statics)} static trials ({', '.join(statics)}): "
                         "pair them with their trials in a study file (\"trials\")")
    return trials, (os.path.join(folder, statics[0]) if statics else None)


#: The name ending of a trial's reference bone poses in a folder (``kneemko run FOLDER``).
REFERENCE_SUFFIX = "_reference_poses.csv"


def folder_pairs(folder):
    """The trials of a folder with their statics and reference poses, by file name.

    - trials: as :func:`folder_trials` finds them (``.xml`` beside its ``.mat`` left
      out, names containing "static" are statics);
    - statics (C3D/TRC trials only): one static serves every trial; with several, a
      trial's static is the one whose name before "static" (``S01_`` of
      ``S01_static.c3d``, separators dropped) is the longest that starts the trial's
      name followed by a separator, or is its name (``S01_walk.c3d``,
      ``S01_walk_static.c3d`` for ``S01_walk.c3d``); a trial that none or two
      equally match is refused;
    - reference poses: ``NAME_reference_poses.csv`` beside ``NAME.c3d`` (or .trc) is
      its reference; ``STATIC_reference_poses.csv`` beside a static its static reference.

    Returns
    -------
    list of dict
        ``{"trial", "static", "reference", "static_reference"}`` (paths or None), sorted
        by trial name.

    Raises
    ------
    TrialError
        Naming the folder (no trial) or the trial whose static is ambiguous.
    """
    folder = os.path.abspath(os.fspath(folder))
    names = sorted(n for n in os.listdir(folder) if os.path.isfile(os.path.join(folder, n)))
    trials, _ = _trials_and_statics(folder, names)
    statics = [n for n in names if n.lower().endswith(TRIAL_EXTENSIONS)
               and "static" in n.lower()]

    def beside(stem):
        ref = stem + REFERENCE_SUFFIX
        return os.path.join(folder, ref) if ref in names else None

    out = []
    for t in trials:
        base = os.path.basename(t)
        pair = {"trial": t, "static": None, "reference": None, "static_reference": None}
        if base.lower().endswith((".c3d", ".trc")):
            pair["reference"] = beside(os.path.splitext(base)[0])
            static = statics[0] if len(statics) == 1 else _static_for(folder, base, statics)
            if static is not None:
                pair["static"] = os.path.join(folder, static)
                pair["static_reference"] = beside(os.path.splitext(static)[0])
        out.append(pair)
    return out


def _static_for(folder, trial, statics):
    """The static of ``trial`` among several: the longest prefix before "static"."""
    if not statics:
        return None
    fits = {}
    stem = os.path.splitext(trial)[0].lower()
    for st in statics:
        prefix = st[:st.lower().index("static")].lower().rstrip("_-. ")
        # "S01" names S01_walk and S01 itself, not S010_walk; "" names every trial.
        if not prefix or stem == prefix or (stem.startswith(prefix)
                                            and stem[len(prefix)] in "_-. "):
            fits.setdefault(len(prefix), []).append(st)
    best = fits.get(max(fits)) if fits else None
    if not best or len(best) > 1:
        raise TrialError(os.path.join(folder, trial), "static",
                         f"{len(statics)} static trials in the folder "
                         f"({', '.join(statics)}) and " + ("none" if not best else
                                                          " and ".join(best) + " equally")
                         + " named as this trial's (e.g. S01_static.c3d for S01_walk.c3d); "
                         "rename them or pair them in a study file (\"trials\")")
    return best[0]


def _trials_and_statics(folder, names):
    names = [n for n in names if n.lower().endswith(TRIAL_EXTENSIONS)]
    stems = {os.path.splitext(n)[0] for n in names if n.lower().endswith(".mat")}
    names = [n for n in names if not (n.lower().endswith(".xml")
                                      and os.path.splitext(n)[0] in stems)]
    statics = [n for n in names if "static" in n.lower()]
    trials = [os.path.join(folder, n) for n in names if n not in statics]
    if not trials:
        raise TrialError(folder, "", f"no trial file ({', '.join(TRIAL_EXTENSIONS)}) in "
                         "this folder")
    return trials, statics


def from_folder(folder, **overrides):
    """The trials of a folder (:func:`folder_pairs`) as :func:`from_files` makes them."""
    pairs = folder_pairs(folder)
    entries = from_files([p["trial"] for p in pairs], **overrides)
    for e, p in zip(entries, pairs):
        for key in ("static", "reference", "static_reference"):
            if p[key] is not None:
                e.study.settings[key] = p[key]
    return entries


# --- tasks (run on a worker, or here with workers=1) ------------------------------------

#: Problems (runs x frames) of one sensitivity or w-sweep task: about half a second of
#: solving here, long enough to amortise a task's overhead (a few ms), short enough that a
#: trial's 511 runs keep several workers busy and a cancel on a cluster waits little. The
#: split depends on the trial only (never on the workers), so every run gives the same tasks.
CHUNK_PROBLEMS = 8192


def chunk_bounds(n, frames, target=CHUNK_PROBLEMS):
    """Split ``n`` runs of ``frames`` frames into near-equal slices of ~``target`` problems.

    Returns
    -------
    list of (lo, hi)
        Consecutive, covering ``range(n)``.
    """
    k = max(1, min(n, -(-n * max(frames, 1) // target)))
    return [(i * n // k, (i + 1) * n // k) for i in range(k)]


#: A trial's preparation (reading, calibration, checks), in problems solved (runs x
#: frames), for progress: about 0.3 s here, as long as ~4,000 warm-started problems.
PREPARE_COST = 4096
#: A model task's problems a frame, for progress: a solve from the markers (no warm
#: start, more iterations) costs about 4 warm-started sensitivity problems a frame.
MODEL_COST = 4


class _Progress:
    """Progress of a run: each trial's fraction done, its tasks weighted by their
    expected cost (:meth:`_Plan.cost`), and the study's (the trials' mean).

    A trial's fraction is 0 until it is prepared and planned, never goes back, and is
    1.0 exactly when its results are assembled (or it failed); ``progress(fraction,
    message)`` and ``trial_progress(name, fraction, message)`` are called with them.
    """

    def __init__(self, names, progress, trial_progress):
        self.names, self.progress, self.trial_progress = list(names), progress, trial_progress
        self.done = dict.fromkeys(self.names, 0.0)
        self.total = dict.fromkeys(self.names, None)
        self.shown = dict.fromkeys(self.names, 0.0)

    def planned(self, name, plan, message):
        self.total[name] = float(plan.total_cost)
        self.task_done(name, PREPARE_COST, message)

    def task_done(self, name, cost, message):
        self.done[name] += cost
        self.report(name, message)

    def report(self, name, message, running=0.0):
        """``running``: the part of a running task's cost already done (in-process)."""
        total = self.total[name]
        if total:
            # Below 1 until assembled: the assembly's own share is done only then.
            f = min((self.done[name] + running) / total, 1.0 - 0.5 / total)
            self.shown[name] = max(self.shown[name], f)
        self._call(name, message)

    def finished(self, name, message):
        self.shown[name] = 1.0
        self._call(name, message)

    def failed(self, name, error):
        """A failed trial is over: 1.0, its error the message (none to ``progress``)."""
        self.shown[name] = 1.0
        if self.trial_progress:
            self.trial_progress(name, 1.0, error)

    def _call(self, name, message):
        if self.trial_progress:
            self.trial_progress(name, self.shown[name], message)
        if self.progress:
            self.progress(sum(self.shown.values()) / max(len(self.names), 1), message)


def _prepare_task(study, codes):
    """Prepare a trial and decide which models it can solve (run_study's rule)."""
    from ..trials.validate import solvable_models
    from .run import prepare

    study.settings["models"] = list(codes)
    p = prepare(study)
    ok, skipped, _ = solvable_models(p.trial, codes)
    return _contiguous(p), [c for c in codes if c in ok], skipped


def _contiguous(p):
    """The Prepared with its arrays as a worker receives them (pickled: C-contiguous).

    prepare() may give views (the ISB markers are a transposed array); the solver's sums
    then run in another order, and the elastic model's linear convergence turns that
    last-bit difference into up to 4e-7 deg at some w. Made contiguous here, a trial
    solved in this process and one solved on a worker give bitwise the same results.
    """
    arrays = {f.name: np.ascontiguousarray(getattr(p, f.name)) for f in fields(p)
              if isinstance(getattr(p, f.name), np.ndarray)}
    return replace(p, **arrays)


def _model_task(study, code, prepared, extras, progress=None, cancel=None):
    """Solve one model of a prepared trial; ``extras``: also the sensitivity / w sweep."""
    from .run import run_study

    p, _ok, _skipped = prepared
    s = study.settings
    if not extras:
        s["sensitivity"]["enabled"] = s["w_sweep"]["enabled"] = False
    # run_study appends notes to the Prepared: each task works on its own list.
    return run_study(study, models=[code], prepared=replace(p, notes=list(p.notes)),
                     progress=progress, cancel=cancel)


def _sensitivity_settings(study):
    """The study's :class:`~.sensitivity.SensitivitySettings`, as run_study builds them."""
    from .sensitivity import SensitivitySettings

    cfg = study.settings["sensitivity"]
    return SensitivitySettings(runs=int(cfg["runs"]), candidates=int(cfg["candidates"]),
                               spread=float(cfg["spread"]),
                               zero_spread=float(cfg["zero_spread"]), seed=int(cfg["seed"]))


def _sample_task(study, cancel=None):
    """The trial's stiffness sample, drawn once for all its sensitivity tasks."""
    from ..stiffness import StiffnessMatrixError
    from .sensitivity import sample_stiffness

    file = study.path or "(study settings)"
    try:
        return sample_stiffness(study.stiffness(), _sensitivity_settings(study), cancel=cancel)
    except StiffnessMatrixError as err:  # e.g. too few SPD candidates (run_study's message)
        raise TrialError(file, "sensitivity", str(err)) from None


def _elastic_joint(study, p, w):
    from ..stiffness import StiffnessMatrixError
    from .run import joint_for

    try:
        return joint_for(study, "elastic", p.model.kinematics, p.x_calibration, p.x_motion,
                         w=w)
    except StiffnessMatrixError as err:
        raise TrialError(study.path or "(study settings)", "elastic.stiffness",
                         str(err)) from None


def _sensitivity_task(study, prepared, nominal, sample, lo, hi, progress=None, cancel=None):
    """Runs ``lo:hi`` of the sample, warm-started from the elastic model's solution
    (``nominal``: its task's StudyResults), as run_study's batched call solves them."""
    from ..solve import SolverOptions
    from .sensitivity import solve_runs

    p = prepared[0]
    run = nominal.runs["elastic"]
    joint = _elastic_joint(study, p, run.calibration["w"])
    return solve_runs(p.model, joint, p.markers, sample.matrices[lo:hi], run.result.x,
                      options=SolverOptions(**study.settings["solver"]), progress=progress,
                      cancel=cancel)


def _sweep_task(study, prepared, w_values, progress=None, cancel=None):
    """Some values of the w sweep (sweep_w on them, as run_study calls it)."""
    from ..solve import SolverOptions
    from .w_sweep import sweep_w

    p = prepared[0]
    nominal = _elastic_joint(study, p, 1.0)  # the sweep uses S and U0, not the w
    return sweep_w(p.model, nominal, p.markers, w_values,
                   options=SolverOptions(**study.settings["solver"]), progress=progress,
                   cancel=cancel)


def _merge_sweep(parts, p):
    """One SweepResult of sweeps over consecutive slices of w, scored as run_study does."""
    from .bland_altman import r2016_summary
    from .w_sweep import SweepResult

    cat = {k: np.concatenate([getattr(q, k) for q in parts]) for k in (
        "w", "rms_mm", "energy", "U", "converged_share", "marker_term", "energy_term")}
    sweep = SweepResult(**cat)
    if p.U_reference is not None:
        sweep.agreement = [agreement_table(p.to_compare(sweep.U[k]), p.U_reference)
                           for k in range(len(sweep.w))]
        sweep.summary = [r2016_summary(a) for a in sweep.agreement]
    return sweep


def _baseline_code(study, p):
    """The baseline model compared with, or None when the trial has a comparison."""
    s = study.settings
    if p.U_reference is not None and s["comparison"] != "baseline":
        return None
    return s["baseline"]


@dataclass
class _Plan:
    """A prepared trial's tasks: ``models`` (one task each), ``extras`` (the model whose
    task also runs the sensitivity / w sweep unsplit, or None), ``sensitivity`` (run
    slices (lo, hi), each a task after the elastic model's) and ``sweep`` (slices of w)."""

    models: list
    extras: str | None = None
    sensitivity: list = field(default_factory=list)
    sweep: list = field(default_factory=list)
    frames: int = 1
    extras_runs: int = 0  # runs and values of w the extras model's task solves unsplit

    @property
    def n_tasks(self):
        return len(self.models) + len(self.sensitivity) + len(self.sweep) + bool(
            self.sensitivity)  # the sample

    def tasks(self):
        """(kind, arg) of every task, as :meth:`cost` takes them."""
        out = [("model", c) for c in self.models]
        if self.sensitivity:
            out.append(("sample", None))
        out += [("sensitivity", b) for b in self.sensitivity]
        return out + [("sweep", (w, j)) for j, w in enumerate(self.sweep)]

    def cost(self, kind, arg):
        """A task's expected cost in problems solved (runs x frames): a model task
        :data:`MODEL_COST` problems a frame (plus the sensitivity runs and values of w it
        solves unsplit when it is the extras model), a slice its runs or values of w x
        frames, the sample's draw about as much as a model task."""
        F = self.frames
        if kind == "model":
            return F * (MODEL_COST + (self.extras_runs if arg == self.extras else 0))
        if kind == "sensitivity":
            return F * (arg[1] - arg[0])
        if kind == "sweep":
            return F * len(arg[0])
        return F * MODEL_COST  # the sample

    @property
    def total_cost(self):
        """Every task's cost, the preparation's and the assembly's (a frame's worth)."""
        return PREPARE_COST + sum(self.cost(k, a) for k, a in self.tasks()) + self.frames


def _plan(study, prepared):
    """The tasks of a prepared trial (:class:`_Plan`).

    The sensitivity runs and the w sweep are split (:func:`chunk_bounds`) when the
    elastic model is among the trial's models (``kneemko run --sensitivity`` adds it):
    its task gives the w used and the warm start. Otherwise they run unsplit in the
    first model's task, as run_study runs them.
    """
    from .run import check_batch

    p, ok, skipped = prepared
    if not ok:
        raise TrialError(study.path or "(study settings)", "models", "none of the models "
                         "asked for can solve this trial: " + "; ".join(
                             f"{c} {why}" for c, why in skipped.items()))
    check_batch(study, len(p.time_solve))  # the model tasks run without the analyses
    tasks = list(ok)
    base = _baseline_code(study, p)
    if base is not None and base not in tasks:
        tasks.append(base)  # its U is what the others are compared with
    s = study.settings
    F = len(p.time_solve)
    plan = _Plan(tasks, frames=max(F, 1))
    if not (s["sensitivity"]["enabled"] or s["w_sweep"]["enabled"]):
        return plan
    if "elastic" not in ok:
        plan.extras = ok[0]
        plan.extras_runs = (int(s["sensitivity"]["runs"]) * s["sensitivity"]["enabled"]
                            + int(s["w_sweep"]["n"]) * s["w_sweep"]["enabled"])
        return plan
    if s["sensitivity"]["enabled"]:
        plan.sensitivity = chunk_bounds(int(s["sensitivity"]["runs"]), F)
    if s["w_sweep"]["enabled"]:
        from .w_sweep import log_range

        cfg = s["w_sweep"]
        w = log_range(float(cfg["lo"]), float(cfg["hi"]), int(cfg["n"]))
        plan.sweep = [w[lo:hi] for lo, hi in chunk_bounds(len(w), F)]
    return plan


def _assemble(study, prepared, by_code, sens=None, sweep=None):
    """A trial's StudyResults from its per-model results, scored as run_study scores.

    ``sens``: (sample, [(U, converged) of each slice]) and ``sweep``: [SweepResult of each
    slice of w], when the plan split them.

    Returns
    -------
    results : StudyResults
    scores : dict model -> (U estimate, U compared with, frames scored (bool))
    """
    from .run import StudyResults, method_record, scoring_basis

    p, ok, skipped = prepared
    s = study.settings
    notes = list(p.notes)
    if skipped:
        notes.append("skipped (too few visible markers for these models): " + "; ".join(
            f"{c} {why}" for c, why in skipped.items()))
    runs = {c: by_code[c].runs[c] for c in ok}
    first = by_code[ok[0]]
    compared_with, label = first.compared_with, first.comparison_label
    base = _baseline_code(study, p)
    U_cmp = p.U_reference if base is None else by_code[base].runs[base].U
    scored = {c: r.U for c, r in runs.items() if compared_with != f"model:{c}"}
    frames, basis = scoring_basis(scored, U_cmp, s["statistics"]["frames"])
    for run in runs.values():
        run.compare(U_cmp, compared_with, frames)
    extra = next((r for r in by_code.values() if r.sensitivity is not None
                  or r.sweep is not None or "elastic" in r.method), None)
    sensitivity = extra.sensitivity if extra else None
    sweep_res = extra.sweep if extra else None
    if sens:
        from .sensitivity import combine_runs

        sample, parts = sens
        # The nominal solution is the elastic model's: run_sensitivity solves it again.
        sensitivity = combine_runs(parts, runs["elastic"].result.U, sample,
                                   _sensitivity_settings(study))
    if sweep:
        sweep_res = _merge_sweep(sweep, p)
    method = method_record(study, p, runs)
    w_note = []
    if extra is not None and "elastic" in extra.method:
        method["elastic"] = extra.method["elastic"]
        w_note = [n for n in extra.notes if n.startswith("automatic w: ")]
    if p.U_reference is None:
        notes.append(f"no reference is available: each model is compared with the "
                     f"{s['baseline']} model instead")
    notes += [w for run in runs.values() for w in run.warnings] + w_note
    if basis["n_common"] is not None and any(basis["left_out"].values()):
        notes.append(f"statistics on the {basis['n_common']} frames every model solved; "
                     "left out: " + ", ".join(f"{c} {n}" for c, n in basis["left_out"].items()
                                              if n))
    res = StudyResults(
        name=s["name"] or study.path, settings=study.to_dict(), trial_info=first.trial_info,
        time=p.time_compare, U_reference=p.U_reference, compared_with=compared_with,
        runs=runs, sensitivity=sensitivity, sweep=sweep_res, notes=notes,
        time_solve=p.time_solve, date=_time.strftime("%Y-%m-%d %H:%M:%S"), basis=basis,
        method=method, comparison_label=label)
    scores = {}
    for c, run in runs.items():
        if run.agreement is None:
            continue
        mask = frames if frames is not None else np.ones(len(run.U), bool)
        scores[c] = (run.U, U_cmp, mask)
    return res, scores


def _message(err):
    """A failed trial's message: the TrialError's own, else the exception named."""
    if isinstance(err, ValueError):
        return str(err)
    return f"{type(err).__name__}: {err}"


def _task_name(kind, arg):
    """How progress names a task: the model, or the runs / values of w it solves."""
    if kind == "sensitivity":
        return f"sensitivity runs {arg[0] + 1}-{arg[1]}"
    if kind == "sweep":
        return f"w sweep, {len(arg[0])} values"
    return arg if kind == "model" else kind


# --- running ----------------------------------------------------------------------------

def run_many(entries, models=None, workers=1, scheduler=None, progress=None, cancel=None,
             name="", trial_progress=None):
    """Run every trial x model; score each trial; see the module docstring.

    Parameters
    ----------
    entries : list of TrialEntry
        The trials (each study is checked first; a bad one fails that trial only).
    models : list of str, optional
        Overrides every trial's models.
    workers : int
        1: in this process; N > 1: a LocalCluster of N processes, 1 thread each.
    scheduler : str, optional
        Address of an existing dask scheduler (``workers`` is then ignored).
    progress : callable(fraction, message), optional
        The study's fraction done (the mean of its trials'); the message names the trial
        and the task done ("NAME: hinge", "NAME: sensitivity runs 1-64", "NAME: done"
        when its results are assembled); with ``workers=1`` also the solver's progress
        inside the task.
    cancel : callable() -> bool, optional
        Polled between tasks (and inside them with ``workers=1``); raises
        :class:`~solver.solve.SolveCancelled`, nothing returned.
    name : str
        The study's name (results, titles).
    trial_progress : callable(name, fraction, message), optional
        Each trial's own fraction done: every planned task of the trial (its
        preparation, models, sensitivity and w-sweep slices) weighted by its expected
        cost (runs x frames); it never goes back and is 1.0 exactly when the trial's
        results are assembled (or it failed: the message is then its error).

    Returns
    -------
    MultiTrialResults

    Notes
    -----
    The tasks of a trial are its preparation, one per model and, when the elastic model
    is among them, slices of its sensitivity runs and w sweep (:func:`chunk_bounds`:
    the same slices whatever the workers, so every run gives bitwise the same results).
    Local workers are new processes, forked from this one where that is safe
    (:func:`_start_method`), else spawned: a script calling this with ``workers > 1``
    needs the usual ``if __name__ == "__main__":`` guard.
    """
    import copy

    if not entries:
        raise TrialError("", "trials", "no trial to run")
    if not isinstance(workers, int) or workers < 1:
        raise TrialError("", "--workers", f"expected an integer >= 1, got {workers!r}")
    out = MultiTrialResults(name or "trials", [e.name for e in entries],
                            {e.name: dict(e.labels) for e in entries})
    jobs = []
    for e in entries:
        st = copy.deepcopy(e.study)
        try:
            codes = list(st.settings["models"]) if models is None else list(models)
            st.settings["models"] = codes
            st.check()
            jobs.append((e.name, st, codes))
        except TrialError as err:
            out.errors[e.name] = _message(err)
    t0 = _time.perf_counter()
    track = _Progress([j[0] for j in jobs], progress, trial_progress)
    if scheduler is None and workers == 1:
        _run_here(jobs, out, track, cancel)
    else:
        _run_dask(jobs, out, workers, scheduler, track, cancel)
    out.elapsed_s = _time.perf_counter() - t0
    out.trials = {n: out.trials[n] for n in out.order if n in out.trials}
    if progress:
        progress(1.0, "done")
    return out


def _run_here(jobs, out, track, cancel):
    """Every task in this process, trial after trial, in the order a cluster gets them."""
    for name, st, codes in jobs:
        try:
            prep = _prepare_task(st, codes)
            plan = _plan(st, prep)
            track.planned(name, plan, f"{name}: prepare")
            run = _TaskHere(track, name, plan, cancel)
            by_code = {code: run("model", code, _model_task, copy_study(st), code, prep,
                                 code == plan.extras) for code in plan.models}
            sens = None
            if plan.sensitivity:
                sample = run("sample", None, lambda st, progress, cancel: _sample_task(
                    st, cancel), st)
                sens = (sample, [run("sensitivity", b, _sensitivity_task, st, prep,
                                     by_code["elastic"], sample, *b)
                                 for b in plan.sensitivity])
            sweep = [run("sweep", (w, j), _sweep_task, st, prep, w)
                     for j, w in enumerate(plan.sweep)]
            out.trials[name], out.scores[name] = _assemble(st, prep, by_code, sens, sweep)
            track.finished(name, f"{name}: done")
        except SolveCancelled:
            raise
        except Exception as err:  # noqa: BLE001 (one trial's failure is its entry)
            out.errors[name] = _message(err)
            track.failed(name, out.errors[name])


class _TaskHere:
    """Runs a task of a trial in this process, its progress and its end reported."""

    def __init__(self, track, name, plan, cancel):
        self.track, self.name, self.plan, self.cancel = track, name, plan, cancel

    def __call__(self, kind, arg, fn, *args):
        """``fn(*args, progress, cancel)``'s value."""
        label, cost = f"{self.name}: {_task_name(kind, arg)}", self.plan.cost(kind, arg)

        def progress(f, msg):
            self.track.report(self.name, f"{label}: {msg}", running=f * cost)

        value = fn(*args, progress, self.cancel)
        self.track.task_done(self.name, cost, label)
        return value


def copy_study(study):
    """An independent copy of a Study (tasks change settings)."""
    import copy

    return copy.deepcopy(study)
def _client(workers, scheduler):
    """A dask Client (and the cluster it owns, or None)."""
    try:
        from distributed import Client, LocalCluster
    except ImportError:  # a core dependency; a broken install says so
        raise TrialError("", "--workers", "dask.distributed is not installed (pip install "
                         "distributed)") from None
    if scheduler is not None:
        try:
            return Client(scheduler, timeout="10s"), None
        except (OSError, TimeoutError) as err:
            raise TrialError(scheduler, "--scheduler", f"cannot reach the dask scheduler "
                             f"({err})") from None
        except (ValueError, TypeError) as err:  # e.g. no port
            raise TrialError(scheduler, "--scheduler", f"expected a scheduler address "
                             f"tcp://HOST:PORT ({err})") from None
    from distributed.diagnostics.plugin import WorkerPlugin

    class _Quiet(WorkerPlugin):
        """Our local workers log only what is critical: a task's error comes back to
        the client (the trial's message), and closing the cluster can race a heartbeat,
        which a worker would print as a traceback (the command line prints none).
        Ctrl-C in a terminal signals the workers too (one process group): they ignore
        it, this process stops the run and closes them (a worker killed by it made its
        nanny print tracebacks). A plugin, so that a restarted worker is the same."""

        def setup(self, worker):
            import logging
            import signal
            import threading

            logging.getLogger("distributed").setLevel(logging.CRITICAL)
            if threading.current_thread() is threading.main_thread():
                signal.signal(signal.SIGINT, signal.SIG_IGN)

    import dask

    # dask's nanny starts workers with MALLOC_TRIM_THRESHOLD_=65536, which turns off
    # glibc's adaptive thresholds: every large numpy temporary is then mmapped and its
    # pages faulted in again (measured: +50% CPU, all system time, on the solver). Local
    # workers keep glibc's default (the variable left out); README says how for others.
    config = {"distributed.nanny.pre-spawn-environ.MALLOC_TRIM_THRESHOLD_": None}
    config.update(_QUIET_LOOPS)
    method = _start_method()
    if method is not None:
        config["distributed.worker.multiprocessing-method"] = method
    with dask.config.set(config):
        cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                               dashboard_address=None)
    client = Client(cluster)
    client.register_plugin(_Quiet(), name="kneemko-quiet")
    return client, cluster


#: dask settings of an embedded cluster: its event loops' periodic work is for a
#: dashboard nobody opens here (the statistical profiler samples the running task's stack
#: every 10 ms, the loop ticks every 20 ms, the memory every 100 ms, the system every
#: 500 ms). Measured on 2 idle workers with their scheduler: 1.05 CPU s every 10 s with
#: dask's defaults, 0.15 with these. A second still bounds the memory checks (pause,
#: terminate) and the heartbeats are unchanged, so a lost worker is noticed as before.
_QUIET_LOOPS = {"distributed.worker.profile.enabled": False,
                "distributed.admin.tick.interval": "1s",
                "distributed.worker.memory.monitor-interval": "1s",
                "distributed.admin.system-monitor.interval": "5s"}


def _start_method():
    """How local worker processes start: "fork" where it is safe, else dask's own.

    A spawned worker starts a new interpreter and imports distributed, numpy, scipy and
    KneeMKO again (measured: about 1.4 CPU s a worker, and 1-1.5 s more to close it); a
    forked one starts with this process's modules (and its BLAS pinned to one thread) in
    0.1 s and is itself the code that solves a serial run. Fork is used on Linux only
    (macOS's system libraries are not fork-safe), from the main thread of a process
    running no thread but dask's own when the cluster is made (never in the GUI, which
    runs this on a worker thread beside Qt's), and only when dask's method is its
    default (a user's dask configuration is respected).

    What this does not make safe: dask forks from its own threads (the nannies are
    started from its event loop, which runs the scheduler meanwhile), as dask's own
    ``multiprocessing-method: fork`` does; a lock held by the event loop at that
    instant is copied into the worker. No other code of ours runs then. A worker lost
    during a run is started again by its nanny with dask's configured method (spawn:
    the configuration is set only while the cluster is made), so a script calling
    run_many needs the ``if __name__ == "__main__":`` guard whatever the method.

    Returns
    -------
    str or None
        "fork", or None to keep dask's configured method.
    """
    import multiprocessing
    import sys
    import threading

    import dask

    if (sys.platform.startswith("linux")
            and "fork" in multiprocessing.get_all_start_methods()
            and dask.config.get("distributed.worker.multiprocessing-method") == "spawn"
            and threading.current_thread() is threading.main_thread()
            and all(t is threading.main_thread() or t.name.startswith("Dask-")
                    for t in threading.enumerate())):
        return "fork"
    return None


#: dask priorities (higher first): a trial's preparation, then its elastic model (the
#: sensitivity tasks wait for it), then the sensitivity and sweep slices, then the rest.
_PRIORITY = {"prepare": 3, "elastic": 2, "sensitivity": 1, "sweep": 1, "sample": 1}


def _run_dask(jobs, out, workers, scheduler, track, cancel):
    """Prepare tasks, then each trial's tasks (:func:`_plan`) as it is prepared, on a
    dask cluster; a trial is assembled here when its last task is done."""
    import itertools
    import uuid

    from distributed import as_completed

    client, cluster = _client(workers, scheduler)
    token = uuid.uuid4().hex[:8]  # keys unique to this run on a shared scheduler
    serial = itertools.count()
    try:
        pending = {}  # future -> (kind, trial name, argument)
        state = {}  # name -> {"study", "prep", "plan", "left", "done", "sens", "sweep", ...}

        def submit(fn, *args, kind, name, arg, priority=0):
            key = f"{kind}-{name}-{next(serial)}-{token}"
            f = client.submit(fn, *args, key=key, retries=TASK_RETRIES, pure=False,
                              priority=priority)
            pending[f] = (kind, name, arg)
            return f

        for name, st, codes in jobs:
            submit(_prepare_task, st, codes, kind="prepare", name=name, arg=None,
                   priority=_PRIORITY["prepare"])
            state[name] = {"name": name, "study": st, "done": {}, "left": None}
        ac = as_completed(list(pending))
        while not ac.is_empty():
            if cancel is not None and cancel():
                client.cancel(list(pending))
                raise SolveCancelled()
            try:
                batch = ac.next_batch(block=False) or []
            except StopIteration:
                break
            if not batch:
                _time.sleep(0.05)
                continue
            for f in batch:
                kind, name, arg = pending.pop(f)
                t = state[name]
                if name in out.errors:
                    continue
                message = f"{name}: {_task_name(kind, arg)}"
                try:
                    value = f.result()
                    if kind == "prepare":
                        ac.update(_submit_trial(submit, t, f, value))
                    else:
                        _task_done(t, kind, arg, value)
                    assembled = t["left"] == 0
                    if assembled:
                        out.trials[name], out.scores[name] = _assemble(
                            t["study"], t["prep"], t["done"],
                            (t["sample"], t["sens"]) if t["plan"].sensitivity else None,
                            t["sweep"])
                except Exception as err:  # noqa: BLE001 (a lost or failed task, a bad trial)
                    out.errors[name] = _message(err)
                    client.cancel([g for g, v in pending.items() if v[1] == name])
                    track.failed(name, out.errors[name])
                    continue
                # Outside the try: what a progress callback raises is not the trial's.
                if kind == "prepare":
                    track.planned(name, t["plan"], message)
                else:
                    track.task_done(name, t["plan"].cost(kind, arg), message)
                if assembled:
                    track.finished(name, f"{name}: done")
        out.workers = scheduler or f"{workers} local workers"
    finally:
        client.close()
        if cluster is not None:
            cluster.close()


def _submit_trial(submit, t, prep_future, prepared):
    """Plan a prepared trial and submit its tasks; returns their futures."""
    st = t["study"]
    plan = _plan(st, prepared)
    t.update(prep=prepared, plan=plan, left=plan.n_tasks, sample=None,
             sens=[None] * len(plan.sensitivity), sweep=[None] * len(plan.sweep))
    new = {}
    # The prepare future itself (not scattered data): if the worker holding the prepared
    # trial dies, dask recomputes it from its lineage.
    for c in plan.models:
        new[c] = submit(_model_task, copy_study(st), c, prep_future, c == plan.extras,
                        kind="model", name=t["name"], arg=c,
                        priority=_PRIORITY.get(c, 0))
    if plan.sensitivity:
        sample = submit(_sample_task, st, kind="sample", name=t["name"], arg=None,
                        priority=_PRIORITY["sample"])
        new["sample"] = sample
        for j, (lo, hi) in enumerate(plan.sensitivity):
            new[("sens", j)] = submit(_sensitivity_task, st, prep_future, new["elastic"],
                                      sample, lo, hi, kind="sensitivity", name=t["name"],
                                      arg=(lo, hi, j), priority=_PRIORITY["sensitivity"])
    for j, w in enumerate(plan.sweep):
        new[("sweep", j)] = submit(_sweep_task, st, prep_future, w, kind="sweep",
                                   name=t["name"], arg=(w, j), priority=_PRIORITY["sweep"])
    return list(new.values())


def _task_done(t, kind, arg, value):
    """Keep a finished task's value in its trial's state."""
    t["left"] -= 1
    if kind == "model":
        t["done"][arg] = value
    elif kind == "sample":
        t["sample"] = value
    elif kind == "sensitivity":
        t["sens"][arg[2]] = value
    else:
        t["sweep"][arg[1]] = value


# --- pooled statistics ------------------------------------------------------------------

def pooled_statistics(results, by=None):
    """Agreement over all frames of a group of trials.

    Parameters
    ----------
    results : MultiTrialResults
    by : {None, "task", "subject"}
        None: one group of every trial ("all"); else one group per label value
        (trials without that label are in the group "unlabelled").

    Returns
    -------
    dict
        {group: {"trials": [names], "compared_with": [kinds], "statistics": {model:
        {dof: Agreement-as-dict}}}}: for each model the concatenation of every trial's
        scored frames (estimate - what it was compared with; rotations wrapped to
        (-180, 180]). A model enters a group's statistics from the trials that scored it.
    """
    groups = {}
    for name in results.order:
        if name not in results.scores:
            continue
        g = "all" if by is None else (results.labels[name].get(by) or "unlabelled")
        groups.setdefault(g, []).append(name)
    out = {}
    for g, names in groups.items():
        models = []
        for n in names:
            models += [c for c in results.scores[n] if c not in models]
        stats = {}
        for c in models:
            have = [results.scores[n][c] for n in names if c in results.scores[n]]
            est = np.concatenate([h[0] for h in have])
            ref = np.concatenate([h[1] for h in have])
            frames = np.concatenate([h[2] for h in have])
            stats[c] = {dof: a.to_dict() for dof, a in
                        agreement_table(est, ref, frames=frames).items()}
        out[g] = {"trials": names,
                  "compared_with": sorted({results.trials[n].compared_with for n in names}),
                  "statistics": stats}
    return out


def task_table(results):
    """R2017's table: one row per task x model, bias and 1.96 sd per DoF.

    Returns
    -------
    list of dict
        ``{"task", "model", "trials", "frames", "<DOF>_bias", "<DOF>_ci", ...,
        "outside_envelope": [DoFs whose bias or 1.96 sd lies outside R2017's envelope]}``
        (``frames``: scored on EF); :data:`~.bland_altman.R2017_ENVELOPE` gives the
        envelope itself.
    """
    rows = []
    for task, grp in pooled_statistics(results, "task").items():
        for code, cells in grp["statistics"].items():
            row = {"task": task, "model": code,
                   "trials": sum(code in results.scores[n] for n in grp["trials"]),
                   "frames": cells[DOF_NAMES[0]]["n"]}
            outside = []
            for dof in DOF_NAMES:
                bias, sd = cells[dof]["bias"], cells[dof]["sd"]
                row[f"{dof}_bias"] = bias
                row[f"{dof}_ci"] = 1.96 * sd
                if any(outside_envelope(dof, bias, sd).values()):
                    outside.append(dof)
            row["outside_envelope"] = outside
            rows.append(row)
    return rows


__all__ = ["MultiTrialResults", "load_multi_trial", "from_files", "from_folder",
           "folder_trials", "folder_pairs", "chunk_bounds", "run_many", "pooled_statistics",
           "task_table", "R2017_ENVELOPE"]
