"""Issue 15: a click on a DoF status in the teaching tab opens the matching Bland-Altman
cell (its tab made current, the cell scrolled into view and framed), for one trial and
for a multi-trial study's pooled view."""

import numpy as np
import pytest
from PySide6.QtCore import QEvent, Qt
from PySide6.QtGui import QHelpEvent, QTextCursor
from PySide6.QtWidgets import QApplication, QToolTip

DOFS = ("EF", "AA", "IER", "LM", "AP", "PD")


def _link_cursor(panel, code, dof):
    """A text cursor inside the status link of (code, dof) in the teaching text."""
    href = f"kneemko-cell:{code}/{dof}"
    block = panel.text.document().begin()
    while block.isValid():
        it = block.begin()
        while not it.atEnd():
            frag = it.fragment()
            if frag.charFormat().anchorHref() == href:
                cur = QTextCursor(panel.text.document())
                cur.setPosition(frag.position() + frag.length() // 2)
                return cur, frag.charFormat()
            it += 1
        block = block.next()
    raise AssertionError(f"no link {href} in the teaching text")


def _link_point(panel, code, dof):
    """Bring the status link of (code, dof) into view, as a user scrolls to it; returns
    its point in the text's viewport (checked to be what the window shows there)."""
    from PySide6.QtWidgets import QScrollArea

    panel.select(code)
    cur, _ = _link_cursor(panel, code, dof)
    panel.text.setTextCursor(cur)
    panel.text.ensureCursorVisible()
    vp = panel.text.viewport()
    # The panel sits in the dock's scroll area: scroll it too.
    w = panel.parentWidget()
    while w is not None:
        if isinstance(w, QScrollArea) and w.widget() is not None:
            p = vp.mapTo(w.widget(), panel.text.cursorRect(cur).center())
            w.ensureVisible(p.x(), p.y(), 10, 10)
        w = w.parentWidget()
    pos = panel.text.cursorRect(cur).center()
    assert panel.text.anchorAt(pos) == f"kneemko-cell:{code}/{dof}"
    win = panel.window()
    if win is not panel:
        assert win.childAt(vp.mapTo(win, pos)) is vp  # not hidden behind anything
    return pos


def _click_status(qtbot, panel, code, dof):
    """Click, with the mouse, the status word of (code, dof) in the teaching text."""
    pos = _link_point(panel, code, dof)
    qtbot.mouseClick(panel.text.viewport(), Qt.LeftButton, pos=pos)


def _show_teaching(window):
    """The teaching tab of the knee models dock in front, as a user would open it."""
    panel = window.panels["teaching"]
    window.side_tabs.setCurrentIndex(window.side_tabs.count() - 1)
    window.docks["models"].raise_()
    assert panel.isVisible()
    return panel


def _rect_in(grid, code, dof, widget):
    """Cell (code, dof)'s rectangle in ``widget``'s coordinates."""
    view, plot = grid.view, grid.cell(code, dof).plot
    r = view.mapFromScene(plot.sceneBoundingRect()).boundingRect()
    return r.translated(view.viewport().mapTo(widget, r.topLeft()) - r.topLeft())


def _cell_in_view(grid, code, dof):
    """Whether the whole cell is inside the grid's scroll viewport (and that is shown)."""
    vp = grid.scroll.viewport()
    return vp.isVisible() and vp.rect().contains(_rect_in(grid, code, dof, vp))


def _mark_pixels(grid, code, dof):
    """Pixels of the mark's colour drawn inside cell (code, dof), as the user sees it."""
    from app.panels.teaching import MARK_PEN

    img = grid.view.grab().toImage()
    img = img.convertToFormat(img.Format.Format_RGB32)
    a = np.frombuffer(img.constBits(), np.uint8).reshape(img.height(), img.bytesPerLine())
    a = a[:, :img.width() * 4].reshape(img.height(), img.width(), 4)[..., :3][..., ::-1]
    r = _rect_in(grid, code, dof, grid.view)
    dpr = img.devicePixelRatio()
    box = a[int(r.top() * dpr):int(r.bottom() * dpr), int(r.left() * dpr):int(r.right() * dpr)]
    colour = np.array([int(MARK_PEN[0][i:i + 2], 16) for i in (1, 3, 5)])
    return int(np.sum(np.all(np.abs(box.astype(int) - colour) <= 12, axis=-1)))


@pytest.fixture
def loaded(qtbot, window, demo_path):
    """The window at a small laptop's size (the grid scrolls both ways) with the demo study
    loaded (the grid's cells built, no model solved: a cell exists before its result)."""
    window.resize(1024, 640)
    with qtbot.waitSignal(window.state.sig_study_loaded, timeout=60000):
        window.open_path(demo_path)
    grid = window.panels["bland_altman"]
    qtbot.waitUntil(lambda: ("hinge", "LM") in grid.cells, timeout=30000)
    return window


def test_a_status_click_opens_the_grid_cell_scrolled_into_view_and_marked(qtbot, loaded,
                                                                          monkeypatch):
    from app.panels import teaching

    window, grid = loaded, loaded.panels["bland_altman"]
    panel = _show_teaching(window)
    messages = []
    window.state.sig_message.connect(lambda level, text: messages.append(text))
    window.tabs.setCurrentIndex(1)  # the summary in front
    grid.scroll.verticalScrollBar().setValue(0)
    qtbot.wait(50)
    assert not _cell_in_view(grid, "hinge", "LM")  # hidden tab, and below the fold
    monkeypatch.setattr(teaching, "MARK_MS", 400)
    with qtbot.waitSignal(panel.sig_open_cell, timeout=5000) as sig:
        _click_status(qtbot, panel, "hinge", "LM")
    assert sig.args == ["hinge", "LM"]
    assert window.tabs.tabText(window.tabs.currentIndex()) == "Bland-Altman"
    qtbot.waitUntil(lambda: _cell_in_view(grid, "hinge", "LM"), timeout=5000)
    assert grid.scroll.verticalScrollBar().value() > 0  # it had to scroll
    # The cell is in the window's centre, not hidden behind an outer scroll area.
    centre = window.tabs.rect()
    assert centre.contains(_rect_in(grid, "hinge", "LM", window.tabs))
    mark = panel.cell_mark
    assert mark is not None and mark.parentItem() is grid.cell("hinge", "LM").plot
    assert mark.isVisible() and _mark_pixels(grid, "hinge", "LM") > 200
    assert _mark_pixels(grid, "none", "LM") == 0  # only that cell is framed
    assert "Bland-Altman grid: Hinge LM" in messages[-1]
    # Brief: the frame goes after MARK_MS.
    qtbot.waitUntil(lambda: panel.cell_mark is None, timeout=5000)
    assert _mark_pixels(grid, "hinge", "LM") == 0


def test_the_status_says_it_is_clickable(qtbot, loaded):
    panel = _show_teaching(loaded)
    panel.select("spherical")
    _, fmt = _link_cursor(panel, "spherical", "AP")
    assert fmt.isAnchor() and "Bland-Altman" in fmt.toolTip() and "Spherical AP" in \
        fmt.toolTip()
    pos = _link_point(panel, "spherical", "AP")
    qtbot.mouseMove(panel.text.viewport(), pos)
    qtbot.waitUntil(lambda: panel.text.viewport().cursor().shape() == Qt.PointingHandCursor,
                    timeout=2000)
    vp = panel.text.viewport()
    QApplication.sendEvent(vp, QHelpEvent(QEvent.ToolTip, pos, vp.mapToGlobal(pos)))
    assert QToolTip.isVisible() and "Bland-Altman" in QToolTip.text()
    assert "Click a status" in panel.text.toPlainText()
    # Every DoF of every model has its link.
    for code in panel.codes():
        panel.select(code)
        for dof in DOFS:
            _link_cursor(panel, code, dof)


def _pooled_view(tmp_path):
    """The "all trials" pooled view of a multi-trial study of two short demo trials
    solved with None and Hinge (what the trial list shows for it)."""
    import json
    import os

    from app.pooled import pooled_view
    from app.state import MODEL_ORDER
    from solver.resources import resource_path
    from solver.study.multi_trial import load_multi_trial, run_many
    from solver.study.study_file import FORMAT

    demo = os.path.dirname(str(resource_path("demo", "study.json")))

    def trial(name, crop, subject):
        return {"name": name, "trial": os.path.join(demo, "dynamic.c3d"),
                "static": os.path.join(demo, "static.c3d"),
                "reference": os.path.join(demo, "reference_poses.csv"),
                "static_reference": os.path.join(demo, "static_reference_poses.csv"),
                "marker_set": os.path.join(demo, "markerset.json"), "crop": crop,
                "labels": {"subject": subject, "task": "stair"}}

    path = tmp_path / "study.json"
    path.write_text(json.dumps({"format": FORMAT, "name": "two stairs",
                                "models": ["none", "hinge"],
                                "trials": [trial("a", [0, 40], "S1"),
                                           trial("b", [40, 90], "S2")]}))
    results = run_many(load_multi_trial(str(path)), workers=1)
    return pooled_view(results, order=MODEL_ORDER)


def test_in_the_pooled_view_too_and_a_model_it_lacks_is_said(qtbot, loaded, tmp_path):
    window, grid = loaded, loaded.panels["bland_altman"]
    view = _pooled_view(tmp_path)
    assert view.codes == ["none", "hinge"] and view.trials == ["a", "b"]
    window.state.set_pooled(view)
    qtbot.waitUntil(lambda: grid.pooled is view and grid.codes == ["none", "hinge"],
                    timeout=30000)
    panel = _show_teaching(window)
    messages = []
    window.state.sig_message.connect(lambda level, text: messages.append(text))
    window.tabs.setCurrentIndex(2)
    grid.scroll.verticalScrollBar().setValue(0)
    qtbot.wait(50)
    assert not _cell_in_view(grid, "hinge", "LM")
    _click_status(qtbot, panel, "hinge", "LM")
    assert window.tabs.tabText(window.tabs.currentIndex()) == "Bland-Altman"
    qtbot.waitUntil(lambda: _cell_in_view(grid, "hinge", "LM"), timeout=5000)
    assert grid.scroll.verticalScrollBar().value() > 0
    assert grid.pooled is view  # still the pooled view, its statistics in the cell
    assert "n " in grid.cell_title("hinge", "LM")
    assert panel.cell_mark.parentItem() is grid.cell("hinge", "LM").plot
    assert _mark_pixels(grid, "hinge", "LM") > 200
    # The elastic model is not in this pooled view: said, nothing else changes.
    window.tabs.setCurrentIndex(1)
    _click_status(qtbot, panel, "elastic", "AA")
    assert window.tabs.currentIndex() == 1
    assert "no Elastic column" in messages[-1] and "pooled view" in messages[-1]
    assert panel.cell_mark.parentItem() is grid.cell("hinge", "LM").plot


def test_without_a_window_a_status_click_does_nothing(qtbot):
    from app.panels.teaching import TeachingPanel
    from app.state import StudyState

    panel = TeachingPanel(StudyState())
    qtbot.addWidget(panel)
    panel.show()
    _click_status(qtbot, panel, "hinge", "LM")
    assert panel.open_cell("hinge", "LM") is False and panel.cell_mark is None
