"""Natural coordinates of a segment (METHOD Section 2)."""

import numpy as np
import pytest

from solver.natural_coordinates import (
    Q_from_frame,
    Q_from_proximal_frame,
    SegmentParameters,
    assemble,
    direction_vector,
    frame,
    interpolation_matrix,
    local_coordinates,
    local_from_scs,
    point_vector,
    points_from_Q,
    proximal_frame,
    rigid_constraints,
    rigid_constraints_jacobian,
    split,
)

RNG_SEED = 20240611


def random_rotations(rng, n):
    """n uniformly distributed proper rotations (n, 3, 3) (QR of Gaussian matrices)."""
    q, r = np.linalg.qr(rng.normal(size=(n, 3, 3)))
    q = q * np.sign(np.diagonal(r, axis1=-2, axis2=-1))[..., None, :]
    q[np.linalg.det(q) < 0, :, 0] *= -1.0
    return q


def random_parameters(rng, count):
    """Segment parameters with every angle at least 3 deg away from 90 deg (realisable:
    all angles within 20 deg of 90 keep the Gram matrix of (u, v/L, w) positive definite)."""
    out = []
    for _ in range(count):
        off = rng.uniform(3.0, 20.0, 3) * rng.choice([-1.0, 1.0], 3)
        a, b, g = np.deg2rad(90.0 + off)
        out.append(SegmentParameters(rng.uniform(0.2, 0.5), a, b, g))
    return out


def assert_orthonormal(R, atol=1e-12):
    I = np.broadcast_to(np.eye(3), R.shape)
    np.testing.assert_allclose(np.swapaxes(R, -1, -2) @ R, I, atol=atol)
    np.testing.assert_allclose(np.linalg.det(R), 1.0, atol=atol)


# --------------------------------------------------------------------------- Jacobian
def test_rigid_constraints_jacobian_matches_central_differences():
    rng = np.random.default_rng(RNG_SEED)
    params = SegmentParameters(0.4, np.deg2rad(80.0), np.deg2rad(100.0), np.deg2rad(85.0))
    Q = rng.normal(size=(200, 12))  # far from rigid on purpose
    J = rigid_constraints_jacobian(Q)
    assert J.shape == (200, 6, 12)
    h = 1e-6
    E = np.eye(12) * h
    fp = rigid_constraints(Q[:, None, :] + E, params)  # (200, 12, 6)
    fm = rigid_constraints(Q[:, None, :] - E, params)
    J_fd = np.swapaxes((fp - fm) / (2 * h), -1, -2)
    scale = np.max(np.abs(J), axis=(-1, -2), keepdims=True)
    assert np.max(np.abs(J - J_fd) / scale) < 1e-7


def test_rigid_constraints_jacobian_rows_as_in_method():
    rng = np.random.default_rng(1)
    Q = rng.normal(size=12)
    u, rP, rD, w = split(Q)
    v = rP - rD
    z = np.zeros(3)
    expected = np.array([
        np.concatenate([2 * u, z, z, z]),
        np.concatenate([v, u, -u, z]),
        np.concatenate([w, z, z, u]),
        np.concatenate([z, 2 * v, -2 * v, z]),
        np.concatenate([z, w, -w, v]),
        np.concatenate([z, z, z, 2 * w]),
    ])
    np.testing.assert_allclose(rigid_constraints_jacobian(Q), expected, rtol=0, atol=1e-15)


# ------------------------------------------------------------------------ B and B'
@pytest.mark.parametrize("k", range(8))
def test_Q_from_frame_is_rigid_and_frame_roundtrip(k):
    rng = np.random.default_rng(RNG_SEED + k)
    params = random_parameters(rng, 1)[0]
    R = random_rotations(rng, 50)
    o = rng.normal(size=(50, 3))
    Q = Q_from_frame(R, o, params)
    assert Q.shape == (50, 12)
    np.testing.assert_allclose(rigid_constraints(Q, params), 0.0, atol=1e-13)
    # The constants measured on Q are the ones it was built with.
    u, rP, rD, w = split(Q)
    v = rP - rD
    np.testing.assert_allclose(np.linalg.norm(v, axis=-1), params.length, rtol=1e-13)
    cosang = lambda a, b: np.sum(a * b, -1) / np.linalg.norm(a, axis=-1) / np.linalg.norm(  # noqa: E731
        b, axis=-1)
    np.testing.assert_allclose(cosang(v, w), np.cos(params.alpha), atol=1e-13)
    np.testing.assert_allclose(cosang(u, w), np.cos(params.beta), atol=1e-13)
    np.testing.assert_allclose(cosang(u, v), np.cos(params.gamma), atol=1e-13)

    R2, o2 = frame(Q, params)
    np.testing.assert_allclose(R2, R, atol=1e-13)
    np.testing.assert_allclose(o2, o, atol=1e-15)
    # X = u, Y in the (u, v) plane on v's side, origin P.
    np.testing.assert_allclose(R2[..., :, 0], u, atol=1e-13)
    np.testing.assert_allclose(np.sum(np.cross(u, v) * R2[..., :, 2], -1),
                               np.linalg.norm(np.cross(u, v), axis=-1), rtol=1e-12)
    assert np.all(np.sum(R2[..., :, 1] * v, -1) > 0)


@pytest.mark.parametrize("k", range(8))
def test_proximal_frame_is_orthonormal_and_roundtrips(k):
    rng = np.random.default_rng(100 + k)
    params = random_parameters(rng, 1)[0]
    assert abs(np.rad2deg(params.beta) - 90.0) >= 3.0
    R = random_rotations(rng, 50)
    o = rng.normal(size=(50, 3))
    Q = Q_from_frame(R, o, params)
    Rp, oD = proximal_frame(Q, params)
    # A bracket misplaced in B'(0, 1) makes this frame non-orthogonal when beta != 90 deg.
    assert_orthonormal(Rp, atol=1e-12)
    u, rP, rD, w = split(Q)
    np.testing.assert_allclose(oD, rD, atol=1e-15)
    np.testing.assert_allclose(Rp[..., :, 2], w, atol=1e-13)  # Z = w
    # u lies in the (X, Z) plane with u.X = sin(beta) > 0.
    np.testing.assert_allclose(np.sum(u * Rp[..., :, 1], -1), 0.0, atol=1e-13)
    np.testing.assert_allclose(np.sum(u * Rp[..., :, 0], -1), np.sin(params.beta), atol=1e-13)
    # Roundtrip in both directions.
    np.testing.assert_allclose(Q_from_proximal_frame(Rp, oD, params), Q, atol=1e-13)
    R_new = random_rotations(rng, 50)
    o_new = rng.normal(size=(50, 3))
    Q2 = Q_from_proximal_frame(R_new, o_new, params)
    np.testing.assert_allclose(rigid_constraints(Q2, params), 0.0, atol=1e-13)
    R3, o3 = proximal_frame(Q2, params)
    np.testing.assert_allclose(R3, R_new, atol=1e-13)
    np.testing.assert_allclose(o3, o_new, atol=1e-15)


def test_B_prime_element_01():
    params = SegmentParameters(0.4, np.deg2rad(83.0), np.deg2rad(104.0), np.deg2rad(95.0))
    L, a, b, g = params.length, params.alpha, params.beta, params.gamma
    Bp = params.B_prime()
    assert Bp[0, 1] == pytest.approx(L * (np.cos(g) - np.cos(a) * np.cos(b)) / np.sin(b),
                                     rel=1e-14)
    # Columns of B' are u, v, w in the proximal frame: their lengths and angles are the
    # segment's constants.
    G = Bp.T @ Bp
    np.testing.assert_allclose(G, [[1, L * np.cos(g), np.cos(b)],
                                   [L * np.cos(g), L**2, L * np.cos(a)],
                                   [np.cos(b), L * np.cos(a), 1]], atol=1e-14)
    B = params.B()
    np.testing.assert_allclose(B.T @ B, G, atol=1e-14)


def test_right_angles_give_plain_frames():
    rng = np.random.default_rng(5)
    params = SegmentParameters(0.43)
    R = random_rotations(rng, 10)
    o = rng.normal(size=(10, 3))
    Q = Q_from_frame(R, o, params)
    u, rP, rD, w = split(Q)
    expected = np.stack([u, (rP - rD) / params.length, w], axis=-1)
    np.testing.assert_allclose(frame(Q, params)[0], expected, atol=1e-14)
    np.testing.assert_allclose(proximal_frame(Q, params)[0], expected, atol=1e-14)


# ------------------------------------------------------------- interpolation / local
def test_points_interpolation_and_local_coordinates_agree():
    rng = np.random.default_rng(7)
    Q = rng.normal(size=(30, 12))  # arbitrary (non-rigid, non-orthogonal) bases
    n = rng.normal(size=(5, 3))
    u, rP, rD, w = split(Q)
    v = rP - rD
    expected = (rP[:, None] + n[None, :, 0:1] * u[:, None] + n[None, :, 1:2] * v[:, None]
                + n[None, :, 2:3] * w[:, None])
    r = points_from_Q(Q, n)
    assert r.shape == (30, 5, 3)
    np.testing.assert_allclose(r, expected, rtol=1e-13, atol=1e-13)
    N = interpolation_matrix(n)
    assert N.shape == (5, 3, 12)
    np.testing.assert_allclose(np.einsum("mij,fj->fmi", N, Q), expected, rtol=1e-13,
                               atol=1e-13)
    # N = [n1 I, (1 + n2) I, -n2 I, n3 I]
    np.testing.assert_array_equal(N[0, :, 3:6], (1 + n[0, 1]) * np.eye(3))
    np.testing.assert_array_equal(N[0, :, 6:9], -n[0, 1] * np.eye(3))
    # The non-orthogonal projection inverts the interpolation.
    n_back = local_coordinates(Q[:, None, :], r)
    np.testing.assert_allclose(n_back, np.broadcast_to(n, n_back.shape), rtol=1e-9,
                               atol=1e-9)
    # Interpolation vectors.
    np.testing.assert_array_equal(point_vector(n[0]),
                                  [n[0, 0], 1 + n[0, 1], -n[0, 1], n[0, 2]])
    np.testing.assert_array_equal(direction_vector(n[0]),
                                  [n[0, 0], n[0, 1], -n[0, 1], n[0, 2]])


def test_direction_interpolation_has_no_translation():
    rng = np.random.default_rng(8)
    Q = rng.normal(size=(20, 12))
    n = rng.normal(size=3)
    u, rP, rD, w = split(Q)
    Nd = interpolation_matrix(n, direction=True)
    assert Nd.shape == (3, 12)
    d = Q @ Nd.T
    np.testing.assert_allclose(d, n[0] * u + n[1] * (rP - rD) + n[2] * w, rtol=1e-13,
                               atol=1e-13)
    # Translating the segment leaves directions unchanged, points move with it.
    t = rng.normal(size=3)
    Qt = assemble(u, rP + t, rD + t, w)
    np.testing.assert_allclose(Qt @ Nd.T, d, atol=1e-13)
    N = interpolation_matrix(n)
    np.testing.assert_allclose(Qt @ N.T, Q @ N.T + t, atol=1e-13)


def test_local_from_scs_places_points_in_the_segment_frame():
    rng = np.random.default_rng(9)
    params = random_parameters(rng, 1)[0]
    R = random_rotations(rng, 15)
    o = rng.normal(size=(15, 3))
    Q = Q_from_frame(R, o, params)
    r_loc = rng.normal(size=(4, 3)) * 0.1
    n = local_from_scs(r_loc, params)
    np.testing.assert_allclose(points_from_Q(Q, n), o[:, None] + np.einsum("fij,mj->fmi",
                                                                            R, r_loc),
                               atol=1e-13)
    np.testing.assert_allclose(n @ params.B().T, r_loc, atol=1e-15)


# ------------------------------------------------------------------- parameters
def test_segment_parameters_from_Q_recovers_constants():
    rng = np.random.default_rng(11)
    for params in random_parameters(rng, 6):
        Q = Q_from_frame(random_rotations(rng, 12), rng.normal(size=(12, 3)), params)
        est = SegmentParameters.from_Q(Q)
        assert est.length == pytest.approx(params.length, rel=1e-12)
        assert est.alpha == pytest.approx(params.alpha, abs=1e-12)
        assert est.beta == pytest.approx(params.beta, abs=1e-12)
        assert est.gamma == pytest.approx(params.gamma, abs=1e-12)
        one = SegmentParameters.from_Q(Q[0])
        assert one.length == pytest.approx(params.length, rel=1e-12)
        assert one.alpha == pytest.approx(params.alpha, abs=1e-12)
    # Mean over frames, NaN frames ignored.
    Q = Q_from_frame(random_rotations(rng, 3), np.zeros(3), SegmentParameters(0.4))
    Q[1, 3:6] = Q[1, 6:9] + 1.1 * (Q[1, 3:6] - Q[1, 6:9])  # 0.44 m long
    Q = np.vstack([Q, np.full(12, np.nan)])
    assert SegmentParameters.from_Q(Q).length == pytest.approx(0.4 * 3.1 / 3, rel=1e-12)


def test_rigid_targets():
    p = SegmentParameters(0.4, 1.2, 1.4, 1.7)
    np.testing.assert_allclose(p.rigid_targets(),
                               [1, 0.4 * np.cos(1.7), np.cos(1.4), 0.16, 0.4 * np.cos(1.2), 1],
                               rtol=1e-15)
