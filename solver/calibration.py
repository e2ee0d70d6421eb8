"""Calibration: segment parameters and marker local coordinates (METHOD Sections 2, 10).

Two routes, as in the papers:

- from a static trial (R2016): natural coordinates built from the static pose's
  landmarks give the segment parameters (L, alpha, beta, gamma), each marker's local
  coordinates are its mean over the static frames, and the JCS alignment A makes the
  tibia frame coincide with the femur frame in the static pose;
- from reference bone poses (R2017, ISB trials with no static trial): the segments
  follow the reference bone frames, and each marker's local position is its mean
  over the trial in its bone frame.

Joint-model constants (hinge angles, mechanism lengths) are measured on the
calibration pose by each model's ``calibrate``.
"""

from __future__ import annotations

import numpy as np

from .kinematics import KneeKinematics
from .model import MultibodyModel
from .natural_coordinates import Q_from_bone_frame, SegmentParameters, local_coordinates


class CalibrationError(ValueError):
    """Calibration impossible (a marker never visible, a degenerate segment, ...)."""


def _marker_locals(Q_by_segment, markers, marker_segment, marker_names):
    """Mean local coordinates n (m, 3) of each marker over the frames where it is seen."""
    n = np.full((markers.shape[1], 3), np.nan)
    for j in range(markers.shape[1]):
        Q = Q_by_segment[marker_segment[j]]
        nj = local_coordinates(Q, markers[:, j])
        ok = np.all(np.isfinite(nj), axis=1)
        if not ok.any():
            raise CalibrationError(
                f"marker {marker_names[j]!r} is never visible together with its segment "
                "pose; it cannot be calibrated")
        n[j] = nj[ok].mean(axis=0)
    return n


def calibrate_from_static(x_static, markers, marker_names, marker_segment, side="right",
                          align=True, marker_weights=None):
    """Build the multi-body model from a static trial.

    Parameters
    ----------
    x_static : array (n, 24)
        Natural coordinates of thigh and shank in the static frames, built from
        landmarks (hip or virtual point, epicondyles, malleoli, axes).
    markers : array (n, m, 3)
        Skin markers in the same frames (m, NaN for missing).
    marker_names : sequence of str
    marker_segment : array (m,) of int (0 thigh, 1 shank)
    side : {"right", "left"}
    align : bool
        Use the aligned JCS of R2016 (the static pose reads zero rotation).

    Returns
    -------
    model : MultibodyModel
    x_calibration : array (n, 24)
        The calibration poses, for the joint models' own calibration.
    """
    x_static = np.atleast_2d(np.asarray(x_static, float))
    markers = np.asarray(markers, float).reshape(x_static.shape[0], -1, 3)
    thigh = SegmentParameters.from_Q(x_static[:, :12])
    shank = SegmentParameters.from_Q(x_static[:, 12:])
    kin = KneeKinematics(thigh, shank, side)
    if align:
        kin = kin.with_alignment_from(x_static)
    n = _marker_locals((x_static[:, :12], x_static[:, 12:]), markers,
                       np.asarray(marker_segment), list(marker_names))
    return MultibodyModel(kin, marker_names, marker_segment, n, marker_weights), x_static


def calibrate_from_reference(markers, marker_names, marker_segment, R_ref, t_ref, points,
                             side="right", marker_weights=None):
    """Build the multi-body model from reference bone poses (R2017, ISB STA trials).

    Parameters
    ----------
    markers : array (F, m, 3)
        Global skin markers (m).
    R_ref, t_ref : sequences of two arrays (F, 3, 3) and (F, 3)
        Thigh and shank reference bone rotations and origins (m).
    points : dict
        ``{"thigh": (P_local, D_local), "shank": (P_local, D_local)}`` in each bone
        frame (m): thigh P (hip or virtual point), thigh D and shank P (knee centre),
        shank D (ankle centre or virtual point).

    Returns
    -------
    model : MultibodyModel
    x_reference : array (F, 24)
        Reference poses in natural coordinates built with exactly these points and
        frames, so reference and estimated kinematics are comparable.
    """
    Qs = []
    for seg, name in enumerate(("thigh", "shank")):
        P_loc, D_loc = points[name]
        Qs.append(Q_from_bone_frame(R_ref[seg], t_ref[seg], P_loc, D_loc))
    x_ref = np.concatenate(Qs, axis=-1)
    ok = np.all(np.isfinite(x_ref), axis=1)
    if not ok.any():
        raise CalibrationError("the reference poses have no frame where both bones are known")
    thigh = SegmentParameters.from_Q(x_ref[ok, :12])
    shank = SegmentParameters.from_Q(x_ref[ok, 12:])
    kin = KneeKinematics(thigh, shank, side)
    n = _marker_locals(Qs, np.asarray(markers, float), np.asarray(marker_segment),
                       list(marker_names))
    return MultibodyModel(kin, marker_names, marker_segment, n, marker_weights), x_ref
