"""Agreement statistics as R2016 and R2017 use them (METHOD Section 8).

Difference = estimate - reference, plotted against the reference value. Bias is the
mean difference, ``sd`` the sample standard deviation of the differences (ddof = 1),
limits of agreement ``bias +- 1.96 sd``, RMSE the root mean square difference, and
``r2`` the squared Pearson correlation between estimate and reference. Frames where
either side is missing are left out and counted. Bias, sd, limits and RMSE are always
computed, also for DoFs a model imposes; only r2 can be undefined (a constant
estimate, e.g. a spherical knee's zero displacements): it is then ``None``, shown as
"not available", never 0 or NaN.

Rotation differences (EF, AA, IER) are wrapped to (-180, 180] deg before bias, sd,
limits and RMSE, so that 359 deg against -1 deg is a difference of 0, not 360 (the labs'
bone frames can put an angle near +-180); r2 correlates the unwrapped values, which is
fine for angles that do not cross +-180 within a trial.

Scoring on common frames (``statistics.frames: "common"``): :func:`common_frames` gives
the frames every model solved and the reference has, and ``frames=`` restricts a
statistic to them, so that every model is scored on the same frames (a parallel
mechanism that does not assemble near extension would otherwise be scored on flexed
frames only).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from ..kinematics import DOF_NAMES, DOF_UNITS

ROTATIONS, DISPLACEMENTS = DOF_NAMES[:3], DOF_NAMES[3:]


def wrap_degrees(d):
    """Angles (deg) wrapped to (-180, 180].

    Parameters
    ----------
    d : array_like
        Angle differences in degrees (NaN stays NaN).

    Returns
    -------
    ndarray
        ``d`` minus the multiple of 360 that brings it into (-180, 180]; 180 stays
        180 and -180 becomes 180.
    """
    d = np.asarray(d, float)
    return d - 360.0 * np.ceil((d - 180.0) / 360.0)


def _frames_mask(frames, n):
    """A boolean mask (n,) from ``frames`` (None: every frame)."""
    if frames is None:
        return np.ones(n, bool)
    m = np.asarray(frames)
    if m.dtype != bool or m.shape != (n,):
        raise ValueError(f"frames must be a boolean mask of {n} frames, got "
                         f"{m.dtype} {m.shape}")
    return m


def common_frames(U_by_model, U_reference):
    """The frames every model solved and the reference has, and what each model loses.

    Parameters
    ----------
    U_by_model : dict
        Model code -> kinematics (F, 6) at the comparison times (NaN where not solved).
    U_reference : array (F, 6) or None
        What the models are compared with (the reference, or a baseline model's
        kinematics); None counts every frame as present.

    Returns
    -------
    mask : ndarray of bool (F,)
        Frames where every model's and the reference's six DoFs are all finite.
    left_out : dict
        Model code -> int: frames that model solved (finite U and finite reference)
        but that are left out because another model did not solve them.

    Raises
    ------
    ValueError
        When the arrays do not share one shape (F, 6).
    """
    if U_reference is None and not U_by_model:
        raise ValueError("common_frames needs a reference or at least one model")
    shape = None if U_reference is None else np.shape(U_reference)
    ok = {}
    for code, U in U_by_model.items():
        U = np.asarray(U, float)
        shape = shape or U.shape
        if U.shape != shape or U.ndim != 2:
            raise ValueError(f"{code}: kinematics of shape {U.shape}, expected {shape}")
        ok[code] = np.all(np.isfinite(U), axis=1)
    ref_ok = (np.ones(shape[0], bool) if U_reference is None
              else np.all(np.isfinite(np.asarray(U_reference, float)), axis=1))
    mask = ref_ok.copy()
    for m in ok.values():
        mask &= m
    left_out = {code: int(np.sum(m & ref_ok & ~mask)) for code, m in ok.items()}
    return mask, left_out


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


def agreement(estimate, reference, dof="", unit="", frames=None, wrap=False):
    """Statistics of ``estimate - reference`` over the frames where both exist.

    Parameters
    ----------
    estimate, reference : array (F,)
    dof, unit : str
        Labels carried into the result.
    frames : array of bool (F,), optional
        Only these frames are scored (e.g. :func:`common_frames`); default all.
    wrap : bool
        Wrap the differences to (-180, 180] (angles in degrees); r2 still correlates
        the unwrapped values.

    Returns
    -------
    Agreement
        ``n`` frames scored and ``left_out`` = F - n (missing on either side, or not
        in ``frames``); NaN statistics (and r2 None) when fewer than two remain.
    """
    e, r = np.asarray(estimate, float), np.asarray(reference, float)
    if e.shape != r.shape:
        raise ValueError(f"estimate and reference differ in shape: {e.shape} vs {r.shape}")
    ok = np.isfinite(e) & np.isfinite(r) & _frames_mask(frames, e.size)
    n = int(ok.sum())
    nan = float("nan")
    if n < 2:
        return Agreement(dof, unit, n, int(e.size - n), nan, nan, nan, nan, nan, None)
    e, r = e[ok], r[ok]
    d = wrap_degrees(e - r) if wrap else e - r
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


def agreement_table(U_estimate, U_reference, frames=None):
    """Agreement of the six DoFs: dict DoF name -> Agreement.

    Parameters
    ----------
    U_estimate, U_reference : array (F, 6), degrees and millimetres
    frames : array of bool (F,), optional
        Score only these frames (the common frames of :func:`common_frames`).

    Returns
    -------
    dict
        DoF name -> :class:`Agreement`; the rotations' differences wrapped to
        (-180, 180] deg.
    """
    Ue, Ur = np.asarray(U_estimate, float), np.asarray(U_reference, float)
    return {name: agreement(Ue[:, k], Ur[:, k], name, DOF_UNITS[k], frames=frames,
                            wrap=name in ROTATIONS)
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


#: R2017's envelope (abstract; METHOD Section 8): over walking, hopping, cutting, running,
#: sit-to-stand and step-up and all six of its models, the biases lay within these ranges
#: and the confidence intervals (1.96 sd) within these half-widths.
R2017_ENVELOPE = {
    "rotations": {"bias": (-10.2, 13.2), "ci": 14.8, "unit": "deg"},
    "displacements": {"bias": (-10.2, 7.2), "ci": 11.1, "unit": "mm"},
}


def outside_envelope(dof, bias, sd):
    """Which of a DoF's statistics lie outside R2017's envelope.

    Parameters
    ----------
    dof : str
        One of :data:`~solver.kinematics.DOF_NAMES` (rotations in deg, displacements
        in mm).
    bias, sd : float or None
        Non-finite or missing values are never outside.

    Returns
    -------
    dict
        ``{"bias": bool, "ci": bool}``: the bias outside R2017's bias range, the
        confidence interval 1.96 sd wider than R2017's largest.
    """
    env = R2017_ENVELOPE["rotations" if dof in ROTATIONS else "displacements"]

    def finite(v):
        try:
            v = float(v)
        except (TypeError, ValueError):
            return None
        return v if np.isfinite(v) else None

    b, s = finite(bias), finite(sd)
    lo, hi = env["bias"]
    return {"bias": b is not None and not lo <= b <= hi,
            "ci": s is not None and 1.96 * s > env["ci"]}
