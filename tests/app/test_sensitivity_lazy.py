"""The Sensitivity and w-sweep panels build their plots when first shown (issue 12: GUI
start), and draw then what the state received while they were hidden."""

import numpy as np
import pytest
from PySide6.QtWidgets import QApplication


def _graphics_views(panel):
    """The pyqtgraph views (plot layouts, plot widgets) inside ``panel``."""
    import pyqtgraph as pg

    return panel.findChildren(pg.GraphicsView)


def _open_tab(window, title):
    titles = [window.tabs.tabText(i) for i in range(window.tabs.count())]
    window.tabs.setCurrentIndex(titles.index(title))
    QApplication.processEvents()


def _data(curve):
    x, y = curve.getData()
    return (np.zeros(0), np.zeros(0)) if x is None else (np.asarray(x), np.asarray(y))


def test_the_window_builds_no_plot_until_its_tab_is_shown(qtbot, window, demo_path):
    sens, sweep = window.panels["sensitivity"], window.panels["sweep"]
    assert window.tabs.tabText(window.tabs.currentIndex()) == "Bland-Altman"
    with qtbot.waitSignal(window.state.sig_study_loaded, timeout=60000):
        window.state.load_path(demo_path)
    QApplication.processEvents()
    for panel in (sens, sweep):
        assert _graphics_views(panel) == []
        assert "plots" not in vars(panel)
        # The light part is there and answers the study.
        assert panel.btn_run.isEnabled() and "Press Run" in panel.empty_text.text()
    _open_tab(window, "Sensitivity")
    assert len(_graphics_views(sens)) == 2  # the corridors' layout and the histogram
    assert len(sens.plots) == 6 and sens.table.rowCount() == 6
    assert _graphics_views(sweep) == []  # its tab is still hidden
    assert not sens.showing_results() and sens.empty_text.isVisible()
    _open_tab(window, "w sweep")
    assert len(_graphics_views(sweep)) == 1 and len(sweep.plots) == 4
    # The study's w is marked as if the plots had been there from the start.
    w = window.state.settings["elastic"]["w"]
    assert all(line.value() == pytest.approx(np.log10(w)) for line in sweep.lines)


def test_results_that_came_while_hidden_are_drawn_when_the_tab_opens(qtbot, window,
                                                                     demo_path):
    s = window.state
    with qtbot.waitSignal(s.sig_study_loaded, timeout=60000):
        s.load_path(demo_path)
    sens, sweep = window.panels["sensitivity"], window.panels["sweep"]
    with qtbot.waitSignal(s.sig_analysis, timeout=60000,
                          check_params_cb=lambda name: name == "sensitivity"):
        s.run_sensitivity(runs=4, seed=1)
    with qtbot.waitSignal(s.sig_analysis, timeout=60000,
                          check_params_cb=lambda name: name == "sweep"):
        s.run_sweep(lo=1e-10, hi=1e-6, n=3)
    s.set_time(5)
    QApplication.processEvents()
    assert _graphics_views(sens) == [] and _graphics_views(sweep) == []
    assert sens.progress.format() == "done" and sweep.progress.format() == "done"

    _open_tab(window, "Sensitivity")
    res = s.sensitivity
    assert sens.showing_results() and sens.content_page.isVisible()
    n = len(s.prepared.time_solve)
    for d, items in enumerate(sens.items):
        t, mean = _data(items["mean"])
        assert len(t) == n and np.allclose(mean, s.display_U(res.mean)[:, d], equal_nan=True)
    for r, name in enumerate(s.dof_names()):
        assert sens.table.item(r, 0).text().startswith(f"{res.max_sd()[name]:.2f}")
    assert sens.hist_bars.opts["height"].sum() == 4
    # The time cursor moved while hidden: shown at the state's time.
    assert all(line.isVisible() for line in sens._cursor)
    assert sens._cursor[0].value() == pytest.approx(s.prepared.time_compare[5])

    _open_tab(window, "w sweep")
    assert sweep.showing_results()
    w, rms = _data(sweep.curve_rms)
    assert np.allclose(w, np.log10(s.sweep.w)) and np.allclose(rms, s.sweep.rms_mm)
    assert f"{len(s.sweep.w)} values of w" in sweep.status.text()


def test_reading_a_plot_attribute_builds_the_plots(qtbot, state):
    from app.panels.sensitivity import SweepPanel

    panel = SweepPanel(state)  # never shown
    qtbot.addWidget(panel)
    with qtbot.waitSignal(state.sig_analysis, timeout=60000,
                          check_params_cb=lambda name: name == "sweep"):
        state.run_sweep(lo=1e-10, hi=1e-6, n=3)
    assert _graphics_views(panel) == []
    w, rms = _data(panel.curve_rms)  # what other code reads: built and drawn on demand
    assert np.allclose(w, np.log10(state.sweep.w)) and np.allclose(rms, state.sweep.rms_mm)
    assert len(_graphics_views(panel)) == 1
    assert not hasattr(panel, "no_such_attribute")
