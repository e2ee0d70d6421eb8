"""The artefact panel (issue 15): a synthetic study's live STA controls, which generate
the trial again and solve it, and the per-marker STA table; hidden for other studies."""

import os

import numpy as np
import pytest

from solver.kinematics import DOF_NAMES
from solver.synthetic.demo import DEMO_SETTINGS, make_demo
from solver.synthetic.generator import _global_markers, generate_trial

#: A short trial, no noise, a perfect reference: None recovers the truth without STA.
SETTINGS = dict(knee_model="none", noise_mm=0.0, reference_error=(0.0, 0.0), n_cycles=1)
#: Longer than the debounce: enough for a superseded generation to have shown itself.
DELAY_MS = 1000


@pytest.fixture
def synthetic(qtbot, tmp_path):
    """A StudyState with a generated synthetic study loaded, None as its only model."""
    from app.state import StudyState

    paths = make_demo(tmp_path / "synthetic", truth=True, **SETTINGS)
    s = StudyState()
    with qtbot.waitSignal(s.sig_study_loaded, timeout=60000):
        s.load_path(str(paths["study.json"]))
    s.set_models(["none"])
    yield s
    s.cancel()
    s.runner.wait(10000)


def _panel(qtbot, state):
    from app.panels.artefact import ArtefactPanel

    panel = ArtefactPanel(state)
    qtbot.addWidget(panel)
    return panel


def _rmse(state, code="none"):
    run = state.runs[code]
    return np.array([float(run.agreement[d].rmse) for d in DOF_NAMES])


def _regenerated(qtbot, state, change, timeout=120000):
    """Make ``change``, wait until the regenerated trial is loaded and None solved."""
    loaded = []
    state.sig_study_loaded.connect(lambda: loaded.append(state.study))
    before = state.study
    change()
    qtbot.waitUntil(lambda: bool(loaded) and "none" in state.runs
                    and state.study is not before, timeout=timeout)
    qtbot.waitUntil(lambda: not state.runner.is_running(), timeout=timeout)
    return loaded


def test_hidden_for_the_demo_shown_for_a_synthetic_study(qtbot, state, synthetic):
    panel = _panel(qtbot, state)  # the bundled demo: synthetic, but no truth recorded
    assert panel.isHidden() and panel.settings is None and panel.table.rowCount() == 0
    panel = _panel(qtbot, synthetic)
    assert not panel.isHidden()
    assert panel.settings["seed"] == DEMO_SETTINGS["seed"]
    assert panel.values() == dict(sta_scale=1.0, sta_split=0.5,
                                  sta_modes=("translation", "rotation", "deformation"),
                                  sta_drivers=("hip", "knee"))
    assert panel.table.rowCount() == len(synthetic.prepared.model.marker_names)


def test_hidden_for_a_real_trial(qtbot, shared_data):
    from app.state import StudyState

    path = shared_data / "isb_sta" / "dataSample_NTU_stepUp.mat"
    s = StudyState()
    try:
        with qtbot.waitSignal(s.sig_study_loaded, timeout=120000):
            s.load_path(str(path))
        panel = _panel(qtbot, s)
        assert panel.isHidden() and panel.table.rowCount() == 0
    finally:
        s.cancel()
        s.runner.wait(10000)


def test_trial_panel_shows_it_only_for_a_synthetic_study(qtbot, state, tmp_path):
    from app.panels.trial import TrialPanel

    panel = TrialPanel(state)
    qtbot.addWidget(panel)
    assert panel.artefact.isHidden()
    paths = make_demo(tmp_path / "s", truth=True, **SETTINGS)
    with qtbot.waitSignal(state.sig_study_loaded, timeout=60000):
        state.load_path(str(paths["study.json"]))
    assert not panel.artefact.isHidden()
    with qtbot.waitSignal(state.sig_study_loaded, timeout=60000):
        from app.environment import demo_study_path

        state.load_path(demo_study_path())
    assert panel.artefact.isHidden()


def test_table_peaks_are_the_distances_to_the_sta_free_markers(qtbot, synthetic):
    panel = _panel(qtbot, synthetic)
    gt = generate_trial(**{**DEMO_SETTINGS, **SETTINGS})
    labels = list(synthetic.prepared.model.marker_names)
    cols = [list(gt.trial.labels).index(n) for n in labels]
    clean = _global_markers(gt.kinematics, gt.x_true, gt.subject, labels)
    dist = 1000.0 * np.linalg.norm(gt.trial.markers[:, cols] - clean, axis=-1)  # (F, m) mm
    rows = {r[0]: r for r in panel.rows()}
    assert set(rows) == set(labels)
    for j, label in enumerate(labels):
        _, seg, peak, rms, _ = rows[label]
        assert seg == ("thigh" if gt.subject.local[label][0] == 0 else "shank")
        # C3D markers are 32-bit floats in mm: 1e-4 mm.
        assert peak == pytest.approx(dist[:, j].max(), abs=1e-3)
        assert rms == pytest.approx(np.sqrt(np.mean(dist[:, j] ** 2)), abs=1e-3)
        assert peak > 5.0
    # The "Now" column follows the time cursor.
    p = synthetic.prepared
    i = len(p.time_compare) // 2
    synthetic.set_time(i)
    k = int(np.argmin(np.abs(p.time_solve - p.time_compare[i])))
    rows = {r[0]: r for r in panel.rows()}
    for j, label in enumerate(labels):
        assert rows[label][4] == pytest.approx(dist[k, j], abs=1e-3)


def test_table_sorts_by_value_and_a_row_highlights_its_marker(qtbot, synthetic):
    from PySide6.QtCore import Qt

    from app.panels.highlight import marker_highlight
    from app.panels.scene3d import Scene3D

    panel = _panel(qtbot, synthetic)
    panel.table.sortItems(2, Qt.DescendingOrder)
    peaks = [r[2] for r in panel.rows()]
    assert peaks == sorted(peaks, reverse=True) and len(set(peaks)) > 1
    # Sorted by the current frame's column, rows follow the time cursor.
    panel.table.sortItems(4, Qt.AscendingOrder)
    for i in (0, synthetic.n_frames() // 3, synthetic.n_frames() - 1):
        synthetic.set_time(i)
        now = [r[4] for r in panel.rows()]
        assert now == sorted(now)
    scene = Scene3D(synthetic)
    qtbot.addWidget(scene)
    scene.resize(300, 200)
    scene.show()
    try:
        label = panel.rows()[0][0]
        assert panel.select_marker(label)
        assert marker_highlight(synthetic).label == label == scene.highlighted()
        p = synthetic.prepared
        j = list(p.model.marker_names).index(label)
        synthetic.set_time(5)
        k = int(np.argmin(np.abs(p.time_solve - p.time_compare[5])))
        actor = scene.actors["highlight"]
        assert actor.GetVisibility()
        hp = scene._markers["highlight"].points
        got = np.array([hp.GetPoint(n) for n in range(hp.GetNumberOfPoints())])
        clean = p.truth["markers"][int(np.argmin(np.abs(p.truth["time"] - p.time_solve[k]))), j]
        np.testing.assert_allclose(got, [p.markers[k, j], clean], atol=1e-9)
        assert f"yellow: {label}" in scene.legend.text()
        panel.table.clearSelection()
        assert scene.highlighted() == "" and not actor.GetVisibility()
    finally:
        scene.shutdown()


def test_sta_slider_to_zero_regenerates_and_none_recovers_the_truth(qtbot, synthetic):
    from app.dialogs.synthetic_dialog import is_session_path

    synthetic.set_w(2e-8)  # settings of the study survive the regeneration
    synthetic.set_U0(2, 3.5)
    synthetic.set_stiffness_value(1, 1, 123.0)
    S = synthetic.settings["elastic"]["stiffness"]
    synthetic.set_models(["none", "spherical"])
    panel = _panel(qtbot, synthetic)
    with qtbot.waitSignal(synthetic.sig_result, timeout=120000,
                          check_params_cb=lambda c: c == "none"):
        synthetic.run_models(["none"])
    at_one = _rmse(synthetic)
    assert at_one.max() > 0.1  # STA 1: None is off by degrees and millimetres
    synthetic.set_time(7)
    panel.select_marker("ME")
    old_study = synthetic.study
    old_files = {k: old_study.resolve(k) for k in ("trial", "truth", "reference")}
    old_bytes = {k: open(v, "rb").read() for k, v in old_files.items()}
    # The slider to 0: nothing happens at once (debounced), then the trial is generated
    # again, loaded and solved.
    loaded = _regenerated(qtbot, synthetic, lambda: panel.sta.setValue(0))
    assert len(loaded) == 1
    st = synthetic.study
    assert is_session_path(st.resolve("trial")) and st.resolve("trial").endswith(".trc")
    assert "STA 0.0" in st.settings["name"] and "seed 2016" in st.settings["name"]
    assert st.settings["models"] == ["none", "spherical"]
    assert st.settings["elastic"]["w"] == 2e-8 and st.settings["elastic"]["U0"][2] == 3.5
    assert st.settings["elastic"]["stiffness"] == S and synthetic.stiffness().values[1, 1] == 123
    assert synthetic.time_index == 7
    from app.panels.highlight import marker_highlight

    assert marker_highlight(synthetic).label == "ME"  # the marker watched stays ringed
    assert [i.row() for i in panel.table.selectedItems()] and \
        panel.table.item(panel.table.currentRow(), 0).text() == "ME"
    assert "spherical" in synthetic.runs  # every chosen model solved again
    assert _rmse(synthetic).max() <= 1e-6
    # The first study's files are as they were.
    for k, v in old_files.items():
        assert open(v, "rb").read() == old_bytes[k], k
    assert panel.settings["sta_scale"] == 0.0
    assert all(r[2] < 1e-6 for r in panel.rows())  # TRC: full precision


def test_raising_sta_raises_nones_error(qtbot, synthetic):
    panel = _panel(qtbot, synthetic)
    with qtbot.waitSignal(synthetic.sig_result, timeout=120000):
        synthetic.run_models()
    at_one = _rmse(synthetic)
    _regenerated(qtbot, synthetic, lambda: panel.set_values(sta_scale=2.0))
    at_two = _rmse(synthetic)
    assert at_two.mean() > 1.5 * at_one.mean()
    assert "STA 2.0" in synthetic.settings["name"]


def test_thigh_share_zero_gives_zero_thigh_rows(qtbot, synthetic):
    panel = _panel(qtbot, synthetic)
    _regenerated(qtbot, synthetic, lambda: panel.split.setValue(0))
    assert panel.settings["sta_split"] == 0.0 and "thigh share 0.00" in \
        synthetic.settings["name"]
    rows = panel.rows()
    thigh = [r for r in rows if r[1] == "thigh"]
    shank = [r for r in rows if r[1] == "shank"]
    assert thigh and shank
    assert all(r[2] < 1e-3 for r in thigh)  # C3D precision, noise 0
    assert all(r[2] > 5.0 for r in shank)


def test_a_newer_change_supersedes_an_older_one(qtbot, synthetic):
    panel = _panel(qtbot, synthetic)
    # Two changes within the debounce: one generation.
    panel.set_values(sta_scale=0.5)
    panel.set_values(sta_scale=0.25)
    assert panel._timer.isActive() and not synthetic.runner.is_running("trial:artefact")
    loaded = _regenerated(qtbot, synthetic, lambda: None)
    assert len(loaded) == 1 and panel.settings["sta_scale"] == 0.25
    # A change while generating: the older result is dropped, the newer one loaded.
    panel.set_values(sta_scale=1.5)
    panel.regenerate()
    first = panel._folder
    panel.set_values(sta_scale=0.75)
    panel.regenerate()
    loaded = _regenerated(qtbot, synthetic, lambda: None)
    assert [s.resolve("trial") for s in loaded][-1].startswith(panel._folder)
    assert panel._folder != first
    assert not any(os.path.dirname(s.resolve("trial")) == first for s in loaded)
    assert panel.settings["sta_scale"] == 0.75 and panel.values()["sta_scale"] == 0.75


def test_mode_boxes_regenerate_with_those_parts(qtbot, synthetic):
    panel = _panel(qtbot, synthetic)
    _regenerated(qtbot, synthetic, lambda: (
        panel.parts[("sta_drivers", "hip")].setChecked(False),
        panel.parts[("sta_modes", "deformation")].setChecked(False)))
    assert panel.settings["sta_drivers"] == ("knee",)
    assert panel.settings["sta_modes"] == ("translation", "rotation")
    assert "translation + rotation; knee-driven" in synthetic.settings["name"]
    # Translation and rotation only: each segment's markers keep their shape to first
    # order, their distances change by far less than they move.
    p = synthetic.prepared
    clean = p.truth["markers"]
    seg = np.asarray(p.model.marker_segment)
    d = p.markers - clean
    idx = np.flatnonzero(seg == 0)
    moved = np.linalg.norm(d[:, idx], axis=-1).max()
    dist = np.linalg.norm(p.markers[:, idx, None] - p.markers[:, None, idx], axis=-1)
    dist0 = np.linalg.norm(clean[:, idx, None] - clean[:, None, idx], axis=-1)
    assert np.abs(dist - dist0).max() < 0.1 * moved


def _dock_bar(window):
    from PySide6.QtWidgets import QTabBar

    for bar in window.findChildren(QTabBar):
        titles = [bar.tabText(i) for i in range(bar.count())]
        if "Trial" in titles and "3D and curves" in titles:
            return bar
    raise AssertionError("no tab bar of the docks")


def test_in_the_window_a_regeneration_keeps_the_docks_tab(qtbot, window, tmp_path):
    w = window
    paths = make_demo(tmp_path / "s", truth=True, **SETTINGS)
    with qtbot.waitSignal(w.state.sig_study_loaded, timeout=60000):
        w.open_path(str(paths["study.json"]))
    w.state.set_models(["none"])
    panel = w.panels["trial"].artefact
    assert not panel.isHidden()
    bar = _dock_bar(w)
    w.docks["view"].raise_()  # the 3D scene's tab, where the artefact is drawn
    qtbot.waitUntil(lambda: bar.tabText(bar.currentIndex()) == "3D and curves")
    w.side_tabs.setCurrentIndex(2)
    _regenerated(qtbot, w.state, lambda: panel.set_values(sta_scale=0.5))
    assert "STA 0.5" in w.state.settings["name"]
    assert bar.tabText(bar.currentIndex()) == "3D and curves"
    assert w.side_tabs.currentIndex() == 2
    # The 3D scene draws the new trial's artefact.
    assert w.panels["scene"].actors["sta_vectors"].GetVisibility()


def test_a_study_opened_meanwhile_is_never_replaced(qtbot, synthetic, demo_path):
    panel = _panel(qtbot, synthetic)
    panel.set_values(sta_scale=0.5)
    panel.regenerate()  # generating ...
    folder = panel._folder
    with qtbot.waitSignal(synthetic.sig_study_loaded, timeout=60000):
        synthetic.load_path(demo_path)  # ... while the user opens another study
    # The superseded generation removes its own folder and is never loaded.
    qtbot.waitUntil(lambda: not os.path.exists(folder), timeout=60000)
    qtbot.wait(DELAY_MS)
    assert synthetic.study.path == os.path.abspath(demo_path)
    assert panel.isHidden()
    # A generation finished after another study was shown (a trial of a multi-trial
    # study, which cancels nothing) is dropped too.
    from app.panels.artefact import TASK_NAME

    shown = synthetic.study
    loads = []
    synthetic.sig_study_loaded.connect(lambda: loads.append(1))
    panel._base = object()  # the study the generation started from is no longer shown
    panel._on_done(TASK_NAME, (folder, shown, ""))
    qtbot.wait(DELAY_MS)
    assert not loads and synthetic.study is shown
