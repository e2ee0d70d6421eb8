"""The main window: docks around the result tabs, a toolbar, menus, a status area.

Layout: the centre is the results, in tabs (the Bland-Altman grid, the models x DoFs
summary, sensitivity, w sweep), so that the grid has the whole centre width: its seven
model columns fit side by side at 1920 px. Around it, docks tabbed in one column on the
left: the trial, the knee models (models, stiffness, teaching) and the 3D scene over the
kinematics curves. Docks can be moved, floated (detached) or hidden (View menu, which
also maximises the centre and resets the layout); their places and sizes are
remembered. Every panel observes the :class:`StudyState`.

The 3D scene and the curves (:data:`DEFERRED`) are built just after the window's first
paint with no study being prepared (at start: once the demo is on screen), or at once
when their dock is shown or a panel is read (:mod:`app.deferred_panels`).
"""

from __future__ import annotations

import importlib

from PySide6.QtCore import QEvent, Qt, QTimer
from PySide6.QtGui import QAction, QKeySequence
from PySide6.QtWidgets import (
    QDockWidget,
    QFileDialog,
    QHBoxLayout,
    QLabel,
    QMainWindow,
    QMessageBox,
    QProgressBar,
    QSizePolicy,
    QSlider,
    QSplitter,
    QTabWidget,
    QToolBar,
    QWidget,
)

from .panels.frames import frames_text
from .state import MODEL_SHORT, StudyState

#: (module, class) of each panel; a panel that cannot be built is shown as a notice.
PANELS = {
    "trial": ("app.panels.trial", "TrialPanel"),
    "trial_list": ("app.panels.trial_list", "TrialList"),
    "models": ("app.panels.models", "ModelsPanel"),
    "stiffness": ("app.panels.stiffness_editor", "StiffnessEditor"),
    "teaching": ("app.panels.teaching", "TeachingPanel"),
    "bland_altman": ("app.panels.bland_altman", "BlandAltmanGrid"),
    "curves": ("app.panels.curves", "KinematicsCurves"),
    "scene": ("app.panels.scene3d", "Scene3D"),
    "sensitivity": ("app.panels.sensitivity", "SensitivityPanel"),
    "sweep": ("app.panels.sensitivity", "SweepPanel"),
    "summary": ("app.panels.summary_table", "SummaryTable"),
}

#: Panels of the "3D and curves" dock, built after the window's first paint (in order).
DEFERRED = ("scene", "curves")

#: The centre's tabs, in order: (panel, title).
CENTRE_TABS = (("bland_altman", "Bland-Altman"), ("summary", "Summary"),
               ("sensitivity", "Sensitivity"), ("sweep", "w sweep"))
#: Bounds (px) of the dock column's default width: the trial panel's form needs the
#: lower one; wider screens give the rest to the centre.
DOCK_WIDTH = (390, 560)
#: Version of the saved dock layout (``saveState``): a layout saved by an older window
#: (docks elsewhere, other docks) is not restored over this one's.
LAYOUT_VERSION = 2
#: QSettings key of the flexion display convention ("true": flexion +), asked once.
FLEXION_KEY = "display/flexion_positive"
#: Qt platforms without a user to answer a question.
NON_INTERACTIVE_PLATFORMS = ("offscreen", "minimal")

FILE_FILTER = ("Studies and trials (*.json *.c3d *.C3D *.mat *.xml *.trc);;"
               "Study (*.json);;C3D (*.c3d *.C3D);;ISB STA (*.mat *.xml);;TRC (*.trc);;All (*)")


def _make_panel(key, state, parent):
    module, cls = PANELS[key]
    try:
        return getattr(importlib.import_module(module), cls)(state, parent)
    except Exception as err:  # noqa: BLE001 - one broken panel must not stop the app
        label = QLabel(f"{key} panel unavailable: {err}")
        label.setWordWrap(True)
        label.setAlignment(Qt.AlignCenter)
        return label


def _placeholder(key):
    """What holds a deferred panel's place until it is built (a fraction of a second)."""
    from .deferred_panels import MINIMUM_SIZES

    label = QLabel(f"Preparing the {'3D view' if key == 'scene' else 'curves'}…")
    label.setObjectName(f"placeholder_{key}")
    label.setAlignment(Qt.AlignCenter)
    # The panel's own minimum: the dock is laid out for it (hidden behind the trial's
    # tab, the dock keeps that layout, and saves it, until it is shown).
    label.setMinimumSize(*MINIMUM_SIZES[key])
    label.setStyleSheet("background: white; color: #666;")
    return label


def grid_width_needed(n_models=7):
    """Centre width (px) at which the Bland-Altman grid shows ``n_models`` columns
    without scrolling: its minimum cell width, its margins, the tab and scroll frames
    and a vertical scroll bar."""
    try:
        from .panels.bland_altman import CELL_W
    except Exception:  # noqa: BLE001 - a broken panel is shown as a notice
        CELL_W = 178
    return n_models * CELL_W + 20 + 40


def _full_tab_titles(tabs):
    """Tab titles are never elided: scroll buttons when they do not fit."""
    bar = tabs.tabBar()
    bar.setElideMode(Qt.ElideNone)
    bar.setUsesScrollButtons(True)
    bar.setExpanding(False)


def _scrolled(widget):
    """The widget in a scroll area, so its minimum size does not squeeze its neighbours."""
    from PySide6.QtWidgets import QFrame, QScrollArea

    area = QScrollArea()
    area.setWidget(widget)
    area.setWidgetResizable(True)
    area.setFrameShape(QFrame.NoFrame)
    return area


class MainWindow(QMainWindow):
    """KneeMKO's main window."""

    def __init__(self, state: StudyState | None = None, session_folder=None):
        super().__init__()
        self.state = state or StudyState(self)
        from .session import Autosave

        self.autosave = Autosave(self.state, session_folder, parent=self)
        #: Asked for a file a study names but that moved: (setting, path) -> new path/None.
        self.locate_file = self._locate_dialog
        self.setWindowTitle("KneeMKO")
        self.resize(self.default_size())
        self.setAcceptDrops(True)
        from .deferred_panels import Panels

        self.panels = Panels()
        # Builds the deferred panels one per event-loop turn, after a paint.
        self._deferred_timer = QTimer(self)
        self._deferred_timer.setSingleShot(True)
        self._deferred_timer.setInterval(0)
        self._deferred_timer.timeout.connect(self._build_deferred)
        self._build_central()
        self._build_docks()
        self._build_toolbar()
        self._build_status()
        from .presentation import install

        install(self)  # View > Presentation view (F5), for a projector
        s = self.state
        s.sig_message.connect(self._show_message)
        s.sig_progress.connect(self._on_progress)
        s.sig_busy.connect(self._on_busy)
        s.sig_study_loaded.connect(self._on_loaded)
        s.sig_time.connect(self._on_time)
        s.sig_result.connect(self._on_result)
        s.sig_settings_changed.connect(self._on_settings)
        self.autosave.sig_state.connect(self._on_autosave_state)
        from .export import export_of

        export = export_of(s)  # the window's exports (the trial list's too)
        export.sig_progress.connect(self._on_export_progress)
        export.sig_running.connect(self._on_export_running)
        self.act_cancel.triggered.connect(export.cancel)
        trials = self._trial_list()
        if trials is not None:
            self.autosave.watch_trials(trials)  # a multi-trial study's edits autosaved
        self._layout_restored = False
        #: Whether a user is there to answer the first-start question: None = guess
        #: (:meth:`flexion_choice_needed`); a caller that knows sets it.
        self.interactive = None
        self._apply_flexion_setting()
        self._play = QTimer(self)
        self._play.setInterval(33)
        self._play.timeout.connect(self._step_time)

    # ------------------------------------------------------------------ layout
    def _build_central(self):
        # The centre holds the results only: the Bland-Altman grid gets its whole width
        # (seven models side by side at 1920 px), the 3D view and curves are a dock.
        self.tabs = QTabWidget()
        self.tabs.setObjectName("centre_tabs")
        for key, title in CENTRE_TABS:
            self.panels[key] = _make_panel(key, self.state, self)
            self.tabs.addTab(_scrolled(self.panels[key]), title)
        _full_tab_titles(self.tabs)
        self.setCentralWidget(self.tabs)

    def _build_docks(self):
        self.panels["trial"] = _make_panel("trial", self.state, self)
        # The trial list of a multi-trial study above the selected trial's panel.
        self.panels["trial_list"] = _make_panel("trial_list", self.state, self)
        trial_split = QSplitter(Qt.Vertical)
        trial_split.addWidget(self.panels["trial_list"])
        trial_split.addWidget(self.panels["trial"])
        trial_split.setStretchFactor(1, 1)
        side = QTabWidget()
        for key, title in (("models", "Models"), ("stiffness", "Stiffness"),
                           ("teaching", "Teaching")):
            self.panels[key] = _make_panel(key, self.state, self)
            side.addTab(_scrolled(self.panels[key]), title)
        _full_tab_titles(side)
        self.side_tabs = side
        view = QSplitter(Qt.Vertical)
        view.setObjectName("scene_curves_split")
        self.view_split = view
        for index, key in enumerate(DEFERRED):
            view.addWidget(_placeholder(key))
            self.panels.defer(key, lambda key=key, index=index: self._build_view_panel(key,
                                                                                       index))
        view.setSizes([450, 500])
        self.docks = {}
        for key, title, widget in (("trial", "Trial", trial_split),
                                   ("models", "Knee models", side),
                                   ("view", "3D and curves", view)):
            dock = QDockWidget(title, self)
            dock.setObjectName(f"dock_{key}")
            dock.setWidget(widget)
            self.docks[key] = dock
        # Shown (its tab clicked) before the deferred build: built now, never a placeholder.
        self.docks["view"].visibilityChanged.connect(
            lambda visible: visible and self.panels.build_all())
        self._place_docks()

    def _build_view_panel(self, key, index):
        """Build the deferred panel ``key`` in its place (``index``) in the view split."""
        panel = _make_panel(key, self.state, self)
        old = self.view_split.replaceWidget(index, panel)  # same size and visibility
        if old is not None:
            old.deleteLater()
        return panel

    def _build_deferred(self):
        """One deferred panel built; the next one at the next turn of the event loop."""
        if self.panels.build_next():
            self._deferred_timer.start()

    def event(self, event):  # noqa: D102 - Qt's
        handled = super().event(event)
        # UpdateRequest: the window has just painted. Without a study being prepared,
        # what it shows is final (at start, the demo): the deferred panels can come.
        if event.type() == QEvent.UpdateRequest and self.panels.pending() \
                and not self._deferred_timer.isActive() \
                and not self.state.runner.is_running("load"):
            self._deferred_timer.start()
        return handled

    def _place_docks(self):
        """The default layout: the three docks tabbed in one column on the left."""
        docks = [self.docks[k] for k in ("trial", "models", "view")]
        self.setTabPosition(Qt.AllDockWidgetAreas, QTabWidget.North)
        for dock in docks:
            self.addDockWidget(Qt.LeftDockWidgetArea, dock)
            dock.setFloating(False)  # a detached dock comes back (Reset layout)
            dock.show()
        for a, b in zip(docks, docks[1:]):
            self.tabifyDockWidget(a, b)
        docks[0].raise_()

    def default_size(self):
        """The window's size before any is remembered: 1600 x 1000 (tests, offscreen
        screenshots), on a screen its free area (a 1366 x 768 laptop's, a 1920 x 1080
        desktop's, where the grid then shows all seven models)."""
        from PySide6.QtCore import QSize
        from PySide6.QtGui import QGuiApplication

        size = QSize(1600, 1000)
        screen = QGuiApplication.primaryScreen()
        if screen is None or QGuiApplication.platformName() in NON_INTERACTIVE_PLATFORMS:
            return size
        return screen.availableGeometry().size()

    def default_dock_width(self, width=None):
        """Width (px) of the dock column at a window width: what the Bland-Altman grid's
        seven columns leave, between :data:`DOCK_WIDTH` bounds."""
        width = self.width() if width is None else width
        lo, hi = DOCK_WIDTH
        return int(min(max(width - grid_width_needed(), lo), hi))

    def reset_layout(self):
        """Docks back in their default places and sizes (View > Reset layout)."""
        self.act_maximise.setChecked(False)
        for dock in self.docks.values():
            self.removeDockWidget(dock)
        self._place_docks()
        self.resizeDocks([self.docks["trial"]], [self.default_dock_width()], Qt.Horizontal)

    def _maximise_centre(self, on):
        """Hide the docks (the grid takes the window), or show those hidden again."""
        if on:
            self._hidden_by_maximise = [d for d in self.docks.values() if d.isVisible()]
            for dock in self._hidden_by_maximise:
                dock.hide()
        else:
            for dock in getattr(self, "_hidden_by_maximise", []):
                dock.show()
            self._hidden_by_maximise = []

    def _build_toolbar(self):
        tb = QToolBar("Main", self)
        tb.setObjectName("toolbar_main")
        self.addToolBar(tb)
        self.act_open = QAction("Open…", self, shortcut=QKeySequence.Open,
                                triggered=self.open_dialog)
        self.act_save = QAction("Save study", self, shortcut=QKeySequence.Save,
                                triggered=lambda checked=False: self.save_study())
        self.act_save_as = QAction("Save study as…", self, shortcut=QKeySequence.SaveAs,
                                   triggered=lambda: self.save_study(ask=True))
        # triggered(bool) would pass `checked` as the path: call without arguments. The
        # export runs on while the window stays usable (its end is in the status bar).
        self.act_export = QAction("Export report…", self,
                                  triggered=lambda checked=False: self.export_report(wait=False))
        self.act_run = QAction("Run", self, shortcut="Ctrl+R", triggered=self.run)
        self.act_cancel = QAction("Cancel", self, shortcut="Esc", triggered=self.state.cancel)
        self.act_cancel.setEnabled(False)
        self.act_flex = QAction("Flexion +", self, checkable=True,
                                toggled=self.state.set_flexion_positive)
        self.act_flex.setToolTip("Display flexion as positive (stored convention: extension +); "
                                 "remembered for the next start")
        self.act_flex.setChecked(self.state.flexion_positive)
        self.act_play = QAction("Play", self, checkable=True, toggled=self._toggle_play)
        for a in (self.act_open, self.act_run, self.act_cancel):
            tb.addAction(a)
        tb.addSeparator()
        tb.addAction(self.act_flex)
        tb.addAction(self.act_play)
        self.time_slider = QSlider(Qt.Horizontal)
        self.time_slider.setMinimumWidth(300)
        self.time_slider.valueChanged.connect(self.state.set_time)
        tb.addWidget(self.time_slider)
        self.time_label = QLabel(" t = – ")
        tb.addWidget(self.time_label)
        self.act_undo = QAction("Undo", self, shortcut=QKeySequence.Undo,
                                triggered=self.state.undo)
        self.act_redo = QAction("Redo", self, shortcut=QKeySequence.Redo,
                                triggered=self.state.redo)
        self.addAction(self.act_undo)
        self.addAction(self.act_redo)
        menu = self.menuBar().addMenu("&File")
        menu.addAction(self.act_open)
        menu.addAction(self.act_save)
        menu.addAction(self.act_save_as)
        menu.addAction(self.act_export)
        menu.addSeparator()
        trials = self._trial_list()
        if trials is not None:
            # A multi-trial study is started here too (its list is hidden until then).
            self.act_new_files = QAction("New multi-trial study from files…", self,
                                         triggered=lambda: trials.add_files(new=True))
            self.act_new_folder = QAction("New multi-trial study from a folder…", self,
                                          triggered=lambda: trials.add_folder(new=True))
            menu.addAction(self.act_new_files)
            menu.addAction(self.act_new_folder)
            menu.addSeparator()
        menu.addAction(QAction("Quit", self, shortcut=QKeySequence.Quit, triggered=self.close))
        edit = self.menuBar().addMenu("&Edit")
        edit.addAction(self.act_undo)
        edit.addAction(self.act_redo)
        study = self.menuBar().addMenu("&Study")
        study.addAction(self.act_run)
        study.addAction(self.act_cancel)
        view = self.menuBar().addMenu("&View")
        view.addAction(self.act_flex)
        view.addSeparator()
        for dock in self.docks.values():
            view.addAction(dock.toggleViewAction())
        self.act_maximise = QAction("Maximise the results (hide the docks)", self,
                                    checkable=True, shortcut="Ctrl+M",
                                    toggled=self._maximise_centre)
        self.act_reset_layout = QAction("Reset layout", self, triggered=self.reset_layout)
        view.addSeparator()
        view.addAction(self.act_maximise)
        view.addAction(self.act_reset_layout)
        helpm = self.menuBar().addMenu("&Help")
        self.act_readme = QAction("README: install, commands, conventions", self,
                                  shortcut=QKeySequence.HelpContents,
                                  triggered=lambda: self.show_document("README.md"))
        self.act_architecture = QAction("Method and architecture", self,
                                        triggered=lambda: self.show_document("ARCHITECTURE.md"))
        self.act_about = QAction("About KneeMKO", self, triggered=self.show_about)
        for a in (self.act_readme, self.act_architecture, self.act_about):
            helpm.addAction(a)

    def _build_status(self):
        bar = self.statusBar()
        self.message = QLabel("Open a trial or a study (File > Open, or drop a file here).")
        # A long message is cut at the window's edge, never widens the window.
        self.message.setSizePolicy(QSizePolicy.Ignored, QSizePolicy.Preferred)
        self.message.setMinimumWidth(120)
        bar.addWidget(self.message, 1)
        box = QWidget()
        lay = QHBoxLayout(box)
        lay.setContentsMargins(0, 0, 0, 0)
        self.progress = {}
        # Every bar is always there, at a fixed size: showing or hiding one would re-lay
        # out the window and repaint every plot at each live re-solve.
        short = {"none": "None", "spherical": "Sph", "hinge": "Hinge", "parallel": "Par16",
                 "parallel_soft": "Par17", "coupling": "Coupl", "elastic": "Elastic"}
        names = [(f"solve:{code}", short.get(code, label)) for code, label in MODEL_SHORT.items()]
        names += [("sensitivity", "Sens"), ("sweep", "w sweep")]
        lay.setSpacing(2)
        for name, label in names:
            pb = QProgressBar()
            pb.setFormat(f"{label} %p%")
            # As narrow as its text allows: the message keeps room at 1366 px.
            pb.setFixedWidth(pb.fontMetrics().horizontalAdvance(f"{label} 100%") + 10)
            pb.setRange(0, 100)
            pb.setValue(0)
            pb.setToolTip(f"progress of {name}")
            lay.addWidget(pb)
            self.progress[name] = pb
        bar.addPermanentWidget(box)
        # Shown while autosave cannot write (full or read-only disk).
        self.autosave_label = QLabel("Autosave off")
        self.autosave_label.setStyleSheet("color: #b00; font-weight: bold;")
        self.autosave_label.hide()
        bar.addPermanentWidget(self.autosave_label)

    # ----------------------------------------------------------------- actions
    def _settings(self):
        from PySide6.QtCore import QSettings

        return QSettings("KneeMKO", "KneeMKO")

    def _last_folder(self):
        return str(self._settings().value("last_folder", ""))

    def open_dialog(self):
        path, _ = QFileDialog.getOpenFileName(self, "Open a study or a trial",
                                              self._last_folder(), FILE_FILTER)
        if path:
            self.open_path(path)

    def open_path(self, path):
        """Open a study (asking for files that moved) or a trial file."""
        import os

        from solver.study.study_file import Study
        from solver.trials import TrialError

        from .session import missing_files, relocate

        self._settings().setValue("last_folder", os.path.dirname(os.path.abspath(path)))
        self.message.setText(f"Loading {path}…")
        trials = self._trial_list()
        if trials is not None and trials.open_study(path):
            return
        if str(path).lower().endswith(".json"):
            try:
                study = Study.load(path)
            except TrialError as err:
                self._show_message("error", str(err))
                return
            for key, missing in missing_files(study):
                new = self.locate_file(key, missing)
                if not new:
                    self._show_message("error", f"{path}: the {key} file {missing} is missing "
                                                "(it may have moved); the study was not opened")
                    return
                relocate(study, key, new)
            self.autosave.source = os.path.abspath(path)
            self.state.load(study)
        else:
            self.state.load_path(path)
        try:
            from .recent import add_recent

            add_recent(path)
        except Exception:  # noqa: BLE001 - recent files are a convenience
            pass

    def _trial_list(self):
        """The multi-trial list panel, or None when it could not be built."""
        panel = self.panels.get("trial_list")
        return panel if hasattr(panel, "open_study") else None

    def _locate_dialog(self, key, missing):
        import os

        box = QMessageBox(QMessageBox.Question, "KneeMKO",
                          f"The study's {key} file is missing:\n{missing}\n\nIt may have "
                          "moved. Locate it?", QMessageBox.Open | QMessageBox.Cancel, self)
        if box.exec() != QMessageBox.Open:
            return None
        new, _ = QFileDialog.getOpenFileName(self, f"Locate {os.path.basename(missing)}",
                                             os.path.dirname(missing))
        return new or None

    def save_study(self, ask=False, path=None):
        """Save the study (the same file ``kneemko run`` reads; paths relative to it).

        A study that lives in a KneeMKO temporary folder (a synthetic trial, removed at
        exit) is never saved there: Save asks for a place, and the files the study names
        in the temporary folder are copied beside the chosen study file (never over a
        file already there) so that the saved study still opens after exit.

        Returns
        -------
        str or None
            The path written, or None (cancelled, refused or failed: a message says why).
        """
        import os

        from solver.trials import TrialError

        from .dialogs.synthetic_dialog import is_session_path

        trials = self._trial_list()
        if trials is not None and trials.active:
            # The multi-trial study, never the shown trial's single-trial study over it.
            return trials.save_study(path=path, ask=ask)
        s = self.state
        if s.study is None:
            return None
        source = str(self.autosave.source or "")
        if not path and not ask and source.endswith(".json") and not is_session_path(source):
            path = source
        if not path:
            path, _ = QFileDialog.getSaveFileName(self, "Save study", self._last_folder(),
                                                  "Study (*.json)")
            if not path:
                return None
            if not path.lower().endswith(".json"):
                path += ".json"
        path = os.path.abspath(os.fspath(path))
        if is_session_path(path):
            self._show_message("error", f"{path}: this is a temporary folder removed when "
                                        "KneeMKO exits; save the study somewhere else")
            return None
        try:
            copied = self._keep_temporary_files(s.study, os.path.dirname(path))
            s.study.save(path)
        except (TrialError, OSError) as err:
            self._show_message("error", f"{path}: the study could not be saved "
                                        f"({getattr(err, 'strerror', None) or err})")
            return None
        s.study.folder, s.study.path = os.path.dirname(path), path
        self.autosave.source = path
        self.autosave.dirty = False
        self.autosave.save_now()
        extra = f" with its {len(copied)} trial file(s) copied beside it" if copied else ""
        self.message.setText(f"Study saved to {path}{extra}")
        return path

    @staticmethod
    def _keep_temporary_files(study, folder):
        """Copy the files the study names in a KneeMKO temporary folder into ``folder``.

        The study's settings then name the copies. An existing file is never replaced: a
        copy with the same content is reused, otherwise the copy gets a free name.
        Returns the paths copied.
        """
        import filecmp
        import os
        import shutil

        from .dialogs.synthetic_dialog import is_session_path
        from .session import FILE_KEYS

        os.makedirs(folder, exist_ok=True)
        copied = []
        for key in FILE_KEYS:
            src = study.resolve(key)
            if not src or src == "trial" or str(src).startswith("preset:"):
                continue
            if not is_session_path(src) or not os.path.isfile(src):
                continue
            stem, ext = os.path.splitext(os.path.basename(src))
            # A synthetic truth's STA-free markers live beside it, named after it: they go
            # with it, under the same new name.
            side = os.path.splitext(src)[0] + ".markers.json"
            extras = [(side, ".markers.json")] if key == "truth" and os.path.isfile(side) \
                else []
            for n in range(1, 1000):
                base = os.path.join(folder, stem + (f"-{n}" if n > 1 else ""))
                pairs = [(src, base + ext)] + [(f, base + tail) for f, tail in extras]
                if any(os.path.exists(d) and not (os.path.isfile(d) and
                                                  filecmp.cmp(f, d, shallow=False))
                       for f, d in pairs):
                    continue  # a different file has this name: try the next
                try:
                    for f, d in pairs:
                        if os.path.exists(d):
                            continue  # the same file is already there
                        with open(f, "rb") as fin, open(d, "xb") as fout:  # x: never replace
                            try:
                                shutil.copyfileobj(fin, fout)
                            except BaseException:
                                fout.close()
                                os.unlink(d)  # our own half copy
                                raise
                        copied.append(d)
                except FileExistsError:
                    continue
                dst = pairs[0][1]
                break
            else:
                raise OSError(f"no free name for a copy of {src} in {folder}")
            study.settings[key] = os.path.abspath(dst)
        return copied

    def export_report(self, path=None, wait=True):
        """Write the results shown (as a results folder next to it) and a PDF/HTML report,
        off the GUI thread (:mod:`app.export`: progress in the status bar, the toolbar's
        Cancel stops it, one export at a time).

        The results go to ``<report>_results``. If a folder of that name exists that
        KneeMKO did not write, ``write_results`` refuses to replace it and the results are
        written beside it, in ``<report>_results-2`` (-3, ...). A failure is shown as one
        message; a failure or a cancel leaves nothing written, any previous report and
        results folder as they were.

        Parameters
        ----------
        path : str, optional
            The report (``.pdf`` or ``.html``); default: asked.
        wait : bool
            Return once the export has ended (the event loop turns meanwhile); False
            (File > Export report) returns as soon as it has started.

        Returns
        -------
        str or None
            The report's path (with ``wait=False``: the path being written), or None
            (nothing to export, an export already running, cancelled, or failed).
        """
        import os

        from .export import choose_results_folder, export_of, snapshot_single

        trials = self._trial_list()
        if trials is not None and trials.active:
            return trials.export_report(path, wait=wait)
        export = export_of(self.state)
        if export.running:
            self._show_message("warning", export.busy_message()[:1].upper()
                               + export.busy_message()[1:])
            return None
        s = self.state
        if not s.runs:
            self._show_message("warning", "run the models before exporting a report")
            return None
        if not path:
            path, chosen = QFileDialog.getSaveFileName(self, "Export report", self._last_folder(),
                                                       "PDF (*.pdf);;HTML (*.html)")
            if not path:
                return None
            if not path.lower().endswith((".pdf", ".html")):
                path += ".html" if "html" in (chosen or "").lower() else ".pdf"
        path = os.path.abspath(os.fspath(path))
        try:
            folder, beside = choose_results_folder(path)
            results = snapshot_single(self._results_to_export())
        except Exception as err:  # noqa: BLE001 - one message, the window stays usable
            from .export import Outcome, failure_text

            self._show_message("error", failure_text(Outcome("failed", path, "", error=err)))
            return None
        export.start("single", results, path, folder, beside, done=self._export_done)
        if not wait:
            return path
        outcome = export.wait()
        return path if outcome is not None and outcome.status == "done" else None

    def _export_done(self, outcome):
        """The status bar says where the report and results went, or why not."""
        from .export import outcome_message

        level, text = outcome_message(outcome)
        if level == "error":
            self._show_message("error", text)
        else:
            self.message.setText(text)

    def _on_export_progress(self, fraction, message):
        self.message.setText(f"Exporting the report: {int(100 * fraction)}% ({message})")

    def _on_export_running(self, running):
        self.act_cancel.setEnabled(running or self.state.runner.is_running())

    def _results_to_export(self):
        """The shown results as ``kneemko run`` writes them (a StudyResults)."""
        from solver.study.run import StudyResults, method_record
        from solver.trials.load import describe

        s = self.state
        p = s.prepared
        U_ref, what = s.comparison()
        # The run warnings go with the results, as kneemko run writes them.
        notes = list(p.notes) + [w for run in s.runs.values() for w in run.warnings]
        # Results that no longer match the settings written beside them: the report says so.
        notes += [f"warning: the {MODEL_SHORT.get(code, code)} results are stale: {why}"
                  for code, why in getattr(s, "stale", {}).items()]
        return StudyResults(name=s.settings.get("name") or "", settings=s.study.to_dict(),
                            trial_info=describe(p.trial), time=p.time_compare,
                            U_reference=p.U_reference, compared_with=what,
                            runs=dict(s.runs), sensitivity=s.sensitivity, sweep=s.sweep,
                            notes=notes, time_solve=p.time_solve,
                            method=method_record(s.study, p, s.runs, s.auto_w),
                            basis={k: v for k, v in s.basis.items() if k != "mask"},
                            comparison_label=s.comparison_label())

    #: Run also starts the w sweep and the sensitivity analysis when they are this cheap
    #: (frames x runs problems), so that after one click no panel is left empty.
    AUTO_ANALYSES_PROBLEMS = 120_000

    def run(self):
        """Solve every chosen model; then, on small trials, the w sweep and sensitivity."""
        from .export import export_of

        busy = export_of(self.state).busy_message()
        if busy:  # the results being exported stay those shown until it ends
            self._show_message("warning", busy[:1].upper() + busy[1:])
            return
        trials = self._trial_list()
        if trials is not None and trials.active:
            trials.run_all()
            return
        s = self.state
        if s.prepared is None:
            s.run_models()
            return
        pending = set(s.models())
        small = len(s.prepared.markers) * int(s.settings["sensitivity"]["runs"]) \
            <= self.AUTO_ANALYSES_PROBLEMS

        def on_result(code):
            pending.discard(code)
            if not pending:
                s.sig_result.disconnect(on_result)
                if small and "elastic" in s.models():
                    s.run_sweep()
                    s.run_sensitivity()

        s.sig_result.connect(on_result)
        s.run_models()

    def dragEnterEvent(self, event):  # noqa: N802 - Qt naming
        if event.mimeData().hasUrls():
            event.acceptProposedAction()

    def dropEvent(self, event):  # noqa: N802
        urls = event.mimeData().urls()
        if urls:
            self.open_path(urls[0].toLocalFile())

    def _toggle_play(self, on):
        self._play.start() if on else self._play.stop()

    def _step_time(self):
        n = self.state.n_frames()
        if n:
            self.state.set_time((self.state.time_index + 1) % n)

    # --------------------------------------------------------------- reactions
    def _on_loaded(self):
        s = self.state
        n = s.n_frames()
        self.time_slider.blockSignals(True)
        self.time_slider.setRange(0, max(n - 1, 0))
        self.time_slider.setValue(0)
        self.time_slider.blockSignals(False)
        self._on_time(0)
        name = s.settings.get("name") or s.prepared.trial.provenance.file
        self.setWindowTitle(f"KneeMKO – {name}")
        off = "" if self.autosave.enabled else " Autosave is off (the disk cannot be written)."
        self.message.setText(f"Loaded {name}: {frames_text(s.prepared)}. Press Run to solve "
                             f"the models.{off}")

    def _on_time(self, index):
        if self.state.prepared is None:
            return
        t = self.state.prepared.time_compare
        if len(t):
            self.time_label.setText(f" t = {t[index]:.3f} s ")
        if self.time_slider.value() != index:
            self.time_slider.blockSignals(True)
            self.time_slider.setValue(index)
            self.time_slider.blockSignals(False)

    def _on_settings(self, key):
        if key != "display":
            return
        if self.act_flex.isChecked() != self.state.flexion_positive:
            self.act_flex.blockSignals(True)
            self.act_flex.setChecked(self.state.flexion_positive)
            self.act_flex.blockSignals(False)
        # Any switch (toolbar, View menu, models panel) is the user's choice: kept.
        self._settings().setValue(FLEXION_KEY, bool(self.state.flexion_positive))

    # ------------------------------------------------------ flexion convention
    def _apply_flexion_setting(self):
        """Show flexion as the user chose at an earlier start (nothing when never asked)."""
        saved = self._settings().value(FLEXION_KEY)
        if saved is not None:
            on = str(saved).lower() in ("true", "1")
            if on != self.state.flexion_positive:
                self.state.set_flexion_positive(on)  # the toolbar follows (_on_settings)

    def flexion_choice_needed(self):
        """Whether to ask for the flexion display convention now: never chosen, and an
        interactive run (not ``--screenshot``, tests, the benchmark, offscreen or minimal
        Qt, where nobody would answer)."""
        import os
        import sys

        from PySide6.QtGui import QGuiApplication

        if self._settings().value(FLEXION_KEY) is not None:
            return False
        if self.interactive is not None:  # said by the caller (kneemko --screenshot)
            return bool(self.interactive)
        if QGuiApplication.platformName() in NON_INTERACTIVE_PLATFORMS:
            return False
        if os.environ.get("QT_QPA_PLATFORM", "") in NON_INTERACTIVE_PLATFORMS:
            return False
        if os.environ.get("PYTEST_CURRENT_TEST") or "--screenshot" in sys.argv:
            return False
        main = getattr(sys.modules.get("__main__"), "__spec__", None)
        return getattr(main, "name", "") != "app.bench_gui"  # python -m app.bench_gui

    def ask_flexion_convention(self):
        """The first-start question (window-modal, not blocking): how to show flexion.

        The answer is stored (:data:`FLEXION_KEY`) and applied; closing the dialog
        without an answer keeps extension + and asks again at the next start.
        """
        from .dialogs.flexion_dialog import FlexionDialog

        dialog = FlexionDialog(self.state.flexion_positive, self)
        dialog.accepted.connect(lambda: self.state.set_flexion_positive(dialog.flexion_positive()))
        dialog.open()
        self.flexion_dialog = dialog
        return dialog

    # -------------------------------------------------------------------- help
    def show_document(self, name):
        """Show one of the project's documents (README.md, ARCHITECTURE.md) in a window."""
        from .dialogs.help_dialog import show_document

        self.help_dialog = show_document(name, self)
        return self.help_dialog

    def show_about(self):
        from .dialogs.help_dialog import about_text

        box = QMessageBox(QMessageBox.Information, "About KneeMKO", about_text(),
                          QMessageBox.Ok, self)
        box.setTextFormat(Qt.RichText)
        box.setModal(False)
        box.setObjectName("about_box")
        box.show()
        self.about_box = box
        return box

    def _on_result(self, code):
        pb = self.progress.get(f"solve:{code}")
        if pb is not None:
            pb.setValue(100)
        run = self.state.runs.get(code)
        if run is not None:
            conv = run.result.converged.mean() * 100
            self.message.setText(f"{MODEL_SHORT[code]}: {conv:.0f}% of frames converged")

    def _on_progress(self, name, fraction, message):
        pb = self.progress.get(name)
        if pb is not None:
            value = int(100 * fraction)
            if value != pb.value():
                pb.setValue(value)

    def _on_busy(self, busy):
        from .export import export_of

        self.act_cancel.setEnabled(busy or export_of(self.state).running)

    def _on_autosave_state(self, on, why):
        self.autosave_label.setVisible(not on)
        self.autosave_label.setToolTip(why)
        if on:
            self.message.setText("Autosave is on again.")
        else:
            self._show_message("warning", why[:1].upper() + why[1:])

    def _show_message(self, level, text):
        self.message.setText(text.splitlines()[0] if text else "")
        if level == "error":
            # Non-modal: the window stays usable, a test or a screenshot is not blocked.
            box = QMessageBox(QMessageBox.Warning, "KneeMKO", text, QMessageBox.Ok, self)
            box.setModal(False)
            box.setObjectName("error_box")
            box.show()
            self.last_error = text

    def showEvent(self, event):  # noqa: N802
        super().showEvent(event)
        if not getattr(self, "_docks_sized", False):
            self._docks_sized = True
            if not self._layout_restored:
                self.resizeDocks([self.docks["trial"]], [self.default_dock_width()],
                                 Qt.Horizontal)
            if self.flexion_choice_needed():
                QTimer.singleShot(0, self.ask_flexion_convention)

    def resizeEvent(self, event):  # noqa: N802
        super().resizeEvent(event)
        # Before the first show (a screenshot's or a test's resize), follow the size.
        if not getattr(self, "_docks_sized", False) and not self._layout_restored:
            self.resizeDocks([self.docks["trial"]], [self.default_dock_width()],
                             Qt.Horizontal)

    def restore_layout(self):
        """The window's size and docks as the user left them (a layout saved by an older
        window, :data:`LAYOUT_VERSION`, is ignored)."""
        st = self._settings()
        geo, state = st.value("window/geometry"), st.value("window/state")
        if geo is not None:
            self.restoreGeometry(geo)
        if state is not None:
            self._layout_restored = bool(self.restoreState(state, LAYOUT_VERSION))

    def closeEvent(self, event):  # noqa: N802
        st = self._settings()
        st.setValue("window/geometry", self.saveGeometry())
        st.setValue("window/state", self.saveState(LAYOUT_VERSION))
        self.autosave.clean_exit()
        from .export import export_of

        export = export_of(self.state)
        export.cancel()  # nothing half-written stays
        self.state.cancel()
        self.state.runner.wait(2000)
        export.runner.wait(5000)
        self._deferred_timer.stop()
        self.panels.drop_pending()  # not built only to be shut down
        for panel in self.panels.built():
            close = getattr(panel, "shutdown", None)
            if close:
                close()
        super().closeEvent(event)
