"""Sensitivity analysis of the stiffness coefficients (METHOD Section 7)."""

import numpy as np
import pytest

from solver.joint_models import Elastic
from solver.solve import solve
from solver.stiffness import StiffnessMatrix
from solver.study.sensitivity import (
    COEFFICIENTS,
    SensitivitySettings,
    coefficient_sd,
    run_sensitivity,
    sample_stiffness,
)
from solver.synthetic import make_trial

S = StiffnessMatrix.r2016()


def test_samples_are_spd_trace_scaled_and_reproducible():
    st = SensitivitySettings(runs=200, candidates=20000, seed=3)
    a, b = sample_stiffness(S, st), sample_stiffness(S, st)
    np.testing.assert_array_equal(a.matrices, b.matrices)
    assert a.matrices.shape == (200, 6, 6)
    assert np.all(np.linalg.eigvalsh(a.matrices[:, 1:, 1:])[:, 0] > 0)
    np.testing.assert_allclose(np.trace(a.matrices[:, 1:, 1:], axis1=1, axis2=2),
                               np.trace(S.reduced))
    np.testing.assert_allclose(a.matrices, np.swapaxes(a.matrices, 1, 2))
    # EF row and column are the nominal ones (never used by the model).
    np.testing.assert_array_equal(a.matrices[:, 0, :], np.broadcast_to(S.values[0], (200, 6)))
    c = sample_stiffness(S, SensitivitySettings(runs=200, candidates=20000, seed=4))
    assert not np.allclose(a.matrices, c.matrices)


def test_kept_matrices_are_the_first_spd_ones_in_sampling_order():
    small = sample_stiffness(S, SensitivitySettings(runs=50, candidates=20000, seed=1))
    large = sample_stiffness(S, SensitivitySettings(runs=120, candidates=20000, seed=1))
    np.testing.assert_array_equal(small.coefficients, large.coefficients[:50])
    assert small.candidates_examined < large.candidates_examined


def test_marginals_follow_the_documented_spread():
    # A well-conditioned matrix with one zero coefficient: with a small spread every
    # candidate is SPD and no diagonal is truncated, so the kept sample keeps the
    # Gaussian marginals (the R2016 matrix is nearly singular: most would be discarded).
    V = np.diag([100.0, 10.0, 20.0, 30.0, 40.0, 50.0]) + 1.0
    V[4, 5] = V[5, 4] = 0.0
    W = StiffnessMatrix(V)
    st = SensitivitySettings(runs=3000, candidates=3000, seed=0, spread=0.2,
                             trace_scaling=False)
    smp = sample_stiffness(W, st)
    sd = coefficient_sd(W, 0.2, 0.1)
    nominal = np.array([V[i, j] for i, j in COEFFICIENTS])
    assert smp.spd_fraction == 1.0
    # Latin hypercube: the sample mean is much closer to nominal than random sampling.
    err = np.abs(smp.coefficients.mean(0) - nominal) / (sd / np.sqrt(3000))
    assert err.max() < 0.2, err
    np.testing.assert_allclose(smp.coefficients.std(0), sd, rtol=0.02)
    k = COEFFICIENTS.index((4, 5))  # AP-PD: nominal 0, absolute spread
    assert sd[k] == pytest.approx(0.2 * 0.1 * np.sqrt(41.0 * 51.0))
    assert coefficient_sd(S, 50.0, 0.1)[k] == pytest.approx(50.0 * 0.1 * np.sqrt(1000.0))


def test_diagonals_are_truncated_positive_with_a_wide_spread():
    smp = sample_stiffness(S, SensitivitySettings(runs=300, candidates=20000, seed=2,
                                                  trace_scaling=False))
    diag = [k for k, (i, j) in enumerate(COEFFICIENTS) if i == j]
    assert np.all(smp.coefficients[:, diag] > 0)


def test_runs_are_one_batched_solve_equal_to_separate_solves():
    tr = make_trial("elastic", 30, seed=5, noise_mm=3.0)
    st = SensitivitySettings(runs=6, candidates=2000, seed=7)
    res = run_sensitivity(tr.model, tr.joint, tr.markers, st)
    assert res.U_runs.shape == (6, 30, 6) and res.converged_share == 1.0
    for k in (0, 5):
        single = solve(tr.model, Elastic(stiffness=res.sample.matrices[k], w=tr.joint.w[0],
                                         U0=tr.joint.U0[0]), tr.markers)
        np.testing.assert_allclose(res.U_runs[k], single.U, atol=1e-7)
    np.testing.assert_allclose(res.mean, res.U_runs.mean(0))
    lo, hi = res.corridor(1.96)
    np.testing.assert_allclose(hi - lo, 2 * 1.96 * res.U_runs.std(0, ddof=1), atol=1e-9)
    # Flexion is not penalised: it barely moves across stiffness matrices.
    assert res.max_sd()["EF"] < res.max_sd()["AP"]


def test_cancel_stops_the_analysis():
    from solver.solve import SolveCancelled

    tr = make_trial("elastic", 20, seed=5, noise_mm=3.0)
    calls = []

    def cancel():
        calls.append(1)
        return len(calls) > 3

    with pytest.raises(SolveCancelled):
        run_sensitivity(tr.model, tr.joint, tr.markers,
                        SensitivitySettings(runs=10, candidates=2000), cancel=cancel)
