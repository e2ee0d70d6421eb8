"""The w sweep of the elastic knee."""

import numpy as np
import pytest

from solver.joint_models import Elastic, NoConstraint
from solver.solve import solve
from solver.study.w_sweep import log_range, sweep_w
from solver.synthetic import make_trial


def test_sweep_moves_from_model_none_to_the_neutral_pose():
    tr = make_trial("none", 40, seed=2, noise_mm=2.0)
    w = np.concatenate([[0.0], log_range(1e-11, 1e-3, 9)])
    res = sweep_w(tr.model, Elastic(), tr.markers, w, U_reference=tr.U_true)
    assert res.U.shape == (10, 40, 6) and np.all(res.converged_share == 1.0)
    free = solve(tr.model, NoConstraint(), tr.markers)
    np.testing.assert_allclose(res.U[0], free.U, atol=1e-9)  # w = 0 is model None
    # A stiffer penalty fits the markers worse and pulls the secondary DoFs to U0.
    assert np.all(np.diff(res.rms_mm) >= -1e-9)
    U0 = Elastic().U0[0]
    dist = np.nanmean(np.abs(res.U[..., 1:] - U0[1:]), axis=(1, 2))
    assert dist[-1] < 0.05 * dist[0]
    # Against the truth (which moves all DoFs), the RMSE of a penalised DoF grows with w.
    assert res.rmse("IER")[-1] > 5 * res.rmse("IER")[0]  # U0 IER = 11.7 deg, truth 0..-8
    assert res.summary[0]["rotations"]["mean_rmse"] > 0


def test_each_w_equals_a_separate_solve():
    tr = make_trial("elastic", 20, seed=3, noise_mm=3.0)
    w = [1e-9, 1e-7]
    res = sweep_w(tr.model, Elastic(), tr.markers, w)
    for k, wk in enumerate(w):
        single = solve(tr.model, Elastic(w=wk), tr.markers)
        np.testing.assert_allclose(res.U[k], single.U, atol=1e-7)
        assert res.rms_mm[k] == pytest.approx(np.mean(single.rms_mm))
    with pytest.raises(ValueError):
        log_range(1e-5, 1e-11)


def test_sweep_sums_the_two_objective_terms_and_takes_a_single_w():
    tr = make_trial("none", 25, seed=5, noise_mm=2.0)
    markers = tr.markers.copy()
    markers[3, 2] = np.nan  # a missing sample weighs nothing
    for w in ([1e-9, 1e-7], [3e-8]):  # one value of w used to fail (1-D status arrays)
        res = sweep_w(tr.model, Elastic(), markers, w)
        assert res.marker_term.shape == res.energy_term.shape == (len(w),)
        for k, wk in enumerate(w):
            joint = Elastic(w=wk)
            single = solve(tr.model, joint, markers)
            ok = single.converged
            pred = np.einsum("ma,fad->fmd", tr.model.marker_vectors(),
                             single.x[ok].reshape(-1, 8, 3))
            d2 = np.nansum((markers[ok] - pred) ** 2, axis=-1)
            assert res.marker_term[k] == pytest.approx(0.5 * d2.sum(), rel=1e-6)
            assert res.energy_term[k] == pytest.approx(joint.energy(single.U[ok]).sum(),
                                                       rel=1e-6)
            assert res.energy[k] == pytest.approx(res.energy_term[k] / ok.sum(), rel=1e-9)
