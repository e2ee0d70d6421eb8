"""``KneeKinematics.U_and_jacobian`` computed on component planes with one matmul back to x
(issue 12): the same U and Jacobian as the former per-vector code, kept below as reference."""

import numpy as np
import pytest

from solver.kinematics import M2MM, RAD2DEG, KneeKinematics
from tests.test_kinematics import (
    SHANK,
    THIGH,
    alignment,
    assert_jacobian_close,
    fd_jacobian,
    random_thigh,
    random_U,
)


def _cross_ref(a, b):
    a0, a1, a2 = a[..., 0], a[..., 1], a[..., 2]
    b0, b1, b2 = b[..., 0], b[..., 1], b[..., 2]
    return np.stack([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0], axis=-1)


def reference_U_and_jacobian(kin, x):
    """The code of ``U_and_jacobian`` before issue 12 (zeroed (P, 6, 7, 3) gradients)."""
    x = np.asarray(x, dtype=float)
    X = x.reshape(x.shape[:-1] + (8, 3))
    V = kin.linear_map @ X
    f0, f1, f2, t0, t1, t2, p = (V[..., i, :] for i in range(7))
    dot = lambda a, b: np.sum(a * b, -1)  # noqa: E731
    R01, R11, R21, R20, R22 = dot(f0, t1), dot(f1, t1), dot(f2, t1), dot(f2, t0), dot(f2, t2)
    th1 = np.arctan2(-R01, R11)
    th2 = np.arcsin(np.clip(R21, -1.0, 1.0))
    th3 = np.arctan2(-R20, R22)
    a, b = f2, t1
    c = _cross_ref(b, a)
    cn = np.linalg.norm(c, axis=-1)
    axc = _cross_ref(a, c)
    den = dot(axc, b)
    cxb = _cross_ref(c, b)
    d1 = dot(cxb, p) / den
    d3 = dot(axc, p) / den
    d2 = dot(c, p) * cn / den
    U = np.stack([th1 * RAD2DEG, th2 * RAD2DEG, th3 * RAD2DEG,
                  d1 * M2MM, d2 * M2MM, d3 * M2MM], axis=-1) * kin.signs
    G = np.zeros(x.shape[:-1] + (6, 7, 3))
    s1 = (R01**2 + R11**2)[..., None]
    G[..., 0, 0, :] += (-R11[..., None] / s1) * t1
    G[..., 0, 4, :] += (-R11[..., None] / s1) * f0
    G[..., 0, 1, :] += (R01[..., None] / s1) * t1
    G[..., 0, 4, :] += (R01[..., None] / s1) * f1
    k2 = (1.0 / np.sqrt(np.maximum(1.0 - R21**2, 1e-300)))[..., None]
    G[..., 1, 2, :] += k2 * t1
    G[..., 1, 4, :] += k2 * f2
    s3 = (R20**2 + R22**2)[..., None]
    G[..., 2, 2, :] += (-R22[..., None] / s3) * t0 + (R20[..., None] / s3) * t2
    G[..., 2, 3, :] += (-R22[..., None] / s3) * f2
    G[..., 2, 5, :] += (R20[..., None] / s3) * f2
    D = den[..., None]
    den_a, den_b, den_c = cxb, axc, c
    cp_, bp_, pa_ = _cross_ref(np.stack([c, b, p]), np.stack([p, p, a]))
    N1 = dot(cxb, p)[..., None]
    N3 = dot(axc, p)[..., None]
    N2 = dot(c, p)[..., None]
    m = cn[..., None]
    s = N2 * m / D
    ga = np.stack([(-N1 / D) * den_a / D, (cp_ - N3 / D * den_a) / D, -s * den_a / D])
    gb = np.stack([(-cp_ - N1 / D * den_b) / D, (-N3 / D * den_b) / D, -s * den_b / D])
    gc = np.stack([(bp_ - N1 / D * den_c) / D, (pa_ - N3 / D * den_c) / D,
                   (m * p + N2 * c / m) / D - s * den_c / D])
    ga = ga + _cross_ref(gc, b)
    gb = gb + _cross_ref(a, gc)
    gp = (cxb / D, axc / D, m * c / D)
    for i, row in enumerate((3, 5, 4)):
        G[..., row, 2, :], G[..., row, 4, :], G[..., row, 6, :] = ga[i], gb[i], gp[i]
    G *= (np.array([RAD2DEG] * 3 + [M2MM] * 3) * kin.signs)[:, None, None]
    J = np.swapaxes(np.swapaxes(G, -1, -2) @ kin.linear_map, -1, -2)
    return U, J.reshape(x.shape[:-1] + (6, 24))


def poses(side, seed, n, noise):
    """A knee with a non-identity alignment and n poses, made non-rigid by ``noise`` (m)."""
    rng = np.random.default_rng(seed)
    kin = KneeKinematics(THIGH, SHANK, side, alignment(rng))
    x = kin.x_from_U(random_thigh(rng, n), random_U(rng, n))
    return kin, x + rng.normal(0.0, noise, x.shape)


def assert_equal_to_reference(U, J, U_ref, J_ref):
    # 1e-12 relative: to each entry for U (and 1e-13 deg or mm absolute, for entries near
    # zero: the compiled kernel sums in another order), to the largest entry of the row
    # for dU/dx.
    np.testing.assert_allclose(U, U_ref, rtol=1e-12, atol=1e-13)
    scale = np.max(np.abs(J_ref), axis=-1, keepdims=True)
    assert np.max(np.abs(J - J_ref) / scale) < 1e-12


@pytest.mark.parametrize("side", ["right", "left"])
@pytest.mark.parametrize("n, noise", [(1, 0.0), (120, 0.0), (120, 0.02), (1000, 0.01)])
def test_equal_to_the_former_code(side, n, noise):
    kin, x = poses(side, 11 + n, n, noise)
    U, J = kin.U_and_jacobian(x)
    assert U.shape == (n, 6) and J.shape == (n, 6, 24) and J.flags.c_contiguous
    assert_equal_to_reference(U, J, *reference_U_and_jacobian(kin, x))


@pytest.mark.parametrize("side", ["right", "left"])
def test_any_leading_shape_and_a_single_pose(side):
    kin, x = poses(side, 7, 12, 0.01)
    U_ref, J_ref = reference_U_and_jacobian(kin, x)
    U, J = kin.U_and_jacobian(x.reshape(3, 4, 24))
    assert U.shape == (3, 4, 6) and J.shape == (3, 4, 6, 24)
    assert_equal_to_reference(U.reshape(12, 6), J.reshape(12, 6, 24), U_ref, J_ref)
    U1, J1 = kin.U_and_jacobian(x[5])
    assert U1.shape == (6,) and J1.shape == (6, 24)
    assert_equal_to_reference(U1, J1, U_ref[5], J_ref[5])
    U0, none = kin.U_and_jacobian(x, jacobian=False)
    assert none is None
    np.testing.assert_array_equal(U0, kin.U_and_jacobian(x)[0])


@pytest.mark.parametrize("side", ["right", "left"])
def test_jacobian_matches_central_differences(side):
    kin, x = poses(side, 23, 80, 0.02)
    U, J = kin.U_and_jacobian(x)
    assert_jacobian_close(J, fd_jacobian(kin, x))
