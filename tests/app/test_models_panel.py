"""The knee models panel, driven like a user would (pytest-qt)."""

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


@pytest.fixture
def solved_panel(qtbot, solved):
    from app.panels.models import ModelsPanel

    p = ModelsPanel(solved)
    qtbot.addWidget(p)
    p.show()
    return p


def enter(qtbot, field, text):
    field.setFocus()
    field.selectAll()
    qtbot.keyClicks(field, text)
    qtbot.keyClick(field, Qt.Key_Return)


def test_one_checkbox_per_model_with_what_it_frees_imposes_penalises(panel):
    from solver.joint_models import MODELS

    assert set(panel.checks) == set(MODELS) and len(panel.checks) == 7
    for code, check in panel.checks.items():
        assert check.text() == MODELS[code].label
        assert check.isChecked()
    dofs = {code: panel.findChild(type(panel.side_label), f"dofs_{code}").text()
            for code in MODELS}
    assert dofs["hinge"] == "EF free · AA IER LM AP PD imposed"
    assert dofs["spherical"] == "EF AA IER free · LM AP PD imposed"
    assert dofs["elastic"] == "EF free · AA IER LM AP PD penalised"
    assert dofs["none"] == "EF AA IER LM AP PD free"


def test_unchecking_a_model_removes_it(panel, state):
    panel.checks["hinge"].click()
    assert "hinge" not in state.models()
    panel.checks["hinge"].click()
    assert "hinge" in state.models()


def test_run_selected_solves_the_checked_models(qtbot, panel, state):
    for code in ("none", "spherical", "parallel", "parallel_soft", "coupling", "elastic"):
        panel.checks[code].click()
    assert state.models() == ["hinge"]
    with qtbot.waitSignal(state.sig_result, timeout=60000) as blocker:
        qtbot.mouseClick(panel.run_button, Qt.LeftButton)
    assert blocker.args == ["hinge"]
    assert panel.status_labels["hinge"].text().startswith("✓")
    assert panel.status_labels["none"].text() == ""


def test_w_field_and_slider_stay_in_sync_and_bad_text_is_refused(qtbot, panel, state):
    state.set_w(1e-6)
    assert panel.w_field.text() == "1.00e-06"
    assert panel.w_slider.value() == -600
    enter(qtbot, panel.w_field, "3e-10")
    assert state.settings["elastic"]["w"] == pytest.approx(3e-10)
    assert panel.w_slider.value() == round(100 * np.log10(3e-10))
    panel.w_slider.setValue(-500)  # a click or a key on the slider
    assert state.settings["elastic"]["w"] == pytest.approx(1e-5)
    assert panel.w_field.text() == "1.00e-05"
    for bad in ("abc", "-1e-8", "inf"):
        enter(qtbot, panel.w_field, bad)
        assert panel.w_field.property("invalid")
        assert "background" in panel.w_field.styleSheet()
        assert "Nothing was applied" in panel.w_field.toolTip()
        assert state.settings["elastic"]["w"] == pytest.approx(1e-5)
    enter(qtbot, panel.w_field, "1e-8")
    assert not panel.w_field.property("invalid")
    assert panel.w_field.styleSheet() == ""


def test_u0_fields(qtbot, panel, state):
    ef = panel.u0_fields[0]
    assert not ef.isEnabled()
    assert "current flexion" in ef.toolTip()
    assert ef.text() == "-46.59"
    assert all(f.isEnabled() for f in panel.u0_fields[1:])
    enter(qtbot, panel.u0_fields[1], "-3.5")
    assert state.U0()[1] == pytest.approx(-3.5)
    enter(qtbot, panel.u0_fields[4], "x")
    assert panel.u0_fields[4].property("invalid")
    assert state.U0()[4] == pytest.approx(3.21)
    state.undo()
    assert panel.u0_fields[1].text() == "-4.79"
    # "flexion +" shows EF negated; the stored value is unchanged.
    panel.flexion_check.click()
    assert state.flexion_positive
    assert ef.text() == "46.59"
    assert state.U0()[0] == pytest.approx(-46.59)


def test_side_and_parallel_options(panel, state):
    assert panel.side_label.text() == f"Knee side: {state.prepared.trial.side}"
    panel.scale.setValue(1.1)
    assert state.settings["parallel"]["scale"] == pytest.approx(1.1)
    panel.calibration.setCurrentIndex(panel.calibration.findData("extension"))
    assert state.settings["parallel"]["calibration"] == "extension"
    with pytest.raises(ValueError):
        state.set_parallel(scale=0.0)


def test_dragging_w_resolves_the_elastic_model_and_records_one_undo(qtbot, solved_panel,
                                                                     solved):
    s, slider = solved, solved_panel.w_slider
    first = s.runs["elastic"]
    slider.setSliderDown(True)  # the user grabs the handle
    for pos in (-780, -740, -700):
        with qtbot.waitSignal(s.sig_result, timeout=30000,
                              check_params_cb=lambda code: code == "elastic"):
            slider.setValue(pos)
        assert s.runs["elastic"].joint.w[0] == pytest.approx(10 ** (pos / 100))
        assert solved_panel.w_field.text() == f"{10 ** (pos / 100):.2e}"
    slider.setSliderDown(False)  # released: one undo step for the whole drag
    qtbot.wait(100)
    assert s.runs["elastic"] is not first
    assert not np.allclose(s.runs["elastic"].U, first.U)
    assert s.settings["elastic"]["w"] == pytest.approx(1e-7)
    s.undo()
    assert s.settings["elastic"]["w"] == pytest.approx(1e-8)
    assert slider.value() == -800
