"""A small generator of noise-free knee trials in which the knee obeys a chosen model.

The thigh moves along a smooth path; the knee flexes from extension to about 70 deg
and its secondary DoFs follow the chosen model exactly:

- none: every DoF moves; spherical: rotations move, displacements are zero;
- hinge: adduction and internal rotation constant, no displacement;
- parallel / parallel_soft: the mechanism's closure solved at each flexion angle;
- coupling: Walker's curves; elastic: the secondary DoFs equal U0.

Markers are rigidly attached (no soft tissue artefact) unless ``noise_mm`` is set,
so the true poses are the exact optimum of that model (the elastic one has zero
penalty at U0, the soft parallel one zero penalty when the lengths it penalises
stay constant).

The soft parallel trial closes the hard R2016 mechanism (ACL, PCL and MCL constant),
along which the LCL shortens by up to 1.6 mm. With R2017's weights (the default) the
LCL is penalised, so the truth is not that model's optimum: the solution lies up to
0.02 deg off it (only the frames at extension, where the LCL has its calibrated
length, are exact), and an independent SLSQP solution agrees with it. It is a known
answer with the LCL's weight set to 0 (``joint_params={"weights": {..., "LCL": 0}}``).
With all four weights it cannot be made one by keeping the penalised lengths constant:
four constant lengths and two contacts leave the knee no degree of freedom.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..joint_models import make_model
from ..joint_models.coupling import coupled_secondary
from ..kinematics import KneeKinematics, rotation_from_zxy
from ..model import MultibodyModel
from ..natural_coordinates import Q_from_proximal_frame, SegmentParameters, points_from_Q
from ..stiffness import r2016_neutral_pose

THIGH_MARKERS = ("T1", "T2", "T3", "T4", "LE", "ME")
SHANK_MARKERS = ("S1", "S2", "S3", "S4")


@dataclass
class SyntheticTrial:
    """A generated trial: the model, its calibration pose and the true poses."""

    model: MultibodyModel
    joint: object  # calibrated KneeModel
    x_true: np.ndarray  # (F, 24)
    U_true: np.ndarray  # (F, 6)
    markers: np.ndarray  # (F, m, 3), metres
    x_calibration: np.ndarray  # (1, 24)
    time: np.ndarray


def default_segments(oblique=True):
    """Thigh and shank parameters; ``oblique`` uses non-right angles to exercise B and B'."""
    if oblique:
        return (SegmentParameters(0.42, np.deg2rad(86.0), np.deg2rad(91.5), np.deg2rad(89.0)),
                SegmentParameters(0.40, np.deg2rad(92.0), np.deg2rad(88.0), np.deg2rad(90.5)))
    return SegmentParameters(0.42), SegmentParameters(0.40)


def _marker_layout(rng):
    """Local coordinates n of thigh and shank markers (non-coplanar clusters)."""
    thigh = np.array([[0.25, 0.55, 0.30], [0.20, 0.35, 0.35], [0.30, 0.45, -0.25],
                      [-0.05, 0.60, 0.45], [0.0, 0.02, 0.12], [0.0, 0.01, -0.12]])
    shank = np.array([[0.10, -0.08, 0.12], [0.20, -0.25, 0.0], [0.05, -0.90, 0.10],
                      [0.03, -0.92, -0.10]])
    thigh = thigh + rng.normal(0, 0.01, thigh.shape)
    shank = shank + rng.normal(0, 0.01, shank.shape)
    return thigh, shank


def _thigh_path(t, rng):
    """Femur frame rotations and knee-centre positions along a smooth path."""
    ang = np.stack([0.3 * np.sin(2 * np.pi * t) + 0.1, 0.08 * np.cos(2 * np.pi * t),
                    0.15 * np.sin(4 * np.pi * t + 0.4)], axis=-1)
    base = rotation_from_zxy(rng.normal(0, 0.3, 3))
    R = base @ rotation_from_zxy(ang)
    o = np.stack([0.6 * t, 0.5 + 0.02 * np.sin(2 * np.pi * t), 0.05 * np.cos(2 * np.pi * t)],
                 axis=-1)
    return R, o


def _closure(kin, x_thigh, theta1, U_guess, rows_fn, iterations=30):
    """Secondary DoFs satisfying ``rows_fn(x) = 0`` at each extension angle (vectorised Newton)."""
    U = np.array(U_guess, dtype=float)
    h = 1e-6
    for _ in range(iterations):
        U[:, 0] = theta1
        x = kin.x_from_U(x_thigh, U)
        f = rows_fn(x)
        J = np.empty(f.shape + (5,))
        for k in range(5):
            Up = U.copy()
            Up[:, k + 1] += h
            J[..., k] = (rows_fn(kin.x_from_U(x_thigh, Up)) - f) / h
        step = np.linalg.solve(J, -f[..., None])[..., 0]
        U[:, 1:] += step
        if np.max(np.abs(step)) < 1e-12:
            break
    return U


def make_trial(model_code="none", n_frames=100, seed=0, noise_mm=0.0, side="right",
               oblique=True, joint_params=None):
    """Generate a noise-free (or noisy) trial in which the knee obeys ``model_code``.

    Parameters
    ----------
    model_code : str
        One of the codes of :data:`solver.joint_models.MODELS`.
    n_frames : int
    seed : int
    noise_mm : float
        Standard deviation of white noise added to every marker coordinate (mm).
    side : {"right", "left"}
    oblique : bool
        Segment angles different from 90 deg.
    joint_params : dict, optional
        Parameters of the joint model (e.g. ``{"w": 0}`` for the elastic model).

    Returns
    -------
    SyntheticTrial
    """
    rng = np.random.default_rng(seed)
    thigh, shank = default_segments(oblique)
    kin = KneeKinematics(thigh, shank, side)
    t = np.linspace(0.0, 1.0, n_frames)
    Rf, oD = _thigh_path(t, rng)
    x_thigh = Q_from_proximal_frame(Rf, oD, thigh)

    flex = 35.0 * (1.0 - np.cos(2 * np.pi * t))  # flexion, degrees, 0..70
    theta1 = -flex
    U = np.zeros((n_frames, 6))
    U[:, 0] = theta1
    joint = make_model(model_code, **(joint_params or {}))
    # Calibration pose: full extension, frame 0's thigh.
    x_cal = kin.x_from_U(x_thigh[:1], np.zeros((1, 6)))

    if model_code == "none":
        U[:, 1] = 3.0 * np.sin(2 * np.pi * t)
        U[:, 2] = -8.0 * np.sin(np.pi * t)
        U[:, 3:] = np.stack([2.0 * np.sin(2 * np.pi * t), 5.0 * np.sin(np.pi * t),
                             -3.0 * np.sin(np.pi * t)], axis=-1)
    elif model_code == "spherical":
        U[:, 1] = 3.0 * np.sin(2 * np.pi * t)
        U[:, 2] = -8.0 * np.sin(np.pi * t)
    elif model_code == "hinge":
        U[:, 1], U[:, 2] = 2.0, -3.0
        x_cal = kin.x_from_U(x_thigh[:1], np.array([[0.0, 2.0, -3.0, 0, 0, 0]]))
    elif model_code == "coupling":
        U[:, 1:] = coupled_secondary(theta1)
    elif model_code == "elastic":
        U0 = np.atleast_2d(joint.U0)[0]
        U[:, 1:] = U0[1:]
    elif model_code in ("parallel", "parallel_soft"):
        hard = make_model("parallel").calibrate(kin, x_cal)
        rows = hard.bilinear_rows(kin)

        def rows_fn(x):
            X = x.reshape(x.shape[:-1] + (8, 3))
            return np.sum((rows.alpha @ X) * (rows.delta @ X), -1) - rows.target

        U = _closure(kin, x_thigh, theta1, U, rows_fn)
    else:
        raise ValueError(f"unknown model {model_code!r}")

    x_true = kin.x_from_U(x_thigh, U)
    joint = joint.calibrate(kin, x_cal)
    n_t, n_s = _marker_layout(rng)
    mb = MultibodyModel(kin, THIGH_MARKERS + SHANK_MARKERS,
                        [0] * len(THIGH_MARKERS) + [1] * len(SHANK_MARKERS),
                        np.vstack([n_t, n_s]))
    markers = np.concatenate([points_from_Q(x_true[:, :12], n_t),
                              points_from_Q(x_true[:, 12:], n_s)], axis=1)
    if noise_mm:
        markers = markers + rng.normal(0.0, noise_mm / 1000.0, markers.shape)
    return SyntheticTrial(mb, joint, x_true, kin.U(x_true), markers, x_cal, t)


def default_U0():
    """The R2016 neutral pose (used by the elastic model's known-answer trial)."""
    return r2016_neutral_pose()
