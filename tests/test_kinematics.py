"""Knee joint kinematics U(Q) and its Jacobian (METHOD Sections 1 and 4)."""

import json
from pathlib import Path

import numpy as np
import pytest

from solver.kinematics import (
    DOF_NAMES,
    LEFT_SIGNS,
    KneeKinematics,
    rotation_from_zxy,
    rotation_sequence_zxy,
)
from solver.natural_coordinates import (
    Q_from_frame,
    Q_from_proximal_frame,
    SegmentParameters,
    rigid_constraints,
)

SHARED_DATA = Path(__file__).resolve().parents[2] / "shared" / "data"
PEER_JSON = SHARED_DATA / "peer_expected" / "expected_joint_angles_test.json"

THIGH = SegmentParameters(0.42, np.deg2rad(86.0), np.deg2rad(93.5), np.deg2rad(88.0))
SHANK = SegmentParameters(0.40, np.deg2rad(92.5), np.deg2rad(87.0), np.deg2rad(91.5))


def random_rotations(rng, n):
    q, r = np.linalg.qr(rng.normal(size=(n, 3, 3)))
    q = q * np.sign(np.diagonal(r, axis1=-2, axis2=-1))[..., None, :]
    q[np.linalg.det(q) < 0, :, 0] *= -1.0
    return q


def axis_angle(axis, angle):
    """Rotation matrix of ``angle`` (rad) about the unit ``axis`` (Rodrigues)."""
    k = np.asarray(axis, float) / np.linalg.norm(axis)
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + np.sin(angle) * K + (1 - np.cos(angle)) * K @ K


def alignment(rng):
    """A non-identity alignment rotation, about 10 deg away from identity."""
    return rotation_from_zxy(rng.normal(0, 0.1, 3))


def kinematics(side, rng, aligned=True):
    return KneeKinematics(THIGH, SHANK, side, alignment(rng) if aligned else np.eye(3))


def random_U(rng, n):
    U = np.empty((n, 6))
    U[:, 0] = rng.uniform(-110.0, 10.0, n)
    U[:, 1] = rng.uniform(-15.0, 15.0, n)
    U[:, 2] = rng.uniform(-30.0, 30.0, n)
    U[:, 3:] = rng.uniform(-20.0, 20.0, (n, 3))
    return U


def random_thigh(rng, n):
    return Q_from_proximal_frame(random_rotations(rng, n), rng.normal(0, 0.5, (n, 3)), THIGH)


def fd_jacobian(kin, x, h=1e-6):
    E = np.eye(24) * h
    Up = kin.U(x[:, None, :] + E)  # (n, 24, 6)
    Um = kin.U(x[:, None, :] - E)
    return np.swapaxes((Up - Um) / (2 * h), -1, -2)


def assert_jacobian_close(J, J_fd, rtol=1e-6):
    # Error relative to the largest entry of each row of dU/dx.
    scale = np.max(np.abs(J_fd), axis=-1, keepdims=True)
    err = np.abs(J - J_fd) / scale
    assert np.max(err) < rtol, f"max relative error {np.max(err):.3g}"


# ---------------------------------------------------------------------- Jacobian
@pytest.mark.parametrize("side", ["right", "left"])
def test_jacobian_matches_central_differences_rigid(side):
    rng = np.random.default_rng(3)
    kin = kinematics(side, rng)
    assert not np.allclose(kin.alignment, np.eye(3))
    x = kin.x_from_U(random_thigh(rng, 60), random_U(rng, 60))
    U, J = kin.U_and_jacobian(x)
    assert U.shape == (60, 6) and J.shape == (60, 6, 24)
    np.testing.assert_array_equal(U, kin.U(x))
    assert_jacobian_close(J, fd_jacobian(kin, x))


@pytest.mark.parametrize("side", ["right", "left"])
def test_jacobian_matches_central_differences_non_rigid(side):
    rng = np.random.default_rng(4)
    kin = kinematics(side, rng)
    x = kin.x_from_U(random_thigh(rng, 60), random_U(rng, 60))
    x = x + rng.normal(0, 0.03, x.shape)  # segments no longer rigid
    assert np.max(np.abs(rigid_constraints(x[:, 12:], SHANK))) > 1e-3
    U, J = kin.U_and_jacobian(x)
    assert_jacobian_close(J, fd_jacobian(kin, x))


def test_jacobian_is_signed_for_the_left_knee():
    rng = np.random.default_rng(5)
    A = alignment(rng)
    right, left = KneeKinematics(THIGH, SHANK, "right", A), KneeKinematics(THIGH, SHANK, "left", A)
    x = right.x_from_U(random_thigh(rng, 10), random_U(rng, 10)) + rng.normal(0, 0.01, (10, 24))
    Ur, Jr = right.U_and_jacobian(x)
    Ul, Jl = left.U_and_jacobian(x)
    np.testing.assert_allclose(Ul, Ur * LEFT_SIGNS, rtol=1e-14, atol=1e-12)
    np.testing.assert_allclose(Jl, Jr * LEFT_SIGNS[:, None], rtol=1e-14, atol=1e-9)


# -------------------------------------------------------------------- JCS angles
def pose_from_jcs(kin, angles_deg, d_mm, rng):
    """Build x independently of x_from_U: femur and aligned tibia frames with
    R_f^T R_t = Rz(t1) Rx(t2) Ry(t3) and p = d1 e1 + d2 e2 + d3 e3 (raw, right-knee signs)."""
    n = len(angles_deg)
    Rf = random_rotations(rng, n)
    oD = rng.normal(0, 0.5, (n, 3))
    Rt_aligned = Rf @ rotation_from_zxy(np.deg2rad(angles_deg))
    e1, e3 = Rf[:, :, 2], Rt_aligned[:, :, 1]
    e2 = np.cross(e3, e1)
    e2 /= np.linalg.norm(e2, axis=-1, keepdims=True)
    d = np.asarray(d_mm) / 1000.0
    p = d[:, 0:1] * e1 + d[:, 1:2] * e2 + d[:, 2:3] * e3
    Rt = Rt_aligned @ kin.alignment.T  # the segment's own frame (before alignment)
    return np.concatenate([Q_from_proximal_frame(Rf, oD, kin.thigh),
                           Q_from_frame(Rt, oD + p, kin.shank)], axis=-1)


@pytest.mark.parametrize("aligned", [False, True])
def test_jcs_angles_and_displacements_recovered_right_knee(aligned):
    rng = np.random.default_rng(6)
    kin = kinematics("right", rng, aligned)
    n = 40
    ang = np.column_stack([rng.uniform(-120, 20, n), rng.uniform(-20, 20, n),
                           rng.uniform(-40, 40, n)])
    d = rng.uniform(-25, 25, (n, 3))
    x = pose_from_jcs(kin, ang, d, rng)
    U = kin.U(x)
    np.testing.assert_allclose(U[:, :3], ang, atol=1e-9)
    np.testing.assert_allclose(U[:, 3:], d, atol=1e-9)


def test_jcs_left_knee_negates_aa_ier_lm():
    rng = np.random.default_rng(7)
    kin = kinematics("left", rng)
    ang = np.array([[-45.0, 5.0, 12.0], [-90.0, -3.0, -7.0], [5.0, 10.0, 20.0]])
    d = np.array([[2.0, 4.0, -3.0], [-1.5, -6.0, 2.0], [3.0, 1.0, 1.0]])
    x = pose_from_jcs(kin, ang, d, rng)
    U = kin.U(x)
    np.testing.assert_allclose(U, np.column_stack([ang, d]) * [1, -1, -1, -1, 1, 1],
                               atol=1e-9)


def test_single_axis_rotations_and_units():
    rng = np.random.default_rng(8)
    kin = kinematics("right", rng, aligned=False)
    ang = np.array([[30.0, 0, 0], [0, 12.0, 0], [0, 0, -25.0]])
    x = pose_from_jcs(kin, ang, np.zeros((3, 3)), rng)
    np.testing.assert_allclose(kin.U(x), np.column_stack([ang, np.zeros((3, 3))]), atol=1e-9)
    x = pose_from_jcs(kin, np.zeros((1, 3)), np.array([[0.0, 0.0, 7.0]]), rng)
    # 7 mm along the tibia axis: d3 = 7 mm, shank P is 7 mm from thigh D.
    np.testing.assert_allclose(kin.U(x), [[0, 0, 0, 0, 0, 7.0]], atol=1e-9)
    assert np.linalg.norm(x[0, 15:18] - x[0, 6:9]) == pytest.approx(0.007, rel=1e-12)


@pytest.mark.parametrize("side", ["right", "left"])
def test_clinical_sign_meaning(side):
    """Extension, adduction (varus: distal tibia medial) and internal rotation (tibia's
    anterior axis turned medially) are positive on both sides; lateral displacement is +."""
    rng = np.random.default_rng(9)
    kin = KneeKinematics(THIGH, SHANK, side)
    Rf = random_rotations(rng, 1)[0]
    oD = rng.normal(size=3)
    X, Y, Z = Rf.T  # femur axes in global
    medial = -Z if side == "right" else Z
    xt = Q_from_proximal_frame(Rf, oD, THIGH)

    def U_of(Rt_anat, p=None):
        # The tibia's anatomical frame is its SCS (no alignment).
        p = np.zeros(3) if p is None else p
        return kin.U(np.concatenate([xt, Q_from_frame(Rt_anat, oD + p, SHANK)]))

    t = np.deg2rad(10.0)
    # Extension: distal tibia (-Y) moves anteriorly.
    R = axis_angle(Z, t) @ Rf
    assert (R @ [0, -1, 0]) @ X > 0
    U = U_of(R)
    assert U[0] == pytest.approx(10.0, abs=1e-9)
    # Adduction: the distal tibia moves medially (rotation about the anterior axis).
    R = axis_angle(X, t if side == "right" else -t) @ Rf
    assert (R @ [0, -1, 0]) @ medial > 0
    U = U_of(R)
    assert U[1] == pytest.approx(10.0, abs=1e-9)
    np.testing.assert_allclose(U[[0, 2]], 0.0, atol=1e-9)
    # Internal rotation: the tibia's anterior axis turns medially (about the long axis).
    R = axis_angle(Y, t if side == "right" else -t) @ Rf
    assert (R @ [1, 0, 0]) @ medial > 0
    U = U_of(R)
    assert U[2] == pytest.approx(10.0, abs=1e-9)
    # Lateral, anterior and proximal displacements of the tibia.
    lateral = -medial
    U = U_of(Rf, 0.003 * lateral + 0.004 * X + 0.005 * Y)
    np.testing.assert_allclose(U, [0, 0, 0, 3.0, 4.0, 5.0], atol=1e-9)


@pytest.mark.parametrize("side", ["right", "left"])
def test_x_from_U_then_U_is_identity(side):
    rng = np.random.default_rng(10)
    kin = kinematics(side, rng)
    Uin = random_U(rng, 100)
    xt = random_thigh(rng, 100)
    x = kin.x_from_U(xt, Uin)
    assert x.shape == (100, 24)
    np.testing.assert_array_equal(x[:, :12], xt)
    np.testing.assert_allclose(rigid_constraints(x[:, 12:], SHANK), 0.0, atol=1e-13)
    np.testing.assert_allclose(kin.U(x), Uin, atol=1e-9)


def test_rotation_sequence_roundtrip():
    rng = np.random.default_rng(11)
    a = np.column_stack([rng.uniform(-np.pi, np.pi, 200), rng.uniform(-1.5, 1.5, 200),
                         rng.uniform(-np.pi, np.pi, 200)])
    R = rotation_from_zxy(a)
    c, s = np.cos(a[0]), np.sin(a[0])
    Rz = np.array([[c[0], -s[0], 0], [s[0], c[0], 0], [0, 0, 1]])
    Rx = np.array([[1, 0, 0], [0, c[1], -s[1]], [0, s[1], c[1]]])
    Ry = np.array([[c[2], 0, s[2]], [0, 1, 0], [-s[2], 0, c[2]]])
    np.testing.assert_allclose(R[0], Rz @ Rx @ Ry, atol=1e-15)
    np.testing.assert_allclose(rotation_sequence_zxy(R), a, atol=1e-12)


# ------------------------------------------------------------------ alignment
@pytest.mark.parametrize("side", ["right", "left"])
def test_with_alignment_from_zeroes_calibration_rotation(side):
    rng = np.random.default_rng(12)
    kin = KneeKinematics(THIGH, SHANK, side)
    U_cal = np.array([[-8.0, 4.0, -12.0, 2.0, -3.0, 5.0]])
    x_cal = kin.x_from_U(random_thigh(rng, 1), U_cal)
    assert np.max(np.abs(kin.U(x_cal)[0, :3])) > 1.0
    aligned = kin.with_alignment_from(x_cal)
    A = aligned.alignment
    np.testing.assert_allclose(A.T @ A, np.eye(3), atol=1e-12)
    assert np.linalg.det(A) == pytest.approx(1.0, abs=1e-12)
    Rf, _ = aligned.femur_frame(x_cal)
    Rt, _ = aligned.tibia_frame(x_cal)
    np.testing.assert_allclose(Rt, Rf, atol=1e-12)
    np.testing.assert_allclose(aligned.U(x_cal)[0, :3], 0.0, atol=1e-9)
    # Aligning an already aligned model from the same pose changes nothing.
    again = aligned.with_alignment_from(x_cal)
    np.testing.assert_allclose(again.alignment, A, atol=1e-12)
    # Several identical calibration frames give the same alignment (mean over frames).
    many = kin.with_alignment_from(np.repeat(x_cal, 4, axis=0))
    np.testing.assert_allclose(many.alignment, A, atol=1e-12)
    # Another pose: relative rotation measured from the calibration pose.
    x = kin.x_from_U(x_cal[:, :12], np.array([[-30.0, 0, 0, 0, 0, 0]]))
    Ua = aligned.U(x)
    assert Ua[0, 0] == pytest.approx(-30.0 - U_cal[0, 0], abs=2.0)


def test_side_is_validated():
    with pytest.raises(ValueError):
        KneeKinematics(THIGH, SHANK, "both")
    assert DOF_NAMES == ("EF", "AA", "IER", "LM", "AP", "PD")


# ------------------------------------------------------------ peer cross-check
def test_peer_bionc_revolute_knee_angles():
    if not PEER_JSON.exists():
        pytest.skip(f"shared data not available ({PEER_JSON})")
    d = json.loads(PEER_JSON.read_text())
    seg = {s["name"]: SegmentParameters(s["length"], s["alpha"], s["beta"], s["gamma"])
           for s in d["segments"]}
    names = [s["name"] for s in d["segments"]]
    Q = np.asarray(d["Q"], float).reshape(len(names), 12)
    kin = KneeKinematics(seg["RTHIGH"], seg["RSHANK"], "right")
    x = np.concatenate([Q[names.index("RTHIGH")], Q[names.index("RSHANK")]])
    U = kin.U(x)
    expected = [-0.617331215, 4.40e-18, -2.56e-18]
    np.testing.assert_allclose(d["expected_joint_angles_rad"]["rknee"], expected, atol=1e-9)
    np.testing.assert_almost_equal(np.deg2rad(U[:3]), expected, decimal=6)
    # A revolute knee with coincident centres: no displacement.
    np.testing.assert_allclose(U[3:], 0.0, atol=1e-9)


def test_jcs_axes_are_the_ones_the_kinematics_use():
    import numpy as np

    from solver.synthetic import make_trial

    tr = make_trial("none", 20, seed=9)
    kin = tr.model.kinematics
    e1, e2, e3 = kin.jcs_axes(tr.x_true)
    np.testing.assert_allclose(np.sum(e2 * e1, -1), 0.0, atol=1e-12)
    np.testing.assert_allclose(np.sum(e2 * e3, -1), 0.0, atol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(e2, axis=-1), 1.0)
    # d2 = e2 . (rP_shank - rD_thigh), in mm.
    p = tr.x_true[:, 15:18] - tr.x_true[:, 6:9]
    np.testing.assert_allclose(np.sum(e2 * p, -1) * 1e3, kin.U(tr.x_true)[:, 4], atol=1e-9)
