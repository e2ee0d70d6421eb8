"""The weight w of the elastic knee over a logarithmic range (R2016 calls its choice critical).

For each w: the marker RMS residual, the deformation energy and, when a reference is
given, the agreement with it. All values of w are solved in one batched call.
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

    def rmse(self, dof):
        """RMSE against the reference of one DoF for each w (NaN without a reference)."""
        if self.agreement is None:
            return np.full(len(self.w), np.nan)
        return np.array([a[dof].rmse for a in self.agreement])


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
    ok = res.status == CONVERGED
    U = np.where(ok[..., None], res.U, np.nan)
    e = U[..., 1:] - nominal.U0[0, 1:]
    S5 = nominal.S[0, 1:, 1:]
    energy = 0.5 * w[:, None] * np.einsum("rfi,ij,rfj->rf", e, S5, e)
    with np.errstate(invalid="ignore"):
        rms = np.nanmean(np.where(ok, res.rms_mm, np.nan), axis=1)
        mean_energy = np.nanmean(energy, axis=1)
    agreement = summary = None
    if U_reference is not None:
        agreement = [agreement_table(U[k], U_reference) for k in range(len(w))]
        summary = [r2016_summary(a) for a in agreement]
    return SweepResult(w, rms, mean_energy, U, ok.mean(axis=1), agreement, summary)
