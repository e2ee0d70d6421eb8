"""The models panel's U0 buttons: the neutral pose from the trial's calibration pose or
R2016's values, each undoable like any U0 edit, the elastic model solved again."""

import numpy as np
import pytest
from PySide6.QtCore import Qt


@pytest.fixture
def panel(qtbot, state):
    from app.panels.models import ModelsPanel

    p = ModelsPanel(state)
    qtbot.addWidget(p)
    p.show()
    return p


def _fields(panel):
    return [float(f.text()) for f in panel.u0_fields]


def test_u0_buttons_set_the_study_value_and_undo_restores_it(qtbot, panel, state):
    from solver.stiffness import r2016_neutral_pose
    from solver.study.run import neutral_pose

    s = state
    r2016 = [float(v) for v in r2016_neutral_pose()]
    assert s.settings["elastic"]["U0"] == pytest.approx(r2016)  # the demo study's
    assert panel.u0_r2016_button.isChecked() and not panel.u0_calibration_button.isChecked()
    assert "R2016's values" in panel.u0_note.text()
    # From the calibration pose: the study says "calibration", the fields show (marked)
    # what that pose gives.
    qtbot.mouseClick(panel.u0_calibration_button, Qt.LeftButton)
    assert s.settings["elastic"]["U0"] == "calibration"
    own = neutral_pose("calibration", s.prepared.model.kinematics, s.prepared.x_calibration)
    assert not np.allclose(own[1:], r2016[1:], atol=0.1)
    np.testing.assert_allclose(_fields(panel), own, atol=0.006)
    assert all(f.property("computed") for f in panel.u0_fields)
    assert "italic" in panel.u0_fields[3].styleSheet()
    assert "calibration pose" in panel.u0_fields[3].toolTip()
    assert panel.u0_calibration_button.isChecked() and not panel.u0_r2016_button.isChecked()
    # Undo gives R2016's numbers back, unmarked; redo the calibration pose.
    s.undo()
    assert s.settings["elastic"]["U0"] == pytest.approx(r2016)
    np.testing.assert_allclose(_fields(panel), r2016, atol=0.006)
    assert not any(f.property("computed") for f in panel.u0_fields)
    assert panel.u0_fields[3].styleSheet() == ""
    s.redo()
    assert s.settings["elastic"]["U0"] == "calibration"
    # A value typed in fixes all six as numbers; R2016 values then replace them.
    field = panel.u0_fields[1]
    field.setFocus()
    field.selectAll()
    qtbot.keyClicks(field, "-3.5")
    qtbot.keyClick(field, Qt.Key_Return)
    typed = s.settings["elastic"]["U0"]
    assert typed[1] == pytest.approx(-3.5) and typed[3] == pytest.approx(own[3])
    assert "by hand" in panel.u0_note.text()
    qtbot.mouseClick(panel.u0_r2016_button, Qt.LeftButton)
    assert s.settings["elastic"]["U0"] == pytest.approx(r2016)
    assert panel.u0_r2016_button.isChecked()
    s.undo()
    assert s.settings["elastic"]["U0"] == pytest.approx(typed)
    s.undo()
    assert s.settings["elastic"]["U0"] == "calibration"
    # Clicking the button of the U0 in use changes nothing and records no undo step.
    steps = len(s._undo)
    qtbot.mouseClick(panel.u0_calibration_button, Qt.LeftButton)
    assert len(s._undo) == steps and panel.u0_calibration_button.isChecked()


def test_a_u0_button_solves_the_elastic_model_again(qtbot, panel, state):
    s = state
    s.set_models(["elastic"])
    with qtbot.waitSignal(s.sig_result, timeout=120000,
                          check_params_cb=lambda code: code == "elastic"):
        s.run_models(["elastic"])
    first = s.runs["elastic"]
    with qtbot.waitSignal(s.sig_result, timeout=120000,
                          check_params_cb=lambda code: code == "elastic"):
        qtbot.mouseClick(panel.u0_calibration_button, Qt.LeftButton)
    run = s.runs["elastic"]
    assert run is not first
    np.testing.assert_allclose(run.joint.U0[0, 1:], s.U0()[1:])
    assert not np.allclose(run.joint.U0[0, 1:], first.joint.U0[0, 1:])


def test_a_bad_neutral_pose_is_refused_and_changes_nothing(state):
    before = list(state.settings["elastic"]["U0"])
    for bad in ("standing", [0.0] * 5, [0.0, 0, 0, 0, 0, float("nan")]):
        with pytest.raises(ValueError, match="U0 must be"):
            state.set_neutral_pose(bad)
    assert state.settings["elastic"]["U0"] == before and not state.can_undo()


def test_cancel_also_stops_the_automatic_w_waiting_for_edits_to_settle(qtbot, state):
    from app.state import AUTO_W, AUTO_W_DELAY_MS

    s = state
    qtbot.waitUntil(lambda: not s.runner.is_running(AUTO_W), timeout=120000)
    s.set_neutral_pose("calibration")  # new S/U0: the automatic w is due in a moment
    assert s.auto_w_pending and s._auto_timer.isActive()
    s.cancel()
    qtbot.wait(AUTO_W_DELAY_MS + 200)
    assert not s.runner.is_running(AUTO_W)  # nothing started after the cancel
    assert not s.auto_w_pending  # and the panel is not left showing "auto: …"
