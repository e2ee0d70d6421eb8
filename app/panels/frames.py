"""How many frames a prepared trial has, said the same way everywhere.

The trial panel and the status bar both use :func:`frames_text`: the trial's frames
(those solved) and, among them, the frames compared (those with a value of the
comparison: reference poses at their own rate, the lab's angles; all of them when the
models are compared with a baseline model).
"""

from __future__ import annotations

import numpy as np


def frame_counts(prepared):
    """(frames solved, frames compared) of a prepared study (``solver.study.run.prepare``).

    Parameters
    ----------
    prepared : solver.study.run.Prepared

    Returns
    -------
    tuple of int
    """
    n = len(prepared.time_solve)
    U = prepared.U_reference
    if U is None:
        return n, len(prepared.time_compare)
    return n, int(np.isfinite(np.asarray(U, float)).any(axis=1).sum())


def frames_text(prepared):
    """"169 frames (85 compared)": what the trial panel and the status bar show."""
    n, compared = frame_counts(prepared)
    return f"{n} frames ({compared} compared)"
