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


def test_stale_elastic_results_are_said_in_the_curves_and_the_scene(qtbot, solved):
    from app.panels.curves import KinematicsCurves
    from app.panels.scene3d import Scene3D

    s = solved
    curves, scene = KinematicsCurves(s), Scene3D(s)
    for w in (curves, scene):
        qtbot.addWidget(w)
    for code in s.models():
        curves.update_model(code)
    scene.show_model("elastic")
    assert not curves.is_stale_shown("elastic") and "(stale)" not in scene.label.GetInput()
    S0 = s.stiffness().values
    s.set_stiffness_value(1, 2, 10 * np.sqrt(S0[1, 1] * S0[2, 2]))  # not SPD
    assert curves.is_stale_shown("elastic") and not curves.is_stale_shown("none")
    assert "Elastic (stale)" in curves.legend_entries()
    assert "(stale)" in scene.label.GetInput()
    with qtbot.waitSignal(s.sig_result, timeout=60000,
                          check_params_cb=lambda code: code == "elastic"):
        s.undo()
    assert not curves.is_stale_shown("elastic") and "(stale)" not in scene.label.GetInput()
    scene.shutdown()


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


def test_sensitivity_and_sweep_are_stale_after_elastic_edits(qtbot, solved):
    """The analyses were run around the elastic settings of their time: an edit of S or U0
    makes both stale, of w only the sensitivity (the sweep varies w); a new run is fresh."""
    from app.panels.sensitivity import SensitivityPanel, SweepPanel

    s = solved
    sens, sweep = SensitivityPanel(s), SweepPanel(s)
    for w in (sens, sweep):
        qtbot.addWidget(w)
        w.show()
    with qtbot.waitSignal(s.sig_analysis, timeout=120000):
        s.run_sweep(lo=1e-10, hi=1e-6, n=3)
    with qtbot.waitSignal(s.sig_analysis, timeout=120000):
        s.run_sensitivity(runs=4, seed=1)
    assert not s.stale and sens.stale_label.isHidden() and sweep.stale_label.isHidden()
    with qtbot.waitSignal(s.sig_result, timeout=60000):
        s.set_w(s.settings["elastic"]["w"] * 2)
    assert "sensitivity" in s.stale and "sweep" not in s.stale
    assert not sens.stale_label.isHidden() and "Stale" in sens.stale_label.text()
    with qtbot.waitSignal(s.sig_result, timeout=60000):
        s.set_U0(1, s.U0()[1] + 1.0)
    assert "sweep" in s.stale and not sweep.stale_label.isHidden()
    with qtbot.waitSignal(s.sig_analysis, timeout=120000):
        s.run_sensitivity(runs=4, seed=1)
    assert "sensitivity" not in s.stale and sens.stale_label.isHidden()
    assert "sweep" in s.stale  # not run again


def test_an_exported_report_says_which_results_are_stale(qtbot, window, demo_path, tmp_path):
    import json

    s = window.state
    with qtbot.waitSignal(s.sig_study_loaded, timeout=60000):
        window.open_path(demo_path)
    s.set_models(["none", "elastic"])
    pending = set(s.models())
    s.sig_result.connect(lambda code: pending.discard(code))
    s.run_models()
    qtbot.waitUntil(lambda: not pending, timeout=120000)
    S0 = s.stiffness().values
    s.set_stiffness_value(1, 2, 10 * np.sqrt(S0[1, 1] * S0[2, 2]))  # not SPD
    out = window.export_report(str(tmp_path / "r.html"))
    assert out
    notes = json.loads((tmp_path / "r_results" / "settings.json").read_text())["notes"]
    assert any("Elastic results are stale" in n and "not SPD" in n for n in notes)
    assert "Elastic results are stale" in (tmp_path / "r.html").read_text(encoding="utf-8")
