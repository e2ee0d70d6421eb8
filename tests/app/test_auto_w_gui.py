"""The automatic w in the GUI: beside the w slider, and marked on the w sweep."""

import numpy as np
import pytest
from PySide6.QtCore import Qt

AUTO_TIMEOUT = 60000


@pytest.fixture
def models_panel(qtbot, state):
    from app.panels.models import ModelsPanel

    panel = ModelsPanel(state)
    qtbot.addWidget(panel)
    panel.show()
    return panel


def _direct(state):
    """The automatic w of the state's current S and U0, computed here on this thread."""
    from solver.study.auto_w import auto_weight
    from solver.study.run import joint_for

    p = state.prepared
    joint = joint_for(state.study, "elastic", p.model.kinematics, p.x_calibration)
    return auto_weight(p.model, joint, p.markers)


def test_label_shows_the_value_after_load_and_use_auto_sets_w_undoably(qtbot, state,
                                                                      models_panel):
    from app.state import AUTO_W

    qtbot.waitUntil(lambda: state.auto_w is not None, timeout=AUTO_TIMEOUT)
    a = state.auto_w
    assert not state.auto_w_pending and not state.runner.is_running(AUTO_W)
    label = models_panel.auto_label
    assert label.text() == f"auto: {a.w:.1e}" + ("" if a.met else "*")
    assert a.note in label.toolTip() and "marker term" in label.toolTip()
    assert a.w == pytest.approx(_direct(state).w, rel=1e-9)  # the solver's value, shown
    w_before = state.settings["elastic"]["w"]
    assert w_before != a.w and models_panel.auto_button.isEnabled()
    with qtbot.waitSignal(state.sig_settings_changed, timeout=5000,
                          check_params_cb=lambda what: what == "elastic.w"):
        qtbot.mouseClick(models_panel.auto_button, Qt.LeftButton)
    assert state.settings["elastic"]["w"] == a.w
    assert models_panel.w_field.text() == f"{a.w:.2e}"
    assert state.auto_w is a  # w is not an input of the rule: nothing recomputed
    qtbot.wait(2 * 300)
    assert not state.runner.is_running(AUTO_W) and state.auto_w is a
    state.undo()
    assert state.settings["elastic"]["w"] == w_before


def test_computed_in_a_worker_again_when_U0_changes_stale_results_dropped(qtbot, state,
                                                                           models_panel):
    from app.state import AUTO_W

    qtbot.waitUntil(lambda: state.auto_w is not None, timeout=AUTO_TIMEOUT)
    first = state.auto_w
    U0 = state.U0()
    state.set_U0(4, U0[4] + 4.0)  # AP of the neutral pose
    state.set_U0(4, U0[4] + 8.0)  # before the first edit's value arrives
    assert state.auto_w is None and models_panel.auto_label.text() == "auto: …"
    assert not models_panel.auto_button.isEnabled()
    qtbot.waitUntil(lambda: state.runner.is_running(AUTO_W), timeout=5000)  # off-thread
    assert state.auto_w is None  # nothing was computed on the GUI thread
    qtbot.waitUntil(lambda: state.auto_w is not None, timeout=AUTO_TIMEOUT)
    qtbot.wait(300)  # a stale result, if any, would arrive meanwhile
    assert state.auto_w.w != first.w
    assert state.auto_w.w == pytest.approx(_direct(state).w, rel=1e-9)  # the last U0's
    assert models_panel.auto_label.text().startswith(f"auto: {state.auto_w.w:.1e}")
    # A stiffness matrix the elastic model cannot use: no value, and why.
    state.set_stiffness_value(4, 4, -50.0)
    qtbot.waitUntil(lambda: state.auto_w is None and bool(state.auto_w_error), timeout=5000)
    assert models_panel.auto_label.text() == "auto: –"
    assert "positive definite" in models_panel.auto_label.toolTip()
    assert not models_panel.auto_button.isEnabled()
    assert state.use_auto_w() is False
    # Undo restores the SPD matrix, then the first U0: the value known for it comes back
    # without a new computation.
    state.undo()
    qtbot.waitUntil(lambda: state.auto_w is not None, timeout=AUTO_TIMEOUT)
    state.undo()
    state.undo()
    assert state.auto_w is first and not state.runner.is_running(AUTO_W)


def test_the_sweep_marks_the_auto_w_on_every_curve(qtbot, state):
    from app.panels.sensitivity import SweepPanel

    panel = SweepPanel(state)
    qtbot.addWidget(panel)
    panel.resize(1100, 800)
    panel.show()
    qtbot.waitUntil(lambda: state.auto_w is not None, timeout=AUTO_TIMEOUT)
    a = state.auto_w
    assert all(line.isVisible() for line in panel.auto_lines)  # before any sweep
    assert all(line.value() == pytest.approx(np.log10(a.w)) for line in panel.auto_lines)
    assert f"{a.w:.1e}" in panel.auto_lines[0].label.format
    assert all(p.getData()[0] is None or len(p.getData()[0]) == 0
               for p in panel.auto_points.values())
    panel.lo.setText("1e-11")
    panel.hi.setText("1e-5")
    panel.n.setValue(7)
    with qtbot.waitSignal(state.sig_analysis, timeout=60000,
                          check_params_cb=lambda name: name == "sweep"):
        qtbot.mouseClick(panel.btn_run, Qt.LeftButton)
    res = state.sweep
    assert res.w[0] < a.w < res.w[-1]
    k = int(np.searchsorted(res.w, a.w))
    curves = {"rms": res.rms_mm, "energy": res.energy_term, "marker": res.marker_term}
    curves.update({name: res.rmse(name) for name in ("EF", "AA", "IER", "LM", "AP", "PD")})
    for name, values in curves.items():
        x, y = panel.auto_points[name].getData()
        assert len(x) == 1 and x[0] == pytest.approx(np.log10(a.w))  # log axis
        if name in ("energy", "marker"):
            y = 10.0 ** y
        lo, hi = sorted(values[k - 1:k + 1])
        assert lo - 1e-12 <= y[0] <= hi + 1e-12  # on the curve, between its samples
    # The sums the objective plot draws, and the legend entry of the mark.
    assert np.allclose(10.0 ** panel.curve_marker.getData()[1], res.marker_term)
    labels = [label.text for _, label in panel.auto_legend.items]
    assert any("auto w" in t for t in labels) and panel.auto_legend.isVisible()
    assert f"Automatic w = {a.w:.3g}" in panel.status.text()
