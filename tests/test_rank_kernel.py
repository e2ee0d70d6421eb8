"""The compiled loops of the rank test (solver/rank_kernel.py) against the numpy paths they
replace: the scaled KKT matrix (solver.solve._scaled_kkt_numpy) bit for bit, its
asymmetry (solver.sigma_min.skew) to rounding."""

import numpy as np
import pytest

import solver.solve as S
from solver import rank_kernel
from solver.model import MultibodyModel
from solver.synthetic.poses import make_trial

MODELS = ("none", "spherical", "hinge", "parallel", "parallel_soft", "coupling", "elastic")


def kkt_at(mb, joint, x, markers, lam_sd=0.0, seed=1):
    """G (with random multipliers of spread lam_sd, as at a converged frame), At, Winv of
    the KKT matrix at poses x."""
    st = S._Structure(mb, joint)
    vis = np.all(np.isfinite(markers), axis=-1)
    M = ((vis * mb.marker_weights) @ st.amark_outer).reshape(-1, 8, 8)
    lam = np.random.default_rng(seed).normal(0.0, lam_sd, (x.shape[0], st.nb))
    _, At, Winv, _, _ = st.rows(x, np.zeros(x.shape[0], int))
    return M + (lam @ st.csym_flat).reshape(-1, 8, 8), At, Winv


def near_coplanar(tr, offset=5e-4):
    """The shank's four markers in the plane n_x = 0.08 but one, ``offset`` out of it."""
    n = tr.model.marker_local.copy()
    n[6:, 0] = 0.08
    n[9, 0] += offset
    return MultibodyModel(tr.model.kinematics, tr.model.marker_names,
                          tr.model.marker_segment, n)


def same(G, At, Winv):
    K0, d0 = S._scaled_kkt_numpy(G, At, Winv)
    K1, d1 = rank_kernel.scaled_kkt(G, At, Winv)
    np.testing.assert_array_equal(K1, K0)
    np.testing.assert_array_equal(d1, d0)
    return K0


@pytest.mark.parametrize("code", MODELS)
def test_kkt_matrices_of_every_model_bit_for_bit(code):
    tr = make_trial(code, 30, seed=6, noise_mm=1.0)
    mb = near_coplanar(tr)
    G, At, Winv = kkt_at(mb, tr.joint, tr.x_true, mb.markers_from_x(tr.x_true), 1e2)
    K = same(G, At, Winv)
    assert (Winv is not None) == (code in ("parallel_soft", "elastic"))
    assert K.shape[1] == 24 + At.shape[2]


def test_segment_blocks_soft_rows_and_odd_values_bit_for_bit():
    rng = np.random.default_rng(3)
    P = 40
    G = rng.normal(size=(P, 4, 4)) * 10.0 ** rng.uniform(-6, 6, (P, 1, 1))
    At = rng.normal(size=(P, 12, 7)) * (rng.random((P, 12, 7)) < 0.4)  # sparse, as A is
    Winv = rng.normal(size=(P, 3, 3)) * 10.0 ** rng.uniform(-3, 14, (P, 1, 1))
    same(G, At, None)
    same(G, At, Winv)  # compliances above 1e12 are capped
    G[0, 1, 2], At[1, 3, 4], Winv[2, 0, 1], Winv[3, 1, 1] = np.nan, np.inf, np.nan, -np.inf
    At[4] = 0.0  # a row with no entry: scaled by the floor 1e-300
    with np.errstate(all="ignore"):
        same(G, At, Winv)


def test_switched_off_the_numpy_path_is_used(monkeypatch):
    tr = make_trial("hinge", 5, seed=2)
    G, At, Winv = kkt_at(tr.model, tr.joint, tr.x_true, tr.markers)
    calls = []
    monkeypatch.setattr(rank_kernel, "scaled_kkt", lambda *a: calls.append(1))
    monkeypatch.setattr(rank_kernel, "ENABLED", False)
    K, d = S._scaled_kkt(G, At, Winv)
    assert not calls
    np.testing.assert_array_equal(K, S._scaled_kkt_numpy(G, At, Winv)[0])


def test_skew_matches_numpy():
    rng = np.random.default_rng(9)
    K = rng.standard_normal((50, 41, 41))
    K[:20] = K[:20] + np.swapaxes(K[:20], 1, 2)  # symmetric: exactly 0
    K[20:35] = K[20:35] + np.swapaxes(K[20:35], 1, 2) + 1e-15 * rng.standard_normal(
        (15, 41, 41))  # nearly symmetric, as the scaled KKT matrices
    nu = rank_kernel.skew(K)
    assert np.all(nu[:20] == 0.0)
    np.testing.assert_allclose(nu, S.sigma_min.skew(K), rtol=1e-12, atol=0)
    tr = make_trial("parallel", 20, seed=2)
    G, At, Winv = kkt_at(tr.model, tr.joint, tr.x_true, tr.markers, 1e2)
    Ks, _ = S._scaled_kkt(G, At, Winv)
    np.testing.assert_allclose(rank_kernel.skew(Ks), S.sigma_min.skew(Ks), rtol=1e-12,
                               atol=0)
