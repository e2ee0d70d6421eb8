"""Checks that a loaded trial can go through MKO, with one clear message per problem."""

from __future__ import annotations

import warnings

import numpy as np

from .trial import SEGMENTS, Trial, TrialError, check_positions, check_time, interpolate_to

#: A marker is taken as assigned to the wrong bone when its position in the other
#: bone's frame varies this many times less over the trial than in its own.
SWAP_RATIO = 2.0
#: ... provided it moves at least this much (m RMS) in the frame of the wrong bone
#: (a knee that hardly moves cannot tell thigh from shank).
SWAP_MIN_SPREAD_M = 0.01
#: With landmarks: fraction of the shank length about the knee where a marker's side
#: is not judged (the epicondyles and markers next to the joint line).
_KNEE_ZONE = 0.15


def _visible_counts(trial):
    """Visible markers per frame of each segment, (F, 2) in :data:`SEGMENTS` order."""
    out = []
    for seg in SEGMENTS:
        idx = [trial.labels.index(lab) for lab in trial.segment_markers(seg)]
        out.append(np.all(np.isfinite(trial.markers[:, idx]), axis=2).sum(1) if idx
                   else np.zeros(trial.n_frames, int))
    return np.stack(out, axis=1)


def _needs(relative_dofs):
    """What :func:`solver.solve.solvable` asks of the visible markers, in words."""
    if relative_dofs >= 6:
        return "3 visible markers on each segment"
    if relative_dofs >= 3:
        return "3 visible markers on one segment and 2 on the other"
    return "3 visible markers on one segment and 1 on the other, or 2 on each"


def solvable_models(trial: Trial, models=None, joints=None):
    """Which knee models can solve the trial with its visible markers, and why not the others.

    A segment alone needs three markers; a knee model that leaves fewer relative DoFs
    lets a segment do with fewer (:func:`solver.solve.solvable`, the solver's own
    test, frame by frame): a two-marker shank can be solved with a spherical knee or a
    hinge, not with model None.

    Parameters
    ----------
    trial : Trial
        With segments assigned.
    models : sequence of str, optional
        Model codes (default: every model of :data:`solver.joint_models.MODELS`).
    joints : dict code -> KneeModel, optional
        The models as they will be solved (their ``relative_dofs`` is used: an elastic
        knee with w = 0 leaves 6, with w > 0 one); a code without an entry is judged
        on its default parameters.

    Returns
    -------
    ok : list of str
        Codes of the models that can solve at least one frame, in the order given.
    skipped : dict code -> str
        The others, each with the reason (what the model needs, what the trial has).
    unsolved : dict code -> int
        For every code, the frames with some visible marker that it cannot solve.
    """
    from ..joint_models import MODELS, make_model
    from ..solve import solvable

    codes = list(MODELS) if models is None else list(models)
    counts = _visible_counts(trial)
    most = counts.max(axis=0) if len(counts) else np.zeros(2, int)
    ok, skipped, unsolved = [], {}, {}
    for code in codes:
        joint = (joints or {}).get(code)
        dofs = int((joint if joint is not None else make_model(code)).relative_dofs)
        frames = solvable(counts[:, 0], counts[:, 1], dofs)
        unsolved[code] = int(np.sum(~frames & (counts.sum(1) > 0)))  # not the empty frames
        if frames.any():
            ok.append(code)
        else:
            skipped[code] = (f"needs {_needs(dofs)} in the same frame; the thigh has at most "
                             f"{most[0]} and the shank at most {most[1]}")
    return ok, skipped, unsolved


def validate_for_mko(trial: Trial, min_markers=3, landmark_of=None, models=None, joints=None):
    """Raise :class:`TrialError` if the trial cannot be solved; return warnings otherwise.

    Checks: finite, increasing time stamps and physical coordinates (whatever reader
    made the trial); segments assigned; every marker of a segment has some data (a
    marker that is NaN throughout is an error: it is most likely mislabelled); at
    least one of ``models`` can solve some frame with the visible markers
    (:func:`solvable_models`: a segment with two markers is accepted for a spherical
    knee or a hinge); the reference, if any, overlaps the marker time range; thigh and
    shank markers are on the right bones (:func:`segment_swap_check`).

    Parameters
    ----------
    trial : Trial
    min_markers : int
        Markers that make a segment solvable on its own (3: a rigid body); frames
        where a segment has fewer are counted in the warnings.
    landmark_of : dict role -> label, optional
        Landmark markers of the trial (``MarkerSet.resolve``'s second result): with the
        knee and ankle landmarks, markers are also checked against the leg's axis.
    models : sequence of str, optional
        The knee models to be run (default: every model). Those that cannot solve the
        trial are named in a warning; :func:`solvable_models` lists them for a run to
        skip.
    joints : dict code -> KneeModel, optional
        As :func:`solvable_models`.

    Returns
    -------
    list of str
        Warnings (frames where a segment has too few markers, models that cannot solve
        the trial, partial reference overlap).
    """
    f = trial.provenance.file
    notes = []
    if not trial.n_frames:
        raise TrialError(f, "markers", "the trial has no frames")
    check_time(f, "time", trial.time)
    check_positions(f, "markers", trial.markers, trial.labels)
    if trial.reference is not None:
        check_time(f, "reference time", trial.reference.time)
        for seg, o in trial.reference.origin.items():
            check_positions(f, f"reference {seg} origin", o)
    for seg in SEGMENTS:
        labels = trial.segment_markers(seg)
        if not labels:
            raise TrialError(f, "marker set", f"no marker is assigned to the {seg}; choose a "
                             "marker set that matches the file's labels")
        idx = [trial.labels.index(lab) for lab in labels]
        vis = np.all(np.isfinite(trial.markers[:, idx]), axis=2)
        empty = [lab for lab, v in zip(labels, vis.T) if not v.any()]
        if empty:
            raise TrialError(f, "markers", f"{seg} marker(s) {', '.join(empty)} have no data in "
                             "any frame (all samples missing)")
    counts = _visible_counts(trial)
    ok, skipped, unsolved = solvable_models(trial, models, joints)
    if not ok:
        lacking = [f"the {seg} never has {min_markers} visible markers in the same frame (at "
                   f"most {counts[:, k].max()})" for k, seg in enumerate(SEGMENTS)
                   if counts[:, k].max() < min_markers] \
            or ["the thigh and the shank never have enough visible markers in the same frame"]
        raise TrialError(f, "markers", "; ".join(lacking) + "; no knee model asked for can "
                         "solve it (" + "; ".join(f"{c} {r}" for c, r in skipped.items())
                         + ")")
    for k, seg in enumerate(SEGMENTS):
        short = int(np.sum(counts[:, k] < min_markers))
        if short:
            notes.append(f"{seg}: {short} of {trial.n_frames} frames have fewer than "
                         f"{min_markers} visible markers")
    if skipped:
        notes.append(f"model{'s' if len(skipped) > 1 else ''} {', '.join(skipped)} cannot "
                     "solve this trial with its visible markers and "
                     f"{'are' if len(skipped) > 1 else 'is'} skipped: "
                     + "; ".join(f"{c} {r}" for c, r in skipped.items()))
    by_count = {}
    for c in ok:
        by_count.setdefault(unsolved[c], []).append(c)
    if len(by_count) > 1:  # the same count for every model says no more than the above
        notes.append("frames left unsolved by too few visible markers: " + "; ".join(
            f"{n} of {trial.n_frames} for {', '.join(cs)}" for n, cs in by_count.items()))
    ref = trial.reference
    if ref is not None:
        t0, t1 = trial.time[0], trial.time[-1]
        inside = (ref.time >= t0 - 1e-9) & (ref.time <= t1 + 1e-9)
        if not inside.any():
            raise TrialError(f, "reference", f"no overlap between the marker time range "
                             f"({t0:.3f}-{t1:.3f} s) and the reference time range "
                             f"({ref.time[0]:.3f}-{ref.time[-1]:.3f} s)")
        if not inside.all():
            notes.append(f"{int((~inside).sum())} reference frames lie outside the marker "
                            "time range and are left out")
    notes += segment_swap_check(trial, landmark_of)
    return notes


def _spread_in_frames(trial, labels, ref):
    """RMS (m) of each marker's motion in the thigh and in the shank bone frame."""
    idx = [trial.labels.index(lab) for lab in labels]
    m = interpolate_to(trial.time, trial.markers[:, idx], ref.time)  # (Fr, k, 3)
    out = {}
    for seg in SEGMENTS:
        R, o = ref.rotation[seg], ref.origin[seg]
        local = np.einsum("fji,fkj->fki", R, m - o[:, None, :])  # R^T (m - o)
        dev = local - np.nanmean(local, axis=0, keepdims=True)
        out[seg] = np.sqrt(np.nanmean(np.sum(dev ** 2, axis=2), axis=0))
    return out


def segment_swap_check(trial: Trial, landmark_of=None):
    """Warn, or refuse when certain, when markers are assigned to the wrong segment.

    With reference bone poses: a skin marker moves little in its own bone's frame
    (soft tissue artefact, centimetres) and a lot in the other bone's frame when the
    knee bends, so a thigh marker that is steadier in the tibia's frame than in the
    femur's (by :data:`SWAP_RATIO`) is on the shank. With knee and ankle landmarks
    (``landmark_of``): shank markers project below the knee on the ankle-knee axis,
    thigh markers above it. Both segments wrong as a whole (thigh and shank lists
    swapped) is certain: a :class:`TrialError`; single markers: a warning.

    Returns
    -------
    list of str
        Warnings.
    """
    f = trial.provenance.file
    labels = [lab for seg in SEGMENTS for lab in trial.segment_markers(seg)]
    if not labels:
        return []
    own = np.array([SEGMENTS.index(trial.segment_of[lab]) for lab in labels])
    wrong, how, group = None, "", [False, False]
    ref = trial.reference
    if ref is not None and all(s in ref.rotation and s in ref.origin for s in SEGMENTS):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN frames (gaps)
            spread = _spread_in_frames(trial, labels, ref)
            s = np.stack([spread[seg] for seg in SEGMENTS], axis=1)  # (k, 2)
            mine, other = s[np.arange(len(labels)), own], s[np.arange(len(labels)), 1 - own]
            judged = np.isfinite(mine) & np.isfinite(other) & (mine >= SWAP_MIN_SPREAD_M)
            wrong = judged & (mine > SWAP_RATIO * other)
            # A segment as a whole: its markers' typical motion in either frame (markers
            # near the joint move little in both, so single markers cannot decide).
            group = []
            for k in range(2):
                a, b = np.nanmedian(mine[own == k]), np.nanmedian(other[own == k])
                group.append(bool(a >= SWAP_MIN_SPREAD_M and a > SWAP_RATIO * b))
        how = ("they move less in the other bone's frame of the reference poses than in "
               "their own")
    elif landmark_of:
        found = _wrong_side_of_knee(trial, labels, own, landmark_of)
        if found is not None:
            wrong, decided = found
            # Markers at the knee (the epicondyles themselves) decide nothing.
            group = [bool(decided[own == k].sum() >= 2 and wrong[decided & (own == k)].all())
                     for k in range(2)]
        how = "on the leg axis they lie on the other side of the knee landmarks"
    if wrong is None or not (wrong.any() or any(group)):
        return []
    wrong |= np.array([group[k] for k in own])
    names = [f"{lab} ({trial.segment_of[lab]})" for lab, w in zip(labels, wrong) if w]
    if all(group):
        raise TrialError(f, "marker set", "the thigh and shank markers look swapped: "
                         f"{how} ({', '.join(names)}); assign the thigh markers to the thigh "
                         "and the shank markers to the shank")
    return [f"marker(s) {', '.join(names)} may be assigned to the wrong segment: {how}"]


def _wrong_side_of_knee(trial, labels, own, landmark_of):
    """Markers whose projection on the ankle->knee axis is on the other segment's side.

    Returns
    -------
    (wrong, decided) : bool arrays (k,), or None without the four landmarks
    """
    pairs = (("lateral_epicondyle", "medial_epicondyle"), ("lateral_malleolus",
                                                            "medial_malleolus"))
    if not all(r in landmark_of and landmark_of[r] in trial.labels for p in pairs for r in p):
        return None
    mk = [trial.marker(landmark_of[r]) for p in pairs for r in p]
    knee, ankle = 0.5 * (mk[0] + mk[1]), 0.5 * (mk[2] + mk[3])
    axis = knee - ankle
    length = np.linalg.norm(axis, axis=1)
    m = np.stack([trial.marker(lab) for lab in labels], axis=1)  # (F, k, 3)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN frames (gaps)
        # 0 at the ankle, 1 at the knee; the median over frames resists gaps and STA.
        t = np.nanmedian(np.einsum("fkj,fj->fk", m - ankle[:, None], axis)
                         / (length ** 2)[:, None], axis=0)
    thigh = own == SEGMENTS.index("thigh")
    decided = np.isfinite(t) & (np.abs(t - 1.0) > _KNEE_ZONE)
    return decided & np.where(thigh, t < 1.0, t > 1.0), decided

