"""The fixed cost of a solve (issue 12): what the solves of one trial share is computed once,
under a key that changes whenever what it is computed from changes."""

import numpy as np

import solver.solve as S
from solver.joint_models import Elastic, make_model
from solver.synthetic.poses import make_trial


def count_calls(monkeypatch, name):
    calls = []
    orig = getattr(S, name)
    monkeypatch.setattr(S, name, lambda *a, **k: calls.append(1) or orig(*a, **k))
    return calls


def test_solves_of_one_trial_share_the_marker_start(monkeypatch):
    """Every knee model of a study (and a re-solve after an edit of w) starts from the same
    marker fit: it is computed once (fails before: once a solve)."""
    S._STARTS.clear()
    calls = count_calls(monkeypatch, "initial_guess")
    tr = make_trial("none", 30, seed=5, noise_mm=1.0)
    for joint in (make_model("none"), make_model("spherical"), Elastic(w=1e-7), Elastic(w=1e-6)):
        assert S.solve(tr.model, joint, tr.markers).converged.all()
    assert len(calls) == 1


def test_a_changed_trial_or_model_gets_its_own_start(monkeypatch):
    """Other markers (also the same array changed in place), another segment geometry: a new
    start, equal to the marker fit of what is solved."""
    S._STARTS.clear()
    tr = make_trial("none", 20, seed=6, noise_mm=1.0)
    markers = tr.markers.copy()
    first = S.solve(tr.model, make_model("none"), markers)
    markers[3, 0] += 0.01  # the caller's array changed after the solve
    res = S.solve(tr.model, make_model("none"), markers)
    np.testing.assert_allclose(res.x[3], S.initial_guess(tr.model, markers)[3], atol=1e-12)
    assert not np.allclose(res.x[3], first.x[3])
    np.testing.assert_array_equal(res.x[:3], first.x[:3])
    other = make_trial("none", 20, seed=6, noise_mm=1.0, oblique=False)
    res2 = S.solve(other.model, make_model("none"), other.markers)
    np.testing.assert_allclose(res2.x, S.initial_guess(other.model, other.markers), atol=1e-12)


def test_cached_start_is_never_written():
    """The shared start is read only: a solve (or a caller) cannot change it for the next."""
    S._STARTS.clear()
    tr = make_trial("hinge", 20, seed=7, noise_mm=1.0)
    S.solve(tr.model, tr.joint, tr.markers)
    entry = S._trial_start(tr.model, tr.markers)
    assert not entry.x.flags.writeable and not entry.U.flags.writeable
    again = S.solve(tr.model, tr.joint, tr.markers)
    assert again.converged.all()


def test_structure_arrays_follow_the_joint_constants():
    """The structure's derived arrays are cached by the rows' bytes: two hinges with other
    axes get their own, and the model's own arrays are never made read only."""
    tr = make_trial("none", 10, seed=8)
    kin = tr.model.kinematics
    h1 = make_model("hinge").calibrate(kin, tr.x_true[:1])
    h2 = make_model("hinge").calibrate(kin, tr.x_true[5:6])
    s1, s2 = S._Structure(tr.model, h1), S._Structure(tr.model, h2)
    assert not np.array_equal(s1.alpha, s2.alpha) or not np.array_equal(s1.target, s2.target)
    np.testing.assert_array_equal(S._Structure(tr.model, h1).csym, s1.csym)
    sph = make_model("spherical").calibrate(kin, tr.x_true[:1])
    S._Structure(tr.model, sph)
    assert sph.linear_rows(kin).alpha.flags.writeable


def test_clear_trial_starts_makes_the_next_solve_compute_its_own():
    """The benchmark's cold solves: after clear_trial_starts() the start is computed again."""
    trial = make_trial("hinge", 12, seed=5, noise_mm=1.0)
    S.solve(trial.model, trial.joint, trial.markers)
    assert len(S._STARTS) >= 1
    S.clear_trial_starts()
    assert len(S._STARTS) == 0
    a = S.solve(trial.model, trial.joint, trial.markers)
    assert len(S._STARTS) == 1
    b = S.solve(trial.model, trial.joint, trial.markers)  # warm: the same answer
    np.testing.assert_array_equal(a.U, b.U)


def test_the_shared_starts_are_bounded_in_bytes(monkeypatch):
    """Long trials: the cache keeps what fits in its byte bound (the newest always)."""
    S.clear_trial_starts()
    tr = make_trial("none", 40, seed=6, noise_mm=1.0)
    one = S._TrialStart(tr.model, np.array(tr.markers, float)).nbytes
    monkeypatch.setattr(S, "_STARTS_MAX_BYTES", int(2.5 * one))
    for k in range(5):
        S.solve(tr.model, tr.joint, tr.markers + 1e-3 * k)  # five different trials
    assert len(S._STARTS) == 2
    monkeypatch.setattr(S, "_STARTS_MAX_BYTES", one // 2)
    S.solve(tr.model, tr.joint, tr.markers + 1.0)
    assert len(S._STARTS) == 1  # the newest, bigger than the bound alone, is kept
    S.clear_trial_starts()
