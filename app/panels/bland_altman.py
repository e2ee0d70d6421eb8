"""The Bland-Altman grid: DoFs (rows) x chosen models (columns), METHOD Section 8.

Each cell plots, over the comparison frames, ``estimate - reference`` against the
reference value, with the bias line and the two limits of agreement, and shows the
solver's statistics (``run.agreement``: nothing is recomputed here). What the models
are compared with is ``state.comparison()``, named in the title and the axes in its own
words (``state.comparison_label()``): reference bone poses ("ref"), the lab's own knee
angles in the file ("lab": a lab model, not a bone reference, which gives no
displacements) or the baseline model ("base") when there is neither, or the study asks
for it.

The grid is built once per study / model choice; a result only updates its own
column with ``setData`` / ``setPos`` (the elastic model is re-solved live while w is
dragged). Linked views: a click on a point selects that frame, a drag draws a
rectangle that selects the frames inside (Ctrl/Shift adds to the selection); the
selection and the current frame are highlighted in every cell.

When the statistics are scored on common frames (``state.basis``, study field
``statistics.frames: "common"``), each column only plots the frames every model solved,
and its header shows how many frames that model solved but lost to the others
("−14 fr.", with a tool tip); states without ``basis`` plot each model's own frames.

A multi-trial study's pooled view (``state.pooled``, an :class:`app.pooled.PooledView`)
replaces the loaded trial's points with every trial's scored points of a group and
``pooled_statistics``' numbers; hovering a point names its trial and frame, a click asks
for that trial and frame (``state.pick``), a drag says which trials the points inside
come from. The loaded trial's points are the ones highlighted (selection, time).
"""

from __future__ import annotations

import functools

import numpy as np
import pyqtgraph as pg
from PySide6.QtCore import QElapsedTimer, QRectF, Qt, Signal
from PySide6.QtGui import QColor, QFont, QPen
from PySide6.QtWidgets import (
    QGraphicsGridLayout,
    QGraphicsItem,
    QGraphicsRectItem,
    QGraphicsTextItem,
    QLabel,
    QScrollArea,
    QSizePolicy,
    QVBoxLayout,
    QWidget,
)

from solver.kinematics import DOF_UNITS

from ..colours import IMPOSED_COLOUR
from ..state import MODEL_SHORT
from .curves import MODEL_COLOURS, SELECTION_BRUSH, SELECTION_PEN

#: Minimum size of one cell (px); a scroll bar appears when the grid does not fit.
CELL_W, CELL_H = 178, 138
TICK_FONT_PT = 7
#: Sizes at scale 1 that the presentation view scales: the statistics row above each plot
#: (px), the model headers' row (px), the headers' and the axis labels' text (pt).
TITLE_H, HEAD_H, HEAD_PT, LABEL_PT = 24, 18, 9, 7
#: Width (px) of the left axis of the cells after a row's first: its line and ticks.
INNER_AXIS_W = 6
#: Smallest cell (px, times the scale) of the presentation view: the shown rows then
#: share the height the grid is given and the columns its width.
PRESENTATION_CELL_W, PRESENTATION_CELL_H = 120, 110


def format_statistic(v, digits=2):
    """A statistic as the window shows it (grid cells, summary table): "n.a." when
    undefined, no "-0.00"."""
    if v is None or not np.isfinite(v):
        return "n.a."
    text = f"{v:.{digits}f}"
    return text.lstrip("-") if float(text) == 0 else text


_fmt = format_statistic


@functools.cache
def _font(scale):
    """The cells' small font (ticks, statistics) at ``scale``; one QFont per scale."""
    font = QFont()
    font.setPointSizeF(TICK_FONT_PT * scale)
    return font


@functools.cache
def _pen(colour, width=1.0, style=None):
    """A cosmetic pen, made once (pens are copied by the items that take them)."""
    return pg.mkPen(colour, width=width, style=style)


class SelectViewBox(pg.ViewBox):
    """A ViewBox where a left drag draws a selection rectangle instead of panning.

    Middle drag pans, right drag and the wheel zoom, a double click resets the axes.
    """

    sig_rect = Signal(object, bool)
    """(QRectF in data coordinates, add to the current selection)."""
    sig_reset = Signal()
    """Double click: the user asks for automatic axes again."""

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self._band = QGraphicsRectItem()
        pen = QPen(QColor("#1f5fbf"), 1, Qt.DashLine)
        pen.setCosmetic(True)
        self._band.setPen(pen)
        self._band.setBrush(QColor(31, 95, 191, 40))
        self._band.setZValue(1e6)
        self._band.hide()
        self.addItem(self._band, ignoreBounds=True)

    def mouseDragEvent(self, ev, axis=None):  # noqa: N802 - pyqtgraph naming
        if axis is None and ev.button() == Qt.LeftButton:
            ev.accept()
            rect = QRectF(self.mapToView(ev.buttonDownPos()),
                          self.mapToView(ev.pos())).normalized()
            if ev.isFinish():
                self._band.hide()
                add = bool(ev.modifiers() & (Qt.ControlModifier | Qt.ShiftModifier))
                self.sig_rect.emit(rect, add)
            else:
                self._band.setRect(rect)
                self._band.show()
            return
        super().mouseDragEvent(ev, axis)

    def mouseClickEvent(self, ev):  # noqa: N802
        if ev.button() == Qt.LeftButton and ev.double():
            ev.accept()
            self.sig_reset.emit()
            return
        super().mouseClickEvent(ev)


class _Axis(pg.AxisItem):
    """An axis that draws only its line while its row has no data.

    Before any result the cells' ranges are pyqtgraph's default 0..1: their ticks say
    nothing, and generating them for 84 axes was half of the grid's first paint.
    """

    blank = True

    def __init__(self, *args, **kwargs):
        self._html = None
        super().__init__(*args, **kwargs)
        # Values as they are: the units are in the label's text, and pyqtgraph's
        # automatic SI prefix would show a range within +-1 as "(x0.001)", ticks x1000.
        self.autoSIPrefix = False

    def updateAutoSIPrefix(self):  # noqa: N802 - pyqtgraph's name
        """No automatic prefix (scale 1): nothing to update, the label stays as it is."""

    def _updateLabel(self):  # noqa: N802
        # pyqtgraph sets the label's HTML again at every pen, style and range change:
        # laid out again each time, it was most of the axes' cost in the grid's build.
        html = self.labelString()
        if html != self._html:
            self._html = html
            self.label.setHtml(html)
        self._adjustSize()
        self.picture = None
        self.update()

    def set_blank(self, blank):
        if blank != self.blank:
            self.blank = blank
            self.picture = None
            self.update()

    def paint(self, p, opt, widget):
        if not self.blank:
            super().paint(p, opt, widget)
            return
        r = self.mapRectFromParent(self.geometry())
        p.setPen(self.pen())
        if self.orientation == "left":
            p.drawLine(r.topRight(), r.bottomRight())
        else:
            p.drawLine(r.topLeft(), r.topRight())


class CellPlot(pg.GraphicsWidget):
    """A plot as light as a grid cell needs: a statistics row, a view, a left and a
    bottom axis.

    What the cells used of :class:`pyqtgraph.PlotItem` (``vb``, ``getAxis``,
    ``titleLabel``, ``layout``, ``addItem``, ``setLabel``, axis links) without what a
    PlotItem builds and a cell never shows: its control menu (a form of some 30 widgets),
    the view's context menu, the auto-range button, the top and right axes. A PlotItem
    took about 9 ms to build, 42 of them most of the grid's build at start.

    Parameters
    ----------
    vb : pyqtgraph.ViewBox
    left_values : bool
        Whether the left axis shows its values: only the first column's does, the
        row's y range being shared (the other cells keep the axis line and its ticks).
    """

    def __init__(self, vb, left_values=True):
        super().__init__()
        self.setSizePolicy(QSizePolicy.Expanding, QSizePolicy.Expanding)
        self.layout = QGraphicsGridLayout()
        self.layout.setContentsMargins(1, 1, 1, 1)
        self.layout.setHorizontalSpacing(0)
        self.layout.setVerticalSpacing(0)
        self.setLayout(self.layout)
        self.vb = vb
        #: The (empty) statistics row; the cell's text item is drawn over it.
        self.titleLabel = pg.GraphicsWidget()
        self.layout.addItem(self.titleLabel, 0, 1)
        self.layout.addItem(vb, 1, 1)
        self.axes = {}
        for name, (row, col) in (("left", (1, 0)), ("bottom", (2, 1))):
            axis = _Axis(name, pen=_pen("k"), textPen=_pen("k"), parent=self,
                         showValues=left_values or name == "bottom")
            axis.setStyle(tickFont=_font(1.0), tickLength=-4, tickTextOffset=2)
            axis.linkToView(vb)
            axis.setZValue(0.5)
            axis.setFlag(QGraphicsItem.ItemNegativeZStacksBehindParent)
            self.layout.addItem(axis, row, col)
            self.axes[name] = axis
        self.layout.setRowStretchFactor(1, 100)
        self.layout.setColumnStretchFactor(1, 100)

    def getAxis(self, name):  # noqa: N802 - PlotItem's name
        return self.axes[name]

    def addItem(self, item):  # noqa: N802
        self.vb.addItem(item)

    def setLabel(self, axis, text, **style):  # noqa: N802
        self.axes[axis].setLabel(text, **style)

    def setXLink(self, other):  # noqa: N802
        self.vb.setXLink(other.vb)

    def setYLink(self, other):  # noqa: N802
        self.vb.setYLink(other.vb)


class _Cell:
    """One DoF x model plot and the items it keeps (updated in place).

    The points, highlights and lines are made when the cell first has something to
    draw: at start every cell waits for a result, and 42 cells' 252 items were a third
    of the grid's build.
    """

    #: Point sizes (px) at scale 1: points, hovered, selected, current frame.
    SIZES = (4, 7, 8, 12)

    def __init__(self, plot, code, k, colour, tip, on_click):
        self.plot, self.code, self.k, self.colour = plot, code, k, colour
        self.scale = 1.0  # the presentation's scale of point sizes, line widths, text
        self.brush = pg.mkBrush(colour)
        self._tip, self._on_click = tip, on_click
        self._items = None
        self.x = self.y = np.zeros(0)
        self.frames = np.zeros(0, dtype=int)
        self.values = None
        self.status = None
        self.title = ""
        self.not_given = False  # the comparison has no value of this DoF (lab angles)
        # The statistics: a plain text item over the (fixed-height, empty) title row, so
        # that a new text never re-lays out the whole grid (LabelItem.setText would).
        self._text = QGraphicsTextItem(plot.titleLabel)
        self._text.setFont(_font(1.0))
        self._text.setDefaultTextColor(QColor("#000"))
        self._text.document().setDocumentMargin(0)
        self._text.setPos(0, 0)

    # The data items, made on first use.
    def _make_items(self):
        size, hover, sel, cur = (v * self.scale for v in self.SIZES)
        scatter = pg.ScatterPlotItem(size=size, pen=None, brush=self.brush, hoverable=True,
                                     hoverSize=hover, hoverPen=_pen("k"), tip=self._tip)
        scatter.sigClicked.connect(self._on_click)
        selected = pg.ScatterPlotItem(size=sel, pen=SELECTION_PEN, brush=SELECTION_BRUSH)
        current = pg.ScatterPlotItem(size=cur, pen=_pen("k", 2 * self.scale), brush=None)
        selected.setZValue(5)
        current.setZValue(6)
        lines = [pg.InfiniteLine(angle=0) for _ in range(3)]
        for line in lines:
            line.setVisible(False)
        self._items = (scatter, selected, current, lines[0], tuple(lines[1:]))
        self._set_pens()
        for item in (scatter, selected, current, *lines):
            self.plot.addItem(item)
        return self._items

    def has_items(self):
        """Whether the cell's points and lines were made (it had something to draw)."""
        return self._items is not None

    @property
    def scatter(self):
        return (self._items or self._make_items())[0]

    @property
    def selected(self):
        return (self._items or self._make_items())[1]

    @property
    def current(self):
        return (self._items or self._make_items())[2]

    @property
    def bias(self):
        return (self._items or self._make_items())[3]

    @property
    def loa(self):
        return (self._items or self._make_items())[4]

    def set_tip(self, tip):
        self._tip = tip
        if self._items is not None:
            self.scatter.opts["tip"] = tip

    def set_title(self, html):
        if html != self.title:
            self.title = html
            self._text.setHtml(html)

    def set_status(self, status):
        if status == self.status:
            return
        self.status = status
        colour = IMPOSED_COLOUR if status == "imposed" else self.colour
        self.brush = pg.mkBrush(colour)
        if self._items is not None:
            self.scatter.setBrush(self.brush)
            self._set_pens()

    def _set_pens(self):
        colour = IMPOSED_COLOUR if self.status == "imposed" else self.colour
        self.bias.setPen(_pen(colour, 1.5 * self.scale))
        for line in self.loa:
            line.setPen(_pen(colour, self.scale, Qt.DashLine))

    def set_scale(self, scale):
        """Point sizes, line widths and the statistics' text at ``scale`` x normal."""
        if scale == self.scale:
            return
        self.scale = scale
        self._text.setFont(_font(scale))
        if self._items is None:
            return  # made at this scale when needed
        size, hover, sel, cur = (v * scale for v in self.SIZES)
        self.scatter.opts["hoverSize"] = hover
        self.scatter.setSize(size)
        self.selected.setSize(sel)
        self.current.setSize(cur)
        self.current.setPen(_pen("k", 2 * scale))
        self._set_pens()

    def set_data(self, frames, x, y, values, data=None):
        """Points (x, y) of comparison ``frames`` (-1: not the loaded trial's, never
        highlighted); ``data``: what a hovered or clicked point carries (default: its
        frame)."""
        self.frames, self.x, self.y, self.values = frames, x, y, values
        if self._items is None and not len(x) and values is None:
            return  # nothing drawn yet, nothing to draw
        # The brush is the scatter's default (set_status): per point it cost 40% more.
        self.scatter.setData(x=x, y=y, data=frames if data is None else data)
        ok = values is not None and np.isfinite(values["bias"])
        for line, key in ((self.bias, "bias"), (self.loa[0], "loa_low"),
                          (self.loa[1], "loa_high")):
            line.setVisible(bool(ok))
            if ok:
                line.setPos(values[key])

    def clear(self):
        self.set_data(np.zeros(0, dtype=int), np.zeros(0), np.zeros(0), None)
        self.highlight(np.zeros(0, dtype=int), -1)

    def highlight(self, selection, index):
        if self._items is None:
            return  # no points: nothing to highlight
        # An empty highlight stays as it is: emptying it again would repaint it.
        if selection is not None:
            m = np.isin(self.frames, selection) if len(selection) else np.zeros(0, bool)
            if m.any():
                self.selected.setData(self.x[m], self.y[m])
            elif len(self.selected.data):
                self.selected.setData([], [])
        if index is not None:
            # Not searchsorted: a pooled cell's frames are not sorted.
            j = np.flatnonzero(self.frames == index)
            if len(j):
                self.current.setData(self.x[j[:1]], self.y[j[:1]])
            elif len(self.current.data):
                self.current.setData([], [])


class BlandAltmanGrid(QWidget):
    """Bland-Altman plots of every DoF for every chosen model, linked to the study state.

    Parameters
    ----------
    state : app.state.StudyState
    parent : QWidget, optional
    """

    def __init__(self, state, parent=None):
        super().__init__(parent)
        self.state = state
        self.cells: dict[tuple[str, str], _Cell] = {}
        self.heads: dict[str, pg.LabelItem] = {}
        self.codes: list[str] = []
        #: The pooled view shown (``state.pooled`` when the grid was built), or None.
        self.pooled = None
        self.last_update_ms = float("nan")
        """Duration of the last incremental update (ms), for the redraw budget."""
        self._manual = [False] * 6
        self._fitted = [False] * 6
        self._fitting = False
        #: (DoF names shown, scale) while the presentation view is on, else None.
        self._presentation = None
        self._saved = None  # what the presentation view changed, restored when it ends
        self._build_id = 0
        self._fills = 0  # columns filled so far: did the data change during a presentation?

        self.title = QLabel()
        self.title.setObjectName("ba_title")
        f = self.title.font()
        f.setBold(True)
        self.title.setFont(f)
        # A lab model's label is long: wrapped, it never widens the dock.
        self.title.setWordWrap(True)
        self.title.setSizePolicy(QSizePolicy.Ignored, QSizePolicy.Preferred)
        self.hint = QLabel("drag: select frames (Ctrl/Shift: add) · click a point: one frame · "
                           "double-click: reset axes · wheel / right-drag: zoom · "
                           "middle-drag: pan")
        self.hint.setStyleSheet("color: #666; font-size: 8pt")
        self._title_pt = self.title.font().pointSizeF()
        self.hint.setWordWrap(True)
        self.view = pg.GraphicsLayoutWidget()
        self.view.setBackground("w")
        self.view.ci.layout.setSpacing(2)
        self.view.ci.setContentsMargins(2, 2, 2, 2)
        self.scroll = QScrollArea()
        self.scroll.setWidgetResizable(True)
        self.scroll.setWidget(self.view)
        lay = QVBoxLayout(self)
        lay.setContentsMargins(2, 2, 2, 2)
        lay.setSpacing(2)
        lay.addWidget(self.title)
        lay.addWidget(self.hint)
        lay.addWidget(self.scroll, 1)

        s = state
        s.sig_study_loaded.connect(self._on_loaded)
        if hasattr(s, "sig_pooled"):
            s.sig_pooled.connect(self.rebuild)
        s.sig_result.connect(self.update_model)
        s.sig_results_cleared.connect(self.clear_results)
        s.sig_selection.connect(self._on_selection)
        s.sig_time.connect(self._on_time)
        s.sig_settings_changed.connect(self._on_settings)
        if hasattr(s, "sig_stale"):
            s.sig_stale.connect(self._on_stale)
        self.rebuild()

    # ------------------------------------------------------------------ build
    def _comparison_name(self):
        """(axis tag "ref" | "lab" | "base", the baseline model's code or None)."""
        if self.pooled is not None:
            kinds = {"base" if w.startswith("model:") else ("lab" if w == "lab" else "ref")
                     for w in self.pooled.compared_with}
            return (kinds.pop() if len(kinds) == 1 else "cmp"), None
        what = self.state.comparison()[1]
        if what.startswith("model:"):
            return "base", what.split(":", 1)[1]
        return ("lab" if what == "lab" else "ref"), None

    def _not_given(self, k):
        """Whether DoF ``k`` has no value at all in the lab's angles (LM, AP, PD)."""
        if self.pooled is not None:
            return False  # a pooled cell shows its statistics (n.a. without points)
        U_cmp, what = self.state.comparison()
        return what == "lab" and U_cmp is not None and not np.isfinite(U_cmp[:, k]).any()

    def _basis(self):
        """The state's scoring basis when it is on common frames, else None.

        ``state.basis`` (``{"frames", "n_frames", "n_common", "left_out", "mask"}``) may
        be missing (a state that scores each model on its own frames).
        """
        if self.pooled is not None:
            return None  # each trial was scored on its own common frames
        b = getattr(self.state, "basis", None)
        if not isinstance(b, dict) or b.get("frames") != "common" or b.get("n_common") is None:
            return None
        return b

    def _basis_mask(self):
        """The common frames (bool (F,)) the statistics were scored on, or None."""
        b = self._basis()
        m = None if b is None else b.get("mask")
        if m is None:
            return None
        m = np.asarray(m)
        return m if m.dtype == bool and m.shape == (self.state.n_frames(),) else None

    def _set_title(self):
        s = self.state
        if self.pooled is not None:
            v = self.pooled
            flex = "flexion +" if s.flexion_positive else "extension +"
            words = {"base" if w.startswith("model:") else w for w in v.compared_with}
            what = {"base": "baseline", "lab": "lab", "reference": "reference"}.get(
                next(iter(words)), "comparison") if len(words) == 1 else "comparison"
            text = (f"{v.title}: {len(v.trials)} trial{'' if len(v.trials) == 1 else 's'}, "
                    f"compared with {', '.join(v.compared_with)}: estimate − {what} "
                    f"against the {what}, each trial on its scored frames (EF {flex}). "
                    "Hover a point: its trial and frame; click: show that trial")
            if text != self.title.text():
                self.title.setText(text)
            return
        if s.prepared is None:
            self.title.setText("Bland-Altman agreement: open a study")
            return
        tag, base = self._comparison_name()
        flex = "flexion +" if s.flexion_positive else "extension +"
        n = s.n_frames()
        b = self._basis()
        frames = (f"{n} frames" if b is None else
                  f"scored on the {b['n_common']} of {n} frames every model solved")
        label = s.comparison_label()
        if tag == "lab":
            # The label says whose model and that it is not a bone reference.
            text = (f"Agreement with the {label}: estimate − lab against the lab value "
                    f"({frames}; EF {flex})")
        elif base is None:
            text = (f"Agreement with the {label or 'reference bone poses'}: estimate − "
                    f"reference against the reference ({frames}; EF {flex})")
        else:
            why = label.split("(", 1)[1].rstrip(")") if "(" in label else "no reference"
            text = (f"Agreement with the {MODEL_SHORT.get(base, base)} model "
                    f"({why}): estimate − baseline against the baseline "
                    f"({frames}; EF {flex})")
        if text != self.title.text():
            self.title.setText(text)

    def _head_text(self, code):
        """Column header (HTML) and tool tip: the frames this model lost to the basis."""
        short = MODEL_SHORT.get(code, code)
        stale = getattr(self.state, "stale", {}).get(code) if self.pooled is None else None
        if stale:
            # Results that no longer match the settings: said in the header, cells faded.
            return (f"<b>{short}</b> <span style='color:#b00000'>stale</span>",
                    f"{short}: these results are stale: {stale}")
        b = self._basis()
        lost = b.get("left_out", {}).get(code) if b is not None else None
        if lost is None:
            return f"<b>{short}</b>", ""
        tip = (f"Statistics on the {b['n_common']} frames every model solved: {lost} frame"
               f"{'' if lost == 1 else 's'} that {short} solved "
               f"{'is' if lost == 1 else 'are'} left out because another model did not "
               "solve them (statistics.frames: common)")
        if not lost:
            return f"<b>{short}</b>", tip
        return f"<b>{short}</b> <span style='color:#b00000'>−{lost} fr.</span>", tip

    def _set_heads(self):
        for code, head in self.heads.items():
            text, tip = self._head_text(code)
            if text != head.text:  # setText re-lays out the grid: only on a change
                head.setText(text)
            if tip != head.toolTip():
                head.setToolTip(tip)

    def rebuild(self):
        """Build the grid for the chosen models (study loaded, models changed).

        When the columns and the axes' names stay the same (another trial of a
        multi-trial study, a pooled view and back) the plots are kept and only filled
        again: building 42 plots takes seconds on a loaded machine.
        """
        s = self.state
        pooled = getattr(s, "pooled", None)
        if pooled is not None:
            codes = list(pooled.codes)
        else:
            codes = s.models() if s.prepared is not None else []
        self.pooled = pooled
        tag, _ = self._comparison_name()
        layout = (tuple(codes), tag, tuple(self._not_given(k) for k in range(6))
                  if codes and (pooled is not None or s.prepared is not None) else ())
        if self.cells and codes and layout == getattr(self, "_layout", None):
            self._refill(tag)
            return
        self._layout = layout
        self._build_id += 1
        self.view.clear()
        self.cells.clear()
        self.heads.clear()
        self._manual = [False] * 6
        self._fitted = [False] * 6
        self.codes = codes
        self._set_title()
        if not self.codes:
            self.view.setMinimumSize(0, 0)
            return
        names, units = s.dof_names(), DOF_UNITS
        tag, _ = self._comparison_name()
        # One layout pass for the whole grid: pyqtgraph activates the layout after every
        # item added, which for 42 plots is quadratic (40% of a demo load, measured).
        grid = self.view.ci.layout
        grid.activate = lambda: None  # this instance only; restored below
        try:
            self._add_cells(names, units, tag)
        finally:
            del grid.activate
            grid.activate()
        self._apply_presentation()
        for code in self.codes:
            self._fill(code)
        self._fit_rows()
        self._highlight(self.state.selection, self.state.time_index)
        for code in self.codes:
            self._on_stale(code)

    def _add_cells(self, names, units, tag):
        """The column heads and the 6 x models plots of :meth:`rebuild`."""
        for j, code in enumerate(self.codes):
            text, tip = self._head_text(code)
            head = pg.LabelItem(text, size=f"{HEAD_PT * self._scale():g}pt",
                                color=MODEL_COLOURS.get(code, "k"))
            head.setToolTip(tip)
            self.heads[code] = head
            self.view.addItem(head, row=0, col=j)
        for k, (dof, unit) in enumerate(zip(names, units)):
            master = None
            for j, code in enumerate(self.codes):
                vb = SelectViewBox(enableMenu=False)
                plot = CellPlot(vb, left_values=j == 0)
                self.view.addItem(plot, row=k + 1, col=j)
                style = self._label_style(self._scale())
                if j == 0:
                    plot.setLabel("left", f"{dof}: est − {tag} ({unit})", **style)
                plot.setLabel("bottom", f"{tag} {dof} ({unit})", **style)
                tip = (self._pooled_tip(code, dof, tag, unit) if self.pooled is not None
                       else self._tip_for(tag, unit))
                cell = _Cell(plot, code, k, MODEL_COLOURS.get(code, "#444"), tip,
                             self._on_points_clicked)
                self._style_plot(cell, j, self._scale(), labels=False)
                cell.not_given = self._not_given(k)
                vb.sig_rect.connect(self._on_rect)
                vb.sig_reset.connect(lambda k=k: self._reset_row(k))
                vb.sigRangeChangedManually.connect(lambda *_, k=k: self._set_manual(k))
                if master is None:
                    master = plot
                else:
                    plot.setXLink(master)
                    plot.setYLink(master)
                self.cells[(code, dof)] = cell
                cell.set_title(self._waiting_title(code, cell))

    # ----------------------------------------------------------- presentation
    def _scale(self):
        return 1.0 if self._presentation is None else self._presentation[1]

    @staticmethod
    def _label_style(scale):
        return {"font-size": f"{LABEL_PT * scale:g}pt", "color": "#000"}

    def _style_plot(self, cell, j, scale, labels=True):
        """Fonts, axis widths, statistics row and points of a cell (column ``j``) at
        ``scale``."""
        plot = cell.plot
        h = round(TITLE_H * scale)
        plot.titleLabel.setMaximumHeight(h)
        plot.layout.setRowFixedHeight(0, h)
        if scale != cell.scale:
            for name in ("left", "bottom"):
                ax = plot.getAxis(name)
                ax.setStyle(tickFont=_font(scale))
                if labels and ax.labelText:
                    ax.setLabel(ax.labelText, **self._label_style(scale))
        # Only the first column's left axis has values (the row shares its y range).
        plot.getAxis("left").setWidth(round((44 if j == 0 else INNER_AXIS_W) * scale))
        cell.set_scale(scale)

    def set_presentation(self, on, rows=None, scale=1.0):
        """Show the grid for a projector, or as it was.

        The grid's rows are the DoFs (``state.dof_names()``: EF, AA, IER, LM, AP, PD) and
        its columns the chosen models; the presentation view keeps every column.

        Parameters
        ----------
        on : bool
            True: only ``rows`` are shown, sharing the height the grid is given (the
            grid's smallest size shrinks to :data:`PRESENTATION_CELL_W` x
            :data:`PRESENTATION_CELL_H` px times ``scale`` a cell), with the title, the
            headers, the statistics, the axes' text, the points and the lines ``scale``
            times their normal size. False: every row, size and axis range as before the
            presentation view began (a range still fitted to the data if a result
            changed them meanwhile).
        rows : sequence of str or int, optional
            The DoFs shown, by name or index (default: all). Kept across a rebuild of
            the grid (a study loaded, the models changed) while the view is on.
        scale : float, optional
            Text and point size factor (1.5 suits a 1366x768 projector).

        Raises
        ------
        ValueError
            ``rows`` names no DoF of the grid, or ``scale`` is not positive.
        """
        names = list(self.state.dof_names())
        if not on:
            self._presentation = None
            self._apply_presentation()
            self._restore_ranges()
            return
        if not (np.isfinite(scale) and scale > 0):
            raise ValueError(f"presentation scale: expected a positive number, got {scale!r}")
        wanted = set()
        for r in names if rows is None else rows:
            if isinstance(r, (int, np.integer)) and 0 <= r < len(names):
                wanted.add(names[r])
            elif r in names:
                wanted.add(r)
            else:
                raise ValueError(f"presentation rows: expected DoFs among {names} or their "
                                 f"indices, got {r!r}")
        if not wanted:
            raise ValueError("presentation rows: expected at least one DoF, got none")
        if self._saved is None:
            ranges = [self.cells[(self.codes[0], d)].plot.vb.viewRange()
                      for d in names] if self.codes else []
            self._saved = (self._build_id, self._fills, ranges, list(self._manual),
                           list(self._fitted))
        self._presentation = ([d for d in names if d in wanted], float(scale))
        self._apply_presentation()

    def presentation(self):
        """Whether the presentation view is on."""
        return self._presentation is not None

    def rows(self):
        """The DoFs (grid rows) shown, in the grid's order."""
        names = list(self.state.dof_names())
        return names if self._presentation is None else list(self._presentation[0])

    def _apply_presentation(self):
        """Rows shown, sizes and the grid's smallest size for the current view."""
        scale = self._scale()
        shown = set(self.rows())
        font = self.title.font()
        font.setPointSizeF(self._title_pt * scale)
        self.title.setFont(font)
        self.hint.setStyleSheet(f"color: #666; font-size: {8 * scale:g}pt")
        if not self.codes:
            return
        for head in self.heads.values():
            if head.opts.get("size") != f"{HEAD_PT * scale:g}pt":
                head.setText(head.text, size=f"{HEAD_PT * scale:g}pt")
        self.view.ci.layout.setRowFixedHeight(0, round(HEAD_H * scale))
        for (code, dof), cell in self.cells.items():
            cell.plot.setVisible(dof in shown)
            if cell.scale != scale:
                self._style_plot(cell, self.codes.index(code), scale)
        n = len(self.codes)
        if self._presentation is None:
            self.view.setMinimumSize(n * CELL_W + 20, 6 * CELL_H + 24)
        else:
            self.view.setMinimumSize(
                round(n * PRESENTATION_CELL_W * scale) + 20,
                round(len(shown) * PRESENTATION_CELL_H * scale + HEAD_H * scale) + 6)

    def _restore_ranges(self):
        """The axis ranges from before the presentation view (same plots only)."""
        saved, self._saved = self._saved, None
        if saved is None or saved[0] != self._build_id or not self.codes:
            return
        _, fills, ranges, manual, fitted = saved
        names = self.state.dof_names()
        self._fitting = True
        try:
            for k, (xr, yr) in enumerate(ranges):
                self.cells[(self.codes[0], names[k])].plot.vb.setRange(
                    xRange=xr, yRange=yr, padding=0)
        finally:
            self._fitting = False
        self._manual, self._fitted = manual, fitted
        if fills != self._fills:
            self._fit_rows()  # new results meanwhile: the rows whose data left the range

    def _refill(self, tag):
        """The same plots, new content: tips, titles, points, axes fitted again."""
        self._manual = [False] * 6
        self._fitted = [False] * 6
        self._set_title()
        self._set_heads()
        for (code, dof), cell in self.cells.items():
            unit = DOF_UNITS[cell.k]
            cell.set_tip(self._pooled_tip(code, dof, tag, unit) if self.pooled is not None
                         else self._tip_for(tag, unit))
            cell.highlight(np.zeros(0, dtype=int), -1)
            cell.set_title(self._waiting_title(code, cell))
        for code in self.codes:
            self._fill(code)
        self._fit_rows(force=True)
        self._highlight(self.state.selection, self.state.time_index)
        stale = {} if self.pooled is not None else getattr(self.state, "stale", {})
        for (code, _), cell in self.cells.items():
            cell.plot.setOpacity(self.STALE_OPACITY if stale.get(code) else 1.0)

    def _tip_for(self, tag, unit):
        """Tool tip of a hovered point: its frame, time and values."""
        def tip(x, y, data):
            t = self.state.prepared.time_compare
            return (f"frame {int(data)}  t = {t[int(data)]:.3f} s\n"
                    f"{tag} {x:.2f} {unit}\nest − {tag} {y:+.2f} {unit}\nclick: select")
        return tip

    def _pooled_tip(self, code, dof, tag, unit):
        """Tool tip of a hovered point of a pooled cell: its trial, frame and values."""
        view = self.pooled

        def tip(x, y, data):
            trial, frame = view.point(code, dof, int(data))
            return (f"trial {trial}, frame {frame}\n{tag} {x:.2f} {unit}\n"
                    f"est − {tag} {y:+.2f} {unit}\nclick: show this trial and frame")
        return tip

    # ----------------------------------------------------------------- update
    def _waiting_title(self, code, cell=None):
        _, base = self._comparison_name()
        if base is not None and code == base:
            return "<i>baseline (compared against)</i>"
        if cell is not None and cell.not_given:
            return f"<span style='color:{IMPOSED_COLOUR}'><i>not given by the lab model</i></span>"
        return "<i>waiting for the result…</i>"

    def _cell_title(self, status, v):
        line1 = f"b {_fmt(v['bias'])}  LoA [{_fmt(v['loa_low'])}, {_fmt(v['loa_high'])}]"
        line2 = f"RMSE {_fmt(v['rmse'])}  r² {_fmt(v['r2'], 3)}"
        if status == "imposed":
            return (f"<span style='color:{IMPOSED_COLOUR}'>{line1}<br>{line2} · "
                    f"<b>imposed</b></span>")
        if status == "penalised":
            return f"{line1}<br>{line2} · <i>penalised</i>"
        return f"{line1}<br>{line2}"

    def _fill_pooled(self, code):
        """Put the pooled view's points and statistics of ``code`` into its column."""
        s, view = self.state, self.pooled
        sign = s.display_U(np.ones(6))
        name = s.trial_name() if hasattr(s, "trial_name") else ""
        shown = view.trials.index(name) if name in view.trials else -1
        status = view.dof_status.get(code) or ()
        for k, dof in enumerate(s.dof_names()):
            cell, pc = self.cells[(code, dof)], view.cells[(code, dof)]
            a = pc.values
            lo, hi = sorted((sign[k] * a["loa_low"], sign[k] * a["loa_high"]))
            values = {"bias": sign[k] * a["bias"], "loa_low": lo, "loa_high": hi,
                      "rmse": a["rmse"], "r2": a["r2"], "n": a["n"]}
            st = status[k] if k < len(status) else "free"
            cell.set_status(st)
            # Only the loaded trial's points can be highlighted (selection, time).
            frames = np.where(pc.trial == shown, pc.frame, -1)
            cell.set_data(frames, sign[k] * pc.x, sign[k] * pc.y, values,
                          data=np.arange(len(pc.x)))
            cell.set_title(self._cell_title(st, values) + f" · n {a['n']}")

    def _fill(self, code):
        """Put ``code``'s result into its column (or empty it). No range fitting."""
        self._fills += 1
        if self.pooled is not None:
            self._fill_pooled(code)
            return
        s = self.state
        run = s.runs.get(code)
        U_cmp, _ = s.comparison()
        names = s.dof_names()
        if run is None or U_cmp is None or run.agreement is None:
            for dof in names:
                cell = self.cells[(code, dof)]
                cell.clear()
                cell.set_title(self._waiting_title(code, cell))
            return
        sign = s.display_U(np.ones(6))
        ref, est = s.display_U(U_cmp), s.display_U(run.U)
        # On common frames, plot only the frames the statistics were scored on.
        mask = self._basis_mask()
        for k, dof in enumerate(names):
            cell = self.cells[(code, dof)]
            if cell.not_given:
                cell.clear()
                cell.set_title(self._waiting_title(code, cell))
                continue
            ok = np.isfinite(ref[:, k]) & np.isfinite(est[:, k])
            if mask is not None:
                ok &= mask
            frames = np.flatnonzero(ok)
            x = ref[ok, k]
            y = est[ok, k] - x
            a = run.agreement[dof]
            lo, hi = sorted((sign[k] * a.loa_low, sign[k] * a.loa_high))
            values = {"bias": sign[k] * a.bias, "loa_low": lo, "loa_high": hi,
                      "rmse": a.rmse, "r2": a.r2}
            status = run.dof_status[k] if run.dof_status else "free"
            cell.set_status(status)
            cell.set_data(frames, x, y, values)
            cell.set_title(self._cell_title(status, values))

    #: Opacity of the cells of a model whose results are stale.
    STALE_OPACITY = 0.35

    def _on_stale(self, code):
        """A model's results became stale or current again: its header and cells say so."""
        if code not in self.codes or self.pooled is not None:
            return
        self._set_heads()
        stale = bool(getattr(self.state, "stale", {}).get(code))
        for dof in self.state.dof_names():
            cell = self.cells.get((code, dof))
            if cell is not None:
                cell.plot.setOpacity(self.STALE_OPACITY if stale else 1.0)

    def is_stale_shown(self, code):
        """Whether ``code``'s column is shown as stale (header and faded cells)."""
        cells = [c for (m, _), c in self.cells.items() if m == code]
        head = self.heads.get(code)
        return bool(cells) and head is not None and "stale" in head.text and all(
            c.plot.opacity() < 1.0 for c in cells)

    def update_model(self, code):
        """A model's result arrived: update its column only."""
        if code not in self.codes or self.pooled is not None:
            return
        timer = QElapsedTimer()
        timer.start()
        self._set_title()
        self._set_heads()
        self._fill(code)
        for dof in self.state.dof_names():
            self.cells[(code, dof)].highlight(self.state.selection, self.state.time_index)
        self._fit_rows()
        self.last_update_ms = timer.nsecsElapsed() / 1e6

    def clear_results(self):
        if self.pooled is not None:
            return  # the pooled points are not the loaded trial's results
        self._fitted = [False] * 6
        self._set_title()
        self._set_heads()
        for code in self.codes:
            self._fill(code)
        self._fit_rows()  # the emptied rows' axes draw their line only again

    def _on_loaded(self):
        if self.pooled is not None and getattr(self.state, "pooled", None) is self.pooled:
            self._refresh_all()  # another trial loaded: only the highlighted points change
        else:
            self.rebuild()

    def _refresh_all(self):
        self._set_title()
        self._set_heads()
        if self.state.prepared is None and self.pooled is None:
            return
        for code in self.codes:
            self._fill(code)
        self._fit_rows(force=True)
        self._highlight(self.state.selection, self.state.time_index)
        stale = {} if self.pooled is not None else getattr(self.state, "stale", {})
        for (code, _), cell in self.cells.items():
            cell.plot.setOpacity(self.STALE_OPACITY if stale.get(code) else 1.0)

    def _on_settings(self, key):
        if key == "models":
            if self.pooled is None and self.state.models() != self.codes:
                self.rebuild()
        elif key == "display":
            self._refresh_all()

    # ------------------------------------------------------------------ ranges
    def _set_manual(self, k):
        if not self._fitting:
            self._manual[k] = True

    def _reset_row(self, k):
        self._manual[k] = False
        self._fit_rows(rows=[k], force=True)

    def _fit_rows(self, rows=None, force=False):
        """Shared axes per DoF: one range over every model of the row."""
        if not self.codes:
            return
        names = self.state.dof_names()
        self._fitting = True
        try:
            for k in rows if rows is not None else range(6):
                row = [self.cells[(code, names[k])] for code in self.codes]
                x = np.concatenate([c.x for c in row])
                x = x[np.isfinite(x)]
                for c in row:  # ticks once the row has points to read them against
                    for axis in c.plot.axes.values():
                        axis.set_blank(not len(x))
                if not len(x) or (self._manual[k] and not force):
                    continue
                ys = [np.zeros(1)] + [c.y for c in row] + [
                    np.array([c.values["loa_low"], c.values["loa_high"]])
                    for c in row if c.values is not None]
                y = np.concatenate(ys)
                y = y[np.isfinite(y)]
                x0, x1 = float(x.min()), float(x.max())
                y0, y1 = float(y.min()), float(y.max())
                if x1 - x0 < 1e-6:
                    x0, x1 = x0 - 1, x1 + 1
                if y1 - y0 < 1e-6:
                    y0, y1 = y0 - 1, y1 + 1
                master = self.cells[(self.codes[0], names[k])].plot
                if not force and self._range_still_fits(k, master.vb, (x0, x1), (y0, y1)):
                    continue
                master.vb.setRange(xRange=(x0, x1), yRange=(y0, y1), padding=0.06)
                self._fitted[k] = True
        finally:
            self._fitting = False

    def _range_still_fits(self, k, vb, xr, yr):
        """Keep the axes while the data stay inside and fill most of them.

        While w is dragged the elastic column changes at every re-solve: steady axes
        let the eye follow the points, and only that column then needs repainting.
        """
        if not self._fitted[k]:
            return False
        for (lo, hi), (a, b) in zip(vb.viewRange(), (xr, yr)):
            span = hi - lo
            if a < lo or b > hi or (b - a) < 0.6 * span / 1.12:
                return False
        return True

    # -------------------------------------------------------------- selection
    def _on_points_clicked(self, scatter, points, ev=None):
        if self.pooled is not None:
            cell = next(c for c in self.cells.values()
                        if c.has_items() and c.scatter is scatter)
            self.pick_point(cell.code, self.state.dof_names()[cell.k],
                            int(points[0].data()) if len(points) else None)
            return
        frames = [int(p.data()) for p in points]
        add = ev is not None and bool(ev.modifiers() & (Qt.ControlModifier | Qt.ShiftModifier))
        self.select(frames, add=add)
        if frames:
            self.state.set_time(frames[0])

    def _on_rect(self, rect, add):
        view = self.sender()
        for cell in self.cells.values():
            if cell.plot.vb is view:
                self.select_in_rect(cell.code, self.state.dof_names()[cell.k],
                                    (rect.left(), rect.right()), (rect.top(), rect.bottom()),
                                    add=add)
                return
        self.select([], add=add)

    def select(self, frames, add=False):
        """Select comparison frames (the linked views' entry point)."""
        frames = np.asarray(frames, dtype=int).ravel()
        if add:
            frames = np.union1d(self.state.selection, frames)
        self.state.select_frames(frames)

    def select_in_rect(self, code, dof, x_range, y_range, add=False):
        """Select the frames of cell (code, dof) inside a data rectangle (as a drag does)."""
        cell = self.cells[(code, dof)]
        inside = ((cell.x >= min(x_range)) & (cell.x <= max(x_range))
                  & (cell.y >= min(y_range)) & (cell.y <= max(y_range)))
        if self.pooled is not None:
            self._say_trials(code, dof, np.flatnonzero(inside))
        frames = cell.frames[inside]
        self.select(frames[frames >= 0], add=add)

    def pick_point(self, code, dof, i):
        """A click on point ``i`` of a pooled cell: say which trial and frame it is and
        ask for them to be shown (``state.pick``). Returns (trial, frame) or None."""
        if self.pooled is None or i is None:
            return None
        trial, frame = self.pooled.point(code, dof, i)
        self.state.sig_message.emit("info", f"{self.pooled.title}, {MODEL_SHORT.get(code, code)} "
                                    f"{dof}: trial {trial}, frame {frame}")
        self.state.pick(trial, frame)
        return trial, frame

    def _say_trials(self, code, dof, points):
        """Which trials the given points of a pooled cell come from (status text)."""
        pc = self.pooled.cells[(code, dof)]
        if not len(points):
            return
        idx, counts = np.unique(pc.trial[points], return_counts=True)
        parts = ", ".join(f"{self.pooled.trials[int(i)]} ({int(c)})"
                          for i, c in zip(idx, counts))
        self.state.sig_message.emit("info", f"{len(points)} point{'s' if len(points) > 1 else ''}"
                                    f" of {MODEL_SHORT.get(code, code)} {dof} from: {parts}")

    def _highlight(self, selection, index):
        for cell in self.cells.values():
            cell.highlight(selection, index)

    def _on_selection(self, frames):
        self._highlight(np.asarray(frames, dtype=int), None)

    def _on_time(self, index):
        self._highlight(None, int(index))

    # ------------------------------------------------------------ for tests
    def cell(self, code, dof):
        return self.cells[(code, dof)]

    def cell_values(self, code, dof):
        """The statistics cell (code, dof) displays: bias, loa_low, loa_high, rmse, r2."""
        v = self.cells[(code, dof)].values
        return None if v is None else dict(v)

    def n_points(self, code, dof):
        """Number of points drawn in cell (code, dof)."""
        return len(self.cells[(code, dof)].scatter.data)

    def points(self, code, dof):
        """(x, y) of the points drawn in cell (code, dof), as displayed."""
        d = self.cells[(code, dof)].scatter.data
        return np.asarray(d["x"], float), np.asarray(d["y"], float)

    def point_tip(self, code, dof, i):
        """The tool tip of point ``i`` of cell (code, dof) (what hovering it says)."""
        cell = self.cells[(code, dof)]
        d = cell.scatter.data[i]
        return cell.scatter.opts["tip"](x=d["x"], y=d["y"], data=d["data"])

    def selected_points(self, code, dof):
        """Number of highlighted (selected) points in cell (code, dof)."""
        return len(self.cells[(code, dof)].selected.data)

    def cell_title(self, code, dof):
        """The statistics text (HTML) of cell (code, dof)."""
        return self.cells[(code, dof)].title

    def header(self, code):
        """(text (HTML), tool tip) of model ``code``'s column header."""
        head = self.heads[code]
        return head.text, head.toolTip()
