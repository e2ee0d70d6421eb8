"""The study file: one human-editable JSON document describing a whole study.

Paths are relative to the study file. Layout (every key optional but ``trial``)::

    {
      "format": "kneemko-study", "version": 1,
      "name": "Stair ascent demo",
      "trial": "dynamic.c3d",
      "static": "static.c3d",                 # calibration trial (static route)
      "reference": "reference_poses.csv",     # or "trial": the trial carries it (ISB)
      "static_reference": "static_poses.csv", # reference poses during the static trial
      "marker_set": "markerset.json",         # or "preset:r2016_10_markers"; null: auto
      "side": null,                           # "right" / "left"; null: from the file
      "conditioning": {"crop": null, "between_events": null, "fill_gaps": null,
                       "lowpass_hz": null},
      "model_building": {"route": "auto", "knee_centre": "functional", "align": true},
      "models": ["none", "spherical", "hinge", "parallel", "parallel_soft", "coupling",
                 "elastic"],
      "baseline": "none",                     # compared against when there is no reference
      "elastic": {"stiffness": {...preset layout...}, "w": 1e-8, "U0": [...]},
                                              # U0 may be "calibration": U of the
                                              # calibration pose (default for ISB trials)
      "parallel": {"scale": 1.0, "calibration": "study"},  # or "extension": lengths
                                              # measured with the frames coinciding (U = 0)
      "sensitivity": {"enabled": false, "runs": 511, "candidates": 100000,
                      "spread": 50.0, "zero_spread": 0.1, "seed": 0},
      "w_sweep": {"enabled": false, "lo": 1e-11, "hi": 1e-5, "n": 13},
      "solver": {"max_iterations": 60, "step_tolerance": 1e-10,
                 "constraint_tolerance": 1e-9}
    }

``route``: "reference" builds the model from the reference bone poses (METHOD
Section 10, no static trial needed), "static" from the static trial's landmarks
(R2016), "auto" picks "static" when a static trial is given, else "reference".
The stiffness matrix is stored with the provenance of every coefficient.
"""

from __future__ import annotations

import copy
import json
import os
from dataclasses import dataclass, field

from ..joint_models import MODELS
from ..stiffness import StiffnessMatrix, r2016_neutral_pose, r2016_weight
from ..trials.trial import TrialError

FORMAT = "kneemko-study"
ALL_MODELS = ["none", "spherical", "hinge", "parallel", "parallel_soft", "coupling", "elastic"]


def default_settings():
    """Every setting with its default value."""
    return {
        "format": FORMAT, "version": 1, "name": "",
        "trial": None, "static": None, "reference": None, "static_reference": None,
        "marker_set": None, "side": None,
        "conditioning": {"crop": None, "between_events": None, "fill_gaps": None,
                         "lowpass_hz": None},
        "model_building": {"route": "auto", "knee_centre": "functional", "align": True},
        "models": list(ALL_MODELS),
        "baseline": "none",
        "elastic": {"stiffness": StiffnessMatrix.r2016().to_dict(), "w": r2016_weight(),
                    "U0": [float(v) for v in r2016_neutral_pose()]},
        "parallel": {"scale": 1.0, "calibration": "study"},
        "sensitivity": {"enabled": False, "runs": 511, "candidates": 100_000,
                        "spread": 50.0, "zero_spread": 0.1, "seed": 0},
        "w_sweep": {"enabled": False, "lo": 1e-11, "hi": 1e-5, "n": 13},
        "solver": {"max_iterations": 60, "step_tolerance": 1e-10,
                   "constraint_tolerance": 1e-9},
    }


def _merge(base, over, where, path):
    for k, v in over.items():
        if k not in base:
            raise TrialError(path, f"{where}{k}", f"unknown setting {k!r}; expected one of "
                             f"{', '.join(sorted(base))}")
        if isinstance(base[k], dict) and k != "stiffness" and v is not None:
            if not isinstance(v, dict):
                raise TrialError(path, f"{where}{k}", "expected an object")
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
        s = default_settings()
        _merge(s, {k: v for k, v in d.items() if k not in ("format", "version")}, "", path)
        if not s["trial"]:
            raise TrialError(path, "trial", "the study names no trial file")
        bad = [m for m in s["models"] if m not in MODELS]
        if bad or not s["models"]:
            raise TrialError(path, "models", f"unknown model(s) {', '.join(bad) or '(none)'}; "
                             f"expected some of {', '.join(MODELS)}")
        if s["baseline"] not in MODELS:
            raise TrialError(path, "baseline", f"unknown model {s['baseline']!r}")
        if s["parallel"]["calibration"] not in ("study", "extension"):
            raise TrialError(path, "parallel.calibration", "expected \"study\" (the study's "
                             "calibration pose) or \"extension\"")
        if s["model_building"]["route"] not in ("auto", "static", "reference"):
            raise TrialError(path, "model_building.route",
                             "expected \"auto\", \"static\" or \"reference\"")
        el = s["elastic"]
        try:
            StiffnessMatrix.from_dict(el["stiffness"], path)
            float(el["w"])
            if el["U0"] != "calibration" and len(el["U0"]) != 6:
                raise ValueError("U0 needs 6 values, or \"calibration\"")
        except (KeyError, TypeError, ValueError) as err:
            raise TrialError(path, "elastic", f"invalid elastic settings ({err})") from None
        return cls(s, folder, path)

    @classmethod
    def load(cls, path):
        """Read a study file."""
        from ..files import read_json

        path = os.fspath(path)
        return cls.from_dict(read_json(path, "study file"), os.path.dirname(os.path.abspath(path)),
                             path)

    @classmethod
    def for_trial(cls, trial_path, **overrides):
        """A default study around one trial file (e.g. an ISB file with its reference)."""
        d = {"format": FORMAT, "trial": os.path.basename(os.fspath(trial_path)),
             "name": os.path.splitext(os.path.basename(os.fspath(trial_path)))[0]}
        if os.fspath(trial_path).lower().endswith((".mat", ".xml")):
            d["reference"] = "trial"
            # R2016's U0 lives in R2016's frames; ISB labs' bone frames and the functional
            # knee centre have their own neutral pose: use the calibration (trial-mean) one.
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
        for key in ("trial", "static", "reference", "static_reference", "marker_set"):
            p = self.resolve(key)
            if p and p != "trial" and not str(p).startswith("preset:"):
                d[key] = os.path.relpath(p, new_folder)
        atomic_write_text(path, json.dumps(d, indent=2) + "\n")
