"""The weight w of the elastic knee over a logarithmic range (R2016 calls its choice critical).

For each w: the marker RMS residual, the deformation energy, the two terms of the
objective summed over the converged frames (:func:`objective_terms`, what the automatic
choice of w in :mod:`.auto_w` balances) and, when a reference is given, the agreement
with it. All values of w are solved in one batched call.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..joint_models.elastic import Elastic
from ..solve import CONVERGED, solve
from .bland_altman import agreement_table, r2016_summary


@dataclass
class SweepResult:
    """Per value of w (ascending)."""

    w: np.ndarray  # (n,)
    rms_mm: np.ndarray  # (n,) mean marker RMS residual over converged frames
    energy: np.ndarray  # (n,) mean deformation energy (same units as the objective)
    U: np.ndarray  # (n, F, 6)
    converged_share: np.ndarray  # (n,)
    agreement: list | None = None  # per w: dict DoF -> Agreement
    summary: list | None = None  # per w: R2016 summary
    marker_term: np.ndarray | None = None  # (n,) sum over converged frames, metres^2
    energy_term: np.ndarray | None = None  # (n,) sum over the same frames

    def rmse(self, dof):
        """RMSE against the reference of one DoF for each w (NaN without a reference)."""
        if self.agreement is None:
            return np.full(len(self.w), np.nan)
        return np.array([a[dof].rmse for a in self.agreement])


def objective_terms(mb, markers, x, U, converged, S, U0, w):
    """The two terms of the elastic model's objective, each summed over converged frames.

    The marker term is the solver's (:mod:`solver.solve`):
    ``1/2 sum_m w_m |r_m - a_m . X|^2`` over the visible markers, with the marker
    weights of ``mb`` and the model markers of :meth:`MultibodyModel.markers_from_x`
    (the interpolation vectors the solver fits), in metres^2. The energy term is
    :meth:`Elastic.energy`, ``1/2 w (U - U0)^T S (U - U0)`` with EF excluded.

    Parameters
    ----------
    mb : MultibodyModel
    markers : array (F, m, 3)
        Metres, NaN for missing samples.
    x, U : arrays (n, F, 24), (n, F, 6)
        Solutions for each of the n values of w.
    converged : array (n, F) of bool
    S : array (6, 6)
    U0 : array (6,)
    w : array (n,)

    Returns
    -------
    marker_term, energy_term : arrays (n,)
        0 where no frame converged.
    """
    vis = np.all(np.isfinite(markers), axis=-1)
    r = np.where(vis[..., None], markers, 0.0)
    weight = vis * mb.marker_weights  # (F, m): missing samples weigh nothing, as in solve
    d = r - mb.markers_from_x(np.where(converged[..., None], x, 0.0))
    marker = 0.5 * np.sum(weight * np.sum(d * d, axis=-1), axis=-1)
    e = np.where(converged[..., None], U[..., 1:] - U0[1:], 0.0)
    energy = 0.5 * np.asarray(w, float)[:, None] * np.einsum("nfi,ij,nfj->nf", e, S[1:, 1:], e)
    return np.where(converged, marker, 0.0).sum(axis=1), energy.sum(axis=1)


#: Most values of w in one sweep (each is a solve of every frame; 1000 over the default
#: six decades is already 160 per decade).
MAX_VALUES = 1000


def log_range(lo=1e-11, hi=1e-5, n=13):
    """Values of w evenly spaced in log10 from lo to hi.

    Parameters
    ----------
    lo, hi : float
        Finite, 0 < lo < hi.
    n : int
        2 .. :data:`MAX_VALUES` values.

    Raises
    ------
    ValueError
        When a bound is not met (nothing is allocated).
    """
    ok_n = isinstance(n, (int, np.integer)) and not isinstance(n, bool) or \
        (isinstance(n, float) and n.is_integer())
    if not (ok_n and 2 <= n <= MAX_VALUES):
        raise ValueError(f"w sweep: expected 2..{MAX_VALUES} values of w, got {n!r}")
    if not (np.isfinite(lo) and np.isfinite(hi) and 0 < lo < hi):
        raise ValueError(f"w sweep: expected finite 0 < lo < hi, got lo={lo!r}, hi={hi!r}")
    return np.logspace(np.log10(lo), np.log10(hi), int(n))


def sweep_w(mb, nominal: Elastic, markers, w_values=None, U_reference=None, x0=None,
            progress=None, cancel=None, options=None):
    """Solve the elastic model for each w (one batched call).

    Parameters
    ----------
    mb : MultibodyModel
    nominal : Elastic
        Gives S and U0 (its own w is ignored).
    markers : array (F, m, 3)
    w_values : array (n,), optional (default :func:`log_range`)
    U_reference : array (F, 6), optional
        Reference kinematics at the same frames, for the agreement per w.

    Returns
    -------
    SweepResult
    """
    w = np.sort(np.asarray(log_range() if w_values is None else w_values, float))
    if np.any(w < 0) or not np.all(np.isfinite(w)):
        raise ValueError("w sweep: values of w must be finite and >= 0")
    if not 1 <= w.size <= MAX_VALUES:
        raise ValueError(f"w sweep: expected 1..{MAX_VALUES} values of w, got {w.size}")
    batch = Elastic(stiffness=nominal.S[0], w=w, U0=nominal.U0[0])
    res = solve(mb, batch, markers, x0=x0, options=options, progress=progress, cancel=cancel)
    ok = (res.status == CONVERGED).reshape(len(w), -1)
    U = np.where(ok[..., None], res.U.reshape(len(w), -1, 6), np.nan)
    e = U[..., 1:] - nominal.U0[0, 1:]
    S5 = nominal.S[0, 1:, 1:]
    energy = 0.5 * w[:, None] * np.einsum("rfi,ij,rfj->rf", e, S5, e)
    with np.errstate(invalid="ignore"):
        rms = np.nanmean(np.where(ok, res.rms_mm, np.nan), axis=1)
        mean_energy = np.nanmean(energy, axis=1)
    marker_term, energy_term = objective_terms(mb, markers, res.x.reshape(len(w), -1, 24), U,
                                               ok, nominal.S[0], nominal.U0[0], w)
    agreement = summary = None
    if U_reference is not None:
        agreement = [agreement_table(U[k], U_reference) for k in range(len(w))]
        summary = [r2016_summary(a) for a in agreement]
    return SweepResult(w, rms, mean_energy, U, ok.mean(axis=1), agreement, summary,
                       marker_term, energy_term)
