"""Calibration from a static trial (R2016) and from reference bone poses (R2017)."""

import numpy as np
import pytest

from solver.calibration import CalibrationError, calibrate_from_reference, calibrate_from_static
from solver.natural_coordinates import frame, proximal_frame
from solver.solve import solve
from solver.synthetic import make_trial


def test_static_calibration_recovers_the_generating_model():
    tr = make_trial("spherical", 30, seed=4)
    mb = tr.model
    # A static trial: a few frames of the calibration pose (full extension).
    x_static = np.repeat(tr.x_calibration, 5, axis=0)
    markers = mb.markers_from_x(x_static)
    model, x_cal = calibrate_from_static(x_static, markers, mb.marker_names,
                                         mb.marker_segment, align=True)
    for got, want in zip(model.segments, mb.segments):
        assert got.length == pytest.approx(want.length, abs=1e-12)
        assert got.alpha == pytest.approx(want.alpha, abs=1e-9)
        assert got.beta == pytest.approx(want.beta, abs=1e-9)
        assert got.gamma == pytest.approx(want.gamma, abs=1e-9)
    np.testing.assert_allclose(model.marker_local, mb.marker_local, atol=1e-12)
    # The aligned JCS reads zero rotation in the static pose.
    U = model.kinematics.U(x_static)
    np.testing.assert_allclose(U[:, :3], 0.0, atol=1e-9)
    # The calibrated model then recovers the dynamic trial exactly.
    res = solve(model, tr.joint, tr.markers)
    assert res.converged.all()
    np.testing.assert_allclose(res.x, tr.x_true, atol=1e-9)


def test_static_calibration_averages_noisy_frames():
    tr = make_trial("none", 10, seed=5)
    mb = tr.model
    rng = np.random.default_rng(0)
    x_static = np.repeat(tr.x_calibration, 200, axis=0)
    markers = mb.markers_from_x(x_static) + rng.normal(0, 1e-3, (200, len(mb.marker_names), 3))
    model, _ = calibrate_from_static(x_static, markers, mb.marker_names, mb.marker_segment)
    # Local coordinates are means over the static: errors shrink like 1/sqrt(n).
    pos_err = np.abs(mb.markers_from_x(tr.x_calibration) - model.markers_from_x(tr.x_calibration))
    assert pos_err.max() < 4 * 1e-3 / np.sqrt(200) * 3


def test_reference_calibration_uses_mean_marker_position_in_bone_frame():
    tr = make_trial("hinge", 40, seed=6, oblique=False)
    mb, kin = tr.model, tr.model.kinematics
    Rt, ot = frame(tr.x_true[:, :12], kin.thigh)
    Rs, os_ = frame(tr.x_true[:, 12:], kin.shank)
    # Bone frames = segment frames here (right angles): P at the origin, D down -Y.
    points = {"thigh": (np.zeros(3), np.array([0.0, -kin.thigh.length, 0.0])),
              "shank": (np.zeros(3), np.array([0.0, -kin.shank.length, 0.0]))}
    model, x_ref = calibrate_from_reference(tr.markers, mb.marker_names, mb.marker_segment,
                                            (Rt, Rs), (ot, os_), points)
    np.testing.assert_allclose(x_ref, tr.x_true, atol=1e-12)
    np.testing.assert_allclose(model.marker_local, mb.marker_local, atol=1e-12)
    assert model.kinematics.thigh.length == pytest.approx(kin.thigh.length)
    # The proximal frame of the thigh is the femur frame of the JCS.
    Rf, _ = proximal_frame(x_ref[:, :12], model.kinematics.thigh)
    np.testing.assert_allclose(Rf @ np.swapaxes(Rf, 1, 2), np.broadcast_to(np.eye(3), Rf.shape),
                               atol=1e-12)


def test_reference_calibration_rejects_a_marker_never_seen():
    tr = make_trial("none", 10, seed=7, oblique=False)
    mb, kin = tr.model, tr.model.kinematics
    Rt, ot = frame(tr.x_true[:, :12], kin.thigh)
    Rs, os_ = frame(tr.x_true[:, 12:], kin.shank)
    markers = tr.markers.copy()
    markers[:, 2] = np.nan
    points = {"thigh": (np.zeros(3), np.array([0.0, -kin.thigh.length, 0.0])),
              "shank": (np.zeros(3), np.array([0.0, -kin.shank.length, 0.0]))}
    with pytest.raises(CalibrationError, match=mb.marker_names[2]):
        calibrate_from_reference(markers, mb.marker_names, mb.marker_segment, (Rt, Rs),
                                 (ot, os_), points)
