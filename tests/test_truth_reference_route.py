"""A synthetic study's truth is drawn on the reference route too (the model built from the
reference bone poses): the true kinematics carry the route's own segments."""

import numpy as np
import pytest

from solver.study.run import prepare
from solver.study.study_file import Study
from solver.synthetic.demo import make_demo


def _prepared(tmp_path, **settings):
    paths = make_demo(tmp_path, truth=True, marker_format="trc", n_cycles=1, **settings)
    study = Study.load(paths["study.json"])
    study.settings["model_building"]["route"] = "reference"
    return prepare(study)


def test_a_perfect_reference_is_the_truth_on_the_reference_route(tmp_path):
    p = _prepared(tmp_path, sta_scale=0.0, noise_mm=0.0, reference_error=[0.0, 0.0])
    assert p.route == "reference" and p.U_truth is not None
    ok = np.all(np.isfinite(p.U_reference), axis=1)
    assert ok.sum() > 10
    np.testing.assert_allclose(p.U_truth[ok], p.U_reference[ok], rtol=0, atol=1e-9)
    # No artefact: the markers are where the truth carries them.
    assert np.nanmax(p.truth["sta_rms_mm"]) < 1e-9


def test_the_reference_error_separates_the_truth_from_the_reference(tmp_path):
    p = _prepared(tmp_path, sta_scale=1.0, noise_mm=0.0, reference_error=[2.0, 2.0])
    ok = np.all(np.isfinite(p.U_reference), axis=1)
    d = np.abs(p.U_truth[ok] - p.U_reference[ok])
    assert d.max() > 0.1  # deg or mm: the reference is off the truth by its error
    assert np.nanmin(p.truth["sta_rms_mm"]) > 0.5  # and the markers slide


@pytest.mark.parametrize("route", ["static", "reference"])
def test_no_truth_setting_no_truth(tmp_path, route):
    paths = make_demo(tmp_path, truth=False, n_cycles=1)
    study = Study.load(paths["study.json"])
    study.settings["model_building"]["route"] = route
    p = prepare(study)
    assert p.truth is None and p.U_truth is None
