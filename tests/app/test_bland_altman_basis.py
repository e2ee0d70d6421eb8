"""The Bland-Altman grid on common frames: each column header says how many frames that
model lost to the others, and the points are the frames the statistics were scored on."""

import numpy as np
import pytest

from solver.study.bland_altman import agreement_table, common_frames


@pytest.fixture
def grid(qtbot, solved):
    from app.panels.bland_altman import BlandAltmanGrid

    g = BlandAltmanGrid(solved)
    qtbot.addWidget(g)
    g.resize(1400, 1000)
    g.show()
    qtbot.waitExposed(g)
    return g


def _score_on_common_frames(s, lost_by):
    """What the state does on common frames, with ``lost_by`` missing its first 14 frames."""
    U_cmp, _ = s.comparison()
    s.runs[lost_by].U[:14] = np.nan
    mask, left = common_frames({c: r.U for c, r in s.runs.items()}, U_cmp)
    for run in s.runs.values():
        run.agreement = agreement_table(run.U, U_cmp, frames=mask)
    s.basis = {"frames": "common", "n_frames": s.n_frames(), "n_common": int(mask.sum()),
               "left_out": left, "mask": mask}
    for code in s.models():
        s.sig_result.emit(code)
    return mask, left


def test_headers_show_the_frames_each_model_lost(grid, solved):
    s = solved
    assert grid.header("hinge")[0] == "<b>Hinge</b>"  # nothing lost: a plain header
    mask, left = _score_on_common_frames(s, "parallel")
    assert left["parallel"] == 0 and left["hinge"] == 14
    text, tip = grid.header("hinge")
    assert "−14 fr." in text
    assert f"Statistics on the {mask.sum()} frames every model solved: 14 frames that " \
           "Hinge solved are left out" in tip
    text, tip = grid.header("parallel")
    assert "fr." not in text and "0 frames that Parallel (R2016) solved" in tip
    assert f"scored on the {mask.sum()} of {s.n_frames()} frames every model solved" in \
        grid.title.text()
    # The points are the scored frames, as many as the statistics count.
    for code in s.models():
        a = s.runs[code].agreement["EF"]
        assert grid.n_points(code, "EF") == a.n == mask.sum()
        assert not np.isin(grid.cell(code, "EF").frames, np.flatnonzero(~mask)).any()
        assert grid.cell_values(code, "EF")["bias"] == pytest.approx(a.bias)


def test_own_frames_or_no_basis_keeps_plain_headers(grid, solved):
    s = solved
    s.basis = {"frames": "own", "n_frames": s.n_frames(), "n_common": None,
               "left_out": {c: 0 for c in s.runs}, "mask": None}
    s.sig_result.emit("hinge")
    assert grid.header("hinge") == ("<b>Hinge</b>", "")
    assert "every model solved" not in grid.title.text()
    U_cmp, _ = s.comparison()
    ok = np.all(np.isfinite(s.runs["hinge"].U), axis=1) & np.all(np.isfinite(U_cmp), axis=1)
    assert grid.n_points("hinge", "EF") == ok.sum()


@pytest.mark.skipif(
    not hasattr(__import__("app.state", fromlist=["StudyState"]).StudyState, "_update_basis"),
    reason="needs app/state.py to score the GUI's runs on common frames (issue 10)")
def test_the_gui_scores_every_run_on_the_frames_all_solved(qtbot, shared_data):
    from app.panels.bland_altman import BlandAltmanGrid
    from app.state import StudyState
    from solver.study.run import run_study
    from solver.study.study_file import Study

    path = shared_data / "isb_sta" / "dataSample_NTU_stepUp.mat"
    s = StudyState()
    with qtbot.waitSignal(s.sig_study_loaded, timeout=60000):
        s.load_path(str(path))
    try:
        s.set_models(["hinge", "parallel"])
        s.set_parallel(calibration="mean")  # does not assemble near extension here
        g = BlandAltmanGrid(s)
        qtbot.addWidget(g)
        pending = {"hinge", "parallel"}
        s.sig_result.connect(pending.discard)
        s.run_models()
        qtbot.waitUntil(lambda: not pending, timeout=120000)
        # The same basis and statistics as kneemko run's.
        study = Study.for_trial(path)
        study.settings["models"] = ["hinge", "parallel"]
        study.settings["parallel"]["calibration"] = "mean"
        r = run_study(study)
        lost = r.basis["left_out"]["hinge"]
        assert lost > 0
        assert {k: v for k, v in s.basis.items() if k != "mask"} == r.basis
        for code in ("hinge", "parallel"):
            for dof in ("EF", "IER", "AP"):
                assert s.runs[code].agreement[dof].n == r.runs[code].agreement[dof].n
                assert s.runs[code].agreement[dof].bias == pytest.approx(
                    r.runs[code].agreement[dof].bias, abs=1e-9)
            assert g.n_points(code, "EF") == r.basis["n_common"]
        assert f"−{lost} fr." in g.header("hinge")[0]
        # Without the parallel mechanism the hinge is scored on all its frames again.
        s.set_models(["hinge"])
        assert s.basis["left_out"] == {"hinge": 0}
        assert s.runs["hinge"].agreement["EF"].n > r.basis["n_common"]
        assert "fr." not in g.header("hinge")[0]
    finally:
        s.cancel()
        s.runner.wait(5000)
