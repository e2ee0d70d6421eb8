"""Hip, knee and ankle joint centres of the conventional gait models, frame by frame.

Clinical marker sets put too few markers on the thigh for a rigid fit (Plug-in Gait:
THI and KNE only); their pipelines add the joint centres as tracked points. These are
the published constructions, vectorised over frames (every input is ``(F, 3)`` in
metres, NaN where a marker is missing; subject measurements are millimetres as the
C3D PROCESSING group and the labs state them).

- Hip: Davis et al. 1991 (Hum Mov Sci 10:575-587) as Vicon Plug-in Gait uses it
  ("Plug-in Gait Reference Guide", Vicon: pelvis from LASI, RASI and SACR or the
  mid-PSIS; ``C = 0.115 MeanLegLength - 15.3``, ``theta = 0.5 rad``, ``beta = 0.314
  rad``, ASIS-trochanter distance ``0.1288 LegLength - 48.56`` mm when not measured),
  written as pyCGM2's ``davisRegression`` (CGM 1.0); Harrington et al. 2007 (J Biomech
  40:595-602) from pelvis width and depth (and leg length: the "full" regression
  CGM 2.1+ uses, pyCGM2 ``harringtonRegression``), with the marker radius and base
  plate taken off the antero-posterior term as pyCGM2 does (Sangeux 2015, Gait Posture
  42:402-405).
- Knee and ankle: Plug-in Gait's "chord" function (Kadaba et al. 1990, J Orthop Res
  8:383-392): the centre lies in the plane of a known proximal centre, a lateral
  marker and a wand marker, at ``(width + marker diameter) / 2`` from the lateral
  marker, with the line to the lateral marker perpendicular to the line to the
  proximal centre (KJC from HJC, KNE, THI and the knee width; AJC from KJC, ANK, TIB
  and the ankle width).

Pelvis frame (Plug-in Gait): origin mid-ASIS, y from RASI to LASI (left), x anterior
in the plane of the ASIS and the posterior point (SACR, or mid-PSIS), z = x cross y
(up).
"""

from __future__ import annotations

import numpy as np

#: Plug-in Gait's marker diameter when the subject measurements do not give one (mm).
DEFAULT_MARKER_DIAMETER_MM = 14.0
#: Thickness of a marker's base plate (mm), pyCGM2's value for Harrington's correction.
BASE_PLATE_MM = 2.0
_DAVIS_THETA, _DAVIS_BETA = 0.5, 0.314  # rad (Davis 1991, Plug-in Gait)


def _unit(v):
    with np.errstate(invalid="ignore", divide="ignore"):
        return v / np.linalg.norm(v, axis=-1, keepdims=True)


def _side_sign(side):
    if side not in ("right", "left"):
        raise ValueError(f"side must be 'right' or 'left', got {side!r}")
    return 1.0 if side == "right" else -1.0


def posterior_pelvis(sacrum=None, left_psis=None, right_psis=None):
    """The pelvis's posterior point: SACR, or the mid-point of the PSIS markers.

    Frames where the sacrum marker is missing take the mid-PSIS when both PSIS are
    given (a lab may label both).
    """
    mid = None
    if left_psis is not None and right_psis is not None:
        mid = 0.5 * (np.asarray(left_psis, float) + np.asarray(right_psis, float))
    if sacrum is None:
        if mid is None:
            raise ValueError("the pelvis needs SACR or both PSIS markers")
        return mid
    s = np.asarray(sacrum, float)
    if mid is None:
        return s
    return np.where(np.isfinite(s).all(axis=-1, keepdims=True), s, mid)


def pelvis_frame(left_asis, right_asis, posterior):
    """Plug-in Gait pelvis frame per frame.

    Parameters
    ----------
    left_asis, right_asis, posterior : array (F, 3)
        LASI, RASI and SACR (or mid-PSIS), metres.

    Returns
    -------
    origin : array (F, 3)
        Mid-ASIS.
    R : array (F, 3, 3)
        Columns x (anterior), y (left), z (up).
    """
    la, ra, p = (np.asarray(a, float) for a in (left_asis, right_asis, posterior))
    origin = 0.5 * (la + ra)
    y = _unit(la - ra)
    a = origin - p
    x = _unit(a - np.sum(a * y, axis=-1, keepdims=True) * y)
    z = np.cross(x, y)
    return origin, np.stack([x, y, z], axis=-1)


def _mean_distance(a, b):
    d = np.linalg.norm(np.asarray(a, float) - np.asarray(b, float), axis=-1)
    d = d[np.isfinite(d)]
    return float(np.mean(d)) if d.size else float("nan")


def asis_trochanter_distance_mm(leg_length_mm):
    """Plug-in Gait's ASIS-trochanter distance from the leg length (mm), when unmeasured."""
    return 0.1288 * float(leg_length_mm) - 48.56


def davis1991_offset_mm(side, mean_leg_length_mm, inter_asis_mm, asis_trochanter_mm,
                        marker_diameter_mm=DEFAULT_MARKER_DIAMETER_MM):
    """Hip centre in the pelvis frame (mm): Davis 1991 as Plug-in Gait uses it.

    Returns
    -------
    array (3,)
        x anterior, y left, z up, from mid-ASIS.
    """
    s = _side_sign(side)
    c = 0.115 * mean_leg_length_mm - 15.3
    r = marker_diameter_mm / 2.0
    th, be = _DAVIS_THETA, _DAVIS_BETA
    x = c * np.cos(th) * np.sin(be) - (asis_trochanter_mm + r) * np.cos(be)
    y = -s * (inter_asis_mm / 2.0 - c * np.sin(th))  # right: towards -y
    z = -c * np.cos(th) * np.cos(be) - (asis_trochanter_mm + r) * np.sin(be)
    return np.array([x, y, z])


def davis1991_hip(left_asis, right_asis, posterior, side, mean_leg_length_mm,
                  inter_asis_mm=None, asis_trochanter_mm=None,
                  marker_diameter_mm=DEFAULT_MARKER_DIAMETER_MM):
    """Hip joint centre per frame by Davis et al. 1991 (Plug-in Gait).

    Parameters
    ----------
    left_asis, right_asis, posterior : array (F, 3)
        LASI, RASI and SACR or mid-PSIS (:func:`posterior_pelvis`), metres.
    side : {"right", "left"}
    mean_leg_length_mm : float
        Mean of the two legs' lengths (ASIS to medial malleolus), mm.
    inter_asis_mm : float, optional
        Default: the mean ASIS distance of these frames (as Plug-in Gait when the
        measurement is not entered).
    asis_trochanter_mm : float, optional
        Default: :func:`asis_trochanter_distance_mm` of the leg length.
    marker_diameter_mm : float

    Returns
    -------
    array (F, 3)
        Metres; NaN where a pelvis marker is missing.
    """
    if inter_asis_mm is None:
        inter_asis_mm = 1000.0 * _mean_distance(left_asis, right_asis)
    if asis_trochanter_mm is None:
        asis_trochanter_mm = asis_trochanter_distance_mm(mean_leg_length_mm)
    off = davis1991_offset_mm(side, mean_leg_length_mm, inter_asis_mm, asis_trochanter_mm,
                              marker_diameter_mm) / 1000.0
    origin, R = pelvis_frame(left_asis, right_asis, posterior)
    return origin + R @ off


def harrington2007_offset_mm(side, pelvis_width_mm, pelvis_depth_mm, leg_length_mm=None,
                             marker_diameter_mm=DEFAULT_MARKER_DIAMETER_MM,
                             base_plate_mm=BASE_PLATE_MM):
    """Hip centre in the pelvis frame (mm) by Harrington et al. 2007.

    With the leg length: the regression on pelvis depth, width and leg length
    (x = -0.24 PD - 9.9, y = -0.16 PW - 0.04 LL - 7.1, z = 0.28 PD + 0.16 PW + 7.9,
    CGM 2.1+); without: the pelvis width and depth regression (x = -0.24 PD - 9.9,
    y = -0.30 PW - 10.9, z = 0.33 PW + 7.3). x is then moved back by the marker radius
    and base plate (the ASIS markers stand off the bone).

    Returns
    -------
    array (3,)
        x anterior, y left, z up (the Plug-in Gait pelvis frame), from mid-ASIS.
    """
    s = _side_sign(side)
    if leg_length_mm is None:
        ap, si, ml = (-0.24 * pelvis_depth_mm - 9.9, -0.30 * pelvis_width_mm - 10.9,
                      0.33 * pelvis_width_mm + 7.3)
    else:
        ap = -0.24 * pelvis_depth_mm - 9.9
        si = -0.16 * pelvis_width_mm - 0.04 * leg_length_mm - 7.1
        ml = 0.28 * pelvis_depth_mm + 0.16 * pelvis_width_mm + 7.9
    ap -= marker_diameter_mm / 2.0 + base_plate_mm
    # Harrington's z points right: the Plug-in Gait y (left) is its opposite.
    return np.array([ap, -s * ml, si])


def harrington2007_hip(left_asis, right_asis, posterior, side, leg_length_mm=None,
                       pelvis_width_mm=None, pelvis_depth_mm=None,
                       marker_diameter_mm=DEFAULT_MARKER_DIAMETER_MM,
                       base_plate_mm=BASE_PLATE_MM):
    """Hip joint centre per frame by Harrington et al. 2007 (CGM 2.x).

    Parameters
    ----------
    left_asis, right_asis, posterior : array (F, 3)
        Metres; ``posterior`` is the mid-PSIS (or SACR).
    side : {"right", "left"}
    leg_length_mm : float, optional
        Mean leg length; without it the width-and-depth regression is used.
    pelvis_width_mm, pelvis_depth_mm : float, optional
        Default: the mean ASIS distance and the mean distance from mid-ASIS to the
        posterior point over these frames (one value per trial, as pyCGM2 measures
        them once in the static).
    marker_diameter_mm, base_plate_mm : float

    Returns
    -------
    array (F, 3)
        Metres.
    """
    origin, R = pelvis_frame(left_asis, right_asis, posterior)
    if pelvis_width_mm is None:
        pelvis_width_mm = 1000.0 * _mean_distance(left_asis, right_asis)
    if pelvis_depth_mm is None:
        pelvis_depth_mm = 1000.0 * _mean_distance(origin, posterior)
    off = harrington2007_offset_mm(side, pelvis_width_mm, pelvis_depth_mm, leg_length_mm,
                                   marker_diameter_mm, base_plate_mm) / 1000.0
    return origin + R @ off


def chord(offset_m, proximal, lateral, plane):
    """Plug-in Gait's chord function, per frame.

    The point P in the plane of ``proximal``, ``lateral`` and ``plane`` such that
    ``|P - lateral| = offset_m`` and ``(proximal - P)`` is perpendicular to
    ``(lateral - P)``, on the side of the line proximal-lateral away from ``plane``
    (the wand marker is lateral on the segment; the joint centre is medial of the
    lateral marker).

    Parameters
    ----------
    offset_m : float or array (F,)
        ``(width + marker diameter) / 2`` in metres.
    proximal : array (F, 3)
        The known joint centre above (HJC for the knee, KJC for the ankle).
    lateral : array (F, 3)
        The lateral marker (KNE, ANK).
    plane : array (F, 3)
        The wand marker (THI, TIB).

    Returns
    -------
    array (F, 3)
        NaN where an input is missing or the offset is not shorter than the distance
        from the lateral marker to the proximal centre.
    """
    prox, lat, pl = (np.asarray(a, float) for a in (proximal, lateral, plane))
    off = np.asarray(offset_m, float)[..., None]
    d = np.linalg.norm(prox - lat, axis=-1, keepdims=True)
    y = _unit(prox - lat)
    k = pl - lat
    z = _unit(k - np.sum(k * y, axis=-1, keepdims=True) * y)  # in-plane, towards the wand
    with np.errstate(invalid="ignore", divide="ignore"):
        cos = off / d  # right angle at P: |P - lateral| = d cos(angle at the lateral marker)
        sin = np.sqrt(1.0 - cos ** 2)
    return lat + off * (cos * y - sin * z)
