"""Bland-Altman statistics against hand-computed values and scipy.stats."""

import numpy as np
import pytest
from scipy import stats

from solver.study.bland_altman import agreement, agreement_table, r2016_summary


def test_hand_computed_values():
    ref = np.array([1.0, 2.0, 3.0, 4.0])
    est = np.array([1.5, 2.0, 3.5, 5.0])  # differences 0.5, 0, 0.5, 1
    a = agreement(est, ref, "EF", "deg")
    assert a.n == 4 and a.left_out == 0
    assert a.bias == pytest.approx(0.5)
    assert a.sd == pytest.approx(np.sqrt(((0) ** 2 + 0.25 + 0 + 0.25) / 3))
    assert a.loa_low == pytest.approx(0.5 - 1.96 * a.sd)
    assert a.loa_high == pytest.approx(0.5 + 1.96 * a.sd)
    assert a.rmse == pytest.approx(np.sqrt((0.25 + 0 + 0.25 + 1) / 4))


def test_against_scipy_and_missing_frames_left_out():
    rng = np.random.default_rng(0)
    ref = rng.normal(size=200)
    est = 0.8 * ref + rng.normal(0, 0.3, 200) + 0.2
    est[[3, 50]] = np.nan
    ref[7] = np.nan
    a = agreement(est, ref)
    ok = np.isfinite(est) & np.isfinite(ref)
    assert a.n == 197 and a.left_out == 3
    d = est[ok] - ref[ok]
    assert a.bias == pytest.approx(stats.tmean(d))
    assert a.sd == pytest.approx(stats.tstd(d))
    assert a.r2 == pytest.approx(stats.pearsonr(est[ok], ref[ok]).statistic ** 2)


def test_constant_estimate_has_no_r2_but_all_other_statistics():
    ref = np.linspace(-2.0, 3.0, 50)
    a = agreement(np.zeros(50), ref, "LM", "mm")  # a spherical knee's displacement
    assert a.r2 is None
    assert a.bias == pytest.approx(-ref.mean())
    assert a.rmse == pytest.approx(np.sqrt(np.mean(ref**2)))
    assert np.isfinite(a.sd) and np.isfinite(a.loa_low)


def test_table_and_r2016_summary():
    rng = np.random.default_rng(1)
    ref = rng.normal(size=(100, 6))
    est = ref + np.array([1.0, -2.0, 3.0, 0.5, -0.5, 1.5])
    table = agreement_table(est, ref)
    assert list(table) == ["EF", "AA", "IER", "LM", "AP", "PD"]
    s = r2016_summary(table)
    assert s["rotations"]["mean_abs_bias"] == pytest.approx(2.0)
    assert s["displacements"]["mean_abs_bias"] == pytest.approx(2.5 / 3)
    assert s["rotations"]["mean_sd"] == pytest.approx(0.0, abs=1e-12)
    assert s["displacements"]["mean_rmse"] == pytest.approx(2.5 / 3)
