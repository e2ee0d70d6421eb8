"""The window at the sizes users have (issue 14): a 1920 x 1080 desktop, a 1366 x 768 laptop.

What is checked, by widget geometry (not by pixels):

- 1920 x 1080: every one of the seven model columns of the Bland-Altman grid (header and
  six cells) lies inside the viewport of each scroll area around it, and neither scroll
  area can scroll sideways; the Sensitivity tab's Run button lies inside its viewport.
- 1366 x 768: the window is that size (its minimum fits); every dock and every centre
  tab can be brought up (a dock is open, and visible or one tab click away) and is then
  shown at a usable size; every button of every panel is then reachable: inside the
  window after its scroll area (if any) scrolls to it; no tab title is cut; the status
  bar fits; the marker-set dialog fits the screen with its Save button reachable.
"""

import numpy as np
import pytest
from PySide6.QtCore import QPoint, QRect
from PySide6.QtWidgets import (
    QAbstractButton,
    QApplication,
    QDockWidget,
    QScrollArea,
    QTabBar,
    QTabWidget,
)


def _open_window(qtbot, width, height, demo_path, run=False):
    from app.main_window import MainWindow

    w = MainWindow()
    qtbot.addWidget(w)
    w.resize(width, height)
    w.show()
    qtbot.waitExposed(w)
    with qtbot.waitSignal(w.state.sig_study_loaded, timeout=60000):
        w.open_path(demo_path)
    if run:
        pending = set(w.state.models())
        w.state.sig_result.connect(lambda code: pending.discard(code))
        w.state.run_models()
        qtbot.waitUntil(lambda: not pending, timeout=180000)
    qtbot.wait(50)
    QApplication.processEvents()
    return w


@pytest.fixture
def close_window():
    windows = []
    yield windows.append
    for w in windows:
        w.state.cancel()
        w.state.runner.wait(5000)
        w.close()


def _rect_in(widget, ancestor):
    """The widget's rectangle in ``ancestor``'s coordinates."""
    return QRect(widget.mapTo(ancestor, QPoint(0, 0)), widget.size())


def _scroll_areas(widget, top):
    """The scroll areas ``widget`` sits in, innermost first, up to ``top``."""
    out, w = [], widget.parentWidget()
    while w is not None and w is not top:
        if isinstance(w, QScrollArea):
            out.append(w)
        w = w.parentWidget()
    return out


def _item_rect(view, item):
    """A graphics item's bounding rectangle in its view widget's coordinates."""
    return view.mapFromScene(item.sceneBoundingRect()).boundingRect()


def test_1920x1080_all_seven_grid_columns_and_the_sensitivity_run_button_fit(
        qtbot, demo_path, close_window):
    w = _open_window(qtbot, 1920, 1080, demo_path, run=True)
    close_window(w)
    assert (w.width(), w.height()) == (1920, 1080)
    ba = w.panels["bland_altman"]
    codes = w.state.models()
    assert len(codes) == 7 and ba.codes == codes
    w.tabs.setCurrentIndex(0)
    QApplication.processEvents()
    view = ba.view
    areas = _scroll_areas(view, w)
    assert len(areas) == 2  # the grid's own and the tab's
    for area in areas:
        assert area.horizontalScrollBar().maximum() == 0, "the grid scrolls sideways"
    for code in codes:
        rects = [_item_rect(view, ba.heads[code])]
        rects += [_item_rect(view, ba.cell(code, dof).plot) for dof in w.state.dof_names()]
        for r in rects:
            for area in areas:
                vp = area.viewport()
                shown = r.translated(view.mapTo(vp, QPoint(0, 0)))
                # Sideways the whole column is shown; its cells are one above the other.
                assert vp.rect().left() <= shown.left() and shown.right() <= vp.rect().right(), (
                    code, shown, vp.rect())
        # The column's cells are at least the grid's minimum width: readable, not squeezed.
        from app.panels.bland_altman import CELL_W

        assert rects[1].width() >= CELL_W - 10
    # The Sensitivity tab's Run button is inside its viewport, without scrolling.
    w.tabs.setCurrentIndex([w.tabs.tabText(i) for i in range(w.tabs.count())]
                           .index("Sensitivity"))
    QApplication.processEvents()
    button = w.panels["sensitivity"].btn_run
    assert button.isVisible()
    for area in _scroll_areas(button, w):
        assert area.viewport().rect().contains(_rect_in(button, area.viewport()))
    assert not button.visibleRegion().isEmpty()
    assert w.rect().contains(_rect_in(button, w))


def _bring_up(w, widget):
    """Raise the dock and select the tabs ``widget`` is in; True when it is then visible."""
    p = widget
    while p is not None and p is not w:
        parent = p.parentWidget()
        if isinstance(p, QDockWidget):
            p.raise_()
        if isinstance(parent, QTabWidget) or (parent is not None and
                                               isinstance(parent.parentWidget(), QTabWidget)):
            tabs = parent if isinstance(parent, QTabWidget) else parent.parentWidget()
            i = tabs.indexOf(p)
            if i >= 0:
                tabs.setCurrentIndex(i)
        p = parent
    QApplication.processEvents()
    return widget.isVisible()


def _dock_reachable(w, dock):
    """Open and visible, or one click away: a tab of a dock tab bar names it."""
    if not dock.toggleViewAction().isChecked():
        return False
    if not dock.visibleRegion().isEmpty():
        return True
    titles = [bar.tabText(i) for bar in w.findChildren(QTabBar) for i in range(bar.count())]
    return dock.windowTitle() in titles and bool(w.tabifiedDockWidgets(dock))


def test_1366x768_every_panel_and_button_is_reachable(qtbot, demo_path, close_window):
    w = _open_window(qtbot, 1366, 768, demo_path)
    close_window(w)
    assert (w.width(), w.height()) == (1366, 768)
    assert w.minimumSizeHint().width() <= 1366 and w.minimumSizeHint().height() <= 768
    # The status bar's progress bars leave room for the message.
    assert w.statusBar().minimumSizeHint().width() < 1366 - 300
    for dock in w.docks.values():
        assert _dock_reachable(w, dock), dock.windowTitle()
    checked = 0
    for key, panel in w.panels.items():
        if key == "trial_list":
            continue  # hidden until a multi-trial study is open
        assert _bring_up(w, panel), key
        # Usable: not squeezed to a sliver (the 3D view and curves share their dock).
        assert panel.width() >= 230 and panel.height() >= 170, (key, panel.size())
        for button in panel.findChildren(QAbstractButton):
            if not button.isVisibleTo(panel) or isinstance(button.parentWidget(), QTabBar):
                continue
            for area in _scroll_areas(button, w):
                area.ensureWidgetVisible(button)
            QApplication.processEvents()
            inside = w.rect().intersected(_rect_in(button, w))
            assert not button.visibleRegion().isEmpty() and inside.width() >= 8 \
                and inside.height() >= 8, (key, button.text() or button.objectName())
            checked += 1
    assert checked > 40  # the panels' buttons were looked at
    # No tab title is cut: each tab is as wide as its text needs.
    for bar in w.findChildren(QTabBar):
        if not bar.isVisible():
            continue
        for i in range(bar.count()):
            need = bar.fontMetrics().horizontalAdvance(bar.tabText(i))
            assert bar.tabRect(i).width() >= need, bar.tabText(i)


@pytest.fixture
def large_font():
    """A desktop's larger font (14 pt) while the panels are built."""
    app = QApplication.instance()
    old = app.font()
    font = app.font()
    font.setPointSize(14)
    app.setFont(font)
    yield
    app.setFont(old)


def test_the_w_fields_show_their_whole_value_in_a_narrow_panel(qtbot, state, large_font):
    from app.panels.models import ModelsPanel
    from app.panels.sensitivity import SweepPanel

    sweep = SweepPanel(state)
    models = ModelsPanel(state)
    for panel in (sweep, models):
        qtbot.addWidget(panel)
        panel.resize(330, 600)
        panel.show()
    qtbot.waitExposed(models)
    state.set_w(1.5e-11, record=False)
    for field in (sweep.lo, sweep.hi, models.w_field):
        # The text, the line edit's frame and its text margins: "1.00e-11" is not cut
        # to "e-11".
        need = field.fontMetrics().horizontalAdvance("1.00e-11") + 8
        assert field.width() >= need, (field.objectName(), field.width(), need)
    assert models.w_field.text() == "1.50e-11"


@pytest.mark.parametrize("font", ["default", "large"])
def test_the_marker_set_dialog_fits_a_laptop_screen(qtbot, state, request, font):
    from PySide6.QtWidgets import QDialogButtonBox

    from app.dialogs.marker_set_dialog import MarkerSetDialog

    if font == "large":
        request.getfixturevalue("large_font")
    dialog = MarkerSetDialog(state.prepared.trial)
    qtbot.addWidget(dialog)
    dialog.show()
    qtbot.waitExposed(dialog)
    # A 1366 x 768 laptop's free area (a task bar, a title bar): the dialog can be that
    # small, its settings pane scrolling above the preview.
    need = dialog.minimumSizeHint()
    assert need.width() <= 1366 and need.height() <= 768 - 40 - 30, need
    free = dialog.screen().availableGeometry()
    assert dialog.height() <= max(min(760, free.height()), need.height())
    assert dialog.width() <= max(min(1100, free.width()), need.width())
    dialog.resize(need.width(), need.height())
    QApplication.processEvents()
    save = dialog.buttons.button(QDialogButtonBox.Save)
    assert dialog.rect().contains(_rect_in(save, dialog))
    assert dialog.preview3d.height() >= 150  # the preview keeps a usable height


def test_frame_counts_agree_between_the_status_bar_and_the_trial_panel(qtbot, window,
                                                                       demo_path):
    from app.panels.frames import frame_counts, frames_text

    with qtbot.waitSignal(window.state.sig_study_loaded, timeout=60000):
        window.open_path(demo_path)
    p = window.state.prepared
    text = frames_text(p)
    # The demo: markers at 60 Hz, the reference at 30 Hz.
    assert frame_counts(p) == (169, 85) and text == "169 frames (85 compared)"
    assert text in window.message.text()
    assert window.panels["trial"].info["frames"].text() == text
    # The grid's title counts the same compared frames.
    assert "85" in window.panels["bland_altman"].title.text()
    assert np.isfinite(p.U_reference).any(axis=1).sum() == 85
