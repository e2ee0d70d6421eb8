"""Results that no longer match the settings are marked stale everywhere (issue 14).

Before, a stiffness edit that made the matrix non-SPD left the elastic column showing the
previous matrix's results with nothing to say so."""

import numpy as np
import pytest


@pytest.fixture
def views(qtbot, solved):
    from app.panels.bland_altman import BlandAltmanGrid
    from app.panels.summary_table import SummaryTable

    grid, table = BlandAltmanGrid(solved), SummaryTable(solved)
    for w in (grid, table):
        qtbot.addWidget(w)
    return grid, table


def _row_head(table, code):
    return table.table.verticalHeaderItem(table.codes.index(code)).text()


def test_a_non_spd_stiffness_edit_marks_the_elastic_results_stale(qtbot, solved, views):
    grid, table = views
    s = solved
    before = s.runs["elastic"]
    S0 = s.stiffness().values.copy()
    assert not s.stale and not grid.is_stale_shown("elastic")
    # An AA-IER coupling larger than the diagonals allow: not SPD, cannot be solved.
    s.set_stiffness_value(1, 2, 10 * np.sqrt(S0[1, 1] * S0[2, 2]))
    assert not s.stiffness().is_spd()
    assert "not SPD" in s.stale["elastic"]
    assert s.runs["elastic"] is before  # the old results, still shown ...
    assert grid.is_stale_shown("elastic")  # ... said stale in the grid
    assert _row_head(table, "elastic") == "Elastic (stale)"  # and in the summary
    assert not grid.is_stale_shown("none") and _row_head(table, "none") == "None"
    # Undo: the matrix is SPD again and the elastic model is solved again: fresh.
    with qtbot.waitSignal(s.sig_result, timeout=60000,
                          check_params_cb=lambda code: code == "elastic"):
        s.undo()
    assert "elastic" not in s.stale and s.runs["elastic"] is not before
    assert not grid.is_stale_shown("elastic") and _row_head(table, "elastic") == "Elastic"
    assert np.allclose(s.stiffness().values, S0)


def test_mechanism_options_mark_the_parallel_results_stale_until_run(qtbot, solved, views):
    grid, table = views
    s = solved
    s.set_parallel(scale=1.05)
    assert set(s.stale) == {"parallel", "parallel_soft"}
    assert grid.is_stale_shown("parallel") and grid.is_stale_shown("parallel_soft")
    assert "(stale)" in _row_head(table, "parallel")
    pending = {"parallel", "parallel_soft"}
    s.sig_result.connect(lambda code: pending.discard(code))
    s.run_models(["parallel", "parallel_soft"])
    qtbot.waitUntil(lambda: not pending, timeout=120000)
    assert not s.stale
    assert not grid.is_stale_shown("parallel") and "(stale)" not in _row_head(table, "parallel")


def test_without_live_re_solve_an_elastic_edit_is_stale(qtbot, solved, views):
    grid, _ = views
    s = solved
    s.live_elastic = False
    s.set_w(s.settings["elastic"]["w"] * 10)
    assert "press Run" in s.stale["elastic"] and grid.is_stale_shown("elastic")
