"""The multi-body model of a trial with reference bone poses and no static trial
(METHOD Section 10; R2017 on the ISB STA samples).

The segments follow each lab's bone (anatomical) frames: u = X and w = Z of the
bone frame, v = P - D. The points are

- knee centre (thigh D = shank P): by default ("auto", :func:`resolve_knee_centre`)
  the *anatomical* centre, mid-epicondyles (LE, ME landmarks), where the file has
  them; otherwise the *functional* centre, the point fixed in both bone frames that
  best explains the reference motion (linear least squares,
  :func:`functional_knee_centre`), with a note saying so (METHOD Section 10);
- thigh P: a hip centre landmark when the file has one, otherwise a virtual point
  ``hip_offset`` up the thigh's +Y from the knee centre;
- shank D: mid-malleoli (LM, MM landmarks) when present, otherwise a virtual point
  ``ankle_offset`` down the shank's -Y from the knee centre.

Skin-marker local coordinates are each marker's mean over the trial in its bone
frame (:func:`solver.calibration.calibrate_from_reference`), and the reference
natural coordinates are built with exactly the same points and frames, so the
reference U and the MKO estimates are comparable.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..calibration import calibrate_from_reference
from ..kinematics import nearest_rotation
from ..model import MultibodyModel
from ..natural_coordinates import Q_from_bone_frame, frame, proximal_frame
from .trial import Trial, TrialError, interpolate_to

#: A functional knee centre farther than this from the mid-epicondyles is warned: half
#: an adult knee's epicondylar width is 40-50 mm, so beyond it the centre lies outside
#: the condyles. Functional and anatomical centres differ by 17-30 mm on the NTU
#: samples (measured), within the spread the literature reports.
MAX_CENTRE_OFFSET_MM = 40.0
#: Study values of ``model_building.knee_centre``: "auto" resolves to one of the next two.
KNEE_CENTRE_METHODS = ("auto", "anatomical", "functional", "epicondyles")
#: Older names kept working.
KNEE_CENTRE_ALIASES = {"epicondyles": "anatomical"}
#: What "auto" prefers (METHOD Section 10, revised).
DEFAULT_KNEE_CENTRE = "auto"

#: Landmark names accepted for each role (first found wins), as the labs spell them.
LANDMARK_ALIASES = {
    "hip_centre": ("HJC", "HC", "FH", "hip_centre", "HipCentre", "FHC"),
    "lateral_epicondyle": ("LE", "LFE", "LEC", "FLE"),
    "medial_epicondyle": ("ME", "MFE", "MEC", "FME"),
    "lateral_malleolus": ("LM", "LMAL", "FAL"),
    "medial_malleolus": ("MM", "MMAL", "TAM"),
}

#: A functional centre is reported as ill-posed below this eigenvalue ratio of the
#: normal matrix (pure single-axis rotation leaves a whole line of solutions).
_RANK_RATIO = 1e-10


@dataclass
class KneeCentreFit:
    """Result of :func:`functional_knee_centre`.

    Attributes
    ----------
    thigh, shank : array (3,)
        The centre in each bone frame (m).
    residual_mm : float
        RMS over frames of ``|R_t c_t + t_t - R_s c_s - t_s|`` (mm).
    residual_per_frame_mm : array (F,)
        NaN where a pose is unknown.
    eigenvalues : array (6,)
        Of the normal matrix, ascending (m^0: sums of rotation products).
    weak_direction_thigh : array (3,)
        Thigh-frame direction along which the centre is least well determined
        (the near-hinge axis for knee motion).
    slide_mm : float
        How far the centre can move along that direction (in the thigh) for the
        RMS residual to grow by 0.1 mm: the uncertainty of the functional centre
        along the flexion axis.
    rank_deficient : bool
        True when the motion has too little rotation to fix the point; the centre
        is then the minimum-norm solution (closest to both frame origins).
    n_frames : int
        Frames used.
    """

    thigh: np.ndarray
    shank: np.ndarray
    residual_mm: float
    residual_per_frame_mm: np.ndarray
    eigenvalues: np.ndarray
    weak_direction_thigh: np.ndarray
    slide_mm: float
    rank_deficient: bool
    n_frames: int


def functional_knee_centre(R_thigh, t_thigh, R_shank, t_shank):
    """The point fixed in both bone frames that best explains their relative motion.

    Minimises ``sum_f |R_t c_t + t_t - R_s c_s - t_s|^2`` over ``(c_t, c_s)`` (six
    unknowns) by the normal equations, summed over frames at once. The solution is
    unique when the relative motion contains rotations about two non-parallel axes;
    knee motion is dominated by flexion, so the centre is much less well determined
    along the flexion axis than across it (``slide_mm`` says how much).

    Parameters
    ----------
    R_thigh, R_shank : array (F, 3, 3)
        Bone rotations (bone frame to global); frames with NaN are skipped.
    t_thigh, t_shank : array (F, 3)
        Bone frame origins (m).

    Returns
    -------
    KneeCentreFit
    """
    Rt, Rs = np.asarray(R_thigh, float), np.asarray(R_shank, float)
    tt, ts = np.asarray(t_thigh, float), np.asarray(t_shank, float)
    ok = (np.all(np.isfinite(Rt), axis=(1, 2)) & np.all(np.isfinite(Rs), axis=(1, 2))
          & np.all(np.isfinite(tt), axis=1) & np.all(np.isfinite(ts), axis=1))
    n = int(ok.sum())
    if n < 2:
        raise ValueError(f"a functional knee centre needs at least two frames where both "
                         f"bone poses are known; got {n}")
    # Per frame A c = b with A = [R_t, -R_s] (3x6), b = t_s - t_t.
    A = np.concatenate([Rt[ok], -Rs[ok]], axis=2)
    b = ts[ok] - tt[ok]
    N = np.einsum("fij,fik->jk", A, A)
    rhs = np.einsum("fij,fi->j", A, b)
    lam, V = np.linalg.eigh(N)
    rank_deficient = bool(lam[0] <= _RANK_RATIO * lam[-1])
    if rank_deficient:
        # Pure single-axis motion: a line of solutions; take the minimum-norm one.
        c = np.linalg.lstsq(N, rhs, rcond=1e-8)[0]
    else:
        c = np.linalg.solve(N, rhs)
    e = np.full(len(Rt), np.nan)
    e[ok] = np.linalg.norm(np.einsum("fij,j->fi", A, c) - b, axis=1)
    rms = float(np.sqrt(np.mean(e[ok] ** 2)))
    # Sliding the 6-vector by d along the weakest eigenvector adds lam0 d^2 to the sum of
    # squares; the RMS grows by 0.1 mm when that addition is n ((r + 0.1)^2 - r^2).
    weak = V[:, 0]
    weak = weak * np.sign(weak[np.argmax(np.abs(weak))])  # eigenvector sign is arbitrary
    d_sse = n * ((rms + 1e-4) ** 2 - rms**2)
    d = np.sqrt(d_sse / max(lam[0], 1e-300))
    weak_t = weak[:3] / max(np.linalg.norm(weak[:3]), 1e-300)
    slide = float(d * np.linalg.norm(weak[:3]) * 1e3)
    return KneeCentreFit(c[:3], c[3:], rms * 1e3, e * 1e3, lam, weak_t, slide,
                         rank_deficient, n)


@dataclass
class ReferenceModel:
    """The model of a reference-pose trial and its reference kinematics.

    Attributes
    ----------
    model : MultibodyModel
        Segments, marker local coordinates and knee kinematics (no JCS alignment:
        the labs' bone frames are used as they are).
    x_reference : array (Fr, 24)
        Reference natural coordinates at the reference time stamps (NaN where a pose
        is unknown).
    x_calibration : array (1, 24)
        Trial-mean relative pose (thigh at identity), for the joint models'
        ``calibrate(kinematics, x_calibration)``.
    time : array (Fr,)
        Reference time stamps (s).
    markers : array (Fr, m, 3)
        The model's skin markers (``model.marker_names`` order) at the reference time
        stamps: what MKO is run on to compare with the reference.
    knee_centre_local : dict segment -> array (3,)
        Knee centre in each bone frame (m).
    knee_centre_residual_mm : float
        RMS distance between the thigh's and the shank's knee points over the
        reference frames (mm): how far the reference motion is from a spherical joint
        at that point.
    knee_centre_method : {"anatomical", "functional"}
        The method used (``"auto"`` and the alias resolved).
    points : dict segment -> (P_local, D_local)
        The points used (m, bone frames).
    knee_fit : KneeCentreFit or None
        The functional fit (also computed with the anatomical method, for comparison,
        when possible).
    notes : list of str
        What was done and assumed, for reports.
    """

    model: MultibodyModel
    x_reference: np.ndarray
    x_calibration: np.ndarray
    time: np.ndarray
    markers: np.ndarray
    knee_centre_local: dict
    knee_centre_residual_mm: float
    knee_centre_method: str
    points: dict
    knee_fit: KneeCentreFit | None = None
    notes: list = field(default_factory=list)

    @property
    def U_reference(self):
        """Reference knee kinematics (Fr, 6), degrees and mm, clinical signs."""
        return self.model.kinematics.U(self.x_reference)


def _landmark(trial, segment, role):
    """Bone-frame coordinates (m) of a landmark of ``segment`` playing ``role``, or None."""
    for alias in LANDMARK_ALIASES[role]:
        for key in (alias, f"{segment}_{alias}"):
            entry = trial.landmarks.get(key)
            if entry is not None and entry[0] == segment:
                xyz = np.asarray(entry[1], dtype=float)
                if xyz.shape == (3,) and np.all(np.isfinite(xyz)):
                    return key, xyz
    return None


def resolve_knee_centre(trial: Trial, requested=DEFAULT_KNEE_CENTRE):
    """The knee-centre method a trial gets, and why (METHOD Section 10).

    Parameters
    ----------
    trial : Trial
    requested : {"auto", "anatomical", "functional", "epicondyles"}
        "auto": anatomical where the thigh has both epicondyle landmarks (LE and ME,
        or an alias of :data:`LANDMARK_ALIASES`), functional otherwise;
        "epicondyles" is an alias of "anatomical".

    Returns
    -------
    method : {"anatomical", "functional"}
    note : str or None
        Set when "auto" fell back to the functional centre: what was used and why,
        for the results and reports.

    Raises
    ------
    ValueError
        ``requested`` is not a method (a study's settings are checked before this).
    TrialError
        "anatomical" asked for and the file has no LE and ME.
    """
    if requested not in KNEE_CENTRE_METHODS:
        raise ValueError(f"knee_centre must be one of {KNEE_CENTRE_METHODS}, "
                         f"got {requested!r}")
    method = KNEE_CENTRE_ALIASES.get(requested, requested)
    have = (_landmark(trial, "thigh", "lateral_epicondyle") is not None
            and _landmark(trial, "thigh", "medial_epicondyle") is not None)
    if method == "anatomical" and not have:
        raise TrialError(trial.provenance.file, "landmarks",
                         f"knee_centre={requested!r} needs the LE and ME thigh landmarks; this "
                         f"file has {', '.join(trial.landmarks) or 'none'} (use 'functional' "
                         "or 'auto')")
    if method != "auto":
        return method, None
    if have:
        return "anatomical", None
    return "functional", ("knee centre: functional (fitted to the reference poses), because "
                          "the file has no LE and ME thigh landmarks for the anatomical centre; "
                          "a centre fitted to the reference flatters the displacement biases "
                          "(METHOD Section 10)")


def _angle_deg(Ra, Rb):
    """Rotation angle (deg) between frames, per frame."""
    c = (np.trace(np.swapaxes(Ra, -1, -2) @ Rb, axis1=-2, axis2=-1) - 1.0) / 2.0
    return np.degrees(np.arccos(np.clip(c, -1.0, 1.0)))


def build_from_reference(trial: Trial, knee_centre=DEFAULT_KNEE_CENTRE, hip_offset=0.4,
                         ankle_offset=0.4):
    """Build the multi-body model from a trial's reference bone poses (METHOD Section 10).

    Parameters
    ----------
    trial : Trial
        With ``trial.reference`` (thigh and shank poses). Markers at other time stamps
        than the poses are linearly interpolated onto the reference time stamps.
    knee_centre : {"auto", "anatomical", "functional", "epicondyles"}
        Mid-epicondyles ("anatomical", alias "epicondyles": LE and ME thigh landmarks,
        expressed in the shank as its trial mean), the functional centre from the
        reference motion, or "auto" (:func:`resolve_knee_centre`: anatomical where the
        landmarks exist). The method used is ``ReferenceModel.knee_centre_method``.
    hip_offset, ankle_offset : float
        Distances (m) of the virtual thigh P (+Y) and shank D (-Y) from the knee centre
        where the file has no hip centre / malleoli.

    Returns
    -------
    ReferenceModel

    Raises
    ------
    TrialError
        No reference poses, no usable markers, or epicondyles asked for and absent.
    """
    file = trial.provenance.file
    if knee_centre not in KNEE_CENTRE_METHODS:
        raise ValueError(f"knee_centre must be one of {KNEE_CENTRE_METHODS}, "
                         f"got {knee_centre!r}")
    for name, val in (("hip_offset", hip_offset), ("ankle_offset", ankle_offset)):
        if not (np.isfinite(val) and val > 0):
            raise ValueError(f"{name} must be a positive distance in metres, got {val}")
    ref = trial.reference
    if ref is None:
        raise TrialError(file, "reference", "the trial has no reference bone poses; build "
                         "the model from a static trial instead")
    for seg in ("thigh", "shank"):
        if seg not in ref.rotation or seg not in ref.origin:
            raise TrialError(file, f"reference.{seg}", "no reference pose for this segment")
    method, centre_note = resolve_knee_centre(trial, knee_centre)
    notes = [centre_note] if centre_note else []
    if trial.static is not None:
        notes.append("the trial has a static trial; it is not used (model from the "
                     "reference poses)")
    Rt, tt = np.asarray(ref.rotation["thigh"], float), np.asarray(ref.origin["thigh"], float)
    Rs, ts = np.asarray(ref.rotation["shank"], float), np.asarray(ref.origin["shank"], float)

    # Markers at the reference time stamps (identical in the ISB files).
    names = [lab for lab in trial.labels if trial.segment_of.get(lab) in ("thigh", "shank")]
    if not names:
        raise TrialError(file, "segment_of", "no skin marker is assigned to thigh or shank")
    idx = [trial.labels.index(lab) for lab in names]
    seg_index = np.array([0 if trial.segment_of[lab] == "thigh" else 1 for lab in names])
    markers = trial.markers[:, idx]
    same_times = (len(trial.time) == len(ref.time)
                  and np.allclose(trial.time, ref.time, rtol=0, atol=1e-9))
    if not same_times:
        markers = interpolate_to(trial.time, markers, ref.time)
        notes.append(f"markers ({trial.rate:.4g} Hz) linearly interpolated onto the "
                     f"{len(ref.time)} reference time stamps ({ref.rate:.4g} Hz)")
    if len(ignored := [lab for lab in trial.labels if lab not in names]):
        notes.append(f"markers without a segment not used: {', '.join(ignored)}")

    # Knee centre in both bone frames.
    fit = None
    try:
        fit = functional_knee_centre(Rt, tt, Rs, ts)
    except ValueError as exc:
        if method == "functional":
            raise TrialError(file, "reference", str(exc)) from None
    if method == "functional":
        c_t, c_s = fit.thigh, fit.shank
        residual = fit.residual_mm
        notes.append(
            f"knee centre: functional (least squares over {fit.n_frames} reference frames), "
            f"RMS residual {residual:.2f} mm; least determined along thigh direction "
            f"{np.round(fit.weak_direction_thigh, 3).tolist()}, where it can slide "
            f"{fit.slide_mm:.1f} mm for +0.1 mm RMS")
        if fit.rank_deficient:
            notes.append("the reference motion has too little rotation to fix the knee "
                         "centre (single-axis motion): minimum-norm solution used")
        le = _landmark(trial, "thigh", "lateral_epicondyle")
        me = _landmark(trial, "thigh", "medial_epicondyle")
        if le is not None and me is not None:
            off = float(np.linalg.norm(c_t - 0.5 * (le[1] + me[1])) * 1e3)
            if off > MAX_CENTRE_OFFSET_MM:
                notes.append(f"warning: the functional knee centre is {off:.0f} mm from the "
                             f"mid-epicondyles ({le[0]}, {me[0]}), more than half a knee's "
                             "width (outside the condyles): check the landmarks "
                             "and the reference poses, or use knee_centre \"anatomical\"")
    else:
        le = _landmark(trial, "thigh", "lateral_epicondyle")
        me = _landmark(trial, "thigh", "medial_epicondyle")
        c_t = 0.5 * (le[1] + me[1])
        # The same point in the shank: its trial mean in the shank frame.
        g = np.einsum("fij,j->fi", Rt, c_t) + tt
        in_s = np.einsum("fji,fj->fi", Rs, g - ts)
        ok = np.all(np.isfinite(in_s), axis=1)
        if not ok.any():
            raise TrialError(file, "reference", "no frame where both bone poses are known")
        c_s = in_s[ok].mean(axis=0)
        e = np.linalg.norm(np.einsum("fij,j->fi", Rs[ok], c_s) + ts[ok] - g[ok], axis=1)
        residual = float(np.sqrt(np.mean(e**2)) * 1e3)
        notes.append(f"knee centre: anatomical, mid-epicondyles ({le[0]}, {me[0]}), "
                     "shank point = its "
                     f"trial mean in the shank frame; RMS residual {residual:.2f} mm")
        if fit is not None:
            notes.append("functional centre for comparison: "
                         f"{np.linalg.norm(fit.thigh - c_t) * 1e3:.1f} mm from mid-epicondyles "
                         f"(thigh frame), RMS residual {fit.residual_mm:.2f} mm")

    # Thigh P, shank D.
    hip = _landmark(trial, "thigh", "hip_centre")
    if hip is not None:
        P_t = hip[1]
        notes.append(f"thigh P: hip centre landmark {hip[0]}")
    else:
        P_t = c_t + np.array([0.0, hip_offset, 0.0])
        notes.append(f"thigh P: virtual point {hip_offset:g} m up the thigh's +Y from the "
                     "knee centre (no hip centre in the file)")
    lm = _landmark(trial, "shank", "lateral_malleolus")
    mm = _landmark(trial, "shank", "medial_malleolus")
    if lm is not None and mm is not None:
        D_s = 0.5 * (lm[1] + mm[1])
        notes.append(f"shank D: mid-malleoli ({lm[0]}, {mm[0]})")
    else:
        D_s = c_s - np.array([0.0, ankle_offset, 0.0])
        notes.append(f"shank D: virtual point {ankle_offset:g} m down the shank's -Y from "
                     "the knee centre (no malleoli in the file)")
    points = {"thigh": (P_t, c_t), "shank": (c_s, D_s)}

    model, x_ref = calibrate_from_reference(markers, names, seg_index, (Rt, Rs), (tt, ts),
                                            points, side=trial.side)
    kin = model.kinematics

    # How far the natural-coordinate frames are from the lab's bone frames: the
    # femur frame (Z = w, B') matches when the thigh's v is along Y; the tibia frame
    # (X = u, Y in the (u, v) plane) tilts when the knee centre is not straight above
    # the shank D along the lab's Y.
    okf = np.all(np.isfinite(x_ref), axis=1)
    Rf, _ = proximal_frame(x_ref[okf, :12], kin.thigh)
    Rtib, _ = frame(x_ref[okf, 12:], kin.shank)
    notes.append(f"femur frame vs lab thigh frame: {np.max(_angle_deg(Rt[okf], Rf)):.2f} deg; "
                 f"tibia frame vs lab shank frame: {np.max(_angle_deg(Rs[okf], Rtib)):.2f} deg")

    # Trial-mean relative pose: thigh at identity, shank at the nearest rotation of the
    # mean relative rotation. The translation is averaged at the knee centre, not at the
    # lab's shank origin: NTU and CSUOHIO put that origin at the ankle, where averaging
    # over a 120 deg flexion would pull the knee points ~8 cm apart.
    R_rel = np.einsum("fji,fjk->fik", Rt[okf], Rs[okf])
    R_mean = nearest_rotation(R_rel.mean(axis=0))
    knee_in_t = np.einsum("fji,fj->fi", Rt[okf],
                          np.einsum("fij,j->fi", Rs[okf], c_s) + ts[okf] - tt[okf])
    o_mean = knee_in_t.mean(axis=0) - R_mean @ c_s
    x_cal = np.concatenate([Q_from_bone_frame(np.eye(3), np.zeros(3), P_t, c_t),
                            Q_from_bone_frame(R_mean, o_mean, c_s, D_s)])[None, :]
    U_cal = kin.U(x_cal)[0]
    notes.append("calibration pose: trial-mean relative pose (thigh at identity, shank at "
                 "the nearest rotation of the mean relative rotation, knee point at its "
                 f"mean position); U there = {np.round(U_cal, 1).tolist()}")
    return ReferenceModel(model=model, x_reference=x_ref, x_calibration=x_cal,
                          time=np.asarray(ref.time, float).copy(), markers=markers,
                          knee_centre_local={"thigh": np.asarray(c_t), "shank": np.asarray(c_s)},
                          knee_centre_residual_mm=residual, knee_centre_method=method,
                          points=points, knee_fit=fit, notes=notes)
