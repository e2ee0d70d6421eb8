"""The marker-based start of the solver (rigid fit per segment)."""

import numpy as np

from solver.solve import initial_guess, solve
from solver.synthetic import make_trial


def test_start_is_exact_on_noise_free_markers_with_three_or_more_per_segment():
    tr = make_trial("none", 40, seed=2)
    for hidden in ([], [0], [0, 1, 2], [6]):  # thigh 6, 5 or 3 markers; shank 3
        m = tr.markers.copy()
        m[:, hidden] = np.nan
        np.testing.assert_allclose(initial_guess(tr.model, m), tr.x_true, atol=1e-11)


def test_frames_without_three_markers_borrow_the_nearest_fitted_pose():
    tr = make_trial("spherical", 30, seed=3)
    m = tr.markers.copy()
    m[10:13, 6:8] = np.nan  # shank keeps two markers in frames 10-12
    x0 = initial_guess(tr.model, m)
    np.testing.assert_allclose(x0[10, 12:], tr.x_true[9, 12:])
    np.testing.assert_allclose(x0[12, 12:], tr.x_true[13, 12:])
    res = solve(tr.model, tr.joint, m)
    assert res.converged.all()
    np.testing.assert_allclose(res.x, tr.x_true, atol=1e-9)


def test_start_is_a_proper_rotation_with_noisy_markers():
    tr = make_trial("none", 200, seed=4, noise_mm=5.0)
    x0 = initial_guess(tr.model, tr.markers)
    from solver.natural_coordinates import frame

    for seg, params in enumerate(tr.model.segments):
        R, _ = frame(x0[:, 12 * seg:12 * seg + 12], params)
        np.testing.assert_allclose(R @ np.swapaxes(R, 1, 2), np.broadcast_to(np.eye(3), R.shape),
                                   atol=1e-9)
        np.testing.assert_allclose(np.linalg.det(R), 1.0, atol=1e-9)
