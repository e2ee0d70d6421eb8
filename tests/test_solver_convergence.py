"""Convergence is judged on the step that is taken (issue 12, review finding).

Linearly converging problems (rows through U(x): elastic, coupling) have their Newton steps
extrapolated (:func:`solver.solve._extrapolate`). The convergence test judges the Newton
step; a converging step that was then extrapolated moved the frame away from the point the
test judged, unverified (on the shared ISB trials 2-32 frames a trial ended so). A converging
step must be taken as it is.
"""

import numpy as np
import pytest

import solver.solve as S
from solver.joint_models import Elastic
from solver.synthetic.poses import make_trial


def record_extrapolation(monkeypatch):
    """Wrap _extrapolate: every call's problems, Newton steps and steps taken."""
    calls = []
    orig = S._extrapolate

    def wrapped(dx, a, last_dx, last_rate, allowed):
        out, rho = orig(dx, a, last_dx, last_rate, allowed)
        calls.append((a.copy(), dx.copy(), np.array(out, copy=True)))
        return out, rho

    monkeypatch.setattr(S, "_extrapolate", wrapped)
    return calls


@pytest.mark.parametrize("model", ["elastic", "coupling"])
def test_last_step_of_a_converged_frame_is_not_extrapolated(monkeypatch, model):
    """Every converged frame's last step is its Newton step: the returned point is the one
    the convergence test judged. Fails on the code before the fix (frames whose last step
    was extrapolated: 27 of 150 elastic, 3 of 150 coupling here)."""
    if model == "elastic":
        tr = make_trial("none", 150, seed=4, noise_mm=2.0)
        mb, joint, markers = tr.model, Elastic(w=1e-7), tr.markers
        # Gauss-Newton on the penalty, whose steps are extrapolated most (U's curvature,
        # solver.joint_models.curvature, leaves few to extrapolate on this trial).
        monkeypatch.delattr(Elastic, "soft_curvature", raising=False)
    else:
        tr = make_trial("coupling", 150, seed=3, noise_mm=2.0)
        mb, joint, markers = tr.model, tr.joint, tr.markers
    calls = record_extrapolation(monkeypatch)
    res = S.solve(mb, joint, markers)  # one chunk, no coarse pass: positions are frames
    assert res.converged.all()
    extrapolated = np.zeros(len(markers), bool)
    applied_extra = np.zeros(len(markers))
    for a, newton, taken in calls:  # the last call that holds a frame is its last step
        extrapolated[a] = np.any(taken != newton, axis=1)
        applied_extra[a] = np.max(np.abs(taken - newton), axis=1)
    if model == "elastic":  # extrapolated along the way: the test sees the mechanism work
        assert any(np.any(t != d) for _, d, t in calls)
    assert not extrapolated[res.converged].any(), (
        f"{extrapolated.sum()} converged frames ended on an extrapolated step "
        f"(moved up to {applied_extra.max():.2g} m past the judged point)")


def test_convergence_unchanged_for_plain_newton(monkeypatch):
    """Models without rows through U(x) never extrapolate: the fix leaves them alone."""
    calls = record_extrapolation(monkeypatch)
    tr = make_trial("hinge", 60, seed=2, noise_mm=2.0)
    res = S.solve(tr.model, tr.joint, tr.markers)
    assert res.converged.all() and not calls


@pytest.mark.parametrize("model, seed, noise", [("elastic", 5, 3.0), ("coupling", 3, 5.0)])
def test_converged_frames_are_within_the_step_tolerance(model, seed, noise):
    """Rows through U(x) converge fast while their Kronecker curvature enters, then at the
    dropped curvature's rate: a frame judged by the first, faster ratio stopped up to
    1.1e-9 m from its solution (step tolerance 1e-10; fails before the fix). Each converged
    frame is within the tolerance of the solution solved to 1e-15."""
    tr = make_trial(model, 30, seed=seed, noise_mm=noise)
    res = S.solve(tr.model, tr.joint, tr.markers)
    tight = S.solve(tr.model, tr.joint, tr.markers,
                    options=S.SolverOptions(step_tolerance=1e-15, max_iterations=200))
    assert res.converged.all() and tight.converged.all()
    assert np.max(np.abs(res.x - tight.x)) <= S.SolverOptions().step_tolerance
