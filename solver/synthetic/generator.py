"""Realistic synthetic trials: a task's hip and knee motion, skin markers with soft
tissue artefact and noise, a static trial, and reference bone poses with
fluoroscopy-like error (R2016's setting: markers at 60 Hz, fluoroscopy at 30 Hz).

Bone frames (ISB: X anterior, Y proximal, Z to the right, both sides) are built
exactly as :func:`solver.trials.marker_sets.segments_from_landmarks` builds the
segments, so that a trial with no artefact and no noise is recovered exactly by
``build_model_from_static`` and ``solve`` with a knee model the knee obeys:

- femur: origin at the knee centre (mid-epicondyles), Z along the epicondyle
  markers (to the right), Y towards the marker set's virtual hip point (the thigh
  markers are laid out with their centroid in the femur's Y-Z plane, so the
  virtual point's direction only tilts within that plane and X = v x w is anterior);
- tibia: origin at the knee centre of the static pose; it coincides with the femur
  frame in the static (standing, full extension) pose, i.e. it is the aligned tibia
  frame of R2016 Eq 5. The natural coordinates of the shank follow the malleoli
  (tibial torsion, inclined malleolar axis), so the JCS alignment is not identity.

Knee kinematics U (METHOD Section 1 signs, degrees and mm) are those of this
aligned JCS, which is also what :func:`U_from_bone_frames` computes from the
reference poses. The true hip centre lies on the femur's Y axis; the hip angles of
the task drive the femur frame relative to a pelvis that only changes heading.
The laboratory frame is X forward, Y to the left, Z up (metres).

Every random component (layout, secondary knee motion, STA, marker noise, static
noise, reference error) draws from its own child of ``numpy.random.SeedSequence(seed)``,
so changing one option leaves the other components as they were.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field

import numpy as np
from scipy.spatial.transform import Rotation

from ..joint_models import make_model
from ..joint_models.coupling import coupled_secondary
from ..kinematics import KneeKinematics, rotation_from_zxy
from ..natural_coordinates import (
    Q_from_bone_frame,
    Q_from_proximal_frame,
    SegmentParameters,
    frame,
    local_coordinates,
)
from ..trials.marker_sets import MarkerSet
from ..trials.trial import Provenance, ReferencePoses, Trial
from .sta import (
    STA_DRIVERS,
    STA_MODES,
    STA_SPLIT,
    STAModel,
    make_sta_model,
    peak_targets_mm,
)
from .tasks import get_task

#: Marker-set options and the preset each one matches.
MARKER_SETS = {"r2016": "r2016_10_markers", "clusters": "clusters_hybrid_static"}
#: Knee models the generated knee can obey exactly ("none": realistic, all six DoFs move).
KNEE_MODELS = ("none", "spherical", "hinge", "coupling", "parallel", "elastic")
R2016_THIGH = ("TH1", "TH2", "TH3", "TH4", "LE", "ME")
R2016_SHANK = ("FH", "TT", "LM", "MM")
#: Lab axes of the ISB-like global directions (forward, up, right): lab = LAB @ isb.
LAB = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])
#: Standard deviations of the smooth variation added to the coupled secondary DoFs
#: (AA, IER deg; LM, AP, PD mm) in the realistic knee.
SECONDARY_NOISE = np.array([0.5, 1.0, 0.7, 0.5, 0.3])
ANKLE_HEIGHT = 0.08  # m, ankle centre above the floor when standing (scale 1)
#: The artefact's parts and their defaults (the full artefact; :mod:`.sta`).
STA_PART_DEFAULTS = {"sta_split": STA_SPLIT, "sta_modes": STA_MODES,
                     "sta_drivers": STA_DRIVERS}


@dataclass(frozen=True)
class GeneratorSettings:
    """Everything :func:`generate_trial` was asked for (recorded in the provenance).

    See :func:`generate_trial` for the meaning of each field.
    """

    task: str = "stair_ascent"
    seed: int = 0
    n_cycles: int = 1
    rate: float = 100.0
    side: str = "right"
    marker_set: str = "r2016"
    sta_scale: float = 1.0
    noise_mm: float = 0.5
    reference_rate: float | None = None
    reference_error: tuple = (0.5, 0.6)
    subject_scale: float = 1.0
    knee_model: str = "none"
    static_s: float = 1.0
    sta_split: float = STA_SPLIT
    sta_modes: tuple = STA_MODES
    sta_drivers: tuple = STA_DRIVERS

    def to_dict(self):
        """The settings as JSON types; the artefact's parts only when some are off (a
        full-artefact trial records what it recorded before they existed)."""
        d = asdict(self)
        d["reference_error"] = list(self.reference_error)
        for key, default in STA_PART_DEFAULTS.items():
            if d[key] == default:
                del d[key]
            elif isinstance(default, tuple):
                d[key] = list(d[key])
        return d

    def to_json(self):
        return json.dumps(self.to_dict(), sort_keys=True)


@dataclass
class Subject:
    """Generated anatomy: marker positions in their bone frames and segment geometry.

    Attributes
    ----------
    labels : tuple
        Dynamic-trial labels.
    static_labels : tuple
        Static-trial labels (adds the landmarks of cluster marker sets).
    local : dict label -> (segment index, xyz in the bone frame, m)
    femur_length : float
        Hip centre to knee centre (m).
    kinematics : KneeKinematics
        Segment parameters of the landmark-built segments, with the JCS alignment.
    hip_lateral : float
        Lateral offset of the hip centre from the midline (m).
    """

    labels: tuple
    static_labels: tuple
    local: dict
    femur_length: float
    kinematics: KneeKinematics
    hip_lateral: float


@dataclass
class GeneratedTrial:
    """A synthetic trial and its ground truth.

    Attributes
    ----------
    trial : Trial
        Markers (m), labels, time, ``segment_of``, side, reference poses with error,
        the static trial (``trial.static``), events, provenance (format "synthetic").
    static : Trial
        Standing at full extension, no STA, every marker including the landmarks.
    x_true, U_true : arrays (F, 24), (F, 6)
        True natural coordinates and knee kinematics at the marker time stamps.
    x_static : array (1, 24)
        True natural coordinates of the static pose.
    true_poses : ReferencePoses
        True bone frames at the marker time stamps.
    reference_true : ReferencePoses
        True bone frames at the reference time stamps (the reference before error).
    U_reference_true : array (Fr, 6)
        True knee kinematics at the reference time stamps.
    sta : array (F, m, 3)
        Artefact applied to each marker, in its bone frame (m), ``trial.labels`` order.
    flexion, hip_angles : arrays (F,), (F, 3)
        Knee flexion and hip angles (deg, flexion/adduction/internal rotation positive).
    subject : Subject
    sta_model : STAModel
    marker_set : MarkerSet
    settings : GeneratorSettings
    """

    trial: Trial
    static: Trial
    x_true: np.ndarray
    U_true: np.ndarray
    x_static: np.ndarray
    true_poses: ReferencePoses
    reference_true: ReferencePoses
    U_reference_true: np.ndarray
    sta: np.ndarray
    flexion: np.ndarray
    hip_angles: np.ndarray
    subject: Subject
    sta_model: STAModel
    marker_set: MarkerSet
    settings: GeneratorSettings
    notes: list = field(default_factory=list)

    @property
    def kinematics(self):
        """The true knee kinematics definition (segments and JCS alignment)."""
        return self.subject.kinematics

    def sta_peak_mm(self):
        """Peak artefact displacement of each marker (mm), ``{label: mm}``."""
        peak = np.linalg.norm(self.sta, axis=2).max(axis=0) * 1000.0
        return dict(zip(self.trial.labels, peak.tolist()))

    def reference_U(self):
        """Knee kinematics (Fr, 6) of the reference poses (with their error)."""
        r = self.trial.reference
        return U_from_bone_frames(r.rotation["thigh"], r.origin["thigh"],
                                  r.rotation["shank"], r.origin["shank"], self.settings.side)


# ---------------------------------------------------------------------- helpers
def U_from_bone_frames(rot_thigh, org_thigh, rot_shank, org_shank, side="right"):
    """Knee kinematics (deg, mm) from femur and tibia bone frames (METHOD Section 4).

    The frames are used as they are (no alignment): the generator's tibia frame
    already coincides with the femur frame in the static pose.

    Parameters
    ----------
    rot_thigh, rot_shank : array (..., 3, 3)
    org_thigh, org_shank : array (..., 3)
        Frame origins (m): femur at the knee centre, tibia at its knee point.
    side : {"right", "left"}

    Returns
    -------
    U : array (..., 6)
    """
    L = 0.4  # any length: the frames of right-angled segments do not depend on it
    Qt = Q_from_bone_frame(rot_thigh, org_thigh, [0.0, L, 0.0], [0.0, 0.0, 0.0])
    Qs = Q_from_bone_frame(rot_shank, org_shank, [0.0, 0.0, 0.0], [0.0, -L, 0.0])
    kin = KneeKinematics(SegmentParameters(L), SegmentParameters(L), side)
    return kin.U(np.concatenate([Qt, Qs], axis=-1))


def _unit(v):
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def _smooth_noise(rng, sd, n_terms=6, band=(0.3, 2.5)):
    """A smooth random function of time (sum of sinusoids) per column, of given sd."""
    sd = np.asarray(sd, float)
    f = rng.uniform(*band, (n_terms, len(sd)))
    ph = rng.uniform(0.0, 2 * np.pi, (n_terms, len(sd)))
    a = rng.normal(size=(n_terms, len(sd)))
    a *= sd / np.sqrt(np.sum(a**2, axis=0) / 2.0)  # sd of a sum of sinusoids

    def fn(t):
        t = np.asarray(t, float)[..., None, None]
        return np.sum(a * np.sin(2 * np.pi * f * t + ph), axis=-2)

    return fn


# ---------------------------------------------------------------------- anatomy
def _layout(marker_set, side, scale, rng):
    """Marker positions in the bone frames (m), right-knee layout mirrored for a left one.

    Returns ``(labels, static_labels, local)`` with ``local[label] = (segment, xyz)``.
    """
    j = lambda sd, n=3: rng.normal(0.0, sd, n)  # noqa: E731  (seeded jitter, m)
    half_e = 0.5 * 0.100 * scale * (1.0 + 0.03 * rng.normal())  # epicondyle markers
    LE, ME = np.array([0.0, 0.0, half_e]), np.array([0.0, 0.0, -half_e])
    # Tibia frame = femur frame at full extension: ankle centre below the knee centre,
    # malleolar axis turned by tibial torsion (external) and inclined (lateral lower).
    shank_len = rng.uniform(0.40, 0.43) * scale
    ankle = np.array([-0.005 * scale + j(0.003, 1)[0], -shank_len, j(0.005, 1)[0]])
    tors, incl = np.deg2rad(rng.uniform(15.0, 25.0)), np.deg2rad(rng.uniform(5.0, 10.0))
    axis = np.array([-np.sin(tors) * np.cos(incl), -np.sin(incl), np.cos(tors) * np.cos(incl)])
    half_m = 0.5 * 0.070 * scale * (1.0 + 0.03 * rng.normal())
    LM, MM = ankle + half_m * axis, ankle - half_m * axis
    if marker_set == "r2016":
        th = scale * np.array([[0.035, 0.26, 0.080], [-0.035, 0.26, 0.080],
                               [0.035, 0.14, 0.072], [-0.035, 0.14, 0.072]]) + j(0.004, (4, 3))
        th[:, 0] -= th[:, 0].mean()  # thigh-marker centroid in the femur's Y-Z plane
        FH = scale * np.array([-0.015, -0.045, 0.045]) + j(0.003)
        TT = scale * np.array([0.045, -0.070, 0.005]) + j(0.003)
        local = {**{f"TH{k + 1}": (0, th[k]) for k in range(4)}, "LE": (0, LE), "ME": (0, ME),
                 "FH": (1, FH), "TT": (1, TT), "LM": (1, LM), "MM": (1, MM)}
        labels = R2016_THIGH + R2016_SHANK
        static_labels = labels
    elif marker_set == "clusters":
        S = "R" if side == "right" else "L"
        # Rigid plates on short wands (not coplanar): lateral thigh, anterolateral shank.
        tc = scale * np.array([[0.04, 0.24, 0.085], [-0.04, 0.24, 0.085],
                               [0.04, 0.16, 0.085], [-0.04, 0.16, 0.100]]) + j(0.002, (4, 3))
        tc[:, 0] -= tc[:, 0].mean()
        sc = scale * np.array([[0.05, -0.16, 0.050], [-0.01, -0.16, 0.060],
                               [0.05, -0.24, 0.045], [-0.01, -0.24, 0.070]]) + j(0.002, (4, 3))
        local = {**{f"{S}_THIGH_{k + 1}": (0, tc[k]) for k in range(4)},
                 **{f"{S}_SHANK_{k + 1}": (1, sc[k]) for k in range(4)},
                 f"{S}_KNEE_LAT": (0, LE), f"{S}_KNEE_MED": (0, ME),
                 f"{S}_ANKLE_LAT": (1, LM), f"{S}_ANKLE_MED": (1, MM)}
        labels = tuple(list(local)[:8])
        static_labels = tuple(local)
    else:
        raise ValueError(f"unknown marker set {marker_set!r}; expected one of "
                         f"{', '.join(MARKER_SETS)}")
    if side == "left":  # mirror: negate z (ISB frames keep Z to the right)
        local = {k: (s, p * np.array([1.0, 1.0, -1.0])) for k, (s, p) in local.items()}
    return labels, static_labels, local


def _segments(local, landmark_of, thigh_labels, distance, side):
    """Segment parameters and JCS alignment of the landmark-built segments.

    The same construction as ``segments_from_landmarks``, done once in the bone frames.
    """
    pos = {k: p for k, (_, p) in local.items()}
    LE, ME = pos[landmark_of["lateral_epicondyle"]], pos[landmark_of["medial_epicondyle"]]
    LM, MM = pos[landmark_of["lateral_malleolus"]], pos[landmark_of["medial_malleolus"]]
    right = side == "right"
    knee, ankle = 0.5 * (LE + ME), 0.5 * (LM + MM)
    w_t = _unit(LE - ME) if right else _unit(ME - LE)
    w_s = _unit(LM - MM) if right else _unit(MM - LM)
    centroid = np.mean([pos[k] for k in thigh_labels], axis=0)
    hip = knee + distance * _unit(centroid - knee)
    Q = []
    for P, D, w in ((hip, knee, w_t), (knee, ankle, w_s)):
        Q.append(np.concatenate([_unit(np.cross(P - D, w)), P, D, w]))
    thigh, shank = SegmentParameters.from_Q(Q[0]), SegmentParameters.from_Q(Q[1])
    # The shank's landmark frame seen in the tibia bone frame; the alignment A of
    # R2016 Eq 5 maps it back onto the bone frame (= femur frame at static).
    C, _ = frame(Q[1], shank)
    return thigh, shank, C.T


def _make_subject(s: GeneratorSettings, ms: MarkerSet, rng):
    labels, static_labels, local = _layout(s.marker_set, s.side, s.subject_scale, rng)
    femur_length = rng.uniform(0.40, 0.43) * s.subject_scale
    seg_of, lm, _ = ms.resolve(static_labels, s.side)
    thigh_labels = [k for k, v in seg_of.items() if v == "thigh"]
    thigh, shank, A = _segments(local, lm, thigh_labels, float(ms.hip.get("distance_m", 0.4)),
                                   s.side)
    kin = KneeKinematics(thigh, shank, s.side, A)
    return Subject(labels, static_labels, local, femur_length, kin, 0.09 * s.subject_scale)


# ---------------------------------------------------------------------- motion
def _secondary(s, theta1, t, noise_fn, gains, kin, Q_thigh, x_static):
    """The five secondary DoFs [AA, IER, LM, AP, PD] obeying ``s.knee_model``."""
    U = np.zeros(theta1.shape + (6,))
    U[..., 0] = theta1
    code = s.knee_model
    if code in ("none", "spherical"):
        U[..., 1:] = gains * coupled_secondary(theta1) + noise_fn(t)
        if code == "spherical":
            U[..., 3:] = 0.0
    elif code == "hinge":
        pass  # adduction and rotation stay at their static (zero) values
    elif code == "coupling":
        U[..., 1:] = coupled_secondary(theta1)
    elif code == "elastic":
        U[..., 1:] = make_model("elastic").U0[0, 1:]
    elif code == "parallel":
        from .poses import _closure

        hard = make_model("parallel").calibrate(kin, x_static)
        rows = hard.bilinear_rows(kin)

        def rows_fn(x):
            X = x.reshape(x.shape[:-1] + (8, 3))
            return np.sum((rows.alpha @ X) * (rows.delta @ X), -1) - rows.target

        U[..., 1:] = hard.path(theta1)
        U = _closure(kin, Q_thigh, theta1, U, rows_fn, iterations=50)
    else:
        raise ValueError(f"unknown knee model {code!r}; expected one of {', '.join(KNEE_MODELS)}")
    return U


def _thigh_pose(s, subj, task, t):
    """Femur rotation (lab) and knee-centre position (lab, m) at times t (and the angles)."""
    phase = np.asarray(t, float) / task.cycle_s
    flexion, hip = task.angles(phase)
    fwd, up, yaw = task.hip_path(phase)
    sign = 1.0 if s.side == "right" else -1.0
    kin = subj.kinematics
    height = subj.femur_length + kin.shank.length + ANKLE_HEIGHT * s.subject_scale
    z = np.zeros_like(phase)
    R_pelvis = rotation_from_zxy(np.stack([z, z, np.deg2rad(yaw)], -1))  # heading about up
    R_hip = rotation_from_zxy(np.deg2rad(np.stack([hip[..., 0], sign * hip[..., 1],
                                                   sign * hip[..., 2]], -1)))
    R_isb = R_pelvis @ R_hip
    H = np.stack([fwd * s.subject_scale, height + up * s.subject_scale,
                  sign * subj.hip_lateral + z], -1)
    knee = H - R_isb[..., :, 1] * subj.femur_length
    return LAB @ R_isb, knee @ LAB.T, flexion, hip


def _truth_at(s, subj, task, t, noise_fn, gains, x_static):
    """True natural coordinates, U, flexion and hip angles at times t."""
    kin = subj.kinematics
    R_f, knee, flexion, hip = _thigh_pose(s, subj, task, t)
    Q_thigh = Q_from_proximal_frame(R_f, knee, kin.thigh)
    U = _secondary(s, -flexion, np.asarray(t, float), noise_fn, gains, kin, Q_thigh, x_static)
    x = kin.x_from_U(Q_thigh, U)
    return x, kin.U(x), flexion, hip


def _poses(kin, x, time, source):
    """Bone frames (femur frame, aligned tibia frame) of poses x as ReferencePoses."""
    Rf, of = kin.femur_frame(x)
    Rt, ot = kin.tibia_frame(x)
    return ReferencePoses(np.asarray(time, float), {"thigh": Rf, "shank": Rt},
                          {"thigh": of, "shank": ot}, source=source)


def _global_markers(kin, x, subj, labels, displacement=None):
    """Marker positions (F, m, 3) from poses x, bone-frame positions (+ displacement)."""
    frames = (kin.femur_frame(x), kin.tibia_frame(x))
    out = np.empty(x.shape[:-1] + (len(labels), 3))
    for j, lab in enumerate(labels):
        seg, p = subj.local[lab]
        R, o = frames[seg]
        loc = p if displacement is None else p + displacement[..., j, :]
        out[..., j, :] = np.einsum("...ij,...j->...i", R, np.broadcast_to(loc, o.shape)) + o
    return out


# ---------------------------------------------------------------------- public
#: Most frames of any generated trial (an hour at 100 Hz is 360,000).
MAX_FRAMES = 1_000_000


def _checked(seed, n_cycles, rate, sta_scale, noise_mm, reference_rate, reference_error,
             subject_scale, static_s, sta_split=STA_SPLIT, sta_modes=STA_MODES,
             sta_drivers=STA_DRIVERS):
    """The numeric generator settings and the artefact's parts, type- and range-checked
    (ValueError naming the first bad one). The bounds keep every array bounded and the
    subject human; modes and drivers come back as tuples in their canonical order."""
    from ..schema import Choice, Int, Invalid, ListOf, Nullable, Real, Tuple, short

    rules = (("seed", Int(0, 2**32 - 1)), ("n_cycles", Int(1, 1000)),
             ("rate", Real(0.0, 10_000.0, lo_open=True, unit="Hz")),
             ("sta_scale", Real(0.0, 10.0)), ("noise_mm", Real(0.0, 100.0, unit="mm")),
             ("reference_rate", Nullable(Real(0.0, 10_000.0, lo_open=True, unit="Hz"))),
             ("reference_error", Tuple(Real(0.0, 100.0), Real(0.0, 90.0),
                                       what="(mm in [0, 100], deg in [0, 90])")),
             ("subject_scale", Real(0.3, 3.0)),
             ("static_s", Real(0.0, 600.0, lo_open=True, unit="s")),
             ("sta_split", Real(0.0, 1.0)),
             ("sta_modes", ListOf(Choice(*STA_MODES), 0, len(STA_MODES), unique=True)),
             ("sta_drivers", ListOf(Choice(*STA_DRIVERS), 0, len(STA_DRIVERS), unique=True)))
    values = (seed, n_cycles, rate, sta_scale, noise_mm, reference_rate, reference_error,
              subject_scale, static_s, sta_split, sta_modes, sta_drivers)
    out = []
    for (name, rule), v in zip(rules, values):
        try:
            out.append(rule(v))
        except Invalid:
            raise ValueError(f"synthetic trial: {name}: expected {rule.expected}, got "
                             f"{short(v)}") from None
    out[6] = tuple(out[6])
    out[10] = tuple(m for m in STA_MODES if m in out[10])
    out[11] = tuple(d for d in STA_DRIVERS if d in out[11])
    return out


def generate_trial(task="stair_ascent", seed=0, n_cycles=1, rate=100.0, side="right",
                   marker_set="r2016", sta_scale=1.0, noise_mm=0.5, reference_rate=None,
                   reference_error=(0.5, 0.6), subject_scale=1.0, knee_model="none",
                   static_s=1.0, sta_split=STA_SPLIT, sta_modes=STA_MODES,
                   sta_drivers=STA_DRIVERS):
    """Generate a deterministic synthetic trial with its ground truth.

    Parameters
    ----------
    task : str
        One of :data:`solver.synthetic.tasks.TASKS`: "stair_ascent", "step_up",
        "walking", "hopping", "cutting", "running", "sit_to_stand".
    seed : int
        Same seed and settings, identical arrays.
    n_cycles : int
        Cycles of the task (each template is periodic).
    rate : float
        Marker sampling rate (Hz).
    side : {"right", "left"}
    marker_set : {"r2016", "clusters"}
        R2016's 10 skin markers (TH1-TH4, LE, ME on the thigh; FH, TT, LM, MM on the
        shank; preset ``r2016_10_markers``) or rigid 4-marker clusters with the
        epicondyles and malleoli only in the static trial (preset
        ``clusters_hybrid_static``).
    sta_scale : float
        Multiplies the soft tissue artefact (0: none). At 1, peaks are about 25-30 mm
        on the thigh (largest near the knee) and 10-15 mm on the shank.
    noise_mm : float
        Standard deviation of white noise on every marker coordinate (dynamic and
        static trials).
    reference_rate : float, optional
        Sampling rate of the reference poses (Hz); default: the marker rate.
    reference_error : (mm, deg)
        Standard deviations of the reference's random error per frame: each
        coordinate of each bone origin (mm) and each component of a rotation vector
        applied to each bone frame (deg). Fluoroscopy-like default (0.5 mm, 0.6 deg).
    subject_scale : float
        Scales the anatomy (thigh and shank lengths drawn in 0.40-0.43 m, marker
        layout, hip height and the task's hip path).
    knee_model : str
        "none": realistic knee, secondary DoFs coupled to flexion (Walker 1988
        curves times seeded gains 0.7-1.0) plus a smooth random variation
        (:data:`SECONDARY_NOISE`); "spherical": the same rotations, no displacement;
        "hinge": flexion only; "coupling": exactly Walker's curves; "parallel": the
        R2016 mechanism calibrated in the static pose; "elastic": secondary DoFs at
        the elastic model's U0. With STA and noise off, MKO with that model recovers
        the truth exactly.
    static_s : float
        Duration of the static trial (s).
    sta_split : float
        The thigh's share of the artefact in [0, 1]: 0.5 both segments' full artefact,
        0 the shank's only, 1 the thigh's only (:func:`.sta.split_factors`).
    sta_modes : sequence of str
        The artefact's modes kept, some of "translation", "rotation", "deformation"
        (:data:`.sta.STA_MODES`; default all).
    sta_drivers : sequence of str
        What drives the artefact, some of "hip" (the hip angles) and "knee" (knee
        flexion: the knee-angle-driven artefact) (default both). A part switched off is
        removed from the same artefact (same seed, same per-marker scales); see
        :mod:`.sta`.

    Returns
    -------
    GeneratedTrial
    """
    seed, n_cycles, rate, sta_scale, noise_mm, reference_rate, reference_error, \
        subject_scale, static_s, sta_split, sta_modes, sta_drivers = _checked(
            seed, n_cycles, rate, sta_scale, noise_mm, reference_rate, reference_error,
            subject_scale, static_s, sta_split, sta_modes, sta_drivers)
    s = GeneratorSettings(task, seed, n_cycles, rate, side, marker_set, sta_scale, noise_mm,
                          reference_rate, reference_error, subject_scale, knee_model, static_s,
                          sta_split, sta_modes, sta_drivers)
    if side not in ("right", "left"):
        raise ValueError(f"side must be 'right' or 'left', got {side!r}")
    if marker_set not in MARKER_SETS:
        raise ValueError(f"unknown marker set {marker_set!r}; expected one of "
                         f"{', '.join(MARKER_SETS)}")
    if knee_model not in KNEE_MODELS:
        raise ValueError(f"unknown knee model {knee_model!r}; expected one of "
                         f"{', '.join(KNEE_MODELS)}")
    tk = get_task(task)
    for what, n in (("marker frames", n_cycles * tk.cycle_s * rate),
                    ("reference frames", n_cycles * tk.cycle_s * (reference_rate or rate)),
                    ("static frames", static_s * rate)):
        if n > MAX_FRAMES:
            raise ValueError(f"synthetic trial: {n:,.0f} {what} asked; at most {MAX_FRAMES:,} "
                             "(fewer cycles, a lower rate or a shorter static trial)")
    ms = MarkerSet.preset(MARKER_SETS[marker_set])
    rng_layout, rng_knee, rng_sta, rng_noise, rng_static, rng_ref = (
        np.random.default_rng(c) for c in np.random.SeedSequence(int(seed)).spawn(6))

    subj = _make_subject(s, ms, rng_layout)
    kin = subj.kinematics
    gains = rng_knee.uniform(0.7, 1.0, 5)
    noise_fn = _smooth_noise(rng_knee, SECONDARY_NOISE)

    # Static: standing upright at the origin, hip angles and U zero (full extension).
    height = subj.femur_length + kin.shank.length + ANKLE_HEIGHT * s.subject_scale
    sign = 1.0 if side == "right" else -1.0
    knee0 = LAB @ np.array([0.0, height - subj.femur_length, sign * subj.hip_lateral])
    x_static = kin.x_from_U(Q_from_proximal_frame(LAB[None], knee0[None], kin.thigh),
                            np.zeros((1, 6)))

    # Dynamic trial at the marker times, and the truth at the reference times.
    n = int(round(n_cycles * tk.cycle_s * rate)) + 1
    time = np.arange(n) / rate
    x_true, U_true, flexion, hip = _truth_at(s, subj, tk, time, noise_fn, gains, x_static)
    ref_rate = rate if reference_rate is None else float(reference_rate)
    t_ref = np.arange(int(np.floor(time[-1] * ref_rate + 1e-9)) + 1) / ref_rate
    x_ref, U_ref, _, _ = _truth_at(s, subj, tk, t_ref, noise_fn, gains, x_static)

    labels = subj.labels
    seg = np.array([subj.local[k][0] for k in labels])
    local = np.array([subj.local[k][1] for k in labels])
    drivers = np.concatenate([hip, flexion[:, None]], axis=1)
    targets = peak_targets_mm(local, seg, rng_sta, s.sta_scale)
    if marker_set == "clusters":
        targets = np.where(seg == 0, 26.0, 12.0) * s.sta_scale
    sta_model = make_sta_model(local, seg, drivers, rng_sta, targets,
                               rigid_clusters=marker_set == "clusters").restricted(
        local, seg, sta_modes, sta_drivers, sta_split)
    sta = sta_model.displacement(drivers, local)
    markers = _global_markers(kin, x_true, subj, labels, sta)
    markers = markers + rng_noise.normal(0.0, noise_mm / 1000.0, markers.shape)

    n_static = max(int(round(static_s * rate)), 2)
    xs = np.repeat(x_static, n_static, axis=0)
    static_markers = _global_markers(kin, xs, subj, subj.static_labels)
    static_markers = static_markers + rng_static.normal(0.0, noise_mm / 1000.0,
                                                        static_markers.shape)

    # Reference: true bone frames with fluoroscopy-like random error per frame.
    ref_true = _poses(kin, x_ref, t_ref, "synthetic truth")
    e_mm, e_deg = s.reference_error
    rot, org = {}, {}
    for name in ("thigh", "shank"):
        dR = Rotation.from_rotvec(rng_ref.normal(0.0, np.deg2rad(e_deg),
                                                 (len(t_ref), 3))).as_matrix()
        rot[name] = ref_true.rotation[name] @ dR  # error about the bone's own axes
        org[name] = ref_true.origin[name] + rng_ref.normal(0.0, e_mm / 1000.0,
                                                           (len(t_ref), 3))
    source = (f"synthetic fluoroscopy-like reference ({e_mm:g} mm, {e_deg:g} deg random "
              f"error per frame, {ref_rate:g} Hz)")
    reference = ReferencePoses(t_ref, rot, org, source=source)

    seg_dyn = ms.resolve(labels, side)[0]
    seg_static = ms.resolve(subj.static_labels, side)[0]
    settings_text = f"synthetic generator settings: {s.to_json()}"

    def prov(kind):
        return Provenance(file=f"synthetic:{task}:{kind}", format="synthetic",
                          lab="KneeMKO synthetic generator", task=tk.label,
                          reference_source=source if kind == "dynamic" else "",
                          units="metres (generated)", conditioning=[settings_text])

    static = Trial(static_markers, subj.static_labels, np.arange(n_static) / rate,
                   segment_of=seg_static, side=side, provenance=prov("static"))
    side_word = "Right" if side == "right" else "Left"
    events = sorted(((f"{side_word} {lab}", (k + ph) * tk.cycle_s)
                     for k in range(n_cycles + 1) for lab, ph in tk.events
                     if (k + ph) * tk.cycle_s <= time[-1] + 1e-9), key=lambda e: e[1])
    trial = Trial(markers, labels, time, segment_of=seg_dyn, side=side, reference=reference,
                  static=static, events=events, provenance=prov("dynamic"))
    notes = [f"task {tk.label}: flexion {flexion.min():.1f} to {flexion.max():.1f} deg "
             f"(literature {tk.literature_flexion[0]:g}-{tk.literature_flexion[1]:g} deg; "
             f"{tk.source})"]
    return GeneratedTrial(trial, static, x_true, U_true, x_static,
                          _poses(kin, x_true, time, "synthetic truth"), ref_true, U_ref, sta,
                          flexion, hip, subj, sta_model, ms, s, notes)


def true_marker_locals(gt: GeneratedTrial, labels=None):
    """Interpolation coefficients n of markers in the true static segments (m, 3)."""
    labels = gt.trial.labels if labels is None else labels
    markers = _global_markers(gt.kinematics, gt.x_static, gt.subject, labels)[0]
    seg = [gt.subject.local[k][0] for k in labels]
    return np.array([local_coordinates(gt.x_static[0, 12 * s:12 * s + 12], m)
                     for s, m in zip(seg, markers)])
