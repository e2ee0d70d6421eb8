"""Per-trial progress of a multi-trial run (issue 13): every planned task of a trial
(preparation, models, sensitivity slices) counts, weighted by its expected cost, so a
trial's fraction rises through its sensitivity slices and is 1.0 exactly when assembled."""

from __future__ import annotations

import numpy as np
import pytest

from solver.study.multi_trial import chunk_bounds, from_files, run_many

ISB = ["dataSample_NTU_walking", "dataSample_OTTAWA_walking"]
MODELS = ["none", "elastic"]
RUNS = 150


def _entries(files):
    es = from_files(files)
    for e in es:
        e.study.settings["sensitivity"].update(enabled=True, runs=RUNS)
    return es


def _record(files, workers, extra=()):
    per_trial, overall = {}, []
    res = run_many(_entries(files) + list(extra), models=MODELS, workers=workers,
                   progress=lambda f, m: overall.append(f),
                   trial_progress=lambda n, f, m: per_trial.setdefault(n, []).append((f, m)))
    return res, per_trial, overall


def _check_trial(name, reports, frames):
    fractions = [f for f, _ in reports]
    assert all(0.0 <= f <= 1.0 for f in fractions)
    assert all(a <= b for a, b in zip(fractions, fractions[1:])), f"{name} went back"
    # 1.0 once, last, when the trial's results are assembled ("done").
    assert fractions[-1] == 1.0 and reports[-1][1] == f"{name}: done"
    assert max(fractions[:-1]) < 1.0
    slices = [f for f, m in reports if "sensitivity runs" in m]
    assert len(chunk_bounds(RUNS, frames)) >= 2
    assert len(set(slices)) > 1, f"{name}: one value while its sensitivity slices ran"
    # Weighted by cost: a slice of ~75 runs moves the bar more than a whole model task
    # (gains between the reports of tasks done, "NAME: TASK"; in this process the
    # solver's own reports inside a task, "NAME: TASK: ...", come between them).
    done = [(f, m.removeprefix(f"{name}: ")) for f, m in reports]
    done = [(f, task) for f, task in done if ": " not in task]
    gain = {}
    for (a, _), (b, task) in zip(done, done[1:]):
        gain.setdefault("slice" if task.startswith("sensitivity runs") else task, []).append(
            b - a)
    assert min(gain["slice"]) > gain["none"][0] > 0.0


@pytest.mark.parametrize("workers", [2, 1])
def test_each_trial_rises_steadily_to_one_when_assembled(shared_data, workers):
    files = [str(shared_data / "isb_sta" / f"{s}.mat") for s in ISB]
    res, per_trial, overall = _record(files, workers)
    assert not res.errors and set(per_trial) == set(res.trials) == {
        e.name for e in _entries(files)}
    for name, reports in per_trial.items():
        frames = len(res.trials[name].time_solve)
        if workers == 2:
            # On a cluster: one report per task done (no progress inside a task).
            done = [m for _, m in reports if "sensitivity runs" in m]
            assert len(done) == len(chunk_bounds(RUNS, frames))
        _check_trial(name, reports, frames)
    # The study's fraction: the mean of its trials', never back, 1.0 at the end.
    assert all(a <= b for a, b in zip(overall, overall[1:]))
    assert overall[-1] == 1.0 and np.mean([r[-1][0] for r in per_trial.values()]) == 1.0


def test_a_failed_trial_ends_at_one_with_its_message(shared_data, tmp_path):
    bad = tmp_path / "broken.mat"
    bad.write_bytes(b"MATLAB 5.0 MAT-file, not really" + bytes(200))
    files = [str(shared_data / "isb_sta" / f"{ISB[0]}.mat")]
    extra = from_files([str(bad)])
    res, per_trial, overall = _record(files, 1, extra)
    assert list(res.errors) == ["broken"] and len(res.trials) == 1
    assert per_trial["broken"] == [(1.0, res.errors["broken"])]
    assert all(a <= b for a, b in zip(overall, overall[1:])) and overall[-1] == 1.0
