"""The trial panel and the 3D marker preview keep a C3D file's model outputs (angles,
forces, virtual points) apart from its markers: never in the gap table, never drawn."""

import json
from pathlib import Path

import numpy as np
import pytest
from PySide6.QtCore import QSettings


@pytest.fixture(autouse=True)
def _private_settings(tmp_path):
    for fmt in (QSettings.NativeFormat, QSettings.IniFormat):
        QSettings.setPath(fmt, QSettings.UserScope, str(tmp_path / "user_settings"))


OUTPUT_LABELS = {"angles": ("RKneeAngles", "LKneeAngles"), "forces": ("RKneeForce",),
                 "virtual": ("PELO", "PELA", "PELL", "PELP", "RKJC")}


@pytest.fixture
def study_with_outputs(tmp_path, demo_path):
    """The demo study with its dynamic trial re-written with Vicon-style model outputs."""
    from solver.trials.c3d import read_c3d, write_c3d

    demo_dir = Path(demo_path).parent
    demo = read_c3d(demo_dir / "dynamic.c3d")
    f = demo.n_frames
    ramp = np.linspace(0.0, 1.0, f)[:, None] * np.ones(3)
    outputs = {"angles": {lab: 40.0 * ramp for lab in OUTPUT_LABELS["angles"]},
               "forces": {"RKneeForce": 700.0 * ramp},
               "virtual": {lab: demo.points[:, 0] + 0.01 * k
                           for k, lab in enumerate(OUTPUT_LABELS["virtual"])}}
    trial = tmp_path / "with_outputs.c3d"
    write_c3d(trial, demo.labels, demo.points, demo.rate, first_frame=demo.first_frame,
              events=demo.events, outputs=outputs, processing={"RKneeWidth": 101.0,
                                                               "Bodymass": 70.5})
    settings = json.loads((demo_dir / "study.json").read_text())
    for key in ("static", "reference", "static_reference", "marker_set"):
        settings[key] = str(demo_dir / settings[key])
    settings["trial"] = str(trial)
    path = tmp_path / "study.json"
    path.write_text(json.dumps(settings))
    return path, demo


def test_panel_lists_outputs_apart_and_never_in_the_gap_table(qtbot, tmp_path,
                                                              study_with_outputs):
    from app.panels.trial import TrialPanel
    from app.recent import RecentFiles
    from app.state import StudyState

    path, demo = study_with_outputs
    s = StudyState()
    with qtbot.waitSignal(s.sig_study_loaded, timeout=60000):
        s.load_path(str(path))
    try:
        panel = TrialPanel(s, recent=RecentFiles(QSettings(str(tmp_path / "r.ini"),
                                                           QSettings.IniFormat)))
        qtbot.addWidget(panel)
        panel.show()
        trial = s.prepared.trial
        assert trial.labels == demo.labels  # the ten markers, and nothing else
        gap_rows = {panel.gap_table.item(r, 0).text()
                    for r in range(panel.gap_table.rowCount())}
        assert gap_rows == set(demo.labels)
        every_output = {lab for labs in OUTPUT_LABELS.values() for lab in labs}
        assert not gap_rows & every_output
        # The outputs: listed apart, collapsed until asked for.
        t = panel.outputs_table
        listed = {(t.item(r, 0).text(), t.item(r, 1).text(), t.item(r, 2).text())
                  for r in range(t.rowCount())}
        assert listed == ({(lab, "angles", "deg") for lab in OUTPUT_LABELS["angles"]}
                          | {("RKneeForce", "forces", "N")}
                          | {(lab, "virtual", "m") for lab in OUTPUT_LABELS["virtual"]})
        assert {int(t.item(r, 3).text()) for r in range(t.rowCount())} == {demo.n_frames}
        assert [t.item(r, 0).text() for r in range(3)] == ["RKneeAngles", "LKneeAngles",
                                                           "RKneeForce"]  # file order
        assert t.isHidden() and panel.outputs_toggle.isEnabled()
        panel.outputs_toggle.setChecked(True)
        assert not t.isHidden()
        assert panel.info["outputs"].text() == "2 angles, 1 forces, 5 virtual"
        assert "2 angles, 1 forces, 5 virtual" in panel.outputs_summary.text()
        assert panel.info["lab_angles"].text().startswith("RKneeAngles (right), LKneeAngles "
                                                          "(left)")
        assert "RKneeWidth 101" in panel.info["subject"].text()
        assert "Bodymass 70.5" in panel.info["subject"].text()
    finally:
        s.cancel()
        s.runner.wait(5000)


def test_marker_preview_draws_the_markers_only(qtbot, study_with_outputs):
    from app.dialogs.marker_preview3d import MarkerPreview3D
    from app.dialogs.marker_set_dialog import preview_frame
    from solver.trials.load import load_trial

    path, demo = study_with_outputs
    trial = load_trial(json.loads(path.read_text())["trial"])
    assert set(trial.outputs) == set(OUTPUT_LABELS)
    # What the marker-set dialog gives its 3D preview: one frame of the trial's markers.
    p3 = MarkerPreview3D()
    qtbot.addWidget(p3)
    try:
        p3.set_points(trial.markers[preview_frame(trial.markers)], trial.labels)
        p3.update_colours({}, {})
        assert p3.drawn_labels() == list(demo.labels)
        assert p3._pts.GetNumberOfPoints() == len(demo.labels)
    finally:
        p3.shutdown()
