"""The window's flexion convention (asked once, remembered) and its View and Help menus."""

import sys

import pytest
from PySide6.QtCore import QSettings
from PySide6.QtWidgets import QApplication


@pytest.fixture
def no_choice():
    """No flexion convention remembered, before and after the test."""
    from app.main_window import FLEXION_KEY

    QSettings("KneeMKO", "KneeMKO").remove(FLEXION_KEY)
    yield FLEXION_KEY
    QSettings("KneeMKO", "KneeMKO").remove(FLEXION_KEY)


def _new_window(qtbot):
    from app.main_window import MainWindow

    w = MainWindow()
    qtbot.addWidget(w)
    w.show()
    qtbot.waitExposed(w)
    qtbot.wait(20)  # the first-start question would be asked now
    return w


def test_never_asked_offscreen_in_tests_or_screenshots(qtbot, no_choice, monkeypatch):
    from app.dialogs.flexion_dialog import FlexionDialog

    w = _new_window(qtbot)
    assert not w.findChildren(FlexionDialog)
    assert not w.flexion_choice_needed()  # offscreen Qt, and a test
    assert QSettings("KneeMKO", "KneeMKO").value(no_choice) is None
    # On a real display, outside tests, it is asked; never with --screenshot.
    from PySide6.QtGui import QGuiApplication

    monkeypatch.setattr(QGuiApplication, "platformName", staticmethod(lambda: "xcb"))
    monkeypatch.setenv("QT_QPA_PLATFORM", "xcb")
    monkeypatch.delenv("PYTEST_CURRENT_TEST", raising=False)
    monkeypatch.setattr(sys, "argv", ["kneemko"])
    assert w.flexion_choice_needed()
    monkeypatch.setattr(sys, "argv", ["kneemko", "--screenshot", "x.png"])
    assert not w.flexion_choice_needed()
    monkeypatch.setattr(sys, "argv", ["kneemko"])
    w.interactive = False  # a caller that knows nobody is there
    assert not w.flexion_choice_needed()
    w.interactive = None
    QSettings("KneeMKO", "KneeMKO").setValue(no_choice, False)
    assert not w.flexion_choice_needed()  # answered once: never again


def test_the_answer_is_applied_and_remembered_and_the_toolbar_updates_it(qtbot, no_choice):
    w = _new_window(qtbot)
    assert not w.state.flexion_positive and not w.act_flex.isChecked()
    dialog = w.ask_flexion_convention()
    assert dialog.isVisible() and dialog.isb.isChecked()  # the current convention
    dialog.clinical.setChecked(True)
    dialog.accept()
    assert w.state.flexion_positive and w.act_flex.isChecked()
    settings = QSettings("KneeMKO", "KneeMKO")
    assert str(settings.value(no_choice)).lower() == "true"
    # The next window starts with it.
    w2 = _new_window(qtbot)
    assert w2.state.flexion_positive and w2.act_flex.isChecked()
    # The toolbar toggle changes it, and the next start follows.
    w2.act_flex.trigger()
    assert not w2.state.flexion_positive
    assert str(settings.value(no_choice)).lower() == "false"
    w3 = _new_window(qtbot)
    assert not w3.state.flexion_positive and not w3.act_flex.isChecked()


def test_help_shows_the_readme_and_the_architecture_and_about(qtbot, window):
    from PySide6.QtWidgets import QTextBrowser

    titles = [a.text() for a in window.menuBar().actions()]
    assert "&Help" in titles and "&View" in titles
    window.act_readme.trigger()
    text = window.help_dialog.findChild(QTextBrowser, "help_text").toPlainText()
    assert window.help_dialog.isVisible()
    assert "kneemko run" in text and "Install and start" in text
    window.act_architecture.trigger()
    text = window.help_dialog.findChild(QTextBrowser, "help_text").toPlainText()
    assert "METHOD" in text and "natural_coordinates.py" in text
    window.act_about.trigger()
    assert window.about_box.isVisible() and "KneeMKO" in window.about_box.text()
    assert not window.about_box.isModal()


def test_view_menu_maximises_the_results_and_resets_the_layout(qtbot, window):
    docks = list(window.docks.values())
    assert all(d.isVisibleTo(window) for d in docks)
    before = window.tabs.width()
    window.act_maximise.setChecked(True)
    QApplication.processEvents()
    assert not any(d.isVisibleTo(window) for d in docks)
    assert window.tabs.width() > before + 300
    window.act_maximise.setChecked(False)
    QApplication.processEvents()
    assert all(d.isVisibleTo(window) for d in docks)
    # A dock floated (detached) and closed comes back with Reset layout.
    window.docks["view"].setFloating(True)
    window.docks["trial"].close()
    window.reset_layout()
    QApplication.processEvents()
    assert not window.docks["view"].isFloating()
    assert all(d.isVisibleTo(window) for d in docks)
    assert set(window.tabifiedDockWidgets(window.docks["trial"])) == {window.docks["models"],
                                                                     window.docks["view"]}


def test_a_layout_saved_by_an_older_window_is_not_restored(qtbot, window):
    from app.main_window import LAYOUT_VERSION

    settings = QSettings("KneeMKO", "KneeMKO")
    settings.setValue("window/state", window.saveState(LAYOUT_VERSION - 1))
    try:
        window.restore_layout()
        assert not window._layout_restored
        settings.setValue("window/state", window.saveState(LAYOUT_VERSION))
        window.restore_layout()
        assert window._layout_restored
    finally:
        settings.remove("window/state")
        settings.remove("window/geometry")


def test_the_window_has_the_presentation_view_in_its_view_menu(qtbot, window):
    """View > Presentation view (F5) is the window's own, installed once; it hides the
    trial dock and gives it back."""
    view = next(a.menu() for a in window.menuBar().actions()
                if a.menu() is not None and a.text().replace("&", "") == "View")
    acts = [a for a in view.actions() if a.text() == "Presentation view"]
    assert len(acts) == 1 and acts[0] is window.act_presentation
    assert acts[0].shortcut().toString() == "F5" and acts[0].isCheckable()
    trial_dock = window.docks["trial"]
    shown = trial_dock.isVisible()
    acts[0].trigger()
    qtbot.wait(50)
    assert window.presentation.is_on() and not trial_dock.isVisible()
    acts[0].trigger()
    qtbot.wait(50)
    assert not window.presentation.is_on() and trial_dock.isVisible() == shown
