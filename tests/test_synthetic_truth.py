"""Synthetic trials whose truth is visible (issue 15 part A), solver side.

- the synthetic-trial dialog's promise, through the dialog's route (make_demo ->
  Study.load -> prepare -> run_study): STA 0, noise 0, reference error 0 and the
  matching model recover the truth on every DoF;
- the truth file make_demo writes, the study's "truth" setting and Prepared.U_truth;
- the study's name describes its settings.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from solver.study.run import prepare, run_study
from solver.study.study_file import Study
from solver.synthetic.demo import (
    DEMO_SETTINGS,
    TRUTH_FILE,
    make_demo,
    marker_format,
    study_name,
)
from solver.synthetic.generator import KNEE_MODELS, generate_trial
from solver.trials.trial import interpolate_to

#: The dialog's promise (deg and mm), met with full-precision TRC marker files.
PROMISE = 1e-6
#: The C3D files hold 32-bit floats (~3e-5 mm at 1 m): measured RMSE 3e-6 to 1.4e-5
#: deg/mm on the exact trials (the reference error alone gave 0.9 deg / 0.74 mm).
C3D_PRECISION = 1e-4
#: The model solved for each truth ("none": realistic knee, only the unconstrained model).
MATCHING = {"none": "none", "spherical": "spherical", "hinge": "hinge",
            "coupling": "coupling", "parallel": "parallel", "elastic": "elastic"}
EXACT = dict(sta_scale=0.0, noise_mm=0.0, reference_error=(0.0, 0.0), n_cycles=1)


def _exact_rmse(folder, knee, fmt, code=None):
    paths = make_demo(folder, truth=True, marker_format=fmt, knee_model=knee, **EXACT)
    study = Study.load(paths["study.json"])
    p = prepare(study)
    code = code or MATCHING[knee]
    res = run_study(study, models=[code], prepared=p)
    # The comparison is the truth itself: a perfect reference.
    np.testing.assert_allclose(p.U_reference, p.U_truth, atol=1e-9)
    return np.array([a.rmse for a in res.runs[code].agreement.values()])


@pytest.mark.parametrize("knee", KNEE_MODELS)
def test_exact_trial_is_recovered_by_the_matching_model(tmp_path, knee):
    # The dialog's route: its marker format for STA 0 and noise 0 (full-precision TRC).
    fmt = marker_format({"sta_scale": 0.0, "noise_mm": 0.0})
    assert fmt == "trc" and marker_format({"sta_scale": 0.0}) == "c3d"
    rmse = _exact_rmse(tmp_path / "s", knee, fmt)
    assert np.all(rmse <= PROMISE), (knee, rmse)
    # The dialog also says None (no constraint) recovers every truth.
    rmse = _exact_rmse(tmp_path / "n", knee, fmt, code="none")
    assert np.all(rmse <= PROMISE), (knee, "none", rmse)


def test_c3d_float_precision_alone_breaks_the_promise(tmp_path):
    # Why the exact trials are not written as C3D: 32-bit floats, ~1e-5 deg/mm.
    rmse = _exact_rmse(tmp_path / "s", "hinge", "c3d")
    assert PROMISE < rmse.max() <= C3D_PRECISION


def test_trc_files_are_written_instead_of_c3d(tmp_path):
    paths = make_demo(tmp_path / "s", marker_format="trc", **EXACT)
    assert "dynamic.trc" in paths and "dynamic.c3d" not in paths
    assert not (tmp_path / "s" / "dynamic.c3d").exists()
    doc = json.loads(paths["study.json"].read_text())
    assert (doc["trial"], doc["static"]) == ("dynamic.trc", "static.trc")
    with pytest.raises(ValueError, match="marker_format"):
        make_demo(tmp_path / "t", marker_format="mat")


def test_hinge_truth_was_missed_because_of_the_reference_error(tmp_path):
    # The dialog's old comparison: the same trial with the fluoroscopy-like reference.
    paths = make_demo(tmp_path / "s", knee_model="hinge", sta_scale=0.0, noise_mm=0.0,
                      n_cycles=1)
    study = Study.load(paths["study.json"])
    res = run_study(study, models=["hinge"])
    rmse = np.array([a.rmse for a in res.runs["hinge"].agreement.values()])
    assert rmse.max() > 0.1  # tenths of a degree / mm: the reference's error, not MKO's


def test_truth_file_and_prepared_truth(tmp_path):
    # Noise 0: the model's segments (from the static markers) are the true ones.
    gt_settings = {**DEMO_SETTINGS, "knee_model": "none", "n_cycles": 1, "noise_mm": 0.0}
    paths = make_demo(tmp_path / "s", truth=True, knee_model="none", n_cycles=1,
                      noise_mm=0.0)
    assert TRUTH_FILE in paths and paths[TRUTH_FILE].is_file()
    doc = json.loads(paths["study.json"].read_text())
    assert doc["truth"] == TRUTH_FILE
    p = prepare(Study.load(paths["study.json"]))
    gt = generate_trial(**gt_settings)
    # The truth at the marker times is the generator's, to the CSV's repr precision.
    np.testing.assert_allclose(p.truth["time"], gt.trial.time, atol=1e-12)
    np.testing.assert_allclose(p.truth["U"], gt.U_true, atol=C3D_PRECISION)
    np.testing.assert_allclose(p.truth["x"], gt.x_true, atol=1e-7)  # m
    # At the comparison times (the 30 Hz reference): the truth before the reference error.
    np.testing.assert_allclose(p.U_truth, gt.U_reference_true, atol=C3D_PRECISION)
    assert np.abs(p.U_reference - p.U_truth).max() > 0.1  # the reference has its error


def test_bundled_settings_write_no_truth_and_keep_the_demo_name(tmp_path):
    paths = make_demo(tmp_path / "s", n_cycles=DEMO_SETTINGS["n_cycles"])
    assert TRUTH_FILE not in paths and not (tmp_path / "s" / TRUTH_FILE).exists()
    doc = json.loads(paths["study.json"].read_text())
    assert "truth" not in doc and doc["name"] == "Synthetic stair ascent demo (seed 2016)"
    assert prepare(Study.load(paths["study.json"])).truth is None


def test_study_name_describes_the_settings():
    name = study_name({**DEMO_SETTINGS, "knee_model": "hinge", "noise_mm": 0.0,
                       "reference_error": (0.0, 0.0)})
    assert name.startswith("Synthetic stair ascent, hinge truth, STA 1.0, noise 0 mm, "
                           "ref. error 0")
    assert "0.5 mm / 0.6 deg" in study_name({**DEMO_SETTINGS, "sta_scale": 2.0})


def test_a_truth_file_of_an_earlier_run_may_be_replaced(tmp_path):
    out = tmp_path / "s"
    make_demo(out, truth=True, **EXACT)
    make_demo(out, **EXACT)  # no truth this time: the old truth file stays KneeMKO's
    make_demo(out, truth=True, **EXACT)
    (out / TRUTH_FILE).write_text("mine")
    from solver.trials.trial import TrialError

    with pytest.raises(TrialError, match=TRUTH_FILE):
        make_demo(out, truth=True, **EXACT)


def test_truth_interpolates_to_the_comparison_times(tmp_path):
    paths = make_demo(tmp_path / "s", truth=True, **EXACT)
    p = prepare(Study.load(paths["study.json"]))
    np.testing.assert_allclose(
        p.U_truth, interpolate_to(p.truth["time"], p.truth["U"], p.time_compare), atol=0)


def test_markers_without_sta_and_their_amplitude(tmp_path):
    from solver.synthetic.generator import _global_markers

    settings = dict(knee_model="none", n_cycles=1, noise_mm=0.0)
    paths = make_demo(tmp_path / "s", truth=True, marker_format="trc", **settings)
    p = prepare(Study.load(paths["study.json"]))
    gt = generate_trial(**{**DEMO_SETTINGS, **settings})
    labels = list(p.model.marker_names)
    clean = _global_markers(gt.kinematics, gt.x_true, gt.subject, labels)
    np.testing.assert_allclose(p.truth["markers"], clean, atol=1e-9)
    # With no noise, measured minus clean is the generator's artefact.
    cols = [list(gt.trial.labels).index(k) for k in labels]
    sta = gt.sta[:, cols]
    expected = 1000.0 * np.sqrt(np.mean(np.sum(sta**2, axis=-1), axis=0))
    np.testing.assert_allclose(p.truth["sta_rms_mm"], expected, rtol=1e-6)
    assert expected.min() > 1.0  # mm: a real artefact on every marker


def test_a_bad_truth_markers_file_is_one_message(tmp_path):
    from solver.synthetic.demo import TRUTH_MARKERS_FILE
    from solver.trials.trial import TrialError

    paths = make_demo(tmp_path / "s", truth=True, **EXACT)
    f = paths[TRUTH_MARKERS_FILE]
    doc = json.loads(f.read_text())
    first = next(iter(doc["markers"]))
    doc["markers"][first]["local"] = [1.0, "x", 2.0]
    f.write_text(json.dumps(doc))
    with pytest.raises(TrialError) as err:
        prepare(Study.load(paths["study.json"]))
    assert err.value.field == f"markers.{first}.local" and TRUTH_MARKERS_FILE in str(err.value)
