"""Which C3D points are skin markers and which are model outputs; subject parameters.

A C3D POINT block holds every 3-vector a pipeline wrote, not only marker trajectories:
Vicon Nexus (Plug-in Gait), pyCGM2 (CGM 1.x / 2.x), Visual3D and others store joint
angles, forces, moments, powers, scalars and virtual points (joint centres, bone
axes, centres of mass) as "points". :func:`classify_points` says which is which, the
first rule that applies deciding:

1. The C3D groups that say so (C3D.org user guide; Vicon Nexus writes them):
   POINT:ANGLES, FORCES, MOMENTS, POWERS, SCALARS (REACTIONS as forces),
   MODELED_MARKERS / MODELLED_MARKERS / VIRTUAL_MARKERS, and any further group that
   POINT:TYPE_GROUPS names (pairs of parameter name and type name, e.g. ``ANGLES
   ANGLE``). Names continue in ``ANGLES2``... as LABELS does in LABELS2; names the
   file has no point for are ignored; a listed name claims every column so labelled.
2. POINT:DESCRIPTIONS: "virtual", "modelled"/"modeled", "model output"/"model point"
   or just "model" -> virtual ("Plug-in Gait model marker" stays a marker); a
   description that is just a kind ("Angles", "Force"...) -> that kind.
3. KneeMKO's own exports (:mod:`solver.study.export_c3d`): ``<model>:KneeAngles``
   (angles) and ``<model>:KneeDisplacements`` (scalars).
4. Vendor naming conventions, for files whose groups were lost (exported by tools
   that drop them) or incomplete, with the subject prefix stripped:

   - Plug-in Gait bones: complete quartets ``<stem>O``, ``<stem>A``, ``<stem>L``,
     ``<stem>P`` (origin, anterior, lateral, proximal: PELO/PELA/PELL/PELP, LFEO...,
     HEDO..., and pyCGM2's suffixed bones such as ``RFEMUR_CGM_2.4O``, or
     ``LFEO_<suffix>``) -> virtual. All four letters are required: a single
     marker ending in O, A, L or P is never claimed.
   - names with ``_CGM`` (pyCGM2 virtual points), ``CentreOfMass`` /
     ``CenterOfMass`` (PiG), ``virtual`` (any case), PiG/pyCGM2 joint centres
     ``[LR](HJC|KJC|AJC|SJC|EJC|WJC)``, other joint centres (``..._JC``,
     ``...JointCentre``) and Motion Analysis Cortex virtual markers (``V_Sacral``)
     -> virtual;
   - PiG output names ``...Angles`` / ``...Angle`` (``...AnglesROT``) -> angles,
     ``...Force`` / ``...GRF`` -> forces, ``...Moment`` -> moments, ``...Power`` ->
     powers; a pyCGM2 point suffix (``RKneeAngles_cgm2_4``) is allowed after them.
     These are CamelCase endings: skin-marker names (RKNE, RTHI, L_FLE) never end so.

5. Everything else is a marker. Values are never used to guess.

Units: angles are kept in degrees as stored (POINT:ANGLE_UNITS "rad" is converted,
and said); forces, moments, powers and scalars are kept as stored, their unit read
from FORCE_UNITS, MOMENT_UNITS, POWER_UNITS, SCALAR_UNITS; virtual points are
positions and are converted to metres like the markers (POINT:MODELED_MARKER_UNITS
when it is a known length unit, POINT:UNITS otherwise).

Subject parameters (:func:`subject_parameters`): the numeric, single-valued
parameters of the PROCESSING group (where Vicon Nexus and pyCGM2 write Plug-in Gait's
subject measurements: ``LLegLength``, ``RKneeWidth``, ``LAnkleWidth``,
``InterAsisDistance``, ``MarkerDiameter``, ``Bodymass``, ``Height``...) under their
own names, in the file's units (Plug-in Gait: mm and kg); older files' SUBJECT group
(e.g. ``Right Knee``, ``Weight``) is kept as ``SUBJECT:<name>``. Qualisys QTM's
PROCESSING entries about the recording (``Uncropped Measurement Length``...) are left
out.
"""

from __future__ import annotations

import math
import re

import numpy as np

#: Kinds of model output, in display order.
KINDS = ("angles", "forces", "moments", "powers", "scalars", "virtual")
#: Kind of every point that is a skin marker.
MARKER = "marker"

#: POINT parameters that list outputs of one kind (C3D.org; Vicon Nexus).
KIND_GROUPS = {"ANGLES": "angles", "FORCES": "forces", "MOMENTS": "moments",
               "POWERS": "powers", "SCALARS": "scalars", "REACTIONS": "forces",
               "MODELED_MARKERS": "virtual", "MODELLED_MARKERS": "virtual",
               "VIRTUAL_MARKERS": "virtual"}
#: POINT parameter holding the unit of each kind.
UNIT_PARAMS = {"angles": "ANGLE_UNITS", "forces": "FORCE_UNITS", "moments": "MOMENT_UNITS",
               "powers": "POWER_UNITS", "scalars": "SCALAR_UNITS"}

_DESCRIPTION_WORDS = {"angle": "angles", "angles": "angles", "force": "forces",
                      "forces": "forces", "moment": "moments", "moments": "moments",
                      "power": "powers", "powers": "powers", "scalar": "scalars",
                      "scalars": "scalars"}
# "Plug-in Gait model marker" describes a skin marker: only an output-like "model" counts.
_VIRTUAL_WORD = re.compile(r"\b(virtual|modell?ed)\b|\bmodel[ _-]?(output|point)s?\b|^model$",
                           re.IGNORECASE)
# Motion Analysis Cortex names its virtual markers "V_Sacral", "V_Mid_ASIS"...; joint
# centres end in "_JC" or say "JointCentre" in other pipelines.
_OTHER_VIRTUAL = re.compile(r"^V[_.][A-Za-z]|[_. ]JC$|JointCent(er|re)", re.IGNORECASE)
_QUARTET = re.compile(r"^(?P<stem>.+?)(?P<letter>[OALP])(?P<tail>_.*)?$")
_JOINT_CENTRE = re.compile(r"^[LR](HJC|KJC|AJC|SJC|EJC|WJC)(_.*)?$")
# PiG output endings; a pyCGM2 suffix ("_cgm2_4", "_CGM1") may follow.
_OUTPUT_NAME = (
    (re.compile(r"(Angles?|AnglesROT)(_.+)?$"), "angles"),
    (re.compile(r"(Force|GRF)(_.+)?$"), "forces"),
    (re.compile(r"Moment(_.+)?$"), "moments"),
    (re.compile(r"Power(_.+)?$"), "powers"),
)


def _flat(value):
    if isinstance(value, (list, tuple)):
        return [x for v in value for x in _flat(v)]
    return [value]


def _names(point, name):
    """Stripped text entries of ``name``, ``name2``, ``name3``... of the POINT group."""
    out, k = [str(v).strip() for v in _flat(point.get(name, []))], 2
    while f"{name}{k}" in point:
        out += [str(v).strip() for v in _flat(point[f"{name}{k}"])]
        k += 1
    return [s for s in out if s]


def _type_kind(type_name):
    """Kind of a POINT:TYPE_GROUPS type ("ANGLE", "MODELED_MARKER"...), or None for markers."""
    t = type_name.upper()
    for word, kind in (("ANGLE", "angles"), ("FORCE", "forces"), ("REACTION", "forces"),
                       ("MOMENT", "moments"), ("POWER", "powers"), ("SCALAR", "scalars")):
        if word in t:
            return kind
    if t.rstrip("S") == "MARKER":
        return None  # plain markers
    return "virtual" if "MARKER" in t or "VIRTUAL" in t else "scalars"


def _group_kinds(point):
    """{POINT parameter name: kind} of the groups that list outputs."""
    groups = {name: kind for name, kind in KIND_GROUPS.items() if name in point}
    entries = _names(point, "TYPE_GROUPS")
    # Pairs (parameter, type); a parameter named without a pair is taken by its own name.
    for i, name in enumerate(entries):
        key = name.upper()
        if key in ("LABELS", "DESCRIPTIONS", "UNITS") or key not in point or key in groups:
            continue
        pair = entries[i + 1] if i + 1 < len(entries) else key
        kind = _type_kind(pair if pair.upper() not in point else key)
        if kind is not None:
            groups[key] = kind
    return groups


def _name_kind(name):
    """Kind by vendor naming conventions (rule 4), quartets excepted; None for a marker."""
    if "_CGM" in name.upper().replace("-", "_") or "virtual" in name.lower():
        for pattern, kind in _OUTPUT_NAME:
            if pattern.search(name.split("_CGM")[0]):
                return kind
        return "virtual"
    if "CentreOfMass" in name or "CenterOfMass" in name or _JOINT_CENTRE.match(name) \
            or _OTHER_VIRTUAL.search(name):
        return "virtual"
    for pattern, kind in _OUTPUT_NAME:
        m = pattern.search(name)
        if m and m.start() > 0:  # an ending, not the whole name
            return kind
    return None


def _quartets(names):
    """Indices of names that belong to a complete O/A/L/P quartet (Plug-in Gait bones)."""
    found = {}
    for j, name in enumerate(names):
        m = _QUARTET.match(name)
        if m:
            found.setdefault((m["stem"], m["tail"] or ""), {})[m["letter"]] = j
    return {j for letters in found.values() if len(letters) == 4 for j in letters.values()}


def classify_points(point, labels):
    """Kind of every point: :data:`MARKER` or one of :data:`KINDS`.

    Parameters
    ----------
    point : dict
        The POINT group's parameters as read (name -> value).
    labels : sequence of str
        The point labels as in the file (subject prefixes kept), one per column.

    Returns
    -------
    kinds : tuple of str
        One per column.
    rules : dict kind -> str
        Which rules claimed the outputs (for the provenance), e.g. ``{"angles":
        "POINT:ANGLES"}``.
    """
    labels = [str(s).strip() for s in labels]
    plain = [lab.rpartition(":")[2] or lab for lab in labels]
    kinds, rules = [MARKER] * len(labels), {}

    def claim(j, kind, rule):
        kinds[j] = kind
        rules.setdefault(kind, [])
        if rule not in rules[kind]:
            rules[kind].append(rule)

    for group, kind in _group_kinds(point).items():
        listed = set(_names(point, group))
        listed |= {s.rpartition(":")[2] for s in listed}
        for j, (lab, name) in enumerate(zip(labels, plain)):
            if kinds[j] == MARKER and (lab in listed or name in listed):
                claim(j, kind, f"POINT:{group}")
    descriptions = [str(s).strip() for s in _flat(point.get("DESCRIPTIONS", []))]
    for j, text in enumerate(descriptions[:len(labels)]):
        if kinds[j] != MARKER or not text or text == labels[j] or text == plain[j]:
            continue
        if text.lower() in _DESCRIPTION_WORDS:
            claim(j, _DESCRIPTION_WORDS[text.lower()], "POINT:DESCRIPTIONS")
        elif _VIRTUAL_WORD.search(text):
            claim(j, "virtual", "POINT:DESCRIPTIONS")
    bones = _quartets(plain)
    for j, name in enumerate(plain):
        if kinds[j] != MARKER:
            continue
        if name in ("KneeAngles", "KneeDisplacements") and ":" in labels[j]:
            claim(j, "angles" if name == "KneeAngles" else "scalars", "KneeMKO export names")
        elif j in bones:
            claim(j, "virtual", "Plug-in Gait bone names (O/A/L/P quartets)")
        else:
            kind = _name_kind(name)
            if kind is not None:
                claim(j, kind, "Plug-in Gait / pyCGM2 output names")
    return tuple(kinds), {k: ", ".join(v) for k, v in rules.items()}


def output_units(point):
    """{kind: unit as found} for angles, forces, moments, powers and scalars ("" if absent)."""
    out = {}
    for kind, name in UNIT_PARAMS.items():
        found = [str(v).strip() for v in _flat(point.get(name, [])) if str(v).strip()]
        out[kind] = found[0] if found else ""
    return out


def angle_factor(unit):
    """Factor from the stored angle unit to degrees and a note (None when as stored)."""
    u = unit.strip().lower()
    if u in ("rad", "radian", "radians"):
        return 180.0 / math.pi, f"POINT:ANGLE_UNITS = {unit!r}: angles converted to degrees"
    if u in ("", "deg", "degree", "degrees", "°"):
        return 1.0, None
    return 1.0, f"POINT:ANGLE_UNITS = {unit!r} is not a known angle unit; angles kept as stored"


#: PROCESSING entries that describe the recording, not the subject (Qualisys QTM).
_NOT_SUBJECT = ("Uncropped ", "Cropped ")


def subject_parameters(params):
    """Numeric subject parameters of a C3D file, in the file's units.

    Parameters
    ----------
    params : dict
        Parameter groups as read (group -> name -> value).

    Returns
    -------
    dict name -> float
        PROCESSING parameters under their own names (Plug-in Gait: ``RKneeWidth``,
        ``LLegLength``... in mm), SUBJECT parameters as ``SUBJECT:<name>``. Only
        parameters holding exactly one finite number are kept.
    """
    out = {}
    for group, prefix in (("PROCESSING", ""), ("SUBJECT", "SUBJECT:")):
        for name, value in (params.get(group) or {}).items():
            vals = _flat(value)
            if len(vals) != 1 or isinstance(vals[0], bool) \
                    or not isinstance(vals[0], (int, float)):
                continue
            v = float(vals[0])
            if math.isfinite(v) and float(np.float32(v)) == v:
                v = float(str(np.float32(v)))  # stored as float32: 73.4, not 73.4000015
            if group == "PROCESSING" and str(name).startswith(_NOT_SUBJECT):
                continue
            if math.isfinite(v) and str(name).strip():
                out[prefix + str(name).strip()] = v
    return out
