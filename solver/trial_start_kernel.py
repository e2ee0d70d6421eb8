"""Compiled kernels of a trial's marker-based start (issue 12).

What every solve of a trial starts from, computed for all frames in a few compiled
passes (:func:`solver.solve.initial_guess` with ``compiled=True``, shared by the solves of
a trial through :class:`solver.solve._TrialStart`, used when :data:`solver.jit.ENABLED`):
per frame and segment the weighted least-squares rigid fit of the markers
(:func:`fit_segments`), the nearest-frame fill (:func:`fill_nearest`), the frames where a
segment's marker block is nearly singular (:func:`weak_segments`), and the fingerprint of
the bytes the start is cached under (:func:`fingerprint`). U of the start is the
kinematics' own (:mod:`solver.kinematics_numba`).

The rotation of a fit is Horn's (1987) quaternion method: the eigenvector of the largest
eigenvalue of a symmetric 4x4 matrix, the rotation maximising tr(R^T H) over proper
rotations, the same one the Kabsch/SVD fit and the polar factor with its reflection removed
give (:func:`solver.kinematics.rigid_fit`, the numpy reference the tests compare with). Its
accuracy depends on the gap between the two largest eigenvalues, ``2 (s2 + det-signed
s3)`` of H's singular values, exactly as the problem's own conditioning; where that gap is
tiny (collinear or two markers: the turn about their line is free) the fit is flagged as
ambiguous and the caller takes the reference's choice.

Arrays in, arrays out: no model objects here. Imported only when first used (numba's
load); ``KNEEMKO_JIT=0`` keeps the numpy code.
"""

from __future__ import annotations

import math

import numba
import numpy as np

#: A fit is ambiguous when the gap between the two largest eigenvalues of Horn's matrix is
#: at most this share of its largest |eigenvalue|: the rotation is then (nearly) not fixed
#: by the markers, and two exact methods may disagree by about 1e-16 over this share.
AMBIGUOUS_GAP = 1e-4

#: Newton's method (rather than Jacobi) where the gap between the two largest eigenvalues
#: is surely above this share of the bound of the largest (:func:`_horn_rotation`).
FAST_GAP = 1e-2

#: numpy's floating-point semantics (a division by zero gives inf or NaN as in the reference,
#: not ZeroDivisionError).
_JIT = {"cache": True, "nogil": True, "error_model": "numpy"}


@numba.njit(**_JIT)
def _jacobi4(a, v, d):
    """Eigen-decomposition of the symmetric 4x4 ``a`` (destroyed) by cyclic Jacobi
    rotations: eigenvalues into ``d`` (4,), eigenvectors into the columns of ``v``."""
    for i in range(4):
        for j in range(4):
            v[i, j] = 0.0
        v[i, i] = 1.0
    for sweep in range(50):
        off = 0.0
        for p in range(3):
            for q in range(p + 1, 4):
                off += abs(a[p, q])
        if not off > 0.0:  # diagonal (or NaN input)
            break
        for p in range(3):
            for q in range(p + 1, 4):
                apq = a[p, q]
                app, aqq = a[p, p], a[q, q]
                g = 100.0 * abs(apq)
                # Negligible against both diagonal entries: rounding only (Numerical Recipes).
                if sweep > 3 and abs(app) + g == abs(app) and abs(aqq) + g == abs(aqq):
                    a[p, q] = a[q, p] = 0.0
                    continue
                if apq == 0.0:
                    continue
                theta = 0.5 * (aqq - app) / apq
                if abs(theta) > 1e150:
                    t = 0.5 / theta
                else:
                    t = 1.0 / (abs(theta) + math.sqrt(theta * theta + 1.0))
                    if theta < 0.0:
                        t = -t
                c = 1.0 / math.sqrt(t * t + 1.0)
                s = t * c
                tau = s / (1.0 + c)
                a[p, p] = app - t * apq
                a[q, q] = aqq + t * apq
                a[p, q] = a[q, p] = 0.0
                for r in range(4):
                    if r != p and r != q:
                        arp, arq = a[r, p], a[r, q]
                        a[r, p] = a[p, r] = arp - s * (arq + tau * arp)
                        a[r, q] = a[q, r] = arq + s * (arp - tau * arq)
                for r in range(4):
                    vrp, vrq = v[r, p], v[r, q]
                    v[r, p] = vrp - s * (vrq + tau * vrp)
                    v[r, q] = vrq + s * (vrp - tau * vrq)
    for i in range(4):
        d[i] = a[i, i]


@numba.njit(**_JIT)
def _minor3(A, j, k):
    """Determinant of the 4x4 ``A`` without row j and column k."""
    r0, r1, r2 = (1, 2, 3) if j == 0 else ((0, 2, 3) if j == 1 else
                                          ((0, 1, 3) if j == 2 else (0, 1, 2)))
    c0, c1, c2 = (1, 2, 3) if k == 0 else ((0, 2, 3) if k == 1 else
                                          ((0, 1, 3) if k == 2 else (0, 1, 2)))
    return (A[r0, c0] * (A[r1, c1] * A[r2, c2] - A[r1, c2] * A[r2, c1])
            - A[r0, c1] * (A[r1, c0] * A[r2, c2] - A[r1, c2] * A[r2, c0])
            + A[r0, c2] * (A[r1, c0] * A[r2, c1] - A[r1, c1] * A[r2, c0]))


@numba.njit(**_JIT)
def _largest_eigvec(N, h2, det_h, bound, q):
    """The eigenvector (into ``q``) of the largest eigenvalue of Horn's matrix ``N`` of a
    cross-covariance H (``h2 = |H|_F^2``, ``det_h = det H``) by Newton's method on its
    characteristic polynomial from an upper bound of that eigenvalue (monotone: every root
    is real) and a column of the adjugate of ``N - lambda I``. Returns a lower bound of the
    gap to the next eigenvalue (0 if the iteration failed), from the polynomial's slope at
    the root."""
    # N is traceless: lambda^4 - tr(N^2)/2 lambda^2 - tr(N^3)/3 lambda + det N, with
    # tr(N^2)/2 = 2 |H|^2 and tr(N^3)/3 = 8 det H.
    c2, c1 = -2.0 * h2, -8.0 * det_h
    c0 = (N[0, 0] * _minor3(N, 0, 0) - N[0, 1] * _minor3(N, 0, 1)
          + N[0, 2] * _minor3(N, 0, 2) - N[0, 3] * _minor3(N, 0, 3))
    lam = bound
    slope = 0.0
    for _ in range(100):
        lam2 = lam * lam
        p = (lam2 + c2) * lam2 + c1 * lam + c0
        slope = 4.0 * lam2 * lam + 2.0 * c2 * lam + c1
        if not slope > 0.0:
            break
        step = p / slope
        if not step > 0.0:  # from above every step is down: this one is rounding
            break
        lam -= step
        if step <= 1e-15 * abs(lam):
            break
    if not slope > 0.0:
        return 0.0
    A = N.copy()
    for i in range(4):
        A[i, i] -= lam
    j, best = 0, -1.0
    for i in range(4):  # the adjugate's largest diagonal entry: its column is q q_j
        c = abs(_minor3(A, i, i))
        if c > best:
            j, best = i, c
    norm = 0.0
    for k in range(4):
        q[k] = _minor3(A, j, k) * (1.0 if (j + k) % 2 == 0 else -1.0)
        norm += q[k] * q[k]
    norm = math.sqrt(norm)
    if not norm > 0.0:
        return 0.0
    for k in range(4):
        q[k] /= norm
    # The slope at the root is gap (lam - lam3)(lam - lam4), the last two at most
    # 4 bound^2 (every |eigenvalue| is at most the bound).
    return slope / (4.0 * bound * bound)


@numba.njit(**_JIT)
def _horn_rotation(H, N, V, d, R, h2, bound):
    """The proper rotation R (3x3, written) maximising tr(R^T H) for a cross-covariance H
    (sum of w (r - cr)(l - cl)^T); returns whether it is ambiguous (:data:`AMBIGUOUS_GAP`).

    ``h2``: |H|_F^2; ``bound``: an upper bound of the largest eigenvalue of Horn's matrix
    (s1 + s2 + s3 of H at most, sqrt(3) |H|_F, or less). The eigenvector is found by Newton's
    method where
    the gap is clearly large (:func:`_largest_eigvec`, 0.15 us), otherwise by Jacobi
    (0.9 us), which also tells whether the fit is ambiguous."""
    # S = H^T (S_ab = sum of l_a r_b), Horn's notation.
    sxx, sxy, sxz = H[0, 0], H[1, 0], H[2, 0]
    syx, syy, syz = H[0, 1], H[1, 1], H[2, 1]
    szx, szy, szz = H[0, 2], H[1, 2], H[2, 2]
    N[0, 0] = sxx + syy + szz
    N[1, 1] = sxx - syy - szz
    N[2, 2] = -sxx + syy - szz
    N[3, 3] = -sxx - syy + szz
    N[0, 1] = N[1, 0] = syz - szy
    N[0, 2] = N[2, 0] = szx - sxz
    N[0, 3] = N[3, 0] = sxy - syx
    N[1, 2] = N[2, 1] = sxy + syx
    N[1, 3] = N[3, 1] = szx + sxz
    N[2, 3] = N[3, 2] = syz + szy
    ambiguous = False
    det_h = (H[0, 0] * (H[1, 1] * H[2, 2] - H[1, 2] * H[2, 1])
             - H[0, 1] * (H[1, 0] * H[2, 2] - H[1, 2] * H[2, 0])
             + H[0, 2] * (H[1, 0] * H[2, 1] - H[1, 1] * H[2, 0]))
    if bound > 0.0 and _largest_eigvec(N, h2, det_h, bound, d) > FAST_GAP * bound:
        q0, qx, qy, qz = d[0], d[1], d[2], d[3]
    else:
        _jacobi4(N, V, d)
        k = 0
        for i in range(1, 4):
            if d[i] > d[k]:
                k = i
        second = -np.inf
        scale = 0.0
        for i in range(4):
            scale = max(scale, abs(d[i]))
            if i != k:
                second = max(second, d[i])
        ambiguous = not (d[k] - second > AMBIGUOUS_GAP * scale)
        q0, qx, qy, qz = V[0, k], V[1, k], V[2, k], V[3, k]
        n = math.sqrt(q0 * q0 + qx * qx + qy * qy + qz * qz)
        q0, qx, qy, qz = q0 / n, qx / n, qy / n, qz / n
    R[0, 0] = q0 * q0 + qx * qx - qy * qy - qz * qz
    R[1, 1] = q0 * q0 - qx * qx + qy * qy - qz * qz
    R[2, 2] = q0 * q0 - qx * qx - qy * qy + qz * qz
    R[0, 1] = 2.0 * (qx * qy - q0 * qz)
    R[1, 0] = 2.0 * (qx * qy + q0 * qz)
    R[0, 2] = 2.0 * (qx * qz + q0 * qy)
    R[2, 0] = 2.0 * (qx * qz - q0 * qy)
    R[1, 2] = 2.0 * (qy * qz - q0 * qx)
    R[2, 1] = 2.0 * (qy * qz + q0 * qx)
    return ambiguous


@numba.njit(**_JIT)
def fit_segments(markers, segment, local, weights, B):
    """Weighted rigid fit of each segment's markers in every frame, as natural coordinates.

    Parameters
    ----------
    markers : array (F, m, 3)
        NaN for missing.
    segment : int array (m,)
        Each marker's segment (0 thigh, 1 shank).
    local : array (m, 3)
        Each marker in its segment's frame (SCS: origin P, X = u), ``marker_local @ B.T``.
    weights : array (m,)
    B : array (2, 3, 3)
        Each segment's B (:meth:`SegmentParameters.B`): ``[u v w] = R B``.

    Returns
    -------
    Q : array (F, 2, 12)
        Each segment's ``[u, rP, rD, w]`` fitted in each frame (arbitrary where it has no
        weight).
    ok : bool array (F, 2)
        At least three visible markers and a positive weight (:func:`initial_guess`).
    seen : bool array (F, 2)
        A positive weight.
    ambiguous : bool array (F, 2)
        The rotation is (nearly) not fixed by the markers (:data:`AMBIGUOUS_GAP`).
    """
    F, m = markers.shape[0], markers.shape[1]
    Q = np.empty((F, 2, 12))
    ok = np.zeros((F, 2), np.bool_)
    seen = np.zeros((F, 2), np.bool_)
    ambiguous = np.zeros((F, 2), np.bool_)
    vis = np.empty(m, np.bool_)
    H, R = np.empty((3, 3)), np.empty((3, 3))
    N, V, d = np.empty((4, 4)), np.empty((4, 4)), np.empty(4)
    cl, cr = np.empty(3), np.empty(3)
    for f in range(F):
        for j in range(m):
            vis[j] = (np.isfinite(markers[f, j, 0]) and np.isfinite(markers[f, j, 1])
                      and np.isfinite(markers[f, j, 2]))
        for s in range(2):
            n, sw = 0, 0.0
            cl[:] = 0.0
            cr[:] = 0.0
            for j in range(m):
                if segment[j] != s or not vis[j]:
                    continue
                n += 1
                w = weights[j]
                sw += w
                for i in range(3):
                    cl[i] += w * local[j, i]
                    if w > 0.0:  # the reference's r: zero where the weight is not positive
                        cr[i] += w * markers[f, j, i]
            div = sw if sw > 0.0 else 1.0
            for i in range(3):
                cl[i] /= div
                cr[i] /= div
            H[:, :] = 0.0
            spread = 0.0  # (G_l + G_r) / 2, Horn's eigenvalue at most (weights >= 0)
            positive = True
            for j in range(m):
                if segment[j] != s or not vis[j]:
                    continue
                w = weights[j]
                positive = positive and w >= 0.0
                for a in range(3):
                    ra = (markers[f, j, a] if w > 0.0 else 0.0) - cr[a]
                    la = local[j, a] - cl[a]
                    spread += 0.5 * w * (ra * ra + la * la)
                    for b in range(3):
                        H[a, b] += w * ra * (local[j, b] - cl[b])
            h2 = 0.0
            for a in range(3):
                for b in range(3):
                    h2 += H[a, b] * H[a, b]
            bound = math.sqrt(3.0 * h2)  # s1 + s2 + s3 <= sqrt(3) |H|_F
            if positive:
                bound = min(bound, spread)
            ambiguous[f, s] = _horn_rotation(H, N, V, d, R, h2, bound)
            ok[f, s] = n >= 3 and sw > 0.0
            seen[f, s] = sw > 0.0
            for i in range(3):
                t = cr[i] - (R[i, 0] * cl[0] + R[i, 1] * cl[1] + R[i, 2] * cl[2])
                u = R[i, 0] * B[s, 0, 0] + R[i, 1] * B[s, 1, 0] + R[i, 2] * B[s, 2, 0]
                v = R[i, 0] * B[s, 0, 1] + R[i, 1] * B[s, 1, 1] + R[i, 2] * B[s, 2, 1]
                ww = R[i, 0] * B[s, 0, 2] + R[i, 1] * B[s, 1, 2] + R[i, 2] * B[s, 2, 2]
                Q[f, s, i] = u
                Q[f, s, 3 + i] = t
                Q[f, s, 6 + i] = t - v
                Q[f, s, 9 + i] = ww
    return Q, ok, seen, ambiguous


@numba.njit(**_JIT)
def fill_nearest(Q, good):
    """x (F, 24) from each segment's Q (F, 2, 12): every frame takes the Q of the nearest
    frame where the segment is ``good`` (F, 2) (a tie: the later frame); a segment good
    nowhere keeps its own."""
    F = Q.shape[0]
    x = np.empty((F, 24))
    nxt = np.empty(F, np.int64)
    for s in range(2):
        later = -1
        for f in range(F - 1, -1, -1):  # nearest good frame at or after f
            if good[f, s]:
                later = f
            nxt[f] = later
        earlier = -1
        for f in range(F):
            src = f
            if nxt[f] == f:
                earlier = f
            elif nxt[f] < 0 and earlier < 0:
                src = f  # good nowhere
            elif nxt[f] < 0:
                src = earlier
            elif earlier < 0 or nxt[f] - f <= f - earlier:
                src = nxt[f]
            else:
                src = earlier
            for i in range(12):
                x[f, 12 * s + i] = Q[src, s, i]
    return x


@numba.njit(**_JIT)
def _det4(A):
    """Determinant of a 4x4 matrix (destroyed) by LU with partial pivoting, as LAPACK."""
    det = 1.0
    for k in range(4):
        p = k
        for i in range(k + 1, 4):
            if abs(A[i, k]) > abs(A[p, k]):
                p = i
        if A[p, k] == 0.0:
            return 0.0
        if p != k:
            det = -det
            for j in range(4):
                A[k, j], A[p, j] = A[p, j], A[k, j]
        det *= A[k, k]
        for i in range(k + 1, 4):
            fct = A[i, k] / A[k, k]
            for j in range(k + 1, 4):
                A[i, j] -= fct * A[k, j]
    return det


@numba.njit(**_JIT)
def weak_segments(markers, weights, amark_outer, ratio):
    """Per frame: a segment's 4x4 marker block of M (nearly) singular.

    M (8x8) is the sum over visible markers of weight times ``amark_outer`` (m, 64: each
    marker's 8-vector's outer product); a block is weak where det <= ratio (trace / 4)^4
    (:func:`solver.solve._weak_segments`, the reference)."""
    F, m = markers.shape[0], markers.shape[1]
    weak = np.zeros(F, np.bool_)
    # Each block's ten distinct entries (upper triangle), per marker: a compact table
    # read once a frame (the 64-wide rows are mostly the other block's zeros).
    tab = np.empty((2, m, 10))
    for s in range(2):
        o, e = 4 * s, 0
        for r in range(4):
            for c in range(r, 4):
                for j in range(m):
                    tab[s, j, e] = amark_outer[j, 8 * (o + r) + o + c]
                e += 1
    A = np.empty((4, 4))
    acc = np.empty(10)
    for f in range(F):
        for s in range(2):
            acc[:] = 0.0
            for j in range(m):
                if (np.isfinite(markers[f, j, 0]) and np.isfinite(markers[f, j, 1])
                        and np.isfinite(markers[f, j, 2])):
                    w = weights[j]
                    for e in range(10):
                        acc[e] += w * tab[s, j, e]
            e = 0
            for r in range(4):
                for c in range(r, 4):
                    A[r, c] = A[c, r] = acc[e]
                    e += 1
            tr = (A[0, 0] + A[1, 1] + A[2, 2] + A[3, 3]) / 4.0
            if _det4(A) <= ratio * max(tr, 1e-300) ** 4:
                weak[f] = True
    return weak


@numba.njit(**_JIT)
def fingerprint(words):
    """A 64-bit fingerprint of an array's bytes seen as uint64 words (not a secure hash:
    the cache compares the bytes of a hit)."""
    mul = np.uint64(0x9E3779B97F4A7C15)
    h0, h1 = np.uint64(0x243F6A8885A308D3), np.uint64(0x13198A2E03707344)
    h2, h3 = np.uint64(0xA4093822299F31D0), np.uint64(0x082EFA98EC4E6C89)
    n = words.size
    n4 = n - n % 4
    for i in range(0, n4, 4):  # four independent lanes: no chain of multiplies
        h0 = (h0 ^ words[i]) * mul
        h1 = (h1 ^ words[i + 1]) * mul
        h2 = (h2 ^ words[i + 2]) * mul
        h3 = (h3 ^ words[i + 3]) * mul
    for i in range(n4, n):
        h0 = (h0 ^ words[i]) * mul
    h = h0 ^ (h1 >> np.uint64(17)) ^ (h1 << np.uint64(47)) ^ (h2 >> np.uint64(31)) \
        ^ (h2 << np.uint64(33)) ^ (h3 >> np.uint64(43)) ^ (h3 << np.uint64(21)) ^ np.uint64(n)
    h = (h ^ (h >> np.uint64(29))) * mul
    return h ^ (h >> np.uint64(32))
