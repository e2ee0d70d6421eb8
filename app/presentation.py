"""The presentation view: the window for a projector (View > Presentation view, F5).

A lecture shows a few things large: the 3D scene beside the kinematics curves, ONE row of
the Bland-Altman grid (a DoF: the grid's rows are the DoFs, its columns the models) and a
banner with the current guided experiment's title, step, what to look at and the
question, with Previous / Next (and Show the answer). :class:`Presentation` turns it on
and off on a :class:`~app.main_window.MainWindow`:

- on: the window's layout is saved (``saveState``, ``saveGeometry``, the current tabs,
  the 3D/curves splitter), the trial and knee-model docks, the menus, toolbar and status
  bar are hidden (the banner's Exit, or F5, ends the view), the 3D and curves
  dock goes to the top with the scene and the curves side by side, under the banner, the
  centre shows only the Bland-Altman grid's row the step is about
  (:func:`app.panels.scenarios.step_dof`; the first row when it names none), and text is
  :meth:`Presentation.scale_for` times larger (1.5 at 1366 x 768, so that a projected
  label is as readable at 1920 x 1080); the 3D scene shows the model the step looks at
  (:func:`~app.panels.scenarios.step_model`), and Page Down / Page Up (a presenter's
  remote) go to the next / previous step;
- off: everything as it was, to the byte of ``saveState``.

:func:`install` adds the checkable action to the window's View menu. ``python -m
app.presentation --scenario NAME --out PNG --size 1366x768`` runs a shipped scenario and
saves a screenshot of the view (docs/presentation_*.png).
"""

from __future__ import annotations

import html
import re

from PySide6.QtCore import QObject, Qt, QTimer, Signal
from PySide6.QtGui import QAction, QFont
from PySide6.QtWidgets import (
    QApplication,
    QDockWidget,
    QFrame,
    QHBoxLayout,
    QLabel,
    QPushButton,
    QSizePolicy,
    QToolBar,
    QVBoxLayout,
    QWidget,
)

#: Text scale at 1366 x 768 (a projector's most common size); other sizes scale with the
#: window so that text keeps its share of the projected picture.
BASE_SCALE, BASE_SIZE = 1.5, (1366, 768)
SCALE_RANGE = (1.0, 2.5)
#: Largest scale of secondary text (the curves' axis titles, the scene's colour key),
#: which grows only with windows taller than 768 px; and of the banner's status note.
LABEL_SCALE, STATUS_SCALE = 1.5, 1.2
#: Share of the height below the banner given to the scene and curves when the grid
#: row's height is not known (the grid row has the rest); of the width, the scene's.
VIEW_SHARE, SCENE_SHARE = 0.6, 0.4
_PT = re.compile(r"font-size:\s*([0-9.]+)pt")


def _scaled_sheet(sheet, scale):
    """A style sheet with every ``font-size: Npt`` times ``scale``."""
    return _PT.sub(lambda m: f"font-size: {float(m.group(1)) * scale:g}pt", sheet)


class _Changes:
    """What the view changes in panels it does not own, each put back exactly by
    :meth:`restore`: the text of panels with no scale of their own (curves, 3D scene),
    made larger, and widgets hidden; every value is kept before it is changed."""

    def __init__(self):
        self._undo = []

    def scale(self, curves, scene, scale):
        """The curves' and the scene's text ``scale`` times larger."""
        # The curves' vertical axis titles must fit the six plots' height: at 768 px
        # they have no room to grow; taller windows give them some (the tick values
        # get the whole scale).
        label_scale = min(max(scale / BASE_SCALE, 1.0), LABEL_SCALE)
        # Each plot keeps at least three values on its vertical axis whatever its
        # height: between the two, so that they do not run into each other.
        value_scale = (scale + label_scale) / 2
        for plot in getattr(curves, "plots", []):
            self._axis(plot.getAxis("left"), value_scale, label_scale)
            self._axis(plot.getAxis("bottom"), scale, label_scale)
        # The scene's colour key is read once, not from the back row: it keeps its room.
        for label, k in ((getattr(curves, "legend", None), scale),
                         (getattr(curves, "note", None), scale),
                         (getattr(scene, "legend", None), label_scale)):
            if label is not None:
                sheet = label.styleSheet()
                self._undo.append(lambda lab=label, s=sheet: lab.setStyleSheet(s))
                label.setStyleSheet(_scaled_sheet(sheet, k))
        text = getattr(scene, "label", None)  # the VTK time and model line
        if text is not None:
            tp = text.GetTextProperty()
            size = tp.GetFontSize()
            self._undo.append(lambda: tp.SetFontSize(size))
            tp.SetFontSize(round(size * scale))
        for widget in (getattr(scene, "combo", None), getattr(scene, "follow", None)):
            if widget is not None:
                before, font = widget.font(), widget.font()
                self._undo.append(lambda w=widget, f=before: w.setFont(f))
                font.setPointSizeF(font.pointSizeF() * scale)
                widget.setFont(font)

    def hide(self, widget):
        """Hide ``widget`` until :meth:`restore`."""
        if widget is not None and not widget.isHidden():
            self._undo.append(widget.show)
            widget.hide()

    def _axis(self, ax, scale, label_scale):
        tick = ax.style.get("tickFont")
        style = dict(ax.labelStyle)
        width, height = ax.fixedWidth, ax.fixedHeight

        def undo():
            ax.setStyle(tickFont=tick)
            ax.setLabel(ax.labelText, ax.labelUnits, **style)
            ax.setWidth(width)
            ax.setHeight(height)

        self._undo.append(undo)
        if tick is not None:
            big = QFont(tick)
            big.setPointSizeF(tick.pointSizeF() * scale)
            ax.setStyle(tickFont=big)
        if ax.labelText:
            ax.setLabel(ax.labelText, ax.labelUnits, **_scaled_style(style, label_scale))
        if width is not None:
            ax.setWidth(round(width * scale))
        if height is not None and height > 10:  # a hidden axis' 6 px strip stays
            ax.setHeight(round(height * scale))

    def add(self, undo):
        """Call ``undo`` at :meth:`restore` (after the changes made later)."""
        self._undo.append(undo)

    def restore(self):
        undo, self._undo = self._undo, []
        for f in reversed(undo):
            f()


def _scaled_style(style, scale):
    out = dict(style)
    size = out.get("font-size")
    if isinstance(size, str) and size.endswith("pt"):
        out["font-size"] = f"{float(size[:-2]) * scale:g}pt"
    return out


class Banner(QFrame):
    """The current guided experiment: title, step n/N, what to look at, the question,
    Previous / Next / Show the answer; before any is set up, the one selected in the
    teaching tab with Set up.

    Parameters
    ----------
    view : app.panels.scenarios.ScenarioView or None
        The teaching tab's guided experiments (None: the panel could not be built).
    """

    sig_row = Signal()
    """The step shown changed: the grid row it is about may have changed."""

    def __init__(self, view, parent=None):
        super().__init__(parent)
        self.view = view
        self.runner = getattr(view, "runner", None)
        self.setObjectName("presentation_banner")
        self.setFrameShape(QFrame.StyledPanel)
        self.setStyleSheet("#presentation_banner { background: #f3f6fb; }")
        self.title = QLabel()
        self.title.setObjectName("banner_title")
        self.step = QLabel()
        self.step.setObjectName("banner_step")
        self.text = QLabel()
        self.answer = QLabel()
        self.status = QLabel()
        self.status.setStyleSheet("color: #555;")
        self.status.setTextFormat(Qt.RichText)
        self.status.setAlignment(Qt.AlignRight | Qt.AlignVCenter)
        # A long message (an error) is cut, never widens the window: whole in the tip.
        self.status.setSizePolicy(QSizePolicy.Ignored, QSizePolicy.Preferred)
        for lab in (self.title, self.text, self.answer):
            lab.setWordWrap(True)
            lab.setTextFormat(Qt.RichText)
            # Long text wraps; it never widens the window.
            lab.setSizePolicy(QSizePolicy.Ignored, QSizePolicy.Preferred)
        self.answer.hide()
        self.btn_prev = QPushButton("◀ Previous")
        self.btn_next = QPushButton("Next ▶")
        self.btn_answer = QPushButton("Show the answer")
        self.btn_setup = QPushButton("Set up")
        self.btn_exit = QPushButton("Exit (F5)")
        self.btn_exit.setToolTip("Back to the window as it was")
        top = QHBoxLayout()
        top.addWidget(self.title, 3)
        top.addWidget(self.status, 1)
        top.addWidget(self.step)
        for b in (self.btn_prev, self.btn_next, self.btn_answer, self.btn_setup,
                  self.btn_exit):
            top.addWidget(b)
        lay = QVBoxLayout(self)
        lay.setContentsMargins(10, 4, 10, 4)
        lay.setSpacing(2)
        lay.addLayout(top)
        lay.addWidget(self.text)
        lay.addWidget(self.answer)
        if self.runner is not None:
            self.btn_prev.clicked.connect(lambda: self.runner.go(self.runner.step - 1))
            self.btn_next.clicked.connect(lambda: self.runner.go(self.runner.step + 1))
            self.btn_setup.clicked.connect(view.set_up)
            self.runner.sig_step.connect(self.refresh)
            self.runner.sig_status.connect(self._on_status)
            self.runner.sig_solved.connect(self._on_solved)
            view.sig_selected.connect(self.refresh)
        self.btn_answer.clicked.connect(self.show_answer)
        self.title.installEventFilter(self)
        self.refresh()

    def fit_height(self):
        """The banner exactly as tall as its text at its width: the rest of the window
        is the scene's, the curves' and the grid's."""
        lay = self.layout()
        m = lay.contentsMargins()
        width = max(self.width() - m.left() - m.right(), 100)
        # The title shares its row with the buttons: its own width, once laid out.
        title_w = self.title.width() if self.title.width() > 20 else width // 2
        h = m.top() + m.bottom() + 2 * self.frameWidth() + max(
            self.title.heightForWidth(title_w),
            self.btn_exit.sizeHint().height())
        for lab in (self.text, self.answer):
            if not lab.isHidden():
                h += lay.spacing() + lab.heightForWidth(width)
        if h != self.maximumHeight() or h != self.minimumHeight():
            self.setFixedHeight(h)

    def resizeEvent(self, event):  # noqa: N802 - Qt naming
        super().resizeEvent(event)
        self.fit_height()

    def eventFilter(self, obj, event):  # noqa: N802 - Qt naming
        from PySide6.QtCore import QEvent

        if obj is self.title and event.type() == QEvent.Resize:
            self.fit_height()
        return False

    def info(self):
        """The step shown (:meth:`ScenarioRunner.step_text`), or None."""
        return None if self.runner is None else self.runner.step_text()

    def refresh(self, *_):
        info = self.info()
        self.answer.hide()
        self.answer.setText("")
        running = info is not None
        for b in (self.btn_prev, self.btn_next, self.btn_answer):
            b.setVisible(running)
        self.btn_setup.setVisible(not running and self.view is not None)
        if not running:
            sc = None if self.view is None else self.view.current()
            self.step.setText("")
            if sc is None:
                self.title.setText("<b>Presentation view</b>")
                self.text.setText("Guided experiments are in Knee models &gt; Teaching &gt; "
                                  "Guided experiments.")
            else:
                self.title.setText(f"<b>{html.escape(sc['title'])}</b>")
                self.text.setText(f"{html.escape(sc['goal'])} <i>Press Set up.</i>")
            self.btn_setup.setEnabled(sc is not None)
        else:
            self.title.setText(f"<b>{html.escape(info['title'])}</b>")
            self.step.setText(f"<b>{info['label']}</b>")
            self.text.setText(f"<b>Look:</b> {html.escape(info['look'])}<br>"
                              f"<b>Question:</b> {html.escape(info['question'])}")
            self.btn_prev.setEnabled(info["step"] > 0)
            self.btn_next.setEnabled(info["step"] < info["n"])
            self.btn_answer.setEnabled(bool(info["answer"]))
        self.fit_height()
        self.sig_row.emit()

    def show_answer(self):
        info = self.info()
        if info is None or not info["answer"]:
            return
        self.answer.setText(f"<b>Answer:</b> {html.escape(info['answer'])}")
        self.answer.show()
        self.fit_height()

    def _on_status(self, text):
        self.status.setText(html.escape(text))
        self.status.setToolTip(text)

    def _on_solved(self, step):
        holds = [ok for _, ok, _ in self.runner.promises()]
        if holds:
            self._on_status(f"Solved: {sum(holds)} of {len(holds)} checks hold")

    def set_scale(self, scale):
        """Text ``scale`` times the application's size (the title a little larger)."""
        base = QApplication.font().pointSizeF()
        for w in (self, self.text, self.answer, self.status, self.step, self.btn_prev,
                  self.btn_next, self.btn_answer, self.btn_setup, self.btn_exit):
            font = w.font()
            font.setPointSizeF(base * (scale if w is not self.status else
                                       min(scale, STATUS_SCALE)))
            w.setFont(font)
        font = self.title.font()
        font.setPointSizeF(base * scale * 1.15)
        self.title.setFont(font)
        self.fit_height()


class _FollowHeight(QObject):
    """Keeps a widget's maximum height that of the viewport it watches (and dies with
    it)."""

    def __init__(self, viewport, widget):
        super().__init__(viewport)
        self.widget = widget
        viewport.installEventFilter(self)

    def eventFilter(self, obj, event):  # noqa: N802 - Qt naming
        from PySide6.QtCore import QEvent

        if event.type() == QEvent.Resize:
            try:
                self.widget.setMaximumHeight(max(event.size().height(), 1))
            except RuntimeError:  # the window is being destroyed
                pass
        return False


class Presentation(QObject):
    """The presentation view of a main window (see the module docstring).

    Parameters
    ----------
    window : app.main_window.MainWindow
    """

    sig_changed = Signal(bool)
    """The view was turned on (True) or off."""

    def __init__(self, window):
        super().__init__(window)
        self.window = window
        self.panels = window.panels
        teaching = self.panels.get("teaching")
        self.scenarios = getattr(teaching, "experiments", None)
        self.banner = None
        self.banner_dock = None
        self.scale = 1.0
        self._saved = None
        self._changes = _Changes()
        self._grid_scale = None  # the scale the grid was last given
        # Another study or other models: another grid, whose row needs its height.
        self._resize = QTimer(self)
        self._resize.setSingleShot(True)
        self._resize.setInterval(0)
        self._resize.timeout.connect(self._size_docks)
        window.state.sig_study_loaded.connect(self._resize.start)
        window.state.sig_settings_changed.connect(
            lambda key: key == "models" and self._resize.start())
        window.installEventFilter(self)
        # A presenter's remote sends Page Down / Page Up: next and previous step.
        self.act_next = QAction("Next step", window, shortcut="PgDown", enabled=False,
                                triggered=lambda: self._click("btn_next"))
        self.act_prev = QAction("Previous step", window, shortcut="PgUp", enabled=False,
                                triggered=lambda: self._click("btn_prev"))
        window.addAction(self.act_next)
        window.addAction(self.act_prev)

    def _click(self, name):
        button = getattr(self.banner, name, None)
        if self.is_on() and button is not None and button.isVisible() and button.isEnabled():
            button.click()

    # ----------------------------------------------------------------- queries
    def is_on(self):
        return self._saved is not None

    @staticmethod
    def scale_for(width, height):
        """Text scale at a window size.

        Parameters
        ----------
        width, height : int
            The window's size (px).

        Returns
        -------
        float
            :data:`BASE_SCALE` at :data:`BASE_SIZE`, proportional to the smaller of the
            two ratios elsewhere, within :data:`SCALE_RANGE`.
        """
        r = min(width / BASE_SIZE[0], height / BASE_SIZE[1])
        lo, hi = SCALE_RANGE
        return float(min(max(BASE_SCALE * r, lo), hi))

    def row(self):
        """The grid row (DoF) shown: the one the current step is about, else the first."""
        from solver.kinematics import DOF_NAMES

        info = None if self.banner is None else self.banner.info()
        dof = None if info is None else info["dof"]
        return dof if dof in DOF_NAMES else DOF_NAMES[0]

    # ------------------------------------------------------------------ on/off
    def set_on(self, on, scale=None):
        """Turn the presentation view on or off.

        Parameters
        ----------
        on : bool
            True: the view (see the module docstring); False: the window's layout, tabs
            and text exactly as they were before it was turned on.
        scale : float, optional
            Text size factor while on (default :meth:`scale_for` the window's size).
        """
        on = bool(on)
        if on == self.is_on():
            return
        if on:
            self._on(scale)
        else:
            self._off()
        self.act_next.setEnabled(on)
        self.act_prev.setEnabled(on)
        act = getattr(self.window, "act_presentation", None)
        if act is not None and act.isChecked() != on:
            act.blockSignals(True)
            act.setChecked(on)
            act.blockSignals(False)
        self.sig_changed.emit(on)

    def _on(self, scale):
        w = self.window
        split = getattr(w, "view_split", None)
        scene = self.panels.get("scene")
        self._saved = {
            "state": w.saveState(), "geometry": w.saveGeometry(),
            "centre": w.tabs.currentIndex(), "tab_bar": w.tabs.tabBar().isVisible(),
            "side": w.side_tabs.currentIndex() if hasattr(w, "side_tabs") else None,
            "split": None if split is None else (split.orientation(), split.sizes()),
            "scene": (getattr(scene, "code", None), getattr(scene, "_user_choice", False)),
        }
        self.scale = float(scale) if scale is not None else self.scale_for(w.width(),
                                                                           w.height())
        if self.scenarios is not None:
            self.scenarios.ensure_listed()
        self._build_banner()
        for key in ("trial", "models"):
            w.docks[key].hide()
        view = w.docks["view"]
        view.setFloating(False)
        self._saved["view_title"] = view.titleBarWidget()
        view.setTitleBarWidget(QWidget())  # its title says nothing a lecture needs
        w.addDockWidget(Qt.TopDockWidgetArea, self.banner_dock)
        w.addDockWidget(Qt.TopDockWidgetArea, view)
        w.splitDockWidget(self.banner_dock, view, Qt.Vertical)
        self.banner_dock.show()
        view.show()
        if split is not None:
            split.setOrientation(Qt.Horizontal)
        tabs = w.tabs
        for i in range(tabs.count()):
            if tabs.tabText(i) == "Bland-Altman":
                tabs.setCurrentIndex(i)
        tabs.tabBar().hide()
        self.banner.set_scale(self.scale)
        self._changes.scale(self.panels.get("curves"), self.panels.get("scene"), self.scale)
        # The banner says what is happening; the grid's mouse hints are for a desk; a
        # click in the curves moves the time cursor, as the toolbar's slider does.
        # The banner's Exit (or F5) ends the view: the menus can go too.
        self._changes.hide(w.statusBar())
        self._changes.hide(w.menuBar())
        for bar in w.findChildren(QToolBar):
            self._changes.hide(bar)
        self._changes.hide(getattr(self.panels.get("bland_altman"), "hint", None))
        self._hold_grid_in_centre()
        self._show_row()
        self._show_model()
        self._size_docks()
        # Once the window has laid the docks out again: the banner's height is known.
        self._resize.start()

    def _build_banner(self):
        if self.banner_dock is not None:
            return
        self.banner = Banner(self.scenarios)
        self.banner.sig_row.connect(self._show_row)
        self.banner.btn_exit.clicked.connect(lambda: self.set_on(False))
        self.banner.sig_row.connect(self._show_model)
        if self.banner.runner is not None:
            # After every panel has taken the step's last result (the scene shows its
            # first solved model on each result until one is chosen).
            self.banner.runner.sig_solved.connect(
                lambda *_: QTimer.singleShot(0, self._show_model))
        dock = QDockWidget("Presentation", self.window)
        dock.setObjectName("dock_presentation")
        dock.setFeatures(QDockWidget.NoDockWidgetFeatures)
        dock.setTitleBarWidget(QWidget())  # no title bar: the banner says what it is
        dock.setWidget(self.banner)
        self.banner_dock = dock

    def _size_docks(self):
        """The banner its height, the scene and curves most of the rest, the width shared
        between them."""
        if not self.is_on():
            return
        self._show_row()  # other models: other columns, maybe another scale
        w = self.window
        self.banner.fit_height()
        free = max(w.centralWidget().height() + w.docks["view"].height(), 200)
        need = self._grid_height()
        view_h = int(VIEW_SHARE * free) if need is None else max(free - need, free // 3)
        w.resizeDocks([w.docks["view"]], [view_h], Qt.Vertical)
        split = getattr(w, "view_split", None)
        if split is not None:
            width = max(split.width(), w.width())
            split.setSizes([int(SCENE_SHARE * width), width - int(SCENE_SHARE * width)])

    def _outer_scroll(self):
        """The centre tab's scroll area around the grid, or None."""
        from PySide6.QtWidgets import QScrollArea

        grid = self.panels.get("bland_altman")
        outer = None if grid is None else grid.parentWidget()
        while outer is not None and not isinstance(outer, QScrollArea):
            outer = outer.parentWidget()
        return outer

    def _hold_grid_in_centre(self):
        """The grid no taller than the centre: its word-wrapped title makes the centre's
        scroll area size it for its preferred height (the six rows'), cutting the row."""
        grid, outer = self.panels.get("bland_altman"), self._outer_scroll()
        if grid is None or outer is None:
            return
        policy, most = outer.verticalScrollBarPolicy(), grid.maximumHeight()
        follow = _FollowHeight(outer.viewport(), grid)

        def undo():
            outer.viewport().removeEventFilter(follow)
            follow.deleteLater()
            outer.setVerticalScrollBarPolicy(policy)
            grid.setMaximumHeight(most)

        self._changes.add(undo)
        outer.setVerticalScrollBarPolicy(Qt.ScrollBarAlwaysOff)
        grid.setMaximumHeight(max(outer.viewport().height(), 1))

    def eventFilter(self, obj, event):  # noqa: N802 - Qt naming
        from PySide6.QtCore import QEvent

        if obj is self.window and self.is_on():
            # A window closed in the presentation view remembers its own layout, not
            # this one; a window resized (maximised) shares its new height again.
            if event.type() == QEvent.Close:
                self.set_on(False)
            elif event.type() == QEvent.Resize:
                self._resize.start()
        return False

    def _grid_height(self):
        """Height (px) the centre needs to show the grid's row whole, or None: what its
        title, frames and margins take now, plus the row's smallest height."""
        grid = self.panels.get("bland_altman")
        scroll, view = getattr(grid, "scroll", None), getattr(grid, "view", None)
        title, lay = getattr(grid, "title", None), grid.layout() if grid else None
        if scroll is None or view is None or title is None or lay is None:
            return None
        m = lay.contentsMargins()
        width = self.window.centralWidget().width() - 8 - m.left() - m.right()
        shown = [w for w in (title, getattr(grid, "hint", None), scroll)
                 if w is not None and not w.isHidden()]
        # The title at the width it will have (it wraps), the margins and frames.
        around = (m.top() + m.bottom() + lay.spacing() * (len(shown) - 1)
                  + 2 * scroll.frameWidth() + sum(w.heightForWidth(width) for w in shown
                                                  if w is not scroll))
        outer = self._outer_scroll()
        if outer is not None:  # the centre tab's own scroll area, and the tabs' frame
            around += self.window.centralWidget().height() - outer.viewport().height()
        return around + view.minimumHeight() + 4

    def grid_scale(self):
        """The grid's text scale: :attr:`scale`, or less when its columns are too narrow
        for their statistics at that size (the normal text fills a normal cell)."""
        grid = self.panels.get("bland_altman")
        n = max(len(getattr(grid, "codes", []) or []), 1)
        try:
            from .panels.bland_altman import CELL_W
        except ImportError:  # a broken grid is shown as a notice
            return self.scale
        # Beside the columns: the first one's wider axis, margins, a scroll bar.
        room = (self.window.width() - 90) / n
        return float(max(min(self.scale, room / CELL_W), 1.0))

    def _show_row(self):
        if not self.is_on():
            return
        grid = self.panels.get("bland_altman")
        if hasattr(grid, "set_presentation"):
            rows, scale = [self.row()], self.grid_scale()
            # Restyling the grid's plots costs ~50 ms: only when something changed.
            if not grid.presentation() or grid.rows() != rows or scale != self._grid_scale:
                grid.set_presentation(True, rows=rows, scale=scale)
                self._grid_scale = scale

    def _show_model(self, *_):
        """The 3D scene shows the model the step looks at, once it is solved."""
        info = None if self.banner is None else self.banner.info()
        scene = self.panels.get("scene")
        code = None if info is None else info.get("model")
        if self.is_on() and code in self.window.state.runs and hasattr(scene, "show_model") \
                and getattr(scene, "code", None) != code:
            scene.show_model(code, user=False)

    def _off(self):
        w = self.window
        saved, self._saved = self._saved, None
        grid = self.panels.get("bland_altman")
        if hasattr(grid, "set_presentation"):
            grid.set_presentation(False)
        self._changes.restore()
        w.removeDockWidget(self.banner_dock)
        w.docks["view"].setTitleBarWidget(saved["view_title"])
        w.tabs.tabBar().setVisible(saved["tab_bar"])
        w.tabs.setCurrentIndex(saved["centre"])
        if saved["side"] is not None:
            w.side_tabs.setCurrentIndex(saved["side"])
        if w.saveGeometry() != saved["geometry"]:
            w.restoreGeometry(saved["geometry"])
        w.restoreState(saved["state"])
        scene, (code, user) = self.panels.get("scene"), saved["scene"]
        if hasattr(scene, "show_model") and code in w.state.runs and scene.code != code:
            scene.show_model(code, user=user)  # the model the user was looking at
        split = getattr(w, "view_split", None)
        if split is not None and saved["split"] is not None:
            orientation, sizes = saved["split"]
            split.setOrientation(orientation)
            split.setSizes(sizes)  # in proportion to the splitter's size when shown


def install(window):
    """Add the checkable "Presentation view" action (F5) to ``window``'s View menu.

    Returns
    -------
    Presentation
        Also ``window.presentation``; the action is ``window.act_presentation``. A
        window that has them already keeps them (two F5 actions would cancel out).
    """
    if isinstance(getattr(window, "presentation", None), Presentation):
        return window.presentation
    pres = Presentation(window)
    act = QAction("Presentation view", window, checkable=True, shortcut="F5")
    act.setToolTip("For a projector: the 3D scene, the curves, one row of the "
                   "Bland-Altman grid and the guided experiment's step, in larger text")
    act.toggled.connect(pres.set_on)
    menu = next((a.menu() for a in window.menuBar().actions()
                 if a.menu() is not None and a.text().replace("&", "") == "View"), None)
    if menu is not None:
        menu.addSeparator()
        menu.addAction(act)
    window.addAction(act)  # F5 works with the menu bar hidden too
    window.act_presentation = act
    window.presentation = pres
    return pres


def screenshot(name, out, size=(1366, 768), step=None, frame=None, timeout=300.0):
    """Run the shipped scenario ``name`` up to ``step`` (default its last) in the
    presentation view of a window of ``size`` and save the window to ``out`` (PNG).

    Returns
    -------
    int
        0 when written, 1 otherwise (the reason printed).
    """
    import sys

    from PySide6.QtCore import QTimer

    from .main import save_window, start_window

    app, win, _ = start_window(None)
    win.interactive = False  # nobody answers the first-start question
    win.resize(*size)
    win.show()
    pres = install(win)
    view = pres.scenarios
    status = {"code": 1}

    def fail(message):
        print(f"presentation screenshot: {message}", file=sys.stderr)
        app.quit()

    if view is None:
        fail("the teaching panel could not be built")
        return 1
    names = view.names()
    if name not in names:
        fail(f"{name}: no such scenario (shipped: {', '.join(names)})")
        return 1
    view.select(name)
    sc = view.scenarios[name]
    last = len(sc["steps"]) if step is None else max(0, min(int(step), len(sc["steps"])))
    state = win.state

    def grab():
        if not save_window(app, win, out):
            fail(f"could not write {out}")
            return
        print(f"screenshot written to {out}")
        status["code"] = 0
        app.quit()

    def solved(k):
        if view.runner.failures.get(k):
            fail(f"step {k}: {view.runner.failures[k]}")
        elif k < last:
            view.runner.go(k + 1)
        else:
            n = state.n_frames()
            state.set_time(int(0.4 * (n - 1)) if frame is None else min(int(frame), n - 1))
            QTimer.singleShot(300, grab)

    view.runner.sig_solved.connect(solved)
    state.sig_message.connect(lambda level, text: level == "error" and fail(text))
    QTimer.singleShot(int(timeout * 1000), lambda: fail(f"timed out after {timeout:g} s"))
    pres.set_on(True)
    view.set_up()
    app.exec()
    state.cancel()  # an analysis still running (the automatic w) ends before the process
    state.runner.wait(5000)
    return status["code"]


def main(argv=None):
    """``python -m app.presentation --scenario NAME --out PNG [--size WxH] [--step K]``."""
    import argparse

    p = argparse.ArgumentParser(prog="python -m app.presentation",
                                description="Screenshot of a shipped scenario in the "
                                            "presentation view")
    p.add_argument("--scenario", required=True,
                   help="a file name of resources/scenarios, e.g. 1_spherical_truth.json")
    p.add_argument("--out", required=True, help="PNG to write")
    p.add_argument("--size", default="1366x768", help="window size WxH (default 1366x768)")
    p.add_argument("--step", type=int, help="the step shown (default: the last)")
    p.add_argument("--frame", type=int, help="the time cursor's frame (default: 40%%)")
    args = p.parse_args(argv)
    try:
        width, height = (int(v) for v in args.size.lower().split("x"))
    except ValueError:
        p.error(f"--size: expected WIDTHxHEIGHT, got {args.size!r}")
    name = args.scenario if args.scenario.endswith(".json") else args.scenario + ".json"
    return screenshot(name, args.out, (width, height), args.step, args.frame)


if __name__ == "__main__":
    raise SystemExit(main())
