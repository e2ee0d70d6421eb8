"""Checks that a loaded trial can go through MKO, with one clear message per problem."""

from __future__ import annotations

import numpy as np

from .trial import SEGMENTS, Trial, TrialError


def validate_for_mko(trial: Trial, min_markers=3):
    """Raise :class:`TrialError` if the trial cannot be solved; return warnings otherwise.

    Checks: segments assigned; every marker of a segment has some data (a marker that is
    NaN throughout is an error: it is most likely mislabelled); each segment has at least
    one frame with ``min_markers`` visible markers; the reference, if any, overlaps the
    marker time range.

    Returns
    -------
    list of str
        Warnings (frames where a segment has too few markers, partial reference overlap).
    """
    f = trial.provenance.file
    warnings = []
    if not trial.n_frames:
        raise TrialError(f, "markers", "the trial has no frames")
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
        counts = vis.sum(1)
        if counts.max() < min_markers:
            raise TrialError(f, "markers", f"the {seg} never has {min_markers} visible markers "
                             f"in the same frame (at most {counts.max()}); it cannot be solved")
        short = int(np.sum(counts < min_markers))
        if short:
            warnings.append(f"{seg}: {short} of {trial.n_frames} frames have fewer than "
                            f"{min_markers} visible markers")
    ref = trial.reference
    if ref is not None:
        t0, t1 = trial.time[0], trial.time[-1]
        inside = (ref.time >= t0 - 1e-9) & (ref.time <= t1 + 1e-9)
        if not inside.any():
            raise TrialError(f, "reference", f"no overlap between the marker time range "
                             f"({t0:.3f}-{t1:.3f} s) and the reference time range "
                             f"({ref.time[0]:.3f}-{ref.time[-1]:.3f} s)")
        if not inside.all():
            warnings.append(f"{int((~inside).sum())} reference frames lie outside the marker "
                            "time range and are left out")
    return warnings
