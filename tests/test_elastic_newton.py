"""Extrapolated steps of linearly converging problems (issue 12): rows through U(x)
(elastic, coupling) enter by Gauss-Newton, their curvature dropped, and such problems
converge linearly; Aitken's extrapolation of their steps reaches the same solution in
fewer iterations."""

import numpy as np
import pytest

import solver.solve as S
from solver.joint_models import Elastic, make_model
from solver.solve import solve
from solver.synthetic.poses import make_trial


def test_geometric_steps_are_summed_in_one():
    """Steps dx_k = rho^k d (rho < 0: the oscillation measured on the ISB trials): from the
    third step on, the extrapolated step is the sum of every step still to come."""
    rho, d = -0.25, np.array([[1.0, -2.0] + [0.5] * 22])
    last_dx, last_rate = np.full((1, 24), np.nan), np.full(1, np.nan)
    a, allowed = np.arange(1), np.ones(1, bool)
    taken = []
    for k in range(3):
        step, assumed = S._extrapolate(rho**k * d, a, last_dx, last_rate, allowed)
        taken.append((step, assumed))
    # The first two steps are taken as they are (no ratio yet, then no steady ratio).
    np.testing.assert_array_equal(taken[0][0], d)
    np.testing.assert_array_equal(taken[1][0], rho * d)
    assert taken[0][1][0] == 0.0 and taken[1][1][0] == 0.0
    remaining = sum(rho**k for k in range(2, 200)) * d
    np.testing.assert_allclose(taken[2][0], remaining, rtol=1e-12)
    assert taken[2][1][0] == pytest.approx(0.25)


@pytest.mark.parametrize("case", ["turned", "unsteady", "not allowed", "diverging"])
def test_steps_not_extrapolated_outside_the_linear_regime(case):
    rng = np.random.default_rng(1)
    d = rng.normal(size=(1, 24))
    steps = [d, 0.5 * d, 0.25 * d]
    if case == "turned":
        steps[2] = 0.25 * rng.normal(size=(1, 24))  # not parallel to the previous one
    elif case == "unsteady":
        steps[2] = 0.05 * d  # ratio 0.1 after 0.5
    elif case == "diverging":
        steps = [d, 0.95 * d, 0.95**2 * d]
    last_dx, last_rate = np.full((1, 24), np.nan), np.full(1, np.nan)
    allowed = np.array([case != "not allowed"])
    for s in steps:
        out, assumed = S._extrapolate(s, np.arange(1), last_dx, last_rate, allowed)
    np.testing.assert_array_equal(out, steps[2])
    assert assumed[0] == 0.0


def sta_elastic(n=40, seed=4):
    """Markers of a knee moving freely (model None) solved with the elastic knee."""
    tr = make_trial("none", n, seed=seed)
    return tr, Elastic(w=1e-7)


def test_elastic_same_solution_fewer_iterations(monkeypatch):
    """On a trial whose frames converge linearly, every frame converges to the same U
    (within 1e-6 deg/mm) and the iterations do not grow; a frame of OTTAWA_walking
    (below, shared data) takes 9 instead of 14."""
    tr, joint = sta_elastic()
    calls = []
    extrapolate = S._extrapolate
    monkeypatch.setattr(S, "_extrapolate", lambda *a: calls.append(1) or extrapolate(*a))
    res = solve(tr.model, joint, tr.markers)
    assert calls  # the extrapolation ran
    monkeypatch.setattr(S, "EXTRAPOLATE", False)
    ref = solve(tr.model, joint, tr.markers)
    np.testing.assert_array_equal(res.status, ref.status)
    assert np.all(res.converged)
    assert np.max(np.abs(res.U - ref.U)) <= 1e-6
    assert res.iterations.sum() <= ref.iterations.sum()


def test_models_with_an_exact_hessian_are_not_extrapolated(monkeypatch):
    """Hinge (bilinear rows: exact Hessian, quadratic convergence): never extrapolated."""
    monkeypatch.setattr(S, "_extrapolate", lambda *a: pytest.fail("extrapolated"))
    tr = make_trial("none", 20, seed=4)
    joint = make_model("hinge").calibrate(tr.model.kinematics, tr.x_true[:1])
    assert np.all(solve(tr.model, joint, tr.markers).converged)


def test_ottawa_walking_elastic_frame_converges_faster(shared_data, monkeypatch):
    """The slowest elastic frame of OTTAWA_walking (rate -0.254 by Gauss-Newton: 14
    iterations) converges to the same kinematics in at most 10."""
    from solver.study.run import joint_for, prepare
    from solver.study.study_file import Study

    path = shared_data / "isb_sta" / "dataSample_OTTAWA_walking.mat"
    if not path.exists():
        pytest.skip("OTTAWA_walking not in the shared data")
    study = Study.for_trial(path)
    p = prepare(study)
    joint = joint_for(study, "elastic", p.model.kinematics, p.x_calibration, p.x_motion)
    frames = p.markers[100:115]
    exact = solve(p.model, joint, frames)  # with the Kronecker part of U's curvature
    # Gauss-Newton on the penalty (its curvature dropped), as before that curvature.
    monkeypatch.delattr(Elastic, "soft_curvature")
    res = solve(p.model, joint, frames)
    monkeypatch.setattr(S, "EXTRAPOLATE", False)
    ref = solve(p.model, joint, frames)
    assert np.all(res.converged) and np.all(ref.converged)
    assert ref.iterations.max() >= 13
    assert res.iterations.max() <= 10
    assert np.max(np.abs(res.U - ref.U)) <= 1e-6
    # The curvature (solver.joint_models.curvature) does better than the extrapolation.
    assert np.all(exact.converged) and exact.iterations.max() <= 8
    assert np.max(np.abs(exact.U - ref.U)) <= 1e-6
