"""The results folder ``kneemko run`` writes, and reading it back.

Files (all kinematics in degrees and millimetres, stored convention: extension +,
adduction +, internal rotation +, lateral +, anterior +, proximal +)::

    settings.json            the study settings used, software version, date, notes
    trial.json               what was loaded (kneemko inspect's description)
    kinematics_<model>.csv   per solve frame: time, EF..PD, status, iterations,
                             rms_mm, max_violation
    kinematics_reference.csv at the comparison times (when there is a reference)
    comparison_<model>.csv   the model's kinematics at the comparison times
    statistics.csv/.json     per model and DoF: n, left out, bias, sd, limits of
                             agreement, RMSE, r2 ("not available" when undefined)
    summary.json             R2016-style summary per model, compared with what
    diagnostics.json         per model: converged share, frames not solved and why
    sensitivity_*.csv        corridors over time and the sampled coefficients
    w_sweep.csv              residual, energy and agreement per w

The folder is written under a temporary name next to the target and renamed into
place, so an interrupted run never leaves a half-written results folder.
"""

from __future__ import annotations

import csv
import io
import json
import os
import shutil
import tempfile

import numpy as np

from ..kinematics import DOF_NAMES, DOF_UNITS
from ..solve import STATUS_TEXT

CONVENTION = ("degrees and millimetres; extension +, adduction +, internal rotation +, "
              "lateral +, anterior +, proximal + (R2016 naming; left knees mirrored)")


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


def _write(folder, name, text):
    with open(os.path.join(folder, name), "w", encoding="utf-8", newline="") as fh:
        fh.write(text)


def write_results(results, out_dir):
    """Write the results folder atomically; returns its path."""
    out_dir = os.path.abspath(os.fspath(out_dir))
    parent = os.path.dirname(out_dir)
    os.makedirs(parent, exist_ok=True)
    tmp = tempfile.mkdtemp(prefix=".kneemko-results-", dir=parent)
    try:
        _write_all(results, tmp)
        if os.path.isdir(out_dir):
            old = tempfile.mkdtemp(prefix=".kneemko-old-", dir=parent)
            os.rmdir(old)
            os.replace(out_dir, old)
            os.replace(tmp, out_dir)
            shutil.rmtree(old, ignore_errors=True)
        else:
            os.replace(tmp, out_dir)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return out_dir


def _write_all(r, d):
    meta = {"name": r.name, "version": r.version, "date": r.date, "convention": CONVENTION,
            "compared_with": r.compared_with, "notes": r.notes, "settings": r.settings,
            "models": list(r.runs)}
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
    _write(d, "statistics.json", json.dumps({"compared_with": r.compared_with,
                                             "convention": CONVENTION,
                                             "statistics": stats_json}, indent=1) + "\n")
    _write(d, "summary.json", json.dumps({"compared_with": r.compared_with,
                                          "summary": summary}, indent=1) + "\n")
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
    ((time, array) or None), and sensitivity / w_sweep tables when present.
    """
    from ..trials.trial import TrialError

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
