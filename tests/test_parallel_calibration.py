"""The parallel mechanisms' calibration: batched assembly paths, one calibration shared by
"parallel" and "parallel_soft", and what the soft model's synthetic trial is (issue 10)."""

from functools import cache

import numpy as np
import pytest

from solver.joint_models import make_model
from solver.joint_models import parallel as par
from solver.reference_solution import objective, solve_frame_slsqp
from solver.solve import solve
from solver.synthetic import make_trial
from tests.test_real_calibration import mechanism_trial


@pytest.fixture(autouse=True)
def _fresh_cache():
    par._SHARED.clear()
    yield
    par._SHARED.clear()


def _counting(monkeypatch):
    """Count the assembly-path solves (each call of the batched solver, whatever its size)."""
    calls = []
    real = par.assembly_paths

    def counted(*args, **kwargs):
        calls.append(len(np.atleast_2d(args[3])))
        return real(*args, **kwargs)

    monkeypatch.setattr(par, "assembly_paths", counted)
    return calls


@pytest.mark.parametrize("side", ["right", "left"])
def test_batched_paths_are_the_paths_one_at_a_time(side):
    """Several mechanisms solved together give each one's own path (same rows, same
    closure), including those whose path stops early at a fold."""
    model, truth, x_true, U_true, _ = mechanism_trial(side)
    kin = model.kinematics
    g = truth._geometry(kin)
    # Poses off the true mechanism, 0..120 deg of flexion: mechanisms of different ranges.
    off = np.random.default_rng(3).normal(0.0, 1.5, (7, 6))  # deg, mm
    off[:, 0] = 0.0
    starts = U_true[::20] + off
    radii, lengths = par._constants(kin, g, starts)
    target, scale = par._five_targets(radii, lengths)
    rows = truth._five_rows(kin)
    together = par.assembly_paths(kin, rows.alpha, rows.delta, target, scale, starts,
                                  lo=-150.0, hi=20.0)
    ranges = set()
    for c, U_c in enumerate(starts):
        alone = par.assembly_path(kin, truth._measured(kin, g, U_c)._five_rows(kin), U_c,
                                  lo=-150.0, hi=20.0)
        assert together[c].shape == alone.shape
        np.testing.assert_allclose(together[c], alone, atol=1e-9)
        ranges.add((round(alone[0, 0]), round(alone[-1, 0])))
    assert len(ranges) > 1  # the batch really mixes mechanisms of different ranges


def test_range_search_solves_every_candidate_in_one_batch(monkeypatch):
    """Regression (calibration took 2-3 s on the NTU trials, 70 % of a short study): the
    candidate mechanisms' paths are solved in one batch, not one after the other."""
    model, truth, x_true, U_true, x_cal = mechanism_trial("right")
    calls = _counting(monkeypatch)
    j = make_model("parallel", poses=model.kinematics.pose_at(U_true)).calibrate(
        model.kinematics, x_cal)
    # U_cal's own path, every candidate together, the chosen one's full table.
    assert len(calls) == 3 and calls[1] == par.MAX_CANDIDATES
    assert j.flexion_range[0] <= -125.0 and j.flexion_range[1] >= 5.0


@pytest.mark.parametrize("first, second", [("parallel", "parallel_soft"),
                                           ("parallel_soft", "parallel")])
def test_parallel_and_soft_share_one_calibration(monkeypatch, first, second):
    """The second model of a study reuses the first one's pose and path: same
    calibration_U and flexion_range, no path solved again, and its own copy of the table."""
    model, truth, x_true, U_true, x_cal = mechanism_trial("right")
    kin = model.kinematics
    poses = kin.pose_at(U_true)
    a = make_model(first, poses=poses).calibrate(kin, x_cal)
    calls = _counting(monkeypatch)
    b = make_model(second, poses=poses).calibrate(kin, x_cal)
    assert calls == []
    assert type(a) is not type(b)
    np.testing.assert_array_equal(a.calibration_U, b.calibration_U)
    assert a.flexion_range == b.flexion_range
    assert a.radii == b.radii and a.lengths == b.lengths
    b.path_table[:] = 0.0
    assert a.path_table[:, 0].min() <= -125.0  # not the same array


def test_shared_calibration_follows_its_inputs(monkeypatch):
    """Anything that changes the calibration is part of its key: other poses, another
    scale, another calibration pose or "mean" are calibrated afresh."""
    model, truth, x_true, U_true, x_cal = mechanism_trial("right")
    kin = model.kinematics
    poses = kin.pose_at(U_true)
    base = make_model("parallel", poses=poses).calibrate(kin, x_cal)
    calls = _counting(monkeypatch)
    scaled = make_model("parallel", poses=poses, scale=1.05).calibrate(kin, x_cal)
    assert calls and scaled.radii != base.radii
    n = len(calls)
    make_model("parallel", poses=poses[60:]).calibrate(kin, x_cal)
    assert len(calls) > n
    mean = make_model("parallel", calibration="mean", poses=poses).calibrate(kin, x_cal)
    np.testing.assert_allclose(mean.calibration_U, kin.U(x_cal)[0], atol=1e-9)
    assert mean.flexion_range[1] < -10.0  # the trial-mean mechanism, not the cached one
    other = make_model("parallel", poses=poses).calibrate(kin, kin.pose_at(U_true[:1]))
    np.testing.assert_allclose(other.calibration_U, U_true[0], atol=1e-9)  # spans: kept


@cache
def soft_trial():
    tr = make_trial("parallel_soft", n_frames=120)
    return tr, solve(tr.model, tr.joint, tr.markers)


def test_soft_synthetic_trial_with_the_lcl_penalised_is_not_a_known_answer():
    """Why make_trial("parallel_soft") with the R2017 weights is not recovered to 1e-6:
    the generator closes the hard R2016 mechanism (ACL, PCL, MCL constant), along which
    the LCL shortens by 1.55 mm over 0-70 deg; its weight-1 penalty moves the optimum
    off the truth by up to 0.02 deg. The solver finds that optimum (an independent SLSQP
    started from the truth agrees) and only the unstrained frames are exact."""
    tr, res = soft_trial()
    kin, joint = tr.model.kinematics, tr.joint
    assert joint.weights["LCL"] == 1.0 and res.converged.all()
    lcl = joint.ligament_lengths(kin, tr.x_true)[:, 3] - joint.lengths["LCL"]
    assert lcl.min() == pytest.approx(-1.554e-3, abs=2e-6)
    err = np.max(np.abs(res.U - tr.U_true), axis=1)
    exact = err < 1e-6
    assert exact.sum() == 2 and np.all(np.abs(lcl[exact]) < 1e-9)  # both at extension
    assert 0.015 < err.max() < 0.025
    for i in (30, 90):
        x, f, _ = solve_frame_slsqp(tr.model, joint, tr.markers[i], tr.x_true[i])
        np.testing.assert_allclose(kin.U(x[None])[0], res.U[i], atol=1e-6)
        assert objective(tr.model, joint, tr.markers[i], res.x[i]) < objective(
            tr.model, joint, tr.markers[i], tr.x_true[i])


def test_soft_synthetic_trial_without_the_lcl_is_recovered_exactly():
    tr = make_trial("parallel_soft", n_frames=120,
                    joint_params={"weights": {"ACL": 1e3, "PCL": 1e4, "MCL": 1e2, "LCL": 0.0}})
    res = solve(tr.model, tr.joint, tr.markers)
    assert res.converged.all()
    assert np.max(np.abs(res.U - tr.U_true)) < 1e-9
