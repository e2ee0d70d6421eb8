"""Marker sets: which skin markers belong to thigh and shank, and which landmarks
build the segments (METHOD Section 2).

A marker-set file is JSON (``"format": "kneemko-marker-set"``)::

    {
      "format": "kneemko-marker-set", "version": 1,
      "name": "R2016 10-marker set",
      "description": "...",
      "source": "the published reference of the marker set",
      "construction": {"thigh": "how it is tracked, P, D, u, w", "shank": "..."},
      "tracking": {"thigh": ["TH1", ["LE", "{S}LE"], {"joint_centre": "hip_centre"}],
                   "shank": [...]},
      "landmarks": {"lateral_epicondyle": "LE", "medial_epicondyle": "ME",
                    "lateral_malleolus": "LM", "medial_malleolus": "MM",
                    "hip_centre": {"method": "davis1991", "left_asis": "LASI", ...},
                    "knee_centre": {"method": "chord", ...}, "ankle_centre": null},
      "hip": {"method": "virtual", "distance_m": 0.4},
      "requires_static": false
    }

- A label entry is a string or a list of alternatives; the first one found in the
  file is used. ``{S}`` stands for the side letter (R or L), ``*``, ``?`` and
  ``[1-4]`` are wildcards (``"thigh_M*"``). Matching ignores subject prefixes
  ("Matt:RTHI") and upper/lower case ("rthi").
- ``tracking`` markers are fitted by MKO. An entry ``{"joint_centre": ROLE}`` is a
  joint centre computed from other markers and tracked as a virtual point of that
  segment (the Plug-in Gait thigh has only THI and KNE: the hip centre of the pelvis
  regression is its third point, as in the clinical pipelines). It is added to the
  trial as a marker named after its method ("RHJC (Davis 1991)") with a provenance
  note (:func:`add_virtual_points`).
- ``landmarks`` build the segments in the static (calibration) trial. The joint
  centre roles (:data:`JOINT_CENTRES`) are a label, a method, or a list of
  alternatives of either, the first that the trial can give being used. Methods
  (:mod:`solver.trials.joint_centres`): ``{"method": "davis1991" | "harrington2007",
  "left_asis", "right_asis", "sacrum", "left_psis", "right_psis"}`` (labels; the
  sacrum or both PSIS) and ``{"method": "chord", "proximal": ROLE, "lateral": ROLE,
  "plane": labels, "width": "knee_width" | "ankle_width"}`` (Plug-in Gait's knee and
  ankle centres; when ``plane`` lists several markers present, the first whose centre
  falls medial of the lateral marker, judged with the pelvis, is used).
- Segments: knee centre = mid-epicondyles when both are in the trial, otherwise the
  ``knee_centre`` landmark; ankle centre likewise from the malleoli or
  ``ankle_centre``; w = the epicondyle axis (or lateral epicondyle minus knee centre)
  pointing to the right (lateral for a right knee, medial for a left one: ISB frames),
  likewise on the shank; thigh P = the hip centre (``hip.method`` "marker": the
  ``hip_centre`` landmark, required; "auto": the landmark when the trial can give it,
  otherwise the virtual point; "virtual") or a virtual point ``distance_m`` from the
  knee centre towards the centroid of the thigh markers; u = unit(v x w) (anterior).
  The aligned JCS then removes the static offset.
- Subject measurements (knee and ankle widths, leg length, inter-ASIS distance,
  marker diameter) come from the ``subject_overrides`` argument (the study's
  ``subject`` field: ``knee_width_mm``...), else from the trial's ``subject`` (C3D
  PROCESSING, Plug-in Gait names ``RKneeWidth``, ``LLegLength``...); a missing one is
  one TrialError naming both places.

Every field is checked when the file is read (one TrialError naming the file and the
field): tracking lists of 1..500 entries per segment, each a label pattern (1..200
characters), a list of 1..20 alternatives or a joint centre; no pattern twice (a
label on both thigh and shank cannot be fitted to either); landmark roles among
:data:`ROLES`; ``hip.distance_m`` in 0.05..1.5 m (a thigh is 0.3-0.5 m
long; the marker-set dialog offers the same range); unknown keys are refused so that
a misspelt one is not silently ignored.
"""

from __future__ import annotations

import fnmatch
import json
import os
import re
from dataclasses import dataclass, field, replace

import numpy as np

from ..resources import resource_path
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
    short,
    validate,
)
from . import joint_centres as jc
from .trial import SEGMENTS, Trial, TrialError

JOINT_CENTRES = ("hip_centre", "knee_centre", "ankle_centre")
#: The landmarks a hand-made marker set names (the marker-set dialog's roles).
LANDMARK_ROLES = ("lateral_epicondyle", "medial_epicondyle", "lateral_malleolus",
                  "medial_malleolus", "hip_centre")
#: Every landmark role of a marker-set file: those and the knee and ankle centres.
ROLES = LANDMARK_ROLES + ("knee_centre", "ankle_centre")
FORMAT = "kneemko-marker-set"
#: A marker-set file larger than this is not read (a real one is a few kB).
MAX_FILE_BYTES = 10_000_000
#: Frames of a trial without a static used to calibrate: those nearest a standing
#: pose (the knee most extended). 10 frames is 0.1 s at 100 Hz: a short stretch of
#: the pose, averaged against marker noise.
OWN_FRAMES = 10
#: The provenance line :func:`add_virtual_points` writes for each centre it computes
#: ("RHJC (Davis 1991): hip joint centre by ..."): information, not a warning.
COMPUTED_CENTRE = re.compile(r"^\S+ \([^)]*\): (hip|knee|ankle) joint centre by ")
#: Virtual point names: the joint and the method, e.g. "RHJC (Davis 1991)".
_ABBR = {"hip_centre": "HJC", "knee_centre": "KJC", "ankle_centre": "AJC"}
_TITLE = {"davis1991": "Davis 1991", "harrington2007": "Harrington 2007", "chord": "chord"}
_PELVIS_KEYS = ("left_asis", "right_asis", "sacrum", "left_psis", "right_psis")

#: Subject measurements: study field (``subject_overrides`` key), names in the trial's
#: ``subject`` (Plug-in Gait PROCESSING; ``{S}`` = side letter), bounds in mm.
#: ``{Side}`` = Right or Left (BTS's SUBJECT group: "Right Knee" is the knee width).
SUBJECT_FIELDS = {
    "knee_width": ("knee_width_mm", ("{S}KneeWidth", "KneeWidth", "SUBJECT:{Side} Knee"),
                   (40.0, 250.0)),
    "ankle_width": ("ankle_width_mm", ("{S}AnkleWidth", "AnkleWidth", "SUBJECT:{Side} Ankle"),
                    (25.0, 200.0)),
    "leg_length": ("leg_length_mm", ("LLegLength", "RLegLength", "MeanLegLength", "LegLength"),
                   (300.0, 1500.0)),
    "inter_asis": ("inter_asis_distance_mm", ("InterAsisDistance", "SUBJECT:Pelvis Width"),
                   (100.0, 500.0)),
    "asis_trochanter": ("asis_trochanter_distance_mm", ("{S}AsisTrocanterDistance",),
                        (10.0, 250.0)),
    "marker_diameter": ("marker_diameter_mm", ("MarkerDiameter",), (3.0, 40.0)),
}

_PATTERN = Text(200, what="a label pattern")
_ENTRY = AnyOf(_PATTERN, ListOf(_PATTERN, 1, 20),
               expected="a label pattern (1..200 characters) or a list of 1..20 alternatives")


def _check_method(d):
    """A joint-centre method object (see the module docstring); raises Invalid."""
    if not isinstance(d, dict):
        raise Invalid()
    d = dict(d)  # normalised into a copy: the caller's document is not changed
    m = d.get("method")
    if m in ("davis1991", "harrington2007"):
        allowed = {"method", *_PELVIS_KEYS}
        for k in ("left_asis", "right_asis"):
            if k not in d:
                raise Invalid(f"{m} needs {k}")
        if "sacrum" not in d and not {"left_psis", "right_psis"} <= set(d):
            raise Invalid(f"{m} needs sacrum or both left_psis and right_psis")
        labels = _PELVIS_KEYS
    elif m == "chord":
        allowed = {"method", "proximal", "lateral", "plane", "width"}
        if d.get("proximal") not in JOINT_CENTRES:
            raise Invalid(f"chord.proximal must be one of {', '.join(JOINT_CENTRES)}")
        if d.get("lateral") not in ("lateral_epicondyle", "lateral_malleolus"):
            raise Invalid("chord.lateral must be lateral_epicondyle or lateral_malleolus")
        if d.get("width") not in ("knee_width", "ankle_width"):
            raise Invalid("chord.width must be knee_width or ankle_width")
        labels = ("plane",)
        if "plane" not in d:
            raise Invalid("chord needs plane (the wand marker's label)")
    else:
        raise Invalid(f"method must be davis1991, harrington2007 or chord, got {short(m)}")
    extra = sorted(map(str, set(d) - allowed))
    if extra:
        raise Invalid(f"unknown key {extra[0]!r} for {m}")
    for k in labels:
        if k in d:
            try:
                d[k] = _ENTRY(d[k])
            except Invalid:
                raise Invalid(f"{k}: expected {_ENTRY.expected}") from None
    return d


_METHOD = Custom(_check_method, "a joint-centre method {\"method\": \"davis1991\", "
                 "\"harrington2007\" or \"chord\", ...}")
_CENTRE = AnyOf(_PATTERN, _METHOD, ListOf(AnyOf(_PATTERN, _METHOD), 1, 20),
                expected="a label pattern, a joint-centre method or a list of 1..20 of them")


def _check_virtual(d):
    if not (isinstance(d, dict) and set(d) == {"joint_centre"}
            and d["joint_centre"] in JOINT_CENTRES):
        raise Invalid()
    return d


_VIRTUAL = Custom(_check_virtual, "{\"joint_centre\": \"hip_centre\", \"knee_centre\" or "
                  "\"ankle_centre\"}")
_TRACKING = ListOf(AnyOf(_PATTERN, ListOf(_PATTERN, 1, 20), _VIRTUAL), 1, 500,
                   what="a non-empty list (at most 500) of labels, each a label pattern, a "
                   "list of alternatives or {\"joint_centre\": role}")
#: Every field: (rule, why these bounds). ``tracking`` and ``landmarks`` are checked
#: further in :meth:`MarkerSet.from_dict` (keys, unique labels).
SCHEMA = {
    "version": (Int(1, 1), "the only marker-set format version so far"),
    "name": (Text(200, empty=True), "shown in menus"),
    "description": (Text(10_000, empty=True), "free text"),
    "source": (Text(10_000, empty=True), "the published reference of the marker set"),
    "construction.thigh": (Text(10_000, empty=True), "free text: tracking, P, D, u, w"),
    "construction.shank": (Text(10_000, empty=True), "as thigh"),
    "tracking.thigh": (_TRACKING, "a segment needs markers; 500 is beyond any lab's set"),
    "tracking.shank": (_TRACKING, "as thigh"),
    **{f"landmarks.{r}": (Nullable(_CENTRE if r in JOINT_CENTRES else _ENTRY), "null: absent")
       for r in ROLES},
    "hip.method": (Choice("virtual", "marker", "auto"), "virtual point, the hip centre "
                   "landmark, or the landmark when the trial can give it"),
    "hip.distance_m": (Real(0.05, 1.5, unit="m"), "a thigh is 0.3-0.5 m long; the virtual "
                       "point only sets the segment's direction and length"),
    "requires_static": (Bool(), "true: the landmarks are only in a static trial"),
    "min_markers": (Int(1, 20), "tracked points each segment needs for the set to match a "
                    "file (a wildcard entry could otherwise match one stray marker)"),
}
_KEYS = {"format", "version", "name", "description", "source", "construction", "tracking",
         "landmarks", "hip", "requires_static", "min_markers"}


def plain_label(label):
    """A label without its subject prefix ("Matt:RTHI" -> "RTHI")."""
    return label.rsplit(":", 1)[-1].strip()


def _alternatives(entry):
    """The alternatives of a label entry or landmark (patterns and method objects)."""
    if entry is None:
        return []
    return [entry] if isinstance(entry, (str, dict)) else list(entry)


def _patterns(entry):
    return [a for a in _alternatives(entry) if isinstance(a, str)]


def _letter(side):
    return "R" if side == "right" else "L"


def virtual_label(role, method, side):
    """Name of a computed joint centre in the trial ("RHJC (Davis 1991)")."""
    return f"{_letter(side)}{_ABBR[role]} ({_TITLE[method]})"


@dataclass
class MarkerSet:
    """A marker set (see the module docstring for the file layout)."""

    name: str
    tracking: dict
    landmarks: dict = field(default_factory=dict)
    hip: dict = field(default_factory=lambda: {"method": "virtual", "distance_m": 0.4})
    description: str = ""
    requires_static: bool = False
    source: str = ""  # where the marker set was read from (file, "preset:name")
    reference: str = ""  # the file's "source": its published reference
    construction: dict = field(default_factory=dict)
    min_markers: int = 1

    # ------------------------------------------------------------------ files
    @classmethod
    def from_dict(cls, d, source=""):
        """Build from the parsed JSON, checking every field (TrialError on problems)."""
        if not isinstance(d, dict) or d.get("format") != FORMAT:
            raise TrialError(source, "format", f"not a marker-set file (expected \"format\": "
                             f"\"{FORMAT}\")")
        unknown = sorted(map(str, set(d) - _KEYS))
        if unknown:
            raise TrialError(source, unknown[0], f"unknown field; expected some of "
                             f"{', '.join(sorted(_KEYS))}")
        d = dict(d)
        tracking = d.get("tracking")
        if not isinstance(tracking, dict) or set(tracking) != set(SEGMENTS):
            raise TrialError(source, "tracking", "expected {\"thigh\": [labels...], "
                             f"\"shank\": [labels...]}}, got {short(tracking)}")
        landmarks = d.get("landmarks")
        landmarks = {} if landmarks is None else landmarks
        if not isinstance(landmarks, dict):
            raise TrialError(source, "landmarks", f"expected an object {{role: label}}, got "
                             f"{short(landmarks)}")
        unknown = set(landmarks) - set(ROLES)
        if unknown:
            raise TrialError(source, "landmarks", f"unknown roles {sorted(map(str, unknown))}; "
                             f"expected {', '.join(ROLES)}")
        construction = d.get("construction") or {}
        if not isinstance(construction, dict) or not set(construction) <= set(SEGMENTS):
            raise TrialError(source, "construction", "expected {\"thigh\": text, \"shank\": "
                             f"text}}, got {short(construction)}")
        hip = d.get("hip")
        hip = {"method": "virtual", "distance_m": 0.4} if hip is None else hip
        if not isinstance(hip, dict) or not set(hip) <= {"method", "distance_m"}:
            raise TrialError(source, "hip", "expected {\"method\": \"virtual\", \"marker\" or "
                             f"\"auto\", \"distance_m\": metres}}, got {short(hip)}")
        if "method" not in hip:
            raise TrialError(source, "hip.method", "expected \"virtual\", \"marker\" or "
                             "\"auto\"")
        d.update(tracking=dict(tracking), landmarks=dict(landmarks), hip=dict(hip),
                 construction=dict(construction))
        validate(d, SCHEMA, source)
        tracking, landmarks, hip = d["tracking"], d["landmarks"], d["hip"]
        # One label (pattern) in two places cannot be fitted to either: refused.
        seen = {}
        for seg in SEGMENTS:
            for entry in tracking[seg]:
                keys = ([f"joint centre {entry['joint_centre']}"] if isinstance(entry, dict)
                        else _patterns(entry))
                for alt in keys:
                    if alt in seen:
                        where = seen[alt]
                        both = (f"both {where} and {seg}" if where != seg
                                else f"{seg} twice")
                        raise TrialError(source, f"tracking.{seg}", f"label {alt!r} is in "
                                         f"{both}; each marker belongs to one segment, once")
                    seen[alt] = seg
                if isinstance(entry, dict) and not landmarks.get(entry["joint_centre"]):
                    raise TrialError(source, f"tracking.{seg}", f"the tracked joint centre "
                                     f"{entry['joint_centre']!r} needs landmarks."
                                     f"{entry['joint_centre']} (a label or a method)")
        for role in JOINT_CENTRES:
            for alt in _alternatives(landmarks.get(role)):
                chord = isinstance(alt, dict) and alt["method"] == "chord"
                if chord and (alt["proximal"] == role or not landmarks.get(alt["proximal"])):
                    raise TrialError(source, f"landmarks.{role}", f"chord.proximal "
                                     f"{alt['proximal']!r} must be another joint centre "
                                     "given in landmarks")
        if hip["method"] == "marker" and not landmarks.get("hip_centre"):
            raise TrialError(source, "hip.method", "\"marker\" needs the hip_centre landmark "
                             "(landmarks.hip_centre); or use \"virtual\"")
        return cls(name=d.get("name", os.path.basename(source)), tracking=tracking,
                   landmarks=landmarks, hip=hip, description=d.get("description", ""),
                   requires_static=d.get("requires_static", False), source=source,
                   reference=d.get("source", ""), construction=d["construction"],
                   min_markers=d.get("min_markers", 1))

    @classmethod
    def load(cls, path):
        """Read a marker-set file."""
        from ..files import read_json

        path = os.fspath(path)
        doc = read_json(path, "marker-set file", max_bytes=MAX_FILE_BYTES)
        return cls.from_dict(doc, path)

    @classmethod
    def preset(cls, name):
        """A marker set shipped in resources/presets/marker_sets (name without .json)."""
        if name not in preset_names():  # a name, never a path ("../../x")
            raise TrialError(name, "", f"no marker-set preset named {name!r}; presets: "
                             f"{', '.join(preset_names())}")
        p = resource_path("presets", "marker_sets", f"{name}.json")
        return cls.from_dict(json.loads(p.read_text(encoding="utf-8")), f"preset:{name}")

    def to_dict(self):
        d = {"format": FORMAT, "version": 1, "name": self.name,
             "description": self.description, "tracking": self.tracking,
             "landmarks": self.landmarks, "hip": self.hip,
             "requires_static": self.requires_static}
        if self.reference:
            d["source"] = self.reference
        if self.construction:
            d["construction"] = self.construction
        if self.min_markers != 1:
            d["min_markers"] = self.min_markers
        return d

    def save(self, path):
        """Write the marker set (atomically: temporary file, then rename)."""
        from ..files import atomic_write_text

        atomic_write_text(os.fspath(path), json.dumps(self.to_dict(), indent=2) + "\n")

    # -------------------------------------------------------------- matching
    def _find(self, entry, labels, side):
        """Labels of ``labels`` matching one entry (first alternative that matches)."""
        letter = _letter(side)
        plain = [plain_label(lab).lower() for lab in labels]
        for alt in _patterns(entry):
            pat = alt.replace("{S}", letter).lower()
            hits = [lab for lab, p in zip(labels, plain) if fnmatch.fnmatchcase(p, pat)]
            if hits:
                return hits
        return []

    def _centre(self, role, labels, side, _depth=0):
        """How the trial gives a joint centre: (label, method object or None), or None.

        A label alternative found in ``labels`` gives (label, None); a method whose
        inputs are in ``labels`` (or whose virtual point already is) gives
        (virtual label, method).
        """
        if _depth > len(JOINT_CENTRES):
            return None
        lowered = {lab.lower(): lab for lab in labels}
        for alt in _alternatives(self.landmarks.get(role)):
            if isinstance(alt, str):
                hits = self._find(alt, labels, side)
                if hits:
                    return hits[0], None
                continue
            name = virtual_label(role, alt["method"], side)
            if name.lower() in lowered:
                return lowered[name.lower()], alt
            if self._method_inputs(alt, labels, side, _depth) is not None:
                return name, alt
        return None

    def _method_inputs(self, method, labels, side, _depth=0):
        """Labels a method reads ({key: label or [labels]}), or None when some are absent."""
        out = {}
        if method["method"] in ("davis1991", "harrington2007"):
            for k in _PELVIS_KEYS:
                hits = self._find(method.get(k), labels, side)
                if hits:
                    out[k] = hits[0]
            if "left_asis" not in out or "right_asis" not in out or not (
                    "sacrum" in out or {"left_psis", "right_psis"} <= set(out)):
                return None
            return out
        prox = self._centre(method["proximal"], labels, side, _depth + 1)
        lat = self._find(self.landmarks.get(method["lateral"]), labels, side)
        letter = _letter(side)
        planes = [h for alt in _patterns(method["plane"])
                  for h in self._find(alt.replace("{S}", letter), labels, side)]
        if prox is None or not lat or not planes:
            return None
        return {"proximal": prox[0], "lateral": lat[0], "plane": list(dict.fromkeys(planes))}

    def resolve(self, labels, side="right", file=""):
        """Map the file's labels to segments and landmark roles.

        Returns
        -------
        segment_of : dict label -> segment
            Tracked joint centres appear under their virtual label when the file has
            what computes them.
        landmark_of : dict role -> label (roles whose landmark the file gives)
        missing : list of str
            Tracking entries with no matching label.
        """
        segment_of, missing = {}, []
        for seg in SEGMENTS:
            for entry in self.tracking[seg]:
                if isinstance(entry, dict):
                    got = self._centre(entry["joint_centre"], labels, side)
                    if got is None:
                        missing.append(f"{_letter(side)}{_ABBR[entry['joint_centre']]} "
                                       f"({self._needs(entry['joint_centre'], side)})")
                    else:
                        segment_of[got[0]] = seg
                    continue
                hits = self._find(entry, labels, side)
                if not hits:
                    missing.append(" or ".join(_patterns(entry)).replace("{S}", _letter(side)))
                for lab in hits:
                    segment_of[lab] = seg
        landmark_of = {}
        for role in ROLES:
            if role in JOINT_CENTRES:
                got = self._centre(role, labels, side)
                if got is not None:
                    landmark_of[role] = got[0]
                continue
            hits = self._find(self.landmarks.get(role), labels, side)
            if hits:
                landmark_of[role] = hits[0]
        return segment_of, landmark_of, missing

    def _needs(self, role, side):
        """What a joint centre role needs, in words (for messages)."""
        letter, parts = _letter(side), []
        for alt in _alternatives(self.landmarks.get(role)):
            if isinstance(alt, str):
                parts.append(alt.replace("{S}", letter))
            elif alt["method"] == "chord":
                parts.append(f"{_TITLE['chord']} from {_ABBR[alt['proximal']]}, "
                             f"{' or '.join(_patterns(self.landmarks.get(alt['lateral'])))} "
                             f"and {' or '.join(_patterns(alt['plane']))}".replace("{S}", letter))
            else:
                post = " or ".join(_patterns(alt.get("sacrum"))) or "SACR"
                parts.append(f"{_TITLE[alt['method']]} from "
                             f"{_patterns(alt['left_asis'])[0]}, {_patterns(alt['right_asis'])[0]}"
                             f" and {post} or both PSIS")
        return "; or ".join(parts) or "no label or method set"

    def matches(self, labels, side="right"):
        """Whether every tracking entry is found among ``labels`` (and each segment gets
        ``min_markers`` of them)."""
        segment_of, _, missing = self.resolve(labels, side)
        return not missing and all(list(segment_of.values()).count(s) >= self.min_markers
                                   for s in SEGMENTS)

    def specificity(self):
        """How specific the set is: its tracking entries (more entries match fewer files)."""
        return sum(len(self.tracking[s]) for s in SEGMENTS)


def preset_names():
    """Names of the shipped marker-set presets."""
    folder = resource_path("presets", "marker_sets")
    return sorted(p.name[:-5] for p in folder.iterdir() if p.name.endswith(".json"))


def find_preset(labels, side="right"):
    """The most specific preset whose tracking markers are all present, or None.

    Among the presets whose every tracking entry is in ``labels`` (joint centres: what
    computes them), the one with the most tracking entries wins, then the one that
    tracks the most of the file's markers, then the name (a CGM 2.x file also holds
    every Plug-in Gait marker: CGM 2.x is chosen).

    Parameters
    ----------
    labels : sequence of str
    side : {"right", "left"}

    Returns
    -------
    MarkerSet or None
    """
    best, key = None, None
    for name in preset_names():
        ms = MarkerSet.preset(name)
        if not ms.matches(labels, side):
            continue
        segment_of = ms.resolve(labels, side)[0]
        k = (ms.specificity(), len(segment_of))
        if key is None or k > key:
            best, key = ms, k
    return best


def assign_segments(trial: Trial, marker_set: MarkerSet, subject_overrides=None) -> Trial:
    """The trial with ``segment_of`` filled from the marker set.

    Joint centres the marker set tracks are computed and added first
    (:func:`add_virtual_points`, skipping, with a warning, those whose subject
    measurements are missing: :func:`build_model_from_static` then asks for them).

    Raises
    ------
    TrialError
        Listing every tracking label of the marker set missing from the file.
    """
    trial = add_virtual_points(trial, marker_set, subject_overrides, strict=False)
    segment_of, _, missing = marker_set.resolve(trial.labels, trial.side,
                                                trial.provenance.file)
    # A tracked joint centre whose computation was skipped is not in the trial.
    absent = [lab for lab in segment_of if lab not in trial.labels]
    for lab in absent:
        del segment_of[lab]
    if missing:
        raise TrialError(trial.provenance.file, "labels",
                         f"labels of marker set '{marker_set.name}' missing from the file: "
                         f"{', '.join(missing)} (the file has {', '.join(trial.labels)})")
    return replace(trial, segment_of=segment_of)


# ------------------------------------------------------------- joint centres
def _subject_value(trial, key, side, overrides, fallback=None):
    """A subject measurement (mm) and where it came from, or (None, what was looked for).

    ``overrides`` (the study's ``subject`` field) wins over the trial's ``subject``
    (C3D PROCESSING, Plug-in Gait names); zero or absent means not measured. The leg
    length is the mean of the two legs (as Davis's regression in Plug-in Gait) when
    the file gives both.
    """
    study_key, names, (lo, hi) = SUBJECT_FIELDS[key]
    f = trial.provenance.file
    if overrides and overrides.get(study_key) is not None:
        v = overrides[study_key]
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not lo <= v <= hi:
            raise TrialError(f, f"subject.{study_key}", f"expected a number in [{lo:g}, "
                             f"{hi:g}] mm, got {short(v)}")
        return float(v), f"subject.{study_key}"
    for subject in (getattr(trial, "subject", None) or {}, fallback or {}):
        low = {str(k).lower(): (k, v) for k, v in subject.items()}

        def get(name, low=low):
            k, v = low.get(name.lower(), (None, None))
            try:
                v = float(v)
            except (TypeError, ValueError):
                return None, k
            return (v if np.isfinite(v) and v > 0 else None), k

        def src(k):
            return str(k) if ":" in str(k) else f"PROCESSING:{k}"

        v, where, at = None, None, None
        if key == "leg_length":
            (lv, lk), (rv, rk) = get("LLegLength"), get("RLegLength")
            if lv is None and rv is None:  # BTS
                (lv, lk), (rv, rk) = get("SUBJECT:Left Leg"), get("SUBJECT:Right Leg")
            if lv is not None and rv is not None:
                v, where, at = 0.5 * (lv + rv), f"mean of {src(lk)} and {src(rk)}", src(rk)
            elif lv is not None or rv is not None:
                v, at = (lv, src(lk)) if lv is not None else (rv, src(rk))
                where = at
        if v is None:
            for n in names:
                v, k = get(n.replace("{S}", _letter(side)).replace("{Side}", side.title()))
                if v is not None:
                    where = at = src(k)
                    break
        if v is not None:
            if not lo <= v <= hi:
                raise TrialError(f, at, f"{key.replace('_', ' ')} {v:g} mm is not plausible "
                                 f"(expected {lo:g}..{hi:g} mm); give subject.{study_key} in "
                                 "the study")
            return v, where
    looked = ", ".join(n.replace("{S}", _letter(side)).replace("{Side}", side.title())
                       for n in names)
    return None, f"the study field subject.{study_key} or the C3D PROCESSING parameter {looked}"


def _need_subject(trial, key, side, overrides, fallback, why):
    v, where = _subject_value(trial, key, side, overrides, fallback)
    if v is None:
        study_key = SUBJECT_FIELDS[key][0]
        raise TrialError(trial.provenance.file, f"subject.{study_key}",
                         f"{why} needs the subject's {key.replace('_', ' ')} (mm): give "
                         f"{where}")
    return v, where


def _compute_centre(trial, ms, role, overrides, fallback, memo):
    """(label, trajectory (F, 3) or None when the label is a marker of the file, note)."""
    if role in memo:
        return memo[role]
    side, labels = trial.side, trial.labels
    got = ms._centre(role, labels, side)
    if got is None:
        raise TrialError(trial.provenance.file, f"landmarks.{role}",
                         f"marker set '{ms.name}' computes the {role.replace('_', ' ')} from "
                         f"{ms._needs(role, side)}; not in this trial")
    label, method = got
    if method is None or label in labels:
        memo[role] = (label, None, "")
        return memo[role]
    inputs = ms._method_inputs(method, labels, side)
    mk = trial.marker
    md, md_where = _subject_value(trial, "marker_diameter", side, overrides, fallback)
    md_note = (f"marker diameter {md:g} mm ({md_where})" if md is not None else
               f"marker diameter {jc.DEFAULT_MARKER_DIAMETER_MM:g} mm (Plug-in Gait's "
               "default; none given)")
    md = jc.DEFAULT_MARKER_DIAMETER_MM if md is None else md
    if method["method"] in ("davis1991", "harrington2007"):
        post = jc.posterior_pelvis(mk(inputs["sacrum"]) if "sacrum" in inputs else None,
                                   mk(inputs["left_psis"]) if "left_psis" in inputs else None,
                                   mk(inputs["right_psis"]) if "right_psis" in inputs else None)
        la, ra = mk(inputs["left_asis"]), mk(inputs["right_asis"])
        used = ", ".join(inputs[k] for k in _PELVIS_KEYS if k in inputs)
        if method["method"] == "davis1991":
            ll, ll_where = _need_subject(trial, "leg_length", side, overrides, fallback,
                                         "the Davis 1991 hip centre")
            iad, iad_where = _subject_value(trial, "inter_asis", side, overrides, fallback)
            atd, atd_where = _subject_value(trial, "asis_trochanter", side, overrides,
                                            fallback)
            xyz = jc.davis1991_hip(la, ra, post, side, ll, iad, atd, md)
            note = (f"{label}: hip joint centre by the Davis et al. 1991 regression as "
                    f"Plug-in Gait uses it, from {used} (leg length {ll:g} mm, {ll_where}; "
                    "inter-ASIS distance " + (f"{iad:g} mm, {iad_where}" if iad else
                                              "measured between the ASIS markers") +
                    "; ASIS-trochanter distance " + (f"{atd:g} mm, {atd_where}" if atd else
                                                     "0.1288 leg length - 48.56 mm") +
                    f"; {md_note})")
        else:
            ll, ll_where = _subject_value(trial, "leg_length", side, overrides, fallback)
            xyz = jc.harrington2007_hip(la, ra, post, side, ll, marker_diameter_mm=md)
            note = (f"{label}: hip joint centre by the Harrington et al. 2007 regression "
                    f"(CGM 2.x), from {used}, pelvis width and depth measured between them"
                    + (f", leg length {ll:g} mm ({ll_where})" if ll else
                       ", width-and-depth regression (no leg length given)")
                    + f"; {md_note}")
        memo[role] = (label, xyz, note)
        memo["_pelvis"] = (la, ra, post)
        return memo[role]
    # chord
    plab, pxyz, _ = _compute_centre(trial, ms, method["proximal"], overrides, fallback, memo)
    prox = mk(plab) if pxyz is None else pxyz
    width_key = method["width"]
    w, w_where = _need_subject(trial, width_key, side, overrides, fallback,
                               f"the {role.split('_')[0]} centre {label}")
    off = (w + md) / 2000.0
    lat = mk(inputs["lateral"])
    candidates = inputs["plane"]
    xyz, plane, check, best = None, candidates[0], "", -np.inf
    pelvis = memo.get("_pelvis")
    if pelvis is None:
        _try_pelvis(trial, ms, overrides, fallback, memo)
        pelvis = memo.get("_pelvis")
    for cand in candidates:
        c = jc.chord(off, prox, lat, mk(cand))
        if pelvis is None:
            xyz, plane = c, cand
            break
        medial = _medial_fraction(c, lat, pelvis, side, off)
        if medial > best:
            xyz, plane, best = c, cand, medial
        if medial >= 0.5:
            xyz, plane = c, cand
            break
    if pelvis is not None and len(candidates) > 1:
        check = (f"; wand marker {plane} chosen among {', '.join(candidates)}: the centre it "
                 "gives lies medial of the lateral marker")
    elif pelvis is not None and best < 0.5:
        check = (f"; warning: the centre lies only {100 * best:.0f}% of its offset medial "
                 f"of {inputs['lateral']}: check the {plane} marker")
    note = (f"{label}: {('knee' if role == 'knee_centre' else 'ankle')} joint centre by "
            f"Plug-in Gait's chord function from {plab}, {inputs['lateral']} and {plane} "
            f"({width_key.replace('_', ' ')} {w:g} mm, {w_where}; {md_note}){check}")
    memo[role] = (label, xyz, note)
    return memo[role]


def _try_pelvis(trial, ms, overrides, fallback, memo):
    """Pelvis markers of the set's hip method, for the medial check of the chord."""
    for alt in _alternatives(ms.landmarks.get("hip_centre")):
        if isinstance(alt, dict) and alt["method"] != "chord":
            inputs = ms._method_inputs(alt, trial.labels, trial.side)
            if inputs is not None:
                mk = trial.marker
                post = jc.posterior_pelvis(
                    mk(inputs["sacrum"]) if "sacrum" in inputs else None,
                    mk(inputs["left_psis"]) if "left_psis" in inputs else None,
                    mk(inputs["right_psis"]) if "right_psis" in inputs else None)
                memo["_pelvis"] = (mk(inputs["left_asis"]), mk(inputs["right_asis"]), post)
                return


def _medial_fraction(centre, lateral, pelvis, side, offset):
    """Median part of the offset by which ``centre`` lies medial of ``lateral``.

    Medial is judged with the pelvis's left-right axis (towards the other leg).
    """
    _, R = jc.pelvis_frame(*pelvis)
    left = R[..., 1]
    medial = left if side == "right" else -left
    d = np.sum((centre - lateral) * medial, axis=-1) / offset
    d = d[np.isfinite(d)]
    return float(np.median(d)) if d.size else -np.inf


def _roles_needed(ms, labels, side):
    """Joint-centre roles a trial needs: tracked ones and those building the segments."""
    roles = [e["joint_centre"] for s in SEGMENTS for e in ms.tracking[s] if isinstance(e, dict)]
    _, lm, _ = ms.resolve(labels, side)
    if ms.hip.get("method") in ("marker", "auto") and "hip_centre" in lm:
        roles.append("hip_centre")
    if "medial_epicondyle" not in lm and "knee_centre" in lm:
        roles.append("knee_centre")
    if "medial_malleolus" not in lm and "ankle_centre" in lm:
        roles.append("ankle_centre")
    return list(dict.fromkeys(roles))


def add_virtual_points(trial: Trial, marker_set: MarkerSet, subject_overrides=None,
                       strict=True, roles=None, fallback_subject=None) -> Trial:
    """The trial with the marker set's computed joint centres added as markers.

    Each computed centre (a landmark role given by a method, see the module
    docstring) becomes a marker named after its method ("RHJC (Davis 1991)"), with a
    provenance note saying how it was computed and from what; centres already in the
    trial are kept as they are.

    Parameters
    ----------
    trial : Trial
    marker_set : MarkerSet
    subject_overrides : dict, optional
        The study's ``subject`` field (``knee_width_mm``, ``ankle_width_mm``,
        ``leg_length_mm``, ``marker_diameter_mm``, ``inter_asis_distance_mm``,
        ``asis_trochanter_distance_mm``), over the trial's own ``subject``.
    strict : bool
        True: a missing measurement or marker is a TrialError; False: that centre is
        skipped with a provenance warning (reading a file, before a study names the
        measurements).
    roles : sequence of str, optional
        The roles to compute (default: those the trial needs, tracked or building the
        segments).
    fallback_subject : dict, optional
        Measurements used when the trial has none of its own (a static trial takes
        the motion trial's).

    Returns
    -------
    Trial
        A new trial (the given one is not changed).

    Raises
    ------
    TrialError
        With ``strict``: naming the measurement (study field and PROCESSING name) or
        the markers missing.
    """
    roles = _roles_needed(marker_set, trial.labels, trial.side) if roles is None else roles
    memo, added, notes, warnings = {}, [], [], []
    for role in roles:
        try:
            label, xyz, _ = _compute_centre(trial, marker_set, role, subject_overrides,
                                            fallback_subject, memo)
        except TrialError as err:
            if strict:
                raise
            warnings.append(f"{_letter(trial.side)}{_ABBR[role]} not computed: {err.problem}")
            continue
    for role in JOINT_CENTRES:
        if role in memo and memo[role][1] is not None:
            label, xyz, note = memo[role]
            if label not in trial.labels and label not in [a[0] for a in added]:
                added.append((label, xyz))
                notes.append(note)
    if not added and not warnings:
        return trial
    from .trial import check_positions

    # A centre skipped when the file was read (a measurement missing then) and computed
    # now: its earlier warning no longer holds.
    done = tuple(f"{lab[:4]} not computed:" for lab, _ in added)
    kept = [w for w in trial.provenance.warnings if not str(w).startswith(done)]
    prov = replace(trial.provenance, warnings=kept + notes + warnings)
    if not added:
        return replace(trial, provenance=prov)
    pts = np.stack([xyz for _, xyz in added], axis=1)
    check_positions(trial.provenance.file, "computed joint centres", pts,
                    [lab for lab, _ in added])
    return replace(trial, markers=np.concatenate([trial.markers, pts], axis=1),
                   labels=tuple(trial.labels) + tuple(lab for lab, _ in added),
                   provenance=prov)


def apply_marker_set(trial: Trial, marker_set: MarkerSet, subject_overrides=None) -> Trial:
    """The trial (and its static trial) with every joint centre the marker set computes,
    and segments assigned: what a study run does before validating the trial.

    Unlike reading a file (:func:`assign_segments`, which skips a centre whose
    measurement is missing), a missing measurement or marker is an error here.

    Parameters
    ----------
    trial : Trial
    marker_set : MarkerSet
    subject_overrides : dict, optional
        The study's ``subject`` field (:func:`add_virtual_points`).

    Returns
    -------
    Trial

    Raises
    ------
    TrialError
        Naming the measurement (study field and C3D parameter) or the markers missing.
    """
    # Centres computed when the file was read used the file's measurements only: drop
    # them so that the study's measurements (over the file's) are used.
    trial = _without_computed_centres(trial, marker_set)
    trial = add_virtual_points(trial, marker_set, subject_overrides, strict=True)
    if trial.static is not None:
        static = _without_computed_centres(trial.static, marker_set)
        trial = replace(trial, static=add_virtual_points(
            static, marker_set, subject_overrides, strict=True,
            fallback_subject=getattr(trial, "subject", None)))
    return assign_segments(trial, marker_set, subject_overrides)


def _without_computed_centres(trial: Trial, marker_set: MarkerSet) -> Trial:
    """The trial without the joint centres KneeMKO added to it (virtual labels with
    KneeMKO's provenance note "<label>: ..."); a file's own markers are kept."""
    notes = [str(n) for n in trial.provenance.warnings]
    drop = set()
    for role in JOINT_CENTRES:
        got = marker_set._centre(role, trial.labels, trial.side)
        if got is not None and got[1] is not None and got[0] in trial.labels and any(
                n.startswith(f"{got[0]}: ") for n in notes):
            drop.add(got[0])
    if not drop:
        return trial
    keep = [k for k, lab in enumerate(trial.labels) if lab not in drop]
    prov = replace(trial.provenance, warnings=[
        n for n in trial.provenance.warnings
        if not any(str(n).startswith(f"{lab}: ") for lab in drop)])
    return replace(trial, markers=trial.markers[:, keep],
                   labels=tuple(trial.labels[k] for k in keep),
                   segment_of={k: v for k, v in trial.segment_of.items() if k not in drop},
                   provenance=prov)


# ------------------------------------------------------------- segment building
def _unit(v):
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def segments_from_landmarks(trial: Trial, marker_set: MarkerSet, subject_overrides=None):
    """Natural coordinates of thigh and shank built from landmarks, frame by frame.

    Parameters
    ----------
    trial : Trial
        Usually the static trial; it must contain the landmark markers (computed
        joint centres are added here when missing, see :func:`add_virtual_points`).
    marker_set : MarkerSet
    subject_overrides : dict, optional
        As :func:`add_virtual_points`.

    Returns
    -------
    x : array (F, 24)
        ``[Q_thigh, Q_shank]``, NaN in frames where a landmark is missing.
    notes : list of str
        Choices made (virtual hip point, knee centre, ...).
    """
    f = trial.provenance.file
    trial = add_virtual_points(trial, marker_set, subject_overrides, strict=True)
    _, lm, _ = marker_set.resolve(trial.labels, trial.side, f)
    letter = _letter(trial.side)

    def wanted(roles):
        alts = {r: " or ".join(_patterns(marker_set.landmarks.get(r))).replace("{S}", letter)
                for r in roles}
        return ", ".join(f"{r} ({alts[r] or 'no label set'})" for r in roles)

    notes = []
    ends = []
    for lat, med, centre, joint in (("lateral_epicondyle", "medial_epicondyle", "knee_centre",
                                     "knee"),
                                    ("lateral_malleolus", "medial_malleolus", "ankle_centre",
                                     "ankle")):
        if lat in lm and med in lm:
            L, M = trial.marker(lm[lat]), trial.marker(lm[med])
            ends.append((0.5 * (L + M), L - M))
        elif lat in lm and centre in lm:
            L, C = trial.marker(lm[lat]), trial.marker(lm[centre])
            ends.append((C, L - C))
            notes.append(f"{joint} centre: {lm[centre]}, axis towards {lm[lat]} (no medial "
                         "marker)")
        else:
            need = [r for r in (lat, med) if r not in lm]
            if marker_set.landmarks.get(centre):
                need_text = (f"{wanted(need)}, or the {centre} ("
                             f"{marker_set._needs(centre, trial.side)}) with {lat}")
            else:
                need_text = wanted(need)
            raise TrialError(f, "landmarks", f"marker set '{marker_set.name}' needs the "
                             f"landmarks {need_text} to build the segments; they are not in "
                             "this trial")
    (knee, axis_t), (ankle, axis_s) = ends
    right = trial.side == "right"
    w_t = _unit(axis_t) if right else -_unit(axis_t)  # ISB Z points to the right
    w_s = _unit(axis_s) if right else -_unit(axis_s)
    method = marker_set.hip.get("method")
    if method == "marker" and "hip_centre" not in lm:
        needs = marker_set._needs("hip_centre", trial.side)
        raise TrialError(f, "landmarks.hip_centre", f"marker set '{marker_set.name}' builds "
                         f"the thigh from the hip centre ({needs}); not in this trial")
    if method in ("marker", "auto") and "hip_centre" in lm:
        hip = trial.marker(lm["hip_centre"])
        notes.append(f"thigh P: hip centre {lm['hip_centre']}")
    else:
        d = float(marker_set.hip.get("distance_m", 0.4))
        thigh = [lab for lab, s in marker_set.resolve(trial.labels, trial.side)[0].items()
                 if s == "thigh" and lab in trial.labels]
        centroid = np.nanmean(np.stack([trial.marker(lab) for lab in thigh]), axis=0)
        hip = knee + d * _unit(centroid - knee)
        notes.append(f"thigh P: virtual point {d} m from the knee centre towards the "
                     "centroid of the thigh markers (no hip centre)")
    out = []
    for P, D, w in ((hip, knee, w_t), (knee, ankle, w_s)):
        v = P - D
        u = _unit(np.cross(v, w))
        out.append(np.concatenate([u, P, D, w], axis=-1))
    return np.concatenate(out, axis=-1), notes


def standing_frames(x, n=OWN_FRAMES):
    """Indices of the frames nearest a standing pose: the knee most extended.

    The angle between the thigh and shank long axes (v = P - D) is smallest there.

    Parameters
    ----------
    x : array (F, 24)
        Segments (NaN frames are never chosen).
    n : int

    Returns
    -------
    array of int
        At most ``n`` frame indices, in time order.
    """
    v_t = x[:, 3:6] - x[:, 6:9]
    v_s = x[:, 15:18] - x[:, 18:21]
    with np.errstate(invalid="ignore", divide="ignore"):
        cos = np.sum(v_t * v_s, axis=1) / (np.linalg.norm(v_t, axis=1)
                                           * np.linalg.norm(v_s, axis=1))
    ok = np.flatnonzero(np.isfinite(cos))
    best = ok[np.argsort(-cos[ok], kind="stable")[:n]]
    return np.sort(best)


def build_model_from_static(trial: Trial, marker_set: MarkerSet, align=True,
                            subject_overrides=None, own_frames=OWN_FRAMES):
    """Calibrate the multi-body model from the trial's static trial (R2016 route).

    The static trial gives the segments (landmarks) and each tracking marker's local
    coordinates (mean over the static frames where everything is visible). Without a
    static trial (and a marker set that does not require one) the trial calibrates on
    its own frames: the ``own_frames`` frames nearest a standing pose (the knee most
    extended, :func:`standing_frames`), said in the notes; with the aligned JCS that
    pose reads zero flexion.

    Parameters
    ----------
    trial : Trial
        With ``static`` set, or not.
    marker_set : MarkerSet
    align : bool
        The aligned JCS of R2016.
    subject_overrides : dict, optional
        The study's subject measurements (:func:`add_virtual_points`).
    own_frames : int
        Frames used when the trial calibrates on itself.

    Returns
    -------
    model : MultibodyModel
    x_calibration : array (n, 24)
    notes : list of str

    Raises
    ------
    TrialError
        A missing landmark, measurement (named with the study field asking for it) or
        tracking marker; no usable frame.
    """
    from ..calibration import calibrate_from_static

    static = trial.static
    notes = []
    trial = add_virtual_points(trial, marker_set, subject_overrides, strict=True)
    own = static is None
    if own:
        if marker_set.requires_static:
            raise TrialError(trial.provenance.file, "static",
                             f"marker set '{marker_set.name}' needs a static trial with the "
                             "anatomical landmarks")
        static = trial
    else:
        static = add_virtual_points(static, marker_set, subject_overrides, strict=True,
                                    fallback_subject=getattr(trial, "subject", None))
    x, seg_notes = segments_from_landmarks(static, marker_set, subject_overrides)
    notes += seg_notes
    trial = assign_segments(trial, marker_set, subject_overrides)
    labels = [lab for lab in trial.labels if lab in trial.segment_of]
    # The static's own labels may carry other prefixes: match by plain label.
    plain_static = {plain_label(lab).lower(): j for j, lab in enumerate(static.labels)}
    missing = [lab for lab in labels if plain_label(lab).lower() not in plain_static]
    if missing:
        raise TrialError(static.provenance.file, "labels", "tracking markers missing from the "
                         f"static trial: {', '.join(missing)}")
    m_static = static.markers[:, [plain_static[plain_label(lab).lower()] for lab in labels]]
    ok = np.all(np.isfinite(x), axis=1) & np.all(np.isfinite(m_static), axis=(1, 2))
    if not ok.any():
        raise TrialError(static.provenance.file, "markers", "no static frame has every "
                         "landmark and tracking marker visible")
    if own:
        frames = standing_frames(np.where(ok[:, None], x, np.nan), own_frames)
        ok = np.zeros_like(ok)
        ok[frames] = True
        t = trial.time[frames]
        notes.append(f"no static trial: calibrated on the trial's own {len(frames)} frames "
                     f"nearest a standing pose (knee most extended), {t[0]:.3f}-{t[-1]:.3f} s"
                     "; the aligned JCS reads zero there" if align else
                     f"no static trial: calibrated on the trial's own {len(frames)} frames "
                     f"nearest a standing pose (knee most extended), {t[0]:.3f}-{t[-1]:.3f} s")
    seg_index = [0 if trial.segment_of[lab] == "thigh" else 1 for lab in labels]
    notes += _rigidity_check(trial, labels, m_static[ok], seg_index,
                             "calibration frames" if own else "static one")
    model, x_cal = calibrate_from_static(x[ok], m_static[ok], labels, seg_index,
                                         side=trial.side, align=align)
    return model, x_cal, notes


def _rigidity_check(trial, labels, m_static, seg_index, against="static one",
                    tolerance_mm=10.0):
    """Notes where a segment's markers are not the same rigid arrangement in the dynamic
    trial as in the static one (median inter-marker distances; swapped labels or a moved
    cluster show up here before they spoil the fit). The tolerance is above what soft
    tissue artefact does to the median distance of skin markers (up to ~8 mm on the
    demo's thigh)."""
    notes = []
    dyn = np.stack([trial.marker(lab) for lab in labels], axis=1)
    for seg, name in enumerate(SEGMENTS):
        idx = [j for j, s in enumerate(seg_index) if s == seg]
        worst, pair = 0.0, None
        for a in range(len(idx)):
            for b in range(a + 1, len(idx)):
                i, j = idx[a], idx[b]
                ds = np.nanmedian(np.linalg.norm(m_static[:, i] - m_static[:, j], axis=1))
                dd = np.nanmedian(np.linalg.norm(dyn[:, i] - dyn[:, j], axis=1))
                if np.isfinite(ds) and np.isfinite(dd) and abs(dd - ds) * 1e3 > worst:
                    worst, pair = abs(dd - ds) * 1e3, (labels[i], labels[j])
        if worst > tolerance_mm:
            notes.append(f"warning: {name} markers {pair[0]}-{pair[1]} are {worst:.1f} mm "
                         f"further apart or closer in the dynamic trial than in the {against}"
                         ": check the labels, or whether the cluster moved between trials"
                         + (" (or soft tissue artefact of a marker far from the bone)"
                            if against != "static one" else ""))
    return notes
