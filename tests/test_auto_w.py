"""The elastic knee's automatic weight w (R2016's rule: marker term = deformation energy)."""

import json

import numpy as np
import pytest

from solver.joint_models import Elastic
from solver.natural_coordinates import points_from_Q
from solver.solve import SolveCancelled, solve
from solver.study.auto_w import RTOL, auto_weight
from solver.study.w_sweep import log_range, sweep_w
from solver.synthetic import generate_trial, make_trial
from solver.trials.marker_sets import MarkerSet, build_model_from_static


def _sta_trial(sta_scale, noise_mm, seed=2):
    """A synthetic stair ascent (R2016 markers, 30 Hz) with artefact, statically calibrated;
    the elastic model's U0 is the calibration pose."""
    gt = generate_trial("stair_ascent", seed=seed, rate=30.0, noise_mm=noise_mm,
                        sta_scale=sta_scale)
    model, x_cal, _ = build_model_from_static(gt.trial, MarkerSet.preset("r2016_10_markers"))
    idx = [gt.trial.labels.index(lab) for lab in model.marker_names]
    joint = Elastic(U0=model.kinematics.U(x_cal).mean(axis=0), w=1e-8)
    return model, joint, gt.trial.markers[:, idx]


def _terms_by_hand(model, joint, markers, w):
    """M and E at w, from a cold solve at w: the marker term from the segment points of
    the solution (natural coordinates, not the solver's interpolation vectors) and the
    energy from the elastic model at w, over the converged frames."""
    res = solve(model, Elastic(stiffness=joint.S[0], w=w, U0=joint.U0[0]), markers)
    ok = res.converged
    M = 0.0
    for seg in (0, 1):
        sel = model.marker_segment == seg
        pts = points_from_Q(res.x[ok, 12 * seg:12 * seg + 12], model.marker_local[sel])
        d = markers[ok][:, sel] - pts
        seen = np.all(np.isfinite(d), axis=-1)
        M += 0.5 * np.sum(np.where(seen, model.marker_weights[sel] * np.sum(
            np.nan_to_num(d) ** 2, -1), 0.0))
    E = Elastic(stiffness=joint.S[0], w=w, U0=joint.U0[0]).energy(res.U[ok]).sum()
    return M, E, int(ok.sum())


@pytest.fixture(scope="module")
def small_sta():
    return _sta_trial(0.1, 0.1)


def test_the_returned_w_meets_the_rule_with_few_solves(small_sta):
    model, joint, markers = small_sta
    aw = auto_weight(model, joint, markers)
    assert aw.met and aw.solves <= 30 and aw.root == "last"
    assert 1e-12 <= aw.w <= 1e-2
    M, E, frames = _terms_by_hand(model, joint, markers, aw.w)
    assert frames == aw.frames == len(markers)
    assert E == pytest.approx(M, rel=RTOL)  # the rule, recomputed independently
    assert aw.marker_term == pytest.approx(M, rel=1e-6)
    assert aw.energy_term == pytest.approx(E, rel=1e-6)
    assert "root" in aw.note
    d = aw.to_dict()
    assert json.loads(json.dumps(d)) == d and d["met"] is True and d["w"] == aw.w


def test_the_first_root_is_a_weaker_penalty_that_also_meets_the_rule(small_sta):
    model, joint, markers = small_sta
    last = auto_weight(model, joint, markers)
    first = auto_weight(model, joint, markers, root="first")
    assert first.met and first.w < 0.5 * last.w
    M, E, _ = _terms_by_hand(model, joint, markers, first.w)
    assert E == pytest.approx(M, rel=RTOL)


def test_the_last_root_stays_put_as_the_noise_vanishes_and_the_first_does_not():
    """Why "last" is the default: measured on the same stair ascent."""
    w = {}
    for case in ((0.05, 0.05), (0.0, 0.05), (0.0, 0.0)):
        trial = _sta_trial(*case)
        w[case] = {root: auto_weight(*trial, root=root) for root in ("last", "first")}
        assert all(a.met for a in w[case].values())
    last = [w[c]["last"].w for c in w]
    first = [w[c]["first"].w for c in w]
    assert max(last) < 2.0 * min(last)  # 2.7e-9 .. 4.0e-9
    assert first[0] < 1e-2 * last[0] and first[1] < 0.2 * first[0]  # follows the noise ...
    assert first[2] == pytest.approx(last[2])  # ... then leaves: one root, noise-free


def test_no_root_with_a_realistic_artefact_gives_the_largest_ratio():
    model, joint, markers = _sta_trial(1.0, 0.5)
    aw = auto_weight(model, joint, markers)
    assert not aw.met and aw.solves <= 30
    assert "largest E/M" in aw.note and f"{aw.ratio:.3g}" in aw.note
    assert 0 < aw.ratio < 1 - RTOL
    # No value of a sweep (one batched solve, its sums per w) does better.
    sw = sweep_w(model, joint, markers, log_range(1e-12, 1e-2, 41))
    ratios = sw.energy_term / sw.marker_term
    assert np.all(ratios < 1.0)
    assert aw.ratio >= ratios.max() - 1e-9
    k = int(np.argmax(ratios))
    assert sw.w[k - 1] <= aw.w <= sw.w[k + 1]


def test_markers_fitted_exactly_leave_nothing_to_balance():
    """Noise-free truth whose secondary DoFs are U0: M = E = 0 at every w (round-off)."""
    tr = make_trial("elastic", 30, seed=4)
    joint = Elastic(w=2e-8)
    aw = auto_weight(tr.model, joint, tr.markers)
    assert not aw.met and aw.w == 2e-8  # the study's w is kept
    assert "fitted exactly" in aw.note and aw.solves == 11
    json.dumps(aw.to_dict())


def test_bad_arguments_and_cancel():
    tr = make_trial("none", 10, seed=1, noise_mm=1.0)
    for lo, hi in ((1e-5, 1e-9), (0.0, 1e-3), (np.nan, 1.0), (1e-9, np.inf)):
        with pytest.raises(ValueError, match="auto w"):
            auto_weight(tr.model, Elastic(), tr.markers, lo=lo, hi=hi)
    with pytest.raises(ValueError, match="root"):
        auto_weight(tr.model, Elastic(), tr.markers, root="middle")
    with pytest.raises(SolveCancelled):
        auto_weight(tr.model, Elastic(), tr.markers, cancel=lambda: True)
    seen = []
    auto_weight(tr.model, Elastic(), tr.markers, progress=lambda f, m: seen.append(f))
    assert seen and all(0.0 <= f <= 1.0 for f in seen)


def test_a_range_where_the_energy_always_dominates_says_so():
    """Noise-free truth away from U0: E/M is 58 .. 580 over 1e-12 .. 1e-11."""
    tr = make_trial("none", 20, seed=2)
    aw = auto_weight(tr.model, Elastic(), tr.markers, lo=1e-12, hi=1e-11)
    assert not aw.met and aw.solves == 2 and aw.w == pytest.approx(1e-11)
    assert aw.ratio > 1 and "exceeds the marker term at every w" in aw.note
    full = auto_weight(tr.model, Elastic(), tr.markers)
    assert full.met and full.w > 1e-11


def test_a_pair_of_roots_between_grid_values_is_found(small_sta, monkeypatch):
    """A grid too coarse to see E/M above 1 (one value every 4 decades): the search for the
    largest E/M finds it, then each root is refined on its side of the peak."""
    import solver.study.auto_w as auto_w

    model, joint, markers = small_sta
    fine = {root: auto_weight(model, joint, markers, root=root) for root in ("last", "first")}
    monkeypatch.setattr(auto_w, "GRID_PER_DECADE", 0.25)
    for root in ("last", "first"):
        aw = auto_weight(model, joint, markers, root=root)
        assert aw.met and "near the largest E/M" in aw.note and aw.solves <= 30
        assert aw.w == pytest.approx(fine[root].w, rel=0.01)
