"""Guided experiments ("scenarios") for the teaching tab: a documented JSON format.

A scenario file (``resources/scenarios/*.json`` ships several; teachers write their own)::

    {"format": "kneemko-scenario", "version": 1,
     "title": "...", "goal": "...",
     "setup": {"synthetic": {make_demo keywords: task, sta_scale, noise_mm, seed,
                             knee_model, n_cycles, reference_error,
                             sta_split, sta_modes, sta_drivers},
               "models": ["none", "spherical", ...],
               "elastic": {"w": 1e-8},
               "stiffness": {"set": [["LM", "LM", 1e9], ...]},
               "parallel": {"calibration": "mean"},
               "model_building": {"route": "reference"}},
     "steps": [{"do": {same keys as setup, applied on top of it and the steps before},
                "look": "what to look at, tied to numbers on screen",
                "question": "...", "answer": "the explanation"}],
     "expect": [promises checked by the tests and shown after a run]}

Step ``k`` (1-based; 0 is the setup) runs with the setup merged with the ``do`` of
steps 1..k, so Previous and Next always give the same numbers; a step that changes
``synthetic`` or ``model_building`` (how the model is built: "static" or from the
reference poses, "reference") makes and opens a new trial. Promises:

- ``{"model": M, "dof": D, "rmse_max": X, "step": K}``: M's RMSE on D (a DoF name,
  or "rotations"/"displacements": their largest) at step K (default: the last) is at
  most X;
- ``{"model": M, "dof": D, "rmse_min": X, "step": K}``: at least X (a model that
  cannot recover the truth);
- ``{"model": M, "dof": D, "rmse_increases": true}`` / ``"rmse_decreases"``: strictly
  over the setup and every step;
- ``{"model": M, "left_out_min": N, "step": K}`` / ``"left_out_max"``: at least (at
  most) N frames are left out of M's statistics (frames that did not solve, or that
  another model did not solve: the statistics are on common frames).

The measured statistics (:func:`check_promises`) are ``{step: {model: {DoF: RMSE, ...,
"left_out": frames}}}``.
"""

from __future__ import annotations

import copy
import json

from ..joint_models import MODELS
from ..kinematics import DOF_NAMES
from ..schema import (
    Bool,
    Choice,
    Custom,
    Int,
    ListOf,
    Real,
    Text,
    Tuple,
    short,
    validate,
)
from ..trials.trial import TrialError

FORMAT = "kneemko-scenario"
#: Largest scenario file read (bytes): text for a lecture, not data.
MAX_BYTES = 1_000_000
DOF_GROUPS = {"rotations": DOF_NAMES[:3], "displacements": DOF_NAMES[3:]}

#: The make_demo keywords a scenario may set (short trials: a lecture waits for them).
SYNTHETIC_KEYS = ("task", "sta_scale", "noise_mm", "seed", "knee_model", "n_cycles",
                  "reference_error", "sta_split", "sta_modes", "sta_drivers")


def synthetic_rules():
    """The rule of each of :data:`SYNTHETIC_KEYS`.

    Built when first needed: ``solver.synthetic`` imports scipy (about a second), which
    the window's start must not pay for.
    """
    from ..synthetic.generator import KNEE_MODELS
    from ..synthetic.sta import STA_DRIVERS, STA_MODES
    from ..synthetic.tasks import TASKS

    return {"task": Choice(*TASKS),
            "sta_scale": Real(0.0, 5.0),
            "noise_mm": Real(0.0, 10.0, unit="mm"),
            "seed": Int(0, 2**31 - 1),
            "knee_model": Choice(*KNEE_MODELS),
            "n_cycles": Int(1, 5),
            "reference_error": Tuple(Real(0.0, 100.0), Real(0.0, 90.0),
                                     what="[mm in [0, 100], deg in [0, 90]]"),
            # The artefact's parts, one at a time (solver.synthetic.sta): the thigh's share
            # of it, its modes and what drives it.
            "sta_split": Real(0.0, 1.0),
            "sta_modes": ListOf(Choice(*STA_MODES), 0, len(STA_MODES), unique=True),
            "sta_drivers": ListOf(Choice(*STA_DRIVERS), 0, len(STA_DRIVERS), unique=True)}


def _coefficient(v):
    if not isinstance(v, (list, tuple)) or len(v) != 3:
        raise ValueError("not [row, column, value]")
    i, j, x = v
    if i not in DOF_NAMES or j not in DOF_NAMES:
        raise ValueError(f"row and column must be DoF names {', '.join(DOF_NAMES)}")
    return [i, j, Real(-1e12, 1e12)(x)]


def _settings_schema(prefix):
    s = {f"{prefix}synthetic.{k}": r for k, r in synthetic_rules().items()}
    s[f"{prefix}models"] = ListOf(Choice(*MODELS), 1, len(MODELS), unique=True)
    s[f"{prefix}elastic.w"] = Real(1e-15, 1.0)
    s[f"{prefix}stiffness.set"] = ListOf(Custom(_coefficient, "[row DoF, column DoF, value]"),
                                         1, 36)
    s[f"{prefix}parallel.calibration"] = Choice("range", "mean", "study", "extension")
    s[f"{prefix}model_building.route"] = Choice("auto", "static", "reference")
    return s


_SECTIONS = ("synthetic", "elastic", "stiffness", "parallel", "model_building")
_KEYS = {"synthetic": set(SYNTHETIC_KEYS), "elastic": {"w"}, "stiffness": {"set"},
         "parallel": {"calibration"}, "model_building": {"route"}}
_DOF = Choice(*DOF_NAMES, *DOF_GROUPS)
PROMISE = {"model": Choice(*MODELS), "dof": _DOF, "step": Int(0, 50),
           "rmse_max": Real(0.0, 1e6), "rmse_min": Real(0.0, 1e6),
           "rmse_increases": Bool(), "rmse_decreases": Bool(),
           "left_out_min": Int(0, 10**9), "left_out_max": Int(0, 10**9)}
TOP = {"format": Choice(FORMAT), "version": Int(1, 1), "title": Text(120),
       "goal": Text(4000)}


def _only(doc, allowed, file, field):
    extra = sorted(set(doc) - set(allowed))
    if extra:
        raise TrialError(file, f"{field}{extra[0]}" if field else extra[0],
                         f"unknown setting; expected one of {', '.join(sorted(allowed))}")


def _check_settings(d, file, field):
    if not isinstance(d, dict):
        raise TrialError(file, field.rstrip("."), f"expected an object, got {short(d)}")
    _only(d, ("models", *_SECTIONS), file, field)
    validate(d, _settings_schema(""), file, sections=_SECTIONS, prefix=field)
    for sec in _SECTIONS:
        if sec in d:
            _only(d[sec], _KEYS[sec], file, f"{field}{sec}.")


def validate_scenario(doc, file):
    """Check a parsed scenario (in place, values normalised) and return it.

    Raises
    ------
    TrialError
        Naming ``file`` and the dotted field (``steps.2.look``) of the first problem.
    """
    if not isinstance(doc, dict):
        raise TrialError(file, "", f"expected an object, got {short(doc)}")
    for key in (*TOP, "setup", "steps"):
        if key not in doc:
            raise TrialError(file, key, "missing")
    _only(doc, (*TOP, "setup", "steps", "expect"), file, "")
    validate(doc, TOP, file)
    _check_settings(doc["setup"], file, "setup.")
    if "synthetic" not in doc["setup"]:
        raise TrialError(file, "setup.synthetic", "missing (a scenario runs on a synthetic "
                         "trial whose truth is known)")
    if "models" not in doc["setup"]:
        raise TrialError(file, "setup.models", "missing")
    steps = doc["steps"]
    if not isinstance(steps, list) or not 1 <= len(steps) <= 50:
        raise TrialError(file, "steps", f"expected a list of 1..50 steps, got {short(steps)}")
    step_rules = {"look": Text(4000), "question": Text(4000, empty=True),
                  "answer": Text(8000, empty=True)}
    for k, step in enumerate(steps, 1):
        field = f"steps.{k}"
        if not isinstance(step, dict):
            raise TrialError(file, field, f"expected an object, got {short(step)}")
        _only(step, ("do", *step_rules), file, field + ".")
        if "look" not in step:
            raise TrialError(file, field + ".look", "missing")
        validate(step, step_rules, file, prefix=field + ".")
        _check_settings(step.setdefault("do", {}), file, field + ".do.")
    expect = doc.setdefault("expect", [])
    if not isinstance(expect, list) or len(expect) > 100:
        raise TrialError(file, "expect", f"expected a list of promises, got {short(expect)}")
    kinds = ("rmse_max", "rmse_min", "rmse_increases", "rmse_decreases", "left_out_min",
             "left_out_max")
    for k, p in enumerate(expect, 1):
        field = f"expect.{k}"
        if not isinstance(p, dict):
            raise TrialError(file, field, f"expected an object, got {short(p)}")
        _only(p, PROMISE, file, field + ".")
        validate(p, PROMISE, file, prefix=field + ".")
        given = [x for x in kinds if x in p]
        if len(given) != 1:
            raise TrialError(file, field, f"expected exactly one of {', '.join(kinds)}")
        for key in ("model", "dof") if not given[0].startswith("left_out") else ("model",):
            if key not in p:
                raise TrialError(file, f"{field}.{key}", "missing")
        if p.get("step", 0) > len(steps):
            raise TrialError(file, f"{field}.step", f"expected a step 0..{len(steps)}, got "
                             f"{p['step']}")
    return doc


def load_scenario(path):
    """Read and validate a scenario file (:func:`validate_scenario`)."""
    from ..files import read_json

    doc = read_json(path, "scenario file", MAX_BYTES)
    return validate_scenario(doc, str(path))


def shipped():
    """{file name: validated scenario} of the scenarios in ``resources/scenarios``."""
    from ..resources import resource_path

    out = {}
    for entry in sorted(resource_path("scenarios").iterdir(), key=lambda e: e.name):
        if entry.name.endswith(".json"):
            doc = json.loads(entry.read_text(encoding="utf-8"))
            out[entry.name] = validate_scenario(doc, f"resources/scenarios/{entry.name}")
    return out


def settings_at(scenario, step):
    """The settings of step ``step`` (0: the setup): setup merged with steps 1..step."""
    out = copy.deepcopy(scenario["setup"])
    for s in scenario["steps"][:step]:
        do = s.get("do", {})
        for key, value in do.items():
            if key == "models":
                out["models"] = list(value)
            elif key == "stiffness":
                out.setdefault("stiffness", {}).setdefault("set", [])
                out["stiffness"]["set"] = out["stiffness"]["set"] + list(value.get("set", []))
            else:
                out.setdefault(key, {}).update(value)
    return out


def _rmse(stats, model, dof):
    row = stats.get(model, {})
    names = DOF_GROUPS.get(dof, (dof,))
    vals = [row.get(n) for n in names]
    return None if any(v is None for v in vals) else max(vals)


def check_promises(scenario, stats):
    """Check a scenario's promises against measured RMSEs.

    Parameters
    ----------
    scenario : dict
        Validated.
    stats : dict
        ``{step: {model: {dof: rmse}}}`` (steps 0..n, as run).

    Returns
    -------
    list of (dict, bool, str)
        Each promise, whether it holds and what was measured.
    """
    last = len(scenario["steps"])
    out = []
    for p in scenario["expect"]:
        m, dof = p["model"], p.get("dof")
        if "left_out_min" in p or "left_out_max" in p:
            step = p.get("step", last)
            v = stats.get(step, {}).get(m, {}).get("left_out")
            if "left_out_min" in p:
                ok = v is not None and v >= p["left_out_min"]
                text = f"{m}: {v} frames left out at step {step} (at least {p['left_out_min']})"
            else:
                ok = v is not None and v <= p["left_out_max"]
                text = f"{m}: {v} frames left out at step {step} (at most {p['left_out_max']})"
        elif "rmse_max" in p or "rmse_min" in p:
            step = p.get("step", last)
            v = _rmse(stats.get(step, {}), m, dof)
            shown = "not solved" if v is None else f"{v:.3g}"
            if "rmse_max" in p:
                ok = v is not None and v <= p["rmse_max"]
                text = f"{m} {dof} RMSE at step {step}: {shown} (at most {p['rmse_max']:g})"
            else:
                ok = v is not None and v >= p["rmse_min"]
                text = f"{m} {dof} RMSE at step {step}: {shown} (at least {p['rmse_min']:g})"
        else:
            vals = [_rmse(stats.get(k, {}), m, dof) for k in range(last + 1)]
            up = bool(p.get("rmse_increases"))
            ok = None not in vals and all((b > a) if up else (b < a)
                                          for a, b in zip(vals, vals[1:]))
            text = (f"{m} {dof} RMSE over the steps: "
                    + ", ".join("-" if v is None else f"{v:.3g}" for v in vals)
                    + (" (increasing)" if up else " (decreasing)"))
        out.append((p, bool(ok), text))
    return out


def promise_text(p):
    """A promise in words, for the teaching tab."""
    dof = p.get("dof")
    step = p.get("step")
    when = "" if step is None else (" at the setup" if step == 0 else f" at step {step}")
    if "left_out_min" in p:
        return f"{p['model']}: at least {p['left_out_min']} frames left out{when}"
    if "left_out_max" in p:
        return f"{p['model']}: at most {p['left_out_max']} frames left out{when}"
    if "rmse_max" in p:
        return f"{p['model']}: {dof} RMSE at most {p['rmse_max']:g}{when}"
    if "rmse_min" in p:
        return f"{p['model']}: {dof} RMSE at least {p['rmse_min']:g}{when}"
    return f"{p['model']}: {dof} RMSE {'rises' if p.get('rmse_increases') else 'falls'} " \
           "at every step"


