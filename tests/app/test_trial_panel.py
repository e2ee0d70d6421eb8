"""The trial panel: information, time window and conditioning, refusals, recent files,
and mapping the markers of a file that no marker-set preset matches."""

import os

import numpy as np
import pytest
from PySide6.QtCore import QSettings, Qt


@pytest.fixture(autouse=True)
def _private_settings(tmp_path):
    """QSettings() writes under tmp_path: the user's own settings are never touched."""
    for fmt in (QSettings.NativeFormat, QSettings.IniFormat):
        QSettings.setPath(fmt, QSettings.UserScope, str(tmp_path / "user_settings"))


@pytest.fixture
def recent(tmp_path):
    from app.recent import RecentFiles

    return RecentFiles(QSettings(str(tmp_path / "recent.ini"), QSettings.IniFormat))


@pytest.fixture
def panel(qtbot, state, recent):
    from app.panels.trial import TrialPanel

    p = TrialPanel(state, recent=recent)
    qtbot.addWidget(p)
    p.resize(440, 1400)
    p.show()
    return p


def _apply_and_wait(qtbot, panel):
    with qtbot.waitSignal(panel.state.sig_study_loaded, timeout=60000):
        qtbot.mouseClick(panel.apply_button, Qt.LeftButton)


def test_demo_information(panel):
    i = panel.info
    # 60 Hz markers, the reference at 30 Hz: the frames solved and those compared.
    assert i["frames"].text() == "169 frames (85 compared)"
    assert i["rate"].text() == "60 Hz"
    assert i["thigh"].text().startswith("6: TH1, TH2, TH3, TH4, LE, ME")
    assert i["shank"].text().startswith("4: FH, TT, LM, MM")
    assert "30 Hz" in i["reference"].text() and "85 frames" in i["reference"].text()
    assert i["duration"].text() == "2.800 s"
    assert i["side"].text() == "right"
    assert "mm" in i["units"].text()
    assert i["events"].text().count("\n") == 4 and "Right Foot Off  0.868 s" in i["events"].text()
    assert "R2016 10-marker set" in i["marker_set"].text()
    assert panel.gap_table.rowCount() == 10
    assert panel.gaps_summary.text() == "No gaps in any marker."
    texts = [panel.warnings_list.item(k).text() for k in range(panel.warnings_list.count())]
    assert any("virtual point" in t for t in texts)  # the notes of preparing the study
    # Every trial with markers can be mapped by hand, even one a preset assigned.
    assert panel.map_button.isEnabled() and panel._map_study is panel.state.study
    assert panel.comparison_label.text() == "reference bone poses"
    assert panel.error_frame.isHidden()


def test_crop_to_frames_reloads_and_records_the_conditioning(qtbot, panel):
    s = panel.state
    panel.frames_radio.setChecked(True)
    panel.first_spin.setValue(10)
    panel.last_spin.setValue(100)
    assert "91 frames" in panel.frames_times.text()
    _apply_and_wait(qtbot, panel)
    assert s.prepared.trial.n_frames == 91
    assert s.settings["conditioning"]["crop"] == [10, 100]
    assert any("cropped to frames 10..100" in c for c in s.prepared.trial.provenance.conditioning)
    from app.panels.frames import frames_text

    assert panel.info["frames"].text().startswith("91 frames (")
    assert panel.info["frames"].text() == frames_text(s.prepared)  # the status bar's words
    assert "cropped to frames 10..100" in panel.info["conditioning"].text()
    # The controls still speak of the whole trial's frames.
    assert panel.frames_radio.isChecked()
    assert (panel.first_spin.value(), panel.last_spin.value()) == (10, 100)
    assert panel.last_spin.maximum() == 168
    assert panel.start_event.count() == 5
    # Back to the whole trial.
    panel.whole_radio.setChecked(True)
    _apply_and_wait(qtbot, panel)
    assert s.prepared.trial.n_frames == 169
    assert s.settings["conditioning"]["crop"] is None


def test_invalid_crop_is_refused_inline_without_reloading(qtbot, panel):
    s = panel.state
    before = s.prepared
    loaded = []
    s.sig_study_loaded.connect(lambda: loaded.append(1))
    panel.frames_radio.setChecked(True)
    panel.first_spin.setValue(50)
    panel.last_spin.setValue(20)
    qtbot.mouseClick(panel.apply_button, Qt.LeftButton)
    assert not s.runner.is_running("load")
    assert not panel.window_message.isHidden()
    assert "before the first frame" in panel.window_message.text()
    assert "border" in panel.last_spin.styleSheet()
    qtbot.wait(200)
    assert not loaded and s.prepared is before
    assert s.settings["conditioning"]["crop"] is None
    # Editing clears the message.
    panel.last_spin.setValue(60)
    assert panel.window_message.isHidden()


def test_lowpass_apply_and_invalid_cutoff(qtbot, panel):
    s = panel.state
    before = s.prepared.markers.copy()
    panel.lowpass_check.setChecked(True)
    panel.lowpass_spin.setValue(40.0)  # above half the 60 Hz rate
    qtbot.mouseClick(panel.apply_button, Qt.LeftButton)
    assert not s.runner.is_running("load")
    assert "below 30 Hz" in panel.window_message.text()
    panel.lowpass_spin.setValue(6.0)
    panel.fill_check.setChecked(True)
    panel.fill_spin.setValue(5)
    _apply_and_wait(qtbot, panel)
    c = s.settings["conditioning"]
    assert c["lowpass_hz"] == pytest.approx(6.0) and c["fill_gaps"] == 5
    cond = " ".join(s.prepared.trial.provenance.conditioning)
    assert "low-pass" in cond and "cut-off 6.0 Hz" in cond and "filled gaps" in cond
    assert s.prepared.markers.shape == before.shape
    assert not np.allclose(s.prepared.markers, before)
    assert panel.lowpass_check.isChecked() and panel.lowpass_spin.value() == 6.0


def test_window_between_two_events(qtbot, panel):
    s = panel.state
    panel.events_radio.setChecked(True)
    panel.start_event.setCurrentIndex(0)  # Right Foot Strike 0.000 s
    panel.end_event.setCurrentIndex(1)  # Right Foot Off 0.868 s
    _apply_and_wait(qtbot, panel)
    assert s.settings["conditioning"]["between_events"] == ["Right Foot Strike",
                                                            "Right Foot Off"]
    t = s.prepared.trial.time
    assert t[0] == pytest.approx(0.0) and t[-1] == pytest.approx(0.868, abs=1 / 60)
    assert panel.events_radio.isChecked()
    assert (panel.start_event.currentIndex(), panel.end_event.currentIndex()) == (0, 1)
    # Second stride: Right Foot Strike 1.400 s to Right Foot Strike 2.800 s.
    panel.start_event.setCurrentIndex(2)
    panel.end_event.setCurrentIndex(4)
    _apply_and_wait(qtbot, panel)
    t = s.prepared.trial.time
    # (The C3D stores event times in float32: 2.79999995 s leaves out the frame at 2.8 s.)
    assert t[0] == pytest.approx(1.4, abs=1e-6) and t[-1] == pytest.approx(2.8, abs=1.01 / 60)
    assert s.settings["conditioning"]["between_events"] == ["Right Foot Strike",
                                                            "Right Foot Strike", 1]
    # First strike to second strike: not expressible as events (the solver would take
    # the strike at 0 s twice), so kept as the frames between them.
    panel.start_event.setCurrentIndex(0)
    panel.end_event.setCurrentIndex(2)
    _apply_and_wait(qtbot, panel)
    assert s.settings["conditioning"]["between_events"] is None
    assert s.settings["conditioning"]["crop"] == [0, 84]
    assert "Kept as frames 0..84" in panel.window_message.text()
    assert panel.frames_radio.isChecked()
    assert (panel.first_spin.value(), panel.last_spin.value()) == (0, 84)
    # An end before the start is refused inline.
    panel.events_radio.setChecked(True)
    panel.start_event.setCurrentIndex(3)
    panel.end_event.setCurrentIndex(1)
    qtbot.mouseClick(panel.apply_button, Qt.LeftButton)
    assert "must come after" in panel.window_message.text()
    assert not panel.state.runner.is_running("load")


def test_corrupted_file_shows_its_message_and_keeps_the_trial(qtbot, panel, tmp_path):
    s = panel.state
    bad = tmp_path / "broken.c3d"
    bad.write_bytes(b"\x02\x50" + bytes(range(256)) * 3)
    with qtbot.waitSignal(s.sig_message, timeout=30000,
                          check_params_cb=lambda level, text: level == "error"):
        panel.open_path(str(bad))
    qtbot.waitUntil(lambda: not s.runner.is_running("load"), timeout=30000)
    assert not panel.error_frame.isHidden()
    assert "broken.c3d" in panel.error_label.text()
    assert "#b00000" in panel.error_label.styleSheet()
    assert panel.last_error == panel.error_label.text()
    assert s.prepared.trial.n_frames == 169
    assert panel.info["frames"].text() == "169 frames (85 compared)"
    # Unreadable: nothing to map or attach a static to; the controls keep to the demo.
    from app.panels.trial import TASK_PROBE

    qtbot.waitUntil(lambda: not s.runner.is_running(TASK_PROBE), timeout=30000)
    qtbot.wait(50)
    assert panel._map_study is s.study and panel._target() is s.study
    assert panel.target_label.isHidden()
    # A file that does not exist at all: refused by load_path straight away.
    with qtbot.waitSignal(s.sig_message, timeout=30000,
                          check_params_cb=lambda level, text: level == "error"):
        panel.open_path(str(tmp_path / "absent.c3d"))
    assert "absent.c3d" in panel.error_label.text() and "not found" in panel.last_error
    assert s.prepared.trial.n_frames == 169
    # The next successful load clears the message.
    _apply_and_wait(qtbot, panel)
    assert panel.error_frame.isHidden()


def test_recent_files_persist_and_drop_missing(qtbot, tmp_path, state):
    from app.panels.trial import TrialPanel
    from app.recent import MAX_RECENT, RecentFiles

    ini = str(tmp_path / "recent.ini")
    files = []
    for k in range(12):
        f = tmp_path / f"trial{k}.c3d"
        f.write_bytes(b"x")
        files.append(str(f))
    r = RecentFiles(QSettings(ini, QSettings.IniFormat))
    for f in files:
        r.add(f)
    r.add(files[5])  # again: moves to the top, no duplicate
    again = RecentFiles(QSettings(ini, QSettings.IniFormat))
    assert again.paths()[0] == files[5]
    assert again.paths()[1] == files[11]
    assert len(again.paths()) == MAX_RECENT and len(set(again.paths())) == MAX_RECENT
    os.remove(files[11])
    assert dict(again.entries())[files[11]] is False
    # The panel marks the missing file, and opening it drops it.
    panel = TrialPanel(state, recent=again)
    qtbot.addWidget(panel)
    texts = [panel.recent_list.item(k).text() for k in range(panel.recent_list.count())]
    demo = os.path.normpath(state.study.path)
    assert panel.recent.paths()[0] == demo  # the loaded study is added on top
    assert texts[0] == "study.json"
    assert "trial11.c3d  (missing)" in texts
    panel.open_recent(files[11])
    assert files[11] not in again.paths()
    assert "no longer exists" in panel.error_label.text()
    os.remove(files[10])
    panel.forget_missing()
    assert files[10] not in RecentFiles(QSettings(ini, QSettings.IniFormat)).paths()
    assert not panel.forget_button.isEnabled()


def test_recent_item_opens_the_file(qtbot, panel):
    s = panel.state
    item = panel.recent_list.item(0)
    assert item.data(Qt.UserRole) == os.path.normpath(s.study.path)
    with qtbot.waitSignal(s.sig_study_loaded, timeout=60000):
        panel.recent_list.itemActivated.emit(item)


def _renamed_demo_c3d(tmp_path):
    """The demo's dynamic trial with labels no preset knows (no static, no reference)."""
    from app.environment import demo_study_path
    from solver.trials.c3d import write_c3d
    from solver.trials.load import load_trial

    t = load_trial(os.path.join(os.path.dirname(demo_study_path()), "dynamic.c3d"))
    names = {lab: f"M{k:02d}" for k, lab in enumerate(t.labels)}
    path = tmp_path / "renamed.c3d"
    write_c3d(path, [names[lab] for lab in t.labels], t.markers, t.rate)
    return str(path), names


def test_map_markers_after_a_refusal_reloads_with_the_saved_set(qtbot, panel, tmp_path,
                                                                monkeypatch):
    from PySide6.QtWidgets import QDialog

    from app.dialogs import marker_set_dialog as msd
    from app.panels.trial import TASK_MAP
    from solver.trials.marker_sets import MarkerSet

    s = panel.state
    path, names = _renamed_demo_c3d(tmp_path)
    with qtbot.waitSignal(s.sig_message, timeout=30000,
                          check_params_cb=lambda level, text: level == "error"):
        panel.open_path(path)
    assert "no marker is assigned to the thigh" in panel.error_label.text()
    assert s.prepared.trial.n_frames == 169 and s.study.path  # the demo stays
    assert panel.map_button.isEnabled()
    saved = tmp_path / "sets" / "renamed.json"
    seen = {}

    def fake_exec(dlg):
        seen["labels"] = dlg.trial.labels
        for lab in dlg.trial.labels:
            dlg.set_assignment(lab, "ignore")
        for lab in ("TH1", "TH2", "TH3", "TH4", "LE", "ME"):
            dlg.set_assignment(names[lab], "thigh")
        for lab in ("FH", "TT", "LM", "MM"):
            dlg.set_assignment(names[lab], "shank")
        for role, lab in (("lateral_epicondyle", "LE"), ("medial_epicondyle", "ME"),
                          ("lateral_malleolus", "LM"), ("medial_malleolus", "MM")):
            dlg.set_landmark(role, names[lab])
        dlg.path_edit.setText(str(saved))
        assert dlg.save_button.isEnabled(), dlg.messages.text()
        dlg.save()
        return QDialog.Accepted if dlg.result() == QDialog.Accepted else QDialog.Rejected

    monkeypatch.setattr(msd.MarkerSetDialog, "exec", fake_exec)
    with qtbot.waitSignal(s.sig_study_loaded, timeout=60000):
        with qtbot.waitSignal(s.runner.sig_done, timeout=30000,
                              check_params_cb=lambda name, r: name == TASK_MAP):
            qtbot.mouseClick(panel.map_button, Qt.LeftButton)
    assert seen["labels"] == tuple(names.values())
    assert s.settings["marker_set"] == str(saved)
    assert s.settings["model_building"]["route"] == "static"
    assert MarkerSet.load(saved).tracking["shank"] == [names[x] for x in ("FH", "TT", "LM", "MM")]
    assert s.prepared.trial.provenance.file == path
    assert panel.info["thigh"].text().startswith("6: ")
    assert panel.error_frame.isHidden()
    assert panel.map_button.isEnabled() and panel._map_study is s.study  # maps it again


def test_a_study_cropped_in_its_file_gets_the_whole_trial_range(qtbot, recent, demo_path):
    from app.panels.trial import TASK_FULL, TrialPanel
    from app.state import StudyState
    from solver.study.study_file import Study

    s = StudyState()
    panel = TrialPanel(s, recent=recent)
    qtbot.addWidget(panel)
    study = Study.load(demo_path)
    study.settings["conditioning"]["crop"] = [5, 50]
    try:
        with qtbot.waitSignal(s.runner.sig_done, timeout=60000,
                              check_params_cb=lambda name, r: name == TASK_FULL):
            s.load(study)
        assert s.prepared.trial.n_frames == 46
        assert panel.frames_radio.isChecked()
        assert (panel.first_spin.value(), panel.last_spin.value()) == (5, 50)
        assert panel.last_spin.maximum() == 168 and panel.start_event.count() == 5
        assert "0.083 s to 0.833 s" in panel.frames_times.text()
    finally:
        s.cancel()
        s.runner.wait(5000)
