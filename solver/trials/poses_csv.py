"""Reference bone poses as CSV, and poses fitted to bone-pin marker clusters.

CSV layout (one row per frame and segment, header required, ``#`` comment lines
allowed before it)::

    time_s,segment,r11,r12,r13,r21,r22,r23,r31,r32,r33,origin_x_mm,origin_y_mm,origin_z_mm

- ``segment`` is ``thigh`` or ``shank``;
- the rotation is either the nine elements of R (bone frame to global) row by row
  (``r11 .. r33``) or a unit quaternion ``qw,qx,qy,qz`` (scalar first);
- the origin columns end in ``_mm`` or ``_m`` and give the unit;
- a missing pose is an empty or ``nan`` field.

Both segments must share the same time stamps.
"""

from __future__ import annotations

import csv
import io
import os

import numpy as np

from ..files import atomic_write_text
from .trial import (
    SEGMENTS,
    ReferencePoses,
    TrialError,
    check_input_file,
    check_positions,
    check_time,
)

R_COLS = [f"r{i}{j}" for i in (1, 2, 3) for j in (1, 2, 3)]
Q_COLS = ["qw", "qx", "qy", "qz"]


def quaternion_to_matrix(q):
    """Rotation matrices (..., 3, 3) from unit quaternions (..., 4), scalar first."""
    q = np.asarray(q, float)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    w, x, y, z = np.moveaxis(q, -1, 0)
    return np.stack([
        1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w),
        2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w),
        2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y),
    ], axis=-1).reshape(q.shape[:-1] + (3, 3))


#: Largest accepted deviation of a quaternion's norm from 1 (values written with
#: four decimals stay well within it; a zero or unnormalised quaternion does not).
QUATERNION_NORM_TOLERANCE = 1e-3


def _rows(path):
    """Header and data rows of the CSV, streamed (comment and blank lines skipped)."""
    check_input_file(path, "text", "a reference-pose CSV file")
    try:
        # utf-8-sig: Excel starts its CSV with a byte-order mark; newline="" lets the
        # csv module take CRLF line ends as they come.
        with open(path, newline="", encoding="utf-8-sig") as fh:
            lines = (ln for ln in fh if ln.strip() and not ln.lstrip().startswith("#"))
            reader = csv.reader(lines)
            header = next(reader, None)
            if header is None:
                raise TrialError(path, "", "no header and no data rows (expected "
                                 f"{_LAYOUT})")
            yield [h.strip() for h in header]
            yield from reader
    except FileNotFoundError:
        raise TrialError(path, "", "file not found") from None
    except UnicodeDecodeError:
        raise TrialError(path, "", f"not a text CSV file (expected {_LAYOUT})") from None
    except csv.Error as exc:
        raise TrialError(path, "", f"not a readable CSV file ({exc})") from None
    except OSError as exc:
        raise TrialError(path, "", f"cannot be read ({exc.strerror or exc})") from None


_LAYOUT = ("the reference-pose CSV layout: time_s,segment,r11..r33 or qw..qz,"
           "origin_*_mm")


def read_poses_csv(path):
    """Read reference poses from the documented CSV layout.

    Raises
    ------
    TrialError
        Missing file or not a regular file, missing columns, unknown segment, a
        segment missing, non-numeric values, time stamps that are not finite and
        increasing or differ between segments, rotations that are not rotations
        (zero or unnormalised quaternions among them), non-physical origins.
    """
    path = os.fspath(path)
    rows = _rows(path)
    header = next(rows)
    col = {name: k for k, name in enumerate(header)}
    cols = set(col)
    rot = R_COLS if set(R_COLS) <= cols else Q_COLS if set(Q_COLS) <= cols else None
    if rot is None:
        raise TrialError(path, "header", "expected rotation columns r11..r33 (row by row) or "
                         f"qw,qx,qy,qz; found {', '.join(sorted(cols))}")
    unit = next((u for u in ("mm", "m") if {f"origin_{a}_{u}" for a in "xyz"} <= cols), None)
    if unit is None:
        raise TrialError(path, "header", "expected origin columns origin_x_mm, origin_y_mm, "
                         "origin_z_mm (or _m)")
    if not {"time_s", "segment"} <= cols:
        raise TrialError(path, "header", "expected columns time_s and segment")
    wanted = [col[c] for c in ["time_s"] + rot + [f"origin_{a}_{unit}" for a in "xyz"]]
    i_seg = col["segment"]
    by_seg = {s: [] for s in SEGMENTS}
    for k, row in enumerate(rows):
        row += [""] * (len(header) - len(row))
        seg = row[i_seg].strip().lower()
        if seg not in by_seg:
            raise TrialError(path, f"row {k + 2} segment",
                             f"unknown segment {row[i_seg]!r}; expected thigh or shank")
        try:
            vals = [float(row[c]) if row[c].strip() else np.nan for c in wanted]
        except ValueError as err:
            raise TrialError(path, f"row {k + 2}", f"non-numeric value ({err})") from None
        by_seg[seg].append(np.array(vals))
    present = [s for s in SEGMENTS if by_seg[s]]
    if not present:
        raise TrialError(path, "", "no data rows")
    if len(present) < 2:
        absent = next(s for s in SEGMENTS if s not in present)
        raise TrialError(path, "segment", f"only {present[0]} rows; expected rows for both "
                         f"the thigh and the shank (no {absent} pose, so no knee kinematics)")
    arrays = {s: np.stack(by_seg[s]) for s in present}
    del by_seg
    times = [arrays[s][:, 0] for s in present]
    for s, t in zip(present, times):
        check_time(path, f"time_s ({s} rows)", t)
    if len(times[0]) != len(times[1]) or not np.allclose(times[0], times[1]):
        raise TrialError(path, "time_s", "thigh and shank rows must have the same time stamps")
    time = times[0]
    scale = 1e-3 if unit == "mm" else 1.0
    rotation, origin = {}, {}
    for s in present:
        a = arrays[s]
        if rot is R_COLS:
            R = a[:, 1:10].reshape(-1, 3, 3)
        else:
            norm = np.linalg.norm(a[:, 1:5], axis=1)
            bad = np.flatnonzero(np.isfinite(norm)
                                 & (np.abs(norm - 1.0) > QUATERNION_NORM_TOLERANCE))
            if bad.size:
                raise TrialError(path, f"{s} qw,qx,qy,qz", f"{bad.size} quaternions are not "
                                 f"unit quaternions (e.g. norm {norm[bad[0]]:.6g} at "
                                 f"{time[bad[0]]:g} s); expected norm 1 within "
                                 f"{QUATERNION_NORM_TOLERANCE:g}")
            R = quaternion_to_matrix(a[:, 1:5])
        ok = np.all(np.isfinite(R), axis=(1, 2))
        err = np.abs(R[ok] @ np.swapaxes(R[ok], 1, 2) - np.eye(3)).max() if ok.any() else 0.0
        if err > 1e-3 or (ok.any() and np.any(np.linalg.det(R[ok]) < 0)):
            raise TrialError(path, f"{s} rotation", "rows are not rotation matrices "
                             f"(orthonormality error {err:.2g}, expected < 1e-3)")
        rotation[s] = R
        origin[s] = check_positions(path, f"{s} origin_*_{unit}", a[:, -3:] * scale)
    return ReferencePoses(time, rotation, origin, source=f"CSV {os.path.basename(path)}")


def write_poses_csv(path, poses, unit="mm", comment=None):
    """Write reference poses (rotation row by row) atomically (temp file, then rename).

    Raises
    ------
    TrialError
        A segment missing, or time stamps or origins that :func:`read_poses_csv` would
        refuse (nothing is written: KneeMKO reads every file it writes).
    """
    path = os.fspath(path)
    absent = [s for s in SEGMENTS if s not in poses.rotation or s not in poses.origin]
    if absent:
        raise TrialError(path, "segment", f"no {' or '.join(absent)} pose to write; a "
                         "reference-pose CSV holds both the thigh and the shank")
    check_time(path, "time_s", poses.time)
    for s in SEGMENTS:
        check_positions(path, f"{s} origin", poses.origin[s])
    scale = 1e3 if unit == "mm" else 1.0
    header = ["time_s", "segment"] + R_COLS + [f"origin_{a}_{unit}" for a in "xyz"]
    buf = io.StringIO()
    if comment:
        for line in str(comment).splitlines():
            buf.write(f"# {line}\n")
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(header)
    for i, t in enumerate(poses.time):
        for s in SEGMENTS:
            if s not in poses.rotation:
                continue
            R, o = poses.rotation[s][i], poses.origin[s][i] * scale
            w.writerow([repr(float(t)), s] + [repr(float(v)) for v in R.ravel()]
                       + [repr(float(v)) for v in o])
    atomic_write_text(path, buf.getvalue())


def fit_cluster_poses(local, markers):
    """Rigid pose of a bone-pin cluster in every frame (least squares, SVD).

    Parameters
    ----------
    local : array (k, 3)
        Cluster markers in the bone frame (m).
    markers : array (F, k, 3)
        Measured cluster markers (m), NaN for missing.

    Returns
    -------
    R : array (F, 3, 3), t : array (F, 3), residual_mm : array (F,)
        NaN where fewer than three markers are visible.
    """
    from ..kinematics import rigid_fit

    local = np.asarray(local, float)
    markers = np.asarray(markers, float)
    vis = np.all(np.isfinite(markers), axis=2)
    w = vis.astype(float)
    n = w.sum(1)
    ok = n >= 3
    ns = np.where(n > 0, n, 1.0)[:, None]
    r = np.where(vis[..., None], markers, 0.0)
    R, t = rigid_fit(local, markers, w)
    pred = np.einsum("fij,kj->fki", R, local) + t[:, None]
    res = np.sqrt(np.sum(w * np.sum((pred - r) ** 2, -1), 1) / ns[:, 0]) * 1e3
    R[~ok], t[~ok], res[~ok] = np.nan, np.nan, np.nan
    return R, t, res
