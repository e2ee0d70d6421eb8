"""The marker-set dialog: map a file's labels to thigh, shank and landmarks, save a
marker set the solver reads back and accepts."""

import numpy as np
import pytest
from PySide6.QtCore import Qt, QTimer

from solver.trials.marker_sets import (
    MarkerSet,
    assign_segments,
    find_preset,
    segments_from_landmarks,
)
from solver.trials.trial import Provenance, Trial


def _synthetic_trial(labels, n_frames=5, seed=0):
    rng = np.random.default_rng(seed)
    base = rng.normal(size=(len(labels), 3)) * 0.1 + [0.0, 0.8, 0.0]
    markers = base[None] + rng.normal(size=(n_frames, len(labels), 3)) * 1e-3
    return Trial(markers, labels, np.arange(n_frames) / 100.0,
                 provenance=Provenance(file="/nowhere/synthetic.trc", format="test"))


@pytest.fixture
def dialog_for(qtbot):
    from app.dialogs.marker_set_dialog import MarkerSetDialog

    def make(trial, path=None):
        dlg = MarkerSetDialog(trial, path=path)
        qtbot.addWidget(dlg)
        dlg.show()
        return dlg

    return make


def _map(dlg, thigh, shank, landmarks):
    for lab in dlg.trial.labels:
        dlg.set_assignment(lab, "ignore")
    for lab in thigh:
        dlg.set_assignment(lab, "thigh")
    for lab in shank:
        dlg.set_assignment(lab, "shank")
    for role in dlg.landmark_combos:
        dlg.set_landmark(role, landmarks.get(role, ""))


TRC_LANDMARKS = {"lateral_epicondyle": "R.Knee.Lat", "medial_epicondyle": "R.Knee.Med",
                 "lateral_malleolus": "R.Ankle.Lat", "medial_malleolus": "R.Ankle.Med"}


def test_maps_the_labels_of_a_trc_file(qtbot, shared_data, tmp_path, dialog_for):
    from solver.trials.trc import read_trc

    trc = shared_data / "trc" / "subject01_static.trc"
    if not trc.is_file():
        pytest.skip(f"{trc} not found")
    trial = read_trc(trc)  # raw: no segments assigned
    assert not trial.segment_of
    out = tmp_path / "gait.markerset.json"
    dlg = dialog_for(trial, str(out))
    thigh = ["R.Thigh.Upper", "R.Thigh.Front", "R.Thigh.Rear"]
    shank = ["R.Shank.Upper", "R.Shank.Front", "R.Shank.Rear"]
    _map(dlg, thigh, shank, TRC_LANDMARKS)
    dlg.name_edit.setText("OpenSim right leg")
    assert dlg.save_button.isEnabled(), dlg.messages.text()
    assert "Ready to save" in dlg.messages.text()
    qtbot.mouseClick(dlg.save_button, Qt.LeftButton)
    assert dlg.result() == dlg.DialogCode.Accepted
    ms = dlg.marker_set
    assert ms.source == str(out)
    back = MarkerSet.load(out)
    assert back.name == "OpenSim right leg" and not back.requires_static
    assert back.landmarks["lateral_epicondyle"] == "R.Knee.Lat"
    assert back.landmarks["hip_centre"] is None and back.hip["method"] == "virtual"
    assigned = assign_segments(trial, back)
    assert assigned.segment_markers("thigh") == thigh
    assert assigned.segment_markers("shank") == shank
    x, _ = segments_from_landmarks(trial, back)
    assert np.isfinite(x).all()
    # The walking trial (no landmarks) is assigned by the same file.
    walk = read_trc(shared_data / "trc" / "subject01_walk1.trc")
    assert assign_segments(walk, back).segment_markers("shank") == shank


def test_guess_fills_the_trc_mapping(shared_data, dialog_for):
    from solver.trials.trc import read_trc

    trc = shared_data / "trc" / "subject01_static.trc"
    if not trc.is_file():
        pytest.skip(f"{trc} not found")
    dlg = dialog_for(read_trc(trc))
    a = dlg.assignment()
    assert [k for k, v in a.items() if v == "thigh"] == ["R.Thigh.Upper", "R.Thigh.Front",
                                                         "R.Thigh.Rear"]
    assert a["L.Thigh.Upper"] == "ignore"
    assert dlg.landmarks() == {**TRC_LANDMARKS, "hip_centre": ""}
    dlg.side_combo.setCurrentText("left")
    dlg.guess()
    assert dlg.assignment()["L.Shank.Rear"] == "shank"
    assert dlg.landmarks()["medial_malleolus"] == "L.Ankle.Med"


def test_synthetic_labels_no_preset_matches(qtbot, tmp_path, dialog_for):
    labels = ("Sub:A1", "Sub:A2", "Sub:A3", "B[1]", "B*2", "B3", "KL", "KM", "AL", "AM", "X")
    trial = _synthetic_trial(labels)
    assert find_preset(labels, "right") is None and find_preset(labels, "left") is None
    out = tmp_path / "sub" / "set.json"
    dlg = dialog_for(trial, str(out))
    _map(dlg, ["Sub:A1", "Sub:A2", "Sub:A3", "KL", "KM"], ["B[1]", "B*2", "B3", "AL", "AM"],
         {"lateral_epicondyle": "KL", "medial_epicondyle": "KM", "lateral_malleolus": "AL",
          "medial_malleolus": "AM", "hip_centre": "X"})
    ms = dlg.save()
    assert ms is not None and out.is_file()
    back = MarkerSet.load(out)
    assert back.tracking["thigh"] == ["A1", "A2", "A3", "KL", "KM"]  # subject prefix dropped
    assert back.hip["method"] == "marker"
    t = assign_segments(trial, back)
    assert t.segment_markers("shank") == ["B[1]", "B*2", "B3", "AL", "AM"]  # wildcards escaped
    assert "X" not in t.segment_of


def test_validation_messages(qtbot, dialog_for, tmp_path):
    labels = ("P1", "P2", "P3", "Q1", "Q2", "Q3", "EMPTY")
    trial = _synthetic_trial(labels)
    trial.markers[:, 6] = np.nan
    dlg = dialog_for(trial, str(tmp_path / "v.json"))
    _map(dlg, ["P1", "P2"], ["Q1", "Q2", "Q3"], {})
    text = dlg.messages.text()
    assert "Thigh: 2 markers assigned; at least 3" in text
    assert not dlg.save_button.isEnabled()
    assert dlg.save() is None and dlg.result() != dlg.DialogCode.Accepted
    assert not (tmp_path / "v.json").exists()
    dlg.set_assignment("P3", "thigh")
    assert dlg.save_button.isEnabled()
    assert "a static trial with them will be needed" in dlg.messages.text()  # no landmarks
    dlg.set_assignment("EMPTY", "shank")
    assert "No data in any frame for EMPTY" in dlg.messages.text()
    dlg.set_assignment("EMPTY", "ignore")
    dlg.set_landmark("lateral_epicondyle", "P1")
    dlg.set_landmark("medial_epicondyle", "P1")
    assert "chosen for several landmarks" in dlg.messages.text()
    assert not dlg.save_button.isEnabled()
    dlg.set_landmark("medial_epicondyle", "P2")
    dlg.set_landmark("lateral_malleolus", "Q1")
    dlg.set_landmark("medial_malleolus", "STATIC_MM")  # typed: a static trial's label
    assert "STATIC_MM not in this file" in dlg.messages.text()
    dlg.name_edit.setText("  ")
    assert "Give the marker set a name" in dlg.messages.text()
    dlg.name_edit.setText("needs static")
    ms = dlg.save()
    assert ms.requires_static
    assert MarkerSet.load(tmp_path / "v.json").landmarks["medial_malleolus"] == "STATIC_MM"


def test_preview_colours_follow_the_assignment(dialog_for):
    from app.dialogs.marker_set_dialog import COLOURS, projection_axes

    labels = ("T1", "T2", "T3", "S1", "S2", "S3", "Z")
    trial = _synthetic_trial(labels)
    trial.markers[0, 6] = np.nan  # not visible in frame 0: frame 1 is previewed
    dlg = dialog_for(trial)
    _map(dlg, ["T1", "T2", "T3"], ["S1", "S2", "S3"], {"lateral_epicondyle": "T1"})
    assert dlg._frame == 1
    assert projection_axes(np.array([[0, 0, 0], [0.1, 1.0, 0.2]])) == ((0, 1), (2, 1))
    assert projection_axes(np.array([[0, 0, 0], [0.1, 0.2, 1.0]])) == ((0, 2), (1, 2))
    for scatter in dlg.preview.scatters:
        pts = scatter.points()
        assert len(pts) == 7
        colour = {p.data(): p.brush().color().getRgb()[:3] for p in pts}
        assert colour["T2"] == COLOURS["thigh"] and colour["S1"] == COLOURS["shank"]
        assert colour["Z"] == COLOURS["ignore"]
        symbol = {p.data(): p.symbol() for p in pts}
        assert symbol["T1"] == "d" and symbol["T2"] == "o"
    # Clicking a marker selects its row.
    dlg.preview.sig_clicked.emit("S2")
    assert dlg._selected_labels() == ["S2"]
    dlg.assign_selected("ignore")
    assert dlg.assignment()["S2"] == "ignore"


def test_ask_marker_set_hook(qtbot, tmp_path):
    from PySide6.QtWidgets import QApplication

    from app.dialogs.marker_set_dialog import MarkerSetDialog, ask_marker_set

    trial = _synthetic_trial(("T1", "T2", "T3", "S1", "S2", "S3"))
    out = tmp_path / "hook.json"

    def interact():
        dlg = QApplication.activeModalWidget()
        assert isinstance(dlg, MarkerSetDialog)
        _map(dlg, ["T1", "T2", "T3"], ["S1", "S2", "S3"], {})
        dlg.save()

    QTimer.singleShot(100, interact)
    ms = ask_marker_set(None, trial, path=str(out))
    assert isinstance(ms, MarkerSet) and ms.source == str(out)
    assert MarkerSet.load(out).tracking["shank"] == ["S1", "S2", "S3"]

    QTimer.singleShot(100, lambda: QApplication.activeModalWidget().reject())
    assert ask_marker_set(None, trial, path=str(tmp_path / "no.json")) is None


def test_dialog_has_a_rotatable_3d_preview_that_is_not_blank(qtbot, shared_data):
    import numpy as np

    from app.dialogs.marker_set_dialog import MarkerSetDialog
    from solver.trials.trc import read_trc

    trial = read_trc(shared_data / "trc" / "subject01_static.trc")
    dlg = MarkerSetDialog(trial)
    qtbot.addWidget(dlg)
    dlg.resize(1100, 700)
    dlg.show()
    p3 = dlg.preview3d
    p3.resize(400, 300)
    p3.render_now()
    from PySide6.QtGui import QImage

    img = p3.image().convertToFormat(QImage.Format_Grayscale8)
    a = np.frombuffer(img.constBits(), np.uint8, img.bytesPerLine() * img.height())
    assert a.std() > 5.0  # markers drawn on the white background
    before = p3.renderer.GetActiveCamera().GetPosition()
    from PySide6.QtCore import QPoint, Qt
    from PySide6.QtTest import QTest

    QTest.mousePress(p3, Qt.LeftButton, pos=QPoint(100, 100))
    QTest.mouseMove(p3, QPoint(180, 120))
    QTest.mouseRelease(p3, Qt.LeftButton, pos=QPoint(180, 120))
    assert p3.renderer.GetActiveCamera().GetPosition() != before
