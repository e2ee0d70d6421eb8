"""Guided experiments in the teaching tab: each shipped scenario run end to end, headless,
and its promises checked against the state's statistics."""

import html
import json
import subprocess
import sys

import pytest
from PySide6.QtCore import Qt

from solver.teaching.scenarios import DOF_GROUPS, settings_at, shipped

SCENARIOS = sorted(shipped())
#: What "recovers the truth" means on an exact trial (no artefact, no noise, a perfect
#: reference): full-precision markers (TRC), as the synthetic-trial dialog promises.
EXACT = 1e-6


def exact_promises(sc):
    """(model, dofs, step) of the promises that a model recovers an exact trial's truth."""
    out = []
    for p in sc["expect"]:
        step = p.get("step", len(sc["steps"]))
        settings = settings_at(sc, step)
        syn = settings["synthetic"]
        exact = (syn["sta_scale"] == 0 and syn["noise_mm"] == 0
                 and list(syn["reference_error"]) == [0.0, 0.0])
        if exact and p.get("rmse_max", 1.0) <= 1e-4:
            out.append((p["model"], DOF_GROUPS.get(p["dof"], (p["dof"],)), step))
    return out


def test_the_exact_recovery_promises_are_found():
    found = {name: exact_promises(sc) for name, sc in shipped().items()}
    assert len(found["1_spherical_truth.json"]) == 3
    assert [m for m, _, s in found["2_sta_step_by_step.json"]] == ["none"]
    assert found["3_elastic_w.json"] == [] and found["4_absurd_stiffness.json"] == []
    assert len(found["5_parallel_calibration.json"]) == 1  # the model from the reference
    assert sum(len(v) for v in found.values()) == 8


@pytest.fixture
def panel(qtbot):
    from app.panels.teaching import TeachingPanel
    from app.state import StudyState

    state = StudyState()
    p = TeachingPanel(state)
    qtbot.addWidget(p)
    p.show()
    yield p
    state.cancel()
    state.runner.wait(5000)


def _wait_solved(qtbot, view, step):
    with qtbot.waitSignal(view.runner.sig_solved, timeout=120000,
                          check_params_cb=lambda s: s == step):
        pass


@pytest.mark.parametrize("name", SCENARIOS)
def test_each_shipped_scenario_runs_and_keeps_its_promises(qtbot, panel, name):
    view = panel.experiments
    state = view.state
    panel.tabs.setCurrentWidget(view)  # as a click on the tab: the list is read
    view.select(name)
    sc = view.scenarios[name]
    assert sc["title"] in view.goal.toPlainText()
    assert not view.btn_next.isEnabled()  # nothing set up yet
    with qtbot.waitSignal(view.runner.sig_solved, timeout=120000):
        qtbot.mouseClick(view.btn_setup, Qt.LeftButton)
    # one click: the scenario's synthetic trial, its models, solved
    assert state.prepared is not None
    assert state.models() == [m for m in state.known_models() if m in sc["setup"]["models"]]
    assert set(view.runner.stats[0]) == set(state.models())
    setup = sc["setup"]["synthetic"]
    readme = (view.runner.folder + "/README.md")
    text = open(readme, encoding="utf-8").read()
    assert f"| knee_model | {setup['knee_model']} |" in text
    for k in range(1, len(sc["steps"]) + 1):
        assert view.btn_next.isEnabled()
        with qtbot.waitSignal(view.runner.sig_solved, timeout=120000):
            qtbot.mouseClick(view.btn_next, Qt.LeftButton)
        step = sc["steps"][k - 1]
        assert view.step_label.text() == f"Step {k} of {len(sc['steps'])}"
        assert html.escape(step["look"]) in view.step_text.text()
        assert view.answer.text() == ""
        qtbot.mouseClick(view.btn_answer, Qt.LeftButton)
        assert html.escape(step["answer"]) in view.answer.text()
        # each step's settings are in the state
        w = step["do"].get("elastic", {}).get("w")
        if w is not None:
            assert state.settings["elastic"]["w"] == w
        cal = step["do"].get("parallel", {}).get("calibration")
        if cal is not None:
            assert state.settings["parallel"]["calibration"] == cal
    assert not view.btn_next.isEnabled()
    assert not view.runner.failures
    results = view.runner.promises()
    assert len(results) == len(sc["expect"])
    bad = [text for _, ok, text in results if not ok]
    assert not bad, bad
    assert view.checks.text().count("✓") == len(sc["expect"])
    # "Recovers the truth" is exact: the trial's markers in full precision (a C3D's
    # 32-bit floats alone leave ~1e-5 deg/mm).
    for model, dofs, step in exact_promises(sc):
        worst = max(view.runner.stats[step][model][d] for d in dofs)
        assert worst <= EXACT, (model, dofs, step, worst)
    assert state.prepared.U_truth is not None  # the truth drawn (ghosts, curves)


def test_previous_step_gives_back_its_settings_and_numbers(qtbot, panel):
    view = panel.experiments
    state = view.state
    view.select("4_absurd_stiffness.json")
    with qtbot.waitSignal(view.runner.sig_solved, timeout=120000):
        view.set_up()
    first = view.runner.stats[0]["elastic"]["LM"]
    S0 = state.stiffness().values.copy()
    with qtbot.waitSignal(view.runner.sig_solved, timeout=120000):
        qtbot.mouseClick(view.btn_next, Qt.LeftButton)
    assert state.stiffness().values[3, 3] == 1e6
    study = state.study
    with qtbot.waitSignal(view.runner.sig_solved, timeout=120000):
        qtbot.mouseClick(view.btn_prev, Qt.LeftButton)
    assert state.study is study  # no new trial: only S changed
    assert (state.stiffness().values == S0).all()
    assert view.runner.stats[0]["elastic"]["LM"] == pytest.approx(first, rel=1e-6)
    assert view.step_label.text() == "Setup" and not view.btn_prev.isEnabled()


def test_a_teachers_file_is_listed_and_a_bad_one_named(qtbot, panel, tmp_path):
    view = panel.experiments
    panel.tabs.setCurrentWidget(view)
    doc = json.loads(json.dumps(shipped()["2_sta_step_by_step.json"]))
    doc["title"] = "My lecture"
    good = tmp_path / "lecture.json"
    good.write_text(json.dumps(doc), encoding="utf-8")
    n = view.list.count()
    assert view.open_file(str(good))["title"] == "My lecture"
    assert view.list.count() == n + 1 and view.current()["title"] == "My lecture"
    doc["steps"][0]["do"] = {"synthetic": {"sta_scale": "high"}}
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps(doc), encoding="utf-8")
    assert view.open_file(str(bad)) is None
    assert view.list.count() == n + 1
    assert view.status.text().startswith(f"{bad} [steps.1.do.synthetic.sta_scale]")


def test_the_list_is_read_when_the_tab_is_first_shown(qtbot, panel):
    view = panel.experiments
    assert view.list.count() == 0 and not view.btn_setup.isEnabled()
    panel.tabs.setCurrentWidget(view)
    assert view.names() == SCENARIOS and view.btn_setup.isEnabled()
    assert view.current() is view.scenarios[SCENARIOS[0]]


def test_building_the_teaching_panel_imports_no_scipy():
    """The scenarios are validated with the synthetic generator's choices, and
    ``solver.synthetic`` imports scipy (about 1 s of the window's start)."""
    code = ("import sys\n"
            "from app.environment import headless_environment\n"
            "headless_environment()\n"
            "from PySide6.QtWidgets import QApplication\n"
            "app = QApplication([])\n"
            "from app.state import StudyState\n"
            "from app.panels.teaching import TeachingPanel\n"
            "TeachingPanel(StudyState())\n"
            "print('scipy' in sys.modules)\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=120, check=True).stdout
    assert out.strip().splitlines()[-1] == "False"


def test_presentation_text_is_larger_and_back(panel):
    view = panel.experiments
    normal = view.step_text.font().pointSizeF()
    view.set_presentation(True)
    assert view.presentation()
    assert view.step_text.font().pointSizeF() == pytest.approx(normal * 1.6)
    assert view.goal.font().pointSizeF() > normal
    view.set_presentation(True)  # twice: not 1.6 squared
    assert view.step_text.font().pointSizeF() == pytest.approx(normal * 1.6)
    view.set_presentation(False)
    assert view.step_text.font().pointSizeF() == pytest.approx(normal)
