"""The pooled view of a multi-trial study: every trial's scored points of a group in one
Bland-Altman grid (issue 13).

A group is what :func:`solver.study.multi_trial.pooled_statistics` pools (all trials, a
task, a subject). Its statistics are that function's, unchanged; its points are that
function's inputs: for each trial that scored the model, the comparison frames it scored
(``MultiTrialResults.scores``: the common frames) where both sides are finite, the
difference estimate - comparison (rotations wrapped to (-180, 180] deg, as the statistics
wrap them) against the comparison value. Each point keeps which trial and which of its
comparison frames it is, so that a hovered or clicked point can name and show them.
No Qt here: the grid and the trial list use it.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from solver.kinematics import DOF_NAMES
from solver.study.bland_altman import ROTATIONS, wrap_degrees
from solver.study.multi_trial import pooled_statistics

#: The groupings a pooled view can use (``pooled_statistics``' ``by``).
GROUPINGS = (None, "task", "subject")


@dataclass
class PooledCell:
    """One model x DoF of a pooled view: the points and the statistics.

    ``x``: the comparison value; ``y``: estimate - comparison (wrapped for rotations);
    ``trial``: index into :attr:`PooledView.trials` of each point; ``frame``: that
    trial's comparison frame; ``values``: the Agreement dict of ``pooled_statistics``.
    """

    x: np.ndarray
    y: np.ndarray
    trial: np.ndarray
    frame: np.ndarray
    values: dict


@dataclass
class PooledView:
    """What the Bland-Altman grid shows for a pooled group (:func:`pooled_view`)."""

    by: str | None
    group: str
    title: str
    trials: list
    compared_with: list
    codes: list
    dof_status: dict = field(default_factory=dict)  # code -> per-DoF status
    cells: dict = field(default_factory=dict)  # (code, dof) -> PooledCell

    def point(self, code, dof, i):
        """(trial name, comparison frame) of point ``i`` of cell (code, dof)."""
        c = self.cells[(code, dof)]
        return self.trials[int(c.trial[i])], int(c.frame[i])


def group_title(by, group):
    """A pooled group's name as the list and the grid show it."""
    if by is None:
        return "Pooled (all trials)"
    return f"Pooled: {by} {group}"


def groups(results):
    """(by, group) of every pooled group of ``results``, "all" first, then by task and by
    subject (a grouping only when some trial has that label)."""
    out = []
    for by in GROUPINGS:
        if by is not None and not any(results.labels[n].get(by) for n in results.scores):
            continue
        out += [(by, g) for g in pooled_statistics(results, by)]
    return out


def _cat(parts, dtype):
    return np.concatenate(parts).astype(dtype) if parts else np.zeros(0, dtype)


def pooled_view(results, by=None, group="all", order=None):
    """The pooled points and statistics of one group of a multi-trial study.

    Parameters
    ----------
    results : solver.study.multi_trial.MultiTrialResults
    by : {None, "task", "subject"}
    group : str
        "all" for ``by=None``, else a label value (or "unlabelled").
    order : sequence of str, optional
        Model codes in display order (default: as the results list them).

    Returns
    -------
    PooledView

    Raises
    ------
    KeyError
        When ``results`` have no such group (no trial of it completed).
    """
    g = pooled_statistics(results, by)[group]
    stats = g["statistics"]
    codes = [c for c in (order or stats) if c in stats]
    view = PooledView(by, group, group_title(by, group), list(g["trials"]),
                      list(g["compared_with"]), codes)
    for code in codes:
        have = [(i, results.scores[n][code]) for i, n in enumerate(view.trials)
                if code in results.scores[n]]
        view.dof_status[code] = next(
            (tuple(results.trials[view.trials[i]].runs[code].dof_status or ())
             for i, _ in have), ())
        for k, dof in enumerate(DOF_NAMES):
            xs, ys, ts, fs = [], [], [], []
            for i, (est, ref, mask) in have:
                e, r = np.asarray(est, float)[:, k], np.asarray(ref, float)[:, k]
                # agreement()'s frames: scored, and finite on both sides.
                ok = np.isfinite(e) & np.isfinite(r) & np.asarray(mask, bool)
                d = e[ok] - r[ok]
                ys.append(wrap_degrees(d) if dof in ROTATIONS else d)
                xs.append(r[ok])
                fs.append(np.flatnonzero(ok))
                ts.append(np.full(int(ok.sum()), i))
            view.cells[(code, dof)] = PooledCell(_cat(xs, float), _cat(ys, float),
                                                 _cat(ts, int), _cat(fs, int), stats[code][dof])
    return view
