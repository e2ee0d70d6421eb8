"""Calibrations that hold on real trials (issue 10; METHOD Sections 5 and 10 revised).

The parallel mechanism calibrated on a flexed trial-mean pose cannot extend to the
trial's extended frames; the "range" calibration measures it on a motion pose whose
assembly path spans the trial. Coupling curves pass through the calibration pose.
"""

from functools import cache

import numpy as np
import pytest

from solver.joint_models import make_model
from solver.kinematics import KneeKinematics, rotation_from_zxy
from solver.model import MultibodyModel
from solver.natural_coordinates import Q_from_proximal_frame, SegmentParameters
from solver.solve import solve

N_FRAMES = 121
NO_LCL = {"ACL": 1e3, "PCL": 1e4, "MCL": 1e2, "LCL": 0.0}


#: Segments as the NTU lab frames give them (an oblique shank frame, METHOD Section 10)
#: and the mechanism's true calibration pose near extension, with lab-frame offsets: the
#: combination with which a trial-mean calibration cannot reach extension on NTU trials.
THIGH = SegmentParameters(0.40)
SHANK = SegmentParameters(0.39, np.deg2rad(92.6), np.pi / 2, np.deg2rad(84.2))
U_TRUTH_CAL = np.array([0.0, -0.6, 7.8, 3.6, -1.0, -2.3])


@cache
def mechanism_trial(side):
    """A noise-free knee obeying a parallel mechanism over 0-120 deg of flexion.

    Flexion ``120 t^1.4`` (integer degrees) puts the trial mean at 50 deg; each frame's
    secondary DoFs are a row of the true mechanism's exactly closed path table. The
    study's calibration pose is the trial-mean pose (the rigid pose of the mean
    kinematics), as the reference route builds it.

    Returns
    -------
    model, truth (calibrated joint), x_true (F, 24), U_true (F, 6), x_cal (1, 24)
    """
    kin = KneeKinematics(THIGH, SHANK, side)
    truth = make_model("parallel").calibrate(kin, kin.pose_at(U_TRUTH_CAL[None]))
    table = truth.path_table
    flex = np.round(120.0 * np.linspace(0.0, 1.0, N_FRAMES) ** 1.4)
    rows = np.argmin(np.abs(table[:, 0][None] + flex[:, None]), axis=1)
    assert np.allclose(table[rows, 0], -flex, atol=1e-9)
    U_true = table[rows]
    t = np.linspace(0.0, 1.0, N_FRAMES)
    R = rotation_from_zxy(np.stack([0.3 * np.sin(2 * np.pi * t) + 0.1,
                                    0.08 * np.cos(2 * np.pi * t), 0.1 * t], axis=-1))
    o = np.stack([0.6 * t, 0.5 + 0.02 * np.sin(2 * np.pi * t), 0.05 * t], axis=-1)
    x_true = kin.x_from_U(Q_from_proximal_frame(R, o, THIGH), U_true)
    mirror = np.array([1.0, 1.0, -1.0 if side == "left" else 1.0])
    local = np.array([[0.25, 0.55, 0.30], [0.20, 0.35, 0.35], [0.30, 0.45, -0.25],
                      [-0.05, 0.60, 0.45], [0.10, -0.08, 0.12], [0.20, -0.25, 0.0],
                      [0.05, -0.90, 0.10], [0.03, -0.92, -0.10]]) * mirror
    model = MultibodyModel(kin, tuple(f"M{i}" for i in range(8)), [0] * 4 + [1] * 4, local)
    x_cal = kin.pose_at(U_true.mean(axis=0, keepdims=True))
    return model, truth, x_true, U_true, x_cal


@pytest.mark.parametrize("side", ["right", "left"])
def test_synthetic_trial_is_what_it_claims(side):
    model, truth, x_true, U_true, x_cal = mechanism_trial(side)
    kin = model.kinematics
    assert -U_true[:, 0].max() == pytest.approx(0.0, abs=1e-9)
    assert -U_true[:, 0].min() == pytest.approx(120.0)
    assert -kin.U(x_cal)[0, 0] == pytest.approx(50.0, abs=0.5)
    rows = truth.bilinear_rows(kin)
    X = x_true.reshape(-1, 8, 3)
    res = (np.sum((rows.alpha @ X) * (rows.delta @ X), -1) - rows.target) / rows.scale
    assert np.max(np.abs(res)) < 1e-9  # every frame on the mechanism


@pytest.mark.parametrize("code", ["parallel", "parallel_soft"])
@pytest.mark.parametrize("side", ["right", "left"])
def test_range_calibration_assembles_and_recovers_0_to_120_deg(code, side):
    """Regression (issue 10): calibrated at the trial-mean pose (50 deg), the mechanism
    does not reach extension; calibrated by "range" on the motion's poses it assembles
    every frame and recovers the noise-free truth exactly."""
    model, truth, x_true, U_true, x_cal = mechanism_trial(side)
    kin = model.kinematics
    markers = model.markers_from_x(x_true)
    poses = kin.pose_at(U_true)
    # The soft variant is exact where the lengths it penalises stay constant: no LCL.
    params = {"weights": NO_LCL} if code == "parallel_soft" else {}
    new = make_model(code, poses=poses, **params).calibrate(kin, x_cal)
    assert new.calibration == "range"
    lo, hi = new.flexion_range
    assert lo <= -125.0 and hi >= 5.0
    # Measured on a pose of the motion near 50 deg: the truth's own constants.
    assert -new.calibration_U[0] == pytest.approx(50.0, abs=25.0)
    for k, r in truth.radii.items():
        assert new.radii[k] == pytest.approx(r, abs=1e-12)
    for k in ("ACL", "PCL", "MCL"):  # the LCL is not kept constant by the mechanism
        assert new.lengths[k] == pytest.approx(truth.lengths[k], abs=1e-12)
    res = solve(model, new, markers)
    assert res.converged.all()
    assert np.max(np.abs(res.U - U_true)) <= 1e-6

    old = make_model(code, calibration="mean", poses=poses, **params).calibrate(kin, x_cal)
    assert old.flexion_range[1] < -10.0  # cannot extend past 10 deg of flexion
    if code == "parallel":
        res = solve(model, old, markers)
        near_extension = -U_true[:, 0] < 10.0
        assert not res.converged[near_extension].any()


def test_range_calibration_without_motion_poses_is_the_mean_one():
    model, truth, x_true, U_true, x_cal = mechanism_trial("right")
    kin = model.kinematics
    a = make_model("parallel").calibrate(kin, x_cal)
    b = make_model("parallel", calibration="mean").calibrate(kin, x_cal)
    assert a.lengths == b.lengths and a.radii == b.radii
    with pytest.raises(ValueError, match="parallel calibration"):
        make_model("parallel", calibration="static")


# ------------------------------------------------------------- shared ISB trials
ISB_TRIALS = ("CSUOHIO_running", "NTU_kneeFlex", "NTU_stepUp", "NTU_walking", "OTTAWA_walking")


@cache
def _prepared(path):
    from solver.study.run import prepare
    from solver.study.study_file import Study

    return prepare(Study.for_trial(path))


def isb(shared_data, name):
    path = shared_data / "isb_sta" / f"dataSample_{name}.mat"
    if not path.is_file():
        pytest.skip(f"{path} not found")
    p = _prepared(str(path))
    ok = np.all(np.isfinite(p.U_reference), axis=1)
    return p, p.model.kinematics.pose_at(p.U_reference[ok])


def _with_data(p):
    return np.all(np.isfinite(p.markers), axis=(1, 2))


@pytest.mark.parametrize("name", ISB_TRIALS)
def test_isb_range_calibration_assembles_every_frame(shared_data, name):
    """Every frame with marker data converges; where the trial-mean mechanism already
    spans the trial, the same pose (and so the same results) is kept."""
    p, poses = isb(shared_data, name)
    kin = p.model.kinematics
    new = make_model("parallel", poses=poses).calibrate(kin, p.x_calibration)
    old = make_model("parallel", calibration="mean").calibrate(kin, p.x_calibration)
    lo, hi = new.flexion_range
    # With the anatomical knee centre (default where LE/ME exist) no candidate's path
    # spans NTU_kneeFlex: the one covering most ends 3.3 deg short of its most extended
    # frame, which still assembles.
    assert lo <= np.nanmin(p.U_reference[:, 0]) + 5.0
    assert hi >= np.nanmax(p.U_reference[:, 0]) - 5.0
    res = solve(p.model, new, p.markers)
    data = _with_data(p)
    assert res.converged[data].all()
    # ... on the calibrated branch: inside the path's range and on it (the trial-mean
    # mechanism of NTU_kneeFlex / NTU_stepUp converges 9 / 7 frames on the other branch,
    # up to 6 / 12 deg off its path).
    U = res.U[res.converged]
    assert np.all((U[:, 0] >= lo - 1e-9) & (U[:, 0] <= hi + 1e-9))
    assert np.max(np.abs(U[:, 1:] - new.path(U[:, 0]))) < 0.05
    old_spans = (old.flexion_range[0] <= np.nanmin(p.U_reference[:, 0]) - 5.0
                 and old.flexion_range[1] >= np.nanmax(p.U_reference[:, 0]) + 5.0)
    if old_spans:
        np.testing.assert_array_equal(new.calibration_U, old.calibration_U)
    else:  # the regression of issue 10: NTU_kneeFlex 110/120, NTU_stepUp 130/136
        assert not solve(p.model, old, p.markers).converged[data].all()


def test_isb_ntu_trials_need_the_range_calibration(shared_data):
    for name in ("NTU_kneeFlex", "NTU_stepUp"):
        p, _ = isb(shared_data, name)
        old = make_model("parallel", calibration="mean").calibrate(p.model.kinematics,
                                                                   p.x_calibration)
        # It stops at least 10 deg short of the trial's most extended frame.
        assert old.flexion_range[1] < np.nanmax(p.U_reference[:, 0]) - 10.0, name


def test_isb_coupling_through_the_calibration_pose_removes_the_ier_bias(shared_data):
    """NTU_kneeFlex: Walker's absolute curves gave an IER bias of +17 deg (issue 10)."""
    p, _ = isb(shared_data, "NTU_kneeFlex")
    kin = p.model.kinematics
    bias = {}
    for mode in ("calibrated", "absolute"):
        res = solve(p.model, make_model("coupling", mode=mode).calibrate(kin, p.x_calibration),
                    p.markers)
        ok = res.converged & np.all(np.isfinite(p.U_reference), axis=1)
        e = p.to_compare(res.U)[ok] - p.U_reference[ok]
        bias[mode] = (e[:, 2] + 180.0) % 360.0 - 180.0
    assert np.mean(bias["absolute"]) > 10.0
    assert abs(np.mean(bias["calibrated"])) < 5.0
