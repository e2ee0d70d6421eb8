"""Kinematics curves: the six knee DoFs against time, reference and every model.

Six stacked plots share the time axis; the reference is black, a synthetic trial's truth
dashed green (``prepared.U_truth``, never scored), each model has its
colour (also used by the Bland-Altman grid), DoFs a model imposes are dashed, gaps
stay gaps (``connect='finite'``). The legend names what the models are compared with
in the comparison's words: "Reference" (bone poses), "Lab (...)" (the lab's own knee
angles, a lab model: no displacements) or the baseline model. A vertical cursor shows
the current comparison frame: drag it (or click in a plot) to move the study's time;
selected frames are marked on every curve. Results update their own curves in place.
Each plot's value range fits its curves, with pyqtgraph's padding, but is kept while
they stay inside it and fill most of it (:data:`KEEP_RANGE_FILL`): a live re-solve then
redraws its curves, not six axes (their ticks were 40% of the curves' redraw); a plot
the user zoomed or panned keeps the user's range.
While the Bland-Altman grid shows a multi-trial study's pooled view (``state.pooled``),
the curves stay those of the loaded trial, and a note above them says which.
"""

from __future__ import annotations

import numpy as np
import pyqtgraph as pg
from PySide6.QtCore import QElapsedTimer, Qt
from PySide6.QtGui import QFont
from PySide6.QtWidgets import QLabel, QVBoxLayout, QWidget

from solver.kinematics import DOF_UNITS

from ..colours import MODEL_COLOURS, REFERENCE_COLOUR  # noqa: F401 - re-exported to panels
from ..deferred_panels import MINIMUM_SIZES
from ..state import MODEL_ORDER, MODEL_SHORT

#: Highlight of the selected frames (linked views).
SELECTION_PEN = pg.mkPen("#000000", width=1)
SELECTION_BRUSH = pg.mkBrush("#ffc400")
#: A synthetic trial's truth (``prepared.U_truth``): dashed green, beside the reference.
TRUTH_COLOUR = "#00561b"  # darker than the hinge model's green (#2ca02c)
#: Curves that are not models (kept when results are cleared).
FIXED = ("reference", "truth")
#: A plot keeps its value range while its curves are inside it and span at least this
#: share of it; otherwise the range fits them again.
KEEP_RANGE_FILL = 0.6
#: Padding (share of the curves' span) while a plot has no height yet (pyqtgraph's
#: largest; a plot some 70 px high, as in the dock, gets it too).
MAX_PADDING = 0.1


def _pen(code, colour, dashed=False):
    """The pen of a curve: the reference thick, the truth dashed green, models thin."""
    if code == "truth":
        return pg.mkPen(TRUTH_COLOUR, width=2.4, style=Qt.DashLine)
    width = 2.2 if code == "reference" else 1.4
    return pg.mkPen(colour, width=width, style=Qt.DashLine if dashed else Qt.SolidLine)


def _colour(code):
    if code == "truth":
        return TRUTH_COLOUR
    return REFERENCE_COLOUR if code == "reference" else MODEL_COLOURS.get(code, "#444")


class KinematicsCurves(QWidget):
    """EF, AA, IER, LM, AP, PD against time for the reference and every solved model.

    Parameters
    ----------
    state : app.state.StudyState
    parent : QWidget, optional
    """

    def __init__(self, state, parent=None):
        super().__init__(parent)
        self.state = state
        self.last_update_ms = float("nan")
        """Duration of the last incremental update (ms), for the redraw budget."""
        self.curves: dict[str, list] = {}  # code ("reference" too) -> 6 PlotDataItems
        self._syncing = False
        self._manual = set()  # plots whose value range the user chose (zoom, pan)
        font = QFont()
        font.setPointSize(7)
        self.view = pg.GraphicsLayoutWidget()
        self.view.setBackground("w")
        self.view.ci.layout.setSpacing(0)
        self.view.ci.setContentsMargins(2, 2, 6, 2)

        # The legend is a wrapping label above the plots: it never widens the plots'
        # layout (a legend item with several columns would, and get clipped).
        self.legend = QLabel()
        self.legend.setObjectName("curves_legend")
        self.legend.setWordWrap(True)
        self.legend.setTextFormat(Qt.RichText)
        self.legend.setStyleSheet("font-size: 8pt; background: white; padding: 2px 4px")
        # Which trial the curves show while the grid shows a pooled view.
        self.note = QLabel()
        self.note.setObjectName("curves_note")
        self.note.setWordWrap(True)
        self.note.setStyleSheet("font-size: 8pt; background: #fff6d6; padding: 2px 4px")
        self.note.hide()
        lay = QVBoxLayout(self)
        lay.setContentsMargins(0, 0, 0, 0)
        lay.setSpacing(0)
        lay.addWidget(self.note)
        lay.addWidget(self.legend)
        lay.addWidget(self.view, 1)
        # Its layout's own minimum, said where its placeholder can read it.
        self.setMinimumSize(*MINIMUM_SIZES["curves"])
        self.plots, self.cursors, self.markers = [], [], []
        for k in range(len(DOF_UNITS)):
            plot = self.view.addPlot(row=k, col=0)
            plot.hideButtons()
            plot.setMenuEnabled(False)
            plot.showGrid(x=True, y=True, alpha=0.15)
            for name in ("left", "bottom"):
                ax = plot.getAxis(name)
                ax.setPen("k")
                ax.setTextPen("k")
                ax.setStyle(tickFont=font, tickLength=-4, tickTextOffset=2)
            plot.getAxis("left").setWidth(48)
            if k < 5:
                plot.getAxis("bottom").setStyle(showValues=False)
                plot.getAxis("bottom").setHeight(6)
            else:
                plot.setLabel("bottom", "time (s)", **{"font-size": "7pt", "color": "#000"})
            if k:
                plot.setXLink(self.plots[0])
            # The value range is set by _fit_values (kept through live re-solves).
            plot.vb.disableAutoRange(axis=pg.ViewBox.YAxis)
            plot.vb.sigRangeChangedManually.connect(
                lambda mask, k=k: mask[1] and self._manual.add(k))
            plot.vb.sigResized.connect(lambda *_, k=k: self._fit_values([k], force=True))
            cursor = pg.InfiniteLine(angle=90, movable=True,
                                     pen=pg.mkPen("#444", width=1, style=Qt.DashLine),
                                     hoverPen=pg.mkPen("#1f5fbf", width=3))
            cursor.setZValue(20)
            cursor.sigPositionChanged.connect(self._on_cursor_dragged)
            plot.addItem(cursor, ignoreBounds=True)
            marker = pg.ScatterPlotItem(size=7, pen=SELECTION_PEN, brush=SELECTION_BRUSH)
            marker.setZValue(15)
            plot.addItem(marker)
            self.plots.append(plot)
            self.cursors.append(cursor)
            self.markers.append(marker)
        self._label_axes()
        self.view.scene().sigMouseClicked.connect(self._on_scene_click)

        s = state
        s.sig_study_loaded.connect(self.reset)
        s.sig_result.connect(self.update_model)
        s.sig_results_cleared.connect(self.clear_results)
        s.sig_selection.connect(lambda frames: self._update_markers())
        s.sig_time.connect(self._on_time)
        s.sig_settings_changed.connect(self._on_settings)
        if hasattr(s, "sig_stale"):
            s.sig_stale.connect(self._on_stale)
        if hasattr(s, "sig_pooled"):
            s.sig_pooled.connect(self._set_note)
            s.sig_study_loaded.connect(self._set_note)
        self.reset()
        self._set_note()

    # ------------------------------------------------------------------ data
    def _time(self):
        p = self.state.prepared
        return np.zeros(0) if p is None else np.asarray(p.time_compare, float)

    def _label_axes(self):
        flex = self.state.flexion_positive
        style = {"font-size": "7pt", "color": "#000"}
        for k, (dof, unit) in enumerate(zip(self.state.dof_names(), DOF_UNITS)):
            name = "Flex" if (k == 0 and flex) else dof
            self.plots[k].setLabel("left", f"{name} ({unit})", **style)

    def _ensure(self, code):
        """The six curve items of ``code`` (created once, then updated with setData)."""
        items = self.curves.get(code)
        if items is None:
            items = []
            for plot in self.plots:
                item = pg.PlotDataItem(pen=_pen(code, _colour(code)), connect="finite")
                # The dashed truth above the models: they show through its gaps.
                item.setZValue(-1 if code == "reference" else (2 if code == "truth" else 1))
                plot.addItem(item)
                items.append(item)
            self.curves[code] = items
            self._rebuild_legend()
        return items

    def _remove(self, code):
        items = self.curves.pop(code, None)
        if items:
            for plot, item in zip(self.plots, items):
                plot.removeItem(item)
            self._rebuild_legend()

    def _fit_values(self, plots=None, force=False):
        """Each plot's value range around its curves (see the module docstring).

        ``force``: fit even a range that still holds the curves (a resize changes the
        padding); a plot the user zoomed or panned is left alone either way.
        """
        for k in range(len(self.plots)) if plots is None else plots:
            if k in self._manual:
                continue
            ys = [items[k].yData for items in self.curves.values()
                  if items[k].yData is not None and len(items[k].yData)]
            values = np.concatenate(ys) if ys else np.zeros(0)
            values = values[np.isfinite(values)]
            if not len(values):
                continue
            lo, hi = float(values.min()), float(values.max())
            vb = self.plots[k].vb
            r0, r1 = vb.viewRange()[1]
            if not force and r0 <= lo and hi <= r1 and hi - lo >= KEEP_RANGE_FILL * (r1 - r0):
                continue
            span = hi - lo if hi > lo else max(abs(hi), 1.0)
            pad = (vb.suggestPadding(1) if vb.height() > 0 else MAX_PADDING) * span
            vb.setYRange(lo - pad, hi + pad, padding=0)

    def _reference_name(self):
        """The black curve's name: "Lab (<model and output>)" for the lab's knee angles
        (from ``state.comparison_label()``), else "Reference"."""
        p = self.state.prepared
        comparison = getattr(p, "comparison", None) or {}
        if comparison.get("kind") != "lab":
            return "Reference"
        label = comparison.get("label") or ""
        inner = label[label.find("(") + 1:label.rfind(")")] if "(" in label else ""
        return f"Lab ({inner})" if inner else "Lab model"

    def _name(self, code):
        """A legend entry's name; the baseline model says it is the comparison."""
        if code == "reference":
            return self._reference_name()
        if code == "truth":
            return "Truth (synthetic)"
        what = self.state.comparison()[1] if self.state.prepared is not None else ""
        stale = " (stale)" if getattr(self.state, "stale", {}).get(code) else ""
        return MODEL_SHORT[code] + (" (baseline)" if what == f"model:{code}" else "") + stale

    #: Opacity of the curves of a model whose results are stale.
    STALE_OPACITY = 0.35

    def _on_stale(self, code):
        """A model's results became stale or current again: its curves and legend say so."""
        items = self.curves.get(code)
        if not items:
            return
        stale = bool(getattr(self.state, "stale", {}).get(code))
        for item in items:
            item.setOpacity(self.STALE_OPACITY if stale else 1.0)
        self._rebuild_legend()

    def is_stale_shown(self, code):
        """Whether ``code``'s curves are shown as stale (faded, "(stale)" in the legend)."""
        items = self.curves.get(code) or []
        return bool(items) and all(i.opacity() < 1.0 for i in items) and \
            f"{MODEL_SHORT[code]}" in self.legend.text() and "(stale)" in self.legend.text()

    def _set_note(self):
        """Say which trial the curves show while the grid shows a pooled view."""
        view = getattr(self.state, "pooled", None)
        if view is None:
            self.note.hide()
            return
        name = self.state.trial_name() if self.state.prepared is not None else ""
        self.note.setText(f"The Bland-Altman grid shows {view.title.lower()}; these curves "
                          f"show trial {name} (click a point in the grid to show its trial)"
                          if name else f"The Bland-Altman grid shows {view.title.lower()}; "
                          "select a trial to see its curves")
        self.note.show()

    def note_text(self):
        """The note above the curves ("" when hidden)."""
        return self.note.text() if not self.note.isHidden() else ""

    def _rebuild_legend(self):
        entries = []
        for code in [*FIXED, *MODEL_ORDER]:
            if code in self.curves:
                line = "- - -" if code == "truth" else "&#9473;&#9473;"
                entries.append(f"<span style='color:{_colour(code)}'>{line}</span>&nbsp;"
                               f"{self._name(code)}")
        if entries:
            entries.append("<span style='color:#666'>- - - imposed DoF</span>")
        text = " &nbsp; ".join(entries)
        if text != self.legend.text():
            self.legend.setText(text)
        label = self.state.comparison_label() if self.state.prepared is not None else ""
        self.legend.setToolTip(f"Compared with: {label}" if label else "")
        self.legend.setVisible(bool(entries))

    def legend_names(self):
        """Codes in the legend, in order ("reference" for the black curve, "truth" for a
        synthetic trial's dashed green one)."""
        return [code for code in [*FIXED, *MODEL_ORDER] if code in self.curves]

    def legend_entries(self):
        """The names the legend shows, in order (e.g. "Lab (...)", "None (baseline)")."""
        return [self._name(code) for code in self.legend_names()]

    def _set_curves(self, code, U, status=None):
        t = self._time()
        Ud = self.state.display_U(U)
        for k, item in enumerate(self._ensure(code)):
            dashed = status is not None and status[k] == "imposed"
            item.setPen(_pen(code, _colour(code), dashed))
            item.setData(t, Ud[:, k], connect="finite")

    def reset(self):
        """A study was loaded: reference curves, empty models, cursor at the start."""
        for code in list(self.curves):
            self._remove(code)
        self._manual.clear()
        p = self.state.prepared
        if p is None:
            return
        if p.U_reference is not None:
            self._set_curves("reference", p.U_reference)
        if getattr(p, "U_truth", None) is not None:
            self._set_curves("truth", p.U_truth)
        for code in self.state.models():
            if code in self.state.runs:
                self._set_curves(code, self.state.runs[code].U, self.state.runs[code].dof_status)
        t = self._time()
        if len(t):
            self.plots[0].setXRange(float(t[0]), float(t[-1]), padding=0.01)
        self._fit_values(force=True)
        for code in list(self.curves):
            self._on_stale(code)  # a panel built after a model went stale shows it
        self._on_time(self.state.time_index)
        self._update_markers()

    def update_model(self, code):
        """A model's result arrived: update its six curves in place."""
        run = self.state.runs.get(code)
        if run is None:
            return
        timer = QElapsedTimer()
        timer.start()
        self._set_curves(code, run.U, run.dof_status)
        self._update_markers()
        self._fit_values()
        self.last_update_ms = timer.nsecsElapsed() / 1e6

    def clear_results(self):
        for code in list(self.curves):
            if code not in FIXED:
                self._remove(code)
        self._update_markers()
        self._fit_values()

    def _on_settings(self, key):
        if key == "display":
            self._label_axes()
            self.reset()
        elif key == "models":
            chosen = set(self.state.models())
            for code in list(self.curves):
                if code not in FIXED and code not in chosen:
                    self._remove(code)
            self._update_markers()
            self._fit_values()

    def _series(self):
        """(code, displayed U) of everything drawn, reference first."""
        s, out = self.state, []
        if s.prepared is not None and s.prepared.U_reference is not None:
            out.append(("reference", s.display_U(s.prepared.U_reference)))
        if s.prepared is not None and getattr(s.prepared, "U_truth", None) is not None:
            out.append(("truth", s.display_U(s.prepared.U_truth)))
        for code in s.models():
            if code in s.runs and code in self.curves:
                out.append((code, s.display_U(s.runs[code].U)))
        return out

    def _update_markers(self):
        sel = np.asarray(self.state.selection, dtype=int)
        t = self._time()
        sel = sel[(sel >= 0) & (sel < len(t))] if len(t) else sel[:0]
        if not len(sel):
            for m in self.markers:
                m.setData([], [])
            return
        series = self._series()
        for k, marker in enumerate(self.markers):
            xs, ys, brushes = [], [], []
            for code, U in series:
                y = U[sel, k]
                ok = np.isfinite(y)
                xs.append(t[sel][ok])
                ys.append(y[ok])
                brushes += [pg.mkBrush(_colour(code))] * int(ok.sum())
            marker.setData(np.concatenate(xs), np.concatenate(ys), brush=brushes,
                           pen=SELECTION_PEN)

    # ------------------------------------------------------------------- time
    def _on_time(self, index):
        t = self._time()
        if not len(t):
            return
        x = float(t[int(np.clip(index, 0, len(t) - 1))])
        self._syncing = True
        try:
            for c in self.cursors:
                if c.value() != x:
                    c.setValue(x)
        finally:
            self._syncing = False

    def nearest_frame(self, time_s):
        t = self._time()
        return int(np.nanargmin(np.abs(t - time_s))) if len(t) else 0

    def _on_cursor_dragged(self, line):
        if self._syncing or self.state.prepared is None:
            return
        self.state.set_time(self.nearest_frame(line.value()))
        self._on_time(self.state.time_index)  # snap every cursor to the frame

    def _on_scene_click(self, ev):
        if ev.button() != Qt.LeftButton or ev.double() or self.state.prepared is None:
            return
        for plot in self.plots:
            vb = plot.vb
            if vb.sceneBoundingRect().contains(ev.scenePos()):
                self.state.set_time(self.nearest_frame(vb.mapSceneToView(ev.scenePos()).x()))
                return

    # ------------------------------------------------------------- for tests
    def curve_data(self, code):
        """(t, U) as plotted for ``code`` (a model code, "reference" or "truth"); U is (F, 6)."""
        items = self.curves.get(code)
        if items is None:
            return None
        t = np.asarray(items[0].xData if items[0].xData is not None else [], float)
        U = np.column_stack([np.asarray(i.yData if i.yData is not None else [], float)
                             for i in items])
        return t, U

    def cursor_time(self):
        """Time (s) the cursor shows."""
        return float(self.cursors[0].value())

    def marker_count(self, k=0):
        """Number of selection markers drawn on plot ``k``."""
        return len(self.markers[k].data)
