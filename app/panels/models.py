"""The knee models panel: which models to solve, and their parameters.

One checkbox per knee model (METHOD Section 5) with what it leaves free, imposes
or penalises; the parallel mechanism's scale and calibration pose; the knee side
and the "flexion +" display switch; the elastic model's weight w (logarithmic
slider and text field), its automatic value (R2016's rule, computed by the state in a
worker, :mod:`solver.study.auto_w`) with a button that applies it, and the neutral pose
U0 (METHOD Section 6): typed in, from the trial's calibration pose (``elastic.U0``
"calibration", the fields then marked as computed) or R2016's values. Every change
goes through the :class:`~app.state.StudyState`; the state re-solves the elastic model.
"""

from __future__ import annotations

import math

import numpy as np
from PySide6.QtCore import QSize, Qt
from PySide6.QtGui import QColor, QPainter
from PySide6.QtWidgets import (
    QCheckBox,
    QComboBox,
    QDoubleSpinBox,
    QFormLayout,
    QGridLayout,
    QGroupBox,
    QHBoxLayout,
    QLabel,
    QLineEdit,
    QPushButton,
    QScrollArea,
    QSizePolicy,
    QSlider,
    QStyle,
    QStyleOptionSlider,
    QVBoxLayout,
    QWidget,
)

from solver.joint_models import FREE, IMPOSED, MODELS, PENALISED

from ..state import MODEL_ORDER

#: Range of the w slider, as log10(w).
W_LOG_MIN, W_LOG_MAX = -11.0, -4.0
#: Slider steps per decade of w.
W_STEPS = 100
#: Units of the six components of U0.
U_UNITS = ("deg", "deg", "deg", "mm", "mm", "mm")
#: What the positive sign of each component of U means (METHOD Section 1).
U_MEANING = ("extension +", "adduction +", "internal rotation +", "lateral +", "anterior +",
             "proximal +")
#: Style of a U0 field whose value is computed (from the calibration pose), not typed in.
COMPUTED_STYLE = "QLineEdit { background: #e8f0fb; font-style: italic; }"
#: Style of a field whose text is refused.
INVALID_STYLE = "QLineEdit { background: #ffd6d6; border: 1px solid #d03030; }"


def dof_summary(dof_status, names):
    """A compact line "EF free · AA IER LM AP PD imposed" for one model.

    Parameters
    ----------
    dof_status : sequence of str
        "free", "imposed" or "penalised" per DoF.
    names : sequence of str
        The DoF names, in the same order.
    """
    parts = []
    for status in (FREE, IMPOSED, PENALISED):
        dofs = [n for n, s in zip(names, dof_status) if s == status]
        if dofs:
            parts.append(f"{' '.join(dofs)} {status}")
    return " · ".join(parts)


def w_to_slider(w):
    """Slider position of a weight (log10 scale, clamped to the slider's range)."""
    if not w > 0:
        return int(W_LOG_MIN * W_STEPS)
    return int(round(min(max(math.log10(w), W_LOG_MIN), W_LOG_MAX) * W_STEPS))


def slider_to_w(pos):
    return 10.0 ** (pos / W_STEPS)


def parse_number(text):
    """A finite float from user text, or None."""
    try:
        v = float(text.strip().replace(",", "."))
    except ValueError:
        return None
    return v if math.isfinite(v) else None


def mark_invalid(field, reason):
    """Show a field as refused (red, reason in its tooltip), or clear that with reason None."""
    field.setStyleSheet(INVALID_STYLE if reason else "")
    field.setToolTip(reason or field.property("help") or "")
    field.setProperty("invalid", bool(reason))


class _DecadeLabels(QWidget):
    """"1e-11 … 1e-4" under the w slider, each centred on its tick."""

    def __init__(self, slider, parent=None):
        super().__init__(parent)
        self.slider = slider
        f = self.font()
        f.setPointSizeF(f.pointSizeF() * 0.85)
        self.setFont(f)
        self.setMinimumHeight(self.fontMetrics().height() + 2)
        self.setSizePolicy(QSizePolicy.Ignored, QSizePolicy.Fixed)

    def paintEvent(self, event):  # noqa: N802 - Qt naming
        painter = QPainter(self)
        painter.setPen(QColor("#666"))
        fm = self.fontMetrics()
        opt = QStyleOptionSlider()
        self.slider.initStyleOption(opt)
        handle = self.style().subControlRect(QStyle.CC_Slider, opt, QStyle.SC_SliderHandle,
                                             self.slider)
        span = self.width() - handle.width()
        lo, hi = self.slider.minimum(), self.slider.maximum()
        decades = int(W_LOG_MAX - W_LOG_MIN)
        # Label every decade if there is room, else every other one (ending at W_LOG_MAX).
        step = 1 if span / decades > 1.6 * fm.horizontalAdvance("1e-11") else 2
        for k in range(int(W_LOG_MIN), int(W_LOG_MAX) + 1):
            if (int(W_LOG_MAX) - k) % step:
                continue
            x = handle.width() / 2 + QStyle.sliderPositionFromValue(lo, hi, k * W_STEPS, span)
            text = f"1e{k}"
            tw = fm.horizontalAdvance(text)
            x = min(max(x - tw / 2, 0), self.width() - tw)
            painter.drawText(int(x), fm.ascent() + 1, text)


class ModelsPanel(QWidget):
    """Choose the knee models, set their parameters, run them."""

    def __init__(self, state, parent=None):
        super().__init__(parent)
        self.state = state
        self._w_before_drag = None
        inner = QWidget()
        lay = QVBoxLayout(inner)
        lay.addWidget(self._build_models())
        lay.addWidget(self._build_parallel())
        lay.addWidget(self._build_elastic())
        lay.addWidget(self._build_display())
        lay.addStretch(1)
        scroll = QScrollArea()
        scroll.setWidgetResizable(True)
        scroll.setFrameShape(QScrollArea.NoFrame)
        scroll.setWidget(inner)
        outer = QVBoxLayout(self)
        outer.setContentsMargins(0, 0, 0, 0)
        outer.addWidget(scroll)
        self._inner = inner

        state.sig_study_loaded.connect(self.refresh)
        state.sig_settings_changed.connect(self._on_setting)
        state.sig_result.connect(self._show_status)
        state.sig_results_cleared.connect(self._show_status)
        state.sig_progress.connect(self._on_progress)
        state.sig_auto_w.connect(self._show_auto)
        self.refresh()

    def sizeHint(self):  # noqa: N802 - Qt naming
        # Word-wrapped notes ask for more width than they need; the content's minimum is
        # what matters (plus a vertical scroll bar).
        hint = super().sizeHint()
        width = self._inner.minimumSizeHint().width() + self.style().pixelMetric(
            QStyle.PM_ScrollBarExtent) + 8
        return QSize(max(width, 380), hint.height())

    # ------------------------------------------------------------------ layout
    def _build_models(self):
        box = QGroupBox("Knee models")
        grid = QGridLayout(box)
        grid.setColumnStretch(1, 1)
        names = self.state.dof_names()
        self.checks, self.status_labels = {}, {}
        for row, code in enumerate(c for c in MODEL_ORDER if c in MODELS):
            cls = MODELS[code]
            check = QCheckBox(cls.label)
            check.setObjectName(f"model_{code}")
            check.setToolTip(f"{cls.label} ({code})\nSource: {cls.source}")
            check.toggled.connect(self._on_checked)
            dofs = QLabel(dof_summary(cls.dof_status, names))
            dofs.setObjectName(f"dofs_{code}")
            dofs.setStyleSheet("color: #555;")
            dofs.setToolTip("free: estimated from the markers; imposed: a hard constraint; "
                            "penalised: a soft term of the objective")
            status = QLabel("")
            status.setStyleSheet("color: #555;")
            status.setAlignment(Qt.AlignRight | Qt.AlignVCenter)
            status.setMinimumWidth(status.fontMetrics().horizontalAdvance("… 100%") + 4)
            grid.addWidget(check, 2 * row, 0, 1, 2)
            grid.addWidget(status, 2 * row, 2)
            grid.addWidget(dofs, 2 * row + 1, 1, 1, 2)
            grid.setRowMinimumHeight(2 * row + 1, 0)
            self.checks[code], self.status_labels[code] = check, status
        grid.setColumnMinimumWidth(0, 18)
        buttons = QHBoxLayout()
        self.run_button = QPushButton("Run selected")
        self.run_button.setToolTip("Solve every checked model (Ctrl+R)")
        self.run_button.clicked.connect(lambda: self.state.run_models())
        buttons.addStretch(1)
        buttons.addWidget(self.run_button)
        grid.addLayout(buttons, 2 * len(self.checks), 0, 1, 3)
        return box

    def _build_parallel(self):
        box = QGroupBox("Parallel mechanism (R2016 and R2017)")
        form = QFormLayout(box)
        self.scale = QDoubleSpinBox()
        self.scale.setRange(0.5, 2.0)
        self.scale.setSingleStep(0.01)
        self.scale.setDecimals(3)
        self.scale.setValue(1.0)
        self.scale.setKeyboardTracking(False)
        self.scale.setToolTip("Isotropic scale of the generic adult knee geometry "
                              "(Gasparutto 2015); 1 = generic")
        self.scale.valueChanged.connect(lambda v: self._set_parallel(scale=v))
        self.calibration = QComboBox()
        self.calibration.addItem("A pose spanning the trial's flexion", "range")
        self.calibration.addItem("Study's calibration pose (trial mean)", "mean")
        self.calibration.addItem("Geometry's extension pose (U = 0)", "extension")
        self.calibration.setToolTip("Pose in which the contact radii and ligament lengths "
                                    "are measured so that the mechanism assembles")
        self.calibration.currentIndexChanged.connect(
            lambda i: self._set_parallel(calibration=self.calibration.itemData(i)))
        form.addRow("Geometry scale", self.scale)
        form.addRow("Calibrated at", self.calibration)
        note = QLabel("Takes effect at the next run of the parallel models.")
        note.setStyleSheet("color: #555;")
        form.addRow(note)
        return box

    def _build_elastic(self):
        box = QGroupBox("Elastic model: ½ w (U − U0)ᵀ S (U − U0)")
        lay = QVBoxLayout(box)
        row = QHBoxLayout()
        row.addWidget(QLabel("w"))
        self.w_slider = QSlider(Qt.Horizontal)
        self.w_slider.setRange(int(W_LOG_MIN * W_STEPS), int(W_LOG_MAX * W_STEPS))
        self.w_slider.setSingleStep(10)
        self.w_slider.setPageStep(W_STEPS)
        self.w_slider.setTickInterval(W_STEPS)
        self.w_slider.setTickPosition(QSlider.TicksBelow)
        self.w_slider.setToolTip(f"Weight of the stiffness term, logarithmic "
                                 f"(1e{W_LOG_MIN:.0f} … 1e{W_LOG_MAX:.0f}); R2016: 1e-8")
        self.w_slider.setValue(w_to_slider(1e-8))
        self.w_slider.valueChanged.connect(self._on_w_slider)
        self.w_slider.sliderPressed.connect(self._on_w_pressed)
        self.w_slider.sliderReleased.connect(self._on_w_released)
        row.addWidget(self.w_slider, 1)
        self.w_field = QLineEdit()
        self.w_field.setObjectName("w_field")
        # Wide enough for "1.00e-11" whole: a narrow dock must not cut it to "e-11".
        self.w_field.setFixedWidth(self.w_field.fontMetrics().horizontalAdvance("1.00e-11")
                                   + 22)
        self.w_field.setProperty("help", "w (>= 0), e.g. 1e-8; Enter to apply")
        self.w_field.setToolTip(self.w_field.property("help"))
        self.w_field.editingFinished.connect(self._on_w_text)
        row.addWidget(self.w_field)
        lay.addLayout(row)
        ticks = QHBoxLayout()
        ticks.setContentsMargins(0, 0, 0, 0)
        ticks.addSpacing(row.spacing() + QLabel("w").sizeHint().width())
        self.w_ticks = _DecadeLabels(self.w_slider)
        ticks.addWidget(self.w_ticks, 1)
        ticks.addSpacing(row.spacing() + self.w_field.maximumWidth())
        lay.addLayout(ticks)
        auto = QHBoxLayout()
        self.auto_label = QLabel("auto: –")
        self.auto_label.setObjectName("auto_w_label")
        self.auto_label.setStyleSheet("color: #555;")
        self.auto_button = QPushButton("Use auto")
        self.auto_button.setObjectName("use_auto_w")
        self.auto_button.setToolTip("Set w to the automatic value (undoable)")
        self.auto_button.clicked.connect(self.state.use_auto_w)
        auto.addStretch(1)
        auto.addWidget(self.auto_label)
        auto.addWidget(self.auto_button)
        lay.addLayout(auto)

        grid = QGridLayout()
        grid.addWidget(QLabel("U0"), 0, 0)
        self.u0_fields = []
        names = self.state.dof_names()
        for k, (name, unit) in enumerate(zip(names, U_UNITS)):
            r, c = divmod(k, 3)
            lab = QLabel(name)
            lab.setToolTip(U_MEANING[k])
            field = QLineEdit()
            field.setObjectName(f"u0_{name}")
            field.setMinimumWidth(48)
            if k == 0:
                field.setEnabled(False)
                field.setProperty("help", "Not used: the elastic model replaces the EF "
                                          "component of U0 by the current flexion, so EF "
                                          "is never penalised")
            else:
                field.setProperty("help", f"{name} of the neutral pose ({unit}, "
                                          f"{U_MEANING[k]}); Enter to apply")
                field.editingFinished.connect(lambda k=k: self._on_u0_text(k))
            field.setToolTip(field.property("help"))
            unit_label = QLabel(unit)
            unit_label.setStyleSheet("color: #555;")
            grid.addWidget(lab, r, 1 + 3 * c)
            grid.addWidget(field, r, 2 + 3 * c)
            grid.addWidget(unit_label, r, 3 + 3 * c)
            self.u0_fields.append(field)
        for c in (2, 5, 8):
            grid.setColumnStretch(c, 1)
        lay.addLayout(grid)
        presets = QHBoxLayout()
        self.u0_calibration_button = QPushButton("From calibration pose")
        self.u0_calibration_button.setObjectName("u0_from_calibration")
        self.u0_calibration_button.setToolTip(
            "U0 = the knee kinematics of this trial's calibration pose (the static trial, "
            "or the trial's frames nearest a standing pose); follows the calibration when "
            "the trial or the static changes (undoable)")
        self.u0_calibration_button.clicked.connect(
            lambda: self._set_neutral_pose("calibration"))
        self.u0_r2016_button = QPushButton("R2016 values")
        self.u0_r2016_button.setObjectName("u0_r2016")
        self.u0_r2016_button.setToolTip(
            "U0 = Richard et al. 2016's neutral pose (measured on R2016's subjects in "
            "R2016's frames; undoable)")
        self.u0_r2016_button.clicked.connect(self._set_r2016_pose)
        for b in (self.u0_calibration_button, self.u0_r2016_button):
            b.setCheckable(True)  # checked: the U0 in use
        presets.addStretch(1)
        presets.addWidget(self.u0_calibration_button)
        presets.addWidget(self.u0_r2016_button)
        lay.addLayout(presets)
        self.u0_note = QLabel("")
        self.u0_note.setWordWrap(True)
        self.u0_note.setStyleSheet("color: #555;")
        lay.addWidget(self.u0_note)
        return box

    def _build_display(self):
        box = QGroupBox("Display")
        row = QHBoxLayout(box)
        self.side_label = QLabel("Knee side: –")
        self.side_label.setToolTip("From the trial (or the study's \"side\" setting); a left "
                                   "knee's AA, IER and LM are mirrored so they keep their "
                                   "clinical meaning")
        row.addWidget(self.side_label)
        row.addStretch(1)
        self.flexion_check = QCheckBox("Flexion +")
        self.flexion_check.setToolTip("Display flexion as positive. Stored and exported "
                                      "convention: extension + (R2016)")
        self.flexion_check.toggled.connect(self.state.set_flexion_positive)
        row.addWidget(self.flexion_check)
        return box

    # ---------------------------------------------------------------- reactions
    def refresh(self):
        """Show the state's settings (after loading, undo, or any change)."""
        s = self.state
        loaded = s.study is not None
        for w in (self.run_button, self.scale, self.calibration, self.w_slider, self.w_field):
            w.setEnabled(loaded)
        for k, f in enumerate(self.u0_fields):
            f.setEnabled(loaded and k > 0)
        for b in (self.u0_calibration_button, self.u0_r2016_button):
            b.setEnabled(loaded)
        for check in self.checks.values():
            check.setEnabled(loaded)
        chosen = set(s.models())
        for code, check in self.checks.items():
            check.blockSignals(True)
            check.setChecked(code in chosen)
            check.blockSignals(False)
        self._show_side()
        self._show_auto()
        self.flexion_check.blockSignals(True)
        self.flexion_check.setChecked(s.flexion_positive)
        self.flexion_check.blockSignals(False)
        if not loaded:
            return
        par = s.settings["parallel"]
        self.scale.blockSignals(True)
        self.scale.setValue(float(par["scale"]))
        self.scale.blockSignals(False)
        self.calibration.blockSignals(True)
        how = "mean" if par["calibration"] == "study" else par["calibration"]  # an alias
        self.calibration.setCurrentIndex(max(self.calibration.findData(how), 0))
        self.calibration.blockSignals(False)
        self._show_w()
        self._show_u0()
        self._show_status()

    def _on_setting(self, key):
        if key in ("elastic.w", "stiffness"):  # undo/redo restore w and U0 too
            self._show_w()
        if key in ("elastic.U0", "stiffness", "display"):
            self._show_u0()
        if key == "models":
            self.refresh()
        elif key == "display":
            self.flexion_check.blockSignals(True)
            self.flexion_check.setChecked(self.state.flexion_positive)
            self.flexion_check.blockSignals(False)
        elif key == "parallel":
            self.refresh()

    def _show_side(self):
        p = self.state.prepared
        side = getattr(getattr(p, "trial", None), "side", None)
        self.side_label.setText(f"Knee side: {side or '–'}")

    def _show_w(self):
        if self.state.study is None:
            return
        w = float(self.state.settings["elastic"]["w"])
        if not self.w_slider.isSliderDown():
            self.w_slider.blockSignals(True)
            self.w_slider.setValue(w_to_slider(w))
            self.w_slider.blockSignals(False)
        self.w_field.setText(f"{w:.3g}" if w == 0 else f"{w:.2e}")
        self.w_field.setProperty("shown", self.w_field.text())
        mark_invalid(self.w_field, None)

    def _show_auto(self):
        """"auto: 3.2e-07" (a star when no w meets the rule), "auto: …" while computing."""
        s, a = self.state, self.state.auto_w
        rule = ("Automatic w (R2016): the marker term and the deformation energy, each "
                "summed over the converged frames, are equal at the solution.")
        if a is not None:
            self.auto_label.setText(f"auto: {a.w:.1e}" + ("" if a.met else "*"))
            self.auto_label.setToolTip(
                f"{rule}\n{'' if a.met else '*: '}{a.note}.\nAt w = {a.w:.3g}: marker term "
                f"{a.marker_term:.4g}, energy {a.energy_term:.4g} (E/M {a.ratio:.3g}), "
                f"{a.frames} frames, {a.solves} values of w solved.")
        elif s.auto_w_pending:
            self.auto_label.setText("auto: …")
            self.auto_label.setToolTip(f"{rule}\nBeing computed.")
        else:
            self.auto_label.setText("auto: –")
            self.auto_label.setToolTip(rule + (f"\nUnavailable: {s.auto_w_error}"
                                               if s.auto_w_error else ""))
        self.auto_button.setEnabled(a is not None and s.study is not None)

    def _show_u0(self):
        if self.state.study is None:
            return
        from solver.stiffness import r2016_neutral_pose

        U0 = self.state.display_U(self.state.U0())
        from_calibration = self.state.U0_from_calibration()
        for k, f in enumerate(self.u0_fields):
            f.setText(f"{U0[k]:.2f}")
            f.setProperty("shown", f.text())
            mark_invalid(f, None)
            # Computed values are marked: they are the calibration pose's, not typed in.
            f.setProperty("computed", from_calibration)
            if from_calibration and k > 0:
                f.setStyleSheet(COMPUTED_STYLE)
                f.setToolTip(f"{f.property('help')}\nFrom the calibration pose; typing a "
                             "value fixes all six as numbers")
        value = self.state.settings["elastic"]["U0"]
        r2016 = (not from_calibration and np.allclose(value, r2016_neutral_pose()))
        self.u0_calibration_button.setChecked(from_calibration)
        self.u0_r2016_button.setChecked(r2016)
        flex = " (shown flexion +)" if self.state.flexion_positive else ""
        self.u0_note.setText(
            ("U0 is the calibration pose's kinematics (marked fields); editing a value "
             "fixes all six. " if from_calibration else
             "U0: R2016's values. " if r2016 else "U0: values set by hand. ")
            + f"EF is not used by the model{flex}: it is replaced by the current flexion.")

    def _show_status(self, *_):
        runs = self.state.runs
        for code, label in self.status_labels.items():
            run = runs.get(code)
            if run is None:
                label.setText("")
                label.setToolTip("")
            else:
                conv = 100.0 * run.result.converged.mean()
                label.setText(f"✓ {conv:.0f}%")
                label.setToolTip(f"Solved: {conv:.0f}% of the frames converged (" + ", ".join(
                    f"{k}: {n}" for k, n in run.result.summary().items()) + ")")

    def _on_progress(self, name, fraction, message):
        if name.startswith("solve:"):
            label = self.status_labels.get(name.split(":", 1)[1])
            if label is not None:
                label.setText(f"… {100 * fraction:.0f}%")

    # ------------------------------------------------------------------ edits
    def _on_checked(self, _on):
        self.state.set_models([c for c, check in self.checks.items() if check.isChecked()])

    def _set_parallel(self, **kw):
        if self.state.study is not None:
            self.state.set_parallel(**kw)

    def _on_w_pressed(self):
        self._w_before_drag = float(self.state.settings["elastic"]["w"])

    def _on_w_slider(self, pos):
        """Dragging: follow continuously without recording undo; a click or key: record."""
        if self.state.study is None:
            return
        dragging = self.w_slider.isSliderDown()
        self.state.set_w(slider_to_w(pos), record=not dragging)

    def _on_w_released(self):
        before, self._w_before_drag = self._w_before_drag, None
        w = slider_to_w(self.w_slider.value())
        if before is None or before == w:
            return
        # The state's undo snapshots the settings *before* a change: put the pre-drag
        # value back (unrecorded) so the one undo step of the drag restores it.
        self.state.set_w(before, record=False)
        self.state.set_w(w, record=True)

    def _on_w_text(self):
        text = self.w_field.text()
        w = parse_number(text)
        if w is None or w < 0:
            mark_invalid(self.w_field, f"'{text}' is not a weight: w must be a number >= 0 "
                                       "(e.g. 1e-8). Nothing was applied.")
            return
        mark_invalid(self.w_field, None)
        if text.strip() != self.w_field.property("shown"):
            self.state.set_w(w)

    def _set_neutral_pose(self, U0):
        if self.state.study is None:
            return
        self.state.set_neutral_pose(U0)
        self._show_u0()  # a click on the button already showing it: checked again

    def _set_r2016_pose(self):
        from solver.stiffness import r2016_neutral_pose

        self._set_neutral_pose([float(v) for v in r2016_neutral_pose()])

    def _on_u0_text(self, k):
        field = self.u0_fields[k]
        text = field.text()
        v = parse_number(text)
        if v is None:
            mark_invalid(field, f"'{text}' is not a number ({U_UNITS[k]}). Nothing was "
                                "applied.")
            return
        mark_invalid(field, None)
        if text.strip() != field.property("shown"):  # not just focus leaving the field
            self.state.set_U0(k, v)
