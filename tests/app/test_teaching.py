"""The teaching panel (model explanations) and the synthetic-trial dialog."""

from pathlib import Path

import pytest
from PySide6.QtCore import Qt

#: A phrase of each model's equations that the explanation must show (plain text).
EQUATION_FRAGMENTS = {
    "none": "no knee equation",
    "spherical": "rD,thigh − rP,shank = 0",
    "hinge": "wthigh · vshank = Lshank cos θ1",
    "parallel": "|rlig,femur − rlig,tibia|² − d² = 0",
    "parallel_soft": "½ Σk wk (lk − lk0)²",
    "coupling": "fAA(th) = 0.0791 th",
    "elastic": "½ w (U − U0)T S (U − U0)",
}


@pytest.fixture
def panel(qtbot):
    from app.panels.teaching import TeachingPanel
    from app.state import StudyState

    p = TeachingPanel(StudyState())
    qtbot.addWidget(p)
    p.show()
    return p


def test_every_model_is_explained_with_its_dofs_and_source(panel):
    from solver.joint_models import MODELS

    assert panel.codes() == ["none", "spherical", "hinge", "parallel", "parallel_soft",
                             "coupling", "elastic"]
    for row, code in enumerate(panel.codes()):
        panel.list.setCurrentRow(row)  # as a click on the list does
        text = panel.text.toPlainText()
        model = MODELS[code]
        assert model.label in text
        assert "Constrains:" in text
        assert EQUATION_FRAGMENTS[code] in text, code
        assert f"Source: {model.source}" in text
        # one status word per DoF, as the model declares them
        for status in ("free", "imposed", "penalised"):
            n_table = sum(line.rstrip().endswith(status) for line in text.splitlines())
            assert n_table == list(model.dof_status).count(status), (code, status)


def test_numbers_quoted_are_the_solvers(panel):
    panel.select("parallel_soft")
    assert "ACL 1000, PCL 10000, MCL 100, LCL 1" in panel.text.toPlainText()
    panel.select("elastic")
    text = panel.text.toPlainText()
    assert "w = 1e-08" in text and "EF not penalised" in text
    panel.select("coupling")
    assert "+4.8 mm" in panel.text.toPlainText()


def test_synthetic_dialog_offers_the_generator_choices(qtbot, panel):
    from solver.synthetic.generator import KNEE_MODELS
    from solver.synthetic.tasks import TASKS

    qtbot.mouseClick(panel.btn_generate, Qt.LeftButton)
    d = panel.dialog
    assert d.isVisible() and not d.isModal()
    assert [d.task.itemData(i) for i in range(d.task.count())] == list(TASKS)
    assert [d.knee.itemData(i) for i in range(d.knee.count())] == list(KNEE_MODELS)
    assert d.sta_scale() == 1.0 and "literature amplitude" in d.sta_label.text()
    d.sta.setValue(d.sta.maximum())
    assert d.sta_scale() == 2.0 and "2.00" in d.sta_label.text()
    d.sta.setValue(0)
    assert "no artefact" in d.sta_label.text()
    assert panel.open_generator() is d  # one dialog, raised again


def test_synthetic_dialog_generates_and_loads_a_trial(qtbot, state):
    from app.panels.teaching import TeachingPanel

    panel = TeachingPanel(state)
    qtbot.addWidget(panel)
    d = panel.open_generator()
    d.task.setCurrentIndex(d.task.findData("walking"))
    d.set_sta_scale(1.5)
    d.noise.setValue(1.0)
    d.seed.setValue(7)
    d.knee.setCurrentIndex(d.knee.findData("hinge"))
    d.cycles.setValue(1)
    d.run_after.setChecked(True)
    before = state.prepared.trial
    results = []
    state.sig_result.connect(results.append)
    with qtbot.waitSignal(state.sig_study_loaded, timeout=60000):
        qtbot.mouseClick(d.btn_generate, Qt.LeftButton)
        # the files are written off the GUI thread
        assert state.runner.is_running("synthetic") and not d.btn_generate.isEnabled()
    assert state.prepared.trial is not before
    folder = Path(d.folder)
    assert Path(state.prepared.trial.provenance.file).parent == folder
    assert (folder / "study.json").exists() and "walking" in state.settings["name"]
    readme = (folder / "README.md").read_text(encoding="utf-8")
    for setting in ("| task | walking |", "| sta_scale | 1.5 |", "| noise_mm | 1.0 |",
                    "| seed | 7 |", "| knee_model | hinge |", "| n_cycles | 1 |"):
        assert setting in readme
    assert d.btn_generate.isEnabled() and "Loaded" in d.status.text()
    # "solve the chosen models after loading"
    qtbot.waitUntil(lambda: bool(results), timeout=60000)
    # a second trial goes to a new folder; the first is kept for the session
    with qtbot.waitSignal(state.sig_study_loaded, timeout=60000):
        d.run_after.setChecked(False)
        d.generate()
    assert Path(d.folder) != folder and folder.exists()


def test_model_descriptions_show_the_studys_current_values(qtbot, state):
    from app.panels.teaching import TeachingPanel

    panel = TeachingPanel(state)
    qtbot.addWidget(panel)
    panel.select("elastic")
    text = panel.text.toPlainText()
    assert "In this study" in text and "w = 1×10−8" in text.split("In this study")[1]
    state.set_w(2.5e-6)
    state.set_stiffness_value(3, 3, 12345.0)
    text = panel.text.toPlainText().split("In this study")[1]
    assert "w = 2.5×10−6" in text and "1.234×104" in text  # plain text of 10<sup>4</sup>
    assert "U0 = [" in text
    state.set_parallel(calibration="mean")
    panel.select("parallel")
    assert 'calibration pose: "mean"' in panel.text.toPlainText()
    with qtbot.waitSignal(state.sig_result, timeout=60000,
                          check_params_cb=lambda c: c == "parallel"):
        state.run_models(["parallel"])
    text = panel.text.toPlainText()
    assert "calibrated at U = [" in text and "assembles for EF" in text


def test_without_a_study_the_descriptions_are_generic(panel):
    panel.select("elastic")
    assert "In this study" not in panel.text.toPlainText()
