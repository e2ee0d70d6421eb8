"""The results folder ``kneemko run`` writes, and reading it back.

Files (all kinematics in degrees and millimetres, stored convention: extension +,
adduction +, internal rotation +, lateral +, anterior +, proximal +)::

    .kneemko-results         the marker: JSON {format "kneemko-results", version,
                             date, written_by, name, files}; it says KneeMKO wrote
                             the folder (and which files), so that it may replace it
    settings.json            the study settings used, software version, date, notes
    trial.json               what was loaded (kneemko inspect's description)
    kinematics_<model>.csv   per solve frame: time, EF..PD, status, iterations,
                             rms_mm, max_violation
    kinematics_reference.csv at the comparison times (when there is a reference)
    comparison_<model>.csv   the model's kinematics at the comparison times
    statistics.csv/.json     per model and DoF: n, left out, bias, sd, limits of
                             agreement, RMSE, r2 ("not available" when undefined);
                             statistics.json also holds the "basis": which frames
                             were scored (common or own) and how many each model lost
    summary.json             R2016-style summary per model, compared with what, and
                             the method in one line
    method.json              how the model was built and the joints calibrated: knee
                             centre, coupling curves, parallel calibration, elastic w
    diagnostics.json         per model: converged share, frames not solved and why
    sensitivity_*.csv        corridors over time and the sampled coefficients
    w_sweep.csv              residual, energy and agreement per w

What :func:`write_results` may write over (a user's files are never deleted or
overwritten; :func:`check_results_folder` says in advance):

- a path that does not exist: created (with its missing parent folders);
- an existing empty folder (``mkdir out; kneemko run ... --out out``): filled in
  place, the folder itself (its permissions, a shell sitting in it) is kept;
- a folder KneeMKO wrote (it holds the marker) and nothing else: replaced (when it
  is the current folder or a mount point, which must stay, its files are replaced:
  old ones moved aside, new ones in, the marker listing both meanwhile);
- anything else is refused with a :class:`~solver.trials.trial.TrialError`: a file,
  a folder without the marker (results of an older KneeMKO included: delete them
  yourself), a results folder holding files KneeMKO did not write;
- a symbolic link is followed and its target obeys the rules above; the link itself
  is kept (never replaced by a folder), a link to nothing is refused.

The folder is written under a temporary name (``.kneemko-results-<pid>-...``, next
to the target, or inside it when an empty folder is filled) and renamed into place;
a folder being replaced is first renamed aside (``.kneemko-old-<pid>-...``) and put
back if the rename fails. An interrupted or failed write (full disk, read-only
folder) leaves the previous results as they were and no half-written folder;
temporaries of killed processes are removed by the next write
(:func:`solver.files.remove_stale_temporaries`). Should putting the previous results
back fail too (the disk failing meanwhile, another program taking the folder's name),
they are kept under a name no clean-up removes (``<folder>.previous`` beside it, or
``previous-results`` inside a folder that must stay) and the message says where; a
killed process's folder set aside is put back there too, never removed. The folder
and its files get the permissions of a plain ``mkdir`` and ``open`` (umask).

``kneemko run`` without ``--out`` writes to :func:`default_results_folder`: beside the
study file (or the trial file), never into the current folder.
"""

from __future__ import annotations

import csv
import io
import json
import os
import re
import secrets
import shutil
from datetime import datetime, timezone

import numpy as np

from .. import __version__
from ..files import (
    atomic_write_text,
    is_temporary_name,
    make_temporary_folder,
    may_write,
    nearest_existing_folder,
    read_json,
    remove_stale_temporaries,
    safe_file_name,
    temporary_prefix,
)
from ..kinematics import DOF_NAMES, DOF_UNITS
from ..solve import STATUS_TEXT
from ..trials.trial import TrialError

CONVENTION = ("degrees and millimetres; extension +, adduction +, internal rotation +, "
              "lateral +, anterior +, proximal + (R2016 naming; left knees mirrored)")

#: The marker file KneeMKO writes into every results folder, and its format.
MARKER = ".kneemko-results"
MARKER_FORMAT = "kneemko-results"
MARKER_VERSION = 1
#: The folder beside the study file that holds the default results folders.
RESULTS_FOLDER = "kneemko_results"

# File names of a results folder (to recognise one written before the marker existed).
_RESULT_FILE = re.compile(r"^(settings|trial|diagnostics|statistics|summary|sensitivity|method)"
                          r"\.json$|^(kinematics_\w+|comparison_\w+|statistics|"
                          r"sensitivity_\w+|w_sweep)\.csv$")


def _csv(rows, header):
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(header)
    w.writerows(rows)
    return buf.getvalue()


def _num(v):
    if v is None:
        return "not available"
    return repr(float(v)) if np.isfinite(v) else "nan"


def _json_default(v):
    """numpy scalars and arrays in the method and basis records, as JSON values."""
    if isinstance(v, np.ndarray):
        return v.tolist()
    if isinstance(v, np.generic):
        return v.item()
    return str(v)


def _dumps(obj):
    return json.dumps(obj, indent=1, default=_json_default) + "\n"


def _g(v):
    try:
        return f"{float(v):g}"
    except (TypeError, ValueError):
        return str(v)


def describe_method(method):
    """The method record (``method.json``) in one readable line.

    Parameters
    ----------
    method : dict
        ``StudyResults.method``: route, comparison, knee_centre, coupling, parallel,
        elastic (any may be missing, e.g. in the results of an older KneeMKO).

    Returns
    -------
    str
        E.g. ``"reference route; compared with reference bone poses; knee centre
        anatomical (asked auto); coupling curves calibrated; parallel calibration range
        on the pose at 23.1 deg of flexion; elastic w 1e-08 (auto 2.3e-07, rule met)"``;
        "" when nothing is recorded.
    """
    if not isinstance(method, dict):
        return ""
    parts = []
    if method.get("route"):
        parts.append(f"{method['route']} route")
    cmp_ = method.get("comparison")
    if isinstance(cmp_, dict) and cmp_.get("kind"):
        parts.append(f"compared with {cmp_.get('label') or cmp_['kind']}")
    kc = method.get("knee_centre")
    if isinstance(kc, dict) and kc.get("used"):
        extra = []
        if kc.get("residual_mm") is not None:
            extra.append(f"residual {_g(kc['residual_mm'])} mm")
        if kc.get("asked") not in (None, kc["used"]):
            extra.append(f"asked {kc['asked']}")
        parts.append(f"knee centre {kc['used']}" + (f" ({'; '.join(extra)})" if extra else ""))
    cp = method.get("coupling")
    if isinstance(cp, dict) and cp.get("curves"):
        parts.append(f"coupling curves {cp['curves']}")
    pa = method.get("parallel")
    if isinstance(pa, dict) and pa.get("calibration"):
        text = f"parallel calibration {pa['calibration']}"
        flexion = pose_flexion(pa.get("pose_U"))
        if flexion is not None:
            text += f" on the pose at {round(flexion, 1) + 0.0:.1f} deg of flexion"  # no -0.0
        parts.append(text)
    el = method.get("elastic")
    if isinstance(el, dict):
        auto = el.get("auto") if isinstance(el.get("auto"), dict) else {}
        used = el.get("w_used")
        text = (f"elastic w {_g(used)}" if used is not None
                else f"elastic w setting {_g(el.get('w_setting'))}")
        if auto.get("w") is not None:
            met = "rule met" if auto.get("met") else "rule not met"
            text += (f" (automatic, {met})" if el.get("w_setting") == "auto"
                     else f" (auto {_g(auto['w'])}, {met})")
        parts.append(text)
    return "; ".join(parts)


def pose_flexion(pose_U):
    """Flexion (deg, flexion +) of a pose U = [EF, ...] stored extension +, or None."""
    try:
        ef = float(pose_U[0])
    except (TypeError, ValueError, IndexError, KeyError):
        return None
    return -ef if np.isfinite(ef) else None


def _write(folder, name, text):
    with open(os.path.join(folder, name), "w", encoding="utf-8", newline="") as fh:
        fh.write(text)


def default_results_folder(study):
    """Where ``kneemko run`` writes a study's results when no folder is given.

    Parameters
    ----------
    study : Study
        Its folder (that of the study file, or of the trial for a trial's study) and
        its name (else the study file's name) give the place.

    Returns
    -------
    str
        ``<study folder>/kneemko_results/<safe name>``, the name made a safe file
        name by :func:`solver.files.safe_file_name` (a name such as ``".."`` or
        ``"/home/x"`` cannot lead elsewhere).
    """
    name = study.settings.get("name") or os.path.splitext(
        os.path.basename(study.path or ""))[0]
    return os.path.join(os.path.abspath(study.folder), RESULTS_FOLDER,
                        safe_file_name(name, "results"))


def read_marker(folder):
    """The marker of a results folder KneeMKO wrote, or None.

    Returns
    -------
    dict or None
        The marker's JSON (format, version, date, written_by, name, files) when
        ``folder`` holds a valid one.
    """
    try:
        d = read_json(os.path.join(os.fspath(folder), MARKER), "results marker")
    except TrialError:  # missing, damaged, or not a regular file (a FIFO would block)
        return None
    if not isinstance(d, dict) or d.get("format") != MARKER_FORMAT or \
            not isinstance(d.get("files"), list):
        return None
    return d


def _names(names, n=5):
    names = sorted(names)
    more = f" and {len(names) - n} more" if len(names) > n else ""
    return ", ".join(names[:n]) + more


def _plan(out_dir, field):
    """(mode, real path) of a write to ``out_dir``: mode "create", "fill" or "replace"."""
    path = os.path.abspath(os.fspath(out_dir))
    other = f"choose another {field if field.startswith('-') else 'results folder'}"
    real = path
    if os.path.islink(path):
        real = os.path.realpath(path)
        if not os.path.exists(real):
            raise TrialError(path, field, f"a symbolic link to nothing ({os.readlink(path)}); "
                             f"{other} (a new or empty folder)")

    def writable(folder):
        if not may_write(folder):
            raise TrialError(path, field, f"{folder} is not writable; {other} (a new or "
                             "empty folder where you may write)")

    if not os.path.exists(real):
        anc = nearest_existing_folder(real)
        if not os.path.isdir(anc):
            raise TrialError(path, field, f"{anc} is a file, not a folder; {other}")
        writable(anc)
        return "create", real
    if not os.path.isdir(real):
        raise TrialError(path, field, f"is a file, not a folder; {other} (a new or empty "
                         "folder)")
    try:
        entries = {n for n in os.listdir(real) if not is_temporary_name(n)}
    except OSError as err:
        raise TrialError(path, field, f"cannot be read ({err.strerror or err}); {other}") \
            from None
    if not entries:
        writable(real)
        return "fill", real
    marker = read_marker(real)
    if marker is None:
        if {"settings.json", "statistics.json"} <= entries and all(
                _RESULT_FILE.match(n) for n in entries):
            raise TrialError(path, field, "results of an older KneeMKO (no .kneemko-results "
                             "marker), which KneeMKO does not replace; delete the folder "
                             f"yourself or {other}")
        raise TrialError(path, field, f"this folder was not written by KneeMKO (it holds "
                         f"{_names(entries)}) and is never replaced; {other} (a new or "
                         "empty folder)")
    foreign = entries - set(marker["files"]) - {MARKER}
    if foreign:
        raise TrialError(path, field, f"this KneeMKO results folder also holds files KneeMKO "
                         f"did not write ({_names(foreign)}); move them out or {other}")
    if _must_stay(real):
        writable(real)
        return "refill", real
    writable(os.path.dirname(real))
    return "replace", real


def _must_stay(folder):
    """Whether a folder may not be renamed away: the current folder, a mount point."""
    try:
        return os.path.ismount(folder) or os.path.samefile(folder, os.getcwd())
    except OSError:
        return False


def check_results_folder(out_dir, field="results folder"):
    """Check that :func:`write_results` may write to ``out_dir`` (before a long run).

    Parameters
    ----------
    out_dir : str or path
    field : str
        How the user named the folder, for the message (``"--out"``; the GUI may
        leave the default).

    Returns
    -------
    str
        How it would be written: "create", "fill" (an empty folder), "replace"
        (a results folder KneeMKO wrote) or "refill" (one that is the current folder
        or a mount point: its files are replaced, the folder itself stays).

    Raises
    ------
    TrialError
        Naming the path and what to do, when it would be refused (see the module's
        docstring) or where its folder is not writable.
    """
    return _plan(out_dir, field)[0]


def _makedirs(folder):
    """``os.makedirs``, returning the folders it created (deepest last)."""
    missing = []
    while not os.path.isdir(folder):
        missing.append(folder)
        folder = os.path.dirname(folder)
    for d in reversed(missing):
        os.mkdir(d, 0o777)
    return list(reversed(missing))


def write_results(results, out_dir, field="results folder"):
    """Write the results folder atomically, never over a user's files.

    Parameters
    ----------
    results : StudyResults
    out_dir : str or path
        The results folder: new, empty, or one KneeMKO wrote (module docstring).
    field : str
        How the user named the folder, for messages (the CLI passes ``"--out"``).

    Returns
    -------
    str
        The absolute path of ``out_dir`` (a symbolic link stays the path returned).

    Raises
    ------
    TrialError
        When ``out_dir`` may not be written (:func:`check_results_folder`) or the
        write fails (full disk, read-only folder: the message says why). Nothing is
        changed then: previous results stay as they were, no temporary is left; only
        when putting them back fails too does the message say instead where they are
        kept (module docstring).
    """
    return _write_folder(out_dir, field, lambda tmp: _write_all(results, tmp))


def _write_marker(folder, name):
    marker = {"format": MARKER_FORMAT, "version": MARKER_VERSION,
              "date": datetime.now(timezone.utc).isoformat(timespec="seconds"),
              "written_by": f"KneeMKO {__version__} (solver.study.results.write_results)",
              "name": name, "files": sorted(os.listdir(folder))}
    _write(folder, MARKER, json.dumps(marker, indent=1) + "\n")


class _NotUndone(Exception):
    """A failed swap whose undoing failed too: ``where`` says, for the message, what is
    left where (the previous results' place above all); ``cause`` is the first error."""

    def __init__(self, cause, where):
        super().__init__(where)
        self.cause, self.where = cause, where


def _free_name(folder, name):
    """``folder/name``, or ``name-2``, ``name-3``... the first that does not exist."""
    for k in range(1, 1000):
        path = os.path.join(folder, name if k == 1 else f"{name}-{k}")
        if not os.path.lexists(path):
            return path
    return os.path.join(folder, f"{name}-{secrets.token_hex(4)}")


def _keep(folder, visible):
    """Rename a temporary folder holding previous results to the ``visible`` path, which
    no clean-up of KneeMKO's temporaries touches; returns where the folder now is (still
    ``folder`` when that rename fails too)."""
    try:
        if not os.path.lexists(visible):  # a rename would replace an empty folder
            os.rename(folder, visible)
            return visible
    except OSError:
        pass
    return folder


def _replace(tmp, real):
    """Swap the new folder in; the old one is renamed aside, put back on failure (or,
    when that fails too, kept under a visible name that the message gives)."""
    old = os.path.join(os.path.dirname(real), temporary_prefix("kneemko-old")
                       + os.path.basename(tmp).rsplit("-", 1)[-1])
    os.rename(real, old)
    try:
        os.rename(tmp, real)
    except BaseException as err:
        try:
            os.rename(old, real)
        except OSError:
            where = _keep(old, _free_name(os.path.dirname(real),
                                          os.path.basename(real) + ".previous"))
            raise _NotUndone(err, f"the previous results could not be put back at {real}: "
                             f"they are kept in {where} (move them back yourself)") from err
        raise
    marker = read_marker(old)
    if marker is not None and {n for n in os.listdir(old) if not is_temporary_name(n)} \
            - set(marker["files"]) - {MARKER}:
        # A file added in the instant since the check: the old folder is kept, visibly.
        _keep(old, _free_name(os.path.dirname(real), os.path.basename(real) + ".previous"))
        return
    shutil.rmtree(old, ignore_errors=True)


def _refill(tmp, real):
    """Replace the files of a results folder that must stay where it is.

    The marker first lists old and new files (the folder stays recognisable as
    KneeMKO's throughout), the old files are moved aside, the new ones in, then the
    new marker replaces the old one; undone on failure. The folder set aside carries a
    marker naming a visible folder (``previous-results``): the clean-up of a killed
    process puts it back there instead of removing it, and a failed undo keeps the
    previous files under that name and says so.
    """
    marker_path = os.path.join(real, MARKER)
    with open(marker_path, encoding="utf-8") as fh:
        old_text = fh.read()
    old_files = [n for n in json.loads(old_text)["files"]
                 if n != MARKER and os.path.lexists(os.path.join(real, n))]
    new_files = [n for n in os.listdir(tmp) if n != MARKER]
    with open(os.path.join(tmp, MARKER), encoding="utf-8") as fh:
        both = json.load(fh)
    both["files"] = sorted(set(old_files) | set(new_files))
    visible = _free_name(real, "previous-results")
    aside = make_temporary_folder(real, "kneemko-old")
    moved_aside, moved_in = [], []
    try:
        _write(aside, MARKER, json.dumps({**both, "name": os.path.basename(visible),
                                          "files": old_files}, indent=1) + "\n")
        atomic_write_text(marker_path, json.dumps(both, indent=1) + "\n")
        for n in old_files:
            os.rename(os.path.join(real, n), os.path.join(aside, n))
            moved_aside.append(n)
        for n in new_files:
            os.rename(os.path.join(tmp, n), os.path.join(real, n))
            moved_in.append(n)
        os.replace(os.path.join(tmp, MARKER), marker_path)
        os.rmdir(tmp)
    except BaseException as err:
        stranded = _undo_refill(real, aside, moved_in, moved_aside, old_text)
        if stranded:
            where = _keep(aside, visible)
            raise _NotUndone(err, f"the previous results' files {_names(stranded)} could not "
                             f"be put back into {real}: they are kept in {where} (move them "
                             "back yourself)") from err
        raise
    _drop_aside(aside)


def _drop_aside(aside):
    """Remove the folder set aside, its marker first: a kill meanwhile leaves a plain
    temporary, which the next write removes (not a folder to put back)."""
    try:
        os.unlink(os.path.join(aside, MARKER))
    except OSError:
        pass
    shutil.rmtree(aside, ignore_errors=True)


def _undo_refill(real, aside, moved_in, moved_aside, old_text):
    """Undo a failed :func:`_refill`, every step tried even when another fails; returns
    the previous files that could not be put back (they are still in ``aside``)."""
    for n in moved_in:
        try:
            _remove_moved(os.path.join(real, n))
        except OSError:
            pass  # the previous file's rename below replaces a new file left there
    stranded = []
    for n in moved_aside:
        try:
            os.rename(os.path.join(aside, n), os.path.join(real, n))
        except OSError:
            stranded.append(n)
    try:
        atomic_write_text(os.path.join(real, MARKER), old_text)
    except OSError:
        pass  # the marker lists old and new files: the folder stays KneeMKO's
    if not stranded:
        _drop_aside(aside)
    return stranded


def _remove_moved(path):
    """Undo the move of one new entry into a results folder: a file, or a folder
    (a multi-trial study's ``trials/``, which ``os.unlink`` cannot remove)."""
    if os.path.isdir(path) and not os.path.islink(path):
        shutil.rmtree(path)
    else:
        os.unlink(path)


def _fill(tmp, real):
    """Move the files into the user's empty folder (marker first); undone on failure
    (what cannot be removed again is named in the message)."""
    names = sorted(os.listdir(tmp), key=lambda n: n != MARKER)
    moved = []
    try:
        for n in names:
            os.rename(os.path.join(tmp, n), os.path.join(real, n))
            moved.append(n)
        os.rmdir(tmp)
    except BaseException as err:
        left = []
        for n in moved:
            try:
                _remove_moved(os.path.join(real, n))
            except OSError:
                left.append(n)
        if left:
            raise _NotUndone(err, f"part of the new results ({_names(left)}) could not be "
                             f"removed from {real}: delete them, or run again to replace "
                             "them") from err
        raise


def _write_all(r, d):
    meta = {"name": r.name, "version": r.version, "date": r.date, "convention": CONVENTION,
            "compared_with": r.compared_with, "comparison_label": r.comparison_label,
            "notes": r.notes, "settings": r.settings, "models": list(r.runs)}
    _write(d, "settings.json", json.dumps(meta, indent=1) + "\n")
    _write(d, "trial.json", json.dumps(r.trial_info, indent=1, default=str) + "\n")
    head = ["time_s"] + [f"{n}_{u}" for n, u in zip(DOF_NAMES, DOF_UNITS)]
    diagnostics = {}
    for code, run in r.runs.items():
        res = run.result
        rows = []
        times = r.time_solve
        for i in range(len(res.status)):
            rows.append([repr(float(times[i]))] + [_num(v) for v in res.U[i]]
                        + [STATUS_TEXT[int(res.status[i])], int(res.iterations[i]),
                           _num(res.rms_mm[i]), _num(res.max_violation[i])])
        _write(d, f"kinematics_{code}.csv", _csv(rows, head + ["status", "iterations",
                                                             "rms_mm", "max_violation"]))
        _write(d, f"comparison_{code}.csv",
               _csv([[repr(float(tt))] + [_num(v) for v in u] for tt, u in zip(r.time, run.U)],
                    head))
        bad = np.flatnonzero(res.status != 0)
        diagnostics[code] = {
            "label": run.label, "dof_status": dict(zip(DOF_NAMES, run.dof_status)),
            "frames": int(len(res.status)), "converged": int(np.sum(res.status == 0)),
            "converged_share": float(np.mean(res.status == 0)),
            "not_solved": [{"frame": int(i), "reason": STATUS_TEXT[int(res.status[i])]}
                           for i in bad],
            "mean_iterations": float(np.mean(res.iterations)),
            "mean_rms_mm": float(np.nanmean(res.rms_mm)) if np.isfinite(res.rms_mm).any()
            else None,
            "elapsed_s": run.elapsed_s,
        }
    _write(d, "diagnostics.json", json.dumps(diagnostics, indent=1) + "\n")
    if r.U_reference is not None:
        _write(d, "kinematics_reference.csv",
               _csv([[repr(float(tt))] + [_num(v) for v in u]
                     for tt, u in zip(r.time, r.U_reference)], head))
    stats_rows, stats_json, summary = [], {}, {}
    for code, run in r.runs.items():
        if run.agreement is None:
            continue
        stats_json[code] = {}
        for k, dof in enumerate(DOF_NAMES):
            a = run.agreement[dof]
            stats_json[code][dof] = {**a.to_dict(), "dof_status": run.dof_status[k],
                                     "r2": a.r2 if a.r2 is not None else "not available"}
            stats_rows.append([code, dof, a.unit, a.n, a.left_out, _num(a.bias), _num(a.sd),
                               _num(a.loa_low), _num(a.loa_high), _num(a.rmse), _num(a.r2),
                               run.dof_status[k], r.compared_with])
        summary[code] = run.summary
    _write(d, "statistics.csv", _csv(stats_rows, [
        "model", "dof", "unit", "n", "left_out", "bias", "sd", "loa_low", "loa_high", "rmse",
        "r2", "dof_status", "compared_with"]))
    # StudyResults made by an older KneeMKO (or by hand) may lack basis and method.
    basis, method = getattr(r, "basis", None) or {}, getattr(r, "method", None) or {}
    _write(d, "statistics.json", _dumps({"compared_with": r.compared_with, "basis": basis,
                                         "convention": CONVENTION,
                                         "statistics": stats_json}))
    summary_doc = {"compared_with": r.compared_with, "summary": summary}
    line = describe_method(method)
    if line:
        summary_doc["method"] = line
    _write(d, "summary.json", _dumps(summary_doc))
    _write(d, "method.json", _dumps(method))
    if r.sensitivity is not None:
        sens = r.sensitivity
        lo1, hi1 = sens.corridor(1.0)
        lo2, hi2 = sens.corridor(1.96)
        rows = []
        for i in range(sens.mean.shape[0]):
            row = [i]
            for k in range(6):
                row += [_num(sens.U_nominal[i, k]), _num(sens.mean[i, k]), _num(sens.sd[i, k]),
                        _num(lo1[i, k]), _num(hi1[i, k]), _num(lo2[i, k]), _num(hi2[i, k])]
            rows.append(row)
        head2 = ["frame"] + [f"{n}_{q}" for n in DOF_NAMES for q in (
            "nominal", "mean", "sd", "mean-sd", "mean+sd", "mean-1.96sd", "mean+1.96sd")]
        _write(d, "sensitivity_corridors.csv", _csv(rows, head2))
        from .sensitivity import COEFFICIENT_NAMES

        _write(d, "sensitivity_coefficients.csv",
               _csv([[k] + [repr(float(v)) for v in c]
                     for k, c in enumerate(sens.sample.coefficients)],
                    ["run"] + COEFFICIENT_NAMES))
        _write(d, "sensitivity.json", json.dumps({
            "runs": int(len(sens.sample.coefficients)), "settings": sens.settings.__dict__,
            "candidates_examined": sens.sample.candidates_examined,
            "spd_fraction": sens.sample.spd_fraction, "converged_share": sens.converged_share,
            "max_sd": {k: float(v) for k, v in sens.max_sd().items()}}, indent=1) + "\n")
    if r.sweep is not None:
        sw = r.sweep
        rows = []
        for k, w in enumerate(sw.w):
            row = [repr(float(w)), _num(sw.rms_mm[k]), _num(sw.energy[k]),
                   _num(sw.converged_share[k])]
            row += [_num(sw.agreement[k][n].rmse) if sw.agreement else "nan" for n in DOF_NAMES]
            rows.append(row)
        _write(d, "w_sweep.csv", _csv(rows, ["w", "rms_mm", "energy", "converged_share"]
                                      + [f"rmse_{n}" for n in DOF_NAMES]))


def read_results(folder):
    """Read a results folder back (dicts and arrays; no re-run).

    Returns
    -------
    dict with keys settings, trial, diagnostics, statistics, summary, kinematics
    ({model: array (F, 6)}), comparison ({model: (time, array)}), reference
    ((time, array) or None), basis (statistics.json's, {} when the folder has none),
    method (method.json, {} when the folder has none: older KneeMKO), and
    sensitivity / w_sweep tables when present.
    """
    folder = os.fspath(folder)

    def load_json(name):
        try:
            with open(os.path.join(folder, name), encoding="utf-8") as fh:
                return json.load(fh)
        except FileNotFoundError:
            raise TrialError(folder, name, "not a KneeMKO results folder (file missing)") \
                from None

    def load_table(name):
        with open(os.path.join(folder, name), encoding="utf-8") as fh:
            rows = list(csv.reader(fh))
        return rows[0], rows[1:]

    def floats(rows, cols):
        return np.array([[float(r[c]) if r[c] not in ("", "not available") else np.nan
                          for c in cols] for r in rows])

    out = {"settings": load_json("settings.json"), "trial": load_json("trial.json"),
           "diagnostics": load_json("diagnostics.json"),
           "statistics": load_json("statistics.json"), "summary": load_json("summary.json")}
    basis = out["statistics"].get("basis") if isinstance(out["statistics"], dict) else None
    out["basis"] = basis if isinstance(basis, dict) else {}
    out["method"] = {}
    if os.path.lexists(os.path.join(folder, "method.json")):
        method = read_json(os.path.join(folder, "method.json"), "method record")
        out["method"] = method if isinstance(method, dict) else {}
    out["kinematics"], out["comparison"] = {}, {}
    for code in out["settings"]["models"]:
        _, rows = load_table(f"kinematics_{code}.csv")
        out["kinematics"][code] = floats(rows, range(1, 7))
        _, rows = load_table(f"comparison_{code}.csv")
        a = floats(rows, range(0, 7))
        out["comparison"][code] = (a[:, 0], a[:, 1:])
    ref = os.path.join(folder, "kinematics_reference.csv")
    out["reference"] = None
    if os.path.exists(ref):
        _, rows = load_table("kinematics_reference.csv")
        a = floats(rows, range(0, 7))
        out["reference"] = (a[:, 0], a[:, 1:])
    for name in ("sensitivity_corridors.csv", "w_sweep.csv"):
        if os.path.exists(os.path.join(folder, name)):
            head, rows = load_table(name)
            out[name[:-4]] = (head, floats(rows, range(len(head))))
    return out


#: The summary files at the top of a multi-trial results folder (:func:`write_multi_results`).
MULTI_TRIALS_FOLDER = "trials"


def write_multi_results(results, out_dir, field="results folder"):
    """Write a multi-trial study's results folder, atomically, never over a user's files.

    Layout::

        .kneemko-results            the marker (as for one trial), listing the files below
        trials.json                 every trial: name, labels, "ok" or its error message,
                                    its sub-folder
        pooled_statistics.json      pooled agreement (solver.study.multi_trial): groups
                                    "all", "by_task", "by_subject"; R2017's envelope
        pooled_statistics.csv       the same, one row per group x model x DoF
        table_by_task.csv           R2017's table: task x model, bias and 1.96 sd per DoF
        trials/<name>/              each completed trial's results folder as
                                    :func:`write_results` writes it (with its own marker:
                                    ``read_results`` and ``kneemko report`` read it)

    The whole folder obeys :func:`write_results`' rules (new, empty, or one KneeMKO
    wrote; written under a temporary name and renamed into place).

    Parameters
    ----------
    results : solver.study.multi_trial.MultiTrialResults
    out_dir : str or path
    field : str
        How the user named the folder, for messages.

    Returns
    -------
    str
        The absolute path of ``out_dir``.

    Raises
    ------
    TrialError
        As :func:`write_results`; nothing is changed then.
    """
    from .bland_altman import R2017_ENVELOPE
    from .multi_trial import task_table

    def fill(d):
        sub_root = os.path.join(d, MULTI_TRIALS_FOLDER)
        os.mkdir(sub_root)
        index = []
        for name in results.order:
            entry = {"name": name, "labels": results.labels.get(name, {})}
            if name in results.trials:
                sub = safe_file_name(name, "trial")
                os.mkdir(os.path.join(sub_root, sub))
                _write_all(results.trials[name], os.path.join(sub_root, sub))
                _write_marker(os.path.join(sub_root, sub), sub)
                entry.update(status="ok", folder=f"{MULTI_TRIALS_FOLDER}/{sub}")
            else:
                entry.update(status="failed", error=results.errors.get(name, "not run"))
            index.append(entry)
        _write(d, "trials.json", _dumps({"name": results.name, "workers": results.workers,
                                         "elapsed_s": results.elapsed_s, "trials": index}))
        pooled = {"all": results.pooled().get("all"), "by_task": results.pooled("task"),
                  "by_subject": results.pooled("subject")}
        _write(d, "pooled_statistics.json", _dumps({
            "convention": CONVENTION, "pooled": pooled, "r2017_envelope": R2017_ENVELOPE,
            "method": "per model, the agreement over the concatenation of every trial's "
                      "scored frames (rotation differences wrapped to (-180, 180])"}))
        rows = []
        for kind, groups in (("all", {"all": pooled["all"]} if pooled["all"] else {}),
                             ("task", pooled["by_task"]), ("subject", pooled["by_subject"])):
            for g, grp in groups.items():
                for code, cells in grp["statistics"].items():
                    for dof in DOF_NAMES:
                        a = cells[dof]
                        rows.append([kind, g, code, dof, a["unit"], a["n"], a["left_out"],
                                     _num(a["bias"]), _num(a["sd"]), _num(a["loa_low"]),
                                     _num(a["loa_high"]), _num(a["rmse"]), _num(a["r2"]),
                                     len(grp["trials"])])
        _write(d, "pooled_statistics.csv", _csv(rows, [
            "group_by", "group", "model", "dof", "unit", "n", "left_out", "bias", "sd",
            "loa_low", "loa_high", "rmse", "r2", "trials"]))
        table = task_table(results)
        head = ["task", "model", "trials", "frames"] + [
            f"{dof}_{q}" for dof in DOF_NAMES for q in ("bias", "ci")] + ["outside_envelope"]
        _write(d, "table_by_task.csv", _csv(
            [[r["task"], r["model"], r["trials"], r["frames"]]
             + [_num(r[f"{dof}_{q}"]) for dof in DOF_NAMES for q in ("bias", "ci")]
             + [" ".join(r["outside_envelope"])] for r in table], head))

    return _write_folder(out_dir, field, fill)


def _write_folder(out_dir, field, fill):
    """Write a results folder atomically: ``fill(temporary folder)``, the marker, then
    the temporary swapped in by the plan of :func:`_plan` (create, replace, fill or
    refill); on failure nothing is changed and no temporary is left, or (the undo
    failing too) the :class:`TrialError` says where the previous results are kept."""
    path = os.path.abspath(os.fspath(out_dir))
    mode, real = _plan(path, field)
    created = []
    try:
        parent = os.path.dirname(real)
        if mode == "create":
            created = _makedirs(parent)
        where = real if mode in ("fill", "refill") else parent
        remove_stale_temporaries(where)
        tmp = make_temporary_folder(where, "kneemko-results")
        try:
            fill(tmp)
            _write_marker(tmp, os.path.basename(real))
            if mode in ("replace", "refill") and _plan(path, field) != (mode, real):
                # Checked again: a file the user put into the old folder while the
                # results were computed makes _plan refuse (TrialError), never lost.
                raise TrialError(path, field, "the folder changed while the results were "
                                 "written; nothing was changed, run again")
            {"create": lambda: os.rename(tmp, real), "replace": lambda: _replace(tmp, real),
             "refill": lambda: _refill(tmp, real), "fill": lambda: _fill(tmp, real)}[mode]()
        except BaseException:
            shutil.rmtree(tmp, ignore_errors=True)
            raise
    except BaseException as err:
        for d in reversed(created):
            try:
                os.rmdir(d)
            except OSError:
                break
        if isinstance(err, _NotUndone):
            cause = err.cause
            why = (cause.strerror or cause) if isinstance(cause, OSError) else "interrupted"
            raise TrialError(path, field, f"cannot write the results folder ({why}); "
                             f"{err.where}") from None
        if isinstance(err, OSError):
            raise TrialError(path, field, f"cannot write the results folder "
                             f"({err.strerror or err}); nothing was changed") from None
        raise
    return path
