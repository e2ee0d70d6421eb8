"""The lab's own knee angles (a C3D file's model outputs) as a comparison.

Clinical gait labs store the knee angles of their own model in the C3D file: Vicon
Nexus's Plug-in Gait writes ``RKneeAngles`` / ``LKneeAngles``, pyCGM2 (CGM 1.x and
2.x) writes the same names, with its point suffix when one is set
(``RKneeAngles_cgm2_4``). When a trial has no bone reference, these can be what the
MKO estimates are compared with: a lab model, not a bone reference, and labelled so.

Sign mapping (Vicon, "Lower body angles as output from Plug-in Gait", Nexus 2.16
documentation; checked there): KneeAngles are Cardan angles of the untorsioned tibia
in the femur frame, rotation order YXZ, stored as the three point coordinates:

========  ==================================  =====================================
column    Plug-in Gait, positive is            KneeMKO (README, METHOD Section 1)
========  ==================================  =====================================
X (1st)   flexion                             EF = -X (extension +)
Y (2nd)   varus / adduction                   AA = +Y (adduction +)
Z (3rd)   internal rotation                   IER = +Z (internal rotation +)
========  ==================================  =====================================

Plug-in Gait defines each left-side axis direction so that both knees keep these
clinical meanings (the table's "anti-clockwise / clockwise" columns differ by side,
the meanings do not), and KneeMKO mirrors left knees so that its names keep theirs:
the mapping is the same for both sides. pyCGM2 reproduces Plug-in Gait's outputs and
conventions (CGM 1.0 is its replica; CGM 2.x keeps the output definitions). The three
knee displacements (LM, AP, PD) are not in the lab's output: NaN.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

import numpy as np

from .trial import Trial, TrialError, interpolate_to

#: Per KneeMKO column (EF, AA, IER): the lab column it comes from and its sign.
PIG_KNEE_MAPPING = ((0, -1.0), (1, 1.0), (2, 1.0))
MAPPING_TEXT = ("Plug-in Gait KneeAngles (X flexion +, Y varus/adduction +, Z internal "
                "rotation +; the same meanings for both knees) mapped to KneeMKO's "
                "convention: EF = -X (extension +), AA = +Y (adduction +), IER = +Z "
                "(internal rotation +); LM, AP, PD not given (NaN)")


@dataclass
class LabAngles:
    """The lab model's knee angles of one side, in KneeMKO's convention.

    Attributes
    ----------
    U : array (F, 6)
        EF, AA, IER in degrees (extension +, adduction +, internal rotation +) at the
        trial's time stamps; LM, AP, PD are NaN (the lab model gives no
        displacements); NaN where the lab's output is missing.
    time : array (F,)
        Seconds: the trial's time stamps (``trial.time``).
    label : str
        How to name the comparison, e.g. ``"lab model (Vicon Plug-in Gait
        RKneeAngles), not a bone reference"``.
    source : str
        The output used (``"RKneeAngles"``).
    model : str
        The lab model as the file says it (``"Vicon Plug-in Gait"``,
        ``"pyCGM2 cgm2_4"``...).
    side : str
        "right" or "left".
    mapping : str
        The sign mapping applied (:data:`MAPPING_TEXT`), plus the other candidates
        found when there were several.
    """

    U: np.ndarray
    time: np.ndarray
    label: str
    source: str
    model: str
    side: str
    mapping: str

    @property
    def valid_frames(self):
        """Number of frames with the three angles."""
        return int(np.all(np.isfinite(self.U[:, :3]), axis=1).sum())


def _candidates(trial, side):
    """Outputs that are the knee angles of ``side``, best first: (priority, kind, label)."""
    s = "R" if side == "right" else "L"
    word = "right" if side == "right" else "left"
    rules = (re.compile(rf"^{s}KneeAngles$"),
             re.compile(rf"^{s}KneeAngles_(?P<suffix>.+)$"),  # pyCGM2 point suffix
             re.compile(rf"^(?:{word}|{s})[_ ]?knee[_ ]?angles?(?:[_ ](?P<suffix>.+))?$",
                        re.IGNORECASE))
    found = []
    kinds = ["angles"] + [k for k in trial.outputs if k != "angles"]
    for kind in kinds:
        for order, lab in enumerate(trial.outputs.get(kind, {})):
            for priority, rule in enumerate(rules):
                m = rule.match(lab)
                if m:
                    found.append((priority, kinds.index(kind), order, kind, lab,
                                  m.groupdict().get("suffix") or ""))
                    break
    return sorted(found)


def _model_name(trial, suffix):
    settings = trial.provenance.settings
    sets = [str(s) for s in settings.get("c3d_marker_sets", [])]
    maker = str(settings.get("c3d_manufacturer", ""))
    if "cgm" in suffix.lower():
        return f"pyCGM2 {suffix}"
    cgm = [s for s in sets if "cgm" in s.lower()]
    if cgm:
        return cgm[0] if cgm[0].lower().startswith("pycgm2") else f"pyCGM2 {cgm[0]}"
    if sets and "gait" not in sets[0].lower():
        return f"{maker.split()[0] + ' ' if maker else ''}{sets[0]}"
    return "Vicon Plug-in Gait"


def lab_knee_angles(trial: Trial, side=None):
    """The lab's own knee angles of ``side`` in KneeMKO's convention, or None.

    Parameters
    ----------
    trial : Trial
        Its :attr:`~solver.trials.trial.Trial.outputs` (from a C3D file) are searched
        for ``RKneeAngles`` / ``LKneeAngles`` (Plug-in Gait, pyCGM2), then the same
        with a pyCGM2 point suffix (``RKneeAngles_cgm2_4``), then spellings such as
        ``Right_Knee_Angles``; angles first, then the other kinds.
    side : "right", "left" or None
        Default: the trial's side.

    Returns
    -------
    LabAngles or None
        None when the trial holds no such output, or only missing samples.

    Raises
    ------
    TrialError
        ``side`` is not "right" or "left".
    """
    side = trial.side if side is None else side
    if side not in ("right", "left"):
        raise TrialError(trial.provenance.file, "side",
                         f"knee side must be 'right' or 'left', got {side!r}")
    found = _candidates(trial, side)
    if not found:
        return None
    *_, kind, source, suffix = found[0]
    raw = np.asarray(trial.outputs[kind][source], dtype=float)
    t_out = trial.outputs_time if trial.outputs_time is not None else trial.time
    # The outputs keep the file's frames; the trial may have been cropped since.
    if len(t_out) == len(trial.time) and np.array_equal(t_out, trial.time):
        at = raw
    else:
        at = interpolate_to(t_out, raw, trial.time)
    U = np.full((trial.n_frames, 6), np.nan)
    for k, (col, sign) in enumerate(PIG_KNEE_MAPPING):
        U[:, k] = sign * at[:, col]
    if not np.all(np.isfinite(U[:, :3]), axis=1).any():
        return None
    model = _model_name(trial, suffix)
    mapping = MAPPING_TEXT
    others = [lab for *_, lab, _s in found[1:]]
    if others:
        mapping += f"; {source} used, also found: {', '.join(others)}"
    return LabAngles(U=U, time=np.array(trial.time), source=source, model=model, side=side,
                     label=f"lab model ({model} {source}), not a bone reference",
                     mapping=mapping)
