"""C3D motion-capture files: robust reading, writing, conversion to a Trial.

Reading never runs ezc3d in this process: ezc3d is C++ and some corrupted files make
it crash the whole process (PLATFORM.md). The header is checked here (cheap, pure
Python), then a child Python (:mod:`solver.trials.c3d_worker`, numpy + ezc3d only,
about 0.1 s to start) reads the files and hands back arrays; a crash, a hang or an
exception of the child becomes a :class:`~solver.trials.trial.TrialError` naming the
file. All interpretation (units, labels, events, rotations) happens here.

Every :class:`TrialError` raised or returned by this module carries a ``kind``
attribute: ``"missing"``, ``"unreadable"``, ``"not_c3d"``, ``"unsupported"``, ``"reader"`` (ezc3d
raised), ``"crash"``, ``"timeout"``, ``"startup"`` (the child could not start),
``"content"`` (read, but unusable) or ``"write"``.
"""

from __future__ import annotations

import os
import struct
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from . import c3d_worker
from .c3d_outputs import (
    KINDS,
    MARKER,
    angle_factor,
    classify_points,
    output_units,
    subject_parameters,
)
from .trial import (
    MAX_ABS_POSITION_M,
    MAX_RATE_HZ,
    Provenance,
    ReferencePoses,
    Trial,
    TrialError,
    check_input_file,
    check_positions,
    check_rate,
    unique_labels,
)

#: Accepted POINT:UNITS values (case-insensitive) and their factor to metres.
UNIT_FACTORS = {"mm": 1e-3, "cm": 1e-2, "dm": 1e-1, "m": 1.0, "in": 0.0254}
_UNIT_NAMES = {
    "millimeter": "mm", "millimeters": "mm", "millimetre": "mm", "millimetres": "mm",
    "centimeter": "cm", "centimeters": "cm", "centimetre": "cm", "centimetres": "cm",
    "meter": "m", "meters": "m", "metre": "m", "metres": "m",
    "inch": "in", "inches": "in",
}
ACCEPTED_UNITS = "mm, cm, dm, m, in (any case; also spelt out, e.g. millimetres)"

#: Processor-type byte of the parameter section (C3D spec: 83 + type).
PROCESSORS = {84: "Intel", 85: "DEC", 86: "SGI/MIPS"}

#: Upper bound of the seconds a child may spend on one file before it is killed.
READ_TIMEOUT = 60.0
#: Seconds allowed for a child to start (python + numpy + ezc3d: about 0.1 s).
_START_LIMIT = 30.0


# --------------------------------------------------------------------------- model
@dataclass
class C3DRotations:
    """Segment poses of a C3D ROTATION group (Visual3D, Theia3D...).

    Attributes
    ----------
    labels : tuple of str
        ROTATION:LABELS, as in the file (e.g. ``"r_thigh_4X4"``).
    rotations : array (F, n, 3, 3)
        Segment frame to global; NaN where the file marks the pose invalid.
    translations : array (F, n, 3)
        Segment origin in global, metres. The group has no units parameter: the
        values are taken in POINT:UNITS, as Visual3D and Theia3D write them.
    rate : float
        Hz.
    time : array (F,)
        Seconds, on the same clock as the points.
    """

    labels: tuple
    rotations: np.ndarray
    translations: np.ndarray
    rate: float
    time: np.ndarray


@dataclass
class C3DContent:
    """What :func:`read_c3d` found in a file, in SI units.

    Every point of the file is in :attr:`points` (markers and model outputs alike, as
    :attr:`kinds` says); :attr:`markers` and :attr:`marker_labels` are the skin markers
    only, and :attr:`outputs` the model outputs in their own units
    (:mod:`solver.trials.c3d_outputs` says how they are told apart).

    Attributes
    ----------
    file : str
    labels : tuple of str
        Point labels in file order, subject prefixes kept (``"Matt:RTHI"``); a
        repeated label gets ``"#2"``, ``"#3"``... (see :attr:`warnings`).
    file_labels : tuple of str
        The labels exactly as in the file (may repeat).
    plain_labels : tuple of str
        :attr:`labels` without the subject prefix (a label that would then collide
        with another one keeps its prefix).
    subjects : tuple of str
        Subject prefixes found (``"Matt"``).
    points : array (F, m, 3)
        Every point, multiplied by the POINT:UNITS factor (metres for markers); NaN
        for invalid samples (negative residual) and non-finite values.
    kinds : tuple of str
        Per point: ``"marker"`` or a kind of model output (``"angles"``, ``"forces"``,
        ``"moments"``, ``"powers"``, ``"scalars"``, ``"virtual"``).
    rate : float
        Hz.
    first_frame : int
        Number of the first frame, counting from 1 as C3D does.
    time : array (F,)
        Seconds: ``(first_frame - 1 + i) / rate``, the clock of the EVENT times.
    units : str
        POINT:UNITS as found ("" when missing or empty).
    unit_factor : float
        Factor applied to reach metres.
    units_note : str
        How the unit was determined (states the assumption when there was one).
    events : list of (label, time in s)
        Sorted by time; label is ``"<context> <label>"`` (``"Left Foot Strike"``).
    events_source : str
        ``"EVENT group"``, ``"header"`` or ``""``.
    rotations : C3DRotations or None
    processor : str
        ``"Intel"`` or ``"DEC"``.
    point_scale : float
        POINT:SCALE (negative: float storage; ezc3d applies it to integer data).
    manufacturer : str
    warnings : list of str
    outputs : dict kind -> {label: array (F, 3)}
        Model outputs by kind, labels as in :attr:`plain_labels`: angles in degrees,
        forces, moments, powers and scalars as stored (units in
        :attr:`output_units`), virtual points in metres; NaN where invalid.
    output_units : dict kind -> str
        Unit of each kind as the file states it ("" when it does not); angles are
        always "deg" and virtual points "m" once read.
    output_rules : dict kind -> str
        Which groups or naming conventions claimed the outputs of each kind.
    parameters : dict name -> float
        Numeric subject parameters (PROCESSING by name, SUBJECT as ``SUBJECT:name``)
        in the file's units (Plug-in Gait: mm, kg); see
        :func:`solver.trials.c3d_outputs.subject_parameters`.
    marker_sets : tuple of str
        SUBJECTS:MARKER_SETS (the lab's model or marker set, e.g.
        ``"PlugInGait"`` or ``"pyCGM2-LowerLimb_CGM21_PATELLA"``).
    """

    file: str
    labels: tuple
    file_labels: tuple
    plain_labels: tuple
    subjects: tuple
    points: np.ndarray
    rate: float
    first_frame: int
    time: np.ndarray
    units: str
    unit_factor: float
    units_note: str
    events: list = field(default_factory=list)
    events_source: str = ""
    rotations: C3DRotations | None = None
    processor: str = "Intel"
    point_scale: float = float("nan")
    manufacturer: str = ""
    warnings: list = field(default_factory=list)
    kinds: tuple = ()
    outputs: dict = field(default_factory=dict)
    output_units: dict = field(default_factory=dict)
    output_rules: dict = field(default_factory=dict)
    parameters: dict = field(default_factory=dict)
    marker_sets: tuple = ()

    def __post_init__(self):
        if len(self.kinds) != self.points.shape[1]:  # built by hand: all markers
            self.kinds = (MARKER,) * self.points.shape[1]

    @property
    def n_frames(self):
        return self.points.shape[0]

    @property
    def marker_mask(self):
        """Boolean (m,): which points are skin markers."""
        return np.array([k == MARKER for k in self.kinds], dtype=bool)

    @property
    def markers(self):
        """Skin markers only, (F, n, 3) metres."""
        return self.points[:, self.marker_mask]

    @property
    def marker_labels(self):
        """Labels (subject prefixes kept) of :attr:`markers`."""
        return tuple(lab for lab, k in zip(self.labels, self.kinds) if k == MARKER)


def _error(file, field_, problem, kind):
    err = TrialError(file, field_, problem)
    err.kind = kind
    return err


# --------------------------------------------------------------------- header check
def check_header(path):
    """Cheap checks of a C3D header, in this process, before ezc3d sees the file.

    Parameters
    ----------
    path : str or path

    Returns
    -------
    dict
        ``processor`` ("Intel" or "DEC"), ``first_frame_word`` (header word 4,
        1-based frame number) and ``size`` (bytes).

    Raises
    ------
    TrialError
        Missing file, not a C3D file, or a processor format ezc3d cannot read.
    """
    p = Path(path)
    try:
        size = check_input_file(p, "C3D", "a .c3d file")
    except TrialError as exc:
        exc.kind = ("missing" if exc.problem == "file not found" else
                    "unreadable" if exc.problem.startswith("cannot") else "not_c3d")
        raise
    try:
        f = open(p, "rb")
    except OSError as exc:
        raise _error(p, "", f"cannot be opened ({exc.strerror or exc})", "unreadable") from None
    with f:
        head = f.read(512)
        if len(head) < 512:
            raise _error(p, "header", f"not a C3D file (expected a 512-byte header block; the "
                                      f"file has {size} bytes)", "not_c3d")
        if head[1] != 0x50:
            raise _error(p, "header", f"not a C3D file (expected the C3D signature byte 0x50 "
                                      f"as the 2nd byte of the header, found {head[1]:#04x})",
                         "not_c3d")
        block = head[0]
        offset = (block - 1) * 512
        if block < 2 or offset + 4 > size:
            raise _error(p, "header", f"not a C3D file or truncated (the header points to a "
                                      f"parameter section at block {block}; the file has "
                                      f"{size // 512} blocks)", "not_c3d")
        f.seek(offset)
        n_blocks, processor = f.read(4)[2:4]
    if processor == 86:
        raise _error(p, "processor type",
                     "SGI/MIPS (big-endian) C3D files are not supported by the C3D reader "
                     "(ezc3d); convert the file to the Intel (PC) format first, e.g. with "
                     "Motion Lab Systems' C3Deditor, or re-save it with a tool that reads "
                     "SGI/MIPS files (Mokka/BTK, the Python 'c3d' package)", "unsupported")
    if processor not in PROCESSORS:
        raise _error(p, "processor type",
                     f"not a C3D file (processor type byte {processor} in the parameter "
                     "section; expected 84 Intel, 85 DEC or 86 SGI/MIPS)", "not_c3d")
    # Intel and DEC store integers little-endian.
    first_word, data_start = struct.unpack("<H", head[6:8])[0], struct.unpack("<H", head[16:18])[0]
    # ezc3d loops forever on a file cut inside its parameter section: refuse it here.
    needed = max(offset + n_blocks * 512, (data_start - 1) * 512)
    if size < needed:
        raise _error(p, "header", f"the file is truncated (its header and parameter section "
                                  f"announce at least {needed} bytes; the file has {size})",
                     "not_c3d")
    return {"processor": PROCESSORS[processor], "first_frame_word": first_word, "size": size}


def _time_limit(size, timeout):
    """Seconds allowed for one file: ``timeout``, or scaled on the size when None."""
    if timeout is not None:
        return float(timeout)
    # ezc3d reads about 50 MB/s here; the margin is more than 20-fold.
    return min(READ_TIMEOUT, 5.0 + 2.0 * size / 1e6)


_PROBLEMS = {
    "reader": "cannot be read as a C3D file ({})",
    "crash": "the file is corrupted or not a C3D file (the C3D reader crashed: {})",
    "timeout": "reading took longer than {} s and was stopped; the file is probably corrupted",
    "startup": "the C3D reader could not be started ({})",
}


# -------------------------------------------------------------------------- reading
def read_c3d(path, timeout=None):
    """Read a C3D file safely (in a child process) into SI units.

    Parameters
    ----------
    path : str or path
    timeout : float, optional
        Seconds allowed for the file before the reader is stopped (ezc3d loops
        forever on some corrupted files). Default: 5 s + 2 s per MB, at most
        :data:`READ_TIMEOUT`.

    Returns
    -------
    C3DContent

    Raises
    ------
    TrialError
        The file is missing, not a C3D file, unsupported, crashed or hung the reader,
        or holds something unusable (e.g. an unknown POINT:UNITS).
    """
    result = read_c3d_many([path], timeout=timeout)[0]
    if isinstance(result, TrialError):
        raise result
    return result


def read_c3d_many(paths, timeout=None):
    """Read several C3D files with as few child processes as possible.

    One child reads the files in turn; when a file crashes or hangs it, that file
    gets a TrialError and a new child carries on with the next ones.

    Parameters
    ----------
    paths : sequence of str or path
    timeout : float, optional
        Seconds allowed per file (default as in :func:`read_c3d`).

    Returns
    -------
    list of C3DContent or TrialError
        One entry per path, in order; errors are returned, not raised.
    """
    paths = [os.path.abspath(os.fspath(p)) for p in paths]
    results, headers, jobs = [None] * len(paths), {}, []
    for i, p in enumerate(paths):
        try:
            headers[i] = check_header(p)
            jobs.append((i, p))
        except TrialError as exc:
            results[i] = exc
    limits = {i: _time_limit(headers[i]["size"], timeout) for i, _ in jobs}
    with tempfile.TemporaryDirectory(prefix="kneemko-c3d-") as out_dir:
        while jobs:
            answered = c3d_worker.run_batch(jobs, out_dir, limits, _START_LIMIT)
            for i, (kind, *res) in answered.items():
                results[i] = (_content_or_error(paths[i], headers[i], *res) if kind == "ok" else
                              _error(paths[i], "", _PROBLEMS[kind].format(*res), kind))
            jobs = [j for j in jobs if j[0] not in answered]
    return results


def _content_or_error(path, header, arrays, meta):
    try:
        return _build_content(path, header, arrays, meta)
    except TrialError as exc:
        if not hasattr(exc, "kind"):
            exc.kind = "content"
        return exc
    except (ValueError, TypeError, KeyError, IndexError, AttributeError, ArithmeticError) as exc:
        # Corrupted parameters can have any shape; the application must get an error.
        return _error(path, "", f"unusable C3D content ({type(exc).__name__}: {exc})",
                      "content")


def _flat(value):
    """Flatten a parameter value (scalar, list, nested lists) to a list."""
    if isinstance(value, (list, tuple)):
        return [x for v in value for x in _flat(v)]
    return [value]


def _number(params, group, name, default=float("nan")):
    vals = [v for v in _flat(params.get(group, {}).get(name, [])) if isinstance(v, (int, float))]
    return float(vals[0]) if vals else default


def _units(path, point):
    """POINT:UNITS -> (found, factor, note, warning or None)."""
    if "UNITS" not in point:
        note = "POINT:UNITS is missing; assumed millimetres (mm), the usual C3D unit"
        return "", UNIT_FACTORS["mm"], note, note
    found = sorted({str(v).strip() for v in _flat(point["UNITS"]) if str(v).strip()})
    if not found:
        note = "POINT:UNITS is empty; assumed millimetres (mm), the usual C3D unit"
        return "", UNIT_FACTORS["mm"], note, note
    if len(found) > 1:
        raise _error(path, "POINT:UNITS", f"several units {found}; expected a single one of "
                                          f"{ACCEPTED_UNITS}", "content")
    key = found[0].lower()
    key = _UNIT_NAMES.get(key, key)
    if key not in UNIT_FACTORS:
        raise _error(path, "POINT:UNITS", f"unknown length unit {found[0]!r}; accepted values: "
                                          f"{ACCEPTED_UNITS}", "content")
    factor = UNIT_FACTORS[key]
    return found[0], factor, f"POINT:UNITS = {found[0]!r}; multiplied by {factor:g} to metres", None


def _labels(point, group, n, warnings, what):
    """LABELS, LABELS2... of a group, cut or padded to n entries."""
    raw, k = list(_flat(point.get("LABELS", []))), 2
    while f"LABELS{k}" in point:  # more than 255 labels continue in LABELS2...
        raw += _flat(point[f"LABELS{k}"])
        k += 1
    raw = [str(s).strip() for s in raw][:n]
    raw += [""] * (n - len(raw))
    empty = [j + 1 for j, s in enumerate(raw) if not s]
    if empty:
        warnings.append(f"{group}:LABELS gives no name to {len(empty)} of {n} {what}; named "
                        "unnamed_<column>")
    return tuple(s or f"unnamed_{j + 1}" for j, s in enumerate(raw))


def _plain_labels(labels, warnings):
    plain = [lab.rpartition(":")[2] or lab for lab in labels]
    counts = {}
    for p in plain:
        counts[p] = counts.get(p, 0) + 1
    clashes = sorted({p for p, c in counts.items() if c > 1})
    if clashes:
        warnings.append("labels that differ only by subject prefix keep it: " + ", ".join(clashes))
    subjects = tuple(dict.fromkeys(lab.rpartition(":")[0] for lab in labels if ":" in lab))
    return tuple(lab if counts[p] > 1 else p for lab, p in zip(labels, plain)), subjects


def _events(path, params, header, time, rate, warnings):
    ev = params.get("EVENT", {})
    labels = [str(s).strip() for s in _flat(ev.get("LABELS", []))]
    contexts = [str(s).strip() for s in _flat(ev.get("CONTEXTS", []))]
    used = int(_number(params, "EVENT", "USED", len(labels)))
    events, source = [], ""
    if used > 0:
        t = np.asarray(ev.get("TIMES", []), dtype=float)
        if t.ndim == 2 and t.shape[0] == 2:  # rows: minutes, seconds
            t = 60.0 * t[0] + t[1]
            n = min(used, len(labels), t.size)
            if n < used:
                warnings.append(f"EVENT:USED says {used} events, the file holds {n}")
            contexts += [""] * (n - len(contexts))
            events = [(f"{contexts[k]} {labels[k]}".strip(), float(t[k])) for k in range(n)]
            source = "EVENT group"
        else:
            warnings.append(f"EVENT:TIMES has shape {t.shape}, expected (2, n); events ignored")
    if not events:  # old files keep their events in the header only
        events = [(lab.strip(), float(t)) for lab, t in
                  zip(header.get("events_label", []), header.get("events_time", []))
                  if lab.strip() and np.isfinite(t)]
        source = "header" if events else ""
    events = [(lab, t) for lab, t in events if np.isfinite(t)]
    events.sort(key=lambda e: e[1])
    if len(time) and events:
        lo, hi = time[0] - 0.5 / rate, time[-1] + 0.5 / rate
        for lab, t in events:
            if not lo <= t <= hi:
                warnings.append(f"event {lab!r} at {t:.3f} s lies outside the frames "
                                f"({time[0]:.3f} to {time[-1]:.3f} s)")
    return events, source


def _rotations(arrays, params, header, t0, rate, factor, warnings):
    poses = arrays.get("rotations")
    if poses is None or poses.ndim != 4 or 0 in poses.shape[:2]:
        return None
    rot = params.get("ROTATION", {})
    labels = _labels(rot, "ROTATION", poses.shape[1], warnings, "poses")
    candidates = (_number(params, "ROTATION", "RATE"), header.get("rotation_rate", 0.0), rate)
    r_rate = next(float(r) for r in candidates if np.isfinite(r) and 0 < r <= MAX_RATE_HZ)
    # A pose is valid as a whole or not at all.
    poses = np.where(np.isfinite(poses).all(axis=(2, 3), keepdims=True), poses, np.nan)
    return C3DRotations(labels=labels, rotations=np.ascontiguousarray(poses[..., :3, :3]),
                        translations=np.ascontiguousarray(poses[..., :3, 3] * factor),
                        rate=float(r_rate), time=t0 + np.arange(poses.shape[0]) / r_rate)


def _build_content(path, header_check, arrays, meta):
    params, header = meta["parameters"], meta["header"]
    point = params.get("POINT", {})
    warnings = []
    units, factor, note, assumed = _units(path, point)
    if assumed:
        warnings.append(assumed)

    raw = np.asarray(arrays["points"], dtype=float)
    n_frames, n_points = raw.shape[:2]
    # A sample is valid only with its three coordinates finite.
    valid = np.isfinite(raw).all(axis=2, keepdims=True)
    raw = np.where(valid, raw, np.nan)
    pts = raw * factor
    raw_labels = _labels(point, "POINT", n_points, [], "points")
    try:
        kinds, rules = classify_points(point, raw_labels)
    except (ValueError, TypeError, AttributeError, IndexError) as exc:
        # A damaged POINT group costs the split, not the markers.
        kinds, rules = (MARKER,) * n_points, {}
        warnings.append(f"the POINT groups naming model outputs are unreadable ({exc}); "
                        "every point is taken as a marker")
    kind_arr = np.array(kinds, dtype=object)
    is_marker = kind_arr == MARKER
    # Positions: markers and virtual points; angles, forces... are numbers to read as is.
    positional = is_marker | (kind_arr == "virtual")
    # Some systems (Qualisys exports among them) write marker gaps as (0, 0, 0) with a
    # valid residual; a real marker exactly at the origin to float precision does not
    # happen. Model outputs other than positions can be exactly zero and are left alone.
    zero = np.all(raw == 0.0, axis=2) & positional[None, :]
    if (zero & is_marker[None, :]).any():
        z = zero & is_marker[None, :]
        warnings.append(f"{int(z.sum())} samples at exactly (0, 0, 0) treated as gaps "
                        f"(in {int(z.any(axis=0).sum())} markers)")
    pts[zero] = np.nan
    raw[zero] = np.nan

    rate = _number(params, "POINT", "RATE")
    if not (np.isfinite(rate) and rate > 0):
        rate = header["frame_rate"]
    elif header["frame_rate"] > 0 and abs(header["frame_rate"] - rate) > 1e-6 * rate:
        warnings.append(f"header frame rate {header['frame_rate']:g} Hz differs from "
                        f"POINT:RATE {rate:g} Hz; POINT:RATE used")
    check_rate(path, "POINT:RATE", rate)

    first_frame = int(header["first_frame"]) + 1  # ezc3d counts from 0
    if header_check["first_frame_word"] == 0:
        warnings.append("the header gives first frame 0 (C3D counts from 1); taken as 1")
    if header.get("relaid"):
        warnings.append(header["relaid"])
    long = header.get("long_frames")
    trial_first = header.get("trial_first_frame")
    if header_check["first_frame_word"] == 65535 and trial_first and trial_first > 65535:
        first_frame = int(trial_first)  # beyond the 16-bit header word: TRIAL says it
    if long and long.get("unlisted"):
        warnings.append(f"the file's data section holds about {long['unlisted']} frames but "
                        "it declares no count beyond 65535 (POINT:LONG_FRAMES, "
                        "TRIAL:ACTUAL_END_FIELD); only the first 65535 frames were read")
    elif long:
        # More frames than the 16-bit header words count: the parameters say how many.
        if long["first_frame"]:
            first_frame = int(long["first_frame"])
        note = (f"{long['frames']} frames, more than the C3D header can count (65535); "
                f"the count was taken from {long['source']}")
        if long["read"] < long["frames"]:
            note += f"; the file holds only {long['read']} of them (truncated?)"
        warnings.append(note)
        if arrays.get("rotations") is not None and np.size(arrays["rotations"]):
            warnings.append("ROTATION poses are read for the first 65535 frames only")
    time = (first_frame - 1 + np.arange(n_frames)) / rate

    file_labels = _labels(point, "POINT", n_points, warnings, "points")
    labels = unique_labels(file_labels, pts, warnings)
    plain, subjects = _plain_labels(labels, warnings)
    # Markers beyond any lab are corrupted samples (angles, forces... are not positions).
    check_positions(path, "POINT:DATA", pts[:, is_marker],
                    [lab for lab, m in zip(labels, is_marker) if m])
    outputs, out_units = _outputs(path, point, raw, kinds, plain, factor, warnings)

    marker_pts = pts[:, is_marker]
    finite = np.abs(marker_pts[np.isfinite(marker_pts)])
    if finite.size:
        typical = float(np.median(finite))
        if typical > 100.0 or 0 < typical < 1e-4:
            warnings.append(f"marker coordinates are typically {typical:.3g} m once converted "
                            f"from {units or 'the assumed mm'}; check POINT:UNITS")

    # A damaged EVENT or ROTATION group costs its own content, not the markers.
    try:
        events, source = _events(path, params, header, time, rate, warnings)
    except (ValueError, TypeError, OverflowError) as exc:
        events, source = [], ""
        warnings.append(f"the EVENT group is unreadable ({exc}); events ignored")
    try:
        rotations = _rotations(arrays, params, header, (first_frame - 1) / rate, rate, factor,
                               warnings)
    except (ValueError, TypeError, OverflowError) as exc:
        rotations = None
        warnings.append(f"the ROTATION group is unreadable ({exc}); poses ignored")
    company = [str(_flat(params.get("MANUFACTURER", {}).get(k, [""]))[0]).strip()
               for k in ("COMPANY", "SOFTWARE")]
    return C3DContent(
        file=str(path), labels=labels, file_labels=file_labels, plain_labels=plain,
        subjects=subjects, points=pts, rate=float(rate), first_frame=first_frame, time=time,
        units=units, unit_factor=factor, units_note=note, events=events, events_source=source,
        rotations=rotations, processor=header_check["processor"],
        point_scale=_number(params, "POINT", "SCALE"),
        manufacturer=" ".join(c for c in company if c), warnings=warnings, kinds=kinds,
        outputs=outputs, output_units=out_units, output_rules=rules,
        parameters=subject_parameters(params),
        marker_sets=tuple(str(v).strip() for v in _flat(params.get("SUBJECTS", {}).get(
            "MARKER_SETS", [])) if str(v).strip()))


def _outputs(path, point, raw, kinds, plain, factor, warnings):
    """{kind: {label: (F, 3)}} of the model outputs, and {kind: unit}."""
    units = output_units(point)
    a_factor, note = angle_factor(units["angles"])
    if note and "angles" in kinds:
        warnings.append(note)
    units["angles"] = "deg" if a_factor != 1.0 or not units["angles"] else units["angles"]
    v_factor = factor
    found = [str(v).strip() for v in _flat(point.get("MODELED_MARKER_UNITS", []))
             if str(v).strip()]
    if found and _unit_key(found[0]) in UNIT_FACTORS:
        v_factor = UNIT_FACTORS[_unit_key(found[0])]
    units["virtual"] = "m"
    outputs = {}
    for j, kind in enumerate(kinds):
        if kind == MARKER:
            continue
        scale = a_factor if kind == "angles" else v_factor if kind == "virtual" else 1.0
        outputs.setdefault(kind, {})[plain[j]] = np.ascontiguousarray(raw[:, j] * scale)
    bad = 0
    for v in outputs.get("virtual", {}).values():
        # A corrupted virtual point costs its own samples, not the trial.
        with np.errstate(invalid="ignore"):
            far = ~(np.abs(v) <= MAX_ABS_POSITION_M).all(axis=1) & ~np.isnan(v).any(axis=1)
        if far.any():
            v[far] = np.nan
            bad += int(far.sum())
    if bad:
        warnings.append(f"{bad} samples of virtual points lie beyond {MAX_ABS_POSITION_M:g} m "
                        "of the lab origin and were dropped")
    return {k: outputs[k] for k in KINDS if k in outputs}, units


# -------------------------------------------------------------------------- writing
def _unit_key(units):
    key = str(units).strip().lower()
    return _UNIT_NAMES.get(key, key)


#: Units written with each kind of model output (Vicon Nexus's own).
WRITE_UNITS = {"angles": "deg", "forces": "N", "moments": "Nmm", "powers": "W", "scalars": ""}
_WRITE_GROUPS = {"angles": ("ANGLES", "ANGLE"), "forces": ("FORCES", "FORCE"),
                 "moments": ("MOMENTS", "MOMENT"), "powers": ("POWERS", "POWER"),
                 "scalars": ("SCALARS", "SCALAR"), "virtual": ("MODELED_MARKERS",
                                                                 "MODELED_MARKER")}


def write_c3d(path, labels, points_m, rate, first_frame=1, events=None, units="mm",
              description=None, outputs=None, processing=None, output_units=None):
    """Write markers (and model outputs) to a C3D file (float storage, Intel format),
    atomically.

    Parameters
    ----------
    path : str or path
    labels : sequence of str
        One unique label per marker.
    points_m : array (F, m, 3)
        Metres; NaN for missing samples (written with residual -1 so that other
        tools do not read them as valid zeros).
    rate : float
        Hz.
    first_frame : int
        Number of the first frame (from 1).
    events : sequence of (label, time in s), optional
        A label starting with "Left ", "Right " or "General " is stored with that
        EVENT:CONTEXTS entry, as :func:`read_c3d` builds it.
    units : str
        POINT:UNITS to write (one of :data:`UNIT_FACTORS`).
    description : str, optional
        Stored as TRIAL:DESCRIPTION.
    outputs : dict kind -> {label: array (F, 3)}, optional
        Model outputs written after the markers as Vicon Nexus stores them: points
        listed in POINT:ANGLES, FORCES, MOMENTS, POWERS, SCALARS or MODELED_MARKERS
        (virtual points) with POINT:TYPE_GROUPS and the *_UNITS parameters. Values
        are stored as given (angles in degrees...), virtual points are metres.
    processing : dict name -> float, optional
        Subject parameters stored in the PROCESSING group (Plug-in Gait: mm).
    output_units : dict kind -> str, optional
        Units written for the kinds (default :data:`WRITE_UNITS`).

    Raises
    ------
    TrialError
        Bad arguments or a failed write (the previous file, if any, is untouched).
    """
    import ezc3d  # writing our own clean data does not need the child process

    # The reader strips labels and names empty ones: write only what reads back the same.
    labels = [str(s).strip() for s in labels]
    pts = np.asarray(points_m, dtype=float)
    key = _unit_key(units)
    groups = {}
    if outputs:
        if pts.ndim != 3 or pts.shape[2] != 3:
            raise _error(path, "points", f"expected an array (frames >= 1, markers, 3), got "
                                         f"{pts.shape}", "write")
        extra = []
        for kind, per_label in outputs.items():
            if kind not in _WRITE_GROUPS:
                raise _error(path, "outputs", f"unknown kind {kind!r}; expected one of "
                                              f"{', '.join(KINDS)}", "write")
            for lab, v in per_label.items():
                v = np.asarray(v, dtype=float)
                if v.shape != (pts.shape[0], 3):
                    raise _error(path, f"outputs.{kind}.{lab}", f"expected an array "
                                 f"({pts.shape[0]}, 3), got {v.shape}", "write")
                # Positions go through the unit like markers; other values are stored as is.
                extra.append(v if kind == "virtual" else v * UNIT_FACTORS.get(key, 1.0))
                groups.setdefault(kind, []).append(str(lab).strip())
        labels = labels + [lab for kind in groups for lab in groups[kind]]
        pts = np.concatenate([pts, np.stack(extra, axis=1)], axis=1)
    if pts.ndim != 3 or pts.shape[2] != 3 or pts.shape[0] < 1:
        raise _error(path, "points", f"expected an array (frames >= 1, markers, 3), got "
                                     f"{pts.shape}", "write")
    if len(labels) != pts.shape[1] or len(set(labels)) != len(labels) or "" in labels:
        raise _error(path, "labels", f"expected {pts.shape[1]} unique labels, none empty once "
                                     f"stripped; got {len(labels)} ({len(set(labels))} unique "
                                     "once stripped)", "write")
    if key not in UNIT_FACTORS:
        raise _error(path, "POINT:UNITS", f"unknown unit {units!r}; accepted: {ACCEPTED_UNITS}",
                     "write")
    if not (np.isfinite(rate) and 0 < rate <= MAX_RATE_HZ) or not 1 <= int(first_frame) < 2**31:
        raise _error(path, "POINT:RATE", f"expected 0 < rate <= {MAX_RATE_HZ:g} Hz and "
                                         f"first_frame >= 1, got {rate!r}, {first_frame!r}",
                     "write")
    valid = np.isfinite(pts).all(axis=2)  # (F, m)
    data = np.ones((4, pts.shape[1], pts.shape[0]))
    data[:3] = np.where(valid[..., None], pts / UNIT_FACTORS[key], 0.0).transpose(2, 1, 0)

    c = ezc3d.c3d()
    c["parameters"]["POINT"]["RATE"]["value"] = np.array([float(rate)])
    c["parameters"]["POINT"]["LABELS"]["value"] = labels
    c["parameters"]["POINT"]["UNITS"]["value"] = [key]
    c["header"]["points"]["first_frame"] = min(int(first_frame), 65535) - 1  # ezc3d: from 0
    c["data"]["points"] = data
    last = int(first_frame) + pts.shape[0] - 1
    if last > 65535:
        # The header's 16-bit frame words cannot hold the range: store it as Vicon and
        # C3D.org do (TRIAL fields as two 16-bit words, POINT:LONG_FRAMES), which
        # read_c3d and other readers (BTK, Vicon) use.
        from ezc3d import ezc3d as swig

        for name, value in (("ACTUAL_START_FIELD", int(first_frame)), ("ACTUAL_END_FIELD", last)):
            c.add_parameter("TRIAL", name, [float(value & 0xFFFF), float(value >> 16)])
            c["parameters"]["TRIAL"][name]["type"] = swig.INT
            # Integer parameters are signed 16-bit: a word above 32767 is stored negative.
            c["parameters"]["TRIAL"][name]["value"] = np.array(
                [w - 65536 if w > 32767 else w for w in (value & 0xFFFF, value >> 16)])
        c.add_parameter("POINT", "LONG_FRAMES", np.array([float(pts.shape[0])]))
    c["data"]["meta_points"] = {"residuals": np.where(valid.T, 0.0, -1.0)[None],
                                "camera_masks": np.zeros((7,) + valid.T.shape, dtype=bool)}
    for label, t in events or []:
        context, _, rest = str(label).partition(" ")
        if context not in ("Left", "Right", "General") or not rest:
            context, rest = "", str(label)
        minutes = float(np.floor(t / 60.0))  # seconds stay small: float32 keeps precision
        c.add_event([minutes, float(t) - 60.0 * minutes], context=context, label=rest)
    if groups:
        type_groups = []
        for kind, labs in groups.items():
            name, type_name = _WRITE_GROUPS[kind]
            c.add_parameter("POINT", name, labs)
            type_groups += [name, type_name]
            if kind in WRITE_UNITS:
                unit = (output_units or {}).get(kind, WRITE_UNITS[kind])
                c.add_parameter("POINT", f"{type_name}_UNITS", [unit or " "])
        c.add_parameter("POINT", "TYPE_GROUPS", type_groups)
    for name, value in (processing or {}).items():
        c.add_parameter("PROCESSING", str(name), np.array([float(value)]))
    c.add_parameter("MANUFACTURER", "SOFTWARE", ["KneeMKO"])
    if description:
        c.add_parameter("TRIAL", "DESCRIPTION", [str(description)])

    from ..files import atomic_write

    try:
        # The temporary name must end in .c3d, or ezc3d appends it.
        atomic_write(path, lambda tmp: c.write(tmp), suffix=".c3d")
    except (RuntimeError, OSError, ValueError, TypeError) as exc:
        raise _error(path, "", f"cannot write the C3D file ({exc})", "write") from exc


# --------------------------------------------------------------- trial / inspection
_SEGMENT_NAMES = {"thigh": ("thigh", "femur"), "shank": ("shank", "tibia", "shin")}


def _reference_from_rotations(rot, side):
    """ReferencePoses from ROTATION poses named like r_thigh / right_femur (or None)."""
    prefixes = ("r", "right") if side == "right" else ("l", "left")
    rotation, origin, used = {}, {}, []
    for segment, names in _SEGMENT_NAMES.items():
        wanted = {f"{p}{sep}{n}" for p in prefixes for sep in ("_", "", " ") for n in names}
        for j, lab in enumerate(rot.labels):
            if lab.lower().removesuffix("_4x4") in wanted:
                rotation[segment], origin[segment] = rot.rotations[:, j], rot.translations[:, j]
                used.append(lab)
                break
    if not rotation:
        return None
    return ReferencePoses(time=rot.time, rotation=rotation, origin=origin,
                          source=f"C3D ROTATION group ({', '.join(used)})")


def c3d_to_trial(content, path=None, segment_of=None, side="right"):
    """Build a :class:`Trial` from :func:`read_c3d` output.

    Parameters
    ----------
    content : C3DContent
    path : str or path, optional
        File recorded in the provenance (default: ``content.file``).
    segment_of : dict label -> "thigh" | "shank", optional
        Keys are plain labels (subject prefix stripped).
    side : "right" | "left"

    Returns
    -------
    Trial
        Markers are the skin markers only (:attr:`C3DContent.markers`), labelled as in
        :attr:`C3DContent.plain_labels`; model outputs go to :attr:`Trial.outputs`
        (with their time stamps and units), subject parameters to
        :attr:`Trial.subject`; ROTATION poses named like ``r_thigh``/``r_shank`` (for
        the side) become the reference poses.
    """
    prov = Provenance(file=str(path or content.file), format="C3D", units=content.units_note,
                      warnings=list(content.warnings))
    if content.subjects:
        prov.conditioning.append("subject prefix stripped from the labels: "
                                 + ", ".join(f"{s}:" for s in content.subjects))
    reference = None
    if content.rotations is not None:
        reference = _reference_from_rotations(content.rotations, side)
        if reference is not None:
            prov.reference_source = reference.source
    if content.marker_sets:
        prov.settings["c3d_marker_sets"] = list(content.marker_sets)
    if content.manufacturer:
        prov.settings["c3d_manufacturer"] = content.manufacturer
    mask = content.marker_mask
    return Trial(markers=content.points[:, mask],
                 labels=tuple(lab for lab, m in zip(content.plain_labels, mask) if m),
                 time=content.time, segment_of=dict(segment_of or {}), side=side,
                 reference=reference, events=list(content.events), provenance=prov,
                 outputs={k: dict(v) for k, v in content.outputs.items()},
                 outputs_time=np.array(content.time) if content.outputs else None,
                 outputs_units=dict(content.output_units) if content.outputs else {},
                 subject=dict(content.parameters))


def describe_c3d(content):
    """Summary of a C3D file for ``kneemko inspect`` (plain JSON-ready types).

    Returns
    -------
    dict
        file, frames, points (all), markers (skin markers), rate, first_frame,
        start_s, end_s, units {found, factor, note}, labels and plain_labels (of the
        markers), subjects, events [{label, time}], events_source, gaps {marker:
        {missing, gaps, longest_gap}}, outputs {kind: [labels]}, output_units,
        output_rules, parameters, marker_sets, rotations (labels, frames, rate) or
        None, processor, manufacturer, warnings.
    """
    c = content
    mask = c.marker_mask
    labels = c.marker_labels
    gaps = Trial(markers=c.markers, labels=labels, time=c.time).gap_report()
    rot = c.rotations
    return {
        "file": c.file, "format": "C3D", "frames": int(c.n_frames),
        "points": len(c.labels), "markers": len(labels), "rate": c.rate,
        "first_frame": c.first_frame,
        "start_s": float(c.time[0]) if c.n_frames else None,
        "end_s": float(c.time[-1]) if c.n_frames else None,
        "units": {"found": c.units, "factor": c.unit_factor, "note": c.units_note},
        "labels": list(labels),
        "plain_labels": [lab for lab, m in zip(c.plain_labels, mask) if m],
        "subjects": list(c.subjects),
        "outputs": {k: list(v) for k, v in c.outputs.items()},
        "output_units": {k: u for k, u in c.output_units.items() if k in c.outputs},
        "output_rules": dict(c.output_rules), "parameters": dict(c.parameters),
        "marker_sets": list(c.marker_sets),
        "events": [{"label": lab, "time": t} for lab, t in c.events],
        "events_source": c.events_source, "gaps": gaps,
        "rotations": None if rot is None else {"labels": list(rot.labels),
                                               "frames": int(rot.rotations.shape[0]),
                                               "rate": rot.rate},
        "processor": c.processor, "manufacturer": c.manufacturer,
        "warnings": list(c.warnings),
    }
