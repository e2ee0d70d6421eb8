"""The Kronecker part of U(x)'s curvature in the solver's Hessian (issue 12): elastic and
coupling rows go through U(x), and with the first-order part of the chain rule over the
JCS dot products (solver.joint_models.curvature) they converge in fewer iterations to the
same solutions."""

import numpy as np
import pytest

from solver.joint_models import CouplingCurves, Elastic
from solver.joint_models.curvature import DOT_PAIRS, dot_coefficients, kinematics_curvature
from solver.solve import solve
from solver.synthetic.poses import make_trial


def dots_gradients(kin, x):
    """Gradients (P, 9, 24) of the dot products of DOT_PAIRS and the JCS vectors."""
    L = kin.linear_map
    V = L @ x.reshape(-1, 8, 3)
    out = np.zeros((x.shape[0], len(DOT_PAIRS), 8, 3))
    for n, (i, j) in enumerate(DOT_PAIRS):
        out[:, n] = L[i][None, :, None] * V[:, j, None, :] + L[j][None, :, None] * V[:, i, None, :]
    return out.reshape(x.shape[0], len(DOT_PAIRS), 24), V


@pytest.fixture(params=["right", "left"])
def knee(request):
    tr = make_trial("none", 12, seed=1, noise_mm=1.0, side=request.param)
    return tr.model.kinematics, tr.x_true


def test_coefficients_are_the_chain_rule(knee):
    """sum_dots c_dot grad(dot) is the gradient of sum_k m_k U_k (from U's Jacobian), AP
    counted through D only: its gradient minus D^-1/2 grad((e3 x e1).p)."""
    kin, x = knee
    m = np.random.default_rng(0).normal(size=(x.shape[0], 6))
    c = dot_coefficients(kin, x, m)
    gd, V = dots_gradients(kin, x)
    _, J = kin.U_and_jacobian(x)
    L = kin.linear_map
    f2, t1, p = V[:, 2], V[:, 4], V[:, 6]
    # grad of T = (t1 x f2).p through f2 (row 2), t1 (row 4) and p (row 6) of L.
    gT = (L[2][None, :, None] * np.cross(p, t1)[:, None] + L[4][None, :, None]
          * np.cross(f2, p)[:, None] + L[6][None, :, None] * np.cross(t1, f2)[:, None])
    D = np.sum(f2 * f2, 1) * np.sum(t1 * t1, 1) - np.sum(f2 * t1, 1) ** 2
    unit_ap = 1000.0 * kin.signs[4]  # AP in mm, signed
    expected = np.einsum("pk,pkn->pn", m, J) - (m[:, 4] * unit_ap / np.sqrt(D))[:, None] \
        * gT.reshape(-1, 24)
    got = np.einsum("pd,pdn->pn", c, gd)
    np.testing.assert_allclose(got, expected, rtol=0, atol=1e-9 * np.abs(expected).max())


def test_curvature_is_the_hessian_off_the_dots_gradients(knee):
    """Without AP (whose triple product is not Kronecker), the Hessian of sum_k m_k U_k
    (central differences of its analytic gradient) minus K (x) I3 is a sum of outer
    products of the dots' gradients: it vanishes on the directions orthogonal to them."""
    kin, x = knee
    m = np.random.default_rng(1).normal(size=(x.shape[0], 6))
    m[:, 4] = 0.0

    def grad(xx):
        return np.einsum("pk,pkn->pn", m, kin.U_and_jacobian(xx)[1])

    h = 1e-6
    H = np.stack([(grad(x + h * e) - grad(x - h * e)) / (2 * h) for e in np.eye(24)], axis=2)
    K = kinematics_curvature(kin, x, m)
    KI = np.einsum("pab,cd->pacbd", K, np.eye(3)).reshape(-1, 24, 24)
    gd, _ = dots_gradients(kin, x)
    for p in range(x.shape[0]):
        q, _ = np.linalg.qr(gd[p].T)  # span of the 9 gradients
        perp = np.eye(24) - q @ q.T
        rest = perp @ (H[p] - KI[p]) @ perp
        assert np.abs(rest).max() <= 1e-6 * np.abs(H[p]).max()
        assert np.abs(perp @ KI[p] @ perp).max() > 1e-3 * np.abs(H[p]).max()  # not trivial


@pytest.mark.parametrize("model", ["elastic", "coupling"])
def test_same_solution_in_fewer_iterations(monkeypatch, model):
    """With the curvature the frames converge to the same kinematics (within 1e-6 deg/mm)
    in fewer iterations than by Gauss-Newton on the rows through U (fails before the
    curvature: the same iterations)."""
    if model == "elastic":
        tr = make_trial("none", 60, seed=4, noise_mm=2.0)
        joint, cls, name = Elastic(w=1e-7), Elastic, "soft_curvature"
    else:
        tr = make_trial("coupling", 60, seed=3, noise_mm=5.0)
        joint, cls, name = tr.joint, CouplingCurves, "general_curvature"
    res = solve(tr.model, joint, tr.markers)
    monkeypatch.delattr(cls, name, raising=False)
    ref = solve(tr.model, joint, tr.markers)
    assert res.converged.all() and ref.converged.all()
    assert np.max(np.abs(res.U - ref.U)) <= 1e-6
    assert res.iterations.sum() < ref.iterations.sum()


def test_elastic_runs_without_penalty_have_no_curvature():
    """w = 0 (no soft rows): solved as model None, the curvature hook not in the way."""
    tr = make_trial("none", 20, seed=2, noise_mm=1.0)
    res = solve(tr.model, Elastic(w=0.0), tr.markers)
    assert res.converged.all()
