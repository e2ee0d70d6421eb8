"""The Bland-Altman grid's presentation view: some DoF rows, larger text, then as before."""

import numpy as np
import pytest


@pytest.fixture
def grid(qtbot, solved):
    from app.panels.bland_altman import BlandAltmanGrid

    g = BlandAltmanGrid(solved)
    qtbot.addWidget(g)
    g.resize(1366, 700)
    g.show()
    qtbot.waitExposed(g)
    return g


def _look(grid, code="hinge", dof="AA"):
    """What the presentation view changes, for one cell, its header and the title."""
    cell = grid.cell(code, dof)
    ax = cell.plot.getAxis("bottom")
    return {"tick_pt": ax.style["tickFont"].pointSizeF(),
            "label": ax.labelStyle["font-size"],
            "stats_pt": cell._text.font().pointSizeF(),
            "point": cell.scatter.opts["size"],
            "hover": cell.scatter.opts["hoverSize"],
            "current": cell.current.opts["size"],
            "bias_w": cell.bias.pen.widthF(),
            "head": grid.heads[code].opts["size"],
            "title_pt": grid.title.font().pointSizeF(),
            "left_w": grid.cell(grid.codes[0], dof).plot.getAxis("left").width()}


def test_presentation_shows_the_rows_asked_larger_and_off_restores(qtbot, grid, solved):
    s = solved
    names = list(s.dof_names())
    assert grid.rows() == names and not grid.presentation()
    before = _look(grid)
    grid.cell("hinge", "EF").plot.vb.setRange(xRange=(-40, 10), yRange=(-3, 3), padding=0)
    ranges = {d: np.array(grid.cell("none", d).plot.vb.viewRange()) for d in names}

    grid.set_presentation(True, rows=["AA", 4], scale=1.5)  # by name or index
    qtbot.wait(50)
    assert grid.presentation() and grid.rows() == ["AA", "AP"]
    for code in s.models():
        for d in names:
            assert grid.cell(code, d).plot.isVisible() == (d in ("AA", "AP"))
    big = _look(grid)
    assert big["tick_pt"] == pytest.approx(1.5 * before["tick_pt"])
    assert big["stats_pt"] == pytest.approx(1.5 * before["stats_pt"])
    assert big["title_pt"] == pytest.approx(1.5 * before["title_pt"])
    assert big["point"] == pytest.approx(1.5 * before["point"])
    assert big["hover"] > before["hover"] and big["current"] > before["current"]
    assert big["bias_w"] > before["bias_w"] and big["left_w"] > before["left_w"]
    assert big["label"] == "10.5pt" and big["head"] == "13.5pt"
    # The two rows shown share the grid's height (no scroll bar, most of the viewport).
    qtbot.waitUntil(lambda: not grid.scroll.verticalScrollBar().isVisible(), timeout=2000)
    h = [grid.cell("elastic", d).plot.geometry().height() for d in ("AA", "AP")]
    assert h[0] == pytest.approx(h[1], abs=2)
    assert sum(h) > 0.8 * grid.scroll.viewport().height()
    # A zoom made during the presentation is forgotten when it ends.
    grid.cell("none", "AA").plot.vb.setRange(xRange=(0, 1), yRange=(0, 1), padding=0)

    grid.set_presentation(False)
    qtbot.wait(50)
    assert grid.rows() == names and not grid.presentation()
    assert all(c.plot.isVisible() for c in grid.cells.values())
    assert _look(grid) == before
    for d in names:
        np.testing.assert_allclose(grid.cell("none", d).plot.vb.viewRange(), ranges[d])
    # The normal grid scrolls again: its cells keep their smallest size.
    assert grid.view.minimumHeight() >= 6 * 100


def test_presentation_survives_a_rebuild_and_refuses_unknown_rows(qtbot, grid, solved):
    grid.set_presentation(True, rows=["EF"], scale=1.6)
    solved.set_models(["none", "hinge", "elastic"])
    assert grid.codes == ["none", "hinge", "elastic"]
    assert grid.rows() == ["EF"]
    assert grid.cell("hinge", "EF").plot.isVisible()
    assert not grid.cell("hinge", "PD").plot.isVisible()
    assert grid.cell("elastic", "EF")._text.font().pointSizeF() == pytest.approx(7 * 1.6)
    with pytest.raises(ValueError, match="KNEE"):
        grid.set_presentation(True, rows=["KNEE"])
    with pytest.raises(ValueError, match="scale"):
        grid.set_presentation(True, rows=["EF"], scale=0)
    assert grid.rows() == ["EF"]  # a refused call changed nothing
    grid.set_presentation(False)
    assert all(c.plot.isVisible() for c in grid.cells.values())
    assert grid.cell("elastic", "PD")._text.font().pointSizeF() == pytest.approx(7)
