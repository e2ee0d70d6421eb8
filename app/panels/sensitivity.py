"""The two analyses of the elastic knee: stiffness sensitivity (R2016) and the w sweep.

:class:`SensitivityPanel` runs :func:`solver.study.sensitivity.run_sensitivity` through
the state and shows, per DoF against time, the nominal-matrix curve, the mean over
the runs and the +-1 sd and +-1.96 sd corridors (METHOD Section 7), with a histogram
of each sampled coefficient and the largest sd per DoF. :class:`SweepPanel` runs
:func:`solver.study.w_sweep.sweep_w` and shows the marker residual, the two terms of the
objective (marker term and deformation energy, summed over the frames) and the agreement
with the reference against w (log axis), with the automatic w (R2016's rule,
:mod:`solver.study.auto_w`) marked on every curve; clicking the plot sets the study's w.
Both only present what the solver computed.

Their plots are built when the panel is first shown (or one of them is first read): the
window builds both panels at start behind hidden tabs, and their pyqtgraph content cost
0.3-1 s of every start (issue 12). Results that arrive while the plots are not built are
drawn when they are.
"""

from __future__ import annotations

import numpy as np
import pyqtgraph as pg
from PySide6.QtCore import Qt
from PySide6.QtGui import QDoubleValidator
from PySide6.QtWidgets import (
    QCheckBox,
    QComboBox,
    QDoubleSpinBox,
    QFormLayout,
    QHBoxLayout,
    QHeaderView,
    QLabel,
    QLineEdit,
    QProgressBar,
    QPushButton,
    QSpinBox,
    QSplitter,
    QStackedWidget,
    QTableWidget,
    QTableWidgetItem,
    QVBoxLayout,
    QWidget,
)

from solver.kinematics import DOF_NAMES, DOF_UNITS
from solver.study.sensitivity import COEFFICIENT_NAMES, COEFFICIENTS, SensitivitySettings

#: Task names of the state's runner.
SENSITIVITY, SWEEP = "sensitivity", "sweep"

MEAN_COLOUR = (31, 119, 180)
NOMINAL_COLOUR = (20, 20, 20)
CURSOR_COLOUR = (214, 39, 40)
AUTO_COLOUR = (0, 150, 70)
MARKER_TERM_COLOUR = (110, 110, 110)
DOF_COLOURS = [(31, 119, 180), (255, 127, 14), (44, 160, 44)] * 2

#: R2016's largest corridor widths, shown next to ours.
R2016_NOTE = ("R2016 (stair ascent, 511 runs): corridors narrow for the angles (max sd "
              "1.4 deg) and wider for the displacements (max sd 4.2 mm, AP).")


#: R2016's largest sd per DoF as published: 1.4 deg over the angles, 4.2 mm (AP) over
#: the displacements.
R2016_MAX_SD = ("≤ 1.4 deg", "≤ 1.4 deg", "≤ 1.4 deg", "≤ 4.2 mm", "4.2 mm", "≤ 4.2 mm")


def _style(plot, title=None, left=None, bottom=None):
    """Dark axes and text on the white background the panels use."""
    for name in ("left", "bottom"):
        ax = plot.getAxis(name)
        ax.setPen(pg.mkPen(90, 90, 90))
        ax.setTextPen(pg.mkPen(30, 30, 30))
    if title:
        plot.setTitle(title, color="#202020", size="9pt")
    if left:
        plot.setLabel("left", left)
    if bottom:
        plot.setLabel("bottom", bottom)
    plot.showGrid(x=True, y=True, alpha=0.15)


def number_field_width(widget, sample="1.00e-11"):
    """Width (px) a line edit needs to show ``sample`` whole (no "e-11" cut to its end)."""
    return widget.fontMetrics().horizontalAdvance(sample) + 22


def _progress_bar():
    bar = QProgressBar()
    bar.setRange(0, 1000)
    bar.setValue(0)
    bar.setTextVisible(True)
    bar.setFormat("idle")
    return bar


class _AnalysisPanel(QWidget):
    """Run / Cancel / progress wiring shared by the two analyses.

    The controls are built at once; the plots (:meth:`_build_content`) when the panel is
    first shown or one of the attributes in ``content_names`` is first read.
    """

    task_name = ""
    #: Attributes made by :meth:`_build_content`: reading one before builds the content.
    content_names = frozenset()
    #: Whether the content is built (set on the instance by :meth:`ensure_content`).
    _built = False

    def __init__(self, state, parent=None):
        super().__init__(parent)
        self.state = state
        self.btn_run = QPushButton("Run")
        self.btn_cancel = QPushButton("Cancel")
        self.btn_cancel.setEnabled(False)
        self.btn_run.setEnabled(False)
        self.progress = _progress_bar()
        self.status = QLabel("Open a study first.")
        self.status.setWordWrap(True)
        # Shown when the results no longer match the settings (StudyState.stale).
        self.stale_label = QLabel()
        self.stale_label.setObjectName("stale_label")
        self.stale_label.setWordWrap(True)
        self.stale_label.setStyleSheet("color: #b00000; font-weight: bold;")
        self.stale_label.hide()
        self.btn_run.clicked.connect(self.run)
        self.btn_cancel.clicked.connect(self.cancel)
        # Until the analysis has run, a page saying what to do replaces the empty axes.
        self.pages = QStackedWidget()
        self.empty_page = QWidget()
        self.empty_page.setObjectName("empty_page")
        el = QVBoxLayout(self.empty_page)
        self.empty_text = QLabel()
        self.empty_text.setObjectName("empty_text")
        self.empty_text.setWordWrap(True)
        self.empty_text.setAlignment(Qt.AlignCenter)
        self.empty_text.setStyleSheet("color: #333; font-size: 11pt;")
        self.btn_start = QPushButton("Run")
        self.btn_start.setObjectName("empty_run")
        self.btn_start.clicked.connect(self.run)
        el.addStretch(1)
        el.addWidget(self.empty_text)
        el.addWidget(self.btn_start, 0, Qt.AlignHCenter)
        el.addStretch(1)
        self.pages.addWidget(self.empty_page)
        state.sig_progress.connect(self._on_progress)
        state.sig_busy.connect(self._on_busy)
        state.sig_study_loaded.connect(self._on_loaded_base)
        state.sig_analysis.connect(self._on_analysis_base)
        if hasattr(state, "sig_stale"):
            state.sig_stale.connect(self._on_stale)
        state.runner.sig_cancelled.connect(self._on_stopped)
        state.runner.sig_failed.connect(lambda name, msg: self._on_stopped(name, "failed"))

    def __getattr__(self, name):
        # Only reached when normal lookup fails: a content attribute not built yet.
        if name in type(self).content_names and not self._built:
            self.ensure_content()
            return object.__getattribute__(self, name)
        raise AttributeError(f"{type(self).__name__!r} object has no attribute {name!r}")

    def showEvent(self, event):  # noqa: N802 - Qt's name
        self.ensure_content()
        super().showEvent(event)

    def ensure_content(self):
        """Build the plots once and draw in them what the state already holds."""
        if self._built:
            return
        self._built = True
        self._set_content(self._build_content())
        if self.state.prepared is not None:
            self._fill_content()

    def _build_content(self):  # pragma: no cover - overridden
        """The plots' widget (attributes named in ``content_names``)."""
        raise NotImplementedError

    def _fill_content(self):  # pragma: no cover - overridden
        """Draw the loaded study's state in the content just built."""

    # ------------------------------------------------------------- control
    def run(self):  # pragma: no cover - overridden
        raise NotImplementedError

    def cancel(self):
        """Stop this analysis only (the toolbar's Cancel stops everything)."""
        self.state.runner.cancel(self.task_name)

    def is_running(self):
        return self.state.runner.is_running(self.task_name)

    def _started(self):
        self.progress.setValue(0)
        self.progress.setFormat("starting…")
        self._sync_buttons()

    def _sync_buttons(self):
        running = self.is_running()
        self.btn_run.setEnabled(self.state.prepared is not None and not running)
        self.btn_start.setEnabled(self.btn_run.isEnabled())
        self.btn_cancel.setEnabled(running)
        self._show_page()

    #: What the empty page says: before a study, and before the analysis has run.
    empty_messages = ("Open a study first.", "Press Run.")

    def _result(self):  # pragma: no cover - overridden
        return None

    def _set_content(self, widget):
        """The analysis' plots, shown once it has results."""
        self.pages.addWidget(widget)
        self.content_page = widget
        self._show_page()

    def _show_page(self):
        """The plots when there are results, else what to do (and the Run button)."""
        has = self._result() is not None
        if not has:
            loaded = self.state.prepared is not None
            text = self.empty_messages[1] if loaded else self.empty_messages[0]
            if loaded and self.is_running():
                text = "Running… the results appear here when it is done."
            self.empty_text.setText(text)
            self.btn_start.setVisible(loaded)
        # Results without built plots: hidden, drawn by ensure_content when shown.
        self.pages.setCurrentWidget(self.content_page if has and self._built
                                    else self.empty_page)

    def showing_results(self):
        """Whether the plots are shown (False: the page saying what to do, also while the
        plots are not built)."""
        return self._built and self.pages.currentWidget() is self.content_page

    # ----------------------------------------------------------- reactions
    def _on_progress(self, name, fraction, message):
        if name != self.task_name:
            return
        self.progress.setValue(int(round(1000 * fraction)))
        self.progress.setFormat(f"%p%  {message}" if message else "%p%")

    def _on_busy(self, busy):
        self._sync_buttons()

    def _on_stopped(self, name, why="cancelled"):
        if name == self.task_name:
            self.progress.setValue(0)
            self.progress.setFormat(why)
            self._sync_buttons()

    def _on_stale(self, name):
        if name != self.task_name:
            return
        why = getattr(self.state, "stale", {}).get(name)
        self.stale_label.setText(f"Stale: these results were {why}." if why else "")
        self.stale_label.setVisible(bool(why))

    def _on_loaded_base(self):
        self.stale_label.hide()
        self.progress.setValue(0)
        self.progress.setFormat("idle")
        self._sync_buttons()
        self.on_loaded()

    def _on_analysis_base(self, name):
        if name == self.task_name:
            self.progress.setValue(1000)
            self.progress.setFormat("done")
            self._sync_buttons()
            self.redraw()

    def on_loaded(self):  # pragma: no cover - overridden
        pass

    def redraw(self):  # pragma: no cover - overridden
        pass


class SensitivityPanel(_AnalysisPanel):
    """Corridors of the knee kinematics over perturbed stiffness matrices (METHOD Section 7)."""

    task_name = SENSITIVITY
    content_names = frozenset({
        "plots_widget", "plots", "items", "legend", "coef", "scaled", "hist", "hist_bars",
        "hist_nominal", "table", "note", "content_page", "_cursor"})
    #: Whether the state's time cursor has moved (the cursor lines are shown from then on).
    _time_shown = False
    empty_messages = (
        "Open a study first.",
        "Not run yet. The sensitivity analysis solves the elastic model again with many "
        "perturbed stiffness matrices (Runs, Seed and Spread above) and shows the "
        "corridors of the knee kinematics. Press Run.")

    def _result(self):
        return self.state.sensitivity

    def __init__(self, state, parent=None):
        super().__init__(state, parent)
        defaults = SensitivitySettings()
        self.runs = QSpinBox()
        self.runs.setRange(2, 100_000)
        self.runs.setValue(defaults.runs)
        self.runs.setToolTip("Stiffness matrices kept (R2016: 511)")
        self.seed = QSpinBox()
        self.seed.setRange(0, 2**31 - 1)
        self.seed.setValue(defaults.seed)
        self.seed.setToolTip("Seed of the Latin hypercube design (same seed, same matrices)")
        self.spread = QDoubleSpinBox()
        self.spread.setRange(0.01, 10_000.0)
        self.spread.setDecimals(2)
        self.spread.setValue(defaults.spread)
        self.spread.setSuffix(" × |S_ij|")
        self.spread.setToolTip("Standard deviation of each coefficient, as a multiple of its "
                               "nominal absolute value")
        self._zero_spread = defaults.zero_spread
        self.spread_note = QLabel(
            f"Spread: default {defaults.spread:g}, the project's reading of R2016's "
            f"\"5000% of the initial value\" as a standard deviation of {defaults.spread:g} × "
            f"|nominal|. A coefficient whose nominal value is 0 (the assumed AP-PD term) gets "
            f"sd = spread × {defaults.zero_spread:g} × √(S_ii S_jj). Diagonal terms are "
            f"truncated to positive values; non-SPD matrices are discarded and the first N in "
            f"sampling order are kept (so the kept set is no longer a Latin hypercube); each "
            f"is scaled by trace (R2016 Eq 7).")
        self.spread_note.setWordWrap(True)
        self.spread_note.setStyleSheet("color: #444; font-size: 9pt;")

        controls = QHBoxLayout()
        form = QFormLayout()
        form.addRow("Runs", self.runs)
        form2 = QFormLayout()
        form2.addRow("Seed", self.seed)
        form3 = QFormLayout()
        form3.addRow("Spread (sd)", self.spread)
        for f in (form, form2, form3):
            controls.addLayout(f)
        controls.addWidget(self.btn_run)
        controls.addWidget(self.btn_cancel)
        controls.addWidget(self.progress, 1)

        lay = QVBoxLayout(self)
        lay.addLayout(controls)
        lay.addWidget(self.spread_note)
        lay.addWidget(self.status)
        lay.addWidget(self.stale_label)
        lay.addWidget(self.pages, 1)
        state.sig_time.connect(self._on_time)
        state.sig_settings_changed.connect(self._on_setting)
        if state.prepared is not None:
            self.on_loaded()
            self._sync_buttons()

    def _build_content(self):
        """The corridor plots, the histogram and the max sd table."""
        # Corridors: one small plot per DoF, linked in time.
        self.plots_widget = pg.GraphicsLayoutWidget()
        self.plots_widget.setBackground("w")
        self.plots, self.items = [], []
        for k in range(len(DOF_NAMES)):
            p = self.plots_widget.addPlot(row=k // 3, col=k % 3)
            _style(p, bottom="time (s)" if k >= 3 else None)
            if k:
                p.setXLink(self.plots[0])
            self.plots.append(p)
            self.items.append(self._corridor_items(p))
        self._set_titles()
        r, g, b = MEAN_COLOUR
        self.legend = QLabel(
            f"<span style='color:rgb({r},{g},{b});'><b>——</b></span> mean over the runs "
            f"&nbsp;&nbsp; <b>- - -</b> nominal S &nbsp;&nbsp; "
            f"<span style='background:rgba({r},{g},{b},0.55);'>&nbsp;&nbsp;&nbsp;&nbsp;</span>"
            f" ±1 sd &nbsp;&nbsp; "
            f"<span style='background:rgba({r},{g},{b},0.25);'>&nbsp;&nbsp;&nbsp;&nbsp;</span>"
            f" ±1.96 sd")

        # Histogram of a sampled coefficient.
        self.coef = QComboBox()
        self.coef.addItems(COEFFICIENT_NAMES)
        self.coef.setToolTip("Coefficient of the reduced 5×5 stiffness matrix")
        self.scaled = QCheckBox("after trace scaling")
        self.scaled.setToolTip("Show the coefficient in the trace-scaled matrices the "
                               "solver used (R2016 Eq 7) instead of the sampled value")
        self.hist = pg.PlotWidget()
        self.hist.setBackground("w")
        _style(self.hist.getPlotItem(), left="matrices")
        self.hist_bars = pg.BarGraphItem(x0=[], x1=[], height=[], brush=(31, 119, 180, 150),
                                         pen=pg.mkPen(31, 119, 180))
        self.hist.addItem(self.hist_bars)
        self.hist_nominal = pg.InfiniteLine(angle=90, pen=pg.mkPen(CURSOR_COLOUR, width=2,
                                                                   style=Qt.DashLine))
        self.hist.addItem(self.hist_nominal)
        self.hist_nominal.setVisible(False)
        self.coef.currentIndexChanged.connect(self._draw_histogram)
        self.scaled.toggled.connect(self._draw_histogram)

        hist_box = QWidget()
        hl = QVBoxLayout(hist_box)
        hl.setContentsMargins(0, 0, 0, 0)
        row = QHBoxLayout()
        row.addWidget(QLabel("Sampled coefficient"))
        row.addWidget(self.coef)
        row.addWidget(self.scaled)
        row.addStretch(1)
        hl.addLayout(row)
        hl.addWidget(self.hist, 1)

        # Largest sd over time, per DoF.
        self.table = QTableWidget(len(DOF_NAMES), 2)
        self.table.setHorizontalHeaderLabels(["max sd", "R2016"])
        self.table.setVerticalHeaderLabels(list(DOF_NAMES))
        self.table.horizontalHeader().setSectionResizeMode(QHeaderView.Stretch)
        self.table.verticalHeader().setSectionResizeMode(QHeaderView.ResizeToContents)
        self.table.setEditTriggers(QTableWidget.NoEditTriggers)
        self.table.setMinimumWidth(190)
        for r, text in enumerate(R2016_MAX_SD):
            item = QTableWidgetItem(text)
            item.setForeground(pg.mkColor(90, 90, 90))
            self.table.setItem(r, 1, item)
        self.table.setMaximumHeight(self.table.verticalHeader().length()
                                    + self.table.horizontalHeader().height() + 6)
        self.note = QLabel(R2016_NOTE)
        self.note.setWordWrap(True)
        self.note.setStyleSheet("color: #444; font-size: 9pt;")
        table_box = QWidget()
        tl = QVBoxLayout(table_box)
        tl.setContentsMargins(0, 0, 0, 0)
        tl.addWidget(self.table, 1)
        tl.addWidget(self.note)

        bottom = QSplitter(Qt.Horizontal)
        bottom.addWidget(hist_box)
        bottom.addWidget(table_box)
        bottom.setSizes([600, 220])
        top = QWidget()
        tl2 = QVBoxLayout(top)
        tl2.setContentsMargins(0, 0, 0, 0)
        tl2.addWidget(self.legend)
        tl2.addWidget(self.plots_widget, 1)
        split = QSplitter(Qt.Vertical)
        split.addWidget(top)
        split.addWidget(bottom)
        split.setSizes([620, 260])

        self._cursor = []
        for p in self.plots:
            line = pg.InfiniteLine(angle=90, pen=pg.mkPen(CURSOR_COLOUR, width=1))
            line.setVisible(False)
            p.addItem(line, ignoreBounds=True)
            self._cursor.append(line)
        return split

    def _fill_content(self):
        self.clear()
        if self._time_shown:
            self._on_time(self.state.time_index)
        self.redraw()

    @staticmethod
    def _corridor_items(plot):
        """Curves and fills of one DoF: 1.96 sd band, 1 sd band, mean, nominal."""
        r, g, b = MEAN_COLOUR
        edge = pg.mkPen(r, g, b, 60)
        lo2, hi2 = pg.PlotCurveItem(pen=edge), pg.PlotCurveItem(pen=edge)
        lo1, hi1 = pg.PlotCurveItem(pen=edge), pg.PlotCurveItem(pen=edge)
        band2 = pg.FillBetweenItem(lo2, hi2, brush=(r, g, b, 50))
        band1 = pg.FillBetweenItem(lo1, hi1, brush=(r, g, b, 110))
        for it in (band2, band1, lo2, hi2, lo1, hi1):
            plot.addItem(it)
        mean = plot.plot(pen=pg.mkPen(MEAN_COLOUR, width=2), connect="finite")
        nominal = plot.plot(pen=pg.mkPen(NOMINAL_COLOUR, width=1.5, style=Qt.DashLine),
                            connect="finite")
        return dict(lo2=lo2, hi2=hi2, lo1=lo1, hi1=hi1, band1=band1, band2=band2,
                    mean=mean, nominal=nominal)

    def _set_titles(self):
        flex = self.state.flexion_positive
        for k, (name, unit) in enumerate(zip(DOF_NAMES, DOF_UNITS)):
            label = f"{name} ({unit})"
            if k == 0:
                label += ", flexion +" if flex else ", extension +"
            self.plots[k].setTitle(label, color="#202020", size="9pt")

    # ------------------------------------------------------------- control
    def run(self):
        s = self.state
        if s.prepared is None:
            return
        s.settings["sensitivity"]["spread"] = float(self.spread.value())
        s.run_sensitivity(runs=self.runs.value(), seed=self.seed.value())
        n = self.runs.value()
        cand = s.settings["sensitivity"]["candidates"]
        self.status.setText(f"Sampling {cand:,} Latin hypercube candidates, then solving "
                            f"{n} runs × {len(s.prepared.time_solve)} frames…")
        self._started()

    # ----------------------------------------------------------- reactions
    def on_loaded(self):
        cfg = self.state.settings["sensitivity"]
        self.runs.setValue(int(cfg["runs"]))
        self.seed.setValue(int(cfg["seed"]))
        self.spread.setValue(float(cfg["spread"]))
        self.status.setText(
            f"{cfg['runs']} runs over {cfg['candidates']:,} candidates by default. Press Run "
            f"to perturb the elastic model's stiffness matrix.")
        self.clear()

    def clear(self):
        if not self._built:
            return
        for items in self.items:
            for key in ("lo2", "hi2", "lo1", "hi1", "mean", "nominal"):
                items[key].setData([], [])
        self.hist_bars.setOpts(x0=[], x1=[], height=[])
        self.hist_nominal.setVisible(False)
        for r in range(self.table.rowCount()):
            self.table.setItem(r, 0, QTableWidgetItem("–"))

    def _on_setting(self, what):
        if what == "display" and self._built:
            self._set_titles()
            self.redraw()

    def _on_time(self, index):
        self._time_shown = True
        p = self.state.prepared
        if p is None or not len(p.time_compare) or not self._built:
            return
        t = p.time_compare[min(index, len(p.time_compare) - 1)]
        for line in self._cursor:
            line.setPos(t)
            line.setVisible(True)

    def redraw(self):
        res = self.state.sensitivity
        # Not built: ensure_content draws the result when the panel is first shown.
        if res is None or self.state.prepared is None or not self._built:
            return
        t = np.asarray(self.state.prepared.time_solve, float)
        s = self.state
        mean = s.display_U(res.mean)
        nominal = s.display_U(res.U_nominal)
        bands = {}
        for k, key in ((1.0, "1"), (1.96, "2")):
            lo, hi = res.corridor(k)
            lo, hi = s.display_U(lo), s.display_U(hi)
            bands[key] = np.minimum(lo, hi), np.maximum(lo, hi)
        ok = np.all(np.isfinite(res.sd), axis=1) & np.all(np.isfinite(res.mean), axis=1)
        for d, items in enumerate(self.items):
            for key in ("1", "2"):
                lo, hi = bands[key]
                # Fills are drawn over the frames where every run gives a value.
                items[f"lo{key}"].setData(t[ok], lo[ok, d])
                items[f"hi{key}"].setData(t[ok], hi[ok, d])
            items["mean"].setData(t, mean[:, d])
            items["nominal"].setData(t, nominal[:, d])
        for r, (name, unit) in enumerate(zip(DOF_NAMES, DOF_UNITS)):
            v = res.max_sd()[name]
            self.table.setItem(r, 0, QTableWidgetItem(f"{v:.2f} {unit}"))
        smp = res.sample
        self.status.setText(
            f"{len(smp.coefficients)} stiffness matrices kept from the first "
            f"{smp.candidates_examined:,} of {res.settings.candidates:,} Latin hypercube "
            f"candidates ({100 * smp.spd_fraction:.0f}% positive definite; the kept set is no "
            f"longer a Latin hypercube); spread {res.settings.spread:g}, seed "
            f"{res.settings.seed}; {100 * res.converged_share:.1f}% of run-frames converged.")
        self._draw_histogram()

    def _draw_histogram(self):
        res = self.state.sensitivity
        if res is None:
            return
        k = self.coef.currentIndex()
        i, j = COEFFICIENTS[k]
        if self.scaled.isChecked():
            values = res.sample.matrices[:, i, j]
        else:
            values = res.sample.coefficients[:, k]
        values = values[np.isfinite(values)]
        if not values.size:
            return
        counts, edges = np.histogram(values, bins=max(5, min(40, int(np.sqrt(values.size)))))
        self.hist_bars.setOpts(x0=edges[:-1], x1=edges[1:], height=counts)
        nominal = self.state.stiffness().values[i, j]
        self.hist_nominal.setPos(nominal)
        self.hist_nominal.setVisible(True)
        which = "trace-scaled" if self.scaled.isChecked() else "sampled"
        self.hist.getPlotItem().setTitle(
            f"{COEFFICIENT_NAMES[k]}, {which} ({values.size}): sd {res.sample.sd[k]:.3g}, "
            f"nominal {nominal:.4g} (dashed)", color="#202020", size="9pt")
        self.hist.getPlotItem().autoRange()


class SweepPanel(_AnalysisPanel):
    """Residual, energy and agreement of the elastic knee against w (log axis)."""

    task_name = SWEEP
    content_names = frozenset({
        "plots_widget", "plots", "lines", "curve_rms", "curve_energy", "curve_marker",
        "curve_rmse", "no_reference", "auto_lines", "auto_points", "_auto_curves",
        "auto_legend", "content_page"})
    empty_messages = (
        "Open a study first.",
        "Not run yet. The w sweep solves the elastic model for each value of w in the "
        "range above and shows the marker residual, the energy and the agreement against "
        "w. Press Run.")

    def _result(self):
        return self.state.sweep

    def __init__(self, state, parent=None):
        super().__init__(state, parent)
        self.lo = QLineEdit("1e-11")
        self.hi = QLineEdit("1e-05")
        for edit in (self.lo, self.hi):
            v = QDoubleValidator(0.0, 1e6, 20, edit)
            v.setNotation(QDoubleValidator.ScientificNotation)
            edit.setValidator(v)
            edit.setMinimumWidth(number_field_width(edit))
            edit.setMaximumWidth(number_field_width(edit) + 30)
        self.n = QSpinBox()
        self.n.setRange(2, 200)
        self.n.setValue(13)
        controls = QHBoxLayout()
        for text, w in (("w from", self.lo), ("to", self.hi), ("values", self.n)):
            controls.addWidget(QLabel(text))
            controls.addWidget(w)
        controls.addWidget(self.btn_run)
        controls.addWidget(self.btn_cancel)
        controls.addWidget(self.progress, 1)

        self.help = QLabel("Click a plot (or drag the red line) to set the study's w; the "
                           "elastic model is then solved again with it.")
        self.help.setStyleSheet("color: #444; font-size: 9pt;")
        self.help.setWordWrap(True)

        lay = QVBoxLayout(self)
        lay.addLayout(controls)
        lay.addWidget(self.help)
        lay.addWidget(self.status)
        lay.addWidget(self.stale_label)
        lay.addWidget(self.pages, 1)
        state.sig_settings_changed.connect(self._on_setting)
        state.sig_auto_w.connect(self._show_auto)
        if state.prepared is not None:
            self.on_loaded()
            self._sync_buttons()

    def _build_content(self):
        """The four plots against w, with the study's w and the automatic w."""
        self.plots_widget = pg.GraphicsLayoutWidget()
        self.plots_widget.setBackground("w")
        specs = [("Marker RMS residual", "mm", False),
                 ("Objective terms, summed over the frames", "m²", True),
                 ("RMSE, angles", "deg", False), ("RMSE, displacements", "mm", False)]
        self.plots, self.lines = [], []
        for k, (title, unit, logy) in enumerate(specs):
            p = self.plots_widget.addPlot(row=k // 2, col=k % 2)
            _style(p, title=title, left=unit or None, bottom="w")
            p.setLogMode(x=True, y=logy)
            p.getAxis("bottom").enableAutoSIPrefix(False)
            p.getAxis("left").enableAutoSIPrefix(not logy)
            if k:
                p.setXLink(self.plots[0])
            line = pg.InfiniteLine(angle=90, movable=True,
                                   pen=pg.mkPen(CURSOR_COLOUR, width=2),
                                   hoverPen=pg.mkPen(CURSOR_COLOUR, width=4))
            line.setVisible(False)
            line.sigPositionChangeFinished.connect(self._on_line_moved)
            line.sigDragged.connect(self._on_line_dragged)
            p.addItem(line, ignoreBounds=True)
            self.plots.append(p)
            self.lines.append(line)
        sym = dict(symbol="o", symbolSize=5)
        self.curve_rms = self.plots[0].plot(pen=pg.mkPen(MEAN_COLOUR, width=2),
                                            symbolBrush=MEAN_COLOUR, **sym)
        self.plots[1].addLegend(offset=(-10, -10), labelTextColor="#202020")
        self.curve_energy = self.plots[1].plot(pen=pg.mkPen(MEAN_COLOUR, width=2),
                                               symbolBrush=MEAN_COLOUR,
                                               name="energy ½ w (U−U0)ᵀ S (U−U0)", **sym)
        self.curve_marker = self.plots[1].plot(pen=pg.mkPen(MARKER_TERM_COLOUR, width=2),
                                               symbolBrush=MARKER_TERM_COLOUR,
                                               symbolPen=MARKER_TERM_COLOUR,
                                               name="marker term ½ Σ |r − a·X|²", **sym)
        self.curve_rmse = {}
        for k, name in enumerate(DOF_NAMES):
            c = DOF_COLOURS[k]
            self.curve_rmse[name] = self.plots[2 + k // 3].plot(
                pen=pg.mkPen(c, width=2), symbolBrush=c, symbolPen=c, name=name,
                connect="finite", **sym)
        for row in (0, 1):
            keys = " ".join(
                f"<span style='color:rgb{DOF_COLOURS[k]};'>■ {DOF_NAMES[k]}</span>"
                for k in range(3 * row, 3 * row + 3))
            self.plots[2 + row].setTitle(f"RMSE vs reference: {keys}", color="#202020",
                                         size="9pt")
        self.no_reference = pg.TextItem("no reference in this study", color="#888",
                                        anchor=(0.5, 0.5))
        self.plots[2].addItem(self.no_reference, ignoreBounds=True)
        self.no_reference.setVisible(False)
        self.plots_widget.scene().sigMouseClicked.connect(self._on_click)
        self._build_auto_marks()
        return self.plots_widget

    def _fill_content(self):
        self._show_w()
        self._show_auto()
        self.redraw()

    def _build_auto_marks(self):
        """The automatic w: a dashed vertical line with its value in every plot, a star on
        every curve at that w, and a legend entry in the residual plot."""
        pen = pg.mkPen(AUTO_COLOUR, width=1.5, style=Qt.DashLine)
        self.auto_lines = []
        for p in self.plots:
            line = pg.InfiniteLine(angle=90, movable=False, pen=pen, label="auto",
                                   labelOpts={"position": 0.92, "color": AUTO_COLOUR,
                                              "anchors": [(0, 0.5), (0, 0.5)]})
            line.setVisible(False)
            p.addItem(line, ignoreBounds=True)
            self.auto_lines.append(line)
        star = dict(pen=None, symbol="star", symbolSize=16, symbolBrush=AUTO_COLOUR,
                    symbolPen=pg.mkPen(255, 255, 255))
        curves = {"rms": (0, self.curve_rms), "energy": (1, self.curve_energy),
                  "marker": (1, self.curve_marker)}
        curves.update({name: (2 + k // 3, c) for k, (name, c) in
                       enumerate(self.curve_rmse.items())})
        self._auto_curves = {}
        self.auto_points = {}
        legend = self.plots[0].addLegend(offset=(-10, 10), labelTextColor="#202020")
        self.auto_legend = legend
        for name, (k, curve) in curves.items():
            point = pg.PlotDataItem(**star)
            self.plots[k].addItem(point)
            self._auto_curves[name] = curve
            self.auto_points[name] = point
        legend.addItem(self.auto_points["rms"], "auto w (marker term = energy)")

    # ------------------------------------------------------------- control
    def values(self):
        """(lo, hi, n) as typed (ValueError on unreadable text)."""
        return float(self.lo.text()), float(self.hi.text()), int(self.n.value())

    def run(self):
        s = self.state
        if s.prepared is None:
            return
        try:
            lo, hi, n = self.values()
            if not (0 < lo < hi):
                raise ValueError
        except ValueError:
            s.sig_message.emit("warning", "w sweep: expected 0 < from < to")
            return
        s.run_sweep(lo, hi, n)
        self.status.setText(f"Solving the elastic model for {n} values of w from {lo:g} to "
                            f"{hi:g} ({n} × {len(s.prepared.time_solve)} problems)…")
        self._started()

    def set_w_at(self, x_log):
        """Set the study's w from a position on the log axis (3 significant digits)."""
        w = float(f"{10.0 ** float(x_log):.3g}")
        if np.isfinite(w) and w > 0 and self.state.study is not None:
            self.state.set_w(w)

    # ----------------------------------------------------------- reactions
    def on_loaded(self):
        cfg = self.state.settings["w_sweep"]
        self.lo.setText(f"{float(cfg['lo']):g}")
        self.hi.setText(f"{float(cfg['hi']):g}")
        self.n.setValue(int(cfg["n"]))
        self.status.setText("Press Run to solve the elastic model over the range of w.")
        if self._built:
            for c in [self.curve_rms, self.curve_energy, self.curve_marker,
                      *self.curve_rmse.values()]:
                c.setData([], [])
            self.no_reference.setVisible(False)
        self._show_w()
        self._show_auto()

    def _on_setting(self, what):
        if what in ("elastic.w", "stiffness"):
            self._show_w()

    def _show_w(self):
        s = self.state
        w = s.settings["elastic"]["w"] if s.study is not None else 0.0
        for line in self.lines if self._built else ():
            if w > 0:
                line.blockSignals(True)
                line.setPos(np.log10(w))
                line.blockSignals(False)
            line.setVisible(w > 0)
        self._describe_w()

    def _on_line_dragged(self, line):
        for other in self.lines:
            if other is not line:
                other.blockSignals(True)
                other.setPos(line.value())
                other.blockSignals(False)

    def _on_line_moved(self, line):
        self.set_w_at(line.value())

    def _on_click(self, ev):
        if ev.button() != Qt.LeftButton or ev.double() or self.state.sweep is None:
            return
        pos = ev.scenePos()
        for p in self.plots:
            if p.vb.sceneBoundingRect().contains(pos):
                self.set_w_at(p.vb.mapSceneToView(pos).x())
                ev.accept()
                return

    def redraw(self):
        res = self.state.sweep
        if res is None:
            return
        if not self._built:  # ensure_content draws it when the panel is first shown
            self._describe_w()
            return
        w = np.asarray(res.w, float)
        self.curve_rms.setData(w, res.rms_mm)
        if res.marker_term is not None:
            energy = np.where(res.energy_term > 0, res.energy_term, np.nan)
            marker = np.where(res.marker_term > 0, res.marker_term, np.nan)
            self.curve_marker.setData(w, marker, connect="finite")
        else:  # a sweep without the sums: the mean energy alone
            energy = np.where(res.energy > 0, res.energy, np.nan)
            self.curve_marker.setData([], [])
        self.curve_energy.setData(w, energy, connect="finite")
        has_ref = res.agreement is not None
        for name, curve in self.curve_rmse.items():
            curve.setData(w, res.rmse(name) if has_ref else np.full(len(w), np.nan))
        self.no_reference.setVisible(not has_ref)
        if not has_ref:
            self.no_reference.setPos(np.log10(np.sqrt(w[0] * w[-1])), 0.5)
        for p in self.plots:
            p.enableAutoRange()
        self._show_auto()
        self._describe_w()

    def _show_auto(self):
        """Place the automatic w's marks (hidden until it is known)."""
        a = self.state.auto_w if self.state.study is not None else None
        known = a is not None and a.w > 0
        text = f"auto {a.w:.1e}" + ("" if a.met else "*") if known else "auto"
        if not self._built:  # placed by ensure_content
            self._describe_w()
            return
        for line in self.auto_lines:
            line.setVisible(known)
            if known:
                line.setPos(np.log10(a.w))
                line.label.setFormat(text)
        res = self.state.sweep
        inside = known and res is not None and len(res.w) > 1 and \
            res.w[0] <= a.w <= res.w[-1]
        for name, point in self.auto_points.items():
            x, y = self._auto_curves[name].getData()
            if not inside or x is None or len(x) < 2:
                point.setData([], [])
                continue
            # The curves hold log10 of w (x) and, on the log plot, log10 of y as drawn.
            yw = np.interp(np.log10(a.w), np.asarray(x), np.asarray(y))
            if not np.isfinite(yw):
                point.setData([], [])
                continue
            logy = self._auto_curves[name].opts.get("logMode", [False, False])[1]
            point.setData([a.w], [10.0 ** yw if logy else yw])
        self.auto_legend.setVisible(known)
        self._describe_w()

    def _describe_w(self):
        s, res = self.state, self.state.sweep
        if res is None or s.study is None:
            return
        w = s.settings["elastic"]["w"]
        k = int(np.argmin(np.abs(np.log10(res.w) - np.log10(max(w, 1e-300)))))
        text = (f"{len(res.w)} values of w; converged frames {100 * res.converged_share.min():.0f}"
                f"–{100 * res.converged_share.max():.0f}%. Study's w = {w:.3g}; nearest swept "
                f"w = {res.w[k]:.3g}: RMS residual {res.rms_mm[k]:.2f} mm, mean energy "
                f"{res.energy[k]:.3g}")
        if res.agreement is not None:
            text += ", RMSE " + ", ".join(
                f"{n} {res.rmse(n)[k]:.2f}" for n in DOF_NAMES)
        a = s.auto_w
        if a is not None:
            text += (f". Automatic w = {a.w:.3g}" + (" (marker term = energy)" if a.met else
                     f" (no w meets the rule: the largest E/M, {a.ratio:.3g})"))
        self.status.setText(text + ".")
