"""The Trial: skin markers, the segments they belong to, reference bone poses, provenance.

Units inside a Trial are SI: positions in metres, time in seconds. Loaders convert
on the way in and record what they did (and what they assumed) in the provenance.

Markers and reference poses keep their own time stamps and rates (R2016: markers at
60 Hz, fluoroscopy at 30 Hz). Comparisons happen at the reference time stamps, with
the estimate linearly interpolated there (:meth:`Trial.reference_at_marker_times`
and :func:`interpolate_to`); frames outside the marker time range are left out.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

SEGMENTS = ("thigh", "shank")


class TrialError(ValueError):
    """Bad input: a file that cannot be used, with what was expected.

    The message names the file, the field and what was expected; the GUI shows it
    as it is, and ``kneemko inspect`` prints it without a traceback.

    Parameters
    ----------
    file : str or path
        The file at fault (or "" when not file-based).
    field : str
        The part of the file at fault (e.g. "POINT:UNITS", "R_thigh.gRa").
    problem : str
        What is wrong and what was expected.
    """

    def __init__(self, file, field, problem):
        self.file, self.field, self.problem = str(file), field, problem
        where = f"{self.file}" + (f" [{field}]" if field else "")
        super().__init__(f"{where}: {problem}")


@dataclass
class Provenance:
    """Where a trial comes from and what was done to it."""

    file: str = ""
    format: str = ""
    lab: str = ""
    task: str = ""
    reference_source: str = ""  # e.g. "bone pins", "CT/fluoroscopy", "synthetic"
    acknowledgement: str = ""  # requested citation (e.g. Cereatti et al. 2017)
    units: str = ""  # how the units were determined
    warnings: list = field(default_factory=list)
    conditioning: list = field(default_factory=list)  # crop, filter, gap filling...
    filled_samples: dict = field(default_factory=dict)  # marker -> samples filled
    settings: dict = field(default_factory=dict)  # e.g. a synthetic generator's settings

    def warn(self, message):
        """Record a warning (shown by ``kneemko inspect`` and the GUI)."""
        self.warnings.append(message)


@dataclass
class ReferencePoses:
    """Reference bone poses per segment (from bone pins, fluoroscopy, a file...).

    Attributes
    ----------
    time : array (Fr,)
        Seconds.
    rotation : dict segment -> array (Fr, 3, 3)
        Bone (anatomical) frame to global; NaN where unknown.
    origin : dict segment -> array (Fr, 3)
        Bone frame origin in global, metres; NaN where unknown.
    residual_mm : dict segment -> array (Fr,), optional
        RMS residual of a cluster fit, when the poses come from one.
    """

    time: np.ndarray
    rotation: dict
    origin: dict
    source: str = ""
    residual_mm: dict = field(default_factory=dict)

    @property
    def rate(self):
        """Sampling rate (Hz) from the time stamps."""
        return _rate_of(self.time)

    @property
    def n_frames(self):
        return len(self.time)


@dataclass
class Trial:
    """A motion trial ready for MKO.

    Attributes
    ----------
    markers : array (F, m, 3)
        Skin-marker positions, metres, NaN for gaps.
    labels : tuple of str
        Marker labels (as in the file, prefix stripped where the loader says so).
    time : array (F,)
        Seconds.
    segment_of : dict label -> "thigh" | "shank"
        The segment each skin marker belongs to (labels absent are not used).
    side : "right" | "left"
    reference : ReferencePoses or None
    static : Trial or None
        Static (calibration) trial.
    landmarks : dict
        Anatomical landmarks. ``{name: (segment, xyz)}`` with xyz in that bone's
        frame (m) when the file gives them that way (ISB), or global trajectories
        ``{name: (None, (F, 3))}``.
    events : list of (label, time in s)
    provenance : Provenance
    """

    markers: np.ndarray
    labels: tuple
    time: np.ndarray
    segment_of: dict = field(default_factory=dict)
    side: str = "right"
    reference: ReferencePoses | None = None
    static: Trial | None = None
    landmarks: dict = field(default_factory=dict)
    events: list = field(default_factory=list)
    provenance: Provenance = field(default_factory=Provenance)

    def __post_init__(self):
        self.markers = np.asarray(self.markers, dtype=float)
        self.labels = tuple(self.labels)
        self.time = np.asarray(self.time, dtype=float)
        if self.markers.ndim != 3 or self.markers.shape[2] != 3:
            raise TrialError(self.provenance.file, "markers",
                             f"expected an array (frames, markers, 3), got {self.markers.shape}")
        if self.markers.shape[1] != len(self.labels):
            raise TrialError(self.provenance.file, "labels",
                             f"{len(self.labels)} labels for {self.markers.shape[1]} markers")
        if len(self.time) != self.markers.shape[0]:
            raise TrialError(self.provenance.file, "time",
                             f"{len(self.time)} time stamps for {self.markers.shape[0]} frames")
        if self.side not in ("right", "left"):
            raise TrialError(self.provenance.file, "side",
                             f"knee side must be 'right' or 'left', got {self.side!r}")

    @property
    def n_frames(self):
        return self.markers.shape[0]

    @property
    def rate(self):
        """Marker sampling rate (Hz)."""
        return _rate_of(self.time)

    def marker(self, label):
        """Trajectory (F, 3) of one marker."""
        try:
            return self.markers[:, self.labels.index(label)]
        except ValueError:
            raise TrialError(self.provenance.file, "labels",
                             f"no marker named {label!r}; the file has "
                             f"{', '.join(self.labels)}") from None

    def segment_markers(self, segment):
        """Labels of the skin markers of one segment, in file order."""
        return [lab for lab in self.labels if self.segment_of.get(lab) == segment]

    def gap_report(self):
        """Per marker: number of missing samples and the longest gap (samples)."""
        out = {}
        missing = ~np.all(np.isfinite(self.markers), axis=2)
        for j, lab in enumerate(self.labels):
            m = missing[:, j]
            longest, run = 0, 0
            # Longest run of True: difference of cumulative sums at run boundaries.
            if m.any():
                padded = np.concatenate([[0], m.astype(int), [0]])
                d = np.diff(padded)
                starts, ends = np.flatnonzero(d == 1), np.flatnonzero(d == -1)
                longest = int(np.max(ends - starts))
                run = len(starts)
            out[lab] = {"missing": int(m.sum()), "gaps": run, "longest_gap": longest}
        return out


def _rate_of(time):
    time = np.asarray(time, float)
    if len(time) < 2:
        return float("nan")
    return float(1.0 / np.median(np.diff(time)))


def interpolate_to(t_from, values, t_to):
    """Linear interpolation of values (F, ...) sampled at t_from onto t_to.

    Samples of t_to outside [t_from[0], t_from[-1]] and samples next to a NaN are NaN
    (no extrapolation, no bridging of gaps).
    """
    t_from, t_to = np.asarray(t_from, float), np.asarray(t_to, float)
    v = np.asarray(values, float)
    flat = v.reshape(len(t_from), -1)
    out = np.full((len(t_to), flat.shape[1]), np.nan)
    idx = np.searchsorted(t_from, t_to, side="right") - 1
    inside = (t_to >= t_from[0]) & (t_to <= t_from[-1])
    idx = np.clip(idx, 0, len(t_from) - 2) if len(t_from) > 1 else np.zeros_like(idx)
    if len(t_from) == 1:
        out[inside] = flat[0]
        return out.reshape((len(t_to),) + v.shape[1:])
    t0, t1 = t_from[idx], t_from[idx + 1]
    a = np.where(t1 > t0, (t_to - t0) / np.where(t1 > t0, t1 - t0, 1.0), 0.0)[:, None]
    res = (1 - a) * flat[idx] + a * flat[idx + 1]
    out[inside] = res[inside]
    return out.reshape((len(t_to),) + v.shape[1:])
