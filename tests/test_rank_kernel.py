"""The compiled loops of the rank test (solver/rank_kernel.py) against the numpy paths they
replace: the scaled KKT matrix (solver.solve._scaled_kkt_numpy) bit for bit, the Cholesky
certificate (solver.sigma_min.cholesky_bound) to rounding."""

import numpy as np
import pytest

import solver.solve as S
from solver import jit, rank_kernel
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
    monkeypatch.setattr(jit, "ENABLED", False)
    K, d = S._scaled_kkt(G, At, Winv)
    assert not calls
    np.testing.assert_array_equal(K, S._scaled_kkt_numpy(G, At, Winv)[0])


def test_cholesky_certificate_matches_numpy():
    """The compiled certificate (the batch innermost, the product over structural
    nonzeros) against sigma_min.cholesky_bound: the same bounds to rounding, the same
    decisions away from the edge of the Cholesky's reach, never a bound above the
    smallest singular value; NaN and infinity prove nothing."""
    rng = np.random.default_rng(9)
    tr = make_trial("hinge", 120, seed=2)
    G, At, Winv = kkt_at(tr.model, tr.joint, tr.x_true, tr.markers, 1.0)
    Ks, _ = S._scaled_kkt(G, At, Winv)
    n = Ks.shape[1]
    # Conditioning pushed from 1e0 to 1e12 by scaling one eigen-direction of each.
    w, V = np.linalg.eigh(0.5 * (Ks + np.swapaxes(Ks, 1, 2)))
    w[:, 0] = np.sign(w[:, 0]) * np.abs(w[:, -1]) * 10.0 ** rng.uniform(-12, 0, len(w))
    K = np.einsum("pij,pj,pkj->pik", V, w, V)
    K = np.concatenate([Ks, K])
    K[-1, 3, 4], K[-2, 0, 0] = np.nan, np.inf
    b1, f1 = rank_kernel.cholesky_bound(K)
    b0, f0 = S.sigma_min.cholesky_bound(K)
    s = np.linalg.svd(np.nan_to_num(K[:-2]), compute_uv=False)
    assert np.all(b1[-2:] == 0) and np.all(b0[-2:] == 0)
    np.testing.assert_allclose(f1[:-2], f0[:-2], rtol=1e-13)
    both = (b1 > 0) & (b0 > 0)
    np.testing.assert_allclose(b1[both], b0[both], rtol=1e-12)
    edge = np.abs(np.log(s[:, -1] / (np.sqrt(S.sigma_min.cholesky_shift(n)) * f0[:-2])))
    away = np.r_[edge > 0.1, False, False]
    np.testing.assert_array_equal(b1[away] > 0, b0[away] > 0)
    assert 0 < (b1 > 0).sum() < len(K) - 2
    assert np.all(b1[:-2] <= s[:, -1] + 100 * n * S.sigma_min.U * s[:, 0])


def test_cholesky_certificate_does_not_depend_on_the_batch():
    """Each matrix's bound is the same bit for bit whatever it is batched with (the
    skipped structural zeros add exact zeros) and however the batch is chunked."""
    tr = make_trial("hinge", 150, seed=4)
    G, At, Winv = kkt_at(tr.model, tr.joint, tr.x_true, tr.markers, 1.0)
    Ks, _ = S._scaled_kkt(G, At, Winv)
    noise = 1e-3 * np.random.default_rng(2).standard_normal(Ks[:20].shape)
    dense = Ks[:20] + noise + np.swapaxes(noise, 1, 2)  # symmetric, no zero left
    K = np.concatenate([Ks, dense])  # 170 matrices: three chunks, mixed sparsity
    b, f = rank_kernel.cholesky_bound(K)
    alone = [rank_kernel.cholesky_bound(K[i:i + 1]) for i in range(len(K))]
    np.testing.assert_array_equal(b, [a[0][0] for a in alone])
    np.testing.assert_array_equal(f, [a[1][0] for a in alone])
    assert (b > 0).all()
