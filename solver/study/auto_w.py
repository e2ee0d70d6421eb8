"""The elastic knee's weight w chosen automatically (R2016's rule, "auto-w").

R2016 chose w so that the marker term and the energy term of the objective contribute
similarly. The rule built here: at the solution for weight w, let

    M(w) = sum over the converged frames of 1/2 Phi_m^T W Phi_m

(the marker term of the solver's objective, metres^2, :func:`.w_sweep.objective_terms`)
and E(w) = the sum over the same frames of the deformation energy
1/2 w (U - U0)^T S (U - U0) (:meth:`Elastic.energy`, EF excluded). auto-w is a w in
[lo, hi] (default 1e-12 .. 1e-2) where M(w) = E(w), to a relative tolerance of 1e-3 on
E/M.

M grows with w (model None at w -> 0, the neutral pose at w -> inf) while E rises and
falls again (E -> 0 at both ends), so there are zero, one or two roots. Which one:

- ``root="last"`` (default): the largest root, the strongest penalty whose energy still
  equals the marker term (where E/M falls through 1). Measured on synthetic trials, it
  stays put as the marker noise and artefact shrink (1e-9 .. 4e-9 on a stair ascent
  from 10% of the realistic artefact down to none), whereas
- ``root="first"``, the smallest root (the weakest such penalty, where E/M rises through
  1), follows the noise floor (7.6e-11, 1.5e-11, 1.1e-12 on the same trials): E then
  only equals the residual that no knee model can remove, the kinematics are model
  None's, and as the noise vanishes the root leaves the range towards w = 0 and the
  choice jumps to the other root (4e-9 noise-free).

When no w in [lo, hi] meets the rule, the w maximising E/M is returned with
``met=False`` and a note giving that ratio. With skin-marker artefact of real size the
marker term keeps the residual of model None (the artefact no kinematics explain),
which the energy never reaches: on the demo study and on every shared ISB trial the
largest E/M is 0.18-0.32, at w = 6e-10 (demo) and 6e-9 .. 2.3e-8 (ISB), about R2016's
1e-8.

Few solves: one batched solve of a log grid (one value per decade, every (w, frame) at
once, as :func:`.w_sweep.sweep_w` does), then :func:`scipy.optimize.brentq` on log10 w
inside the bracketing grid interval (or a bounded search of the largest E/M), each step
one solve of every frame, warm-started from the nearest solution so far.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.optimize import brentq, minimize_scalar

from ..joint_models.elastic import Elastic
from ..solve import CONVERGED, solve
from .w_sweep import objective_terms

#: Relative tolerance on E/M at the returned w.
RTOL = 1e-3
#: Values of w per decade of the first (batched) grid.
GRID_PER_DECADE = 1
#: A term below this (metres^2 per frame, a residual of about 0.1 um) is round-off: the
#: markers are then fitted exactly and there is nothing to balance.
NEGLIGIBLE = 1e-14
#: Where the rule is written down (results and reports).
RULE = ("R2016: the marker term and the deformation energy, each summed over the "
        "converged frames, are equal at the solution")


@dataclass
class AutoWeight:
    """The automatic weight and what it was found from.

    Attributes
    ----------
    w : float
        The weight (the root of M = E, or the w of the largest E/M when ``met`` is False).
    marker_term, energy_term : float
        M(w) and E(w), summed over the converged frames (metres^2).
    met : bool
        Whether E/M = 1 within :data:`RTOL` at ``w``.
    solves : int
        Values of w solved (each one solve of every frame).
    note : str
        How ``w`` was found, or why the rule is not met.
    frames : int
        Frames converged at ``w``.
    root : str
        "last" or "first": which root the rule takes.
    """

    w: float
    marker_term: float
    energy_term: float
    met: bool
    solves: int
    note: str
    frames: int = 0
    root: str = "last"

    @property
    def ratio(self):
        """E/M at ``w`` (NaN without a marker term)."""
        return self.energy_term / self.marker_term if self.marker_term > 0 else math.nan

    def to_dict(self):
        """JSON-friendly: plain floats (None for NaN), bool, int and text."""
        def num(v):
            return float(v) if math.isfinite(v) else None

        return {"w": num(self.w), "marker_term": num(self.marker_term),
                "energy_term": num(self.energy_term), "ratio": num(self.ratio),
                "met": bool(self.met), "solves": int(self.solves), "frames": int(self.frames),
                "root": self.root, "note": self.note, "rule": RULE}


class _Found(Exception):
    """Stops the root finder as soon as a value meets the tolerance."""


class _Evaluator:
    """M and E at values of w, solved in batches and remembered with their solutions."""

    def __init__(self, mb, joint, markers, options, cancel, progress):
        self.mb, self.markers, self.options, self.cancel = mb, markers, options, cancel
        self.progress = progress
        self.S, self.U0 = joint.S[0], joint.U0[0]
        self.t, self.M, self.E, self.n_ok, self.x = [], [], [], [], []
        self.refined = 0

    @property
    def solves(self):
        return len(self.t)

    def solve(self, w, fraction=None, message=""):
        """Solve every frame for each w (array), warm-started from the nearest solution."""
        w = np.atleast_1d(np.asarray(w, float))
        t = np.log10(w)
        x0 = None
        if self.t:
            near = np.argmin(np.abs(np.asarray(self.t)[:, None] - t[None, :]), axis=0)
            x0 = np.stack([self.x[k] for k in near])  # (n, F, 24)
        prog = None
        if self.progress is not None and fraction is not None:
            lo, hi = fraction
            prog = lambda f, m: self.progress(lo + (hi - lo) * f, message)  # noqa: E731
        batch = Elastic(stiffness=self.S, w=w, U0=self.U0)
        res = solve(self.mb, batch, self.markers, x0=x0, options=self.options,
                    progress=prog, cancel=self.cancel)
        n, F = len(w), self.markers.shape[0]
        x = res.x.reshape(n, F, 24)
        ok = (res.status == CONVERGED).reshape(n, F)
        M, E = objective_terms(self.mb, self.markers, x, res.U.reshape(n, F, 6), ok, self.S,
                               self.U0, w)
        for k in range(n):
            self.t.append(float(t[k]))
            self.M.append(float(M[k]))
            self.E.append(float(E[k]))
            self.n_ok.append(int(ok[k].sum()))
            self.x.append(x[k])
        return M, E

    def ratio_at(self, t):
        """E/M at w = 10**t (one solve; NaN without converged frames or marker term)."""
        self.refined += 1
        if self.progress is not None:  # 0.6 after the grid, towards 1 (about 8 steps)
            self.progress(1.0 - 0.4 * 0.85 ** self.refined, "auto w: refining")
        self.solve(10.0 ** t)
        return self.ratio(-1)

    def ratio(self, k):
        """E/M of the k-th value solved (NaN without a marker term)."""
        return self.E[k] / self.M[k] if self.M[k] > 0 else math.nan

    def index(self, t):
        return int(np.argmin(np.abs(np.asarray(self.t) - t)))


def _balance(ratio):
    """(E - M) / (E + M) from E/M: zero at the root, bounded, defined where E = 0."""
    return (ratio - 1.0) / (ratio + 1.0)


def auto_weight(model, joint, markers, options=None, lo=1e-12, hi=1e-2, cancel=None,
                progress=None, root="last"):
    """The weight w at which the marker term equals the deformation energy (R2016).

    Parameters
    ----------
    model : MultibodyModel
    joint : Elastic
        Calibrated elastic model: its stiffness matrix S and neutral pose U0 are used (the
        first parameter set), its own w is not (but for the note of a trial whose markers
        are fitted exactly, which keeps it).
    markers : array (F, m, 3)
        Metres, NaN for missing samples, in ``model.marker_names`` order.
    options : SolverOptions, optional
    lo, hi : float
        Range of w searched, finite, 0 < lo < hi.
    cancel : callable() -> bool, optional
        Checked by the solver; True raises :class:`solver.solve.SolveCancelled`.
    progress : callable(fraction, message), optional
    root : {"last", "first"}
        Which root of M = E when there are two (see the module docstring).

    Returns
    -------
    AutoWeight

    Raises
    ------
    ValueError
        On a range or root choice out of bounds (nothing is solved).
    """
    if not (np.isfinite(lo) and np.isfinite(hi) and 0 < lo < hi):
        raise ValueError(f"auto w: expected a finite range 0 < lo < hi, got lo={lo!r}, "
                         f"hi={hi!r}")
    if root not in ("last", "first"):
        raise ValueError(f"auto w: root must be 'last' or 'first', got {root!r}")
    markers = np.asarray(markers, float)
    ev = _Evaluator(model, joint, markers, options, cancel, progress)
    t_lo, t_hi = math.log10(lo), math.log10(hi)
    n = max(2, int(math.ceil((t_hi - t_lo) * GRID_PER_DECADE - 1e-9)) + 1)
    grid = np.linspace(t_lo, t_hi, n)
    M, E = ev.solve(10.0 ** grid, (0.0, 0.6), "auto w: solving a log grid of w")
    floor = NEGLIGIBLE * max(markers.shape[0], 1)

    def result(k, met, note):
        return AutoWeight(10.0 ** ev.t[k], ev.M[k], ev.E[k], met, ev.solves, note,
                          ev.n_ok[k], root)

    if not np.any(M > 0):
        w0 = float(joint.w[0])
        return AutoWeight(w0, math.nan, math.nan, False, ev.solves,
                          f"no frame converged at any w in [{lo:.3g}, {hi:.3g}]: the study's "
                          f"w = {w0:.3g} is kept", 0, root)
    if np.all(M <= floor) and np.all(E <= floor):
        w0 = float(joint.w[0])
        return AutoWeight(w0, float(M.max()), float(E.max()), False, ev.solves,
                          "the markers are fitted exactly at every w (no artefact or noise "
                          f"to balance): the study's w = {w0:.3g} is kept", 0, root)
    with np.errstate(divide="ignore", invalid="ignore"):
        r = np.where(M > 0, E / M, np.nan)
    k_hit = np.flatnonzero(np.abs(r - 1.0) <= RTOL)
    b = _balance(r)
    brackets = [k for k in range(n - 1) if np.isfinite(b[k]) and np.isfinite(b[k + 1])
                and b[k] * b[k + 1] < 0]
    tol_note = f"E/M = 1 within {RTOL:g}"

    def refine(t_a, t_b):
        """brentq on log10 w in [t_a, t_b] (a sign change of E - M); index of the answer."""
        def f(t):
            q = ev.ratio_at(t)
            if abs(q - 1.0) <= RTOL:
                raise _Found(t)
            if not np.isfinite(q):  # no frame converged there: stop at the closest value
                raise ValueError("no marker term")
            return _balance(q)

        try:
            t = brentq(f, t_a, t_b, xtol=1e-6, maxiter=40)
        except _Found as found:
            t = found.args[0]
        except (ValueError, RuntimeError):  # no sign change after all: the closest value
            with np.errstate(divide="ignore", invalid="ignore"):
                q = np.abs(np.log([ev.ratio(i) for i in range(ev.solves)]))
            return int(np.nanargmin(q))
        return ev.index(t)

    candidates = sorted(set(int(k) for k in k_hit) | {k + 0.5 for k in brackets})
    if candidates:
        c = candidates[-1] if root == "last" else candidates[0]
        k = int(c) if c == int(c) else refine(grid[int(c)], grid[int(c) + 1])
        met = abs(ev.ratio(k) - 1.0) <= RTOL
        return result(k, met, (f"the {root} root of M(w) = E(w) in [{lo:.3g}, {hi:.3g}] "
                               f"({tol_note})") if met else
                      f"the root finder stopped at E/M = {ev.ratio(k):.4g} (the "
                      "converged frames change with w there)")
    if np.all(r[np.isfinite(r)] > 1.0):  # only with a narrow range: E/M -> 0 as w grows
        k = int(np.nanargmin(r))
        return result(k, False, f"the energy term exceeds the marker term at every w in "
                                f"[{lo:.3g}, {hi:.3g}] (E/M >= {r[k]:.3g}): the w closest to "
                                "the rule is returned; a wider range would meet it")
    # No sign change on the grid: the largest E/M, refined between its grid neighbours.
    kg = int(np.nanargmax(r))
    a, c = grid[max(kg - 1, 0)], grid[min(kg + 1, n - 1)]
    minimize_scalar(lambda t: -np.nan_to_num(ev.ratio_at(t), nan=-np.inf), bounds=(a, c),
                    method="bounded", options={"xatol": 0.01})  # its values are in ev
    q = np.nan_to_num([ev.ratio(i) for i in range(ev.solves)], nan=-np.inf)
    k = int(np.argmax(q))
    if abs(q[k] - 1.0) <= RTOL:
        return result(k, True, f"the two roots of M(w) = E(w) meet at the largest E/M "
                               f"({tol_note})")
    if q[k] > 1.0:  # the grid stepped over a narrow pair of roots
        t_peak = ev.t[k]
        k = refine(t_peak, c) if root == "last" else refine(a, t_peak)
        met = abs(ev.ratio(k) - 1.0) <= RTOL
        return result(k, met, f"the {root} root of M(w) = E(w), near the largest E/M "
                              f"({tol_note})" if met else
                      f"the root finder stopped at E/M = {ev.ratio(k):.4g}")
    return result(k, False, f"no w in [{lo:.3g}, {hi:.3g}] makes the energy term equal the "
                            f"marker term: the largest E/M is {q[k]:.3g}, at w = "
                            f"{10.0 ** ev.t[k]:.3g}, which is returned")


__all__ = ["AutoWeight", "auto_weight", "RULE", "RTOL"]
