"""Knee joint models (METHOD Section 5) and the stiffness matrix (METHOD Section 6)."""

from functools import cache

import numpy as np
import pytest

from solver.joint_models import (
    FREE,
    IMPOSED,
    MODELS,
    PENALISED,
    Elastic,
    KneeGeometry,
    coupled_secondary,
    make_model,
)
from solver.kinematics import U_TO_SI
from solver.natural_coordinates import Q_from_proximal_frame
from solver.stiffness import ASSUMED, PUBLISHED, USER, StiffnessMatrix, StiffnessMatrixError
from solver.synthetic import make_trial

N_FRAMES = 12
NO_LCL = {"weights": {"ACL": 1e3, "PCL": 1e4, "MCL": 1e2, "LCL": 0.0}}


@cache
def trial(code, side="right", lcl=True):
    params = NO_LCL if (code == "parallel_soft" and not lcl) else None
    return make_trial(code, N_FRAMES, side=side, joint_params=params)


def bilinear_values(rows, x):
    X = x.reshape(x.shape[:-1] + (8, 3))
    return np.sum((rows.alpha @ X) * (rows.delta @ X), -1) - rows.target


def bilinear_jacobian(rows, x):
    """d/dX_k [(alpha . X) . (delta . X)] = alpha_k (delta . X) + delta_k (alpha . X)."""
    X = x.reshape(x.shape[:-1] + (8, 3))
    aX, dX = rows.alpha @ X, rows.delta @ X
    J = (rows.alpha[..., :, None] * dX[..., :, None, :]
         + rows.delta[..., :, None] * aX[..., :, None, :])
    return J.reshape(x.shape[:-1] + (rows.count, 24))


def central_differences(f, x, h=1e-7):
    """Jacobian (P, k, 24) of f: (P, 24) -> (P, k), by central differences."""
    cols = []
    for j in range(24):
        e = np.zeros(24)
        e[j] = h
        cols.append((f(x + e) - f(x - e)) / (2 * h))
    return np.stack(cols, axis=-1)


def assert_jacobian_close(J, J_fd, rtol=1e-6):
    scale = np.maximum(np.max(np.abs(J_fd), axis=-1, keepdims=True), 1e-12)
    err = np.max(np.abs(J - J_fd) / scale)
    assert err < rtol, f"max relative Jacobian error {err:.3g}"


def perturbed(x, seed, sd=0.01):
    return x + np.random.default_rng(seed).normal(0.0, sd, x.shape)


def run0(x):
    return np.zeros(len(x), dtype=int)


# ------------------------------------------------------------ rows at the truth
@pytest.mark.parametrize("code", list(MODELS))
def test_hard_and_soft_rows_vanish_at_truth(code):
    tr = trial(code, lcl=False)
    kin, joint, x = tr.model.kinematics, tr.joint, tr.x_true
    assert isinstance(joint, MODELS[code])
    n_hard = 0
    b = joint.bilinear_rows(kin)
    if b.count:
        n_hard += b.count
        np.testing.assert_allclose(bilinear_values(b, x) / b.scale, 0.0, atol=1e-10)
    lin = joint.linear_rows(kin)
    if lin.count:
        n_hard += lin.count
        np.testing.assert_allclose((x @ lin.alpha.T - lin.target) / lin.scale, 0.0,
                                   atol=1e-12)
    g = joint.general_rows(kin, x)
    if g is not None:
        assert g[0].shape == (N_FRAMES, joint.n_general)
        n_hard += g[0].shape[1]
        np.testing.assert_allclose(g[0], 0.0, atol=1e-10)
    s = joint.soft_rows(kin, x, run0(x))
    if s is not None:
        e, J, Winv, energy = s
        np.testing.assert_allclose(e, 0.0, atol=1e-10)
        np.testing.assert_allclose(energy, 0.0, atol=1e-16)
    # The rows present are those the model's DoF status announces.
    if code in ("elastic", "parallel_soft"):
        assert s is not None
    else:
        assert s is None
    expected_hard = {"none": 0, "spherical": 3, "hinge": 5, "parallel": 5,
                     "parallel_soft": 2, "coupling": 5, "elastic": 0}[code]
    assert n_hard == expected_hard
    # The rigid-body rows of the multi-body model vanish too.
    rig = tr.model.rigid_rows()
    np.testing.assert_allclose(bilinear_values(rig, x) / rig.scale, 0.0, atol=1e-12)


def test_rows_are_not_zero_away_from_truth():
    """The residuals must see a wrong pose (guards against trivially-zero rows)."""
    for code in ("spherical", "hinge", "parallel", "coupling", "elastic", "parallel_soft"):
        tr = trial(code)
        kin, joint = tr.model.kinematics, tr.joint
        x = perturbed(tr.x_true, 1, 0.005)
        vals = []
        b = joint.bilinear_rows(kin)
        if b.count:
            vals.append(bilinear_values(b, x))
        lin = joint.linear_rows(kin)
        if lin.count:
            vals.append(x @ lin.alpha.T - lin.target)
        g = joint.general_rows(kin, x)
        if g is not None:
            vals.append(g[0])
        s = joint.soft_rows(kin, x, run0(x))
        if s is not None:
            vals.append(s[0])
        assert np.min(np.max(np.abs(np.concatenate(vals, axis=1)), axis=1)) > 1e-5, code


def test_parallel_soft_default_weights_penalise_lcl_variation():
    """With the R2017 weights the LCL (not kept constant by the generator) has a residual."""
    tr = trial("parallel_soft")
    e, _, Winv, energy = tr.joint.soft_rows(tr.model.kinematics, tr.x_true, run0(tr.x_true))
    assert e.shape == (N_FRAMES, 4)
    np.testing.assert_allclose(e[:, :3], 0.0, atol=1e-10)  # ACL, PCL, MCL
    assert np.max(np.abs(e[:, 3])) > 1e-4  # LCL changes length with flexion
    np.testing.assert_allclose(Winv[0], np.diag([1e-3, 1e-4, 1e-2, 1.0]), rtol=1e-15)
    np.testing.assert_allclose(energy, 0.5 * (e**2) @ [1e3, 1e4, 1e2, 1.0], rtol=1e-12)
    assert trial("parallel_soft", lcl=False).joint.soft_count == 3


# --------------------------------------------------------------------- Jacobians
@pytest.mark.parametrize("code", ["hinge", "parallel", "parallel_soft"])
def test_bilinear_rows_jacobian(code):
    tr = trial(code)
    kin, joint = tr.model.kinematics, tr.joint
    rows = joint.bilinear_rows(kin)
    x = perturbed(tr.x_true, 2)
    J = bilinear_jacobian(rows, x)
    assert_jacobian_close(J, central_differences(lambda y: bilinear_values(rows, y), x), 1e-7)
    # Constant Hessian (alpha delta^T + delta alpha^T) (x) I3.
    H = np.einsum("ka,kb->kab", rows.alpha, rows.delta)
    H = np.einsum("kab,ij->kaibj", H + np.swapaxes(H, 1, 2), np.eye(3)).reshape(-1, 24, 24)
    dx = np.random.default_rng(3).normal(0, 1e-3, x.shape)
    lhs = bilinear_values(rows, x + dx) - bilinear_values(rows, x)
    rhs = np.einsum("pkj,pj->pk", J, dx) + 0.5 * np.einsum("pi,kij,pj->pk", dx, H, dx)
    np.testing.assert_allclose(lhs, rhs, atol=1e-15)


def test_rigid_rows_jacobian():
    tr = trial("none")
    rows = tr.model.rigid_rows()
    assert rows.count == 12
    x = perturbed(tr.x_true, 4, 0.05)
    assert_jacobian_close(bilinear_jacobian(rows, x),
                          central_differences(lambda y: bilinear_values(rows, y), x), 1e-7)


@pytest.mark.parametrize("side", ["right", "left"])
def test_coupling_general_rows_jacobian(side):
    tr = trial("coupling", side)
    kin, joint = tr.model.kinematics, tr.joint
    x = perturbed(tr.x_true, 5)
    val, jac = joint.general_rows(kin, x)
    assert jac.shape == (N_FRAMES, 5, 24)
    assert_jacobian_close(jac, central_differences(lambda y: joint.general_rows(kin, y)[0], x,
                                                   1e-6))
    # Values are the deviation from the curves in SI units (rad, m).
    U = kin.U(x)
    np.testing.assert_allclose(val, (U[:, 1:] - coupled_secondary(U[:, 0])) * U_TO_SI[1:],
                               rtol=1e-12, atol=1e-15)


@pytest.mark.parametrize("side", ["right", "left"])
def test_elastic_soft_rows_jacobian_and_energy(side):
    tr = trial("elastic", side)
    kin, joint = tr.model.kinematics, tr.joint
    x = perturbed(tr.x_true, 6)
    e, J, Winv, energy = joint.soft_rows(kin, x, run0(x))
    assert e.shape == (N_FRAMES, 5) and J.shape == (N_FRAMES, 5, 24)
    assert_jacobian_close(J, central_differences(
        lambda y: joint.soft_rows(kin, y, run0(y))[0], x, 1e-6))
    # 1/2 e^T W e with W = w S5 (EF not penalised).
    S5 = StiffnessMatrix.r2016().reduced
    np.testing.assert_allclose(Winv[0] @ (1e-8 * S5), np.eye(5), atol=1e-9)
    np.testing.assert_allclose(energy, 0.5 * 1e-8 * np.einsum("pi,ij,pj->p", e, S5, e),
                               rtol=1e-12)
    U = kin.U(x)
    np.testing.assert_allclose(joint.energy(U), energy, rtol=1e-12)
    # EF is not penalised: changing theta1 of U leaves the energy unchanged.
    U2 = U.copy()
    U2[:, 0] += 17.0
    np.testing.assert_allclose(joint.energy(U2), energy, rtol=1e-14)


def test_elastic_without_weight_has_no_soft_term():
    tr = make_trial("elastic", 4, joint_params={"w": 0.0})
    assert tr.joint.soft_rows(tr.model.kinematics, tr.x_true, run0(tr.x_true)) is None
    assert tr.joint.relative_dofs == 6


def test_parallel_soft_rows_jacobian():
    tr = trial("parallel_soft")
    kin, joint = tr.model.kinematics, tr.joint
    x = perturbed(tr.x_true, 7)
    e, J, _, _ = joint.soft_rows(kin, x, run0(x))
    assert_jacobian_close(J, central_differences(
        lambda y: joint.soft_rows(kin, y, run0(y))[0], x, 1e-7))
    np.testing.assert_allclose(
        e, joint.ligament_lengths(kin, x) - [joint.lengths[k] for k in joint.weights], atol=1e-15)


# ------------------------------------------------------------------- coupling
def test_coupling_curves_at_45_degrees_flexion():
    sec = coupled_secondary(-45.0)
    assert sec.shape == (5,)
    aa, ier, lm, ap, pd = sec
    assert round(aa, 1) == 1.9
    assert round(ier, 1) == 11.3
    assert lm == 0.0
    assert round(ap, 1) == 4.8
    assert round(pd, 1) == 1.6
    # The polynomials of METHOD Section 5 (flexion positive, Walker's femur translations).
    th = 45.0
    np.testing.assert_allclose(sec, [
        0.0791 * th - 5.733e-4 * th**2 - 7.682e-6 * th**3 + 5.759e-8 * th**4,
        0.3695 * th - 2.958e-3 * th**2 + 7.666e-6 * th**3,
        0.0,
        -(-0.1283 * th + 4.796e-4 * th**2),
        -(-0.0683 * th + 8.804e-4 * th**2 - 3.75e-6 * th**3),
    ], rtol=1e-14)
    np.testing.assert_allclose(coupled_secondary(0.0), 0.0, atol=0)
    assert coupled_secondary(np.array([[-10.0, -45.0]])).shape == (1, 2, 5)


@pytest.mark.parametrize("side", ["right", "left"])
def test_coupling_trial_follows_the_curves_in_clinical_signs(side):
    tr = trial("coupling", side)
    np.testing.assert_allclose(tr.U_true[:, 1:], coupled_secondary(tr.U_true[:, 0]), atol=1e-9)
    assert np.min(tr.U_true[:, 0]) < -60.0


# A calibration pose far from Walker's zero, as an ISB lab frame reads it (issue 10).
U_SHIFTED_CAL = np.array([-52.0, -3.0, -36.0, 2.0, -6.0, 4.0])


def shifted_coupling_trial(side):
    """Noise-free knee obeying Walker's curves shifted through U_SHIFTED_CAL, over 5-110 deg
    of flexion, with the synthetic trial's thigh path and markers."""
    base = trial("coupling", side)
    kin = base.model.kinematics
    theta1 = -np.linspace(5.0, 110.0, N_FRAMES)
    U = np.zeros((N_FRAMES, 6))
    U[:, 0] = theta1
    U[:, 1:] = (coupled_secondary(theta1) - coupled_secondary(U_SHIFTED_CAL[0])
                + U_SHIFTED_CAL[1:])
    x = kin.x_from_U(base.x_true[:, :12], U)
    x_cal = kin.x_from_U(base.x_true[:1, :12], U_SHIFTED_CAL[None])
    return base.model, x, base.model.markers_from_x(x), x_cal


@pytest.mark.parametrize("side", ["right", "left"])
def test_coupling_calibrated_passes_through_the_calibration_pose(side):
    model, x, _, x_cal = shifted_coupling_trial(side)
    kin = model.kinematics
    cal = make_model("coupling").calibrate(kin, x_cal)
    assert cal.mode == "calibrated"
    np.testing.assert_allclose(cal.secondary(U_SHIFTED_CAL[0]), U_SHIFTED_CAL[1:], atol=1e-9)
    # The curves keep Walker's shape: the difference between two flexions is Walker's.
    np.testing.assert_allclose(cal.secondary(-80.0) - cal.secondary(-20.0),
                               coupled_secondary(-80.0) - coupled_secondary(-20.0), atol=1e-12)
    np.testing.assert_allclose(cal.general_rows(kin, x)[0], 0.0, atol=1e-12)
    # The absolute mode keeps Walker's values wherever it is calibrated (45 deg test).
    ab = make_model("coupling", mode="absolute").calibrate(kin, x_cal)
    np.testing.assert_allclose(np.round(ab.secondary(-45.0), 1), [1.9, 11.3, 0.0, 4.8, 1.6])
    assert np.max(np.abs(ab.general_rows(kin, x)[0])) > 0.1  # rad or m: far off
    with pytest.raises(ValueError, match="coupling mode"):
        make_model("coupling", mode="walker")
    with pytest.raises(ValueError, match="no finite calibration pose"):
        make_model("coupling").calibrate(kin, np.full((1, 24), np.nan))


@pytest.mark.parametrize("side", ["right", "left"])
def test_coupling_calibrated_jacobian(side):
    model, x, _, x_cal = shifted_coupling_trial(side)
    kin = model.kinematics
    joint = make_model("coupling").calibrate(kin, x_cal)
    assert np.max(np.abs(joint.offset)) > 5.0  # a real shift, not Walker's zero
    xp = perturbed(x, 8)
    val, jac = joint.general_rows(kin, xp)
    assert_jacobian_close(jac, central_differences(lambda y: joint.general_rows(kin, y)[0], xp,
                                                   1e-6))


@pytest.mark.parametrize("side", ["right", "left"])
def test_coupling_calibrated_recovers_a_knee_on_shifted_curves(side):
    """Regression (issue 10): Walker's absolute curves cannot follow a knee whose lab
    frames put the calibration pose far from Walker's zero; the shifted curves can."""
    from solver.solve import solve

    model, x, markers, x_cal = shifted_coupling_trial(side)
    kin = model.kinematics
    U_true = kin.U(x)
    got = {}
    for mode in ("calibrated", "absolute"):
        res = solve(model, make_model("coupling", mode=mode).calibrate(kin, x_cal), markers)
        assert res.converged.all()
        got[mode] = np.max(np.abs(res.U - U_true))
    assert got["calibrated"] <= 1e-6, got
    assert got["absolute"] > 1.0, got


# ----------------------------------------------------------------- DoF status
EXPECTED_STATUS = {
    "none": (FREE,) * 6,
    "spherical": (FREE, FREE, FREE, IMPOSED, IMPOSED, IMPOSED),
    "hinge": (FREE,) + (IMPOSED,) * 5,
    "parallel": (FREE,) + (IMPOSED,) * 5,
    "coupling": (FREE,) + (IMPOSED,) * 5,
    "parallel_soft": (FREE,) + (PENALISED,) * 5,
    "elastic": (FREE,) + (PENALISED,) * 5,
}


def test_every_model_has_an_expected_status():
    assert set(MODELS) == set(EXPECTED_STATUS)
    for code, cls in MODELS.items():
        assert cls.code == code
        assert tuple(cls.dof_status) == EXPECTED_STATUS[code]
        assert isinstance(make_model(code), cls)
    with pytest.raises(ValueError):
        make_model("ball-and-socket")


def _hard_jacobian(tr):
    """Jacobian (P, k, 24) of every hard row (rigid + joint) at x_true."""
    kin, joint, x = tr.model.kinematics, tr.joint, tr.x_true
    blocks = [bilinear_jacobian(tr.model.rigid_rows(), x)]
    b = joint.bilinear_rows(kin)
    if b.count:
        blocks.append(bilinear_jacobian(b, x))
    lin = joint.linear_rows(kin)
    if lin.count:
        blocks.append(np.broadcast_to(lin.alpha, (len(x),) + lin.alpha.shape))
    g = joint.general_rows(kin, x)
    if g is not None:
        blocks.append(g[1])
    return np.concatenate(blocks, axis=1)


@pytest.mark.parametrize("code", ["none", "spherical", "hinge", "parallel", "coupling"])
def test_dof_status_matches_the_constraints(code):
    """Along motions allowed by the hard rows, U moves with ``relative_dofs`` degrees of
    freedom; DoFs a model keeps constant (spherical, hinge) do not move at all."""
    tr = trial(code)
    joint = tr.joint
    K = _hard_jacobian(tr)
    _, JU = tr.model.kinematics.U_and_jacobian(tr.x_true)
    imposed = [i for i, s in enumerate(joint.dof_status) if s == IMPOSED]
    assert joint.imposed_dofs() == [("EF", "AA", "IER", "LM", "AP", "PD")[i] for i in imposed]
    for p in (0, N_FRAMES // 2):
        _, sv, Vt = np.linalg.svd(K[p])
        rank = int(np.sum(sv > 1e-10 * sv[0]))
        null = Vt[rank:].T  # allowed motions (24 - rank)
        assert null.shape[1] == 6 + joint.relative_dofs  # thigh rigid motion + knee DoFs
        dU = JU[p] @ null
        s = np.linalg.svd(dU, compute_uv=False)
        assert int(np.sum(s > 1e-8 * s[0])) == joint.relative_dofs
        if code in ("spherical", "hinge"):
            np.testing.assert_allclose(dU[imposed], 0.0, atol=1e-8 * s[0])
        free = [i for i, st in enumerate(joint.dof_status) if st == FREE]
        assert np.all(np.linalg.norm(dU[free], axis=1) > 1e-3 * s[0])


def test_penalised_models_have_one_soft_row_per_penalised_quantity():
    assert Elastic().n_soft == 5
    assert make_model("parallel_soft").n_soft == 4
    assert trial("elastic").joint.relative_dofs == 1
    assert trial("parallel_soft").joint.relative_dofs == 1


def test_imposed_dofs_constant_in_spherical_and_hinge_trials():
    U = trial("spherical").U_true
    np.testing.assert_allclose(U[:, 3:], 0.0, atol=1e-9)
    U = trial("hinge").U_true
    np.testing.assert_allclose(U[:, 1:], np.broadcast_to([2.0, -3.0, 0, 0, 0], (N_FRAMES, 5)),
                               atol=1e-9)


# ------------------------------------------------------------------ stiffness
def test_r2016_stiffness_preset():
    S = StiffnessMatrix.r2016()
    np.testing.assert_allclose(S.values, S.values.T, rtol=0, atol=0)
    assert S.values[0, 0] == 869.5 and S.values[1, 0] == 2733.0 and S.values[3, 5] == 5.330
    ev = S.reduced_eigenvalues()
    for got, want, digits in zip(ev, (0.303, 9.32, 89.9, 120.2, 8843.0), (3, 2, 1, 1, 0)):
        assert round(got, digits) == pytest.approx(want, abs=1e-9), (got, want)
    assert S.is_spd()
    S.check_spd()
    full = np.linalg.eigvalsh(S.values)
    assert full[0] == pytest.approx(-0.064, abs=5e-4)
    assumed = {(4, 4), (4, 5), (5, 4), (5, 5)}
    for i in range(6):
        for j in range(6):
            assert S.provenance[i, j] == (ASSUMED if (i, j) in assumed else PUBLISHED), (i, j)
    np.testing.assert_array_equal(S.values[4:, 4:], [[10.0, 0.0], [0.0, 100.0]])


def test_with_value_mirrors_and_marks_user():
    S = StiffnessMatrix.r2016()
    T = S.with_value(2, 4, -3.5)
    assert T.values[2, 4] == T.values[4, 2] == -3.5
    assert T.provenance[2, 4] == T.provenance[4, 2] == USER
    # Nothing else changed, and the original is untouched.
    mask = np.ones((6, 6), bool)
    mask[2, 4] = mask[4, 2] = False
    np.testing.assert_array_equal(T.values[mask], S.values[mask])
    assert list(T.provenance[mask]) == list(S.provenance[mask])
    assert S.values[2, 4] == -1.453 and S.provenance[2, 4] == PUBLISHED
    U = S.with_value(5, 5, 120.0, provenance=ASSUMED)
    assert U.provenance[5, 5] == ASSUMED and U.values[5, 5] == 120.0


def _not_spd():
    # A zero PD stiffness makes the reduced block indefinite (PD row has off-diagonal terms).
    return StiffnessMatrix.r2016().with_value(5, 5, 0.0)


def test_non_spd_matrix_is_refused():
    S = _not_spd()
    assert not S.is_spd()
    assert S.reduced_eigenvalues()[0] < 0
    with pytest.raises(StiffnessMatrixError, match="positive definite"):
        S.check_spd()
    with pytest.raises(StiffnessMatrixError):
        Elastic(stiffness=S)
    with pytest.raises(StiffnessMatrixError):
        Elastic(stiffness=S.values)
    with pytest.raises(StiffnessMatrixError):
        StiffnessMatrix(np.triu(StiffnessMatrix.r2016().values))  # not symmetric
    # The preset itself is accepted.
    Elastic(stiffness=StiffnessMatrix.r2016())


def test_nearest_spd_projection():
    S = _not_spd()
    T = S.nearest_spd()
    assert T.is_spd()
    T.check_spd()
    Elastic(stiffness=T)
    # Close to the input: the Frobenius distance is the one of eigenvalue clipping.
    ev = np.linalg.eigvalsh(S.reduced)
    floor = 1e-6 * abs(ev[-1])
    clip = np.sqrt(np.sum((np.maximum(ev, floor) - ev) ** 2))
    dist = np.linalg.norm(T.reduced - S.reduced)
    assert dist == pytest.approx(clip, rel=1e-6)
    assert dist < 0.01 * np.linalg.norm(S.reduced)
    np.testing.assert_allclose(T.reduced, T.reduced.T, rtol=0, atol=0)
    # EF row and column kept.
    np.testing.assert_array_equal(T.values[0], S.values[0])
    np.testing.assert_array_equal(T.values[:, 0], S.values[:, 0])
    # Changed coefficients are marked "user", unchanged ones keep their provenance.
    changed = T.values != S.values
    assert changed.any()
    assert np.all(T.provenance[changed] == USER)
    assert list(T.provenance[~changed]) == list(S.provenance[~changed])
    assert T.provenance[0, 1] == PUBLISHED


def test_nearest_spd_of_an_spd_matrix_keeps_provenance():
    S = StiffnessMatrix.r2016()
    T = S.nearest_spd()
    assert list(T.provenance.ravel()) == list(S.provenance.ravel())


# ----------------------------------------------------------- parallel mechanism
PUBLISHED_RADII = {"medial": 0.0323, "lateral": 0.0283}
PUBLISHED_LENGTHS = {"ACL": 0.0405, "PCL": 0.0433, "MCL": 0.1297, "LCL": 0.0574}


@pytest.mark.parametrize("code", ["parallel", "parallel_soft"])
@pytest.mark.parametrize("side", ["right", "left"])
def test_parallel_calibration_close_to_published(code, side):
    joint = trial(code, side).joint
    assert set(joint.radii) == set(PUBLISHED_RADII)
    for k, r in PUBLISHED_RADII.items():
        assert abs(joint.radii[k] - r) < 1e-3, (k, joint.radii[k])
    for k, length in PUBLISHED_LENGTHS.items():
        assert abs(joint.lengths[k] - length) < 1e-3, (k, joint.lengths[k])
    # The distances the table itself gives at extension (METHOD Section 5).
    assert joint.lengths["ACL"] == pytest.approx(0.0400, abs=5e-5)
    assert joint.lengths["PCL"] == pytest.approx(0.0437, abs=5e-5)
    assert joint.radii["lateral"] == pytest.approx(0.0282, abs=5e-5)


def test_parallel_rows_match_the_geometry():
    """Bilinear rows equal the contact distance minus the radius and the squared ligament
    length minus its target, computed from the frames and the point table directly."""
    tr = trial("parallel")
    kin, joint = tr.model.kinematics, tr.joint
    g = KneeGeometry.generic("right")
    x = tr.x_true
    Rf, oD = kin.femur_frame(x)
    Rt, oP = kin.tibia_frame(x)
    fem = lambda p: oD + Rf @ p  # noqa: E731
    tib = lambda p: oP + Rt @ p  # noqa: E731
    vals = bilinear_values(joint.bilinear_rows(kin), x)
    for i, s in enumerate(("medial", "lateral")):
        n = Rt @ g.normals[s]
        dist = np.sum((fem(g.femur[f"{s}_condyle_centre"]) - tib(g.tibia[f"{s}_contact"])) * n,
                      -1)
        np.testing.assert_allclose(vals[:, i], dist - joint.radii[s], atol=1e-14)
    for i, k in enumerate(("ACL", "PCL", "MCL")):
        l2 = np.sum((fem(g.femur[k]) - tib(g.tibia[k])) ** 2, -1)
        np.testing.assert_allclose(vals[:, 2 + i], l2 - joint.lengths[k] ** 2, atol=1e-14)
    np.testing.assert_allclose(joint.ligament_lengths(kin, x)[:, :3],
                               np.broadcast_to([joint.lengths[k] for k in ("ACL", "PCL", "MCL")],
                                               (N_FRAMES, 3)), atol=1e-12)


@pytest.mark.parametrize("side", ["right", "left"])
def test_parallel_path_table_satisfies_the_constraints(side):
    tr = trial("parallel", side)
    kin, joint = tr.model.kinematics, tr.joint
    table = joint.path_table
    assert table.shape[1] == 6 and len(table) > 100
    assert table[:, 0].min() <= -90.0 and table[:, 0].max() >= 20.0
    assert np.all(np.diff(table[:, 0]) > 0)
    # A continuous branch (no jump to the second assembly branch).
    assert np.max(np.abs(np.diff(table[:, 1:], axis=0))) < 1.5
    rows = joint.bilinear_rows(kin)
    xt = Q_from_proximal_frame(np.eye(3), np.zeros(3), kin.thigh)
    x = kin.x_from_U(np.broadcast_to(xt, (len(table), 12)), table)
    np.testing.assert_allclose(bilinear_values(rows, x) / rows.scale, 0.0, atol=1e-9)
    # Through the calibration pose (full extension) and consistent with the trial.
    i0 = np.flatnonzero(np.abs(table[:, 0]) < 1e-9)
    assert len(i0) == 1
    np.testing.assert_allclose(table[i0[0], 1:], 0.0, atol=1e-8)
    np.testing.assert_allclose(joint.path(tr.U_true[:, 0]), tr.U_true[:, 1:], atol=0.05)


def test_left_knee_geometry_is_mirrored():
    r, l = KneeGeometry.generic("right"), KneeGeometry.generic("left")
    M = np.array([1.0, 1.0, -1.0])
    assert set(r.femur) == set(l.femur) and set(r.tibia) == set(l.tibia)
    for part in ("femur", "tibia", "normals"):
        for k, v in getattr(r, part).items():
            np.testing.assert_array_equal(getattr(l, part)[k], v * M)
    np.testing.assert_allclose(r.femur["medial_condyle_centre"], [0.0002, 0.0034, -0.0232])
    np.testing.assert_allclose(r.normals["medial"],
                               np.array([0.0675, 0.9896, -0.1273]) / np.linalg.norm(
                                   [0.0675, 0.9896, -0.1273]), rtol=1e-15)
    s = KneeGeometry.generic("right", scale=1.1)
    np.testing.assert_allclose(s.tibia["MCL"], 1.1 * r.tibia["MCL"], rtol=1e-15)
    np.testing.assert_array_equal(s.normals["lateral"], r.normals["lateral"])
    # A mirrored knee with clinical signs has the same constants and the same path.
    jr, jl = trial("parallel", "right").joint, trial("parallel", "left").joint
    for k in jr.radii:
        assert jl.radii[k] == pytest.approx(jr.radii[k], rel=1e-12)
    for k in jr.lengths:
        assert jl.lengths[k] == pytest.approx(jr.lengths[k], rel=1e-12)
    assert jl.path_table.shape == jr.path_table.shape
    np.testing.assert_allclose(jl.path_table, jr.path_table, atol=1e-8)
    np.testing.assert_allclose(trial("parallel", "left").U_true, trial("parallel").U_true,
                               atol=1e-8)


def test_parallel_path_table_keeps_the_closed_part_of_a_block():
    from solver.joint_models.parallel import assembly_path

    tr = trial("parallel")
    kin, joint = tr.model.kinematics, tr.joint
    rows = joint._five_rows(kin)
    table = joint.path_table
    # A block whose closure fails part-way keeps the part that closed: the generic
    # mechanism closes down to -125 deg, in the middle of the -120..-130 block.
    assert table[:, 0].min() == pytest.approx(-125.0)
    # ... and nothing is lost: continuing from the table's end closes at most to the
    # same limit.
    ext = assembly_path(kin, rows, table[0], lo=table[0, 0] - 5.0, hi=table[0, 0] + 1e-9)
    assert ext[:, 0].min() >= table[0, 0] - 1.0


def test_parallel_calibration_on_several_poses_uses_one_and_assembles():
    from solver.joint_models import make_model

    tr = trial("parallel")
    kin = tr.model.kinematics
    # Several poses along the motion: lengths averaged over them would assemble nowhere.
    j = make_model("parallel").calibrate(kin, tr.x_true[::5])
    assert len(j.path_table) > 10
    lo, hi = j.flexion_range
    assert lo < -60.0 and hi > 0.0
    rows = j.bilinear_rows(kin)
    # The pose used is the one with the poses' mean kinematics: it closes exactly there.
    x_mean = kin.x_from_U(tr.x_true[:1, :12], kin.U(tr.x_true[::5]).mean(0, keepdims=True))
    # (any rigid thigh: the constraints only see the relative pose)
    X = x_mean.reshape(-1, 8, 3)
    vals = (np.sum((rows.alpha @ X) * (rows.delta @ X), -1) - rows.target) / rows.scale
    assert np.max(np.abs(vals)) < 1e-12


def test_parallel_calibration_refuses_a_pose_where_it_cannot_assemble():
    from solver.joint_models import make_model

    tr = trial("parallel")
    kin = tr.model.kinematics
    with pytest.raises(ValueError, match="no finite calibration pose"):
        make_model("parallel").calibrate(kin, np.full((2, 24), np.nan))


# ------------------------------------------------------------ the solver's start
def marker_start(tr):
    from solver.solve import initial_guess

    return initial_guess(tr.model, tr.markers)


@pytest.mark.parametrize("code", ["none", "spherical", "hinge", "elastic"])
def test_models_without_a_start_keep_the_marker_start(code):
    from solver.solve import _start_on_path

    tr = trial(code)
    x0 = marker_start(tr)
    assert tr.joint.start_kinematics(tr.model.kinematics.U(x0)) is None
    np.testing.assert_array_equal(_start_on_path(tr.model, tr.joint, x0), x0)


@pytest.mark.parametrize("side", ["right", "left"])
def test_coupling_starts_on_its_curves(side):
    """The coupling model's start satisfies its five rows at the marker start's flexion
    (the marker start itself does not), the thigh kept."""
    from solver.solve import _start_on_path

    tr = make_trial("none", N_FRAMES, side=side, seed=4)
    kin = tr.model.kinematics
    joint = make_model("coupling").calibrate(kin, tr.x_true[:1])
    x0 = marker_start(tr)
    xs = _start_on_path(tr.model, joint, x0)
    np.testing.assert_array_equal(xs[:, :12], x0[:, :12])
    np.testing.assert_allclose(kin.U(xs)[:, 0], kin.U(x0)[:, 0], atol=1e-9)
    assert np.max(np.abs(joint.general_rows(kin, x0)[0])) > 1e-3
    np.testing.assert_allclose(joint.general_rows(kin, xs)[0], 0.0, atol=1e-10)


def test_parallel_soft_starts_on_the_path_with_the_marker_rotation():
    """Hard mechanism: the marker start's flexion on the assembly path. Soft ligaments:
    the same, but the internal rotation of the marker start (a turn about the tibial
    axis, which keeps the contacts closed)."""
    from solver.solve import _start_on_path

    tr = make_trial("none", N_FRAMES, seed=4)
    kin = tr.model.kinematics
    x0 = marker_start(tr)
    U0 = kin.U(x0)
    for code in ("parallel", "parallel_soft"):
        joint = make_model(code).calibrate(kin, tr.x_true[:1])
        U = kin.U(_start_on_path(tr.model, joint, x0))
        np.testing.assert_allclose(U[:, 0], U0[:, 0], atol=1e-9)
        expected = joint.path(U0[:, 0])
        if code == "parallel_soft":
            expected[:, 1] = U0[:, 2]
        np.testing.assert_allclose(U[:, 1:], expected, atol=1e-9)
    assert np.max(np.abs(U0[:, 2] - joint.path(U0[:, 0])[:, 1])) > 1.0  # not the path's
    # The turn keeps both contacts (nearly) closed: within 1 mm.
    rows = joint.bilinear_rows(kin)
    xs = _start_on_path(tr.model, joint, x0)
    assert np.max(np.abs(bilinear_values(rows, xs) / rows.scale)) < 1e-3


@pytest.mark.parametrize("code", ["coupling", "parallel_soft"])
def test_new_starts_same_solutions(code):
    """From the new start (curves, path with the marker rotation) and from the previous
    one (marker start, path), every frame converges to the same kinematics."""
    from solver.joint_models.parallel import ParallelMechanism
    from solver.solve import SolverOptions, _start_on_path, solve

    tr = make_trial("none", 30, seed=4)
    kin = tr.model.kinematics
    joint = make_model(code).calibrate(kin, tr.x_true[:1])
    x0 = marker_start(tr)
    old = x0 if code == "coupling" else kin.x_from_U(
        x0[:, :12], ParallelMechanism.start_kinematics(joint, kin.U(x0)))
    cold = SolverOptions(coarse_step=0)
    res = solve(tr.model, joint, tr.markers, options=cold)
    ref = solve(tr.model, joint, tr.markers, x0=old, options=cold)
    np.testing.assert_allclose(solve(tr.model, joint, tr.markers,
                                     x0=_start_on_path(tr.model, joint, x0), options=cold).U,
                               res.U, atol=1e-9)
    assert np.all(res.converged) and np.all(ref.converged)
    assert np.max(np.abs(res.U - ref.U)) <= 1e-6
