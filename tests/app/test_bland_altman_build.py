"""The Bland-Altman grid's cells: what is made before any result, and the axes' values."""

import numpy as np
import pytest


@pytest.fixture
def grid(qtbot, state):
    from app.panels.bland_altman import BlandAltmanGrid

    g = BlandAltmanGrid(state)
    qtbot.addWidget(g)
    g.resize(1400, 1000)
    g.show()
    qtbot.waitExposed(g)
    return g


def _axes(grid, code, dof):
    plot = grid.cell(code, dof).plot
    return plot.getAxis("left"), plot.getAxis("bottom")


def test_points_lines_and_ticks_come_with_the_first_result(qtbot, grid, state):
    names = state.dof_names()
    # Before any result: no points or lines made, the axes draw only their line.
    assert not any(c.has_items() for c in grid.cells.values())
    assert all(ax.blank for c in grid.cells.values() for ax in c.plot.axes.values())
    assert "waiting" in grid.cell_title("hinge", "EF")
    with qtbot.waitSignal(state.sig_result, timeout=60000):
        state.run_models(["hinge"])
    # The hinge's column has its points and lines; every row's axes have their ticks.
    for code in state.models():
        for dof in names:
            cell = grid.cell(code, dof)
            assert cell.has_items() == (code == "hinge")
            assert not any(ax.blank for ax in cell.plot.axes.values())
    a = state.runs["hinge"].agreement["AA"]
    assert grid.n_points("hinge", "AA") == a.n > 0
    assert grid.cell("hinge", "AA").bias.value() == pytest.approx(
        state.display_U(np.ones(6))[1] * a.bias)
    assert grid.n_points("none", "AA") == 0  # asking makes them, empty
    # Results cleared: the points go, the axes draw their line again.
    state.runs.clear()
    state.sig_results_cleared.emit()
    assert grid.n_points("hinge", "AA") == 0
    assert all(ax.blank for c in grid.cells.values() for ax in c.plot.axes.values())


def test_only_the_first_column_numbers_the_shared_y_axis(grid, state):
    for k, dof in enumerate(state.dof_names()):
        for j, code in enumerate(state.models()):
            left, bottom = _axes(grid, code, dof)
            assert left.style["showValues"] == (j == 0)
            assert bottom.style["showValues"]
            assert bool(left.labelText) == (j == 0)
        # The row's y range is one: every cell follows the first column's.
        first = grid.cell(state.models()[0], dof).plot.vb
        first.setRange(yRange=(-3.0 - k, 2.0), padding=0)
        for code in state.models():
            y = grid.cell(code, dof).plot.vb.viewRange()[1]
            np.testing.assert_allclose(y, (-3.0 - k, 2.0), atol=1e-9)


def test_small_ranges_are_numbered_as_they_are(qtbot, grid):
    # pyqtgraph's automatic SI prefix showed a range within +-1 mm as "(x0.001)" with
    # ticks x1000 ("100" for 0.1 mm): an exact recovery's tiny errors read as large.
    vb = grid.cell("none", "LM").plot.vb
    vb.setRange(xRange=(-0.4, 0.4), yRange=(-2e-6, 3e-6), padding=0)
    qtbot.wait(20)
    left, bottom = _axes(grid, "none", "LM")
    for ax in (left, bottom):
        assert "(x" not in ax.labelString()
        assert ax.autoSIPrefixScale == 1.0
    assert bottom.tickStrings([0.1, 0.2], bottom.autoSIPrefixScale, 0.1) == ["0.1", "0.2"]
    assert left.labelString().endswith("LM: est − ref (mm) </span>")
