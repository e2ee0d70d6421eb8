"""The models x DoFs summary table: the solver's statistics, as the Bland-Altman grid shows them."""

import numpy as np
import pytest

from solver.study.bland_altman import agreement_table


@pytest.fixture
def table(qtbot, solved):
    from app.panels.summary_table import SummaryTable

    t = SummaryTable(solved)
    qtbot.addWidget(t)
    t.resize(1000, 400)
    t.show()
    return t


def test_values_are_the_solvers_statistics(table, solved):
    s = solved
    U_ref, what = s.comparison()
    assert what == "reference"
    mask = s.basis.get("mask")
    assert table.codes == s.models() and len(table.codes) == 7
    assert table.table.rowCount() == 7 and table.table.columnCount() == 12
    for code in s.models():
        run = s.runs[code]
        # Computed again here by the solver from the run's kinematics, on the same frames.
        again = agreement_table(run.U, U_ref, frames=mask)
        for k, dof in enumerate(s.dof_names()):
            shown = table.value(code, dof)
            a = run.agreement[dof]
            assert shown["rmse"] == a.rmse == pytest.approx(again[dof].rmse, abs=1e-12)
            assert shown["bias"] == a.bias == pytest.approx(again[dof].bias, abs=1e-12)
            assert shown["status"] == run.dof_status[k]
            assert table.text(code, dof, "rmse") == f"{a.rmse:.2f}"  # an RMSE is >= 0
            assert float(table.text(code, dof, "bias")) == pytest.approx(a.bias, abs=0.005)


def test_the_same_numbers_as_the_bland_altman_grid(qtbot, table, solved):
    from app.panels.bland_altman import BlandAltmanGrid

    grid = BlandAltmanGrid(solved)
    qtbot.addWidget(grid)
    solved.set_flexion_positive(True)  # both show the bias in the display convention
    try:
        for code in solved.models():
            for dof in solved.dof_names():
                g, t = grid.cell_values(code, dof), table.value(code, dof)
                assert t["rmse"] == pytest.approx(g["rmse"])
                assert t["bias"] == pytest.approx(g["bias"])
        a = solved.runs["none"].agreement["EF"]
        assert table.value("none", "EF")["bias"] == pytest.approx(-a.bias)
        assert table.value("none", "AA")["bias"] == pytest.approx(solved.runs["none"]
                                                                 .agreement["AA"].bias)
        assert "flexion +" in table.title.text()
    finally:
        solved.set_flexion_positive(False)
    assert table.value("none", "EF")["bias"] == pytest.approx(a.bias)


def test_imposed_dofs_are_greyed_and_the_best_rmse_is_bold(table, solved):
    from app.panels.summary_table import IMPOSED_FG

    names = list(solved.dof_names())
    r = table.codes.index("hinge")
    for k, status in enumerate(solved.runs["hinge"].dof_status):
        item = table.table.item(r, 2 * k)
        grey = item.foreground().color() == IMPOSED_FG
        assert grey == (status == "imposed"), (names[k], status)
        assert ("imposed" in item.toolTip()) == (status == "imposed")
    for k, dof in enumerate(names):
        free = {c: table.value(c, dof)["rmse"] for c in table.codes
                if table.value(c, dof)["status"] != "imposed"}
        best = min(free, key=free.get)
        for c in table.codes:
            bold = table.table.item(table.codes.index(c), 2 * k).font().bold()
            assert bold == (c == best), (dof, c)


def test_follows_new_results_cleared_results_and_the_model_choice(qtbot, table, solved):
    s = solved
    # A new elastic result: its row shows the new statistics.
    with qtbot.waitSignal(s.sig_result, timeout=60000,
                          check_params_cb=lambda code: code == "elastic"):
        s.set_w(3e-8, record=False)
    qtbot.waitUntil(lambda: table.value("elastic", "AP")["rmse"]
                    == s.runs["elastic"].agreement["AP"].rmse, timeout=5000)
    # A model dropped: its row goes.
    s.set_models([c for c in s.models() if c != "coupling"])
    assert "coupling" not in table.codes and table.table.rowCount() == 6
    # Results cleared: the rows wait for the next run.
    s.runs.clear()
    s.sig_results_cleared.emit()
    assert table.value("none", "EF") is None
    assert table.text("none", "EF", "rmse") == "–"
    assert np.all([table.value(c, d) is None for c in table.codes for d in s.dof_names()])


def test_is_a_tab_of_the_window(window):
    from app.panels.summary_table import SummaryTable

    titles = {window.tabs.tabText(i): window.tabs.widget(i).widget()
              for i in range(window.tabs.count())}
    assert isinstance(titles["Summary"], SummaryTable)
