"""Reference bone poses from other sources: bone-pin marker clusters, C3D ROTATION groups.

Bone pins: each pin cluster is fitted (least squares, SVD) to its pose in a static
frame, and the segment frame built in that static frame (from landmarks) is carried
by the cluster's motion. The reference poses are then in exactly the segment frames
the model uses, so reference and estimated kinematics are comparable.
"""

from __future__ import annotations

import numpy as np

from ..natural_coordinates import SegmentParameters, frame
from .poses_csv import fit_cluster_poses
from .trial import SEGMENTS, ReferencePoses, Trial, TrialError


def reference_from_pin_clusters(trial: Trial, pins, static_x, static_pins):
    """Reference poses of thigh and shank carried by bone-pin clusters.

    Parameters
    ----------
    trial : Trial
        Dynamic trial containing the pin markers.
    pins : dict segment -> list of labels
        Pin-cluster markers of each bone (at least three).
    static_x : array (24,)
        Natural coordinates ``[Q_thigh, Q_shank]`` in the static pose (from landmarks).
    static_pins : dict segment -> array (k, 3)
        The pin markers in the static pose (m), same order as ``pins``.

    Returns
    -------
    ReferencePoses
        Segment frames (origin P, X = u) over the trial's time stamps, with the fit
        residual (mm) per frame.
    """
    f = trial.provenance.file
    rotation, origin, residual = {}, {}, {}
    for seg in SEGMENTS:
        labels = pins.get(seg, [])
        if len(labels) < 3:
            raise TrialError(f, f"pins.{seg}", f"expected at least three pin markers, got "
                             f"{len(labels)}")
        local = np.asarray(static_pins[seg], float)
        if local.shape != (len(labels), 3) or not np.all(np.isfinite(local)):
            raise TrialError(f, f"pins.{seg}", "the static pose must have every pin marker")
        Rc, tc, res = fit_cluster_poses(local, np.stack([trial.marker(lab) for lab in labels],
                                                        axis=1))
        Q = np.asarray(static_x, float)[12 * SEGMENTS.index(seg):12 * SEGMENTS.index(seg) + 12]
        R0, o0 = frame(Q, SegmentParameters.from_Q(Q))
        rotation[seg] = Rc @ R0
        origin[seg] = (Rc @ o0[:, None])[..., 0] + tc
        residual[seg] = res
    return ReferencePoses(trial.time.copy(), rotation, origin, source="bone-pin clusters "
                          "(least-squares rigid fit)", residual_mm=residual)


def reference_from_rotation_group(rotations, translations, time, labels, thigh, shank,
                                  file=""):
    """Reference poses from a C3D ROTATION group (4x4 segment poses per frame).

    Parameters
    ----------
    rotations : array (F, n, 3, 3)
    translations : array (F, n, 3), metres
    time : array (F,)
    labels : sequence of str
        The n segment names of the group.
    thigh, shank : str
        Which of them are the femur and the tibia.
    """
    labels = list(labels)
    out_r, out_o = {}, {}
    for seg, name in (("thigh", thigh), ("shank", shank)):
        if name not in labels:
            raise TrialError(file, "ROTATION:LABELS", f"no segment named {name!r}; the group "
                             f"has {', '.join(labels)}")
        k = labels.index(name)
        out_r[seg] = np.asarray(rotations)[:, k]
        out_o[seg] = np.asarray(translations)[:, k]
    return ReferencePoses(np.asarray(time, float), out_r, out_o, source="C3D ROTATION group")


def segment_in_bone_frames(x_static, static_poses, static_time=None):
    """Each segment's natural coordinates expressed in its bone frame, from a static trial.

    Parameters
    ----------
    x_static : array (n, 24)
        The model's segments in the static frames.
    static_poses : ReferencePoses
        Bone poses during the static trial (same frames, or the first n).

    Returns
    -------
    dict segment -> (u_local, P_local, D_local, w_local), each (3,), averaged over frames.
    """
    x = np.atleast_2d(np.asarray(x_static, float))
    n = min(len(x), static_poses.n_frames)
    out = {}
    for s, seg in enumerate(SEGMENTS):
        R = static_poses.rotation[seg][:n]
        o = static_poses.origin[seg][:n]
        Q = x[:n, 12 * s:12 * s + 12]
        Rt = np.swapaxes(R, 1, 2)
        loc = [np.nanmean((Rt @ Q[:, 3 * k:3 * k + 3, None])[..., 0]
                          - (0 if k in (0, 3) else (Rt @ o[..., None])[..., 0]), axis=0)
               for k in range(4)]
        out[seg] = tuple(loc)
    return out


def x_from_bone_frames(poses, local):
    """Natural coordinates (F, 24) of the segments carried by bone poses."""
    cols = []
    for seg in SEGMENTS:
        R, o = poses.rotation[seg], poses.origin[seg]
        u, P, D, w = local[seg]
        cols += [R @ u, (R @ P) + o, (R @ D) + o, R @ w]
    return np.concatenate(cols, axis=-1)
