"""Run a study: load and condition the trial, build the model, solve every knee model,
compare with the reference (or with a baseline model when there is none), and run the
sensitivity analysis and the w sweep when asked.

Comparison times: the reference's own time stamps. On the reference route the markers
are taken at those times (the ISB files share them); on the static route the estimate
is solved at the marker times and linearly interpolated to the reference times
(:func:`solver.trials.interpolate_to`); reference frames outside the marker time
range are left out and counted.
"""

from __future__ import annotations

import os
import time as _time
from dataclasses import dataclass, field, replace

import numpy as np

from .. import __version__
from ..joint_models import make_model
from ..kinematics import DOF_NAMES
from ..schema import validate
from ..solve import SolverOptions, solve
from ..stiffness import StiffnessMatrixError
from ..trials import conditioning as cond
from ..trials.load import describe, load_trial
from ..trials.marker_sets import (
    MarkerSet,
    apply_marker_set,
    build_model_from_static,
    find_preset,
)
from ..trials.poses_csv import read_poses_csv
from ..trials.trial import TrialError, interpolate_to
from ..trials.validate import solvable_models, validate_for_mko
from .bland_altman import agreement_table, common_frames, r2016_summary
from .plausibility import implausibility_notes
from .study_file import SCHEMA, Study

#: Most problems (frames x parameter sets) one sensitivity analysis or w sweep solves:
#: ~0.5 kB of memory a problem (measured: a sweep of 400 w on the demo's 169 frames), so
#: 5e6 is ~3 GB, and ~20 min on two cores.
MAX_BATCH_PROBLEMS = 5_000_000


@dataclass
class ModelRun:
    """One knee model's solution and its agreement."""

    code: str
    label: str
    dof_status: tuple
    result: object  # SolveResult at the solve times
    U: np.ndarray  # (Fc, 6) at the comparison times
    agreement: dict | None = None
    summary: dict | None = None
    elapsed_s: float = 0.0
    warnings: list = field(default_factory=list)  # implausible results (plausibility.py)
    #: What the joint model was calibrated with (:func:`calibration_record`).
    calibration: dict = field(default_factory=dict)

    def compare(self, U_cmp, compared_with, frames=None):
        """Set the agreement with ``U_cmp`` (None, or the model itself: no agreement),
        its R2016 summary and the implausibility warnings; ``kneemko run`` and the GUI
        both score a model here.

        ``frames`` (bool (Fc,), optional) scores only those comparison frames (the
        frames every compared model solved: :func:`scoring_basis`); the others count as
        left out in each cell.
        """
        if U_cmp is None or compared_with == f"model:{self.code}":
            self.agreement = self.summary = None
        else:
            self.agreement = agreement_table(self.U, U_cmp, frames=frames)
            self.summary = r2016_summary(self.agreement)
        self.warnings = implausibility_notes(self.code, self.result, self.U, self.agreement,
                                             compared_with)


@dataclass
class Prepared:
    """Everything the models need, built once per study."""

    trial: object
    model: object  # MultibodyModel
    x_calibration: np.ndarray
    markers: np.ndarray  # (Fs, m, 3) in model order
    time_solve: np.ndarray
    time_compare: np.ndarray
    U_reference: np.ndarray | None  # (Fc, 6)
    route: str
    notes: list = field(default_factory=list)
    #: Rigid poses of the motion, for the parallel mechanism's "range" calibration: the
    #: reference kinematics' (reference route), or a marker-only solve's converged poses
    #: (static route, when a parallel model is asked for; None if none converged).
    x_motion: np.ndarray | None = None
    #: How the knee centre was placed: {"asked", "used", "residual_mm", "source"}.
    knee_centre: dict = field(default_factory=dict)
    #: What U_reference is: {"kind": "reference" | "lab" | None, "label", "mapping"}.
    comparison: dict = field(default_factory=lambda: {"kind": None, "label": "",
                                                      "mapping": ""})
    #: A synthetic trial's truth (study setting "truth", static route):
    #: {"time" (Ft,), "x" (Ft, 24) the model's segments at the true poses, "U" (Ft, 6),
    #: "file", and with the markers file beside it "markers" (Ft, m, 3: the skin markers
    #: without STA, model order, m) and "sta_rms_mm" (m,: RMS over the solve frames of
    #: measured minus those, STA plus noise)}; drawn, never scored. None without one.
    truth: dict | None = None
    #: The true kinematics at the comparison times (Fc, 6; NaN outside the truth's times).
    U_truth: np.ndarray | None = None

    def to_compare(self, U):
        """Kinematics at the solve times -> at the comparison times."""
        if self.time_compare is self.time_solve or (
                len(self.time_compare) == len(self.time_solve)
                and np.allclose(self.time_compare, self.time_solve)):
            return U
        return interpolate_to(self.time_solve, U, self.time_compare)


@dataclass
class StudyResults:
    """What ``kneemko run`` writes and the GUI and reports read."""

    name: str
    settings: dict
    trial_info: dict
    time: np.ndarray  # comparison times (s)
    U_reference: np.ndarray | None
    compared_with: str  # "reference", "lab" (the file's own knee angles) or "model:<code>"
    runs: dict
    time_solve: np.ndarray = None  # times of the solved frames (s)
    sensitivity: object | None = None
    sweep: object | None = None
    notes: list = field(default_factory=list)
    version: str = __version__
    date: str = ""
    #: Which frames the statistics cover (:func:`scoring_basis`).
    basis: dict = field(default_factory=dict)
    #: How the model and the joint models were built (:func:`method_record`).
    method: dict = field(default_factory=dict)
    #: What the models are compared with, in words (e.g. "reference bone poses", "lab
    #: model (Vicon Plug-in Gait RKneeAngles), not a bone reference", "model none").
    comparison_label: str = ""

    def statistics(self):
        """{model: {dof: Agreement-as-dict}} (JSON-friendly)."""
        return {code: {dof: a.to_dict() for dof, a in run.agreement.items()}
                for code, run in self.runs.items() if run.agreement is not None}


def _checked_models(models, path):
    """The models asked for instead of the study's, validated as the study's are."""
    doc = {"models": list(models) if isinstance(models, (list, tuple)) else models}
    return validate(doc, {"models": SCHEMA["models"]}, path or "(study settings)")["models"]


def check_batch(study, frames, runs=None, n_w=None):
    """Refuse a sensitivity analysis or w sweep too large to hold in memory.

    Parameters
    ----------
    study : Study
    frames : int
        Frames solved (``len(prepared.time_solve)``).
    runs, n_w : int, optional
        Sensitivity runs / values of w asked for now (the GUI starts either on
        demand): checked whatever the study enables. By default the analyses the
        study enables are checked with the study's sizes.

    Raises
    ------
    TrialError
        When runs (or values of w) times frames exceeds :data:`MAX_BATCH_PROBLEMS`.
    """
    s = study.settings
    for key, on, n, asked in (("sensitivity.runs", s["sensitivity"]["enabled"],
                               s["sensitivity"]["runs"], runs),
                              ("w_sweep.n", s["w_sweep"]["enabled"], s["w_sweep"]["n"], n_w)):
        n = n if asked is None else int(asked)
        if (on or asked is not None) and n * frames > MAX_BATCH_PROBLEMS:
            raise TrialError(study.path or "(study settings)", key,
                             f"{n:,} x {frames:,} frames = {n * frames:,} problems; at most "
                             f"{MAX_BATCH_PROBLEMS:,} are solved together (about 3 GB): "
                             "ask for fewer, or crop the trial")


def _marker_set(study, trial):
    spec = study.settings["marker_set"]
    if spec is None:
        return find_preset(trial.labels, trial.side)
    if str(spec).startswith("preset:"):
        return MarkerSet.preset(spec[len("preset:"):])
    return MarkerSet.load(study.resolve("marker_set"))


def _conditioned(study, trial):
    c = study.settings["conditioning"]
    if c.get("crop"):
        trial = cond.crop_frames(trial, *c["crop"])
    if c.get("between_events"):
        trial = cond.crop_events(trial, *c["between_events"])
    if c.get("fill_gaps"):
        trial = cond.fill_gaps(trial, int(c["fill_gaps"]))
    if c.get("lowpass_hz"):
        trial = cond.lowpass(trial, float(c["lowpass_hz"]))
    return trial


def prepare(study: Study) -> Prepared:
    """Load, condition and validate the trial, and build the multi-body model.

    The study's settings are validated first (they may have changed since loading).
    """
    study.check()
    s = study.settings
    ms_spec = s["marker_set"]
    ms_arg = None
    if ms_spec is not None:
        # Resolved here, not handed on as a string: load_trial reads a string as a file
        # when one exists by that name, so "preset:../../x" would have read a file.
        ms_arg = (MarkerSet.preset(ms_spec[len("preset:"):]) if str(ms_spec).startswith(
            "preset:") else MarkerSet.load(study.resolve("marker_set")))
    trial = load_trial(study.resolve("trial"), marker_set=ms_arg, side=s["side"],
                       rate=s["rate"])
    if s["static"]:
        trial = replace(trial, static=load_trial(study.resolve("static"), marker_set=ms_arg,
                                                 side=trial.side))
    subject = {k: v for k, v in s["subject"].items() if v is not None}
    if trial.static is not None or trial.reference is None:
        # Joint centres the marker set computes (a Plug-in Gait hip centre, chord knee
        # and ankle centres) with the study's measurements; a measurement missing from
        # both the study and the file is one message naming the study field.
        ms = ms_arg or find_preset(trial.labels, trial.side)
        if ms is not None:
            trial = apply_marker_set(trial, ms, subject)
    ref_spec = s["reference"]
    if ref_spec and ref_spec != "trial":
        trial = replace(trial, reference=read_poses_csv(study.resolve("reference")))
    elif ref_spec is None and trial.reference is not None and s["static"]:
        pass  # a trial carrying its own reference keeps it
    trial = _conditioned(study, trial)
    notes = list(validate_for_mko(trial, models=s["models"]))
    route = s["model_building"]["route"]
    if route == "auto":
        # A static trial, or no reference at all (landmarks from the trial itself): static.
        route = "reference" if trial.static is None and trial.reference is not None \
            else "static"
    if route == "reference":
        from ..trials.reference_model import build_from_reference

        if trial.reference is None:
            raise TrialError(trial.provenance.file, "reference", "the reference route needs "
                             "reference bone poses (or give a static trial)")
        asked = s["model_building"]["knee_centre"]
        rm = build_from_reference(trial, knee_centre=asked)
        notes += list(rm.notes)
        U_ref = rm.U_reference
        x_motion = rm.model.kinematics.pose_at(U_ref[np.all(np.isfinite(U_ref), axis=1)])
        centre = {"asked": asked, "used": rm.knee_centre_method,
                  "residual_mm": (float(rm.knee_centre_residual_mm)
                                  if rm.knee_centre_method == "functional" else None),
                  "source": ("mid-epicondyles (LE, ME landmarks of the file)"
                             if rm.knee_centre_method == "anatomical" else
                             "fitted to the reference bone poses (METHOD Section 10)")}
        truth = _truth_reference(study, rm)
        return Prepared(trial, rm.model, rm.x_calibration, rm.markers, rm.time, rm.time,
                        U_ref, route, notes, x_motion, centre,
                        {"kind": "reference", "label": "reference bone poses",
                         "mapping": ""},
                        truth=truth, U_truth=_truth_at(truth, rm.markers, rm.time, rm.time))
    ms = _marker_set(study, trial)
    if ms is None:
        raise TrialError(trial.provenance.file, "marker_set", "no marker set matches the "
                         "file's labels; name one in the study")
    model, x_cal, n2 = build_model_from_static(trial, ms, align=s["model_building"]["align"],
                                               subject_overrides=subject)
    notes += n2
    markers = np.stack([trial.marker(lab) for lab in model.marker_names], axis=1)
    U_ref, t_cmp = None, trial.time
    comparison = {"kind": None, "label": "", "mapping": ""}
    if trial.reference is not None and s["comparison"] != "lab":
        U_ref, t_cmp = _static_route_reference(study, trial, model, x_cal)
        notes.append("reference kinematics: reference bone frames carrying the model's "
                     "segments as calibrated in the static trial")
        comparison = {"kind": "reference", "label": "reference bone poses", "mapping": ""}
    elif s["comparison"] in ("auto", "lab"):
        from ..trials.lab_angles import lab_knee_angles

        lab = lab_knee_angles(trial, trial.side)
        if lab is None and s["comparison"] == "lab":
            raise TrialError(study.path or trial.provenance.file, "comparison",
                             "\"lab\" needs the lab's own knee angles in the trial file "
                             "(e.g. RKneeAngles/LKneeAngles of Plug-in Gait); none found")
        if lab is not None:
            U_ref = lab.U
            comparison = {"kind": "lab", "label": lab.label, "mapping": lab.mapping}
            notes.append(f"compared with the {lab.label}: angles only ({lab.mapping})")
    # The static route's knee centre is the marker set's (mid-epicondyles or its own
    # knee-centre landmark): anatomical, whatever model_building.knee_centre says.
    centre = {"asked": s["model_building"]["knee_centre"], "used": "anatomical",
              "residual_mm": None,
              "source": f"landmarks of the static trial (marker set {ms.name!r})"}
    x_motion = None
    if s["parallel"]["calibration"] == "range" and {"parallel", "parallel_soft"} & set(
            s["models"]):
        x_motion = marker_only_poses(model, markers)
    truth = _truth(study, trial, model, x_cal)
    U_truth = _truth_at(truth, markers, trial.time, t_cmp)
    return Prepared(trial, model, x_cal, markers, trial.time, t_cmp, U_ref, route, notes,
                    x_motion=x_motion, knee_centre=centre, comparison=comparison,
                    truth=truth, U_truth=U_truth)


def _truth_at(truth, markers, t_markers, t_cmp):
    """The truth's kinematics at the comparison times (None without a truth); adds each
    marker's STA RMS (mm, ``truth["sta_rms_mm"]``) when the STA-free markers are known."""
    if truth is None:
        return None
    if "markers" in truth:
        clean = interpolate_to(truth["time"], truth["markers"], t_markers)
        d2 = np.sum((markers - clean) ** 2, axis=-1)
        ok = np.isfinite(d2)
        n = ok.sum(axis=0)
        truth["sta_rms_mm"] = np.where(n > 0, 1000.0 * np.sqrt(
            np.where(ok, d2, 0.0).sum(axis=0) / np.maximum(n, 1)), np.nan)
    return interpolate_to(truth["time"], truth["U"], t_cmp)


def _truth_reference(study, rm):
    """The study's true bone poses carrying the reference route's segments, or None.

    The route's segments are the bone frames carrying the points it chose
    (``rm.points``), so the truth is built as its reference is (``Q_from_bone_frame``)
    and the two differ only by the reference error.
    """
    from ..natural_coordinates import Q_from_bone_frame

    if not study.settings.get("truth"):
        return None
    return _truth_record(study, rm.model, lambda poses: np.concatenate(
        [Q_from_bone_frame(poses.rotation[seg], poses.origin[seg], *rm.points[seg])
         for seg in ("thigh", "shank")], axis=-1))


def _truth_record(study, model, x_of):
    """The study's truth file read: its poses carried by the model's segments
    (``x_of(poses)``), their kinematics and, when saved beside it, the STA-free markers."""
    path = study.resolve("truth")
    poses = read_poses_csv(path)
    x = x_of(poses)
    out = {"time": np.asarray(poses.time, float), "x": x, "U": model.kinematics.U(x),
           "file": path}
    beside = os.path.splitext(path)[0] + ".markers.json"
    if os.path.lexists(beside):
        out["markers"] = truth_markers(beside, poses, model.marker_names)
    return out


def _truth(study, trial, model, x_cal):
    """The study's true bone poses carrying the model's segments (static route), or None.

    The segments are placed in the bone frames as for the reference (the static trial's
    reference poses), so the truth and the reference differ only by the reference error.
    """
    from ..trials.reference import segment_in_bone_frames, x_from_bone_frames

    if not study.settings.get("truth"):
        return None
    file = study.path or "(study settings)"
    if not study.settings["static_reference"] or trial.static is None:
        raise TrialError(file, "truth", "the true poses are drawn on the static route only: "
                         "they need a static trial and its reference poses "
                         "(static_reference)")
    sref = read_poses_csv(study.resolve("static_reference"))
    local = segment_in_bone_frames(x_cal, sref, trial.static.time)
    return _truth_record(study, model, lambda poses: x_from_bone_frames(poses, local))


def truth_markers(path, poses, labels):
    """Skin markers without soft tissue artefact: their bone-frame positions (the JSON
    beside a study's truth poses) carried by the true poses.

    Parameters
    ----------
    path : str
        ``{"format": "kneemko-truth-markers", "unit": "mm", "markers": {label:
        {"segment": "thigh" | "shank", "local": [x, y, z]}}}``.
    poses : ReferencePoses
        The true bone poses.
    labels : sequence of str
        Markers wanted, in this order (NaN for a label the file does not hold).

    Returns
    -------
    array (Ft, m, 3)
        Lab positions (m) at the poses' times.

    Raises
    ------
    TrialError
        Naming the file and the field when the file is not such a document.
    """
    from ..files import read_json

    doc = read_json(path, "truth markers file")
    if not isinstance(doc, dict) or doc.get("format") != "kneemko-truth-markers":
        raise TrialError(path, "format", "expected \"kneemko-truth-markers\"")
    if doc.get("unit") != "mm":
        raise TrialError(path, "unit", "expected \"mm\"")
    markers = doc.get("markers")
    if not isinstance(markers, dict):
        raise TrialError(path, "markers", "expected {label: {segment, local}}")
    out = np.full((len(poses.time), len(labels), 3), np.nan)
    for j, lab in enumerate(labels):
        m = markers.get(lab)
        if m is None:
            continue
        seg = m.get("segment") if isinstance(m, dict) else None
        if seg not in ("thigh", "shank"):
            raise TrialError(path, f"markers.{lab}.segment", "expected \"thigh\" or \"shank\"")
        try:
            p = np.asarray(m.get("local"), float)
        except (TypeError, ValueError):
            p = np.full(1, np.nan)
        if p.shape != (3,) or not np.all(np.isfinite(p)) or np.abs(p).max() > 2000.0:
            raise TrialError(path, f"markers.{lab}.local", "expected 3 finite numbers (mm, "
                             "within 2 m of the bone frame's origin)")
        out[:, j] = poses.rotation[seg] @ (p / 1000.0) + poses.origin[seg]
    return out


def marker_only_poses(model, markers):
    """Motion poses for the parallel "range" calibration where there is no reference:
    model None's converged poses (markers alone; measured on the NTU trials, they choose
    less well than the reference poses, so the reference route keeps those)."""
    res = solve(model, make_model("none"), markers)
    return res.x[res.converged] if res.converged.any() else None


def _static_route_reference(study, trial, model, x_cal):
    """Reference kinematics with the model's own points and frames (static route).

    The static trial's reference poses give each segment's natural coordinates in its
    bone frame; the dynamic reference poses then carry them.
    """
    from ..trials.reference import segment_in_bone_frames, x_from_bone_frames

    if not study.settings["static_reference"]:
        raise TrialError(study.path or trial.provenance.file, "static_reference",
                         "comparing a static-calibrated model with reference poses needs the "
                         "reference poses of the static trial (static_reference), to place "
                         "the model's segments in the bone frames")
    sref = read_poses_csv(study.resolve("static_reference"))
    local = segment_in_bone_frames(x_cal, sref, trial.static.time if trial.static is not None
                                   else None)
    x_ref = x_from_bone_frames(trial.reference, local)
    return model.kinematics.U(x_ref), trial.reference.time


def neutral_pose(U0, kinematics, x_calibration):
    """The elastic model's U0 (deg, mm): the setting, or "calibration" = the mean
    kinematics of the calibration pose(s)."""
    if isinstance(U0, str) and U0 == "calibration":
        return kinematics.U(np.atleast_2d(x_calibration)).mean(axis=0)
    return np.asarray(U0, float)


def joint_for(study: Study, code, kinematics, x_calibration, x_motion=None, w=None):
    """The calibrated joint model ``code`` with the study's parameters.

    ``x_motion`` (the motion's poses, :attr:`Prepared.x_motion`) lets the parallel
    mechanisms' "range" calibration span the trial's flexion range. ``w`` overrides the
    elastic weight; it must be given when the study's w is "auto" (resolved by
    :func:`elastic_weight`, which needs a solve).
    """
    s = study.settings
    params = {}
    if code in ("parallel", "parallel_soft"):
        params["scale"] = float(s["parallel"]["scale"])
        how = s["parallel"]["calibration"]
        params["calibration"] = "range" if how == "range" else "mean"
        if how == "range":
            params["poses"] = x_motion
        if how == "extension":
            # The generic geometry's own pose: femur and tibia frames coinciding (U = 0).
            x_calibration = kinematics.pose_at(np.zeros((1, 6)))
    if code == "coupling":
        params["mode"] = s["coupling"]["curves"]
    if code == "elastic":
        if w is None and s["elastic"]["w"] == "auto":
            raise ValueError('elastic.w is "auto": resolve it first (elastic_weight)')
        params = {"stiffness": study.stiffness(),
                  "w": float(s["elastic"]["w"] if w is None else w),
                  "U0": neutral_pose(s["elastic"]["U0"], kinematics, x_calibration)}
    return make_model(code, **params).calibrate(kinematics, x_calibration)


def elastic_weight(study: Study, p: Prepared, options=None, cancel=None, progress=None):
    """The elastic weight to use and R2016's automatic one.

    Returns
    -------
    w : float
        The study's w, or the automatic one when the study says "auto".
    auto : AutoWeight
        :func:`solver.study.auto_w.auto_weight` on this trial (always computed, so that
        results and reports can show it beside the study's value).
    """
    from .auto_w import auto_weight

    setting = study.settings["elastic"]["w"]
    probe = joint_for(study, "elastic", p.model.kinematics, p.x_calibration,
                      w=1e-8 if setting == "auto" else None)
    aw = auto_weight(p.model, probe, p.markers, options=options, cancel=cancel,
                     progress=progress)
    return (float(aw.w) if setting == "auto" else float(setting)), aw


def scoring_basis(U_by_model, U_cmp, how="common"):
    """Which comparison frames each model is scored on (study ``statistics.frames``).

    Parameters
    ----------
    U_by_model : dict code -> array (Fc, 6)
    U_cmp : array (Fc, 6) or None
        What the models are compared with.
    how : {"common", "own"}
        "common": the frames every model solved (all six DoFs finite) and the
        comparison has; "own": each model on the frames it solved.

    Returns
    -------
    frames : bool array (Fc,) or None
        The common frames (None for "own" or without a comparison).
    basis : dict
        {"frames", "n_frames", "n_common", "left_out": {code: frames that model solved
        but that are not scored because another model did not solve them}}.
    """
    n = 0 if U_cmp is None else len(U_cmp)
    basis = {"frames": how, "n_frames": n, "n_common": None,
             "left_out": {c: 0 for c in U_by_model}}
    if U_cmp is None or how == "own":
        return None, basis
    # DoFs the comparison never has (a lab model's angles carry no displacements) do
    # not decide which frames are common.
    cols = np.any(np.isfinite(U_cmp), axis=0)
    frames, left_out = common_frames({c: np.asarray(U)[:, cols] for c, U in U_by_model.items()},
                                     np.asarray(U_cmp)[:, cols])
    basis["n_common"] = int(frames.sum())
    basis["left_out"] = left_out
    return frames, basis


def calibration_record(code, joint):
    """What one joint model was calibrated with, for results and reports."""
    rec = {}
    if code in ("parallel", "parallel_soft"):
        rec["calibration"] = getattr(joint, "calibration", "")
        if getattr(joint, "calibration_U", None) is not None:
            rec["pose_U"] = [float(v) for v in joint.calibration_U]
        if getattr(joint, "path_table", None) is not None:
            rec["flexion_range"] = [float(v) for v in joint.flexion_range]
    elif code == "coupling":
        rec["curves"] = joint.mode
    elif code == "elastic":
        rec["w"] = float(joint.w[0])
    return rec


def method_record(study: Study, p: Prepared, runs, w_auto=None):
    """How the model and each joint model were built (``method.json``, the report)."""
    s = study.settings
    out = {"route": p.route, "knee_centre": dict(p.knee_centre),
           "comparison": dict(p.comparison)}
    if "coupling" in runs:
        out["coupling"] = {"curves": s["coupling"]["curves"],
                           "formula": ("secondary_k(theta1) = f_k(theta1) - f_k(theta1_cal) "
                                       "+ U_cal,k" if s["coupling"]["curves"] == "calibrated"
                                       else "Walker's absolute values")}
    par = {c: runs[c].calibration for c in ("parallel", "parallel_soft") if c in runs}
    if par:
        first = next(iter(par.values()))
        out["parallel"] = {"calibration": s["parallel"]["calibration"],
                           "scale": float(s["parallel"]["scale"]),
                           "pose_U": first.get("pose_U"),
                           "flexion_range": first.get("flexion_range"), "models": par}
    if "elastic" in runs or w_auto is not None:
        out["elastic"] = {"w_setting": s["elastic"]["w"],
                          "w_used": (runs["elastic"].calibration.get("w")
                                     if "elastic" in runs else None),
                          "auto": None if w_auto is None else w_auto.to_dict()}
    return out


def run_study(study: Study, models=None, progress=None, cancel=None, prepared=None):
    """Run a study; returns :class:`StudyResults` (nothing is written here).

    Parameters
    ----------
    models : list of str, optional
        Overrides the study's models.
    progress : callable(fraction, message), optional
    cancel : callable() -> bool, optional
    """
    study.check()  # settings changed since loading (command line, GUI) are checked too
    s = study.settings
    codes = list(s["models"]) if models is None else _checked_models(models, study.path)
    p = prepared or prepare(study)
    # Models the visible markers cannot determine (e.g. None with a two-marker shank)
    # are skipped with a note; validation already refused a trial none can solve.
    ok, skipped, _ = solvable_models(p.trial, codes)
    if skipped:
        codes = [c for c in codes if c in ok]
        p.notes.append("skipped (too few visible markers for these models): " + "; ".join(
            f"{c} {why}" for c, why in skipped.items()))
    if not codes:
        raise TrialError(study.path or "(study settings)", "models", "none of the models "
                         "asked for can solve this trial: " + "; ".join(
                             f"{c} {why}" for c, why in skipped.items()))
    check_batch(study, len(p.time_solve))
    file = study.path or "(study settings)"
    opts = SolverOptions(**{k: v for k, v in s["solver"].items()})
    needs_elastic = ("elastic" in codes or s["sensitivity"]["enabled"]
                     or s["w_sweep"]["enabled"])
    n_steps = (len(codes) + int(s["sensitivity"]["enabled"]) + int(s["w_sweep"]["enabled"])
               + int(needs_elastic))
    w_used, w_auto = None, None
    if needs_elastic:
        try:
            w_used, w_auto = elastic_weight(
                study, p, opts, cancel=cancel,
                progress=lambda f, m: progress and progress(f / n_steps, f"auto w: {m}"))
        except StiffnessMatrixError as err:
            raise TrialError(file, "elastic.stiffness", str(err)) from None

    def calibrated(code):
        # A stiffness matrix the elastic model cannot use is a fault of the study file.
        try:
            return joint_for(study, code, p.model.kinematics, p.x_calibration, p.x_motion,
                             w=w_used)
        except StiffnessMatrixError as err:
            raise TrialError(file, "elastic.stiffness", str(err)) from None
    runs = {}
    for k, code in enumerate(codes):
        k = k + int(needs_elastic)
        def prog(f, msg, k=k, code=code):
            if progress:
                progress((k + f) / n_steps, f"{code}: {msg}")

        joint = calibrated(code)
        t0 = _time.perf_counter()
        res = solve(p.model, joint, p.markers, options=opts, progress=prog, cancel=cancel)
        runs[code] = ModelRun(code, joint.label, joint.dof_status, res, p.to_compare(res.U),
                              elapsed_s=_time.perf_counter() - t0,
                              calibration=calibration_record(code, joint))
    if p.U_reference is not None and s["comparison"] != "baseline":
        compared_with = "lab" if p.comparison.get("kind") == "lab" else "reference"
        U_cmp = p.U_reference
        label = p.comparison.get("label") or "reference bone poses"
    else:
        base = s["baseline"]
        if base not in runs:
            joint = calibrated(base)
            res = solve(p.model, joint, p.markers, options=opts, cancel=cancel)
            U_base = p.to_compare(res.U)
        else:
            U_base = runs[base].U
        compared_with, U_cmp = f"model:{base}", U_base
        label = f"model {base} (no reference)"
    scored = {c: r.U for c, r in runs.items() if compared_with != f"model:{c}"}
    frames, basis = scoring_basis(scored, U_cmp, s["statistics"]["frames"])
    for run in runs.values():
        run.compare(U_cmp, compared_with, frames)
    sens = sweep = None
    step = len(codes) + int(needs_elastic)
    if s["sensitivity"]["enabled"]:
        from .sensitivity import SensitivitySettings, run_sensitivity

        cfg = s["sensitivity"]
        st = SensitivitySettings(runs=int(cfg["runs"]), candidates=int(cfg["candidates"]),
                                 spread=float(cfg["spread"]),
                                 zero_spread=float(cfg["zero_spread"]), seed=int(cfg["seed"]))
        nominal = calibrated("elastic")
        x_nom = runs["elastic"].result.x if "elastic" in runs else None
        try:
            sens = run_sensitivity(p.model, nominal, p.markers, st, x_nominal=x_nom,
                                   options=opts, progress=lambda f, m: progress and progress(
                                       (step + f) / n_steps, f"sensitivity: {m}"),
                                   cancel=cancel)
        except StiffnessMatrixError as err:  # e.g. too few SPD candidates
            raise TrialError(file, "sensitivity", str(err)) from None
        step += 1
    if s["w_sweep"]["enabled"]:
        from .w_sweep import log_range, sweep_w

        cfg = s["w_sweep"]
        nominal = calibrated("elastic")
        sweep = sweep_w(p.model, nominal, p.markers,
                        log_range(float(cfg["lo"]), float(cfg["hi"]), int(cfg["n"])),
                        options=opts, cancel=cancel,
                        progress=lambda f, m: progress and progress(
                            (step + f) / n_steps, f"w sweep: {m}"))
        if p.U_reference is not None:
            sweep.agreement = [agreement_table(p.to_compare(sweep.U[k]), p.U_reference)
                               for k in range(len(sweep.w))]
            sweep.summary = [r2016_summary(a) for a in sweep.agreement]
    notes = list(p.notes)
    if p.U_reference is None:
        notes.append(f"no reference is available: each model is compared with the "
                     f"{s['baseline']} model instead")
    notes += [w for run in runs.values() for w in run.warnings]
    if w_auto is not None and not w_auto.met:
        notes.append(f"automatic w: {w_auto.note}")
    if basis["n_common"] is not None and any(basis["left_out"].values()):
        notes.append(f"statistics on the {basis['n_common']} frames every model solved; "
                     "left out: " + ", ".join(f"{c} {n}" for c, n in basis["left_out"].items()
                                              if n))
    if progress:
        progress(1.0, "done")
    return StudyResults(
        name=s["name"] or study.path, settings=study.to_dict(), trial_info=describe(p.trial),
        time=p.time_compare, U_reference=p.U_reference, compared_with=compared_with,
        runs=runs, sensitivity=sens, sweep=sweep, notes=notes, time_solve=p.time_solve,
        date=_time.strftime("%Y-%m-%d %H:%M:%S"), basis=basis,
        method=method_record(study, p, runs, w_auto), comparison_label=label)


__all__ = ["ModelRun", "Prepared", "StudyResults", "prepare", "run_study", "joint_for",
           "elastic_weight", "scoring_basis", "truth_markers", "calibration_record",
           "method_record", "check_batch", "DOF_NAMES"]
