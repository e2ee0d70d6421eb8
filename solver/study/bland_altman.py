"""Agreement statistics as R2016 and R2017 use them (METHOD Section 8).

Difference = estimate - reference, plotted against the reference value. Bias is the
mean difference, ``sd`` the sample standard deviation of the differences (ddof = 1),
limits of agreement ``bias +- 1.96 sd``, RMSE the root mean square difference, and
``r2`` the squared Pearson correlation between estimate and reference. Frames where
either side is missing are left out and counted. Bias, sd, limits and RMSE are always
computed, also for DoFs a model imposes; only r2 can be undefined (a constant
estimate, e.g. a spherical knee's zero displacements): it is then ``None``, shown as
"not available", never 0 or NaN.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from ..kinematics import DOF_NAMES, DOF_UNITS

ROTATIONS, DISPLACEMENTS = DOF_NAMES[:3], DOF_NAMES[3:]


@dataclass
class Agreement:
    """Bland-Altman statistics of one DoF."""

    dof: str
    unit: str
    n: int
    left_out: int
    bias: float
    sd: float
    loa_low: float
    loa_high: float
    rmse: float
    r2: float | None

    def to_dict(self):
        return asdict(self)


def agreement(estimate, reference, dof="", unit=""):
    """Statistics of ``estimate - reference`` over the frames where both exist.

    Parameters
    ----------
    estimate, reference : array (F,)
    dof, unit : str
        Labels carried into the result.

    Returns
    -------
    Agreement
        With NaN statistics (and r2 None) when fewer than two frames remain.
    """
    e, r = np.asarray(estimate, float), np.asarray(reference, float)
    if e.shape != r.shape:
        raise ValueError(f"estimate and reference differ in shape: {e.shape} vs {r.shape}")
    ok = np.isfinite(e) & np.isfinite(r)
    n = int(ok.sum())
    nan = float("nan")
    if n < 2:
        return Agreement(dof, unit, n, int(e.size - n), nan, nan, nan, nan, nan, None)
    e, r = e[ok], r[ok]
    d = e - r
    bias = float(np.mean(d))
    sd = float(np.std(d, ddof=1))
    rmse = float(np.sqrt(np.mean(d**2)))
    scale = max(1.0, float(np.max(np.abs(e))))
    r2 = None
    if np.ptp(e) > 1e-9 * scale and np.ptp(r) > 0:
        c = np.corrcoef(e, r)[0, 1]
        r2 = float(c * c)
    return Agreement(dof, unit, n, int(ok.size - n), bias, sd, bias - 1.96 * sd,
                     bias + 1.96 * sd, rmse, r2)


def agreement_table(U_estimate, U_reference):
    """Agreement of the six DoFs: dict DoF name -> Agreement.

    Parameters
    ----------
    U_estimate, U_reference : array (F, 6), degrees and millimetres
    """
    Ue, Ur = np.asarray(U_estimate, float), np.asarray(U_reference, float)
    return {name: agreement(Ue[:, k], Ur[:, k], name, DOF_UNITS[k])
            for k, name in enumerate(DOF_NAMES)}


def r2016_summary(table):
    """The per-model summary R2016 reports.

    Mean absolute bias, mean sd and mean RMSE over the three rotations (deg) and over
    the three displacements (mm).
    """
    def mean(values):
        v = [x for x in values if np.isfinite(x)]
        return float(np.mean(v)) if v else float("nan")

    out = {}
    for group, names in (("rotations", ROTATIONS), ("displacements", DISPLACEMENTS)):
        out[group] = {
            "mean_abs_bias": mean(abs(table[n].bias) for n in names),
            "mean_sd": mean(table[n].sd for n in names),
            "mean_rmse": mean(table[n].rmse for n in names),
            "unit": "deg" if group == "rotations" else "mm",
        }
    return out
