"""Time window and conditioning of a trial: crop, zero-lag low-pass filter, gap filling.

Every step is recorded in the trial's provenance, so a report says what was done.
None of these functions modifies its input: each returns a new Trial.
"""

from __future__ import annotations

import numbers
from dataclasses import replace

import numpy as np

from .trial import Provenance, ReferencePoses, Trial, TrialError


def _provenance_with(trial, step):
    p = trial.provenance
    return Provenance(**{**p.__dict__, "warnings": list(p.warnings),
                         "conditioning": list(p.conditioning) + [step]})


def _whole(trial, field_, value, low=0):
    """An integer >= ``low`` from a setting (a study file may hold anything)."""
    try:
        ok = (isinstance(value, numbers.Real) and not isinstance(value, bool)
              and float(value) == int(value) and int(value) >= low)
    except (ValueError, OverflowError):  # NaN, infinity
        ok = False
    if not ok:
        raise TrialError(trial.provenance.file, field_,
                         f"expected a whole number >= {low}, got {value!r}")
    return int(value)


def crop_frames(trial: Trial, first, last):
    """Keep marker frames ``first..last`` (0-based, inclusive); the reference, if any, is
    cropped to the same time window."""
    n = trial.n_frames
    first, last = (_whole(trial, "frame range", v) for v in (first, last))
    if not (0 <= first <= last < n):
        raise TrialError(trial.provenance.file, "frame range",
                         f"expected 0 <= first <= last < {n}, got {first}..{last}")
    t0, t1 = trial.time[first], trial.time[last]
    ref = trial.reference
    if ref is not None:
        keep = (ref.time >= t0 - 1e-9) & (ref.time <= t1 + 1e-9)
        if not keep.any():
            raise TrialError(trial.provenance.file, "reference",
                             f"no reference pose between {t0:.3f} s and {t1:.3f} s")
        ref = ReferencePoses(ref.time[keep], {k: v[keep] for k, v in ref.rotation.items()},
                             {k: v[keep] for k, v in ref.origin.items()}, ref.source,
                             {k: v[keep] for k, v in ref.residual_mm.items()})
    events = [(lab, t) for lab, t in trial.events if t0 - 1e-9 <= t <= t1 + 1e-9]
    step = f"cropped to frames {first}..{last} ({t0:.4f}-{t1:.4f} s)"
    return replace(trial, markers=trial.markers[first:last + 1], time=trial.time[first:last + 1],
                   reference=ref, events=events, provenance=_provenance_with(trial, step))


def crop_events(trial: Trial, start_event, end_event, occurrence=0):
    """Keep the frames from the ``occurrence``-th ``start_event`` to the first
    ``end_event`` after it (the same label twice: one stride, strike to strike)."""
    def find(label, after=-np.inf, occurrence=0):
        times = sorted(t for lab, t in trial.events if lab == label and t > after)
        if len(times) <= occurrence:
            have = sorted({lab for lab, _ in trial.events}) or ["none"]
            raise TrialError(trial.provenance.file, "events",
                             f"event {label!r} (occurrence {occurrence}) not found; the trial "
                             f"has events: {', '.join(have)}")
        return times[occurrence]

    occurrence = _whole(trial, "events", occurrence)
    ta = find(start_event, occurrence=occurrence)
    tb = find(end_event, after=ta)  # strictly after: the same label twice = the next one
    # Event times are often float32 (2.8 s reads 2.79999995 s): half a sample of slack.
    tol = 0.5 / trial.rate if np.isfinite(trial.rate) else 1e-6
    first = int(np.searchsorted(trial.time, ta - tol))
    last = int(np.searchsorted(trial.time, tb + tol, side="right")) - 1
    out = crop_frames(trial, first, max(first, last))
    out.provenance.conditioning[-1] += f" between events {start_event} and {end_event}"
    return out


def fill_gaps(trial: Trial, max_gap):
    """Fill gaps of at most ``max_gap`` samples by cubic spline through each marker's
    valid samples; longer gaps stay NaN. The number of filled samples per marker is
    recorded in the provenance."""
    max_gap = _whole(trial, "max_gap", max_gap, low=1)
    m = trial.markers.copy()
    filled = {}
    frames = np.arange(trial.n_frames)
    for j, lab in enumerate(trial.labels):
        miss = ~np.all(np.isfinite(m[:, j]), axis=1)
        valid = np.flatnonzero(~miss)
        if not miss.any() or valid.size < 4:
            continue
        padded = np.concatenate([[0], miss.astype(int), [0]])
        d = np.diff(padded)
        starts, ends = np.flatnonzero(d == 1), np.flatnonzero(d == -1)
        # Only interior gaps (valid samples on both sides) short enough are filled.
        fill = np.zeros(trial.n_frames, bool)
        for s, e in zip(starts, ends):
            if e - s <= max_gap and s > 0 and e < trial.n_frames:
                fill[s:e] = True
        if fill.any():
            from scipy.interpolate import CubicSpline  # here: 0.5 s of the GUI's start

            spline = CubicSpline(trial.time[valid], m[valid, j], axis=0)
            m[fill, j] = spline(trial.time[frames[fill]])
            filled[lab] = int(fill.sum())
    step = (f"filled gaps of at most {max_gap} samples (cubic spline): "
            + (", ".join(f"{k} {v}" for k, v in filled.items()) or "none"))
    out = replace(trial, markers=m, provenance=_provenance_with(trial, step))
    out.provenance.filled_samples = filled
    return out


def lowpass(trial: Trial, cutoff_hz, order=4):
    """Zero-lag Butterworth low-pass filter of the markers (forward-backward, so the
    effective order doubles). Each gap-free stretch is filtered on its own; stretches
    too short for the filter are left as they are."""
    rate = trial.rate
    order = _whole(trial, "filter order", order, low=1)
    if order > 10:  # beyond this the Butterworth sections lose precision
        raise TrialError(trial.provenance.file, "filter order",
                         f"expected an order from 1 to 10, got {order}")
    if not isinstance(cutoff_hz, numbers.Real) or isinstance(cutoff_hz, bool):
        raise TrialError(trial.provenance.file, "cut-off",
                         f"expected a number of Hz, got {cutoff_hz!r}")
    # Below rate / 20000 (normalised cut-off 1e-4) the filter's sections become singular
    # (1e-10 of the rate: LinAlgError) or amplify rounding; no motion is that slow.
    if not np.isfinite(rate) or not (rate / 20000 <= cutoff_hz < rate / 2):
        raise TrialError(trial.provenance.file, "cut-off",
                         f"expected {rate / 20000:.4g} <= cut-off < {rate / 2:.4g} Hz (from "
                         f"1/20000 to half the {rate:.4g} Hz rate), got {cutoff_hz}")
    from scipy.signal import butter, sosfiltfilt  # here: 0.4 s of the GUI's start

    sos = butter(order, cutoff_hz, fs=rate, output="sos")
    pad = 3 * (2 * len(sos) + 1)
    m = trial.markers.copy()
    for j in range(m.shape[1]):
        ok = np.all(np.isfinite(m[:, j]), axis=1)
        padded = np.concatenate([[0], ok.astype(int), [0]])
        d = np.diff(padded)
        for s, e in zip(np.flatnonzero(d == 1), np.flatnonzero(d == -1)):
            if e - s > pad:
                m[s:e, j] = sosfiltfilt(sos, m[s:e, j], axis=0)
    step = f"zero-lag Butterworth low-pass, order {order} (x2), cut-off {cutoff_hz} Hz"
    return replace(trial, markers=m, provenance=_provenance_with(trial, step))
