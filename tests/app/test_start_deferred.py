"""What the window leaves for after its first paint at start (issue 12): the 3D scene
and the curves built once the demo is on screen (or at once when shown or read), and
the solver's compiled kernels loaded after the demo's preparation, not during it."""

import numpy as np
import pytest


def _grey(img):
    from PySide6.QtGui import QImage

    img = img.convertToFormat(QImage.Format_Grayscale8)
    w, h, bpl = img.width(), img.height(), img.bytesPerLine()
    return np.frombuffer(img.constBits(), dtype=np.uint8,
                         count=bpl * h).reshape(h, bpl)[:, :w].astype(int)


@pytest.fixture
def jit_on(monkeypatch):
    """The compiled kernels switched on (restored after the test, whatever happens)."""
    from solver import jit

    monkeypatch.setattr(jit, "ENABLED", True)
    return jit


def _start(qtbot, tmp_path, demo_path):
    """The window as ``kneemko`` starts it: the demo prepared while it is built."""
    from app.main import start_window

    _, win, early = start_window(demo_path, session_folder=str(tmp_path / "session"))
    qtbot.addWidget(win)
    assert early and win.state.runner.is_running("load")
    return win


def _record_builds(win):
    """Each deferred build: (key, demo loaded, window painted with the demo before)."""
    from PySide6.QtCore import QEvent, QObject

    painted = []

    class Paints(QObject):
        # The status line says "Loaded ..." once the demo is in: its paint with that
        # text is the window painting the loaded demo.
        def eventFilter(self, obj, event):  # noqa: N802 - Qt naming
            if event.type() == QEvent.Paint and win.message.text().startswith("Loaded"):
                painted.append(True)
            return False

    win._paints = Paints(win)
    win.message.installEventFilter(win._paints)
    builds = []
    build = win._build_view_panel

    def recorded(key, index):
        builds.append((key, win.state.prepared is not None, bool(painted)))
        return build(key, index)

    win._build_view_panel = recorded
    return builds


def _stop(win):
    win.state.cancel()
    win.state.runner.wait(5000)


def test_the_scene_and_curves_are_built_after_the_window_painted_the_demo(
        qtbot, tmp_path, demo_path, jit_on):
    win = _start(qtbot, tmp_path, demo_path)
    assert win.panels.pending() == ["scene", "curves"]  # not built with the window
    builds = _record_builds(win)
    win.show()
    with qtbot.waitSignal(win.state.sig_study_loaded, timeout=60000):
        pass
    qtbot.waitUntil(lambda: not win.panels.pending(), timeout=30000)
    # Each one built after the demo was loaded and painted, one per event-loop turn.
    assert builds == [("scene", True, True), ("curves", True, True)]
    _stop(win)


def test_the_scene_built_late_shows_the_demo_as_one_built_with_the_window(
        qtbot, tmp_path, demo_path, jit_on):
    from app.panels.scene3d import Scene3D

    win = _start(qtbot, tmp_path, demo_path)
    # Built before the demo is prepared, as the window's scene was: it gets the study
    # through sig_study_loaded.
    early = Scene3D(win.state)
    qtbot.addWidget(early)
    win.show()
    with qtbot.waitSignal(win.state.sig_study_loaded, timeout=60000):
        pass
    qtbot.waitUntil(lambda: not win.panels.pending(), timeout=30000)
    win.docks["view"].raise_()
    late = win.panels["scene"]
    assert late is not early and win.view_split.widget(0) is late
    images = []
    for k, scene in enumerate((late, early)):
        png = tmp_path / f"scene{k}.png"
        assert scene.save_png(png, size=(320, 240))
        from PySide6.QtGui import QImage

        images.append(_grey(QImage(str(png))))
    assert images[0].std() > 10.0  # bones and markers, not a blank view
    assert np.abs(images[0] - images[1]).max() <= 2  # the same picture
    # The curves built late hold the demo's reference, as displayed.
    p = win.state.prepared
    t, U = win.panels["curves"].curve_data("reference")
    np.testing.assert_array_equal(t, p.time_compare)
    np.testing.assert_allclose(U, win.state.display_U(p.U_reference), equal_nan=True)
    early.shutdown()
    _stop(win)


def test_reading_a_deferred_panel_builds_it_at_once_in_its_place(qtbot):
    from app.main_window import MainWindow
    from app.panels.curves import KinematicsCurves
    from app.panels.scene3d import Scene3D

    win = MainWindow()  # never shown: nothing would build them
    qtbot.addWidget(win)
    panels = win.panels
    assert panels.pending() == ["scene", "curves"]
    assert "scene" in panels and "curves" in panels and len(panels) == 11
    assert win.view_split.widget(0).objectName() == "placeholder_scene"
    scene = panels["scene"]
    assert isinstance(scene, Scene3D) and win.view_split.widget(0) is scene
    assert panels.pending() == ["curves"] and panels.get("scene") is scene
    assert win.view_split.count() == 2
    assert any(isinstance(p, KinematicsCurves) for p in panels.values())  # all built
    assert panels.pending() == [] and win.view_split.widget(1) is panels["curves"]


def test_showing_the_3d_dock_builds_them_at_once_even_while_the_demo_is_prepared(
        qtbot, tmp_path, demo_path, jit_on):
    win = _start(qtbot, tmp_path, demo_path)
    builds = _record_builds(win)
    win.show()
    win.docks["view"].raise_()  # the user clicks the "3D and curves" tab
    qtbot.waitUntil(lambda: not win.panels.pending(), timeout=30000)
    # Built while the demo was still being prepared: nobody waits for a placeholder.
    assert [b[:2] for b in builds] == [("scene", False), ("curves", False)]
    with qtbot.waitSignal(win.state.sig_study_loaded, timeout=60000):
        pass
    qtbot.wait(50)
    assert len(win.panels["curves"].curve_data("reference")[0]) == \
        len(win.state.prepared.time_compare)
    _stop(win)


def test_a_window_closed_before_its_deferred_panels_were_built_builds_none(
        qtbot, tmp_path, demo_path, jit_on):
    win = _start(qtbot, tmp_path, demo_path)
    builds = _record_builds(win)
    win.show()
    win.close()
    qtbot.wait(300)
    assert builds == [] and win.panels.pending() == []
    assert "scene" not in win.panels and "curves" not in win.panels


def test_the_demo_is_prepared_without_the_compiled_kernels_which_come_after(
        qtbot, tmp_path, demo_path, jit_on, monkeypatch):
    import app.state

    seen = []
    prepare = app.state.prepare

    def recorded(study):
        seen.append(jit_on.ENABLED)
        return prepare(study)

    monkeypatch.setattr(app.state, "prepare", recorded)
    win = _start(qtbot, tmp_path, demo_path)
    assert jit_on.ENABLED is False
    with qtbot.waitSignal(win.state.sig_study_loaded, timeout=60000):
        pass
    qtbot.waitUntil(lambda: jit_on.ENABLED, timeout=5000)  # once the worker is idle
    assert seen == [False]
    _stop(win)


def test_a_cancelled_preparation_gives_the_kernels_back(qtbot, tmp_path, demo_path, jit_on):
    win = _start(qtbot, tmp_path, demo_path)
    assert jit_on.ENABLED is False
    win.state.cancel()
    assert jit_on.ENABLED is True
    win.state.runner.wait(5000)


def test_kernels_switched_off_by_the_user_stay_off(qtbot, tmp_path, demo_path, jit_on):
    jit_on.ENABLED = False  # KNEEMKO_JIT=0
    win = _start(qtbot, tmp_path, demo_path)
    with qtbot.waitSignal(win.state.sig_study_loaded, timeout=60000):
        pass
    qtbot.wait(50)
    assert jit_on.ENABLED is False
    _stop(win)


def test_kernels_that_failed_during_the_start_stay_off(qtbot, tmp_path, demo_path, jit_on,
                                                       monkeypatch):
    import app.state

    monkeypatch.setattr(jit_on, "_FAILED", False)  # restored after the test
    prepare = app.state.prepare

    def failing(study):
        jit_on._FAILED = True  # as solver.jit does when numba breaks in this process
        return prepare(study)

    monkeypatch.setattr(app.state, "prepare", failing)
    win = _start(qtbot, tmp_path, demo_path)
    with qtbot.waitSignal(win.state.sig_study_loaded, timeout=60000):
        pass
    qtbot.wait(50)
    assert jit_on.ENABLED is False  # the start's hold did not switch them back on
    _stop(win)
