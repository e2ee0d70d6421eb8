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

A second, clinical level: results a clinician would question although they may be a
real knee's (a separate "questionable" warning): hyperextension above
:data:`QUESTIONABLE_HYPEREXTENSION_DEG` in more than :data:`FRAME_SHARE` of the solved
frames (a normal knee hyperextends 5-10 deg; genu recurvatum beyond 15-20 deg is rare),
often a calibration pose that was not at extension or a misplaced knee centre.
"""

from __future__ import annotations

import numpy as np

MAX_FLEXION_RMSE_DEG = 30.0
MAX_HYPEREXTENSION_DEG = 30.0
QUESTIONABLE_HYPEREXTENSION_DEG = 20.0
MAX_TRANSLATION_MM = 50.0
MAX_RESIDUAL_MM = 50.0
#: Share of frames beyond the translation bound before it is reported (a few outlier
#: frames near gaps are not a finding).
FRAME_SHARE = 0.05
_CAUSES = ("check that the thigh and shank markers are not swapped, that the marker set "
           "matches the file and that the static trial is of the same session")


def implausibility_notes(code, result, U=None, agreement=None, compared_with="reference"):
    """The warning on one model's run: empty when its results are plausible, else one
    note listing every bound exceeded.

    Parameters
    ----------
    code : str
        The knee model, named in the note.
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
        ``[]`` or ``["warning: <code>: implausible results (...): check ..."]``.
    """
    U = np.asarray(result.U if U is None else U, float).reshape(-1, 6)
    rms = np.asarray(result.rms_mm, float)
    found = []
    if agreement is not None and compared_with == "reference" and "EF" in agreement:
        rmse = float(agreement["EF"].rmse)
        if np.isfinite(rmse) and rmse > MAX_FLEXION_RMSE_DEG:
            found.append(f"flexion RMSE against the reference {rmse:.1f} deg, above "
                         f"{MAX_FLEXION_RMSE_DEG:g} deg")
    ef = U[np.isfinite(U[:, 0]), 0]
    share = float(np.mean(ef > MAX_HYPEREXTENSION_DEG)) if ef.size else 0.0
    if share > FRAME_SHARE:
        found.append(f"the knee hyperextends by more than {MAX_HYPEREXTENSION_DEG:g} deg in "
                     f"{100 * share:.0f}% of the solved frames, up to {ef.max():.0f} deg")
    trans = np.abs(U[:, 3:])
    trans = trans[np.all(np.isfinite(trans), axis=1)]
    share = float(np.mean(np.any(trans > MAX_TRANSLATION_MM, axis=1))) if len(trans) else 0.0
    if share > FRAME_SHARE:
        found.append(f"knee translation above {MAX_TRANSLATION_MM:g} mm in {100 * share:.0f}% "
                     f"of the solved frames, up to {trans.max():.0f} mm")
    if np.isfinite(rms).any():
        med = float(np.nanmedian(rms))
        if med > MAX_RESIDUAL_MM:
            found.append(f"median marker RMS residual {med:.0f} mm, above "
                         f"{MAX_RESIDUAL_MM:g} mm: the model cannot follow the markers")
    out = [f"warning: {code}: implausible results ({'; '.join(found)}): {_CAUSES}"] \
        if found else []
    q = float(np.mean(ef > QUESTIONABLE_HYPEREXTENSION_DEG)) if ef.size else 0.0
    if q > FRAME_SHARE and not any("hyperextends" in f for f in found):
        out.append(f"warning: {code}: questionable results: the knee hyperextends by more "
                   f"than {QUESTIONABLE_HYPEREXTENSION_DEG:g} deg in {100 * q:.0f}% of the "
                   f"solved frames, up to {ef.max():.0f} deg (a knee rarely exceeds 10-15): "
                   "check that the calibration pose is at extension and where the knee "
                   "centre was placed")
    return out
