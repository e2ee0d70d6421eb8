"""Issue 11's last GUI pieces on real clinical C3D files of another lab: the trial panel's
subject measurements (a Plug-in Gait file without a leg length or widths refused with the
field highlighted, mended by typing them; bad values refused with the bounds, nothing
changed; the file's values as placeholders), and the comparison named in its own words
in the Bland-Altman grid and the curves' legend (the lab's knee angles, the baseline
model, reference bone poses)."""

import numpy as np
import pytest
from PySide6.QtCore import QSettings

HIGHLIGHT = "#d00000"


@pytest.fixture(autouse=True)
def _private_settings(tmp_path):
    """QSettings() writes under tmp_path: the user's own settings are never touched."""
    for fmt in (QSettings.NativeFormat, QSettings.IniFormat):
        QSettings.setPath(fmt, QSettings.UserScope, str(tmp_path / "user_settings"))


@pytest.fixture
def panels(qtbot, tmp_path):
    """A state with nothing loaded, its trial panel, Bland-Altman grid and curves."""
    from app.panels.bland_altman import BlandAltmanGrid
    from app.panels.curves import KinematicsCurves
    from app.panels.trial import TrialPanel
    from app.recent import RecentFiles
    from app.state import StudyState

    s = StudyState()
    panel = TrialPanel(s, recent=RecentFiles(QSettings(str(tmp_path / "recent.ini"),
                                                       QSettings.IniFormat)))
    grid, curves = BlandAltmanGrid(s), KinematicsCurves(s)
    for w in (panel, grid, curves):
        qtbot.addWidget(w)
    panel.resize(440, 900)
    panel.show()
    yield s, panel, grid, curves
    s.cancel()
    s.runner.wait(10000)


def _loaded(qtbot, s, action):
    with qtbot.waitSignal(s.sig_study_loaded, timeout=120000):
        assert action() is not False


def _refused(qtbot, s, action):
    """Run ``action``; the one error message it gives."""
    errors = []
    s.sig_message.connect(lambda level, text: level == "error" and errors.append(text))
    with qtbot.waitSignal(s.sig_message, timeout=60000,
                          check_params_cb=lambda level, text: level == "error"):
        action()
    qtbot.waitUntil(lambda: not s.runner.is_running("load"), timeout=60000)
    qtbot.wait(50)
    assert len(errors) == 1, errors
    return errors[0]


def _solve(qtbot, s, codes):
    pending = set(codes)
    s.sig_result.connect(lambda code: pending.discard(code))
    s.run_models(codes)
    qtbot.waitUntil(lambda: not pending, timeout=300000)


def _type(panel, key, text):
    """Type ``text`` into a measurement field as a user does (replacing its text)."""
    edit = panel.subject_edits[key]
    edit.selectAll()
    edit.del_()
    edit.insert(text)


def _highlighted(panel):
    return [k for k, e in panel.subject_edits.items() if HIGHLIGHT in e.styleSheet()]


def _no_error_shown(qtbot, s, action):
    """``action`` refuses before preparing: no message to the state, no load started."""
    errors = []
    s.sig_message.connect(lambda level, text: errors.append(text))
    assert action() is False
    assert not s.runner.is_running("load")
    qtbot.wait(20)
    assert errors == []


def test_file_without_leg_length_or_widths_mended_by_typing_them(qtbot, panels,
                                                                  shared_data):
    s, panel, grid, curves = panels
    tennis = str(shared_data / "c3d" / "kineticstoolkit" / "kinematics_tennis_serve_nan.c3d")
    text = _refused(qtbot, s, lambda: panel.open_path(tennis))
    assert "[subject.leg_length_mm]" in text and "leg length" in text
    qtbot.waitUntil(lambda: panel._refused_trial is not None, timeout=60000)
    # The group is opened on the field the refusal names, highlighted; the file has none
    # of the six measurements.
    assert panel.subject_box.isVisibleTo(panel) and panel.subject_body.isVisibleTo(panel)
    assert _highlighted(panel) == ["leg_length_mm"]
    assert "Leg length needed" in panel.subject_message.text()
    assert all(e.placeholderText() == "not in the file" and e.text() == ""
               for e in panel.subject_edits.values())

    # Bad values: one message with the field and the bounds, nothing prepared or changed.
    target = panel._target()
    for bad, shown in (("5", "got 5"), ("abc", "got 'abc'"), ("nan", "got nan")):
        _type(panel, "leg_length_mm", bad)
        _no_error_shown(qtbot, s, panel.apply_subject)
        msg = panel.subject_message.text()
        assert "kinematics_tennis_serve_nan.c3d [subject.leg_length_mm]" in msg
        assert "[300, 1500] mm" in msg and shown in msg and "Nothing was changed" in msg
        assert _highlighted(panel) == ["leg_length_mm"]
        assert s.prepared is None and panel._target() is target
        assert all(v is None for v in target.settings["subject"].values())

    # 900 mm: prepared again, the next missing measurement is named and highlighted
    # and what was typed stays.
    _type(panel, "leg_length_mm", "900")
    text = _refused(qtbot, s, lambda: (panel.subject_apply.click(), True)[1])
    assert "[subject.knee_width_mm]" in text and s.prepared is None
    assert _highlighted(panel) == ["knee_width_mm"]
    assert panel.subject_edits["leg_length_mm"].text() == "900"
    assert panel._target().settings["subject"]["leg_length_mm"] == 900.0

    # The widths too (as a user types them, with the unit): loaded, then solved.
    _type(panel, "knee_width_mm", "100")
    _type(panel, "ankle_width_mm", "70 mm")
    _loaded(qtbot, s, panel.apply_subject)
    assert s.settings["subject"] == {"leg_length_mm": 900.0, "knee_width_mm": 100.0,
                                     "ankle_width_mm": 70.0, "inter_asis_distance_mm": None,
                                     "asis_trochanter_distance_mm": None,
                                     "marker_diameter_mm": None}
    # Davis's hip centre says where its leg length came from.
    assert any("leg length 900 mm, subject.leg_length_mm" in w
               for w in s.prepared.trial.provenance.warnings)
    assert panel.error_frame.isHidden() and _highlighted(panel) == []
    assert "knee width 100 mm" in panel.subject_message.text()
    assert panel.subject_edits["ankle_width_mm"].text() == "70"
    assert "Given here: leg length 900 mm" in panel.subject_summary.text()
    _solve(qtbot, s, ["none"])
    res = s.runs["none"].result
    assert res.converged.sum() > 0.9 * len(res.converged)
    # Neither bone poses nor lab angles: compared with the baseline model, said so.
    assert s.comparison()[1] == "model:none"
    assert "Agreement with the None model (no reference): estimate − baseline" in \
        grid.title.text()
    assert curves.legend_entries() == ["None (baseline)"]
    # The same values again: nothing to prepare.
    _no_error_shown(qtbot, s, panel.apply_subject)


def test_loaded_trial_keeps_its_study_on_bad_values_and_shows_the_files(qtbot, panels,
                                                                         shared_data):
    s, panel, grid, curves = panels
    walk = str(shared_data / "c3d" / "kineticstoolkit" / "walk.c3d")
    _loaded(qtbot, s, lambda: panel.open_path(walk))
    # Collapsed: the file gives what its marker set needs; its values are the placeholders
    # (the leg length is the mean of both legs, as Plug-in Gait takes it).
    assert panel.subject_box.isVisibleTo(panel) and not panel.subject_body.isVisibleTo(panel)
    ph = {k: e.placeholderText() for k, e in panel.subject_edits.items()}
    assert ph["leg_length_mm"] == "from the file: 885"
    assert ph["knee_width_mm"] == "from the file: 109"
    assert ph["ankle_width_mm"] == "from the file: 63"  # the right knee's side
    assert ph["inter_asis_distance_mm"] == "from the file: 227"
    assert ph["marker_diameter_mm"] == "not in the file"
    assert "LLegLength" in panel.subject_edits["leg_length_mm"].toolTip()
    prepared, settings = s.prepared, dict(s.settings["subject"])
    for key, bad, bounds in (("knee_width_mm", "12", "[40, 250] mm"),
                             ("marker_diameter_mm", "14,5 cm", "[3, 40] mm")):
        _type(panel, key, bad)
        _no_error_shown(qtbot, s, panel.apply_subject)
        msg = panel.subject_message.text()
        assert f"walk.c3d [subject.{key}]" in msg and bounds in msg
        assert _highlighted(panel) == [key] and panel.subject_body.isVisibleTo(panel)
        assert s.prepared is prepared and s.settings["subject"] == settings
        _type(panel, key, "")
    # Revert shows the measurements in use again.
    _type(panel, "knee_width_mm", "77")
    panel.revert_subject()
    assert panel.subject_edits["knee_width_mm"].text() == "" and _highlighted(panel) == []


def test_a_measurement_typed_over_the_files_moves_the_knee_centre(qtbot, panels,
                                                                   shared_data):
    s, panel, grid, curves = panels
    walk = str(shared_data / "c3d" / "kineticstoolkit" / "walk.c3d")
    _loaded(qtbot, s, lambda: panel.open_path(walk))
    before = s.prepared.trial.marker("RKJC (chord)")
    _type(panel, "knee_width_mm", "140")
    _loaded(qtbot, s, panel.apply_subject)
    assert s.settings["subject"]["knee_width_mm"] == 140.0
    moved = np.linalg.norm(s.prepared.trial.marker("RKJC (chord)") - before, axis=1)
    assert np.nanmin(moved) > 0.01  # (140 - 109) / 2 mm further along the chord


def test_lab_angles_named_in_the_grid_and_the_curves(qtbot, panels, shared_data):
    s, panel, grid, curves = panels
    walk = str(shared_data / "c3d" / "kineticstoolkit" / "walk.c3d")
    _loaded(qtbot, s, lambda: panel.open_path(walk))
    label = s.comparison_label()
    assert s.comparison()[1] == "lab" and label.startswith("lab model (")
    title = grid.title.text()
    assert title.startswith(f"Agreement with the {label}: estimate − lab")
    assert "reference" not in title.replace("not a bone reference", "")
    s.set_models(["none", "hinge"])
    _solve(qtbot, s, ["none", "hinge"])
    left = grid.cell("none", "EF").plot.getAxis("left").labelText
    bottom = grid.cell("hinge", "EF").plot.getAxis("bottom").labelText
    assert "est − lab" in left and bottom.startswith("lab EF")
    for code in ("none", "hinge"):
        # Rotations: the lab's values and the statistics; displacements: not given.
        assert grid.n_points(code, "EF") == s.runs[code].agreement["EF"].n > 100
        assert grid.cell_title(code, "EF").startswith("b ")
        for dof in ("LM", "AP", "PD"):
            assert "not given by the lab model" in grid.cell_title(code, dof)
            assert grid.n_points(code, dof) == 0
    # The curves' black line is the lab's, named by its model and output.
    entries = curves.legend_entries()
    inner = label[label.find("(") + 1:label.rfind(")")]
    assert entries == [f"Lab ({inner})", "None", "Hinge"]
    assert "Reference" not in curves.legend.text()
    assert curves.legend.toolTip() == f"Compared with: {label}"

    # The study asks for the baseline (the lab's angles are then not read): the baseline
    # model is named, and displacements are compared with it.
    from solver.study.study_file import Study

    study = Study.for_trial(walk, models=["none", "hinge"], comparison="baseline")
    _loaded(qtbot, s, lambda: s.load(study))
    assert s.comparison()[1] == "model:none"
    assert grid.title.text().startswith("Agreement with the None model (no reference): "
                                        "estimate − baseline")
    _solve(qtbot, s, ["none", "hinge"])
    assert curves.legend_entries() == ["None (baseline)", "Hinge"]
    assert "est − base" in grid.cell("none", "LM").plot.getAxis("left").labelText
    assert grid.cell_values("hinge", "LM")["rmse"] == pytest.approx(
        s.runs["hinge"].agreement["LM"].rmse)
    assert "not given" not in grid.cell_title("hinge", "LM")
    assert grid.n_points("hinge", "LM") > 100


def test_reference_bone_poses_keep_their_words(qtbot, solved, tmp_path):
    from app.panels.bland_altman import BlandAltmanGrid
    from app.panels.curves import KinematicsCurves
    from app.panels.trial import TrialPanel
    from app.recent import RecentFiles

    grid, curves = BlandAltmanGrid(solved), KinematicsCurves(solved)
    panel = TrialPanel(solved, recent=RecentFiles(QSettings(str(tmp_path / "recent.ini"),
                                                            QSettings.IniFormat)))
    for w in (grid, curves, panel):
        qtbot.addWidget(w)
    # The demo's marker set computes no joint centre: no measurements to ask for.
    assert not panel.subject_box.isVisibleTo(panel)
    assert solved.comparison()[1] == "reference"
    assert grid.title.text().startswith("Agreement with the reference bone poses: "
                                        "estimate − reference")
    assert curves.legend_entries()[0] == "Reference"
    assert not any("not given" in grid.cell_title(c, "AP") for c in solved.models())
