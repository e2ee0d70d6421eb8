"""Reading back the results folder of a multi-trial study (``write_multi_results``).

:func:`read_multi_results` gives the reports (``app.report``) what the folder holds
(``trials.json``, ``pooled_statistics.json``, ``table_by_task.csv`` and every trial's
own results folder, read by :func:`~solver.study.results.read_results`), without
re-running anything. Every fault of the folder is one
:class:`~solver.trials.trial.TrialError` naming the file and the field at fault.
"""

from __future__ import annotations

import csv
import os

import numpy as np

from ..files import read_json
from ..kinematics import DOF_NAMES
from ..trials.trial import TrialError
from .results import MULTI_TRIALS_FOLDER, read_marker, read_results

#: The file that makes a results folder a multi-trial one.
TRIALS_INDEX = "trials.json"


def is_multi_results(folder):
    """Whether ``folder`` is a multi-trial results folder KneeMKO wrote.

    Parameters
    ----------
    folder : str or path

    Returns
    -------
    bool
        True when it holds a valid results marker listing ``trials.json``.
    """
    folder = os.fspath(folder)
    if not os.path.isdir(folder):
        return False
    marker = read_marker(folder)
    return marker is not None and TRIALS_INDEX in marker["files"]


def _float(v):
    """A CSV number ("nan", "not available" and "" are NaN)."""
    try:
        return float(v)
    except (TypeError, ValueError):
        return np.nan


def _read_table(path):
    """``table_by_task.csv`` as task_table's rows (numbers as floats)."""
    cols = [f"{dof}_{q}" for dof in DOF_NAMES for q in ("bias", "ci")]
    try:
        with open(path, encoding="utf-8", newline="") as fh:
            rows = list(csv.DictReader(fh))
    except FileNotFoundError:
        raise TrialError(path, "", "the per-task table is missing (not a complete "
                         "multi-trial results folder)") from None
    except (OSError, UnicodeDecodeError, csv.Error) as err:
        raise TrialError(path, "", f"the per-task table cannot be read ({err})") from None
    out = []
    for k, r in enumerate(rows):
        missing = [c for c in ["task", "model", "trials", "frames"] + cols if r.get(c) is None]
        if missing:
            raise TrialError(path, f"row {k + 2}", f"expected the columns task, model, "
                             f"trials, frames and <DoF>_bias/_ci; {missing[0]} is missing")
        try:
            trials, frames = int(r["trials"]), int(r["frames"])
        except ValueError:
            raise TrialError(path, f"row {k + 2}", "expected whole numbers of trials and "
                             f"frames, got {r['trials']!r}, {r['frames']!r}") from None
        row = {"task": r["task"], "model": r["model"], "trials": trials, "frames": frames}
        row.update({c: _float(r[c]) for c in cols})
        row["outside_envelope"] = (r.get("outside_envelope") or "").split()
        out.append(row)
    return out


def _trial_folder(folder, entry, index_path, k):
    """The absolute sub-folder of a completed trial, refused if it leads elsewhere."""
    rel = entry.get("folder")
    field = f"trials[{k}].folder"
    if not isinstance(rel, str) or not rel:
        raise TrialError(index_path, field, "expected the trial's results folder "
                         f"({MULTI_TRIALS_FOLDER}/<name>)")
    sub = os.path.normpath(os.path.join(folder, rel))
    root = os.path.join(os.path.realpath(folder), MULTI_TRIALS_FOLDER)
    if os.path.dirname(os.path.realpath(sub)) != root:
        raise TrialError(index_path, field, f"expected a folder inside "
                         f"{MULTI_TRIALS_FOLDER}/, got {rel!r}")
    return sub


def read_multi_results(folder):
    """Read a multi-trial results folder back (no re-run).

    Parameters
    ----------
    folder : str or path
        A folder written by :func:`solver.study.results.write_multi_results`.

    Returns
    -------
    dict
        ``folder`` (absolute), ``marker`` (its ``.kneemko-results``), ``name``,
        ``workers``, ``elapsed_s``; ``trials``: one dict per trial in the study's
        order with ``name``, ``labels`` ({subject, task, condition}), ``status``
        ("ok" or "failed"), ``error`` (the failed trial's message, else None),
        ``folder`` and ``results`` (:func:`~solver.study.results.read_results` of its
        sub-folder, None for a failed trial); ``pooled`` (``pooled_statistics.json``:
        convention, pooled {all, by_task, by_subject}, r2017_envelope); ``table``
        (``table_by_task.csv`` as :func:`~solver.study.multi_trial.task_table`'s rows,
        numbers as floats, NaN where undefined).

    Raises
    ------
    TrialError
        Not a multi-trial results folder, or a file of it missing or damaged (the
        message names the file and the field).
    """
    folder = os.path.abspath(os.fspath(folder))
    marker = read_marker(folder)
    if marker is None or TRIALS_INDEX not in marker["files"]:
        raise TrialError(folder, "", "not a multi-trial results folder of KneeMKO (expected "
                         "the .kneemko-results marker listing trials.json, as kneemko run "
                         "writes for several trials)")
    index_path = os.path.join(folder, TRIALS_INDEX)
    index = read_json(index_path, "multi-trial index")
    if not isinstance(index, dict) or not isinstance(index.get("trials"), list):
        raise TrialError(index_path, "trials", "expected a list of the study's trials")
    trials = []
    for k, entry in enumerate(index["trials"]):
        if not isinstance(entry, dict) or not isinstance(entry.get("name"), str):
            raise TrialError(index_path, f"trials[{k}]", "expected {name, labels, status}")
        labels = entry.get("labels") if isinstance(entry.get("labels"), dict) else {}
        item = {"name": entry["name"], "labels": labels, "status": entry.get("status"),
                "error": entry.get("error"), "folder": None, "results": None}
        if entry.get("status") == "ok":
            sub = _trial_folder(folder, entry, index_path, k)
            try:
                item["results"] = read_results(sub)
            except TrialError:
                raise
            except (OSError, KeyError, IndexError, TypeError, ValueError) as err:
                raise TrialError(sub, "", f"the trial's results cannot be read "
                                 f"({type(err).__name__}: {err})") from None
            item["folder"] = sub
        trials.append(item)
    pooled_path = os.path.join(folder, "pooled_statistics.json")
    pooled = read_json(pooled_path, "pooled statistics file")
    if not isinstance(pooled, dict) or not isinstance(pooled.get("pooled"), dict):
        raise TrialError(pooled_path, "pooled", "expected the pooled groups (all, by_task, "
                         "by_subject)")
    return {"folder": folder, "marker": marker, "name": index.get("name") or "",
            "workers": index.get("workers"), "elapsed_s": index.get("elapsed_s"),
            "trials": trials, "pooled": pooled,
            "table": _read_table(os.path.join(folder, "table_by_task.csv"))}


__all__ = ["TRIALS_INDEX", "is_multi_results", "read_multi_results"]
