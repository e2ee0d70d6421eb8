"""OpenSim TRC marker files (tab-separated text).

Layout: line 1 ``PathFileType``; line 2 the names of line 3's values (DataRate,
CameraRate, NumFrames, NumMarkers, Units, ...); line 4 ``Frame#, Time`` and one label
per marker (three columns each); line 5 X1 Y1 Z1 ...; then one row per frame. Empty
fields are missing samples. Units come from the header (mm or m).
"""

from __future__ import annotations

import os

import numpy as np

from .trial import (
    Provenance,
    Trial,
    TrialError,
    check_input_file,
    check_positions,
    check_rate,
    check_time,
    unique_labels,
)

UNITS = {"mm": 1e-3, "m": 1.0, "cm": 1e-2}


def read_trc(path) -> Trial:
    """Read a TRC file into a Trial (markers in metres, time from the Time column)."""
    path = os.fspath(path)
    check_input_file(path, "text", "an OpenSim .trc text file")
    try:
        with open(path, "rb") as fh:
            raw = fh.read()
    except FileNotFoundError:
        raise TrialError(path, "", "file not found") from None
    except OSError as exc:
        raise TrialError(path, "", f"cannot be read ({exc.strerror or exc})") from None
    if b"\0" in raw[:65536]:
        raise TrialError(path, "", "not a TRC text file (binary content)")
    try:
        # utf-8-sig: a byte-order mark (Excel, Windows editors) is not part of line 1.
        text = raw.decode("utf-8-sig")
    except UnicodeDecodeError:
        text = raw.decode("latin-1")  # older Windows tools write labels in Latin-1
    del raw
    lines = text.splitlines()
    del text
    if len(lines) < 5 or not lines[0].startswith("PathFileType"):
        raise TrialError(path, "header", "not a TRC file (expected 'PathFileType' on line 1)")
    keys = lines[1].split("\t")
    vals = lines[2].split("\t")
    header = {k.strip(): v.strip() for k, v in zip(keys, vals)}
    unit = header.get("Units", "")
    unit = unit.lower() if unit.lower() in UNITS else unit  # "MM" is mm
    if unit not in UNITS:
        raise TrialError(path, "Units", f"unknown unit {unit!r}; expected one of "
                         f"{', '.join(UNITS)}")
    names = [c.strip() for c in lines[3].split("\t")[2:] if c.strip()]
    try:
        n_markers = int(header.get("NumMarkers", len(names)))
    except ValueError:
        raise TrialError(path, "NumMarkers", "expected an integer") from None
    if len(names) != n_markers:
        raise TrialError(path, "labels", f"{len(names)} labels for NumMarkers = {n_markers}")
    rows = []
    for k, line in enumerate(lines[5:], start=6):
        if not line.strip():
            continue
        cells = line.split("\t")
        cells += [""] * (2 + 3 * n_markers - len(cells))
        try:
            # One small array per row: a long file costs 8 bytes a value, not a list of floats.
            rows.append(np.array([float(c) if c.strip() else np.nan
                                  for c in cells[:2 + 3 * n_markers]]))
        except ValueError as err:
            raise TrialError(path, f"line {k}", f"non-numeric value ({err})") from None
    if not rows:
        raise TrialError(path, "data", "no frames")
    data = np.stack(rows)
    del rows
    time = check_time(path, "Time", data[:, 1])
    markers = data[:, 2:].reshape(len(data), n_markers, 3) * UNITS[unit]
    prov = Provenance(file=path, format="TRC", units=f"Units = {unit} (header)")
    names = list(unique_labels(names, markers, prov.warnings))  # renamed like C3D's
    check_positions(path, "marker data", markers, names)
    declared = header.get("DataRate")
    try:
        rate = float(declared) if declared else float("nan")
    except ValueError:
        rate = float("nan")
        prov.warn(f"DataRate {declared!r} is not a number; time taken from the Time column")
    if declared and (not np.isnan(rate) or declared.strip().lower() == "nan"):
        check_rate(path, "DataRate", rate)
    if np.isfinite(rate) and len(time) > 1:  # one frame: nothing to compare
        if abs(rate - 1.0 / np.median(np.diff(time))) <= 0.05 * rate:
            # OpenSim rounds the Time column to the millisecond: use the exact rate.
            time = time[0] + np.arange(len(time)) / rate
            prov.units += f"; time from DataRate {rate:g} Hz"
        else:
            prov.warn(f"DataRate {declared} Hz differs from the Time column; the Time column "
                      "is used")
    return Trial(markers, names, time, provenance=prov)
