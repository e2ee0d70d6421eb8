"""Marker sets: which skin markers belong to thigh and shank, and which landmarks
build the segments (METHOD Section 2).

A marker-set file is JSON (``"format": "kneemko-marker-set"``)::

    {
      "format": "kneemko-marker-set", "version": 1,
      "name": "R2016 10-marker set",
      "description": "...",
      "tracking": {"thigh": ["TH1", ["LE", "{S}LE"], ...], "shank": [...]},
      "landmarks": {"lateral_epicondyle": "LE", "medial_epicondyle": "ME",
                    "lateral_malleolus": "LM", "medial_malleolus": "MM",
                    "hip_centre": null},
      "hip": {"method": "virtual", "distance_m": 0.4},
      "requires_static": false
    }

- A label entry is a string or a list of alternatives; the first one found in the
  file is used. ``{S}`` stands for the side letter (R or L), ``*`` is a wildcard
  (``"thigh_M*"``). Subject prefixes ("Matt:RTHI") are ignored when matching.
- ``tracking`` markers are fitted by MKO; ``landmarks`` build the segments in the
  static (calibration) trial: knee centre = mid-epicondyles, ankle centre =
  mid-malleoli, w = the epicondyle (thigh) or malleoli (shank) axis pointing to the
  right (lateral for a right knee, medial for a left one: ISB frames), thigh P = the
  hip centre landmark or, when there is none (no pelvis markers), a virtual point
  ``distance_m`` from the knee centre towards the centroid of the thigh markers,
  u = unit(v x w) (anterior). The aligned JCS then removes the static offset.

Every field is checked against :data:`SCHEMA` when the file is read (one TrialError
naming the file and the field): tracking lists of 1..500 entries per segment, each a
label pattern (1..200 characters) or a list of 1..20 alternatives; no pattern twice
(a label on both thigh and shank cannot be fitted to either); landmark roles among
:data:`LANDMARK_ROLES`; ``hip.distance_m`` in 0.05..1.5 m (a thigh is 0.3-0.5 m
long; the marker-set dialog offers the same range); unknown keys are refused so that
a misspelt one is not silently ignored.
"""

from __future__ import annotations

import fnmatch
import json
import os
from dataclasses import dataclass, field

import numpy as np

from ..resources import resource_path
from ..schema import AnyOf, Bool, Choice, Int, ListOf, Nullable, Real, Text, short, validate
from .trial import SEGMENTS, Trial, TrialError

LANDMARK_ROLES = ("lateral_epicondyle", "medial_epicondyle", "lateral_malleolus",
                  "medial_malleolus", "hip_centre")
FORMAT = "kneemko-marker-set"
#: A marker-set file larger than this is not read (a real one is a few kB).
MAX_FILE_BYTES = 10_000_000

_PATTERN = Text(200, what="a label pattern")
_ENTRY = AnyOf(_PATTERN, ListOf(_PATTERN, 1, 20),
               expected="a label pattern (1..200 characters) or a list of 1..20 alternatives")
_TRACKING = ListOf(_ENTRY, 1, 500, what="a non-empty list (at most 500) of labels, each a "
                   "label pattern or a list of alternatives")
#: Every field: (rule, why these bounds). ``tracking`` and ``landmarks`` are checked
#: further in :meth:`MarkerSet.from_dict` (keys, unique labels).
SCHEMA = {
    "version": (Int(1, 1), "the only marker-set format version so far"),
    "name": (Text(200, empty=True), "shown in menus"),
    "description": (Text(10_000, empty=True), "free text"),
    "tracking.thigh": (_TRACKING, "a segment needs markers; 500 is beyond any lab's set"),
    "tracking.shank": (_TRACKING, "as thigh"),
    **{f"landmarks.{r}": (Nullable(_ENTRY), "null: absent") for r in LANDMARK_ROLES},
    "hip.method": (Choice("virtual", "marker"), "virtual point or hip centre marker"),
    "hip.distance_m": (Real(0.05, 1.5, unit="m"), "a thigh is 0.3-0.5 m long; the virtual "
                       "point only sets the segment's direction and length"),
    "requires_static": (Bool(), "true: the landmarks are only in a static trial"),
}
_KEYS = {"format", "version", "name", "description", "tracking", "landmarks", "hip",
         "requires_static"}


def plain_label(label):
    """A label without its subject prefix ("Matt:RTHI" -> "RTHI")."""
    return label.rsplit(":", 1)[-1].strip()


def _alternatives(entry):
    if entry is None:
        return []
    return [entry] if isinstance(entry, str) else list(entry)


@dataclass
class MarkerSet:
    """A marker set (see the module docstring for the file layout)."""

    name: str
    tracking: dict
    landmarks: dict = field(default_factory=dict)
    hip: dict = field(default_factory=lambda: {"method": "virtual", "distance_m": 0.4})
    description: str = ""
    requires_static: bool = False
    source: str = ""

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
        unknown = set(landmarks) - set(LANDMARK_ROLES)
        if unknown:
            raise TrialError(source, "landmarks", f"unknown roles {sorted(map(str, unknown))}; "
                             f"expected {', '.join(LANDMARK_ROLES)}")
        hip = d.get("hip")
        hip = {"method": "virtual", "distance_m": 0.4} if hip is None else hip
        if not isinstance(hip, dict) or not set(hip) <= {"method", "distance_m"}:
            raise TrialError(source, "hip", "expected {\"method\": \"virtual\" or \"marker\", "
                             f"\"distance_m\": metres}}, got {short(hip)}")
        if "method" not in hip:
            raise TrialError(source, "hip.method", "expected \"virtual\" or \"marker\"")
        d.update(tracking=dict(tracking), landmarks=dict(landmarks), hip=dict(hip))
        validate(d, SCHEMA, source)
        tracking, landmarks, hip = d["tracking"], d["landmarks"], d["hip"]
        # One label (pattern) in two places cannot be fitted to either: refused.
        seen = {}
        for seg in SEGMENTS:
            for entry in tracking[seg]:
                for alt in _alternatives(entry):
                    if alt in seen:
                        where = seen[alt]
                        both = (f"both {where} and {seg}" if where != seg
                                else f"{seg} twice")
                        raise TrialError(source, f"tracking.{seg}", f"label {alt!r} is in "
                                         f"{both}; each marker belongs to one segment, once")
                    seen[alt] = seg
        if hip["method"] == "marker" and not landmarks.get("hip_centre"):
            raise TrialError(source, "hip.method", "\"marker\" needs the hip_centre landmark "
                             "(landmarks.hip_centre); or use \"virtual\"")
        return cls(name=d.get("name", os.path.basename(source)), tracking=tracking,
                   landmarks=landmarks, hip=hip, description=d.get("description", ""),
                   requires_static=d.get("requires_static", False), source=source)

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
        return {"format": FORMAT, "version": 1, "name": self.name,
                "description": self.description, "tracking": self.tracking,
                "landmarks": self.landmarks, "hip": self.hip,
                "requires_static": self.requires_static}

    def save(self, path):
        """Write the marker set (atomically: temporary file, then rename)."""
        from ..files import atomic_write_text

        atomic_write_text(os.fspath(path), json.dumps(self.to_dict(), indent=2) + "\n")

    # -------------------------------------------------------------- matching
    def _find(self, entry, labels, side):
        """Labels of ``labels`` matching one entry (first alternative that matches)."""
        letter = "R" if side == "right" else "L"
        plain = [plain_label(lab) for lab in labels]
        for alt in _alternatives(entry):
            pat = alt.replace("{S}", letter)
            hits = [lab for lab, p in zip(labels, plain) if fnmatch.fnmatchcase(p, pat)]
            if hits:
                return hits
        return []

    def resolve(self, labels, side="right", file=""):
        """Map the file's labels to segments and landmark roles.

        Returns
        -------
        segment_of : dict label -> segment
        landmark_of : dict role -> label (roles whose landmark is present)
        missing : list of str
            Tracking entries with no matching label.
        """
        segment_of, missing = {}, []
        for seg in SEGMENTS:
            for entry in self.tracking[seg]:
                hits = self._find(entry, labels, side)
                if not hits:
                    missing.append(" or ".join(_alternatives(entry)).replace(
                        "{S}", "R" if side == "right" else "L"))
                for lab in hits:
                    segment_of[lab] = seg
        landmark_of = {}
        for role in LANDMARK_ROLES:
            hits = self._find(self.landmarks.get(role), labels, side)
            if hits:
                landmark_of[role] = hits[0]
        return segment_of, landmark_of, missing

    def matches(self, labels, side="right"):
        """Whether every tracking entry is found among ``labels``."""
        return not self.resolve(labels, side)[2]


def preset_names():
    """Names of the shipped marker-set presets."""
    folder = resource_path("presets", "marker_sets")
    return sorted(p.name[:-5] for p in folder.iterdir() if p.name.endswith(".json"))


def find_preset(labels, side="right"):
    """The first preset whose tracking markers are all present, or None."""
    for name in preset_names():
        ms = MarkerSet.preset(name)
        if ms.matches(labels, side):
            return ms
    return None


def assign_segments(trial: Trial, marker_set: MarkerSet) -> Trial:
    """The trial with ``segment_of`` filled from the marker set.

    Raises
    ------
    TrialError
        Listing every tracking label of the marker set missing from the file.
    """
    segment_of, _, missing = marker_set.resolve(trial.labels, trial.side,
                                                trial.provenance.file)
    if missing:
        raise TrialError(trial.provenance.file, "labels",
                         f"labels of marker set '{marker_set.name}' missing from the file: "
                         f"{', '.join(missing)} (the file has {', '.join(trial.labels)})")
    from dataclasses import replace

    return replace(trial, segment_of=segment_of)


# ------------------------------------------------------------- segment building
def _unit(v):
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def segments_from_landmarks(trial: Trial, marker_set: MarkerSet):
    """Natural coordinates of thigh and shank built from landmarks, frame by frame.

    Parameters
    ----------
    trial : Trial
        Usually the static trial; it must contain the landmark markers.
    marker_set : MarkerSet

    Returns
    -------
    x : array (F, 24)
        ``[Q_thigh, Q_shank]``, NaN in frames where a landmark is missing.
    notes : list of str
        Choices made (virtual hip point, ...).
    """
    f = trial.provenance.file
    _, lm, _ = marker_set.resolve(trial.labels, trial.side, f)
    need = ["lateral_epicondyle", "medial_epicondyle", "lateral_malleolus", "medial_malleolus"]
    absent = [r for r in need if r not in lm]
    if absent:
        # Each role with the labels it looks for (alternatives, or none set).
        letter = "R" if trial.side == "right" else "L"
        alts = {r: " or ".join(_alternatives(marker_set.landmarks.get(r))).replace("{S}", letter)
                for r in absent}
        wanted = ", ".join(f"{r} ({alts[r] or 'no label set'})" for r in absent)
        raise TrialError(f, "landmarks", f"marker set '{marker_set.name}' needs the landmarks "
                         f"{wanted} to build the segments; they are not in this trial")
    LE, ME = trial.marker(lm["lateral_epicondyle"]), trial.marker(lm["medial_epicondyle"])
    LM, MM = trial.marker(lm["lateral_malleolus"]), trial.marker(lm["medial_malleolus"])
    knee, ankle = 0.5 * (LE + ME), 0.5 * (LM + MM)
    right = trial.side == "right"
    w_t = _unit(LE - ME) if right else _unit(ME - LE)  # ISB Z points to the right
    w_s = _unit(LM - MM) if right else _unit(MM - LM)
    notes = []
    if marker_set.hip.get("method") == "marker" and "hip_centre" in lm:
        hip = trial.marker(lm["hip_centre"])
        notes.append(f"thigh P: hip centre marker {lm['hip_centre']}")
    else:
        d = float(marker_set.hip.get("distance_m", 0.4))
        thigh = [lab for lab, s in marker_set.resolve(trial.labels, trial.side)[0].items()
                 if s == "thigh"]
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


def build_model_from_static(trial: Trial, marker_set: MarkerSet, align=True):
    """Calibrate the multi-body model from the trial's static trial (R2016 route).

    The static trial gives the segments (landmarks) and each tracking marker's local
    coordinates (mean over the static frames where everything is visible). Without a
    static trial, the dynamic trial's frames are used and a warning is recorded.

    Returns
    -------
    model : MultibodyModel
    x_calibration : array (n, 24)
    notes : list of str
    """
    from ..calibration import calibrate_from_static

    static = trial.static
    notes = []
    if static is None:
        if marker_set.requires_static:
            raise TrialError(trial.provenance.file, "static",
                             f"marker set '{marker_set.name}' needs a static trial with the "
                             "anatomical landmarks")
        static = trial
        notes.append("no static trial: segments built from the dynamic trial's landmarks")
    x, seg_notes = segments_from_landmarks(static, marker_set)
    notes += seg_notes
    trial = assign_segments(trial, marker_set)
    labels = [lab for lab in trial.labels if lab in trial.segment_of]
    # The static's own labels may carry other prefixes: match by plain label.
    plain_static = {plain_label(lab): j for j, lab in enumerate(static.labels)}
    missing = [lab for lab in labels if plain_label(lab) not in plain_static]
    if missing:
        raise TrialError(static.provenance.file, "labels", "tracking markers missing from the "
                         f"static trial: {', '.join(missing)}")
    m_static = static.markers[:, [plain_static[plain_label(lab)] for lab in labels]]
    ok = np.all(np.isfinite(x), axis=1) & np.all(np.isfinite(m_static), axis=(1, 2))
    if not ok.any():
        raise TrialError(static.provenance.file, "markers", "no static frame has every "
                         "landmark and tracking marker visible")
    seg_index = [0 if trial.segment_of[lab] == "thigh" else 1 for lab in labels]
    notes += _rigidity_check(trial, labels, m_static[ok], seg_index)
    model, x_cal = calibrate_from_static(x[ok], m_static[ok], labels, seg_index,
                                         side=trial.side, align=align)
    return model, x_cal, notes


def _rigidity_check(trial, labels, m_static, seg_index, tolerance_mm=10.0):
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
                         f"further apart or closer in the dynamic trial than in the static "
                         "one: check the labels, or whether the cluster moved between trials")
    return notes
