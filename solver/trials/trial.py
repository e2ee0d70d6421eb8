"""The Trial: skin markers, the segments they belong to, reference bone poses, provenance.

Units inside a Trial are SI: positions in metres, time in seconds. Loaders convert
on the way in and record what they did (and what they assumed) in the provenance.

Markers and reference poses keep their own time stamps and rates (R2016: markers at
60 Hz, fluoroscopy at 30 Hz). Comparisons happen at the reference time stamps, with
the estimate linearly interpolated there (:meth:`Trial.reference_at_marker_times`
and :func:`interpolate_to`); frames outside the marker time range are left out.
"""

from __future__ import annotations

import os
import stat
from dataclasses import dataclass, field

import numpy as np

SEGMENTS = ("thigh", "shank")

#: Largest trial file read (bytes), per kind; anything larger is refused before it is
#: read. 512 MB of float C3D is 45 minutes of 60 markers at 200 Hz (ezc3d then needs
#: about 7 GB in its child process); 256 MB of CSV is hours of poses at 100 Hz (text
#: readers hold about 8 bytes per value); an ISB trial is about 1 MB (.mat) or 100 kB
#: (.xml, whose element tree takes about ten times the file).
MAX_FILE_BYTES = {"C3D": 512_000_000, "text": 256_000_000, "MATLAB": 256_000_000,
                  "XML": 64_000_000}
#: Coordinates beyond this (m) from the lab origin are not physical for a knee
#: trial (the largest gait labs are tens of metres across).
MAX_ABS_POSITION_M = 100.0
#: Sampling rates accepted (Hz): positive, at most that of the fastest motion
#: capture or fluoroscopy systems (a few kHz) with a wide margin.
MAX_RATE_HZ = 100_000.0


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
    outputs : dict kind -> {label: array (Fo, 3)}
        Model outputs the file holds besides the markers (never markers, never in
        :meth:`gap_report`): kind is ``"angles"`` (degrees as the lab's model wrote
        them, e.g. Plug-in Gait ``RKneeAngles``), ``"forces"``, ``"moments"``,
        ``"powers"``, ``"scalars"`` (as stored, units in :attr:`outputs_units`) or
        ``"virtual"`` (virtual points such as joint centres or bone axes, metres).
    outputs_time : array (Fo,) or None
        Seconds of the output samples (they keep the file's frames when the markers
        are cropped); None when there are no outputs.
    outputs_units : dict kind -> str
        Unit of each kind as the file states it ("deg" for angles, "m" for virtual
        points, "" when the file does not say).
    subject : dict name -> float
        Numeric subject parameters from the file, in its units (Plug-in Gait: mm,
        kg), e.g. ``RKneeWidth``, ``LLegLength``, ``InterAsisDistance``
        (:func:`solver.trials.c3d_outputs.subject_parameters`).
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
    outputs: dict = field(default_factory=dict)
    outputs_time: np.ndarray | None = None
    outputs_units: dict = field(default_factory=dict)
    subject: dict = field(default_factory=dict)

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
        if self.outputs:
            if self.outputs_time is None:  # given with the markers: same frames
                self.outputs_time = np.array(self.time)
            self.outputs_time = np.asarray(self.outputs_time, dtype=float)
            for kind, per_label in self.outputs.items():
                for lab, v in per_label.items():
                    if np.shape(v) != (len(self.outputs_time), 3):
                        raise TrialError(self.provenance.file, f"outputs.{kind}.{lab}",
                                         f"expected an array ({len(self.outputs_time)}, 3), "
                                         f"got {np.shape(v)}")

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


def check_input_file(path, kind, expected):
    """Refuse, before reading anything, a path that is not a regular file of sane size.

    Folders, FIFOs (opening one for reading would block), devices (``/dev/zero``
    never ends) and sockets are refused from ``os.stat`` alone, as is a file larger
    than :data:`MAX_FILE_BYTES` ``[kind]``.

    Parameters
    ----------
    path : str or path
    kind : str
        Key of :data:`MAX_FILE_BYTES` ("C3D", "text", "MATLAB", "XML").
    expected : str
        What the file should be, for the message ("a .c3d file").

    Returns
    -------
    int
        The file size in bytes.

    Raises
    ------
    TrialError
    """
    path = os.fspath(path)
    try:
        st = os.stat(path)
    except FileNotFoundError:
        raise TrialError(path, "", "file not found") from None
    except OSError as exc:
        raise TrialError(path, "", f"cannot be opened ({exc.strerror or exc})") from None
    except ValueError:  # a NUL byte in the name
        raise TrialError(repr(path), "", "not a valid file name") from None
    if not stat.S_ISREG(st.st_mode):
        what = ("a folder" if stat.S_ISDIR(st.st_mode) else
                "a named pipe (FIFO)" if stat.S_ISFIFO(st.st_mode) else
                "a device" if stat.S_ISCHR(st.st_mode) or stat.S_ISBLK(st.st_mode) else
                "a socket" if stat.S_ISSOCK(st.st_mode) else "not a regular file")
        raise TrialError(path, "", f"not a file (expected {expected}, found {what})")
    limit = MAX_FILE_BYTES[kind]
    if st.st_size > limit:
        raise TrialError(path, "", f"the file has {st.st_size / 1e6:.0f} MB; files larger "
                         f"than {limit / 1e6:.0f} MB are not read (expected {expected})")
    return st.st_size


def check_rate(file, field_, rate):
    """Refuse a sampling rate that is not a number in (0, :data:`MAX_RATE_HZ`] Hz."""
    try:
        rate = float(rate)
        ok = bool(np.isfinite(rate) and 0 < rate <= MAX_RATE_HZ)
    except (TypeError, ValueError):
        ok = False
    if not ok:
        raise TrialError(file, field_, f"the sampling rate must be a number of Hz in (0, "
                         f"{MAX_RATE_HZ:g}], got {rate!r}")
    return float(rate)


def check_time(file, field_, time):
    """Refuse time stamps that are not finite and strictly increasing, or too dense.

    The median sampling interval must give a rate within :func:`check_rate`'s bounds.
    """
    time = np.asarray(time, dtype=float)
    bad = np.flatnonzero(~np.isfinite(time))
    if bad.size:
        raise TrialError(file, field_, f"time stamp {bad[0] + 1} is {float(time[bad[0]])!r}; "
                         "expected finite seconds")
    step = np.diff(time)
    back = np.flatnonzero(step <= 0)
    if back.size:
        k = back[0]
        raise TrialError(file, field_, f"time stamps must increase: stamp {k + 2} "
                         f"({float(time[k + 1])!r} s) follows {float(time[k])!r} s")
    if step.size:
        check_rate(file, field_, float(1.0 / np.median(step)))
    return time


def check_positions(file, field_, values_m, labels=None):
    """Refuse coordinates (m) beyond :data:`MAX_ABS_POSITION_M` or infinite.

    NaN (a gap) is allowed. ``values_m`` is (F, 3) or (F, m, 3); ``labels`` names the
    m columns for the message.
    """
    v = np.asarray(values_m, dtype=float)
    with np.errstate(invalid="ignore"):
        bad = np.isinf(v) | (np.abs(v) > MAX_ABS_POSITION_M)
    if not bad.any():
        return v
    where = np.argwhere(bad)[0]
    what = f"frame {where[0] + 1}"
    if v.ndim == 3:
        what += f", marker {labels[where[1]] if labels is not None else where[1] + 1}"
    raise TrialError(file, field_, f"{int(bad.sum())} coordinates are not physical (e.g. "
                     f"{v[tuple(where)]:.6g} m at {what}); expected positions within "
                     f"{MAX_ABS_POSITION_M:g} m of the lab origin (check the units)")


def unique_labels(labels, points, warnings):
    """Rename repeated labels "#2", "#3"... (columns are never merged).

    Parameters
    ----------
    labels : sequence of str
    points : array (F, m, 3)
        Used to say whether repeated columns hold identical data.
    warnings : list
        One warning per repeated label is appended.

    Returns
    -------
    tuple of str
    """
    out, seen, columns = list(labels), set(labels), {}
    for j, lab in enumerate(labels):
        columns.setdefault(lab, []).append(j)
    for lab, cols in columns.items():
        if len(cols) < 2:
            continue
        k = 2
        for j in cols[1:]:
            while f"{lab}#{k}" in seen:
                k += 1
            out[j] = f"{lab}#{k}"
            seen.add(out[j])
        same = all(np.array_equal(points[:, cols[0]], points[:, j], equal_nan=True)
                   for j in cols[1:])
        warnings.append(f"duplicate marker label {lab!r} in columns "
                        f"{_some(str(j + 1) for j in cols)} ({'identical' if same else 'different'}"
                        f" data); all kept, renamed {_some(repr(out[j]) for j in cols[1:])}")
    return tuple(out)


def _some(items, n=8):
    items = list(items)
    return ", ".join(items[:n]) + (f" and {len(items) - n} more" if len(items) > n else "")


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
