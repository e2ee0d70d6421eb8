"""The sensitivity and w-sweep panels, driven like a user would (pytest-qt, offscreen)."""

import time

import numpy as np
import pytest
from PySide6.QtCore import QPointF, Qt


def _fake_click(qtbot, view, plot, x, y):
    """Left click on a pyqtgraph plot at view coordinates (x, y)."""
    scene_pos = plot.vb.mapViewToScene(QPointF(x, y))
    qtbot.mouseClick(view.viewport(), Qt.LeftButton, pos=view.mapFromScene(scene_pos))


def _data(curve):
    x, y = curve.getData()
    return (np.zeros(0), np.zeros(0)) if x is None else (np.asarray(x), np.asarray(y))


@pytest.fixture
def sensitivity_panel(qtbot, state):
    from app.panels.sensitivity import SensitivityPanel

    panel = SensitivityPanel(state)
    qtbot.addWidget(panel)
    panel.resize(1100, 900)
    panel.show()
    return panel


@pytest.fixture
def sweep_panel(qtbot, state):
    from app.panels.sensitivity import SweepPanel

    panel = SweepPanel(state)
    qtbot.addWidget(panel)
    panel.resize(1100, 800)
    panel.show()
    qtbot.waitExposed(panel)
    return panel


def test_panels_are_the_window_tabs(window):
    from app.panels.sensitivity import SensitivityPanel, SweepPanel

    # Each tab holds its panel in a scroll area.
    titles = {window.tabs.tabText(i): window.tabs.widget(i).widget()
              for i in range(window.tabs.count())}
    assert isinstance(titles["Sensitivity"], SensitivityPanel)
    assert isinstance(titles["w sweep"], SweepPanel)


def test_defaults_shown(sensitivity_panel, sweep_panel):
    p = sensitivity_panel
    assert p.runs.value() == 511
    assert p.spread.value() == pytest.approx(50.0)
    assert "5000%" in p.spread_note.text() and "50 × |nominal|" in p.spread_note.text()
    assert "1.4 deg" in p.note.text() and "4.2 mm" in p.note.text()
    assert p.coef.count() == 15
    s = sweep_panel
    assert s.values() == (pytest.approx(1e-11), pytest.approx(1e-5), 13)


def test_small_sensitivity_fills_the_corridors(qtbot, state, sensitivity_panel):
    from solver.kinematics import DOF_NAMES
    from solver.study.sensitivity import COEFFICIENT_NAMES

    p = sensitivity_panel
    state.settings["sensitivity"]["candidates"] = 5000
    p.runs.setValue(20)
    p.seed.setValue(3)
    progress = []
    state.sig_progress.connect(lambda name, f, m: name == "sensitivity" and progress.append(f))
    with qtbot.waitSignal(state.sig_analysis, timeout=60000,
                          check_params_cb=lambda name: name == "sensitivity"):
        qtbot.mouseClick(p.btn_run, Qt.LeftButton)
        assert p.btn_cancel.isEnabled() and not p.btn_run.isEnabled()
    res = state.sensitivity
    assert res.U_runs.shape[0] == 20 and res.settings.seed == 3
    assert progress and p.progress.value() == 1000
    n = len(state.prepared.time_solve)
    for d, items in enumerate(p.items):
        t, mean = _data(items["mean"])
        assert len(t) == n and np.isfinite(mean).all()
        _, nominal = _data(items["nominal"])
        assert np.allclose(nominal, state.display_U(res.U_nominal)[:, d], equal_nan=True)
        lo1, hi1 = _data(items["lo1"])[1], _data(items["hi1"])[1]
        lo2, hi2 = _data(items["lo2"])[1], _data(items["hi2"])[1]
        assert len(lo1) == n
        assert np.all(lo2 <= lo1 + 1e-12) and np.all(lo1 <= mean + 1e-12)
        assert np.all(mean <= hi1 + 1e-12) and np.all(hi1 <= hi2 + 1e-12)
        if DOF_NAMES[d] != "EF":  # flexion is barely touched by the stiffness
            assert np.any(hi2 - lo2 > 0)
    # max sd table: the solver's numbers, with units
    for r, name in enumerate(DOF_NAMES):
        assert p.table.item(r, 0).text().startswith(f"{res.max_sd()[name]:.2f}")
    # histogram of the chosen coefficient: one count per kept matrix
    for k in (0, 14):
        p.coef.setCurrentIndex(k)
        assert p.hist_bars.opts["height"].sum() == 20
        assert COEFFICIENT_NAMES[k] in p.hist.getPlotItem().titleLabel.text
    p.scaled.setChecked(True)
    assert p.hist_bars.opts["height"].sum() == 20
    assert "no longer a Latin hypercube" in p.status.text()
    # "flexion +" redraws EF negated, corridors still ordered
    state.set_flexion_positive(True)
    _, mean_flex = _data(p.items[0]["mean"])
    assert np.allclose(mean_flex, -res.mean[:, 0])
    assert np.all(_data(p.items[0]["lo2"])[1] <= _data(p.items[0]["hi2"])[1])


def test_cancel_returns_to_idle_quickly(qtbot, state, sensitivity_panel):
    """Goal: cancel stops within 0.5 s (asserted loosely: 2 s); the measured time is printed."""
    p = sensitivity_panel
    p.runs.setValue(511)
    times = {}
    for phase in ("sampling", "solving"):
        started = []
        state.sig_progress.connect(
            lambda name, f, m, started=started: name == "sensitivity" and started.append(f))
        qtbot.mouseClick(p.btn_run, Qt.LeftButton)
        assert state.runner.is_running("sensitivity")
        if phase == "solving":  # the batched solve of 511 runs is under way
            qtbot.waitUntil(lambda started=started: bool(started), timeout=60000)
        idle = []
        state.sig_busy.connect(lambda busy, idle=idle: busy or idle.append(time.perf_counter()))
        t0 = time.perf_counter()
        state.cancel()
        qtbot.waitUntil(lambda: state.runner.pool.activeThreadCount() == 0, timeout=10000)
        t_thread = time.perf_counter() - t0
        assert idle, "sig_busy(False) not emitted"
        times[phase] = (idle[0] - t0, t_thread)
        assert not p.btn_cancel.isEnabled() and p.btn_run.isEnabled()
        assert p.progress.format() == "cancelled"
        assert state.sensitivity is None  # nothing partial
    for phase, (t_idle, t_thread) in times.items():
        print(f"\ncancel during {phase}: sig_busy(False) after {1000 * t_idle:.1f} ms, "
              f"worker thread stopped after {1000 * t_thread:.0f} ms (goal 500 ms)")
        assert t_thread < 2.0


def test_sweep_fills_its_curves_and_a_click_sets_w(qtbot, state, sweep_panel):
    from solver.kinematics import DOF_NAMES

    p = sweep_panel
    p.lo.setText("1e-10")
    p.hi.setText("1e-6")
    p.n.setValue(5)
    with qtbot.waitSignal(state.sig_analysis, timeout=60000,
                          check_params_cb=lambda name: name == "sweep"):
        qtbot.mouseClick(p.btn_run, Qt.LeftButton)
    res = state.sweep
    assert len(res.w) == 5 and res.w[0] == pytest.approx(1e-10)
    w, rms = _data(p.curve_rms)
    # pyqtgraph's log mode returns log10(w)
    assert np.allclose(w, np.log10(res.w)) and np.allclose(rms, res.rms_mm)
    assert np.isfinite(_data(p.curve_energy)[1]).all()
    for name in DOF_NAMES:  # the demo has a reference
        y = _data(p.curve_rmse[name])[1]
        assert np.allclose(y, res.rmse(name)) and np.isfinite(y).all()
    assert not p.no_reference.isVisible()
    # the line shows the study's w
    assert all(line.isVisible() for line in p.lines)
    assert p.lines[0].value() == pytest.approx(np.log10(state.settings["elastic"]["w"]))
    # clicking the residual plot at w = 1e-7 sets it (and moves every line)
    plot = p.plots[0]
    # pyqtgraph fits the view to the data when it paints
    qtbot.waitUntil(lambda: plot.vb.viewRange()[0][0] < -9.5, timeout=5000)
    y_mid = float(np.mean(plot.vb.viewRange()[1]))
    with qtbot.waitSignal(state.sig_settings_changed, timeout=5000,
                          check_params_cb=lambda what: what == "elastic.w"):
        _fake_click(qtbot, p.plots_widget, plot, -7.0, y_mid)
    w_new = state.settings["elastic"]["w"]
    assert abs(np.log10(w_new) + 7.0) < 0.05
    assert all(line.value() == pytest.approx(np.log10(w_new)) for line in p.lines)
    assert f"{w_new:.3g}" in p.status.text()
    # undo brings the line back
    state.undo()
    assert p.lines[3].value() == pytest.approx(-8.0)


def test_sweep_refuses_a_bad_range(qtbot, state, sweep_panel):
    p = sweep_panel
    p.lo.setText("1e-5")
    p.hi.setText("1e-9")
    with qtbot.waitSignal(state.sig_message, timeout=2000) as blocker:
        qtbot.mouseClick(p.btn_run, Qt.LeftButton)
    assert blocker.args[0] == "warning"
    assert not state.runner.is_running("sweep")


def test_before_a_run_each_tab_says_what_to_do_and_offers_run(qtbot, state, demo_path,
                                                               sensitivity_panel, sweep_panel):
    for p in (sensitivity_panel, sweep_panel):
        assert not p.showing_results()
        assert p.empty_text.isVisible() and "Press Run" in p.empty_text.text()
        assert "Not run yet" in p.empty_text.text()
        assert p.btn_start.isVisible() and p.btn_start.isEnabled()
        assert not p.content_page.isVisible()  # no empty axes
    p = sweep_panel
    p.n.setValue(3)
    with qtbot.waitSignal(state.sig_analysis, timeout=60000,
                          check_params_cb=lambda name: name == "sweep"):
        qtbot.mouseClick(p.btn_start, Qt.LeftButton)  # the centred Run button
        assert "Running" in p.empty_text.text() and not p.btn_start.isEnabled()
    assert p.showing_results() and p.plots_widget.isVisible()
    assert len(state.sweep.w) == 3
    assert not sensitivity_panel.showing_results()  # still not run
    # Another study: nothing to show again.
    with qtbot.waitSignal(state.sig_study_loaded, timeout=60000):
        state.load_path(demo_path)
    assert not p.showing_results() and p.empty_text.isVisible()
