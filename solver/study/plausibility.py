"""Warnings on implausible results: a solved model whose numbers no knee produces.

A solver that converges can still describe nonsense when its input is wrong: thigh and
shank marker lists swapped, a marker set from another lab, markers in the wrong units.
Such runs converge with knee kinematics no knee has. The checks below compare each run
with bounds no real knee reaches, so the results carry a warning instead of passing
for a finding. The pre-run checks (``solver.trials.validate``) look at the input; these
look at the output.

Bounds (each far outside what MKO gives on real knees with soft tissue artefact:
R2016 and Richard et al. 2017 report flexion RMSE of a few degrees, knee translations
within about 20 mm and marker residuals of 5-15 mm):

- flexion RMSE against the reference above :data:`MAX_FLEXION_RMSE_DEG`;
- hyperextension (EF, extension +) above :data:`MAX_HYPEREXTENSION_DEG` in more than
  :data:`FRAME_SHARE` of the solved frames: a knee hyperextends by 5-10 deg at most,
  and swapped thigh and shank markers turn a flexion into a hyperextension (this one
  needs no reference);
- a knee translation (LM, AP or PD) above :data:`MAX_TRANSLATION_MM` in more than
  :data:`FRAME_SHARE` of the solved frames;
- a median marker RMS residual above :data:`MAX_RESIDUAL_MM`.
"""

from __future__ import annotations

import numpy as np

MAX_FLEXION_RMSE_DEG = 30.0
MAX_HYPEREXTENSION_DEG = 30.0
MAX_TRANSLATION_MM = 50.0
MAX_RESIDUAL_MM = 50.0
#: Share of frames beyond the translation bound before it is reported (a few outlier
#: frames near gaps are not a finding).
FRAME_SHARE = 0.05
_CAUSES = ("check that the thigh and shank markers are not swapped and that the marker set "
           "matches the file")


def implausibility_notes(code, result, U=None, agreement=None, compared_with="reference"):
    """Warnings on one model's run (empty when its results are plausible).

    Parameters
    ----------
    code : str
        The knee model, named in the notes.
    result : SolveResult
        The model's solution (its ``U`` (F, 6) and ``rms_mm`` (F,)).
    U : array (F, 6), optional
        Kinematics to check (default ``result.U``).
    agreement : dict DoF -> Agreement, optional
        The agreement with the comparison; its flexion RMSE is checked only when
        ``compared_with`` is "reference" (a baseline model is not the truth).
    compared_with : str

    Returns
    -------
    list of str
        Each starts with "warning: <code>:".
    """
    U = np.asarray(result.U if U is None else U, float)
    rms = np.asarray(result.rms_mm, float)
    notes = []
    if agreement is not None and compared_with == "reference" and "EF" in agreement:
        rmse = float(agreement["EF"].rmse)
        if np.isfinite(rmse) and rmse > MAX_FLEXION_RMSE_DEG:
            notes.append(f"warning: {code}: flexion RMSE against the reference is "
                         f"{rmse:.1f} deg (above {MAX_FLEXION_RMSE_DEG:g} deg): implausible; "
                         + _CAUSES)
    ef = U.reshape(-1, 6)[:, 0]
    ef = ef[np.isfinite(ef)]
    share = float(np.mean(ef > MAX_HYPEREXTENSION_DEG)) if ef.size else 0.0
    if share > FRAME_SHARE:
        notes.append(f"warning: {code}: the knee hyperextends by more than "
                     f"{MAX_HYPEREXTENSION_DEG:g} deg in {100 * share:.0f}% of the solved "
                     f"frames (up to {ef.max():.0f} deg): implausible; " + _CAUSES)
    trans = np.abs(U.reshape(-1, 6)[:, 3:])
    solved = np.all(np.isfinite(trans), axis=1)
    if solved.any():
        beyond = np.any(trans[solved] > MAX_TRANSLATION_MM, axis=1)
        if beyond.mean() > FRAME_SHARE:
            notes.append(f"warning: {code}: knee translation above {MAX_TRANSLATION_MM:g} mm "
                         f"in {100 * beyond.mean():.0f}% of the solved frames (largest "
                         f"{np.max(trans[solved]):.0f} mm): implausible; " + _CAUSES)
    if np.isfinite(rms).any():
        med = float(np.nanmedian(rms))
        if med > MAX_RESIDUAL_MM:
            notes.append(f"warning: {code}: median marker RMS residual {med:.0f} mm (above "
                         f"{MAX_RESIDUAL_MM:g} mm): the model cannot follow the markers; "
                         + _CAUSES)
    return notes
