"""An independent, slow reference solution of the MKO problem (METHOD Section 3).

Each frame is solved on its own with :func:`scipy.optimize.minimize` (SLSQP):

    min_x  f(x) = 1/2 sum_m w_m |r_m - a_m . X|^2  (+ 1/2 e(x)^T W e(x))
    s.t.   Phi_r(x) = 0   (12 rigid-body rows)
           Phi_k(x) = 0   (the knee model's hard rows: bilinear, linear, general)

with ``x = [Q_thigh, Q_shank]`` (24 numbers) seen as the eight 3-vectors
``X = x.reshape(8, 3)``, ``a_m`` the interpolation 8-vector of marker m and ``e``
the soft residuals of the knee model (elastic knee, R2017 ligaments) with weight
``W = inv(compliance)``. Missing markers (NaN) get zero weight.

This module is the baseline the batched KKT solver (:mod:`solver.solve`) is checked
and benchmarked against, so it shares none of the solver's internals: it takes only
the *definitions* of the rows from the model (:meth:`MultibodyModel.rigid_rows`,
``joint.bilinear_rows``, ``joint.linear_rows``, the values of ``joint.general_rows``
and ``joint.soft_rows``) and writes every gradient and Jacobian itself:

- marker term: ``grad_X f = -sum_m w_m a_m (x) (r_m - a_m . X)``;
- bilinear row ``(alpha . X) . (delta . X) - target``: gradient
  ``alpha (x) (delta . X) + delta (x) (alpha . X)`` (row k, 3-vector j:
  ``alpha_j (delta . X) + delta_j (alpha . X)``);
- linear row ``L x - target``: gradient ``L``;
- general and soft rows (which go through the knee kinematics U(x)): by default a
  fourth-order central difference of the row *values*, so an error in the analytic
  dU/dx of :mod:`solver.kinematics` cannot hide in both solutions at once
  (``nonlinear_jacobian="model"`` uses the model's own analytic Jacobian instead).

The loop over frames is plain Python on purpose: this is the slow baseline.
"""

from __future__ import annotations

import time

import numpy as np
from scipy.optimize import minimize

__all__ = ["ReferenceProblem", "objective", "solve_frame_slsqp", "solve_slsqp"]

#: Step (m, or unit-vector components) of the central differences of nonlinear rows.
FD_STEP = 1e-4


def _bilinear_value_and_jacobian(alpha, delta, target, x):
    """Values (k,) and Jacobian (k, 24) of bilinear rows ``(alpha.X).(delta.X) - target``.

    Parameters
    ----------
    alpha, delta : array (k, 8)
        Coefficients of the two 3-vector combinations of ``X = x.reshape(8, 3)``.
    target : array (k,)
    x : array (24,)

    Returns
    -------
    value : array (k,)
    jacobian : array (k, 24)
        ``d value_k / d X_j = alpha_kj (delta_k . X) + delta_kj (alpha_k . X)``.
    """
    X = x.reshape(8, 3)
    aX = alpha @ X  # (k, 3)
    dX = delta @ X
    value = np.sum(aX * dX, axis=1) - target
    jac = alpha[:, :, None] * dX[:, None, :] + delta[:, :, None] * aX[:, None, :]
    return value, jac.reshape(len(target), 24)


def _weight_matrix(compliance):
    """Weight matrix ``W = inv(compliance)`` of soft rows (r, r).

    A singular compliance (a parameter set with weight 0 whose compliance the model
    encodes as a huge, rank-deficient matrix) falls back to the pseudo-inverse, whose
    weight is then essentially zero.
    """
    C = np.asarray(compliance, float)
    try:
        return np.linalg.inv(C)
    except np.linalg.LinAlgError:
        return np.linalg.pinv(C)


def _central_difference(fun, x, h=FD_STEP):
    """Fourth-order central-difference Jacobian of a vector function at x.

    Parameters
    ----------
    fun : callable
        Maps a batch ``(P, 24)`` of points to values ``(P, k)``.
    x : array (24,)
    h : float

    Returns
    -------
    jacobian : array (k, 24)
    """
    E = np.eye(24) * h
    pts = np.concatenate([x + 2 * E, x + E, x - E, x - 2 * E], axis=0)  # (96, 24)
    v = np.asarray(fun(pts)).reshape(4, 24, -1)
    d = (-v[0] + 8.0 * v[1] - 8.0 * v[2] + v[3]) / (12.0 * h)  # (24, k)
    return d.T


class ReferenceProblem:
    """The per-frame problem of one (multi-body model, knee model, parameter set).

    Parameters
    ----------
    mb : MultibodyModel
    joint : KneeModel
        Calibrated knee model.
    run : int
        Parameter set of a joint model that carries several (``joint.n_runs``).
    nonlinear_jacobian : {"fd", "model"}
        How the Jacobians of general and soft rows are obtained: fourth-order central
        differences of their values ("fd", independent of :mod:`solver.kinematics`'s
        analytic dU/dx) or the model's own analytic Jacobian ("model").
    """

    def __init__(self, mb, joint, run=0, nonlinear_jacobian="fd"):
        if nonlinear_jacobian not in ("fd", "model"):
            raise ValueError("nonlinear_jacobian must be 'fd' or 'model'")
        if not 0 <= run < joint.n_runs:
            raise ValueError(f"run {run} out of range for {joint.n_runs} parameter set(s)")
        self.mb, self.joint, self.kin, self.run = mb, joint, mb.kinematics, int(run)
        self.nonlinear_jacobian = nonlinear_jacobian
        rig = mb.rigid_rows()
        bil = joint.bilinear_rows(self.kin)
        lin = joint.linear_rows(self.kin)
        self.alpha = np.vstack([rig.alpha, bil.alpha]).reshape(-1, 8)
        self.delta = np.vstack([rig.delta, bil.delta]).reshape(-1, 8)
        self.target = np.concatenate([rig.target, bil.target])
        self.scale = np.concatenate([rig.scale, bil.scale])
        self.L = np.asarray(lin.alpha, float).reshape(-1, 24)
        self.L_target = np.asarray(lin.target, float)
        self.L_scale = np.asarray(lin.scale, float)
        self.a = mb.marker_vectors()  # (m, 8)
        self.has_general = joint.general_rows(self.kin, self._probe()) is not None
        self.has_soft = joint.soft_rows(self.kin, self._probe(), np.zeros(1, int)) is not None

    def _probe(self):
        """A harmless pose (two stacked unit segments) to ask the model which rows it has."""
        from .natural_coordinates import Q_from_frame, Q_from_proximal_frame

        Qt = Q_from_proximal_frame(np.eye(3), np.zeros(3), self.kin.thigh)
        Qs = Q_from_frame(np.eye(3), np.zeros(3), self.kin.shank)
        return np.concatenate([Qt, Qs])[None]

    # ------------------------------------------------------------------ markers
    def marker_data(self, markers_frame):
        """Measured positions with NaN replaced by 0 and the weights (0 where missing).

        Parameters
        ----------
        markers_frame : array (m, 3)
            Metres, NaN for missing markers.

        Returns
        -------
        r : array (m, 3)
        w : array (m,)
        """
        r = np.asarray(markers_frame, float).reshape(len(self.a), 3)
        seen = np.all(np.isfinite(r), axis=1)
        return np.where(seen[:, None], r, 0.0), np.where(seen, self.mb.marker_weights, 0.0)

    # ---------------------------------------------------------------- objective
    def _soft(self, xs):
        """Soft residuals (P, r) and compliances (P, r, r) of poses xs (P, 24)."""
        run = np.full(xs.shape[0], self.run)
        e, _, C, _ = self.joint.soft_rows(self.kin, xs, run)
        return np.asarray(e), np.asarray(C)

    def soft_terms(self, x):
        """Soft residuals e (r,), weight matrix W (r, r) and Jacobian de/dx (r, 24) at x."""
        xs = x[None]
        run = np.full(1, self.run)
        e, Jm, C, _ = self.joint.soft_rows(self.kin, xs, run)
        W = _weight_matrix(C[0])
        if self.nonlinear_jacobian == "model":
            J = np.asarray(Jm[0])
        else:
            J = _central_difference(lambda p: self._soft(p)[0], x)
        return np.asarray(e[0]), W, J

    def objective(self, markers_frame, x, gradient=False):
        """``f(x)`` and, if asked, its gradient (24,).

        Parameters
        ----------
        markers_frame : array (m, 3)
        x : array (24,)
        gradient : bool

        Returns
        -------
        f : float
        g : array (24,), only when ``gradient`` is True
        """
        x = np.asarray(x, float).reshape(24)
        r, w = self.marker_data(markers_frame)
        E = r - self.a @ x.reshape(8, 3)  # (m, 3) residuals
        f = 0.5 * float(np.sum(w * np.sum(E * E, axis=1)))
        g = -((self.a * w[:, None]).T @ E).reshape(24)
        if self.has_soft:
            if gradient:
                e, W, J = self.soft_terms(x)
                g = g + J.T @ (W @ e)
            else:
                e, C = self._soft(x[None])
                W = _weight_matrix(C[0])
                e = e[0]
            f += 0.5 * float(e @ W @ e)
        return (f, g) if gradient else f

    # -------------------------------------------------------------- constraints
    def _general(self, xs):
        val, _ = self.joint.general_rows(self.kin, xs)
        return np.asarray(val)

    def constraints(self, x):
        """Scaled hard-constraint values (n,): rigid, bilinear, linear, general rows.

        Bilinear and linear rows are divided by their ``scale`` (violations in metres or
        radians); general rows are in SI units already.
        """
        x = np.asarray(x, float).reshape(24)
        vb, _ = _bilinear_value_and_jacobian(self.alpha, self.delta, self.target, x)
        parts = [vb / self.scale, (self.L @ x - self.L_target) / self.L_scale]
        if self.has_general:
            parts.append(self._general(x[None])[0])
        return np.concatenate(parts)

    def constraints_jacobian(self, x):
        """Jacobian (n, 24) of :meth:`constraints`."""
        x = np.asarray(x, float).reshape(24)
        _, Jb = _bilinear_value_and_jacobian(self.alpha, self.delta, self.target, x)
        parts = [Jb / self.scale[:, None], self.L / self.L_scale[:, None]]
        if self.has_general:
            if self.nonlinear_jacobian == "model":
                parts.append(np.asarray(self.joint.general_rows(self.kin, x[None])[1][0]))
            else:
                parts.append(_central_difference(self._general, x))
        return np.concatenate(parts, axis=0)


def objective(mb, joint, markers_frame, x, run=0):
    """The MKO objective ``f(x)`` of one frame (marker term plus soft energy), in m^2.

    Parameters
    ----------
    mb : MultibodyModel
    joint : KneeModel
    markers_frame : array (m, 3)
        Measured markers (m), NaN for missing (zero weight).
    x : array (24,)
        Natural coordinates ``[Q_thigh, Q_shank]``.
    run : int
        Parameter set of a multi-set joint model.

    Returns
    -------
    float
    """
    return ReferenceProblem(mb, joint, run).objective(markers_frame, x)


def solve_frame_slsqp(mb, joint, markers_frame, x0, ftol=1e-14, maxiter=500, run=0,
                      restarts=5, objective_scale=1e6, nonlinear_jacobian="fd", problem=None):
    """Solve one frame with SLSQP (the independent reference solution).

    SLSQP is restarted from its own result (never from another solver's) while a
    restart still moves x or lowers f, up to ``restarts`` times, since it can stop
    before full accuracy (line-search exits, iteration limit).

    Parameters
    ----------
    mb : MultibodyModel
    joint : KneeModel
        Calibrated knee model.
    markers_frame : array (m, 3)
        Measured markers (m), NaN for missing.
    x0 : array (24,)
        Start.
    ftol : float
        SLSQP's precision goal on the (scaled) objective.
    maxiter : int
        Iterations per SLSQP call.
    run : int
        Parameter set of a multi-set joint model.
    restarts : int
        Additional SLSQP calls started from the previous result.
    objective_scale : float
        The objective handed to SLSQP is ``objective_scale * f``; the default 1e6
        expresses it in mm^2 so that ``ftol`` is a meaningful relative goal.
    nonlinear_jacobian : {"fd", "model"}
        See :class:`ReferenceProblem`.
    problem : ReferenceProblem, optional
        A prebuilt problem (saves rebuilding it frame after frame); it then defines the
        model, knee model, ``run`` and ``nonlinear_jacobian``.

    Returns
    -------
    x : array (24,)
    f : float
        Unscaled objective at x (m^2).
    info : dict
        ``success`` (last SLSQP call), ``status`` and ``message`` (last call), ``nit`` and
        ``nfev`` (all calls), ``calls``, ``max_violation`` (largest scaled hard-constraint
        value, m or rad) and ``time`` (s).
    """
    t0 = time.perf_counter()
    pb = problem or ReferenceProblem(mb, joint, run, nonlinear_jacobian)
    markers_frame = np.asarray(markers_frame, float)

    def fun(x):
        f, g = pb.objective(markers_frame, x, gradient=True)
        return objective_scale * f, objective_scale * g

    cons = {"type": "eq", "fun": pb.constraints, "jac": pb.constraints_jacobian}
    x = np.asarray(x0, float).reshape(24).copy()
    f = pb.objective(markers_frame, x)
    nit = nfev = calls = 0
    res = None
    for call in range(1 + max(0, int(restarts))):
        res = minimize(fun, x, jac=True, method="SLSQP", constraints=[cons],
                       options={"ftol": ftol, "maxiter": maxiter})
        calls += 1
        nit += int(res.nit)
        nfev += int(res.nfev)
        x_new = np.asarray(res.x, float)
        if not np.all(np.isfinite(x_new)):
            x, f = x_new, np.nan
            break
        f_new = pb.objective(markers_frame, x_new)
        moved = float(np.max(np.abs(x_new - x)))
        improved = f_new < f * (1.0 - 1e-15)
        x, f = x_new, f_new
        # A restart that neither moves x nor lowers f confirms the previous result.
        if call > 0 and (moved <= 1e-12 or (res.success and not improved)):
            break
    viol = float(np.max(np.abs(pb.constraints(x)))) if np.all(np.isfinite(x)) else np.inf
    info = {"success": bool(res.success), "status": int(res.status), "message": str(res.message),
            "nit": nit, "nfev": nfev, "calls": calls, "max_violation": viol,
            "time": time.perf_counter() - t0}
    return x, float(f), info


def solve_slsqp(mb, joint, markers, x0, run=0, **kwargs):
    """Solve every frame one after the other with :func:`solve_frame_slsqp` (slow baseline).

    Parameters
    ----------
    mb : MultibodyModel
    joint : KneeModel
    markers : array (F, m, 3)
        Metres, NaN for missing.
    x0 : array (F, 24)
        Starts; frames whose start is not finite are skipped (NaN results).
    run : int
        Parameter set of a multi-set joint model.
    **kwargs
        Passed to :func:`solve_frame_slsqp`.

    Returns
    -------
    x : array (F, 24)
    f : array (F,)
    infos : list of dict
        One per frame (``None`` where skipped).
    """
    markers = np.asarray(markers, float)
    x0 = np.asarray(x0, float).reshape(markers.shape[0], 24)
    pb = ReferenceProblem(mb, joint, run, kwargs.pop("nonlinear_jacobian", "fd"))
    x = np.full_like(x0, np.nan)
    f = np.full(markers.shape[0], np.nan)
    infos = []
    for i in range(markers.shape[0]):
        if not np.all(np.isfinite(x0[i])):
            infos.append(None)
            continue
        x[i], f[i], info = solve_frame_slsqp(mb, joint, markers[i], x0[i], run=run,
                                             problem=pb, **kwargs)
        infos.append(info)
    return x, f, infos
