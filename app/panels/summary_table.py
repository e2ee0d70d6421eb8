"""The models x DoFs summary: RMSE and bias of every chosen model for every DoF.

One row per model, two columns per DoF (RMSE, bias), for comparing the models at a
glance. The numbers are the ones the Bland-Altman grid shows, taken from the same
place: each run's agreement (``state.runs[code].agreement``, scored by the solver on
the state's basis), with the bias in the display convention (EF negated when flexion is
shown positive); nothing is recomputed here. DoFs a model imposes are greyed and marked
"imposed"; the lowest RMSE of each DoF among the models that estimate it is bold.
"""

from __future__ import annotations

import numpy as np
from PySide6.QtCore import Qt
from PySide6.QtGui import QBrush, QColor, QFont
from PySide6.QtWidgets import (
    QAbstractItemView,
    QHeaderView,
    QLabel,
    QTableWidget,
    QTableWidgetItem,
    QVBoxLayout,
    QWidget,
)

from solver.kinematics import DOF_UNITS

from ..colours import MODEL_COLOURS
from ..state import MODEL_SHORT
from .bland_altman import format_statistic as _fmt  # the grid's numbers, the same text

IMPOSED_FG = QColor("#8a8a8a")
IMPOSED_BG = QColor("#e4e4e4")
#: Text of a model whose results are stale (they no longer match the settings).
STALE_FG = QColor("#b0b0b0")
#: The two statistics per DoF, in column order: (key, header).
STATS = (("rmse", "RMSE"), ("bias", "bias"))


class SummaryTable(QWidget):
    """RMSE and bias per model (rows) and DoF (column pairs), linked to the study state.

    Parameters
    ----------
    state : app.state.StudyState
    parent : QWidget, optional
    """

    def __init__(self, state, parent=None):
        super().__init__(parent)
        self.state = state
        self.codes: list[str] = []
        #: (code, dof) -> {"rmse", "bias", "status"} shown, or missing when no value.
        self._values: dict[tuple[str, str], dict] = {}
        self.title = QLabel()
        self.title.setObjectName("summary_title")
        self.title.setWordWrap(True)
        f = self.title.font()
        f.setBold(True)
        self.title.setFont(f)
        self.note = QLabel("Bias = mean of estimate − comparison; RMSE of the same "
                           "differences; on the frames the Bland-Altman grid uses. Grey: "
                           "a DoF the model imposes (not estimated). Bold: the lowest RMSE "
                           "of the DoF among the models that estimate it.")
        self.note.setWordWrap(True)
        self.note.setStyleSheet("color: #555; font-size: 9pt;")
        names = state.dof_names()
        self.table = QTableWidget(0, 2 * len(names))
        self.table.setObjectName("summary_table")
        headers = []
        for dof, unit in zip(names, DOF_UNITS):
            headers += [f"{dof} {label}\n({unit})" for _, label in STATS]
        self.table.setHorizontalHeaderLabels(headers)
        self.table.setEditTriggers(QAbstractItemView.NoEditTriggers)
        self.table.setSelectionMode(QAbstractItemView.ContiguousSelection)
        hh = self.table.horizontalHeader()
        hh.setSectionResizeMode(QHeaderView.Stretch)
        hh.setMinimumSectionSize(56)
        self.table.verticalHeader().setSectionResizeMode(QHeaderView.ResizeToContents)
        lay = QVBoxLayout(self)
        lay.setContentsMargins(4, 4, 4, 4)
        lay.addWidget(self.title)
        lay.addWidget(self.table)
        lay.addWidget(self.note)
        lay.addStretch(1)
        s = state
        s.sig_study_loaded.connect(self.rebuild)
        s.sig_result.connect(self.update_model)
        s.sig_results_cleared.connect(self.refresh)
        s.sig_settings_changed.connect(self._on_settings)
        if hasattr(s, "sig_stale"):
            s.sig_stale.connect(self.update_model)
        self.rebuild()

    # ------------------------------------------------------------------ build
    def rebuild(self):
        """One row per chosen model (study loaded, models changed)."""
        s = self.state
        self.codes = s.models() if s.prepared is not None else []
        self.table.setRowCount(len(self.codes))
        for r, code in enumerate(self.codes):
            head = QTableWidgetItem(MODEL_SHORT.get(code, code))
            head.setForeground(QBrush(QColor(MODEL_COLOURS.get(code, "#000"))))
            f = head.font()
            f.setBold(True)
            head.setFont(f)
            self.table.setVerticalHeaderItem(r, head)
        self.refresh()
        self._fit_height()

    def _fit_height(self):
        """As tall as its rows: the note follows the table, no empty grid below."""
        t = self.table
        t.resizeRowsToContents()
        h = t.horizontalHeader().sizeHint().height() + 2 * t.frameWidth() + 2
        h += sum(t.rowHeight(r) for r in range(t.rowCount()))
        if t.horizontalScrollBar().isVisible():
            h += t.horizontalScrollBar().height()
        t.setFixedHeight(h)

    def refresh(self):
        """Every row again from the state (results cleared, display convention)."""
        self._set_title()
        self._values.clear()
        for code in self.codes:
            self._fill(code)
        self._mark_best()

    def _set_title(self):
        s = self.state
        if s.prepared is None:
            self.title.setText("Summary of the agreement: open a study")
            return
        flex = "flexion +" if s.flexion_positive else "extension +"
        self.title.setText(f"RMSE and bias of each model, compared with the "
                           f"{s.comparison_label()} (EF {flex}; deg and mm)")

    def _fill(self, code):
        """Put ``code``'s statistics in its row, as the Bland-Altman grid shows them."""
        s = self.state
        r = self.codes.index(code)
        run = s.runs.get(code)
        U_cmp, what = s.comparison()
        names = s.dof_names()
        for k in range(len(names)):
            self._values.pop((code, names[k]), None)
        if run is None or U_cmp is None or run.agreement is None:
            why = ("baseline (compared against)" if what == f"model:{code}" else
                   "waiting for the result" if run is None else "no comparison")
            for c in range(self.table.columnCount()):
                item = QTableWidgetItem("–")
                item.setToolTip(why)
                item.setTextAlignment(Qt.AlignCenter)
                self.table.setItem(r, c, item)
            return
        # Results that no longer match the settings: the row says so, its values faded.
        stale = getattr(s, "stale", {}).get(code)
        head = self.table.verticalHeaderItem(r)
        if head is not None:
            short = MODEL_SHORT.get(code, code)
            head.setText(f"{short} (stale)" if stale else short)
            head.setToolTip(f"stale: {stale}" if stale else "")
        # The grid's sign: the bias is shown in the display convention.
        sign = s.display_U(np.ones(len(names)))
        for k, dof in enumerate(names):
            a = run.agreement[dof]
            status = run.dof_status[k] if run.dof_status else "free"
            values = {"rmse": a.rmse, "bias": sign[k] * a.bias, "status": status}
            self._values[(code, dof)] = values
            for j, (key, label) in enumerate(STATS):
                item = QTableWidgetItem(_fmt(values[key]))
                item.setTextAlignment(Qt.AlignRight | Qt.AlignVCenter)
                tip = f"{MODEL_SHORT.get(code, code)}, {dof} {label}: {_fmt(values[key])} " \
                      f"{DOF_UNITS[k]}"
                if status == "imposed":
                    item.setForeground(QBrush(IMPOSED_FG))
                    item.setBackground(QBrush(IMPOSED_BG))
                    font = item.font()
                    font.setItalic(True)
                    item.setFont(font)
                    tip += " (imposed by the model: not estimated)"
                elif status == "penalised":
                    tip += " (penalised by the model)"
                if stale:
                    item.setForeground(QBrush(STALE_FG))
                    tip = f"STALE ({stale}): {tip}"
                item.setToolTip(tip)
                self.table.setItem(r, 2 * k + j, item)

    def _mark_best(self):
        """Bold the lowest RMSE of each DoF among the models that estimate it."""
        names = self.state.dof_names()
        for k, dof in enumerate(names):
            best, best_code = np.inf, None
            for code in self.codes:
                v = self._values.get((code, dof))
                if v is not None and v["status"] != "imposed" and np.isfinite(v["rmse"]) \
                        and v["rmse"] < best:
                    best, best_code = v["rmse"], code
            for code in self.codes:
                item = self.table.item(self.codes.index(code), 2 * k)
                if item is None:
                    continue
                font = QFont(item.font())
                font.setBold(code == best_code)
                item.setFont(font)

    # --------------------------------------------------------------- reactions
    def update_model(self, code):
        """A model's result arrived: its row, and the best RMSE marks."""
        if code not in self.codes:
            return
        self._set_title()
        self._fill(code)
        self._mark_best()

    def _on_settings(self, key):
        if key == "models" and self.state.models() != self.codes:
            self.rebuild()
        elif key == "display":
            self.refresh()

    # ------------------------------------------------------------ for tests
    def value(self, code, dof):
        """{"rmse", "bias", "status"} shown for (model, DoF), or None when empty."""
        v = self._values.get((code, dof))
        return None if v is None else dict(v)

    def text(self, code, dof, key):
        """The text of the (model, DoF) cell for ``key`` "rmse" or "bias"."""
        col = 2 * list(self.state.dof_names()).index(dof) + [k for k, _ in STATS].index(key)
        item = self.table.item(self.codes.index(code), col)
        return None if item is None else item.text()
