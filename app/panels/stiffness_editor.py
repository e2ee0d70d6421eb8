"""The stiffness matrix editor of the elastic model (METHOD Section 6).

A 6x6 table in U order (EF AA IER LM AP PD): editing a coefficient sets it and its
mirror through the state; each coefficient is coloured by its provenance
(published / assumed / user). The EF row and column are shown but the model never
uses them: only the reduced 5x5 block counts, and it must be positive definite,
which is shown live with its smallest eigenvalue. Presets, nearest SPD, import and
export (the preset JSON layout), undo and redo. The numbers come from
:mod:`solver.stiffness`; this panel only shows them.
"""

from __future__ import annotations

import json
import math
import os

import numpy as np
from PySide6.QtCore import Qt
from PySide6.QtGui import QBrush, QColor, QFont
from PySide6.QtWidgets import (
    QAbstractItemView,
    QFileDialog,
    QHBoxLayout,
    QHeaderView,
    QLabel,
    QPushButton,
    QSizePolicy,
    QTableWidget,
    QTableWidgetItem,
    QVBoxLayout,
    QWidget,
)

from solver.stiffness import ASSUMED, PUBLISHED, USER, StiffnessMatrix, StiffnessMatrixError

#: Cell colour of each provenance.
PROVENANCE_COLOURS = {PUBLISHED: "#dff0d8", ASSUMED: "#ffd98c", USER: "#cfe0ff"}
PROVENANCE_HELP = {
    PUBLISHED: "published (R2016)",
    ASSUMED: "assumed: not published in any source the project could reach; chosen so that "
             "the reduced 5x5 matrix is positive definite",
    USER: "entered or changed by the user",
}
UNUSED_TEXT = QColor("#8a8a8a")
OK_STYLE = "color: #1d6b1d; font-weight: bold;"
BAD_STYLE = "color: #b01c1c; font-weight: bold;"
FILE_FILTER = "Stiffness matrix (*.json);;All (*)"


class StiffnessFileError(ValueError):
    """A stiffness file that cannot be read; the message is for the user."""


def read_stiffness_file(path):
    """A :class:`StiffnessMatrix` from a file in the preset layout.

    Raises
    ------
    StiffnessFileError
        With a message naming the file and what is wrong with it.
    """
    from solver.files import read_json
    from solver.trials import TrialError

    name = os.path.basename(os.fspath(path))
    try:
        d = read_json(path, "file")
    except TrialError as err:
        raise StiffnessFileError(f"{name}: {err.problem}") from None
    order = d.get("dof_order") if isinstance(d, dict) else None
    if order is not None and list(order) != list(StiffnessEditor.DOFS):
        raise StiffnessFileError(f"{name}: DoF order {order} is not EF AA IER LM AP PD")
    if isinstance(d, dict) and not d.get("name"):
        d = {**d, "name": os.path.splitext(name)[0]}
    try:
        return StiffnessMatrix.from_dict(d, name)
    except StiffnessMatrixError as err:
        raise StiffnessFileError(str(err)) from None


def write_stiffness_file(path, S: StiffnessMatrix):
    """Write ``S`` in the preset layout (upper triangles of values and provenance)."""
    from solver.files import atomic_write_text

    d = {"dof_order": list(StiffnessEditor.DOFS), **S.to_dict()}
    atomic_write_text(path, json.dumps(d, indent=2) + "\n")


def format_value(v):
    return f"{v:.4g}"


class StiffnessEditor(QWidget):
    """Edit the elastic model's stiffness matrix S."""

    DOFS = ("EF", "AA", "IER", "LM", "AP", "PD")

    def __init__(self, state, parent=None):
        super().__init__(parent)
        self.state = state
        lay = QVBoxLayout(self)

        self.name_label = QLabel("")
        self.name_label.setWordWrap(True)
        lay.addWidget(self.name_label)

        self.table = QTableWidget(6, 6)
        self.table.setObjectName("stiffness_table")
        names = state.dof_names()
        self.table.setHorizontalHeaderLabels(list(names))
        self.table.setVerticalHeaderLabels(list(names))
        for k in range(6):
            for header in (self.table.horizontalHeaderItem(k), self.table.verticalHeaderItem(k)):
                if k == 0:
                    header.setText("EF ✕")
                    header.setForeground(QBrush(UNUSED_TEXT))
                    header.setToolTip("EF: not used by the elastic model (EF is not penalised)")
        hh = self.table.horizontalHeader()
        hh.setSectionResizeMode(QHeaderView.Stretch)
        hh.setMinimumSectionSize(56)
        self.table.verticalHeader().setSectionResizeMode(QHeaderView.Fixed)
        self.table.verticalHeader().setDefaultSectionSize(26)
        self.table.setSelectionMode(QAbstractItemView.SingleSelection)
        self.table.setEditTriggers(QAbstractItemView.DoubleClicked
                                   | QAbstractItemView.EditKeyPressed
                                   | QAbstractItemView.AnyKeyPressed)
        self.table.setVerticalScrollBarPolicy(Qt.ScrollBarAlwaysOff)
        self.table.setHorizontalScrollBarPolicy(Qt.ScrollBarAlwaysOff)
        self.table.setFixedHeight(self.table.horizontalHeader().sizeHint().height() + 6 * 26 + 4)
        self.table.setSizePolicy(QSizePolicy.Expanding, QSizePolicy.Fixed)
        self.table.itemChanged.connect(self._on_item_changed)
        lay.addWidget(self.table)

        legend = QHBoxLayout()
        for prov, colour in PROVENANCE_COLOURS.items():
            swatch = QLabel(prov)
            swatch.setObjectName(f"legend_{prov}")
            swatch.setStyleSheet(f"background: {colour}; border: 1px solid #999; "
                                 "padding: 1px 6px;")
            swatch.setToolTip(PROVENANCE_HELP[prov])
            legend.addWidget(swatch)
        unused = QLabel("EF ✕ grey: unused by the model")
        unused.setStyleSheet("color: #8a8a8a; padding: 1px 6px;")
        unused.setToolTip("Only the reduced 5x5 block (EF removed) enters the elastic model")
        legend.addWidget(unused)
        legend.addStretch(1)
        lay.addLayout(legend)

        self.spd_label = QLabel("")
        self.spd_label.setObjectName("spd_label")
        self.spd_label.setWordWrap(True)
        lay.addWidget(self.spd_label)
        self.reason_label = QLabel("")
        self.reason_label.setObjectName("reason_label")
        self.reason_label.setWordWrap(True)
        self.reason_label.setStyleSheet("color: #b01c1c;")
        lay.addWidget(self.reason_label)

        row = QHBoxLayout()
        self.nearest_button = QPushButton("Nearest SPD")
        self.nearest_button.setToolTip("Replace the reduced 5x5 block by the nearest positive "
                                       "definite matrix (eigenvalue clipping, Higham 1988)")
        self.nearest_button.clicked.connect(self.nearest_spd)
        self.preset_button = QPushButton("R2016 preset")
        self.preset_button.setToolTip("R2016's matrix at 45° of flexion, with its three "
                                      "assumed coefficients")
        self.preset_button.clicked.connect(self.load_r2016)
        self.undo_button = QPushButton("Undo")
        self.undo_button.setToolTip("Undo the last change of S, w or U0 (Ctrl+Z)")
        self.undo_button.clicked.connect(self.state.undo)
        self.redo_button = QPushButton("Redo")
        self.redo_button.setToolTip("Redo (Ctrl+Shift+Z)")
        self.redo_button.clicked.connect(self.state.redo)
        for b in (self.nearest_button, self.preset_button, self.undo_button, self.redo_button):
            row.addWidget(b)
        row.addStretch(1)
        lay.addLayout(row)
        row = QHBoxLayout()
        self.import_button = QPushButton("Import…")
        self.import_button.setToolTip("Read a matrix in the preset JSON layout (upper "
                                      "triangles of values and provenance)")
        self.import_button.clicked.connect(self._import_dialog)
        self.export_button = QPushButton("Export…")
        self.export_button.setToolTip("Write the matrix in the preset JSON layout")
        self.export_button.clicked.connect(self._export_dialog)
        row.addWidget(self.import_button)
        row.addWidget(self.export_button)
        row.addStretch(1)
        lay.addLayout(row)

        self.message = QLabel("")
        self.message.setObjectName("message_label")
        self.message.setWordWrap(True)
        lay.addWidget(self.message)
        note = QLabel("Units are not stated by R2016 (moments presumably N·mm per degree, "
                      "forces N per mm). Editing a coefficient sets its mirror too; double-"
                      "click or type to edit.")
        note.setWordWrap(True)
        note.setStyleSheet("color: #555;")
        lay.addWidget(note)
        lay.addStretch(1)

        state.sig_study_loaded.connect(self.refresh)
        state.sig_settings_changed.connect(self._on_setting)
        self.refresh()

    # --------------------------------------------------------------- display
    def matrix(self):
        """The state's matrix, or None before a study is loaded."""
        return self.state.stiffness() if self.state.study is not None else None

    def refresh(self):
        S = self.matrix()
        loaded = S is not None
        for w in (self.table, self.nearest_button, self.preset_button, self.undo_button,
                  self.redo_button, self.import_button, self.export_button):
            w.setEnabled(loaded)
        if not loaded:
            self.spd_label.setText("Open a study to edit its stiffness matrix.")
            self.reason_label.setVisible(False)
            return
        n_user = int(np.sum(np.triu(S.provenance == USER)))
        edited = f", {n_user} coefficient{'s' * (n_user != 1)} set by the user" if n_user else ""
        self.name_label.setText(f"<b>S</b> in U order (EF AA IER LM AP PD): {S.name}{edited}")
        self.table.blockSignals(True)
        italic = QFont()
        italic.setItalic(True)
        for i in range(6):
            for j in range(6):
                item = self.table.item(i, j)
                if item is None:
                    item = QTableWidgetItem()
                    item.setTextAlignment(Qt.AlignRight | Qt.AlignVCenter)
                    self.table.setItem(i, j, item)
                prov = str(S.provenance[i, j])
                item.setText(format_value(S.values[i, j]))
                item.setData(Qt.UserRole, prov)
                colour = QColor(PROVENANCE_COLOURS.get(prov, "#ffffff"))
                if i == 0 or j == 0:  # unused: the provenance colour, faded
                    colour = QColor((colour.red() + 245) // 2, (colour.green() + 245) // 2,
                                    (colour.blue() + 245) // 2)
                item.setBackground(QBrush(colour))
                tip = (f"S[{self.DOFS[i]}, {self.DOFS[j]}] = {S.values[i, j]:.6g}\n"
                       f"{PROVENANCE_HELP.get(prov, prov)}")
                if i == 0 or j == 0:
                    item.setForeground(QBrush(UNUSED_TEXT))
                    item.setFont(italic)
                    tip += "\nNot used by the elastic model (EF is not penalised)"
                else:
                    item.setForeground(QBrush(QColor("#000000")))
                    item.setFont(QFont())
                item.setToolTip(tip)
        self.table.blockSignals(False)
        self._show_spd(S)
        if "elastic" not in self.state.models():
            reason = self.reason_label.text()
            self.reason_label.setText((reason + " " if reason else "")
                                      + "(The elastic model is not selected.)")
        self.reason_label.setVisible(bool(self.reason_label.text()))

    def _show_spd(self, S):
        ev = S.reduced_eigenvalues()
        evs = ", ".join(f"{e:.3g}" for e in ev)
        if S.is_spd():
            self.spd_label.setText(f"Reduced 5x5 (EF removed): positive definite, smallest "
                                   f"eigenvalue {ev[0]:.3g}")
            self.spd_label.setStyleSheet(OK_STYLE)
            self.reason_label.setText("")
        else:
            self.spd_label.setText(f"Reduced 5x5 (EF removed): NOT positive definite "
                                   f"(smallest {ev[0]:.3g}): the elastic model will not run")
            self.spd_label.setStyleSheet(BAD_STYLE)
            try:
                S.check_spd()
            except StiffnessMatrixError as err:  # the state's refusal, with its reason
                self.reason_label.setText(str(err))
        self.spd_label.setToolTip(f"Eigenvalues of the reduced block: {evs}")

    def _on_setting(self, key):
        if key in ("stiffness", "models"):
            self.refresh()

    def _say(self, text, error=False):
        self.message.setStyleSheet("color: #b01c1c;" if error else "color: #1d4f8a;")
        self.message.setText(text)

    # ----------------------------------------------------------------- edits
    def _on_item_changed(self, item):
        i, j = item.row(), item.column()
        S = self.matrix()
        if S is None:
            return
        text = item.text().strip().replace(",", ".")
        try:
            v = float(text)
        except ValueError:
            v = math.nan
        if not math.isfinite(v):
            self._show_value(item, S)
            self._say(f"'{text}' is not a number: S[{self.DOFS[i]}, {self.DOFS[j]}] kept at "
                      f"{S.values[i, j]:.6g}.", error=True)
            return
        if v == S.values[i, j]:
            self._show_value(item, S)
            return
        self._say(f"S[{self.DOFS[i]}, {self.DOFS[j]}] = S[{self.DOFS[j]}, {self.DOFS[i]}] = "
                  f"{v:.6g} (user)")
        self.state.set_stiffness_value(i, j, v)

    def _show_value(self, item, S):
        self.table.blockSignals(True)
        item.setText(format_value(S.values[item.row(), item.column()]))
        self.table.blockSignals(False)

    def nearest_spd(self):
        S = self.matrix()
        if S is None:
            return
        if S.is_spd():
            self._say("The reduced matrix is already positive definite: nothing changed.")
            return
        N = S.nearest_spd()
        n = int(np.sum(np.triu(N.provenance != S.provenance)
                       | np.triu(~np.isclose(N.values, S.values))))
        self.state.set_stiffness(N)
        self._say(f"Nearest SPD matrix applied ({n} coefficients changed, marked user); "
                  "Undo restores the previous one.")

    def load_r2016(self):
        if self.state.study is None:
            return
        self.state.set_stiffness(StiffnessMatrix.r2016())
        self._say("R2016 preset loaded (AP-AP, AP-PD and PD-PD are the project's assumption).")

    def import_file(self, path):
        """Read a matrix file and use it; returns True if it was applied."""
        try:
            S = read_stiffness_file(path)
        except StiffnessFileError as err:
            self._say(f"Import refused: {err}", error=True)
            return False
        self.state.set_stiffness(S)
        note = "" if S.is_spd() else " It is NOT positive definite: use Nearest SPD or edit it."
        self._say(f"Imported '{S.name}' from {os.path.basename(os.fspath(path))}.{note}",
                  error=not S.is_spd())
        return True

    def export_file(self, path):
        """Write the matrix; returns True on success."""
        S = self.matrix()
        if S is None:
            return False
        try:
            write_stiffness_file(path, S)
        except OSError as err:
            self._say(f"Export failed: {os.path.basename(os.fspath(path))}: "
                      f"{err.strerror or err}", error=True)
            return False
        self._say(f"Exported '{S.name}' to {os.path.basename(os.fspath(path))}.")
        return True

    def _import_dialog(self):
        path, _ = QFileDialog.getOpenFileName(self, "Import a stiffness matrix", "", FILE_FILTER)
        if path:
            self.import_file(path)

    def _export_dialog(self):
        path, _ = QFileDialog.getSaveFileName(self, "Export the stiffness matrix",
                                              "stiffness.json", FILE_FILTER)
        if path:
            self.export_file(path)
