"""The compiled trial start (issue 12, solver/trial_start_kernel.py) against the numpy
reference: the marker fit, the nearest-frame fill, the two-marker turn, U of the start and
the weak frames, on random, degenerate and real trials; the cache's key."""

import inspect

import numpy as np
import pytest

import solver.solve as S
from solver import jit, kinematics
from solver import trial_start_kernel as K
from solver.synthetic import make_trial


def _svd_reference(monkeypatch, mb, markers):
    """The reference start with the SVD fit (Kabsch) instead of the polar factor by eigh,
    which loses digits on nearly coplanar clusters (about eps (s1/s3)^2)."""
    exact = kinematics.rigid_fit
    with monkeypatch.context() as mp:
        mp.setattr(S, "rigid_fit", lambda local, m, w, fast=False: exact(local, m, w))
        return S.initial_guess(mb, markers)


def _U_reference(mb, x):
    ok = np.all(np.isfinite(x), axis=1)
    U = np.full((len(x), 6), np.nan)
    U[ok] = mb.kinematics.U(x[ok])
    return U


def _weak_reference(mb, markers):
    w = np.all(np.isfinite(markers), axis=-1) * mb.marker_weights
    amo = np.einsum("ma,mb->mab", mb.marker_vectors(), mb.marker_vectors()).reshape(-1, 64)
    return S._weak_segments((w @ amo).reshape(-1, 8, 8)), amo


def _check_trial(mb, markers, atol=1e-12, x_ref=None):
    """Compiled start, its U and weak frames equal the reference's (x to atol)."""
    x_ref = S.initial_guess(mb, markers) if x_ref is None else x_ref
    x = S.initial_guess(mb, markers, compiled=True)
    np.testing.assert_array_equal(np.isnan(x), np.isnan(x_ref))
    np.testing.assert_allclose(x, x_ref, rtol=0, atol=atol)
    entry = S._TrialStart(mb, np.array(markers, float), compiled=True)
    np.testing.assert_array_equal(entry.x, x)
    np.testing.assert_allclose(entry.U, _U_reference(mb, x), rtol=0, atol=1e-10)
    weak, amo = _weak_reference(mb, markers)
    np.testing.assert_array_equal(entry.weak(amo), weak)
    return x


# ------------------------------------------------------------------ one segment's rotation
def _fit_one(local, measured, weights=None):
    """The kernel's fit of one segment (B = I, the other segment empty): R, t, flags."""
    k = len(local)
    markers = np.concatenate([measured, np.full((len(measured), 1, 3), np.nan)], axis=1)
    seg = np.array([0] * k + [1], np.int64)
    loc = np.vstack([local, np.zeros((1, 3))])
    w = np.ones(k + 1) if weights is None else np.append(weights, 1.0)
    Q, ok, seen, amb = K.fit_segments(*(S._read_only(v) for v in (
        markers, seg, loc, w, np.stack([np.eye(3)] * 2))))
    Q = Q[:, 0]
    R = np.stack([Q[:, 0:3], Q[:, 3:6] - Q[:, 6:9], Q[:, 9:12]], axis=-1)
    return R, Q[:, 3:6], ok[:, 0], seen[:, 0], amb[:, 0]


def _kabsch(local, measured, weights=None):
    """The SVD reference (rigid_fit: reflection removed on the weakest direction)."""
    F, k = measured.shape[:2]
    w = np.ones((F, k)) if weights is None else np.broadcast_to(weights, (F, k))
    return kinematics.rigid_fit(local, measured, w)


def _random_rotations(rng, n):
    q = rng.normal(size=(n, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    a, b, c, d = q.T
    return np.stack([a * a + b * b - c * c - d * d, 2 * (b * c - a * d), 2 * (b * d + a * c),
                     2 * (b * c + a * d), a * a - b * b + c * c - d * d, 2 * (c * d - a * b),
                     2 * (b * d - a * c), 2 * (c * d + a * b), a * a - b * b - c * c + d * d],
                    axis=1).reshape(n, 3, 3)


def _pose(rng, local, n, noise):
    R = _random_rotations(rng, n)
    t = rng.normal(size=(n, 3))
    return np.einsum("fij,kj->fki", R, local) + t[:, None] + noise * rng.normal(
        size=(n, len(local), 3))


@pytest.mark.parametrize("layout", ["cluster", "coplanar", "three", "nearly_coplanar",
                                    "nearly_collinear"])
def test_rotation_is_the_kabsch_fit(layout):
    """Random, coplanar, three-marker, nearly coplanar (s3/s1 ~ 1e-7) and nearly collinear
    (s2/s1 ~ 1e-3: Jacobi, not Newton) layouts, noisy and weighted: the SVD fit's rotation
    and translation to 1e-12, never ambiguous."""
    rng = np.random.default_rng(["cluster", "coplanar", "three", "nearly_coplanar",
                                 "nearly_collinear"].index(layout))
    local = {
        "cluster": rng.normal(scale=0.08, size=(6, 3)),
        "coplanar": np.c_[rng.normal(scale=0.08, size=(4, 2)), np.zeros(4)],
        "three": rng.normal(scale=0.08, size=(3, 3)),
        "nearly_coplanar": np.c_[rng.normal(scale=0.08, size=(4, 2)),
                                 1e-8 * rng.normal(size=4)],
        "nearly_collinear": np.c_[np.linspace(-0.1, 0.1, 4), 3e-3 * rng.normal(size=(4, 2))],
    }[layout]
    weights = rng.uniform(0.5, 2.0, size=len(local))
    for noise in (0.0, 1e-3):
        if noise and layout.startswith("nearly"):
            continue  # noise would make them plain clusters
        measured = _pose(rng, local, 200, noise)
        R, t, ok, seen, amb = _fit_one(local, measured, weights)
        Rk, tk = _kabsch(local, measured, weights)
        np.testing.assert_allclose(R, Rk, rtol=0, atol=1e-12)
        np.testing.assert_allclose(t, tk, rtol=0, atol=1e-12)
        assert ok.all() == (len(local) >= 3) and seen.all() and not amb.any()


def test_reflected_markers_give_the_proper_rotation_nearest():
    """Mirrored marker sets (det H < 0): a proper rotation, the SVD fit's with the reflection
    removed on the weakest direction (as the reference's polar factor)."""
    rng = np.random.default_rng(7)
    local = rng.normal(scale=0.08, size=(5, 3)) * [1.0, 0.6, 0.2]
    measured = _pose(rng, local * [1.0, 1.0, -1.0], 100, 1e-4)
    R, t, _, _, amb = _fit_one(local, measured)
    H = np.einsum("fki,kj->fij", measured - measured.mean(1, keepdims=True),
                  local - local.mean(0))
    assert (np.linalg.det(H) < 0).all()
    np.testing.assert_allclose(np.linalg.det(R), 1.0, atol=1e-13)
    np.testing.assert_allclose(R @ np.swapaxes(R, 1, 2), np.broadcast_to(np.eye(3), R.shape),
                               atol=1e-13)
    Rk, tk = _kabsch(local, measured)
    np.testing.assert_allclose(R, Rk, rtol=0, atol=1e-12)
    np.testing.assert_allclose(R, kinematics.polar_rotation(H), rtol=0, atol=1e-9)
    assert not amb.any()


def test_collinear_two_and_no_markers_are_flagged_ambiguous():
    """Collinear markers, two markers, no weight: the turn about the line (or everything)
    is free; the kernel says so (the caller then takes the reference's choice)."""
    rng = np.random.default_rng(8)
    line = np.c_[np.linspace(-0.1, 0.1, 3), np.zeros((3, 2))]
    _, _, ok, _, amb = _fit_one(line, _pose(rng, line, 20, 0.0))
    assert ok.all() and amb.all()
    two = rng.normal(scale=0.1, size=(2, 3))
    _, _, ok, seen, amb = _fit_one(two, _pose(rng, two, 20, 1e-4))
    assert not ok.any() and seen.all() and amb.all()
    cluster = rng.normal(scale=0.1, size=(4, 3))
    measured = _pose(rng, cluster, 5, 1e-4)
    measured[:, :] = np.nan
    _, _, ok, seen, amb = _fit_one(cluster, measured)
    assert not ok.any() and not seen.any() and amb.all()
    _, _, ok, seen, amb = _fit_one(cluster, _pose(rng, cluster, 5, 1e-4), np.zeros(4))
    assert not ok.any() and not seen.any() and amb.all()


def test_newton_eigenvector_equals_jacobi():
    """The fast path (Newton on the characteristic polynomial, adjugate column) and Jacobi
    give the same largest eigenvector of Horn's matrix where its gap is large."""
    rng = np.random.default_rng(9)
    for _ in range(200):
        H = rng.normal(size=(3, 3))
        q = np.empty(4)
        S_ = H.T
        tr = np.trace(S_)
        N = np.array([[tr, S_[1, 2] - S_[2, 1], S_[2, 0] - S_[0, 2], S_[0, 1] - S_[1, 0]],
                      [0, 2 * S_[0, 0] - tr, S_[0, 1] + S_[1, 0], S_[2, 0] + S_[0, 2]],
                      [0, 0, 2 * S_[1, 1] - tr, S_[1, 2] + S_[2, 1]],
                      [0, 0, 0, 2 * S_[2, 2] - tr]])
        N = np.triu(N) + np.triu(N, 1).T
        lam, vec = np.linalg.eigh(N)
        bound = np.sqrt(3.0 * np.sum(H * H))
        gap_lb = K._largest_eigvec(N.copy(), np.sum(H * H), np.linalg.det(H), bound, q)
        assert gap_lb <= (lam[3] - lam[2]) * (1 + 1e-12)  # a lower bound of the gap
        if gap_lb > K.FAST_GAP * bound:
            np.testing.assert_allclose(abs(q @ vec[:, 3]), 1.0, atol=1e-13)


# ------------------------------------------------------------------ whole starts
@pytest.mark.parametrize("code,side,seed", [("none", "right", 1), ("hinge", "left", 2),
                                            ("parallel", "right", 3),
                                            ("elastic", "left", 4)])
def test_compiled_start_equals_the_reference_on_synthetic_trials(code, side, seed):
    """Noisy synthetic trials, both sides, every frame: x to 1e-12, U of the start, weak
    frames."""
    tr = make_trial(code, 80, seed=seed, noise_mm=2.0, side=side)
    _check_trial(tr.model, tr.markers)


def test_gaps_two_marker_segments_and_a_missing_segment():
    """Frames with fewer than three markers borrow the nearest fitted frame (ties: the
    later one); a segment that never has three is fitted to its two markers and turned to
    the knee, or kept as the reference's two-marker fit where the other segment cannot
    place it (both with two markers: the turn is the method's choice, and the reference's
    is kept); a segment never seen. Each equal to the reference (fails without the
    fallback on ambiguous fits)."""
    tr = make_trial("hinge", 60, seed=11, noise_mm=1.0)
    mb, m0 = tr.model, tr.markers
    thigh, shank = mb.segment_markers(0), mb.segment_markers(1)
    m = m0.copy()
    m[5:9, shank[:2]] = np.nan  # shank below three markers: nearest fitted frames
    m[20:23, thigh[:-2]] = np.nan  # thigh with two markers in three frames (21: a tie)
    m[40:42] = np.nan  # nothing at all
    _check_trial(mb, m)
    two = m0.copy()
    two[:, shank[2:]] = np.nan  # a two-marker shank throughout
    two[30:35, thigh[2:]] = np.nan  # ... and a two-marker thigh there: no turn
    x = _check_trial(mb, two)
    assert np.all(np.isfinite(x))
    none = m0.copy()
    none[:, shank] = np.nan  # the shank never seen
    _check_trial(mb, none)
    _check_trial(mb, m0[:0])  # no frames
    _check_trial(mb, m0[:1])


def test_weights_zero_and_unequal():
    """Marker weights (zero ones: visible but not fitted, still counted): as the reference."""
    tr = make_trial("spherical", 40, seed=12, noise_mm=2.0)
    mb = tr.model
    rng = np.random.default_rng(12)
    mb.marker_weights = rng.uniform(0.2, 3.0, size=len(mb.marker_weights))
    mb.marker_weights[mb.segment_markers(0)[0]] = 0.0
    _check_trial(mb, tr.markers)


def test_nearly_coplanar_cluster_is_fitted_exactly_and_flagged_weak():
    """A shank cluster of four nearly coplanar markers (det/(tr/4)^4 < 1e-8): the compiled
    start is the SVD fit's to 1e-12 (the reference's polar factor loses digits there), and
    every frame is weak, as in the reference."""
    tr = make_trial("hinge", 60, seed=13, noise_mm=0.0)
    mb = tr.model
    shank = mb.segment_markers(1)
    assert len(shank) == 4
    local = mb.marker_local.copy()
    local[shank, 2] = local[shank[0], 2] + 1e-6 * np.arange(4)  # all but in one plane
    mb.marker_local = local
    markers = mb.markers_from_x(tr.x_true)
    markers[::7, shank[0]] += 2e-3  # some frames measured out of the plane
    weak, _ = _weak_reference(mb, markers)
    assert weak.all()
    x = S.initial_guess(mb, markers, compiled=True)
    with pytest.MonkeyPatch.context() as mp:
        np.testing.assert_allclose(x, _svd_reference(mp, mb, markers), rtol=0, atol=1e-12)
    _check_trial(mb, markers, atol=1e-6)


def test_weak_frames_near_the_threshold():
    """Blocks whose det / (trace/4)^4 spans the threshold (markers off a plane by 1e-5 to
    1e-2, random visibility and weights per frame; some with no marker at all): the same
    frames as the reference."""
    rng = np.random.default_rng(17)
    m = 12
    seg = np.repeat([0, 1], m // 2)
    n = np.c_[rng.normal(scale=0.1, size=(m, 2)),
              10.0 ** rng.uniform(-5, -2, size=m) * rng.choice([-1.0, 1.0], size=m)]
    a = np.zeros((m, 8))
    for s_ in (0, 1):
        sel = seg == s_
        a[sel, 4 * s_:4 * s_ + 4] = np.c_[n[sel, 0], 1 + n[sel, 1], -n[sel, 1], n[sel, 2]]
    amo = np.einsum("ma,mb->mab", a, a).reshape(-1, 64)
    markers = rng.normal(size=(2000, m, 3))
    markers[rng.random((2000, m)) < 0.3] = np.nan
    weights = rng.uniform(0.5, 2.0, size=m)
    w = np.all(np.isfinite(markers), axis=-1) * weights
    M = (w @ amo).reshape(-1, 8, 8)
    blocks = np.concatenate([M[:, :4, :4], M[:, 4:, 4:]])
    tr = np.trace(blocks, axis1=1, axis2=2) / 4
    with np.errstate(all="ignore"):
        ratio = np.linalg.det(blocks) / tr**4
    near = (ratio > 1e-9) & (ratio < 1e-7)
    assert near.sum() > 50  # many blocks within a decade of the threshold
    for r in (1e-8, 1e-7):
        weak = K.weak_segments(*(S._read_only(v) for v in (markers, weights, amo)), r)
        np.testing.assert_array_equal(weak, S._weak_segments(M, r))


def test_weak_ratio_is_the_references():
    """The compiled weak frames use _weak_segments' own ratio."""
    default = inspect.signature(S._weak_segments).parameters["ratio"].default
    assert S._WEAK_RATIO == default


_REAL = {}


def _prepared(shared_data, name):
    if name not in _REAL:
        from solver.study.run import prepare
        from solver.study.study_file import Study

        kw = {}
        if name == "Walking_Hybrid_1_1.c3d":
            path = shared_data / "c3d/c3d_org" / name
            kw["static"] = str(shared_data / "c3d/c3d_org/Standing_Hybrid_1.c3d")
        elif name == "walk.c3d":
            path = shared_data / "c3d/kineticstoolkit" / name
        else:
            path = shared_data / "isb_sta" / name
        p = prepare(Study.for_trial(str(path), **kw))
        _REAL[name] = (p.model, p.markers)
    return _REAL[name]


@pytest.mark.parametrize("name", [
    "dataSample_OTTAWA_walking.mat", "dataSample_CSUOHIO_running.mat",
    "dataSample_NTU_stepUp.mat", "dataSample_NTU_walking.mat", "dataSample_NTU_kneeFlex.mat",
    "walk.c3d", "Walking_Hybrid_1_1.c3d"])
def test_real_trials(shared_data, monkeypatch, name):
    """The shared ISB trials (NaN frames, a left knee), walk.c3d (three-marker segments) and
    Walking_Hybrid_1_1.c3d (4-marker clusters, coplanar to s3/s1 ~ 1e-18, 186 and 250 frames
    with fewer than three thigh / shank markers): the SVD fit's start to 1e-12, the
    reference's (polar factor by eigh) to 1e-6 (it is off by up to 5e-11 on CSUOHIO and
    6e-7 on the hybrid clusters), the same missing frames, U of the start, weak frames."""
    mb, markers = _prepared(shared_data, name)
    x = S.initial_guess(mb, markers, compiled=True)
    np.testing.assert_allclose(x, _svd_reference(monkeypatch, mb, markers), rtol=0,
                               atol=1e-12)
    _check_trial(mb, markers, atol=1e-6)


# ------------------------------------------------------------------ the cache's key
def test_fingerprint_collision_still_gets_its_own_start(monkeypatch):
    """A hit is taken only when the markers are the same bytes: with every fingerprint
    equal, two trials still get their own starts (fails with the fingerprint alone)."""
    S.clear_trial_starts()
    tr = make_trial("none", 20, seed=14, noise_mm=1.0)
    monkeypatch.setattr(jit, "ENABLED", True)
    monkeypatch.setitem(jit._LOADED, ("trial_start_kernel", "fingerprint"), lambda words: 42)
    a = S._trial_start(tr.model, tr.markers)
    other = tr.markers + 1e-3
    b = S._trial_start(tr.model, other)
    assert a is not b
    np.testing.assert_array_equal(b.x, S.initial_guess(tr.model, other, compiled=True))
    assert S._trial_start(tr.model, other.copy()) is b  # same bytes: the same entry
    S.clear_trial_starts()


def test_fingerprint_follows_every_word():
    """The fingerprint changes with any word (one ulp) and with the length; -0.0 is not
    0.0 (the bytes are keyed, as the hash before)."""
    rng = np.random.default_rng(15)
    a = rng.normal(size=(37, 5, 3))
    wa = S._read_only(a.reshape(-1).view(np.uint64))
    f = K.fingerprint(wa)
    for i in (0, 1, 2, 3, len(wa) - 1, len(wa) // 2):
        b = a.copy()
        b.reshape(-1)[i] = np.nextafter(b.reshape(-1)[i], np.inf)
        assert K.fingerprint(S._read_only(b.reshape(-1).view(np.uint64))) != f
    assert K.fingerprint(wa[:-1]) != f
    assert K.fingerprint(S._read_only(a.copy().reshape(-1).view(np.uint64))) == f
    z = np.zeros(4)
    assert K.fingerprint(S._read_only(z.view(np.uint64))) != K.fingerprint(
        S._read_only((-z).view(np.uint64)))


def test_strided_markers_share_the_start_of_their_copy():
    """A strided view of markers and its contiguous copy: one start, the right one."""
    S.clear_trial_starts()
    tr = make_trial("none", 40, seed=16, noise_mm=1.0)
    view = tr.markers[::2]
    a = S._trial_start(tr.model, view)
    assert S._trial_start(tr.model, np.ascontiguousarray(view)) is a
    np.testing.assert_allclose(a.x, S.initial_guess(tr.model, view), atol=1e-12)
    S.clear_trial_starts()


def test_numpy_path_has_its_own_start(monkeypatch):
    """With the kernels off (KNEEMKO_JIT=0, the GUI's start) the shared start is numpy's,
    bit for bit, and is not served to compiled solves (nor theirs to it)."""
    S.clear_trial_starts()
    tr = make_trial("hinge", 30, seed=20, noise_mm=1.0)
    monkeypatch.setattr(jit, "ENABLED", False)
    off = S._trial_start(tr.model, tr.markers)
    assert not off.compiled
    np.testing.assert_array_equal(off.x, S.initial_guess(tr.model, tr.markers))
    weak, amo = _weak_reference(tr.model, tr.markers)
    np.testing.assert_array_equal(off.weak(amo), weak)
    monkeypatch.setattr(jit, "ENABLED", True)
    on = S._trial_start(tr.model, tr.markers)
    assert on is not off and on.compiled
    np.testing.assert_array_equal(on.x, S.initial_guess(tr.model, tr.markers, compiled=True))
    monkeypatch.setattr(jit, "ENABLED", False)
    assert S._trial_start(tr.model, tr.markers) is off
    S.clear_trial_starts()


def test_one_kernel_variant_whatever_the_markers(monkeypatch):
    """Writable or read-only markers, gaps, a two-marker segment, a warm re-solve: every
    call passes the kernels the same argument types (read-only views), so a solve never
    compiles a variant jit.warm_up did not."""
    monkeypatch.setattr(jit, "ENABLED", True)
    S.clear_trial_starts()
    tr = make_trial("hinge", 30, seed=19, noise_mm=1.0)
    S.solve(tr.model, tr.joint, tr.markers)
    kernels = [getattr(K, n) for n in ("fit_segments", "fill_nearest", "weak_segments",
                                       "fingerprint")]
    before = [len(k.signatures) for k in kernels]
    assert all(before)
    frozen = tr.markers.copy()
    frozen[3:5, :2] = np.nan
    frozen[:, tr.model.segment_markers(1)[2:]] = np.nan
    frozen.flags.writeable = False
    for markers in (frozen, frozen, tr.markers[::2]):
        S.solve(tr.model, tr.joint, markers)
    assert [len(k.signatures) for k in kernels] == before
    S.clear_trial_starts()
