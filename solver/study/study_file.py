"""The study file: one human-editable JSON document describing a whole study.

Paths are relative to the study file. Layout (every key optional but ``trial``)::

    {
      "format": "kneemko-study", "version": 1,
      "name": "Stair ascent demo",
      "trial": "dynamic.c3d",
      "static": "static.c3d",                 # calibration trial (static route)
      "reference": "reference_poses.csv",     # or "trial": the trial carries it (ISB)
      "static_reference": "static_poses.csv", # reference poses during the static trial
      "truth": null,                          # a synthetic trial's true bone poses (pose
                                              # CSV, static route): drawn, never scored
      "marker_set": "markerset.json",         # or "preset:r2016_10_markers"; null: auto
      "side": null,                           # "right" / "left"; null: from the file
      "subject": {"knee_width_mm": null, "ankle_width_mm": null, "leg_length_mm": null,
                  "marker_diameter_mm": null, "inter_asis_distance_mm": null,
                  "asis_trochanter_distance_mm": null},
                                              # measurements for joint centres (Plug-in
                                              # Gait chord, Davis / Harrington hip); null:
                                              # from the C3D (PROCESSING), or asked for
      "conditioning": {"crop": null, "between_events": null, "fill_gaps": null,
                       "lowpass_hz": null},
      "rate": null,                           # Hz: overrides an ISB file's free-text rate
      "model_building": {"route": "auto", "knee_centre": "auto", "align": true},
      "models": ["none", "spherical", "hinge", "parallel", "parallel_soft", "coupling",
                 "elastic"],
      "baseline": "none",                     # compared against when there is no reference
      "comparison": "auto",                   # reference poses; else the lab's own knee
                                              # angles in the file (e.g. RKneeAngles);
                                              # else the baseline model ("lab",
                                              # "baseline" force one)
      "elastic": {"stiffness": {...preset layout...}, "w": 1e-8, "U0": [...]},
                                              # U0 may be "calibration": U of the
                                              # calibration pose (default for ISB trials);
                                              # w may be "auto": R2016's rule, marker
                                              # and energy terms equal (study/auto_w.py)
      "parallel": {"scale": 1.0, "calibration": "range"},  # "range": lengths measured
                                              # on a pose whose assembly path spans the
                                              # trial's flexion; "mean" (alias "study"):
                                              # the calibration (trial-mean) pose;
                                              # "extension": frames coinciding (U = 0)
      "coupling": {"curves": "calibrated"},   # through the calibration pose; "absolute":
                                              # Walker's values
      "sensitivity": {"enabled": false, "runs": 511, "candidates": 100000,
                      "spread": 50.0, "zero_spread": 0.1, "seed": 0},
      "w_sweep": {"enabled": false, "lo": 1e-11, "hi": 1e-5, "n": 13},
      "statistics": {"frames": "common"},     # every model scored on the frames all of
                                              # them solved; "own": each on its own
      "solver": {"max_iterations": 60, "step_tolerance": 1e-10,
                 "constraint_tolerance": 1e-9}
    }

Many trials (a multi-trial study, :mod:`solver.study.multi_trial`): instead of ``trial``
the document holds a list ``trials``; every other setting above is shared, and each
entry gives its own files and labels (only ``trial`` is required)::

      "trials": [
        {"name": "NTU_walking",                # sub-folder of the results; default: the
                                               # trial file's name; unique
         "trial": "NTU_walking.mat", "static": null, "reference": "trial",
         "static_reference": null, "marker_set": null, "side": null, "rate": null,
         "crop": [0, 120],                     # = conditioning.crop, for this trial
         "subject": {...}, "conditioning": {...},   # override the shared ones by key
         "labels": {"subject": "S1", "task": "walking", "condition": null}},
        ...
      ]

Each entry is checked with the rules of :data:`SCHEMA` (a bad value names
``trials[i].<field>``), ``labels`` with :data:`LABEL_SCHEMA`. A study without ``trials``
is a single-trial study and loads exactly as before (:meth:`Study.load`);
:func:`trial_entries` derives one :class:`Study` per entry.

``route``: "reference" builds the model from the reference bone poses (METHOD
Section 10, no static trial needed), "static" from the static trial's landmarks
(R2016), "auto" picks "static" when a static trial is given, else "reference".
``knee_centre`` (reference route): "anatomical" (mid-epicondyles; "epicondyles" is an
alias), "functional" (fitted to the reference poses), or "auto": anatomical where the
file has the LE and ME landmarks, functional otherwise with a note (METHOD Section 10).
The stiffness matrix is stored with the provenance of every coefficient.

Every setting is checked against :data:`SCHEMA` (type, allowed values or range, and why
those bounds) when the file is read and again before a study is prepared or run (the
command line and the GUI change settings after loading): a bad value is one
:class:`~solver.trials.trial.TrialError` naming the file and the dotted field, e.g.
``w_sweep.n: expected an integer 2..1000, got 10000000 (a number)``. The bounds are far
beyond what a real study uses; they exist so that no setting can ask for unbounded
memory or time. ``solver.schema.schema_table(SCHEMA)`` prints the schema as a table.
"""

from __future__ import annotations

import copy
import json
import os
from dataclasses import dataclass, field

import numpy as np

from ..joint_models import MODELS
from ..schema import (
    AnyOf,
    Bool,
    Choice,
    Custom,
    Int,
    Invalid,
    ListOf,
    Nullable,
    Real,
    Text,
    Tuple,
    short,
    validate,
)
from ..solve import OPTION_RULES
from ..stiffness import StiffnessMatrix, r2016_neutral_pose, r2016_weight
from ..trials.marker_sets import SUBJECT_FIELDS
from ..trials.reference_model import KNEE_CENTRE_METHODS
from ..trials.trial import MAX_RATE_HZ, TrialError

#: The study's ``subject`` measurements (mm) and their bounds (marker_sets.SUBJECT_FIELDS).
SUBJECT_BOUNDS = {key: bounds for key, _names, bounds in SUBJECT_FIELDS.values()}
SUBJECT_KEYS = tuple(SUBJECT_BOUNDS)

FORMAT = "kneemko-study"
ALL_MODELS = ["none", "spherical", "hinge", "parallel", "parallel_soft", "coupling", "elastic"]
#: A study file larger than this is not read (a real one is a few kB).
MAX_FILE_BYTES = 10_000_000


def default_settings():
    """Every setting with its default value."""
    return {
        "format": FORMAT, "version": 1, "name": "",
        "trial": None, "static": None, "reference": None, "static_reference": None,
        "truth": None, "marker_set": None, "side": None, "rate": None,
        "subject": {k: None for k in SUBJECT_KEYS},
        "conditioning": {"crop": None, "between_events": None, "fill_gaps": None,
                         "lowpass_hz": None},
        "model_building": {"route": "auto", "knee_centre": "auto", "align": True},
        "models": list(ALL_MODELS),
        "baseline": "none",
        "comparison": "auto",
        "elastic": {"stiffness": StiffnessMatrix.r2016().to_dict(), "w": r2016_weight(),
                    "U0": [float(v) for v in r2016_neutral_pose()]},
        "parallel": {"scale": 1.0, "calibration": "range"},
        "coupling": {"curves": "calibrated"},
        "sensitivity": {"enabled": False, "runs": 511, "candidates": 100_000,
                        "spread": 50.0, "zero_spread": 0.1, "seed": 0},
        "w_sweep": {"enabled": False, "lo": 1e-11, "hi": 1e-5, "n": 13},
        "statistics": {"frames": "common"},
        "solver": {"max_iterations": 60, "step_tolerance": 1e-10,
                   "constraint_tolerance": 1e-9},
    }


#: Largest |coefficient| of a stiffness matrix (R2016's largest is 8,819).
MAX_STIFFNESS = 1e9
#: Smallest w x (smallest eigenvalue of the reduced stiffness): the compliance
#: 1 / (w S) stays below 1e30 (the solver was checked to 3e30; far below this floor the
#: elastic knee is the model "none" anyway, and near 1e-308 the compliance overflows).
MIN_W_STIFFNESS = 1e-30


def _stiffness(v):
    """The preset layout, parsed; other keys may only carry short notes."""
    S = StiffnessMatrix.from_dict(v)
    if np.max(np.abs(S.values)) > MAX_STIFFNESS:
        raise Invalid(f"a coefficient of magnitude {np.max(np.abs(S.values)):.3g}; at most "
                      f"{MAX_STIFFNESS:g}")
    for k, x in v.items():
        if k in ("upper_triangle", "provenance_upper_triangle"):
            continue
        ok = (isinstance(x, str) and len(x) <= 10_000) or x is None or \
            (isinstance(x, (int, float)) and not isinstance(x, bool)) or \
            (isinstance(x, list) and len(x) <= 36 and all(
                isinstance(y, (str, int, float)) and not isinstance(y, bool) for y in x))
        if not ok:
            raise Invalid(f"{k!r} is {short(x)}; besides the matrix only text, numbers and "
                          "short lists of them are kept")
    return v


_INDEX = Int(0, 10**9)
_LABEL = Text(200, what="an event label")
_ANGLE, _SHIFT = Real(-180.0, 180.0), Real(-200.0, 200.0)
_PATH = Text(4096, what="a path")

#: Every setting: (rule, why these bounds). Checked in this order by :func:`check_settings`.
SCHEMA = {
    "version": (Int(1, 1), "the only study format version so far"),
    "name": (Text(200, empty=True), "shown in titles and used as a folder name"),
    "trial": (_PATH, "a file path (PATH_MAX is 4096)"),
    "static": (Nullable(_PATH), "a file path, or none"),
    "reference": (Nullable(_PATH), "a pose CSV path, \"trial\" (the trial carries it), or none"),
    "static_reference": (Nullable(_PATH), "a pose CSV path, or none"),
    "truth": (Nullable(_PATH), "a pose CSV path (a synthetic trial's true bone poses), or "
                               "none"),
    "marker_set": (Nullable(_PATH), "a marker-set path, \"preset:NAME\", or none (auto)"),
    "side": (Choice(None, "right", "left"), "null: from the file"),
    **{f"subject.{k}": (Nullable(Real(lo, hi, unit="mm")),
                        "null: from the C3D's subject parameters; bounds of an adult or "
                        "child's body") for k, (lo, hi) in SUBJECT_BOUNDS.items()},
    "rate": (Nullable(Real(0.0, MAX_RATE_HZ, unit="Hz", lo_open=True)),
             "null: from the file; overrides an ISB file's free-text rate (other formats "
             "refuse a rate that differs from their time stamps)"),
    "conditioning.crop": (Nullable(Tuple(_INDEX, _INDEX, what="[first, last] frame indices, "
                                         "integers 0..10^9")),
                          "0-based inclusive frames; checked against the trial's length when "
                          "it is cropped"),
    "conditioning.between_events": (
        Nullable(AnyOf(Tuple(_LABEL, _LABEL), Tuple(_LABEL, _LABEL, Int(0, 100_000)),
                       expected="[start label, end label] or [start, end, occurrence 0..100,000]")),
        "labels of the trial's events"),
    "conditioning.fill_gaps": (Nullable(Int(0, 100_000)),
                               "longest gap filled, in samples (0 or null: off)"),
    "conditioning.lowpass_hz": (Nullable(Real(0.0, 100_000.0, unit="Hz")),
                                "cut-off (0 or null: off); checked against half the rate "
                                "when filtering"),
    "model_building.route": (Choice("auto", "static", "reference"), "see above"),
    "model_building.knee_centre": (Choice(*KNEE_CENTRE_METHODS),
                                   "reference route only; auto: anatomical where the file "
                                   "has LE and ME, else functional (noted)"),
    "model_building.align": (Bool(), "the aligned JCS on or off"),
    "models": (ListOf(Choice(*MODELS), 1, len(MODELS), unique=True), "the knee models"),
    "baseline": (Choice(*MODELS), "compared against when there is no reference"),
    "comparison": (Choice("auto", "lab", "baseline"),
                   "auto: the reference poses, else the lab's own knee angles stored in the "
                   "file (Plug-in Gait, pyCGM2), else the baseline model"),
    "elastic.stiffness": (Custom(_stiffness, "a stiffness matrix in the preset layout"),
                          "6x6 upper triangle with provenance"),
    "elastic.w": (AnyOf(Choice("auto"), Real(1e-15, 1.0),
                        expected="\"auto\" or a number 1e-15..1"),
                  "auto: R2016's rule (marker and energy terms equal at the solution); 0 is "
                  "the model \"none\" (so is 1e-15 to 1e-10 deg); 1 is five decades above "
                  "the stiffest useful w (R2016: 1e-8; the sweep default ends at 1e-5)"),
    "elastic.U0": (AnyOf(Choice("calibration"), Tuple(*[_ANGLE] * 3, *[_SHIFT] * 3),
                         expected="\"calibration\" or 6 numbers [EF, AA, IER in [-180, 180] "
                         "deg, LM, AP, PD in [-200, 200] mm]"),
                   "angles are defined to 180 deg; 200 mm is far beyond any knee's translation"),
    "parallel.scale": (Real(0.1, 10.0), "the generic geometry scaled to a subject; the GUI "
                       "offers 0.5..2"),
    "parallel.calibration": (Choice("range", "mean", "study", "extension"),
                             "which pose calibrates lengths (\"study\" = \"mean\", the "
                             "earlier default; METHOD Section 10)"),
    "coupling.curves": (Choice("calibrated", "absolute"), "through the calibration pose or "
                        "Walker's values (METHOD Section 5)"),
    "sensitivity.enabled": (Bool(), ""),
    "sensitivity.runs": (Int(1, 100_000), "R2016 kept 511; every run is a solve of every "
                         "frame (runs x frames is bounded too: run.MAX_BATCH_PROBLEMS)"),
    "sensitivity.candidates": (Int(1, 4_000_000), "R2016 drew 1.6e6; the Latin hypercube "
                               "is drawn at once, ~360 bytes a candidate at peak (measured): "
                               "4e6 is 1.4 GB"),
    "sensitivity.spread": (Real(0.0, 10_000.0, lo_open=True), "sd in multiples of |nominal| "
                           "(R2016: 50)"),
    "sensitivity.zero_spread": (Real(0.0, 100.0), "sd of a zero coefficient, relative"),
    "sensitivity.seed": (Int(0, 2**32 - 1), "numpy's seed range"),
    "w_sweep.enabled": (Bool(), ""),
    "w_sweep.lo": (Real(1e-15, 1.0), "as elastic.w"),
    "w_sweep.hi": (Real(1e-15, 1.0), "as elastic.w; above lo"),
    "w_sweep.n": (Int(2, 1000), "1000 values of w over 10 decades is 100 per decade; each is "
                  "a solve of every frame"),
    "statistics.frames": (Choice("common", "own"),
                          "common: every model scored on the frames all the models compared "
                          "solved (counts left out are reported); own: each on its own"),
    "solver.max_iterations": (OPTION_RULES["max_iterations"], "the default 60 suffices; "
                              "10,000 keeps a non-converging frame from running for hours"),
    "solver.step_tolerance": (OPTION_RULES["step_tolerance"],
                              "below 1e-15 m (float64 resolution of positions near 1 m) it "
                              "can never be met; above 1 cm a frame is not solved"),
    "solver.constraint_tolerance": (OPTION_RULES["constraint_tolerance"],
                                    "m or rad; the same reasons"),
}
_SECTIONS = ("subject", "conditioning", "model_building", "elastic", "parallel", "coupling",
             "sensitivity", "w_sweep", "statistics", "solver")


def check_settings(s, path=""):
    """Validate a study's settings against :data:`SCHEMA` (in place: values normalised).

    Parameters
    ----------
    s : dict
        Complete settings (as :func:`default_settings`, values possibly changed).
    path : str
        The study file, named in the message ("" : the study has no file).

    Raises
    ------
    TrialError
        Naming the file and the dotted field, with what was expected and what was found.
    """
    path = path or "(study settings)"
    for key in ("trial", *SCHEMA):
        top = key.split(".")[0]
        if top not in s:
            raise TrialError(path, top, "missing setting")
    validate(s, SCHEMA, path, sections=_SECTIONS)
    crop = s["conditioning"]["crop"]
    if crop is not None and crop[0] > crop[1]:
        raise TrialError(path, "conditioning.crop", f"expected first <= last, got {crop}")
    sens = s["sensitivity"]
    if sens["runs"] > sens["candidates"]:
        raise TrialError(path, "sensitivity.runs", f"expected at most the number of candidates "
                         f"({sens['candidates']}), got {sens['runs']}")
    sw = s["w_sweep"]
    if not sw["lo"] < sw["hi"]:
        raise TrialError(path, "w_sweep.hi", f"expected a value above w_sweep.lo "
                         f"({sw['lo']:g}), got {sw['hi']:g}")
    ev = StiffnessMatrix.from_dict(s["elastic"]["stiffness"]).reduced_eigenvalues()[0]
    if ev > 0:  # a matrix that is not SPD is refused when the elastic model is built
        for key, w in (("elastic.w", s["elastic"]["w"]), ("w_sweep.lo", sw["lo"])):
            if w == "auto":
                continue  # checked on the value found (auto_w searches a bounded range)
            if w * ev < MIN_W_STIFFNESS:
                raise TrialError(path, key, f"expected w x the smallest eigenvalue of the "
                                 f"reduced stiffness matrix >= {MIN_W_STIFFNESS:g} (else the "
                                 f"compliance 1/(w S) is unusable), got {w:g} x {ev:.3g} = "
                                 f"{w * ev:.3g}: use a larger w or a stiffer matrix")
    return s


def _merge(base, over, where, path):
    for k, v in over.items():
        if k not in base:
            raise TrialError(path or "(study settings)", f"{where}{k}",
                             f"unknown setting {k!r}; expected one of "
                             f"{', '.join(sorted(base))}")
        if isinstance(base[k], dict) and k != "stiffness" and v is not None:
            if not isinstance(v, dict):
                raise TrialError(path or "(study settings)", f"{where}{k}",
                                 f"expected an object, got {short(v)}")
            _merge(base[k], v, f"{where}{k}.", path)
        else:
            base[k] = v


@dataclass
class Study:
    """A study: settings plus the folder its relative paths are resolved against."""

    settings: dict
    folder: str = "."
    path: str = ""
    notes: list = field(default_factory=list)

    @classmethod
    def from_dict(cls, d, folder=".", path=""):
        """Validate and complete a parsed study document."""
        if not isinstance(d, dict) or d.get("format") != FORMAT:
            raise TrialError(path, "format", f"not a study file (expected \"format\": "
                             f"\"{FORMAT}\")")
        if "trials" in d:
            raise TrialError(path or "(study settings)", "trials", "a study of several "
                             "trials: run it with kneemko run (the single-trial commands "
                             "and the window take a study of one trial)")
        s = default_settings()
        _merge(s, {k: v for k, v in d.items() if k != "format"}, "", path)
        if not s["trial"]:
            raise TrialError(path or "(study settings)", "trial", "the study names no trial file")
        models = s["models"] if isinstance(s["models"], list) else []
        bad = [m for m in models if isinstance(m, str) and m not in MODELS]
        if bad:
            raise TrialError(path or "(study settings)", "models",
                             f"unknown model(s) {', '.join(bad)}; expected some of "
                             f"{', '.join(MODELS)}")
        check_settings(s, path)
        return cls(s, folder, path)

    def check(self):
        """Validate the settings again (they may have changed since loading); see
        :func:`check_settings`."""
        check_settings(self.settings, self.path)
        return self

    @classmethod
    def load(cls, path):
        """Read a study file."""
        from ..files import read_json

        path = os.fspath(path)
        doc = read_json(path, "study file", max_bytes=MAX_FILE_BYTES)
        return cls.from_dict(doc, os.path.dirname(os.path.abspath(path)), path)

    @classmethod
    def for_trial(cls, trial_path, **overrides):
        """A default study around one trial file (e.g. an ISB file with its reference)."""
        d = {"format": FORMAT, "trial": os.path.basename(os.fspath(trial_path)),
             "name": os.path.splitext(os.path.basename(os.fspath(trial_path)))[0]}
        if os.fspath(trial_path).lower().endswith((".mat", ".xml")):
            d["reference"] = "trial"
        # R2016's U0 was measured on R2016's subjects in R2016's frames; every other
        # trial (an ISB lab's bone frames, a C3D's marker-set frames) has its own neutral
        # pose: the calibration pose's (a C3D with R2016's values showed a constant
        # -12 mm LM offset). R2016's values stay a preset (elastic.U0 as numbers).
        d["elastic"] = {"U0": "calibration"}
        d.update(overrides)
        return cls.from_dict(d, os.path.dirname(os.path.abspath(os.fspath(trial_path))))

    def resolve(self, key):
        """Absolute path of a file setting (None if unset; "trial" stays "trial")."""
        v = self.settings.get(key)
        if v is None or v == "trial" or (isinstance(v, str) and v.startswith("preset:")):
            return v
        return v if os.path.isabs(v) else os.path.normpath(os.path.join(self.folder, v))

    def stiffness(self):
        """The study's stiffness matrix, with provenance."""
        return StiffnessMatrix.from_dict(self.settings["elastic"]["stiffness"], self.path)

    def to_dict(self):
        return copy.deepcopy(self.settings)

    def save(self, path):
        """Write the study (atomically), with paths relative to the new location."""
        from ..files import atomic_write_text

        path = os.fspath(path)
        d = self.to_dict()
        new_folder = os.path.dirname(os.path.abspath(path))
        for key in ("trial", "static", "reference", "static_reference", "truth",
                    "marker_set"):
            p = self.resolve(key)
            if p and p != "trial" and not str(p).startswith("preset:"):
                d[key] = os.path.relpath(p, new_folder)
        atomic_write_text(path, json.dumps(d, indent=2) + "\n")


#: What one entry of a multi-trial study's ``trials`` may hold (the rest is shared).
TRIAL_ENTRY_KEYS = ("name", "trial", "static", "reference", "static_reference", "marker_set",
                    "side", "rate", "crop", "subject", "conditioning", "labels")
#: An entry's labels: free text grouping trials for pooled statistics.
LABEL_SCHEMA = {f"labels.{k}": (Nullable(Text(200, what="a label")), "free text; null: none")
                for k in ("subject", "task", "condition")}
#: Most trials in one study (each is a folder of results and at least one task a model).
MAX_TRIALS = 10_000


@dataclass
class TrialEntry:
    """One trial of a multi-trial study: its name, labels and single-trial :class:`Study`."""

    name: str
    labels: dict
    study: Study


def is_multi_trial(doc):
    """Whether a parsed study document is a multi-trial study (it has ``trials``)."""
    return isinstance(doc, dict) and "trials" in doc


def trial_entries(doc, folder=".", path=""):
    """The trials of a multi-trial study document, each as a single-trial :class:`Study`.

    Parameters
    ----------
    doc : dict
        The parsed study file (``"format": "kneemko-study"`` and a list ``trials``).
    folder : str
        Relative paths (shared and per trial) are resolved against it.
    path : str
        The study file, named in messages.

    Returns
    -------
    list of TrialEntry
        In the file's order; each study's ``name`` is the entry's name.

    Raises
    ------
    TrialError
        Naming the file and the field (``trials[2].side``...) for the first bad value,
        an unknown key, a missing trial file name or a duplicated name.
    """
    from ..files import safe_file_name

    where = path or "(study settings)"
    if not isinstance(doc, dict) or doc.get("format") != FORMAT:
        raise TrialError(path, "format", f"not a study file (expected \"format\": "
                         f"\"{FORMAT}\")")
    trials = doc.get("trials")
    if not isinstance(trials, list) or not 1 <= len(trials) <= MAX_TRIALS:
        raise TrialError(where, "trials", f"expected a list of 1..{MAX_TRIALS:,} trials, got "
                         f"{short(trials)}")
    if doc.get("trial") is not None:
        raise TrialError(where, "trial", "a multi-trial study names its files in \"trials\" "
                         "only; remove \"trial\"")
    shared = {k: v for k, v in doc.items() if k != "trials"}
    out, seen = [], {}
    for i, entry in enumerate(trials):
        field_ = f"trials[{i}]"
        if not isinstance(entry, dict):
            raise TrialError(where, field_, f"expected an object, got {short(entry)}")
        unknown = sorted(set(entry) - set(TRIAL_ENTRY_KEYS))
        if unknown:
            raise TrialError(where, f"{field_}.{unknown[0]}", f"unknown trial setting; "
                             f"expected some of {', '.join(TRIAL_ENTRY_KEYS)} (the others "
                             "are shared by every trial)")
        if not isinstance(entry.get("trial"), str) or not entry["trial"]:
            raise TrialError(where, f"{field_}.trial", f"expected a file path, got "
                             f"{short(entry.get('trial'))}")
        labels = {"subject": None, "task": None, "condition": None}
        if entry.get("labels") is not None:
            if not isinstance(entry["labels"], dict):
                raise TrialError(where, f"{field_}.labels", f"expected an object, got "
                                 f"{short(entry['labels'])}")
            bad = sorted(set(entry["labels"]) - set(labels))
            if bad:
                raise TrialError(where, f"{field_}.labels.{bad[0]}", "unknown label; "
                                 f"expected some of {', '.join(labels)}")
            labels.update(entry["labels"])
        validate({"labels": labels}, LABEL_SCHEMA, where, prefix=f"{field_}.")
        name = entry.get("name")
        if name is None:
            name = os.path.splitext(os.path.basename(entry["trial"]))[0]
        validate({"name": name}, {"name": SCHEMA["name"]}, where, prefix=f"{field_}.")
        key = safe_file_name(name, "trial")
        if key in seen:
            raise TrialError(where, f"{field_}.name", f"{name!r} names the same results "
                             f"folder as trials[{seen[key]}]; give each trial its own name")
        seen[key] = i
        over = {k: v for k, v in entry.items() if k not in ("labels", "crop")}
        over["name"] = name
        d = copy.deepcopy(shared)
        for k, v in over.items():
            if isinstance(v, dict) and isinstance(d.get(k), dict):
                d[k] = {**d[k], **v}
            else:
                d[k] = v
        if "crop" in entry:
            d["conditioning"] = {**(d.get("conditioning") or {}), "crop": entry["crop"]}
        try:
            study = Study.from_dict(d, folder, path)
        except TrialError as err:
            # The shared settings were fine alone: name the entry whose values fail.
            top = err.field.split(".")[0]
            own = top in entry or (top == "conditioning" and "crop" in entry)
            fld = f"{field_}.{err.field}" if own else err.field
            raise TrialError(err.file, fld, err.problem) from None
        out.append(TrialEntry(name, labels, study))
    return out
