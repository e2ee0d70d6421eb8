"""A synthetic trial's truth in the window (issue 15 part A): the curves' dashed green
truth line, the scene's ghost bones at the true poses, and the dialog's settings."""

import numpy as np
import pytest

from solver.synthetic.demo import DEMO_SETTINGS, TRUTH_FILE, make_demo
from solver.synthetic.generator import generate_trial

#: STA on (the truth differs from the markers' fit), no noise (the model's segments are
#: the true ones, so its frames are the generator's bone frames to the C3D's precision).
SETTINGS = dict(knee_model="hinge", noise_mm=0.0, n_cycles=1)


@pytest.fixture
def truth_state(qtbot, tmp_path):
    from app.state import StudyState

    paths = make_demo(tmp_path / "synthetic", truth=True, **SETTINGS)
    s = StudyState()
    with qtbot.waitSignal(s.sig_study_loaded, timeout=60000):
        s.load_path(str(paths["study.json"]))
    yield s
    s.cancel()
    s.runner.wait(5000)


@pytest.fixture
def gt():
    return generate_trial(**{**DEMO_SETTINGS, **SETTINGS})


def test_curves_draw_the_truth_beside_the_reference(qtbot, truth_state, gt):
    from app.panels.curves import TRUTH_COLOUR, KinematicsCurves

    panel = KinematicsCurves(truth_state)
    qtbot.addWidget(panel)
    panel.reset()
    assert panel.legend_names()[:2] == ["reference", "truth"]
    assert "Truth (synthetic)" in panel.legend_entries() and TRUTH_COLOUR in panel.legend.text()
    t, U = panel.curve_data("truth")
    p = truth_state.prepared
    np.testing.assert_allclose(t, p.time_compare)
    # The generator's own truth at the comparison (reference) times, as displayed.
    np.testing.assert_allclose(U, truth_state.display_U(gt.U_reference_true), atol=1e-4)
    _, U_ref = panel.curve_data("reference")
    assert np.nanmax(np.abs(U_ref - U)) > 0.1  # the reference keeps its error
    pen = panel.curves["truth"][0].opts["pen"]
    from PySide6.QtCore import Qt

    assert pen.style() == Qt.DashLine and pen.color().name() == TRUTH_COLOUR
    panel.clear_results()  # the truth is not a model's result
    assert "truth" in panel.curves


def _matrix(actor):
    m = actor.GetUserMatrix()
    return np.array([[m.GetElement(i, j) for j in range(4)] for i in range(4)])


def test_scene_ghost_bones_sit_at_the_true_poses(qtbot, truth_state, gt):
    from app.panels.scene3d import GHOST_OPACITY, Scene3D

    scene = Scene3D(truth_state)
    qtbot.addWidget(scene)
    scene.resize(300, 200)
    scene.show()
    try:
        p = truth_state.prepared
        for i in (0, len(p.time_compare) // 2, len(p.time_compare) - 1):
            truth_state.set_time(i)
            k = int(np.argmin(np.abs(gt.trial.time - p.time_compare[i])))
            for seg, bone in (("femur", "thigh"), ("tibia", "shank")):
                actor = scene.actors[f"ghost_{seg}"]
                assert actor.GetVisibility()
                assert actor.GetProperty().GetOpacity() == pytest.approx(GHOST_OPACITY)
                M = _matrix(actor)
                np.testing.assert_allclose(M[:3, :3], gt.true_poses.rotation[bone][k],
                                           atol=1e-5)
                np.testing.assert_allclose(M[:3, 3], gt.true_poses.origin[bone][k], atol=1e-7)
        assert "true bones" in scene.legend.text()
    finally:
        scene.shutdown()


def _line_points(actor):
    pts = actor.GetMapper().GetInput().GetPoints()
    return np.array([pts.GetPoint(i) for i in range(pts.GetNumberOfPoints())])


def test_scene_draws_each_markers_artefact(qtbot, truth_state, gt):
    from app.panels.scene3d import Scene3D
    from solver.synthetic.generator import _global_markers

    scene = Scene3D(truth_state)
    qtbot.addWidget(scene)
    scene.resize(300, 200)
    scene.show()
    try:
        p = truth_state.prepared
        labels = list(p.model.marker_names)
        clean = _global_markers(gt.kinematics, gt.x_true, gt.subject, labels)
        i = len(p.time_compare) // 3
        truth_state.set_time(i)
        k = int(np.argmin(np.abs(gt.trial.time - p.time_compare[i])))
        pts = _line_points(scene.actors["sta_vectors"])
        assert scene.actors["sta_vectors"].GetVisibility()
        # Each vector goes from where the marker would be without STA to the measured one.
        np.testing.assert_allclose(pts[0::2], clean[k], atol=1e-7)
        np.testing.assert_allclose(pts[1::2], p.markers[k], atol=1e-7)
        cols = [list(gt.trial.labels).index(n) for n in labels]
        length = np.linalg.norm(pts[1::2] - pts[0::2], axis=1)
        np.testing.assert_allclose(length, np.linalg.norm(gt.sta[k, cols], axis=1), atol=1e-6)
        assert scene.actors["markers_no_sta"].GetVisibility()
    finally:
        scene.shutdown()


def test_no_truth_no_ghosts(qtbot, state):
    from app.panels.curves import KinematicsCurves
    from app.panels.scene3d import Scene3D

    scene = Scene3D(state)
    qtbot.addWidget(scene)
    try:
        assert not any(n.startswith("ghost_") for n in scene.actors)
    finally:
        scene.shutdown()
    panel = KinematicsCurves(state)
    qtbot.addWidget(panel)
    panel.reset()
    assert "truth" not in panel.curves


def test_dialog_reference_error_and_promise(qtbot):
    from app.dialogs.synthetic_dialog import SyntheticTrialDialog
    from app.state import StudyState

    s = StudyState()
    dlg = SyntheticTrialDialog(s)
    qtbot.addWidget(dlg)
    assert dlg.overrides()["reference_error"] == DEMO_SETTINGS["reference_error"]
    dlg.knee.setCurrentIndex(dlg.knee.findData("hinge"))
    assert "no model is exact" in dlg.knee_note.text()
    dlg.set_sta_scale(0)
    dlg.noise.setValue(0)
    dlg.ref_mm.setValue(0)
    dlg.ref_deg.setValue(0)
    assert dlg.exact() and dlg.overrides()["reference_error"] == (0.0, 0.0)
    text = dlg.knee_note.text()
    assert "recovers the truth" in text and "no model is exact" not in text
    dlg.knee.setCurrentIndex(dlg.knee.findData("elastic"))
    assert "U0" in dlg.knee_note.text()


def test_dialog_writes_the_truth_and_names_the_study(qtbot, tmp_path, monkeypatch):
    from app.dialogs import synthetic_dialog
    from app.state import StudyState

    monkeypatch.setattr(synthetic_dialog, "session_dir", lambda: str(tmp_path / "gen"))
    s = StudyState()
    dlg = synthetic_dialog.SyntheticTrialDialog(s)
    qtbot.addWidget(dlg)
    dlg.run_after.setChecked(False)
    dlg.knee.setCurrentIndex(dlg.knee.findData("hinge"))
    dlg.set_sta_scale(0)
    dlg.noise.setValue(0)
    dlg.ref_mm.setValue(0)
    dlg.ref_deg.setValue(0)
    with qtbot.waitSignal(s.sig_study_loaded, timeout=60000):
        dlg.generate(n_cycles=1)
    assert (tmp_path / "gen" / TRUTH_FILE).is_file()
    assert s.prepared.U_truth is not None
    assert s.settings["name"].startswith(
        "Synthetic stair ascent, hinge truth, STA 0.0, noise 0 mm, ref. error 0")
    np.testing.assert_allclose(s.prepared.U_reference, s.prepared.U_truth, atol=1e-9)
    assert s.prepared.trial.provenance.file.endswith("dynamic.trc")
    with qtbot.waitSignal(s.sig_result, timeout=60000):
        s.run_models(["hinge"])
    rmse = [a.rmse for a in s.runs["hinge"].agreement.values()]
    assert max(rmse) <= 1e-6, rmse  # the dialog's promise, in the window
    # STA 0: the summary lists every marker's amplitude, all 0.0 mm.
    assert "STA amplitude per marker" in dlg.status.text()
    assert "TH1 0.0" in dlg.status.text()
    s.cancel()
    s.runner.wait(5000)
