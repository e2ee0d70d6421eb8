"""Studies of many trials: every trial x knee model a task on dask.distributed, then
per-trial scoring and pooled agreement (R2017's comparison across tasks and subjects).

A multi-trial study is a list of :class:`~solver.study.study_file.TrialEntry` (a name,
labels {subject, task, condition} and a single-trial :class:`Study`): from a study file
with ``trials`` (:func:`load_multi_trial`), from trial files (:func:`from_files`) or from a
folder (:func:`from_folder`). :func:`run_many` runs it:

- ``workers=1``: in this process, one task after the other (no cluster);
- ``workers=N``: an embedded ``distributed.LocalCluster`` of N worker processes, one
  thread each (the solver is vectorised numpy: threads would share one core's BLAS);
- ``scheduler="tcp://HOST:PORT"``: an existing cluster (``dask scheduler`` and
  ``dask worker`` on other machines, which must have KneeMKO installed and see the trial
  files under the same paths).

Each trial is prepared once (a task), then each model is a task solving that one model
(:func:`~solver.study.run.run_study` with ``models=[code]``); the elastic model's task
(else the first model's) also runs the study's sensitivity analysis and w sweep. When the
models of a trial are done they are scored on their common frames exactly as
``run_study`` scores them, so a trial's statistics equal the single-trial run's. A trial
that fails (bad file, nothing solvable, a task lost more often than dask retries) gets an
entry with its message; the others complete. dask reschedules the tasks of a lost
worker on the others.

Pooled statistics (:func:`pooled_statistics`): for a group of trials (all, by task, by
subject) and a model, the agreement over the concatenation of every trial's scored
frames (estimate - comparison, rotations wrapped as :mod:`.bland_altman` does).
:func:`task_table` gives R2017's table: rows task x model, columns bias and 1.96 sd per
DoF, with R2017's envelope.

``distributed`` is imported only when a cluster is used (never at the import of
``solver`` or ``app``: it takes about a second).
"""

from __future__ import annotations

import os
import time as _time
from dataclasses import dataclass, field, replace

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
    names = sorted(n for n in os.listdir(folder) if n.lower().endswith(TRIAL_EXTENSIONS)
                   and os.path.isfile(os.path.join(folder, n)))
    stems = {os.path.splitext(n)[0] for n in names if n.lower().endswith(".mat")}
    names = [n for n in names if not (n.lower().endswith(".xml")
                                      and os.path.splitext(n)[0] in stems)]
    statics = [n for n in names if "static" in n.lower()]
    trials = [os.path.join(folder, n) for n in names if n not in statics]
    if not trials:
        raise TrialError(folder, "", f"no trial file ({', '.join(TRIAL_EXTENSIONS)}) in "
                         "this folder")
    if len(statics) > 1:
        raise TrialError(folder, "", f"{len(statics)} static trials ({', '.join(statics)}): "
                         "pair them with their trials in a study file (\"trials\")")
    return trials, (os.path.join(folder, statics[0]) if statics else None)


def from_folder(folder, **overrides):
    """The trials of a folder (:func:`folder_trials`) as :func:`from_files` makes them."""
    trials, static = folder_trials(folder)
    entries = from_files(trials, **overrides)
    if static is not None:
        for e in entries:
            if e.study.settings["trial"].lower().endswith((".c3d", ".trc")):
                e.study.settings["static"] = static
    return entries


# --- tasks (run on a worker, or here with workers=1) ------------------------------------

def _prepare_task(study, codes):
    """Prepare a trial and decide which models it can solve (run_study's rule)."""
    from ..trials.validate import solvable_models
    from .run import prepare

    study.settings["models"] = list(codes)
    p = prepare(study)
    ok, skipped, _ = solvable_models(p.trial, codes)
    return p, [c for c in codes if c in ok], skipped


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


def _baseline_code(study, p):
    """The baseline model compared with, or None when the trial has a comparison."""
    s = study.settings
    if p.U_reference is not None and s["comparison"] != "baseline":
        return None
    return s["baseline"]


def _plan(study, prepared):
    """(model tasks to run, the one carrying the extras) for a prepared trial."""
    p, ok, skipped = prepared
    if not ok:
        raise TrialError(study.path or "(study settings)", "models", "none of the models "
                         "asked for can solve this trial: " + "; ".join(
                             f"{c} {why}" for c, why in skipped.items()))
    tasks = list(ok)
    base = _baseline_code(study, p)
    if base is not None and base not in tasks:
        tasks.append(base)  # its U is what the others are compared with
    s = study.settings
    extras = None
    if s["sensitivity"]["enabled"] or s["w_sweep"]["enabled"]:
        extras = "elastic" if "elastic" in ok else ok[0]
    return tasks, extras


def _assemble(study, prepared, by_code):
    """A trial's StudyResults from its per-model results, scored as run_study scores.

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
        runs=runs, sensitivity=extra.sensitivity if extra else None,
        sweep=extra.sweep if extra else None, notes=notes, time_solve=p.time_solve,
        date=_time.strftime("%Y-%m-%d %H:%M:%S"), basis=basis, method=method,
        comparison_label=label)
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


# --- running ----------------------------------------------------------------------------

def run_many(entries, models=None, workers=1, scheduler=None, progress=None, cancel=None,
             name=""):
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
    cancel : callable() -> bool, optional
        Polled between tasks (and inside them with ``workers=1``); raises
        :class:`~solver.solve.SolveCancelled`, nothing returned.
    name : str
        The study's name (results, titles).

    Returns
    -------
    MultiTrialResults

    Notes
    -----
    Local workers are new processes (spawned): a script calling this with
    ``workers > 1`` needs the usual ``if __name__ == "__main__":`` guard.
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
    if scheduler is None and workers == 1:
        _run_here(jobs, out, progress, cancel)
    else:
        _run_dask(jobs, out, workers, scheduler, progress, cancel)
    out.elapsed_s = _time.perf_counter() - t0
    out.trials = {n: out.trials[n] for n in out.order if n in out.trials}
    if progress:
        progress(1.0, "done")
    return out


def _run_here(jobs, out, progress, cancel):
    """Every task in this process, trial after trial."""
    n = max(1, len(jobs))
    for k, (name, st, codes) in enumerate(jobs):
        try:
            prep = _prepare_task(st, codes)
            tasks, extras = _plan(st, prep)
            by_code, m = {}, len(tasks)
            for j, code in enumerate(tasks):
                def prog(f, msg, j=j, code=code, k=k, name=name, m=m):
                    if progress:
                        progress((k + (j + f) / m) / n, f"{name}: {code}: {msg}")
                by_code[code] = _model_task(copy_study(st), code, prep, code == extras,
                                            prog, cancel)
            out.trials[name], out.scores[name] = _assemble(st, prep, by_code)
        except SolveCancelled:
            raise
        except Exception as err:  # noqa: BLE001 (one trial's failure is its entry)
            out.errors[name] = _message(err)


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
        A plugin, so that a worker restarted after a loss is quiet too."""

        def setup(self, worker):
            import logging

            logging.getLogger("distributed").setLevel(logging.CRITICAL)

    cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                           dashboard_address=None)
    client = Client(cluster)
    client.register_plugin(_Quiet(), name="kneemko-quiet")
    return client, cluster


def _run_dask(jobs, out, workers, scheduler, progress, cancel):
    """Prepare tasks, then model tasks as each trial is prepared, on a dask cluster."""
    from distributed import as_completed

    client, cluster = _client(workers, scheduler)
    try:
        pending = {}  # future -> (kind, trial name, model)
        state = {}  # name -> {"study", "prep", "tasks", "extras", "done": {code: res}}
        for name, st, codes in jobs:
            f = client.submit(_prepare_task, st, codes, key=f"prepare-{name}-{id(st)}",
                              retries=TASK_RETRIES, pure=False)
            pending[f] = ("prepare", name, None)
            state[name] = {"study": st, "done": {}}
        # Expected tasks (a prepare and a model each), corrected as trials are planned.
        total = [sum(1 + len(codes) for _, _, codes in jobs)]
        finished, shown = [0], [0.0]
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
                kind, name, code = pending.pop(f)
                finished[0] += 1
                t = state[name]
                if name in out.errors:
                    continue
                try:
                    value = f.result()
                except Exception as err:  # noqa: BLE001 (a lost or failed task)
                    out.errors[name] = _message(err)
                    client.cancel([g for g, v in pending.items() if v[1] == name])
                    continue
                if kind == "prepare":
                    try:
                        tasks, extras = _plan(t["study"], value)
                    except TrialError as err:
                        out.errors[name] = _message(err)
                        continue
                    t["prep"], t["tasks"] = value, tasks
                    # The prepare future itself (not scattered data): if the worker holding
                    # the prepared trial dies, dask recomputes it from its lineage.
                    for c in tasks:
                        g = client.submit(_model_task, copy_study(t["study"]), c, f,
                                          c == extras, key=f"{c}-{name}-{id(t)}",
                                          retries=TASK_RETRIES, pure=False)
                        pending[g] = ("model", name, c)
                        ac.add(g)
                    total[0] += len(tasks) - len(next(c for n, _, c in jobs if n == name))
                else:
                    t["done"][code] = value
                    if len(t["done"]) == len(t["tasks"]):
                        try:
                            out.trials[name], out.scores[name] = _assemble(
                                t["study"], t["prep"], t["done"])
                        except Exception as err:  # noqa: BLE001
                            out.errors[name] = _message(err)
                if progress:
                    shown[0] = max(shown[0], min(finished[0] / total[0], 0.99))
                    progress(shown[0], f"{name}: {code or kind}")
        where = scheduler or f"{workers} local workers"
        out.workers = where
    finally:
        client.close()
        if cluster is not None:
            cluster.close()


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
           "folder_trials", "run_many", "pooled_statistics", "task_table", "R2017_ENVELOPE"]
