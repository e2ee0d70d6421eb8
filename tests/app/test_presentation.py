"""The presentation view (issue 15): scene, curves, one grid row and the step's banner, in
larger text, for a projector at 1366 x 768 or 1920 x 1080; off gives the layout back."""

import html
import os
import subprocess
import sys

import numpy as np
import pytest
from PySide6.QtCore import QPoint, QRect, Qt
from PySide6.QtWidgets import QApplication, QToolBar

from solver.teaching.scenarios import shipped

SIZES = [(1366, 768), (1920, 1080)]


@pytest.fixture
def open_window(qtbot):
    """A main window of a given size with the presentation view installed."""
    from app.main_window import MainWindow
    from app.presentation import install

    made = []

    def make(width=1366, height=768):
        w = MainWindow()
        qtbot.addWidget(w)
        w.resize(width, height)
        w.show()
        qtbot.waitExposed(w)
        install(w)
        made.append(w)
        return w

    yield make
    for w in made:
        w.state.cancel()
        w.state.runner.wait(5000)


def _set_up(qtbot, window, name):
    view = window.presentation.scenarios
    view.ensure_listed()
    view.select(name)
    with qtbot.waitSignal(view.runner.sig_solved, timeout=120000):
        view.set_up()
    return view


def _layout(window):
    """What the presentation view changes and must give back."""
    split = window.view_split
    sizes = np.array(split.sizes(), float)
    return {"state": bytes(window.saveState()), "geometry": bytes(window.saveGeometry()),
            "centre": window.tabs.currentIndex(), "tab_bar": window.tabs.tabBar().isVisible(),
            "side": window.side_tabs.currentIndex(),
            # A splitter behind another dock's tab keeps the size it last had: its
            # proportions are what it shows again.
            "split": (split.orientation(), round(sizes[0] / sizes.sum(), 2)),
            "bars": [b.isVisible() for b in window.findChildren(QToolBar)],
            "menu": window.menuBar().isVisible(), "status": window.statusBar().isVisible(),
            "docks": {k: d.isVisible() for k, d in window.docks.items()}}


def _inside(widget, window):
    r = QRect(widget.mapTo(window, QPoint(0, 0)), widget.size())
    return window.rect().contains(r)


def _row_shown_whole(window, grid, dof):
    """Every cell of the grid's row ``dof`` lies inside what shows the centre."""
    clip = window.presentation._outer_scroll().viewport()
    shown = QRect(clip.mapTo(window, QPoint(0, 0)), clip.size()).adjusted(-1, -1, 1, 1)
    view = grid.view
    for code in grid.codes:
        r = grid.cell(code, dof).plot.sceneBoundingRect()
        for corner in (r.topLeft(), r.bottomRight()):
            if not shown.contains(view.mapTo(window, view.mapFromScene(corner))):
                return False
    return True


def _curve_tick_pt(window, axis="bottom"):
    """The curves' tick text (pt): the time axis under the last plot, or a value axis."""
    plot = window.panels["curves"].plots[-1 if axis == "bottom" else 0]
    return plot.getAxis(axis).style["tickFont"].pointSizeF()


def test_the_action_is_in_the_view_menu_with_f5(open_window):
    from app.presentation import install

    w = open_window()
    act = w.act_presentation
    view = next(a.menu() for a in w.menuBar().actions() if a.text() == "&View")
    assert act in view.actions()
    assert install(w) is w.presentation  # once: a second F5 would cancel the first
    assert [a.text() for a in view.actions()].count("Presentation view") == 1
    assert act.isCheckable() and act.shortcut().toString() == "F5"
    act.setChecked(True)
    assert w.presentation.is_on()
    act.setChecked(False)
    assert not w.presentation.is_on()
    w.presentation.set_on(True)  # from the banner's Exit or code: the action follows
    assert act.isChecked()
    w.presentation.banner.btn_exit.click()
    assert not w.presentation.is_on() and not act.isChecked()


@pytest.mark.parametrize("size", SIZES, ids=["1366x768", "1920x1080"])
def test_only_scene_curves_one_grid_row_and_banner_then_the_layout_as_before(
        qtbot, open_window, size):
    w = open_window(*size)
    _set_up(qtbot, w, "1_spherical_truth.json")  # six models: the widest grid row
    w.tabs.setCurrentIndex(1)  # the summary: the view must come back to it
    w.side_tabs.setCurrentIndex(2)
    before = _layout(w)
    grid, curves, scene = (w.panels[k] for k in ("bland_altman", "curves", "scene"))
    tick, value_tick = _curve_tick_pt(w), _curve_tick_pt(w, "left")
    pres = w.presentation

    pres.set_on(True)
    qtbot.wait(100)
    QApplication.processEvents()
    banner = pres.banner
    assert pres.is_on() and w.act_presentation.isChecked()
    assert not w.docks["trial"].isVisible() and not w.docks["models"].isVisible()
    for widget in (banner, scene, curves, grid):
        assert widget.isVisible() and _inside(widget, w), widget
    assert w.tabs.tabText(w.tabs.currentIndex()) == "Bland-Altman"
    assert not w.tabs.tabBar().isVisible()
    assert not any(w.tabs.widget(i).isVisible() for i in range(1, w.tabs.count()))
    assert not w.menuBar().isVisible() and not w.statusBar().isVisible()
    assert not any(b.isVisible() for b in w.findChildren(QToolBar))
    assert w.view_split.orientation() == Qt.Horizontal  # scene beside the curves
    # One grid row, whole: the one the first step looks at ("Spherical's LM ... cells").
    assert grid.presentation() and grid.rows() == ["LM"]
    qtbot.waitUntil(lambda: not grid.scroll.verticalScrollBar().isVisible(), timeout=3000)
    assert _row_shown_whole(w, grid, "LM")
    for code in grid.codes:
        cell = grid.cell(code, "LM").plot
        assert cell.isVisible()
        assert not grid.cell(code, "EF").plot.isVisible()
    # Larger text, and the window not grown beyond its screen-sized size.
    assert pres.scale == pytest.approx(pres.scale_for(*size))
    base = QApplication.font().pointSizeF()
    assert banner.text.font().pointSizeF() == pytest.approx(base * pres.scale)
    assert _curve_tick_pt(w) == pytest.approx(tick * pres.scale)
    assert value_tick * 1.2 <= _curve_tick_pt(w, "left") < value_tick * pres.scale
    assert (w.width(), w.height()) == size
    hint = w.minimumSizeHint()
    assert hint.width() <= size[0] and hint.height() <= size[1]

    pres.set_on(False)
    qtbot.wait(50)
    assert _layout(w) == before
    assert not grid.presentation() and grid.rows() == list(w.state.dof_names())
    assert _curve_tick_pt(w) == pytest.approx(tick)
    assert _curve_tick_pt(w, "left") == pytest.approx(value_tick)
    assert not pres.banner_dock.isVisible() and not w.act_presentation.isChecked()


def test_the_banner_shows_the_step_and_follows_next_and_previous(qtbot, open_window):
    w = open_window()
    pres = w.presentation
    pres.set_on(True)
    view = _set_up(qtbot, w, "1_spherical_truth.json")
    sc = view.scenarios["1_spherical_truth.json"]
    banner, grid = pres.banner, w.panels["bland_altman"]
    assert banner.step.text() == "<b>Setup</b>"
    assert sc["title"] in banner.title.text()
    assert html.escape(sc["goal"]) in banner.text.text()
    assert not banner.btn_prev.isEnabled() and banner.btn_next.isEnabled()
    scene = w.panels["scene"]
    for k, dof, model in ((1, "LM", "none"), (2, "IER", "hinge")):  # "Hinge's IER column"
        with qtbot.waitSignal(view.runner.sig_solved, timeout=120000):
            if k == 1:
                qtbot.mouseClick(banner.btn_next, Qt.LeftButton)
            else:  # a presenter's remote
                qtbot.keyClick(w, Qt.Key_PageDown)
        step = sc["steps"][k - 1]
        assert banner.step.text() == f"<b>Step {k} of 2</b>"
        assert view.step_label.text() == f"Step {k} of 2"  # the teaching tab follows
        assert html.escape(step["look"]) in banner.text.text()
        assert html.escape(step["question"]) in banner.text.text()
        assert grid.rows() == [dof]
        qtbot.waitUntil(lambda m=model: scene.code == m, timeout=2000)  # the model looked at
        assert banner.answer.isHidden()
        qtbot.mouseClick(banner.btn_answer, Qt.LeftButton)
        assert not banner.answer.isHidden()
        assert html.escape(step["answer"]) in banner.answer.text()
        qtbot.wait(50)
        assert _inside(banner, w)  # the answer's lines fit too, and the grid's row still
        assert _row_shown_whole(w, grid, dof)
    assert not banner.btn_next.isEnabled()
    assert "5 of 5 checks hold" in banner.status.text()
    with qtbot.waitSignal(view.runner.sig_solved, timeout=120000):
        qtbot.keyClick(w, Qt.Key_PageUp)
    assert banner.step.text() == "<b>Step 1 of 2</b>" and grid.rows() == ["LM"]
    assert banner.answer.isHidden()
    with qtbot.waitSignal(view.runner.sig_solved, timeout=120000):
        qtbot.mouseClick(banner.btn_prev, Qt.LeftButton)
    assert banner.step.text() == "<b>Setup</b>"
    scene.show_model("elastic", user=True)  # the user's choice, then the view ends
    pres.set_on(False)
    assert scene.code == "elastic"
    qtbot.keyClick(w, Qt.Key_PageUp)  # no step changes outside the view
    assert view.runner.step == 0 and not w.act_presentation.isChecked()


def test_before_any_experiment_the_banner_offers_the_selected_one(qtbot, open_window):
    w = open_window()
    pres = w.presentation
    pres.set_on(True)
    view, banner = pres.scenarios, pres.banner
    assert view.names()  # the list is read when the view opens
    view.select("4_absurd_stiffness.json")
    sc = view.current()
    assert sc["title"] in banner.title.text() and banner.btn_setup.isVisible()
    assert not banner.btn_next.isVisible()
    assert pres.row() == "EF"  # nothing running: the grid's first row
    with qtbot.waitSignal(view.runner.sig_solved, timeout=120000):
        qtbot.mouseClick(banner.btn_setup, Qt.LeftButton)
    assert view.runner.scenario is sc and banner.btn_next.isVisible()
    assert w.panels["bland_altman"].rows() == ["LM"]  # "The stiffness editor's LM-LM cell"


def test_the_row_each_step_is_about():
    from app.panels.scenarios import step_dof

    sc = shipped()
    assert [step_dof(sc["1_spherical_truth.json"], k) for k in (0, 1, 2)] == \
        ["LM", "LM", "IER"]
    assert [step_dof(sc["6_hinge_truth.json"], k) for k in (1, 2)] == ["AA", "EF"]
    # "The grid's frame count": no DoF and a promise of frames; then "displacements".
    assert [step_dof(sc["5_parallel_calibration.json"], k) for k in (1, 2)] == [None, "LM"]
    own = {"steps": [{"look": "the rotation cells"}], "expect": [
        {"model": "none", "dof": "rotations", "rmse_max": 1.0, "step": 1}]}
    assert step_dof(own, 1) == "EF" and step_dof(None, 1) is None
    assert step_dof({"steps": [{"look": "LMX and PDQ"}], "expect": []}, 1) is None


def test_the_scale_follows_the_window():
    from app.presentation import Presentation

    assert Presentation.scale_for(1366, 768) == pytest.approx(1.5)
    assert Presentation.scale_for(1920, 1080) == pytest.approx(1.5 * 1920 / 1366)
    assert Presentation.scale_for(1920, 768) == pytest.approx(1.5)  # the smaller ratio
    assert Presentation.scale_for(800, 600) == pytest.approx(1.0)
    assert Presentation.scale_for(3840, 2160) == pytest.approx(2.5)


def test_the_screenshot_script_writes_the_view(tmp_path):
    """``python -m app.presentation`` remakes docs/presentation_*.png."""
    from PySide6.QtGui import QImage

    out = tmp_path / "shot.png"
    # Its synthetic trial and any setting under tmp_path (not the user's).
    (tmp_path / "tmp").mkdir()
    env = {**os.environ, "TMPDIR": str(tmp_path / "tmp"),
           "XDG_CONFIG_HOME": str(tmp_path / "config")}
    run = subprocess.run([sys.executable, "-m", "app.presentation", "--scenario",
                          "2_sta_step_by_step", "--step", "1", "--out", str(out)],
                         capture_output=True, text=True, timeout=300, env=env)
    assert run.returncode == 0, run.stderr
    img = QImage(str(out))
    assert (img.width(), img.height()) == (1366, 768)
    # The 3D scene (left, under the banner) rendered: not one flat colour, not black.
    px = np.array([[img.pixelColor(x, y).lightness() for x in range(20, 500, 20)]
                   for y in range(200, 450, 10)])
    assert px.std() > 5 and px.mean() > 60
    bad = subprocess.run([sys.executable, "-m", "app.presentation", "--scenario", "nope",
                          "--out", str(tmp_path / "no.png")],
                         capture_output=True, text=True, timeout=300, env=env)
    assert bad.returncode == 1 and "nope.json: no such scenario" in bad.stderr
    assert not (tmp_path / "no.png").exists()
    assert not list((tmp_path / "tmp").iterdir())  # its trial's folder removed at exit


def test_a_window_closed_in_the_view_remembers_its_own_layout(qtbot, open_window):
    from PySide6.QtCore import QSettings

    from app.main_window import LAYOUT_VERSION

    w = open_window()
    qtbot.wait(50)  # the first layout settled
    normal = bytes(w.saveState(LAYOUT_VERSION))
    w.presentation.set_on(True)
    qtbot.wait(50)
    assert bytes(w.saveState(LAYOUT_VERSION)) != normal
    w.close()
    assert not w.presentation.is_on()
    saved = QSettings("KneeMKO", "KneeMKO").value("window/state")
    assert bytes(saved) == normal
