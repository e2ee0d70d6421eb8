"""The trial panel's static trial, marker-set and side controls on real clinical C3D
files of other labs: a cluster walk refused for want of its static, mended in the panel
(static attached, clusters preset chosen), solved; bad statics refused with one message
while the loaded study stays; a Plug-in Gait walk opened with no mapping step and
compared with the lab's own knee angles."""

import os

import numpy as np
import pytest
from PySide6.QtCore import QSettings


@pytest.fixture(autouse=True)
def _private_settings(tmp_path):
    """QSettings() writes under tmp_path: the user's own settings are never touched."""
    for fmt in (QSettings.NativeFormat, QSettings.IniFormat):
        QSettings.setPath(fmt, QSettings.UserScope, str(tmp_path / "user_settings"))


@pytest.fixture
def empty(qtbot, tmp_path):
    """A state with nothing loaded and its trial panel."""
    from app.panels.trial import TrialPanel
    from app.recent import RecentFiles
    from app.state import StudyState

    s = StudyState()
    panel = TrialPanel(s, recent=RecentFiles(QSettings(str(tmp_path / "recent.ini"),
                                                       QSettings.IniFormat)))
    qtbot.addWidget(panel)
    panel.resize(440, 1400)
    panel.show()
    yield s, panel
    s.cancel()
    s.runner.wait(10000)


def _loaded(qtbot, s, action):
    with qtbot.waitSignal(s.sig_study_loaded, timeout=120000):
        action()


def _refused(qtbot, s, action):
    """Run ``action``; the error message it gives (exactly one)."""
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


def test_static_attached_in_the_panel_then_bad_statics_and_clearing(qtbot, empty, tmp_path,
                                                                    shared_data):
    s, panel = empty
    folder = shared_data / "c3d" / "c3d_org"
    walking = str(folder / "Walking_Hybrid_1_1.c3d")
    standing = str(folder / "Standing_Hybrid_1.c3d")
    # Alone, the cluster walk cannot be built: its marker set needs a static trial.
    text = _refused(qtbot, s, lambda: panel.open_path(walking))
    assert "Walking_Hybrid_1_1.c3d" in text and "static" in text and "\n" not in text
    assert s.prepared is None and panel.last_error.endswith(text)
    # The controls now act on the refused trial, whose labels are read in the background.
    qtbot.waitUntil(lambda: panel._refused_trial is not None, timeout=60000)
    assert not panel.target_label.isHidden() and "Walking_Hybrid_1_1.c3d" in \
        panel.target_label.text()
    assert panel.static_button.isEnabled() and panel.static_label.text() == "none"
    assert panel.map_button.isEnabled()  # it has markers: they can be mapped by hand
    assert panel.side_combo.isVisibleTo(panel)  # both legs carry clusters
    combo = panel.marker_set_combo
    assert "detected: 4-marker thigh and shank clusters" in combo.itemText(0)
    # The generic clusters preset, then the static its landmarks come from.
    k = combo.findData("preset:clusters_generic")
    assert k > 0
    combo.setCurrentIndex(k)
    text = _refused(qtbot, s, lambda: combo.activated.emit(k))
    assert "landmarks" in text and s.prepared is None
    assert panel._target().settings["marker_set"] == "preset:clusters_generic"
    _loaded(qtbot, s, lambda: panel.attach_static(standing))
    assert s.prepared.route == "static" and s.prepared.trial.static is not None
    assert s.settings["static"] == standing
    assert s.settings["marker_set"] == "preset:clusters_generic"
    assert panel.error_frame.isHidden() and panel.target_label.isHidden()
    assert panel.static_label.text() == "Standing_Hybrid_1.c3d"
    assert panel.static_button.text() == "Change…" and panel.static_clear_button.isEnabled()
    assert combo.currentData() == "preset:clusters_generic"
    assert "attached" in panel.build_message.text() and panel.build_busy.isHidden()
    # Harrington's hip centre from the static's pelvis markers tracks the thigh.
    assert any("Harrington 2007" in n for n in s.prepared.notes)
    _solve(qtbot, s, ["none", "hinge"])
    # The same solutions as kneemko run ... --static ... --marker-set clusters_generic.
    from solver.study.run import run_study

    cli = run_study(s.study, models=["none", "hinge"])
    for code in ("none", "hinge"):
        res = s.runs[code].result
        assert res.converged.sum() == cli.runs[code].result.converged.sum() > 400
        np.testing.assert_allclose(s.runs[code].U, cli.runs[code].U, atol=1e-6)
        assert np.isfinite(s.runs[code].U[res.converged]).all()
    assert s.comparison()[1] == "model:none"
    assert s.comparison_label() == "model none (no reference)"
    assert panel.comparison_label.text() == "model none (no reference)"
    assert s.runs["hinge"].agreement is not None
    # A run's warnings reach the panel's warnings area.
    s.runs["hinge"].warnings = ["warning: hinge: questionable results: the knee "
                                "hyperextends by more than 20 deg"]
    s.sig_result.emit("hinge")
    assert any(w.startswith("Hinge: questionable results") for w in panel.warnings())
    assert "warning" in panel.warnings_summary.text()

    prepared, runs = s.prepared, dict(s.runs)

    def unchanged():
        assert s.prepared is prepared and s.runs.keys() == runs.keys()
        assert s.settings["static"] == standing
        assert panel.static_label.text() == "Standing_Hybrid_1.c3d"
        assert "Nothing was changed" in panel.build_message.text()
        assert panel.build_busy.isHidden()

    # A static that does not exist: one message naming it, nothing changed.
    missing = str(tmp_path / "gone" / "Standing.c3d")
    text = _refused(qtbot, s, lambda: panel.attach_static(missing))
    assert missing in text and "not found" in text
    assert panel.last_error == text
    unchanged()
    # A damaged one likewise, and no traceback.
    bad = tmp_path / "Standing_broken.c3d"
    bad.write_bytes(open(standing, "rb").read()[:700])
    text = _refused(qtbot, s, lambda: panel.attach_static(str(bad)))
    assert "Standing_broken.c3d" in text and "Traceback" not in text
    unchanged()
    assert panel._target() is s.study  # the loaded study, not the refused variant
    # Without its static this trial cannot be built again: refused, the study stays.
    text = _refused(qtbot, s, panel.clear_static)
    assert "landmarks" in text
    unchanged()
    # The other knee of the same files.
    _loaded(qtbot, s, lambda: panel.set_side("left"))
    assert s.prepared.trial.side == "left" and s.settings["static"] == standing
    assert panel.side_combo.currentData() == "left"
    assert all(lab.startswith("L_") for lab in s.prepared.model.marker_names
               if not lab.startswith(("LHJC", "RHJC")))


def test_plug_in_gait_walk_opens_with_no_mapping_and_its_lab_angles(qtbot, empty,
                                                                   shared_data):
    s, panel = empty
    walk = str(shared_data / "c3d" / "kineticstoolkit" / "walk.c3d")
    _loaded(qtbot, s, lambda: panel.open_path(walk))
    assert panel.error_frame.isHidden()
    assert "detected: Plug-in Gait lower body" in panel.marker_set_combo.itemText(0)
    assert panel.marker_set_combo.currentIndex() == 0
    assert panel.static_label.text() == "none" and not panel.static_clear_button.isEnabled()
    # Compared with the lab's knee angles, said so everywhere.
    U, what = s.comparison()
    assert what == "lab" and U is s.prepared.U_reference
    label = s.comparison_label()
    assert label.startswith("lab model (") and label.endswith("not a bone reference")
    assert panel.comparison_label.text() == label
    assert "not a bone reference" in panel.info["reference"].text()
    assert panel.map_button.isEnabled()  # every trial with markers can be mapped
    assert panel.side_combo.isVisibleTo(panel)
    own = "no static trial: calibrated on the trial's own"
    assert any(n.startswith(own) for n in s.prepared.notes)
    assert any("further apart" in w for w in panel.warnings())  # a prepared warning
    # How the joint centres were computed is a note, not a warning to check.
    assert not any("joint centre by" in w for w in panel.warnings())
    notes = [panel.warnings_list.item(k).toolTip() for k in range(panel.warnings_list.count())]
    assert any(n.startswith("RHJC (Davis 1991): hip joint centre by") for n in notes)
    # Attach a static (here the walk itself), then clear it: back to its own frames.
    _loaded(qtbot, s, lambda: panel.attach_static(walk))
    assert s.prepared.trial.static is not None
    assert not any(n.startswith(own) for n in s.prepared.notes)
    assert panel.static_label.text() == "walk.c3d"
    _loaded(qtbot, s, panel.clear_static)
    assert s.settings["static"] is None and s.prepared.trial.static is None
    assert any(n.startswith(own) for n in s.prepared.notes)
    assert panel.static_label.text() == "none" and "cleared" in panel.build_message.text()
    assert s.comparison()[1] == "lab"


def test_marker_set_from_a_file_and_a_bad_file_refused_before_preparing(
        qtbot, empty, tmp_path, shared_data, monkeypatch):
    from app.panels import trial as trial_panel
    from solver.trials.marker_sets import MarkerSet

    s, panel = empty
    walk = str(shared_data / "c3d" / "kineticstoolkit" / "walk.c3d")
    _loaded(qtbot, s, lambda: panel.open_path(walk))
    prepared = s.prepared
    bad = tmp_path / "mine.json"
    bad.write_text('{"format": "kneemko-marker-set", "tracking": {"thigh": []}}')
    assert not panel.set_marker_set(str(bad))
    assert "mine.json" in panel.last_error and "tracking" in panel.last_error
    assert not s.runner.is_running("load") and s.prepared is prepared
    assert s.settings["marker_set"] is None and panel.marker_set_combo.currentIndex() == 0
    assert os.path.exists(bad)  # the user's file is left as it was
    # "from file…" with a good file: prepared with it, and listed by its name.
    mine = tmp_path / "lab_pig.json"
    MarkerSet.preset("plugin_gait_lower_body").save(mine)
    monkeypatch.setattr(trial_panel.QFileDialog, "getOpenFileName",
                        lambda *a, **k: (str(mine), ""))
    combo = panel.marker_set_combo
    k = combo.findText("from file…")
    _loaded(qtbot, s, lambda: combo.activated.emit(k))
    assert s.settings["marker_set"] == str(mine)
    assert combo.currentText() == "file: lab_pig.json" and combo.currentData() == str(mine)
    assert "Plug-in Gait" in panel.info["marker_set"].text()
    # Back to the detected preset.
    _loaded(qtbot, s, lambda: combo.activated.emit(0))
    assert s.settings["marker_set"] is None


def test_window_export_of_a_lab_compared_walk_says_lab(qtbot, tmp_path, shared_data):
    """The GUI's Export writes what kneemko run would: compared with the lab's angles,
    with the method record (route, comparison) and the runs' calibration."""
    import json

    from app.main_window import MainWindow

    w = MainWindow(session_folder=str(tmp_path / "session"))
    qtbot.addWidget(w)
    w.show()
    s = w.state
    try:
        _loaded(qtbot, s, lambda: w.open_path(str(shared_data / "c3d" / "kineticstoolkit"
                                                  / "walk.c3d")))
        s.set_models(["none", "hinge"])
        _solve(qtbot, s, ["none", "hinge"])
        report = w.export_report(str(tmp_path / "walk.html"))
        assert report and os.path.exists(report)
        folder = tmp_path / "walk_results"
        stats = json.loads((folder / "statistics.json").read_text())
        assert stats["compared_with"] == "lab"
        # Scored like kneemko run: on the frames both models solved (angles only).
        basis = stats["basis"]
        assert basis["frames"] == "common" and set(basis["left_out"]) == {"none", "hinge"}
        assert basis == {k: v for k, v in s.basis.items() if k != "mask"}
        assert stats["statistics"]["hinge"]["EF"]["n"] == basis["n_common"] > 200
        method = json.loads((folder / "method.json").read_text())
        assert method["route"] == "static" and method["comparison"]["kind"] == "lab"
        assert method["comparison"]["label"] == s.comparison_label()
        # Flexion follows Nexus's (the acceptance of issue 11: |r| >= 0.97).
        for code in ("none", "hinge"):
            assert stats["statistics"][code]["EF"]["r2"] >= 0.97 ** 2
    finally:
        s.cancel()
        s.runner.wait(10000)
