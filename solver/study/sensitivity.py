"""Sensitivity of the elastic knee to its stiffness coefficients (R2016, METHOD Section 7).

The 15 independent coefficients of the reduced 5x5 matrix (EF removed: 5 diagonal,
10 off-diagonal) are perturbed with Gaussian marginals centred on their nominal
values, sampled by Latin hypercube (scipy.stats.qmc) over ``candidates`` points in
the order the design gives. Diagonal terms are truncated to positive values; a
candidate whose reduced matrix is not positive definite is discarded; the first
``runs`` SPD matrices in sampling order are kept (the kept set is then no longer a
Latin hypercube). Each kept matrix is scaled by the trace (R2016 Eq 7):
``S* tr(S) / tr(S*)``, traces of the reduced blocks, with the same w.

Spread. R2016 says the perturbation covers "5000% of the initial value" without
defining it; the project reads it as a standard deviation of 50 times |nominal|
(``spread = 50``). A coefficient whose nominal value is 0 (the assumed AP-PD term)
gets the absolute standard deviation ``spread * zero_spread * sqrt(S_ii S_jj)``
(``zero_spread = 0.1``: one tenth of a unit correlation). Both are parameters.

Candidates. R2016 drew 1.6e6 candidates; the default here is 1e5 (0.15 s instead of
2.3 s to draw, and a design that cannot delay a cancel by seconds): with the
project's spread about 15% of candidates are SPD, so the 511 kept matrices come from
the first ~3,500 either way. Set ``candidates = 1_600_000`` for the published size.

All runs go through the solver in one batched call (warm-started from the nominal
solution), chunked by the solver for memory and for the cancel check.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..joint_models.elastic import Elastic
from ..kinematics import DOF_NAMES
from ..solve import CONVERGED, solve
from ..stiffness import StiffnessMatrix, StiffnessMatrixError

#: Index pairs (i, j), i <= j, of the 15 coefficients in the 6x6 matrix (U order).
COEFFICIENTS = [(i, j) for i in range(1, 6) for j in range(i, 6)]
COEFFICIENT_NAMES = [f"{DOF_NAMES[i]}-{DOF_NAMES[j]}" for i, j in COEFFICIENTS]


@dataclass
class SensitivitySettings:
    """Settings of the sensitivity analysis (defaults: R2016 with the project's reading)."""

    runs: int = 511
    candidates: int = 100_000
    spread: float = 50.0
    zero_spread: float = 0.1
    seed: int = 0
    trace_scaling: bool = True

    def check(self):
        """Raise ValueError unless every setting is of its type and within the bounds
        of the study file's schema (``solver.study.study_file.SCHEMA``): the design is
        drawn at once, so ``candidates`` bounds the memory (~360 bytes a candidate)."""
        from ..schema import Invalid, short
        from .study_file import SCHEMA

        for name in ("runs", "candidates", "spread", "zero_spread", "seed"):
            rule, v = SCHEMA[f"sensitivity.{name}"][0], getattr(self, name)
            try:
                setattr(self, name, rule(v))
            except Invalid:
                raise ValueError(f"sensitivity {name}: expected {rule.expected}, got "
                                 f"{short(v)}") from None
        if self.candidates < self.runs:
            raise ValueError(f"sensitivity: need runs <= candidates, got {self.runs} runs of "
                             f"{self.candidates} candidates")


@dataclass
class StiffnessSample:
    """The kept stiffness matrices and how they were drawn."""

    matrices: np.ndarray  # (N, 6, 6), trace-scaled when asked
    coefficients: np.ndarray  # (N, 15) sampled (before trace scaling)
    candidates_examined: int
    spd_fraction: float
    sd: np.ndarray  # (15,) standard deviations used


def coefficient_sd(S: StiffnessMatrix, spread, zero_spread):
    """Standard deviation of each of the 15 coefficients (see the module docstring)."""
    V = S.values
    sd = np.empty(len(COEFFICIENTS))
    for k, (i, j) in enumerate(COEFFICIENTS):
        c = V[i, j]
        sd[k] = spread * abs(c) if c != 0 else spread * zero_spread * np.sqrt(
            abs(V[i, i] * V[j, j]))
    return sd


def sample_stiffness(S: StiffnessMatrix, settings: SensitivitySettings, chunk=20000,
                     cancel=None):
    """Draw the SPD stiffness matrices of the analysis (seeded, reproducible)."""
    from scipy.stats import norm, qmc  # here, not at import: 1 s of the GUI's start

    settings.check()
    S.check_spd()
    nominal = np.array([S.values[i, j] for i, j in COEFFICIENTS])
    sd = coefficient_sd(S, settings.spread, settings.zero_spread)
    diag = np.array([i == j for i, j in COEFFICIENTS])
    design = qmc.LatinHypercube(d=len(COEFFICIENTS), seed=settings.seed).random(
        settings.candidates)
    # Diagonal terms: Gaussian truncated to positive values (inverse CDF on the kept tail).
    lo = np.where(diag, norm.cdf(-nominal / np.where(sd > 0, sd, 1.0)), 0.0)
    kept, examined = [], 0
    n_found = 0
    for start in range(0, settings.candidates, chunk):
        if cancel is not None and cancel():
            from ..solve import SolveCancelled

            raise SolveCancelled("sensitivity cancelled")
        u = design[start:start + chunk]
        p = lo + u * (1.0 - lo)
        x = nominal + sd * norm.ppf(np.clip(p, 1e-16, 1 - 1e-16))
        R = np.zeros((len(x), 5, 5))
        ii = np.array([i - 1 for i, _ in COEFFICIENTS])
        jj = np.array([j - 1 for _, j in COEFFICIENTS])
        R[:, ii, jj] = x
        R[:, jj, ii] = x
        spd = np.linalg.eigvalsh(R)[:, 0] > 0
        need = settings.runs - n_found
        idx = np.flatnonzero(spd)[:need]
        if idx.size:
            examined = start + idx[-1] + 1
        kept.append(x[idx])
        n_found += idx.size
        if n_found >= settings.runs:
            break
    else:
        examined = settings.candidates
    coeffs = np.concatenate(kept, axis=0)
    if len(coeffs) < settings.runs:
        raise StiffnessMatrixError(
            f"sensitivity: only {len(coeffs)} of {settings.candidates} candidates are positive "
            f"definite; {settings.runs} were asked (reduce the spread or the runs)")
    mats = np.broadcast_to(S.values, (len(coeffs), 6, 6)).copy()
    ii = np.array([i for i, _ in COEFFICIENTS])
    jj = np.array([j for _, j in COEFFICIENTS])
    mats[:, ii, jj] = coeffs
    mats[:, jj, ii] = coeffs
    if settings.trace_scaling:
        tr0 = np.trace(S.reduced)
        tr = np.trace(mats[:, 1:, 1:], axis1=1, axis2=2)
        mats[:, 1:, 1:] *= (tr0 / tr)[:, None, None]
    return StiffnessSample(mats, coeffs, int(examined), float(len(coeffs) / max(examined, 1)),
                           sd)


@dataclass
class SensitivityResult:
    """Kinematics over the runs and their corridors (deg, mm)."""

    U_runs: np.ndarray  # (N, F, 6), NaN where a run's frame did not converge
    U_nominal: np.ndarray  # (F, 6)
    mean: np.ndarray  # (F, 6)
    sd: np.ndarray  # (F, 6)
    converged_share: float
    sample: StiffnessSample
    settings: SensitivitySettings

    def corridor(self, k=1.0):
        """``mean -+ k sd`` (k = 1 or 1.96), each (F, 6)."""
        return self.mean - k * self.sd, self.mean + k * self.sd

    def max_sd(self):
        """Largest sd over time per DoF (R2016: 1.4 deg for angles, 4.2 mm for AP)."""
        return dict(zip(DOF_NAMES, np.nanmax(self.sd, axis=0)))


def run_sensitivity(mb, nominal: Elastic, markers, settings=None, x_nominal=None,
                    progress=None, cancel=None, options=None):
    """Solve every frame with every sampled stiffness matrix, in one batched call.

    Parameters
    ----------
    mb : MultibodyModel
    nominal : Elastic
        The nominal elastic model (its S, w and U0).
    markers : array (F, m, 3)
    settings : SensitivitySettings
    x_nominal : array (F, 24), optional
        Nominal solution used as warm start (solved here if not given).
    progress, cancel : callables, as for :func:`solver.solve.solve`

    Returns
    -------
    SensitivityResult

    See Also
    --------
    solve_runs, combine_runs : the same analysis in slices of the sample (what
        :mod:`.multi_trial` distributes); the merged result is this one's.
    """
    settings = settings or SensitivitySettings()
    S = nominal.stiffness if isinstance(nominal.stiffness, StiffnessMatrix) else \
        StiffnessMatrix(nominal.S[0])
    sample = sample_stiffness(S, settings, cancel=cancel)
    base = solve(mb, nominal, markers, options=options, cancel=cancel)
    x0 = base.x if x_nominal is None else x_nominal
    U, converged = solve_runs(mb, nominal, markers, sample.matrices, x0, options=options,
                              progress=progress, cancel=cancel)
    return combine_runs([(U, converged)], base.U, sample, settings)


def solve_runs(mb, nominal: Elastic, markers, matrices, x0, options=None, progress=None,
               cancel=None):
    """Solve every frame with each of some stiffness matrices (a slice of a sample).

    Parameters
    ----------
    mb : MultibodyModel
    nominal : Elastic
        Gives w and U0 (its own stiffness is replaced by ``matrices``).
    markers : array (F, m, 3)
    matrices : array (n, 6, 6)
        E.g. ``sample.matrices[lo:hi]`` of :func:`sample_stiffness`.
    x0 : array (F, 24)
        Warm start (the nominal solution).
    options, progress, cancel : as for :func:`solver.solve.solve`

    Returns
    -------
    U : array (n, F, 6)
        NaN where a run's frame did not converge.
    converged : bool array (n, F)
    """
    matrices = np.asarray(matrices, float)
    batch = Elastic(stiffness=matrices, w=nominal.w[0], U0=nominal.U0[0])
    res = solve(mb, batch, markers, x0=x0, options=options, progress=progress, cancel=cancel)
    n, F = len(matrices), np.asarray(markers).shape[0]
    ok = (res.status == CONVERGED).reshape(n, F)  # one matrix: solve drops the run axis
    return np.where(ok[..., None], res.U.reshape(n, F, 6), np.nan), ok


def combine_runs(parts, U_nominal, sample, settings):
    """The :class:`SensitivityResult` of slices of a sample solved by :func:`solve_runs`.

    Parameters
    ----------
    parts : list of (U, converged)
        In the sample's order, covering it.
    U_nominal : array (F, 6)
    sample : StiffnessSample
    settings : SensitivitySettings

    Returns
    -------
    SensitivityResult
        Equal to :func:`run_sensitivity`'s when every run of each slice is solved as in
        one batched call.
    """
    U = np.concatenate([p[0] for p in parts], axis=0)
    converged = np.concatenate([p[1] for p in parts], axis=0)
    if len(U) != len(sample.matrices):
        raise ValueError(f"sensitivity: {len(U)} runs solved for a sample of "
                         f"{len(sample.matrices)}")
    import warnings

    with np.errstate(invalid="ignore"), warnings.catch_warnings():
        # Frames with no data in any run are NaN, on purpose.
        warnings.simplefilter("ignore", RuntimeWarning)
        mean = np.nanmean(U, axis=0)
        sd = np.nanstd(U, axis=0, ddof=1)
    return SensitivityResult(U, U_nominal, mean, sd, float(np.mean(converged)), sample,
                             settings)
