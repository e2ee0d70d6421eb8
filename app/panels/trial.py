"""The trial panel: the static trial, marker set and side the model is built with and
what it is compared with; the warnings of the trial, the prepared study and the runs;
what was loaded, its gaps, the time window and the conditioning, recent files, and
Map markers… for any trial with markers. A synthetic study KneeMKO generated also shows
its artefact's live controls and per-marker table first (:mod:`app.panels.artefact`).

Everything shown comes from the solver (:func:`solver.trials.load.describe` of the
prepared trial); a change of static, marker set, side, time window or conditioning is a
new study handed to :meth:`StudyState.load`, which prepares it off the GUI thread. A
refused file leaves the previous trial in place and its message in red at the top of
the panel; when it is another trial than the one loaded (a clinical walk whose marker
set needs a static), the static, marker-set and side controls act on it.
"""

from __future__ import annotations

import copy
import os
import re

import numpy as np
from PySide6.QtCore import QSize, Qt
from PySide6.QtGui import QColor, QFont
from PySide6.QtWidgets import (
    QAbstractItemView,
    QButtonGroup,
    QCheckBox,
    QComboBox,
    QDialog,
    QDoubleSpinBox,
    QFileDialog,
    QFormLayout,
    QFrame,
    QGridLayout,
    QGroupBox,
    QHBoxLayout,
    QHeaderView,
    QLabel,
    QLineEdit,
    QListWidget,
    QListWidgetItem,
    QProgressBar,
    QPushButton,
    QRadioButton,
    QScrollArea,
    QSizePolicy,
    QSpinBox,
    QTableWidget,
    QTableWidgetItem,
    QToolButton,
    QVBoxLayout,
    QWidget,
)

from solver.trials.load import describe
from solver.trials.marker_sets import COMPUTED_CENTRE
from solver.trials.trial import SEGMENTS

from ..recent import RecentFiles
from ..state import MODEL_SHORT
from .artefact import ArtefactPanel
from .frames import frames_text

#: Task names this panel runs on the state's task runner.
TASK_FULL = "trial:full"
TASK_MAP = "trial:map"
#: Reads a refused study's trial (never fails: its labels fill the static/marker-set
#: controls and decide whether Map markers… can help).
TASK_PROBE = "trial:probe"
#: File filter of the static trial dialog.
STATIC_FILTER = ("Trials (*.c3d *.C3D *.mat *.xml *.trc);;C3D (*.c3d *.C3D);;"
                 "ISB STA (*.mat *.xml);;TRC (*.trc);;All (*)")
#: Marker-set combo entries that are actions, not settings.
_FROM_FILE = "\x00from file"
#: Error messages from other work (not about opening a file) are not shown here.
_NOT_LOADING = ("solve:", "sensitivity:", "sweep:") + tuple(f"{v}:" for v in MODEL_SHORT.values())
#: A refusal that a marker set would cure (validate_for_mko, prepare, load_trial).
_MARKER_SET_PROBLEM = re.compile(r"\[marker[ _]set\]|no marker set matches|"
                                 r"no marker-set preset matches|no marker is assigned")
_FILE_OF_ERROR = re.compile(r"^(?:load: )?(.+?)(?: \[[^\]]*\])?: ")
#: A subject measurement a refusal asks for (``subject.leg_length_mm``).
_SUBJECT_FIELD = re.compile(r"\bsubject\.(\w+_mm)\b")
#: Joint-centre methods that use subject measurements (marker_sets, joint_centres).
_MEASURED = ("davis1991", "harrington2007", "chord")
#: The subject measurements shown (marker_sets.SUBJECT_FIELDS keys), in words.
SUBJECT_ROWS = (("leg_length", "Leg length"), ("knee_width", "Knee width"),
                ("ankle_width", "Ankle width"), ("inter_asis", "Inter-ASIS distance"),
                ("asis_trochanter", "ASIS-trochanter distance"),
                ("marker_diameter", "Marker diameter"))

INFO_ROWS = (("study", "Study"), ("file", "File"), ("format", "Format"),
             ("lab_task", "Lab / task"), ("side", "Knee"), ("frames", "Frames"),
             ("rate", "Rate"), ("duration", "Duration"), ("units", "Units"),
             ("thigh", "Thigh markers"), ("shank", "Shank markers"),
             ("other", "Other markers"), ("outputs", "Model outputs"),
             ("lab_angles", "Lab knee angles"), ("subject", "Subject"),
             ("marker_set", "Marker set"),
             ("landmarks", "Landmarks"), ("static", "Static trial"),
             ("reference", "Reference"), ("events", "Events"),
             ("conditioning", "Conditioning"))


def _preset(name):
    """A shipped marker-set preset, read once."""
    from solver.trials.marker_sets import MarkerSet

    if name not in _PRESETS:
        _PRESETS[name] = MarkerSet.preset(name)
    return _PRESETS[name]


_PRESETS = {}


def _fmt_rate(rate):
    return "n/a" if rate is None else f"{rate:.6g} Hz"


def _group(title):
    box = QGroupBox(title)
    box.setFlat(False)
    return box


class TrialPanel(QWidget):
    """Information, gaps, warnings, time window and conditioning of the loaded trial.

    Parameters
    ----------
    state : StudyState
    parent : QWidget, optional
    recent : RecentFiles, optional
        The recent-files list (default: the user's settings).
    """

    def __init__(self, state, parent=None, recent: RecentFiles | None = None):
        super().__init__(parent)
        self.state = state
        self.recent = recent if recent is not None else RecentFiles()
        self._full = None  # {"file", "frames", "time", "events", "rate"} of the uncropped trial
        self._pending = None  # the study this panel last asked the state to load
        self._map_study = None  # study to reload with a new marker set (Map markers…)
        self._map_trial = None  # its trial, when already loaded
        self.last_error = ""
        self._apply_note = ""  # shown under Apply once the new study is loaded
        #: A study that was refused while another trial (or none) is loaded: the static,
        #: marker-set and side controls act on it (attach the static it asked for).
        self._refused = None
        self._refused_trial = None  # its trial as read by TASK_PROBE (None: unreadable)
        self._run_warnings = {}  # model -> its runs' "warning: ..." notes
        self._described = None  # describe() of the loaded trial
        self._detected_set = None  # the preset the target trial's labels select
        self._derived = False  # the pending study is the target's with one change
        self._build_note = ""  # shown under the static controls once loaded
        self._subject_dirty = False  # the measurement fields hold text not applied yet
        self._subject_bad = None  # study key of the measurement to highlight
        self._subject_note = ""  # shown under the measurements once loaded
        self._build()
        s = state
        s.sig_study_loaded.connect(self._on_loaded)
        s.sig_message.connect(self._on_message)
        s.runner.sig_done.connect(self._on_task_done)
        s.runner.sig_cancelled.connect(self._on_task_cancelled)
        s.sig_result.connect(self._on_result)
        s.sig_results_cleared.connect(self._on_results_cleared)
        self._refresh_recent()
        self._set_empty()
        if s.prepared is not None:
            self._on_loaded()

    def sizeHint(self):  # noqa: N802 - Qt naming
        return QSize(420, 900)

    def minimumSizeHint(self):  # noqa: N802
        return QSize(340, 300)

    # ================================================================ layout
    def _build(self):
        outer = QVBoxLayout(self)
        outer.setContentsMargins(4, 4, 4, 4)
        top = QHBoxLayout()
        self.open_button = QPushButton("Open…")
        self.open_button.setToolTip("Open a study (.json) or a trial (C3D, ISB .mat/.xml, TRC)")
        self.open_button.clicked.connect(self.open_dialog)
        self.map_button = QPushButton("Map markers…")
        self.map_button.setToolTip("Say which markers belong to the thigh and the shank when "
                                   "no marker-set preset matches the file's labels")
        self.map_button.setEnabled(False)
        self.map_button.clicked.connect(self.map_markers)
        top.addWidget(self.open_button)
        top.addWidget(self.map_button)
        top.addStretch(1)
        outer.addLayout(top)

        # Refusals: red, at the top, until the next successful load or dismissed.
        self.error_frame = QFrame()
        self.error_frame.setObjectName("trial_error")
        self.error_frame.setStyleSheet("#trial_error { background: #fdecec; border: 1px solid "
                                       "#d88; border-radius: 3px; }")
        el = QHBoxLayout(self.error_frame)
        el.setContentsMargins(6, 4, 4, 4)
        self.error_label = QLabel()
        self.error_label.setObjectName("trial_error_text")
        self.error_label.setWordWrap(True)
        self.error_label.setStyleSheet("color: #b00000;")
        self.error_label.setTextInteractionFlags(Qt.TextSelectableByMouse)
        self.error_label.setSizePolicy(QSizePolicy.Ignored, QSizePolicy.Preferred)
        el.addWidget(self.error_label, 1)
        close = QToolButton()
        close.setText("×")
        close.setAutoRaise(True)
        close.setToolTip("Dismiss")
        close.clicked.connect(self.clear_error)
        el.addWidget(close, 0, Qt.AlignTop)
        self.error_frame.setVisible(False)
        outer.addWidget(self.error_frame)

        scroll = QScrollArea()
        scroll.setWidgetResizable(True)
        scroll.setFrameShape(QFrame.NoFrame)
        scroll.setHorizontalScrollBarPolicy(Qt.ScrollBarAlwaysOff)
        body = QWidget()
        lay = QVBoxLayout(body)
        lay.setContentsMargins(0, 0, 4, 0)
        # What a clinical trial needs first (its static, its marker set) and what to
        # question in its results come before the details; a synthetic trial's
        # artefact controls (hidden otherwise) before everything.
        self.artefact = ArtefactPanel(self.state)
        lay.addWidget(self.artefact)
        lay.addWidget(self._build_model_building())
        lay.addWidget(self._build_subject())
        lay.addWidget(self._build_warnings())
        lay.addWidget(self._build_info())
        lay.addWidget(self._build_window())
        lay.addWidget(self._build_gaps())
        lay.addWidget(self._build_outputs())
        lay.addWidget(self._build_recent())
        lay.addStretch(1)
        scroll.setWidget(body)
        outer.addWidget(scroll, 1)
        self._scroll = scroll

    def _build_model_building(self):
        """Static trial (attach, change, clear), marker set, side, and what the models
        are compared with."""
        box = _group("Static trial, marker set, comparison")
        form = QFormLayout(box)
        form.setRowWrapPolicy(QFormLayout.DontWrapRows)
        form.setFieldGrowthPolicy(QFormLayout.AllNonFixedFieldsGrow)
        form.setLabelAlignment(Qt.AlignRight | Qt.AlignVCenter)
        self.target_label = QLabel()
        self.target_label.setObjectName("build_target")
        self.target_label.setWordWrap(True)
        self.target_label.setSizePolicy(QSizePolicy.Ignored, QSizePolicy.Preferred)
        self.target_label.setStyleSheet("color: #8a4b00;")
        self.target_label.setVisible(False)
        form.addRow(self.target_label)
        row = QHBoxLayout()
        self.static_label = QLabel("none")
        self.static_label.setObjectName("static_file")
        self.static_label.setSizePolicy(QSizePolicy.Ignored, QSizePolicy.Preferred)
        self.static_button = QPushButton("Attach…")
        self.static_button.setObjectName("static_attach")
        self.static_button.setToolTip("Choose the static (calibration) trial: the model is "
                                      "built from its anatomical landmarks")
        self.static_button.clicked.connect(self.static_dialog)
        self.static_clear_button = QPushButton("Clear")
        self.static_clear_button.setObjectName("static_clear")
        self.static_clear_button.setToolTip("Build the model without a static trial")
        self.static_clear_button.clicked.connect(self.clear_static)
        row.addWidget(self.static_label, 1)
        row.addWidget(self.static_button)
        row.addWidget(self.static_clear_button)
        form.addRow(self._dim("Static trial"), row)
        self.marker_set_combo = QComboBox()
        self.marker_set_combo.setObjectName("marker_set_combo")
        self.marker_set_combo.setSizeAdjustPolicy(QComboBox.AdjustToMinimumContentsLengthWithIcon)
        self.marker_set_combo.setMinimumContentsLength(12)
        self.marker_set_combo.setSizePolicy(QSizePolicy.Ignored, QSizePolicy.Fixed)
        self.marker_set_combo.setToolTip("Which markers track thigh and shank and which "
                                         "landmarks build them: detected from the labels, "
                                         "a preset, or a marker-set file")
        self.marker_set_combo.activated.connect(self._marker_set_chosen)
        form.addRow(self._dim("Marker set"), self.marker_set_combo)
        self.side_combo = QComboBox()
        self.side_combo.setObjectName("side_combo")
        self.side_combo.setToolTip("The file has markers for both legs: the knee modelled")
        self.side_combo.addItem("from the file (right)", None)
        self.side_combo.addItem("right", "right")
        self.side_combo.addItem("left", "left")
        self.side_combo.activated.connect(self._side_chosen)
        self.side_name = self._dim("Knee (both legs)")
        form.addRow(self.side_name, self.side_combo)
        self.comparison_label = QLabel("–")
        self.comparison_label.setObjectName("comparison_label")
        self.comparison_label.setWordWrap(True)
        self.comparison_label.setSizePolicy(QSizePolicy.Ignored, QSizePolicy.Preferred)
        self.comparison_label.setTextInteractionFlags(Qt.TextSelectableByMouse)
        form.addRow(self._dim("Compared with"), self.comparison_label)
        self.build_busy = QProgressBar()
        self.build_busy.setObjectName("build_busy")
        self.build_busy.setRange(0, 0)  # preparing has no steps to count: busy
        self.build_busy.setTextVisible(False)
        self.build_busy.setMaximumHeight(8)
        self.build_busy.setVisible(False)
        form.addRow(self.build_busy)
        self.build_message = QLabel()
        self.build_message.setObjectName("build_message")
        self.build_message.setWordWrap(True)
        self.build_message.setSizePolicy(QSizePolicy.Ignored, QSizePolicy.Preferred)
        self.build_message.setStyleSheet("color: #1a5a1a;")
        self.build_message.setVisible(False)
        form.addRow(self.build_message)
        self.build_box = box
        return box

    def _build_subject(self):
        """Subject measurements (mm) the marker set's joint centres are computed with
        (study field ``subject``): an empty field takes the file's value, shown as its
        placeholder when the file has one. Collapsed until needed or given."""
        from solver.study.study_file import SUBJECT_BOUNDS
        from solver.trials.marker_sets import SUBJECT_FIELDS

        box = _group("Subject measurements")
        box.setObjectName("subject_box")
        lay = QVBoxLayout(box)
        row = QHBoxLayout()
        self.subject_toggle = QToolButton()
        self.subject_toggle.setObjectName("subject_toggle")
        self.subject_toggle.setCheckable(True)
        self.subject_toggle.setArrowType(Qt.RightArrow)
        self.subject_toggle.setToolTip("Show or hide the measurements")
        self.subject_toggle.toggled.connect(self._toggle_subject)
        self.subject_summary = QLabel("–")
        self.subject_summary.setObjectName("subject_summary")
        self.subject_summary.setWordWrap(True)
        self.subject_summary.setSizePolicy(QSizePolicy.Ignored, QSizePolicy.Preferred)
        row.addWidget(self.subject_toggle, 0, Qt.AlignTop)
        row.addWidget(self.subject_summary, 1)
        lay.addLayout(row)
        self.subject_body = QWidget()
        body = QVBoxLayout(self.subject_body)
        body.setContentsMargins(0, 0, 0, 0)
        form = QFormLayout()
        form.setRowWrapPolicy(QFormLayout.DontWrapRows)
        form.setFieldGrowthPolicy(QFormLayout.AllNonFixedFieldsGrow)
        form.setLabelAlignment(Qt.AlignRight | Qt.AlignVCenter)
        self.subject_edits: dict[str, QLineEdit] = {}
        self._subject_titles = {}
        for key, title in SUBJECT_ROWS:
            study_key = SUBJECT_FIELDS[key][0]
            lo, hi = SUBJECT_BOUNDS[study_key]
            edit = QLineEdit()
            edit.setObjectName(f"subject_{study_key}")
            edit.setClearButtonEnabled(True)
            edit.setSizePolicy(QSizePolicy.Ignored, QSizePolicy.Fixed)
            edit.setMinimumWidth(64)
            edit.setToolTip(f"subject.{study_key}: {lo:g} to {hi:g} mm; empty: the file's value")
            edit.textEdited.connect(self._subject_edited)
            edit.returnPressed.connect(self.apply_subject)
            self.subject_edits[study_key] = edit
            self._subject_titles[study_key] = title
            form.addRow(self._dim(f"{title} (mm)"), edit)
        body.addLayout(form)
        buttons = QHBoxLayout()
        self.subject_revert = QPushButton("Revert")
        self.subject_revert.setToolTip("Show the measurements in use")
        self.subject_revert.clicked.connect(self.revert_subject)
        self.subject_apply = QPushButton("Apply")
        self.subject_apply.setObjectName("subject_apply")
        self.subject_apply.setToolTip("Prepare the study again with these measurements")
        self.subject_apply.clicked.connect(self.apply_subject)
        buttons.addStretch(1)
        buttons.addWidget(self.subject_revert)
        buttons.addWidget(self.subject_apply)
        body.addLayout(buttons)
        self.subject_message = QLabel()
        self.subject_message.setObjectName("subject_message")
        self.subject_message.setWordWrap(True)
        self.subject_message.setSizePolicy(QSizePolicy.Ignored, QSizePolicy.Preferred)
        self.subject_message.setTextInteractionFlags(Qt.TextSelectableByMouse)
        self.subject_message.setVisible(False)
        body.addWidget(self.subject_message)
        self.subject_body.setVisible(False)
        lay.addWidget(self.subject_body)
        self.subject_box = box
        return box

    @staticmethod
    def _dim(text):
        lab = QLabel(text)
        lab.setStyleSheet("color: #555;")
        return lab

    def _build_info(self):
        box = _group("Trial")
        form = QFormLayout(box)
        form.setRowWrapPolicy(QFormLayout.DontWrapRows)
        form.setFieldGrowthPolicy(QFormLayout.AllNonFixedFieldsGrow)
        form.setLabelAlignment(Qt.AlignRight | Qt.AlignTop)
        form.setVerticalSpacing(3)
        self.info: dict[str, QLabel] = {}
        for key, title in INFO_ROWS:
            value = QLabel("–")
            value.setObjectName(f"info_{key}")
            value.setWordWrap(True)
            value.setTextInteractionFlags(Qt.TextSelectableByMouse)
            value.setSizePolicy(QSizePolicy.Ignored, QSizePolicy.Preferred)
            self.info[key] = value
            name = QLabel(title)
            name.setStyleSheet("color: #555;")
            form.addRow(name, value)
        self.ack_label = QLabel()
        self.ack_label.setObjectName("info_acknowledgement")
        self.ack_label.setWordWrap(True)
        self.ack_label.setTextInteractionFlags(Qt.TextSelectableByMouse)
        self.ack_label.setSizePolicy(QSizePolicy.Ignored, QSizePolicy.Preferred)
        self.ack_label.setStyleSheet("background: #fff8dc; border: 1px solid #e0c97f; "
                                     "border-radius: 3px; padding: 4px;")
        self.ack_label.setVisible(False)
        form.addRow(self.ack_label)
        return box

    def _build_window(self):
        box = _group("Time window and conditioning")
        grid = QGridLayout(box)
        grid.setColumnStretch(1, 1)
        grid.setColumnStretch(2, 1)
        self.window_group = QButtonGroup(self)
        self.whole_radio = QRadioButton("Whole trial")
        self.frames_radio = QRadioButton("Frames")
        self.events_radio = QRadioButton("Between events")
        for i, r in enumerate((self.whole_radio, self.frames_radio, self.events_radio)):
            self.window_group.addButton(r, i)
        self.whole_radio.setChecked(True)
        self.first_spin = QSpinBox()
        self.last_spin = QSpinBox()
        for sp, tip in ((self.first_spin, "First frame kept (0-based)"),
                        (self.last_spin, "Last frame kept (0-based, included)")):
            sp.setRange(0, 10**7)
            sp.setToolTip(tip)
            sp.setKeyboardTracking(False)
            sp.valueChanged.connect(self._window_edited)
        self.frames_times = QLabel()
        self.frames_times.setStyleSheet("color: #555;")
        self.frames_times.setWordWrap(True)
        self.frames_times.setSizePolicy(QSizePolicy.Ignored, QSizePolicy.Preferred)
        self.start_event = QComboBox()
        self.end_event = QComboBox()
        for c in (self.start_event, self.end_event):
            c.setSizeAdjustPolicy(QComboBox.AdjustToMinimumContentsLengthWithIcon)
            c.setMinimumContentsLength(8)
            c.currentIndexChanged.connect(self._window_edited)
        self.start_event.setToolTip("Start of the window")
        self.end_event.setToolTip("End of the window (after the start)")
        grid.addWidget(self.whole_radio, 0, 0, 1, 3)
        grid.addWidget(self.frames_radio, 1, 0)
        grid.addWidget(self.first_spin, 1, 1)
        grid.addWidget(self.last_spin, 1, 2)
        grid.addWidget(self.frames_times, 2, 1, 1, 2)
        grid.addWidget(self.events_radio, 3, 0, 1, 3)
        for row, (text, combo) in enumerate((("from", self.start_event),
                                             ("to", self.end_event)), start=4):
            line = QHBoxLayout()
            line.addSpacing(24)
            lab = QLabel(text)
            lab.setMinimumWidth(32)
            line.addWidget(lab)
            line.addWidget(combo, 1)
            grid.addLayout(line, row, 0, 1, 3)
        self.lowpass_check = QCheckBox("Zero-lag low-pass")
        self.lowpass_check.setToolTip("Butterworth, 4th order run forwards and backwards "
                                      "(no phase lag)")
        self.lowpass_spin = QDoubleSpinBox()
        self.lowpass_spin.setRange(0.0, 9999.0)
        self.lowpass_spin.setDecimals(2)
        self.lowpass_spin.setSingleStep(0.5)
        self.lowpass_spin.setValue(6.0)
        self.lowpass_spin.setSuffix(" Hz")
        self.lowpass_spin.setToolTip("Cut-off frequency (below half the sampling rate)")
        self.fill_check = QCheckBox("Fill gaps up to")
        self.fill_check.setToolTip("Cubic-spline filling of interior gaps no longer than this; "
                                   "longer gaps stay gaps")
        self.fill_spin = QSpinBox()
        self.fill_spin.setRange(0, 9999)
        self.fill_spin.setValue(10)
        self.fill_spin.setSuffix(" samples")
        grid.addWidget(self.lowpass_check, 6, 0)
        grid.addWidget(self.lowpass_spin, 6, 1, 1, 2)
        grid.addWidget(self.fill_check, 7, 0)
        grid.addWidget(self.fill_spin, 7, 1, 1, 2)
        self.lowpass_check.toggled.connect(self._window_edited)
        self.fill_check.toggled.connect(self._window_edited)
        self.lowpass_spin.valueChanged.connect(self._window_edited)
        self.fill_spin.valueChanged.connect(self._window_edited)
        self.window_group.idToggled.connect(self._window_edited)
        # Narrow docks: the fields share the width left by the first column.
        for w in (self.first_spin, self.last_spin, self.start_event, self.end_event,
                  self.lowpass_spin, self.fill_spin):
            w.setSizePolicy(QSizePolicy.Ignored, QSizePolicy.Fixed)
            w.setMinimumWidth(64)
        buttons = QHBoxLayout()
        self.apply_button = QPushButton("Apply")
        self.apply_button.setToolTip("Prepare the study again with this window and "
                                     "conditioning (results are recomputed)")
        self.apply_button.clicked.connect(self.apply)
        self.revert_button = QPushButton("Revert")
        self.revert_button.setToolTip("Show the settings in use")
        self.revert_button.clicked.connect(self._show_conditioning)
        buttons.addStretch(1)
        buttons.addWidget(self.revert_button)
        buttons.addWidget(self.apply_button)
        grid.addLayout(buttons, 8, 0, 1, 3)
        self.window_message = QLabel()
        self.window_message.setObjectName("window_message")
        self.window_message.setWordWrap(True)
        self.window_message.setSizePolicy(QSizePolicy.Ignored, QSizePolicy.Preferred)
        self.window_message.setVisible(False)
        grid.addWidget(self.window_message, 9, 0, 1, 3)
        self.window_box = box
        return box

    def _build_gaps(self):
        box = _group("Gaps")
        lay = QVBoxLayout(box)
        self.gaps_summary = QLabel("–")
        self.gaps_summary.setWordWrap(True)
        lay.addWidget(self.gaps_summary)
        self.gap_table = QTableWidget(0, 4)
        self.gap_table.setObjectName("gap_table")
        self.gap_table.setHorizontalHeaderLabels(["Marker", "Missing", "Gaps", "Longest"])
        self.gap_table.horizontalHeaderItem(1).setToolTip("Missing samples")
        self.gap_table.horizontalHeaderItem(3).setToolTip("Longest gap (samples)")
        self.gap_table.verticalHeader().setVisible(False)
        self.gap_table.setEditTriggers(QAbstractItemView.NoEditTriggers)
        self.gap_table.setSelectionBehavior(QAbstractItemView.SelectRows)
        self.gap_table.setAlternatingRowColors(True)
        hh = self.gap_table.horizontalHeader()
        hh.setSectionResizeMode(0, QHeaderView.ResizeToContents)
        for c in (1, 2, 3):
            hh.setSectionResizeMode(c, QHeaderView.Stretch)
        self.gap_table.setMinimumHeight(120)
        self.gap_table.setMaximumHeight(240)
        lay.addWidget(self.gap_table)
        return box

    def _build_outputs(self):
        """Model outputs of the file (angles, forces... virtual points): never markers,
        so listed here and not in the gap table; the table starts collapsed."""
        box = _group("Model outputs (not markers)")
        lay = QVBoxLayout(box)
        row = QHBoxLayout()
        self.outputs_summary = QLabel("–")
        self.outputs_summary.setObjectName("outputs_summary")
        self.outputs_summary.setWordWrap(True)
        self.outputs_summary.setSizePolicy(QSizePolicy.Ignored, QSizePolicy.Preferred)
        self.outputs_toggle = QToolButton()
        self.outputs_toggle.setObjectName("outputs_toggle")
        self.outputs_toggle.setCheckable(True)
        self.outputs_toggle.setArrowType(Qt.RightArrow)
        self.outputs_toggle.setToolTip("Show or hide the list of model outputs")
        self.outputs_toggle.toggled.connect(self._toggle_outputs)
        row.addWidget(self.outputs_toggle, 0, Qt.AlignTop)
        row.addWidget(self.outputs_summary, 1)
        lay.addLayout(row)
        self.outputs_table = QTableWidget(0, 4)
        self.outputs_table.setObjectName("outputs_table")
        self.outputs_table.setHorizontalHeaderLabels(["Output", "Kind", "Unit", "Frames"])
        self.outputs_table.horizontalHeaderItem(3).setToolTip("Frames with a value")
        self.outputs_table.verticalHeader().setVisible(False)
        self.outputs_table.setEditTriggers(QAbstractItemView.NoEditTriggers)
        self.outputs_table.setSelectionBehavior(QAbstractItemView.SelectRows)
        self.outputs_table.setAlternatingRowColors(True)
        hh = self.outputs_table.horizontalHeader()
        hh.setSectionResizeMode(0, QHeaderView.ResizeToContents)
        for c in (1, 2, 3):
            hh.setSectionResizeMode(c, QHeaderView.Stretch)
        self.outputs_table.setMinimumHeight(120)
        self.outputs_table.setMaximumHeight(240)
        self.outputs_table.setVisible(False)
        lay.addWidget(self.outputs_table)
        self.outputs_box = box
        return box

    def _toggle_outputs(self, shown):
        self.outputs_toggle.setArrowType(Qt.DownArrow if shown else Qt.RightArrow)
        self.outputs_table.setVisible(shown)

    def _fill_outputs(self, d, trial):
        outputs = d.get("model_outputs") or {}
        units = d.get("output_units") or {}
        t = self.outputs_table
        t.setSortingEnabled(False)
        rows = [(lab, kind) for kind, labs in outputs.items() for lab in labs]
        t.setRowCount(len(rows))
        for r, (lab, kind) in enumerate(rows):
            v = np.asarray(trial.outputs[kind][lab], float)
            cells = (lab, kind, units.get(kind, ""), int(np.all(np.isfinite(v), axis=1).sum()))
            for c, value in enumerate(cells):
                item = QTableWidgetItem()
                item.setData(Qt.DisplayRole, value)
                if c == 3:
                    item.setTextAlignment(Qt.AlignRight | Qt.AlignVCenter)
                t.setItem(r, c, item)
        # File order by kind; a header click sorts by that column.
        t.horizontalHeader().setSortIndicator(-1, Qt.AscendingOrder)
        t.setSortingEnabled(True)
        self.outputs_summary.setText(
            "None: every point of the file is a marker." if not rows else
            ", ".join(f"{len(labs)} {kind}" for kind, labs in outputs.items())
            + ": kept apart from the markers (not tracked, not in the gap table).")
        self.outputs_toggle.setEnabled(bool(rows))
        if not rows:
            self.outputs_toggle.setChecked(False)

    def _build_warnings(self):
        box = _group("Warnings and notes")
        lay = QVBoxLayout(box)
        self.warnings_summary = QLabel("–")
        self.warnings_summary.setObjectName("warnings_summary")
        self.warnings_summary.setWordWrap(True)
        self.warnings_summary.setSizePolicy(QSizePolicy.Ignored, QSizePolicy.Preferred)
        lay.addWidget(self.warnings_summary)
        self.warnings_list = QListWidget()
        self.warnings_list.setObjectName("warnings_list")
        self.warnings_list.setWordWrap(True)
        self.warnings_list.setMinimumHeight(80)
        self.warnings_list.setMaximumHeight(200)
        self.warnings_list.setHorizontalScrollBarPolicy(Qt.ScrollBarAlwaysOff)
        lay.addWidget(self.warnings_list)
        return box

    def _build_recent(self):
        box = _group("Recent files")
        lay = QVBoxLayout(box)
        self.recent_list = QListWidget()
        self.recent_list.setObjectName("recent_list")
        self.recent_list.setToolTip("Double-click (or Enter) to open")
        self.recent_list.itemActivated.connect(self._recent_activated)
        lay.addWidget(self.recent_list)
        row = QHBoxLayout()
        row.addStretch(1)
        self.forget_button = QPushButton("Forget missing")
        self.forget_button.setToolTip("Remove the files that no longer exist from the list")
        self.forget_button.clicked.connect(self.forget_missing)
        row.addWidget(self.forget_button)
        lay.addLayout(row)
        return box

    # ================================================================ filling
    def _set_empty(self):
        for lab in self.info.values():
            lab.setText("–")
        self.gaps_summary.setText("No trial loaded.")
        self.outputs_summary.setText("–")
        self.outputs_table.setRowCount(0)
        self.outputs_toggle.setEnabled(False)
        for w in (self.window_box, self.apply_button):
            w.setEnabled(False)
        self._fill_build()
        self._fill_warnings()

    def _on_loaded(self):
        s = self.state
        p = s.prepared
        self._pending = None
        self._derived = False
        self._refused = self._refused_trial = None
        self._run_warnings = {}
        self._subject_dirty, self._subject_bad = False, None
        self._show_subject_message(self._subject_note, "info")
        self._subject_note = ""
        self.clear_error()
        self.build_busy.setVisible(False)
        trial = p.trial
        d = describe(trial)
        self._described = d
        study = s.study
        c = study.settings["conditioning"]
        path = study.resolve("trial")
        if not c.get("crop") and not c.get("between_events"):
            self._full = {"file": path, "frames": trial.n_frames, "time": np.array(trial.time),
                          "events": list(trial.events), "rate": trial.rate}
        elif self._full is None or self._full["file"] != path:
            self._full = None
            self._load_full(study)
        self._fill_info(d, study, p)
        self._fill_gaps(d["gaps"])
        self._fill_outputs(d, trial)
        self._fill_warnings()
        self.window_box.setEnabled(True)
        self.apply_button.setEnabled(True)
        self._show_conditioning()
        if self._apply_note:
            self._set_window_message(self._apply_note, "info")
        self._apply_note = ""
        # Any trial with markers can be mapped by hand: a preset may assign them, yet
        # not as the user wants (a Plug-in Gait thigh guessed from one marker).
        self._map_study = self._map_trial = None
        if trial.markers.shape[1]:
            self._map_study, self._map_trial = study, trial
        self._update_map_button()
        self._fill_build()
        self._show_build_message(self._build_note, "info")
        self._build_note = ""
        self.recent.add(study.path or path)
        self._refresh_recent()

    def _fill_info(self, d, study, p):
        i = self.info
        name = study.settings.get("name") or ""
        i["study"].setText((name + (f"  ({os.path.basename(study.path)})" if study.path else ""))
                           or "(trial opened on its own)")
        i["study"].setToolTip(study.path or "")
        i["file"].setText(os.path.basename(d["file"]) or "–")
        i["file"].setToolTip(d["file"])
        i["format"].setText(d["format"] or "–")
        i["lab_task"].setText(" / ".join(x for x in (d["lab"], d["task"]) if x) or "–")
        i["side"].setText(d["side"])
        # Said as the status bar says it (frames solved, and those compared).
        i["frames"].setText(frames_text(p) if p is not None and len(p.time_solve) == d["frames"]
                            else f"{d['frames']}")
        i["frames"].setToolTip("frames of the trial (solved), and among them the frames "
                               "with a value of the comparison (the Bland-Altman grid's "
                               "frames)")
        i["rate"].setText(_fmt_rate(d["rate_hz"]))
        i["duration"].setText(f"{d['duration_s']:.3f} s")
        i["units"].setText(d["units"] or "n/a")
        for seg in SEGMENTS:
            m = d["markers_per_segment"][seg]
            enough = d["frames_with_enough_markers"][seg]
            i[seg].setText(f"{len(m)}: {', '.join(m) or 'none'}"
                           + (f"  ({enough}/{d['frames']} frames with ≥ 3 visible)"
                              if m and enough < d["frames"] else ""))
            i[seg].setStyleSheet("" if m else "color: #b00000;")
        other = d["unassigned_markers"]
        i["other"].setText(f"{len(other)}" + (f": {', '.join(other[:12])}"
                                             + (" …" if len(other) > 12 else "") if other else ""))
        i["other"].setToolTip(", ".join(other))
        outputs = d.get("model_outputs") or {}
        i["outputs"].setText(", ".join(f"{len(v)} {k}" for k, v in outputs.items()) or "none")
        i["outputs"].setToolTip("\n".join(f"{k}: {', '.join(v)}" for k, v in outputs.items()))
        lab = d.get("lab_knee_angles") or {}
        i["lab_angles"].setText(", ".join(f"{v} ({k})" for k, v in lab.items())
                                + ("  (the lab model's, not a bone reference)" if lab else "")
                                or "none")
        subject = d.get("subject") or {}
        key = ("Bodymass", "Height", "LLegLength", "RLegLength", "LKneeWidth", "RKneeWidth",
               "LAnkleWidth", "RAnkleWidth", "InterAsisDistance", "MarkerDiameter")
        shown = [k for k in key if k in subject] or list(subject)[:8]
        i["subject"].setText(", ".join(f"{k} {subject[k]:g}" for k in shown)
                             + (f" (+{len(subject) - len(shown)} more)"
                                if len(subject) > len(shown) else "") or "none in the file")
        i["subject"].setToolTip("As in the file (Plug-in Gait: mm, kg)\n" + "\n".join(
            f"{k} = {v:g}" for k, v in subject.items()) if subject else "")
        i["marker_set"].setText(self._marker_set_text(study, d))
        i["landmarks"].setText(", ".join(d["landmarks"]) or "none in the trial file")
        i["static"].setText(os.path.basename(d["static_trial"]) if d["static_trial"] else "none")
        i["static"].setToolTip(d["static_trial"] or "")
        r = d["reference"]
        if r is None:
            i["reference"].setText(f"none; compared with: {self.state.comparison_label()}")
        else:
            i["reference"].setText(f"{', '.join(r['segments'])}: {r['frames']} frames at "
                                   f"{_fmt_rate(r['rate_hz'])}, {r['source'] or 'source n/a'}; "
                                   f"{r['frames_with_both_poses']} with both poses")
        ev = d["events"]
        i["events"].setText("\n".join(f"{e['label']}  {e['time_s']:.3f} s" for e in ev)
                            or "none")
        i["conditioning"].setText("\n".join(d["conditioning"]) or "none")
        ack = d["acknowledgement"]
        self.ack_label.setVisible(bool(ack))
        self.ack_label.setText(f"<b>Please acknowledge:</b> {ack}" if ack else "")

    @staticmethod
    def _marker_set_text(study, d):
        """The marker set in use and its landmark labels (from the study's setting)."""
        from solver.trials.marker_sets import MarkerSet
        from solver.trials.trial import TrialError

        spec = study.settings["marker_set"]
        if spec is None:
            used = [w.split("'")[1] for w in d["warnings"]
                    if w.startswith("segments assigned with marker set '") and w.count("'") >= 2]
            return f"{used[0]} (preset found for the labels)" if used else "none needed"
        try:
            ms = (MarkerSet.preset(spec[len("preset:"):]) if str(spec).startswith("preset:")
                  else MarkerSet.load(study.resolve("marker_set")))
        except TrialError as err:
            return f"{spec} ({err.problem})"
        lm = [v if isinstance(v, str) else "/".join(v)
              for v in (ms.landmarks.get(r) for r in ("lateral_epicondyle", "medial_epicondyle",
                                                     "lateral_malleolus", "medial_malleolus"))
              if v]
        return ms.name + (f"; landmarks {', '.join(lm)}" if lm else "")

    def _fill_gaps(self, gaps):
        t = self.gap_table
        t.setSortingEnabled(False)
        rows = sorted(gaps.items(), key=lambda kv: (-kv[1]["missing"], list(gaps).index(kv[0])))
        t.setRowCount(len(rows))
        bold = QFont()
        bold.setBold(True)
        for r, (lab, g) in enumerate(rows):
            item = QTableWidgetItem(lab)
            t.setItem(r, 0, item)
            for c, key in enumerate(("missing", "gaps", "longest_gap"), start=1):
                cell = QTableWidgetItem()
                cell.setData(Qt.DisplayRole, int(g[key]))
                cell.setTextAlignment(Qt.AlignRight | Qt.AlignVCenter)
                t.setItem(r, c, cell)
            if g["missing"]:
                for c in range(4):
                    t.item(r, c).setForeground(QColor(160, 60, 0))
                    t.item(r, c).setFont(bold)
        # Markers with gaps first, then file order; a header click sorts by that column.
        t.horizontalHeader().setSortIndicator(-1, Qt.AscendingOrder)
        t.setSortingEnabled(True)
        with_gaps = [k for k, g in gaps.items() if g["missing"]]
        self.gaps_summary.setText(
            "No gaps in any marker." if not with_gaps else
            f"{len(with_gaps)} of {len(gaps)} markers have gaps "
            f"({sum(gaps[k]['missing'] for k in with_gaps)} missing samples).")

    def _fill_warnings(self):
        """Warnings first (the trial's, the prepared study's, then each run's), then
        the notes of preparing the study."""
        self.warnings_list.clear()
        p = self.state.prepared
        if p is None:
            self.warnings_summary.setText("No trial loaded.")
            self.warnings_summary.setStyleSheet("")
            return
        # The results' warnings first, then the prepared study's, then the reader's.
        warnings, prepared, notes = [], [], []
        for note in p.notes:
            if note.startswith("warning"):
                prepared.append(note.split(":", 1)[1].strip())
            else:
                notes.append(note)
        for code in self.state.models():
            for note in self._run_warnings.get(code, ()) if code in self.state.runs else ():
                text = note.split(":", 1)[1].strip() if note.startswith("warning") else note
                if text.startswith(f"{code}:"):
                    text = text.split(":", 1)[1].strip()
                warnings.append(f"{MODEL_SHORT.get(code, code)}: {text}")
        for w in (self._described or {}).get("warnings", ()):
            # Which preset assigned the segments, and how a joint centre was computed
            # ("RHJC (Davis 1991): hip joint centre by ..."), are information.
            info = w.startswith("segments assigned with marker set") or bool(
                COMPUTED_CENTRE.match(w))
            (notes if info else prepared).append(w)
        warnings += prepared
        for text, kind in [(w, "warning") for w in warnings] + [(n, "note") for n in notes]:
            it = QListWidgetItem(("⚠ " if kind == "warning" else "• ") + text)
            it.setToolTip(text)
            it.setData(Qt.UserRole, kind)
            if kind == "warning":
                it.setForeground(QColor(140, 80, 0))
            self.warnings_list.addItem(it)
        if not warnings and not notes:
            self.warnings_list.addItem("No warnings.")
        n = len(warnings)
        self.warnings_summary.setText(f"{n} warning{'s' if n != 1 else ''} to check"
                                      if n else "No warnings.")
        self.warnings_summary.setStyleSheet("color: #8a4b00; font-weight: bold;" if n else
                                            "color: #1a5a1a;")

    def warnings(self):
        """The warnings listed (without their mark), in order."""
        return [self.warnings_list.item(k).toolTip() for k in range(self.warnings_list.count())
                if self.warnings_list.item(k).data(Qt.UserRole) == "warning"]

    def _on_result(self, code):
        run = self.state.runs.get(code)
        if run is None:
            return
        self._run_warnings[code] = [w for w in run.warnings if w.startswith("warning")]
        self._fill_warnings()
        self.comparison_label.setText(self.state.comparison_label() or "–")

    def _on_results_cleared(self):
        self._run_warnings = {}

    # ====================================================== time window controls
    def _events(self):
        """The uncropped trial's events (or the loaded trial's while it is unknown)."""
        if self._full is not None:
            return self._full["events"]
        return list(self.state.prepared.trial.events) if self.state.prepared else []

    def _show_conditioning(self):
        """Set the controls from the study's conditioning settings."""
        if self.state.study is None:
            return
        c = self.state.study.settings["conditioning"]
        widgets = (self.first_spin, self.last_spin, self.start_event, self.end_event,
                   self.lowpass_check, self.lowpass_spin, self.fill_check, self.fill_spin,
                   self.whole_radio, self.frames_radio, self.events_radio)
        for w in widgets:
            w.blockSignals(True)
        self.window_group.blockSignals(True)
        try:
            n = self._full["frames"] if self._full else None
            top = (n - 1) if n else 10**7
            self.first_spin.setRange(0, top)
            self.last_spin.setRange(0, top)
            n_now = self.state.prepared.trial.n_frames
            if c.get("crop"):
                self.first_spin.setValue(int(c["crop"][0]))
                self.last_spin.setValue(int(c["crop"][1]))
            else:
                self.first_spin.setValue(0)
                self.last_spin.setValue((n or n_now) - 1)
            events = self._events()
            for combo in (self.start_event, self.end_event):
                combo.clear()
                for k, (lab, t) in enumerate(events):
                    combo.addItem(f"{lab}  {t:.3f} s", k)
            has_events = len(events) >= 2
            self.events_radio.setEnabled(has_events)
            self.start_event.setEnabled(has_events)
            self.end_event.setEnabled(has_events)
            if not has_events:
                self.events_radio.setToolTip("The trial has fewer than two events")
            if len(events) >= 2:
                self.start_event.setCurrentIndex(0)
                self.end_event.setCurrentIndex(len(events) - 1)
            be = c.get("between_events")
            if be:
                ka, kb = self._event_indices(be, events)
                if ka is not None:
                    self.start_event.setCurrentIndex(ka)
                if kb is not None:
                    self.end_event.setCurrentIndex(kb)
            if c.get("crop"):
                self.frames_radio.setChecked(True)
            elif be:
                self.events_radio.setChecked(True)
            else:
                self.whole_radio.setChecked(True)
            self.lowpass_check.setChecked(bool(c.get("lowpass_hz")))
            if c.get("lowpass_hz"):
                self.lowpass_spin.setValue(float(c["lowpass_hz"]))
            self.fill_check.setChecked(bool(c.get("fill_gaps")))
            if c.get("fill_gaps"):
                self.fill_spin.setValue(int(c["fill_gaps"]))
        finally:
            for w in widgets:
                w.blockSignals(False)
            self.window_group.blockSignals(False)
        self._set_window_message("")
        self._update_enabled()
        self._update_frame_times()

    @staticmethod
    def _event_indices(spec, events):
        """Indices in ``events`` of a ``between_events`` setting [start, end(, occurrence)]."""
        a, b = spec[0], spec[1]
        occ = int(spec[2]) if len(spec) > 2 else 0
        starts = sorted((t, k) for k, (lab, t) in enumerate(events) if lab == a)
        if len(starts) <= occ:
            return None, None
        ta, ka = starts[occ]
        ends = sorted((t, k) for k, (lab, t) in enumerate(events) if lab == b and t >= ta)
        return ka, (ends[occ][1] if len(ends) > occ else None)

    def _update_enabled(self):
        frames = self.frames_radio.isChecked()
        events = self.events_radio.isChecked()
        self.first_spin.setEnabled(frames)
        self.last_spin.setEnabled(frames)
        has_events = self.start_event.count() >= 2
        self.start_event.setEnabled(events and has_events)
        self.end_event.setEnabled(events and has_events)
        self.lowpass_spin.setEnabled(self.lowpass_check.isChecked())
        self.fill_spin.setEnabled(self.fill_check.isChecked())

    def _update_frame_times(self):
        t = self._full["time"] if self._full else None
        a, b = self.first_spin.value(), self.last_spin.value()
        if t is not None and 0 <= a < len(t) and 0 <= b < len(t):
            self.frames_times.setText(f"{t[a]:.3f} s to {t[b]:.3f} s ({b - a + 1} frames)"
                                      if b >= a else "")
        else:
            self.frames_times.setText("")

    def _window_edited(self, *_):
        self._update_enabled()
        self._update_frame_times()
        self._set_window_message("")

    def _set_window_message(self, text, level="error"):
        self.window_message.setVisible(bool(text))
        self.window_message.setText(text)
        colour = {"error": "#b00000", "info": "#1a5a1a"}[level]
        self.window_message.setStyleSheet(f"color: {colour};")
        bad = "border: 1px solid #d00000;" if (text and level == "error") else ""
        for w in (self.first_spin, self.last_spin, self.start_event, self.end_event,
                  self.lowpass_spin, self.fill_spin):
            w.setStyleSheet("")
        for w in getattr(self, "_bad_widgets", ()):
            w.setStyleSheet(bad)

    def conditioning_from_controls(self):
        """The conditioning settings the controls describe.

        Returns
        -------
        settings : dict or None
            ``{"crop", "between_events", "fill_gaps", "lowpass_hz"}``; None when invalid.
        problem : str
            Why they are invalid (shown under Apply), or a note.
        """
        self._bad_widgets = ()
        out = {"crop": None, "between_events": None, "fill_gaps": None, "lowpass_hz": None}
        note = ""
        n = self._full["frames"] if self._full else None
        if self.frames_radio.isChecked():
            a, b = self.first_spin.value(), self.last_spin.value()
            if b < a:
                self._bad_widgets = (self.first_spin, self.last_spin)
                return None, (f"The last frame ({b}) comes before the first frame ({a}): "
                              "choose a last frame at or after the first one.")
            if n is not None and b > n - 1:
                self._bad_widgets = (self.last_spin,)
                return None, f"The trial has frames 0 to {n - 1}; {b} is past its end."
            if not (a == 0 and n is not None and b == n - 1):
                out["crop"] = [int(a), int(b)]
        elif self.events_radio.isChecked():
            events = self._events()
            ka, kb = self.start_event.currentData(), self.end_event.currentData()
            if ka is None or kb is None:
                return None, "Choose the two events."
            (la, ta), (lb, tb) = events[ka], events[kb]
            if tb <= ta:
                self._bad_widgets = (self.start_event, self.end_event)
                return None, (f"The end event ({lb} at {tb:.3f} s) must come after the start "
                              f"event ({la} at {ta:.3f} s).")
            spec = self._between_spec(events, ka, kb)
            if spec is not None:
                out["between_events"] = spec
            else:
                # Not expressible as "the k-th a, then the k-th b after it": use frames.
                t = self._full["time"] if self._full else self.state.prepared.trial.time
                # Tolerance: C3D event times are float32 (2.8 s is read as 2.79999995 s).
                first = int(np.searchsorted(t, ta - 1e-5))
                last = int(np.searchsorted(t, tb + 1e-5, side="right")) - 1
                if last < first:
                    return None, "No frame lies between these two events."
                out["crop"] = [first, last]
                note = (f"Kept as frames {first}..{last} (from {la} at {ta:.3f} s to {lb} at "
                        f"{tb:.3f} s).")
        if self.lowpass_check.isChecked():
            f = self.lowpass_spin.value()
            rate = (self._full or {}).get("rate") or self.state.prepared.trial.rate
            if not (np.isfinite(rate) and 0 < f < rate / 2):
                self._bad_widgets = (self.lowpass_spin,)
                return None, (f"The cut-off must be above 0 and below {rate / 2:.4g} Hz (half "
                              f"the {rate:.4g} Hz sampling rate); got {f:g} Hz.")
            out["lowpass_hz"] = float(f)
        if self.fill_check.isChecked():
            k = self.fill_spin.value()
            if k < 1:
                self._bad_widgets = (self.fill_spin,)
                return None, "Gaps to fill must be at least 1 sample long."
            out["fill_gaps"] = int(k)
        return out, note

    @staticmethod
    def _between_spec(events, ka, kb):
        """``[start, end]`` or ``[start, end, occurrence]`` picking exactly events ka and kb
        (the solver takes the occurrence-th start, then the occurrence-th end after it),
        or None when no such setting picks them."""
        (la, ta), (lb, tb) = events[ka], events[kb]
        occ = sorted(t for lab, t in events if lab == la).index(ta)
        ends = sorted(t for lab, t in events if lab == lb and t >= ta)
        if len(ends) > occ and ends[occ] == tb:
            return [la, lb] if occ == 0 else [la, lb, occ]
        return None

    def apply(self):
        """Prepare the study again with the controls' window and conditioning."""
        if self.state.study is None:
            return False
        cond, note = self.conditioning_from_controls()
        if cond is None:
            self._set_window_message(note, "error")
            return False
        study = copy.deepcopy(self.state.study)
        study.settings["conditioning"] = cond
        self._apply_note = note
        self._set_window_message(note or "Preparing the study again…", "info")
        self._start_load(study)
        return True

    # ================================================================= files
    def open_dialog(self):
        from ..main_window import FILE_FILTER

        start = ""
        paths = self.recent.paths()
        if paths:
            start = os.path.dirname(paths[0])
        path, _ = QFileDialog.getOpenFileName(self, "Open a study or a trial", start,
                                              FILE_FILTER)
        if path:
            self.open_path(path)

    def open_path(self, path):
        """Open a study or trial file through the state (a multi-trial study or a folder
        goes to the window's trial list, as the window's own Open sends it)."""
        find = getattr(self.window(), "_trial_list", None)
        trials = find() if callable(find) else None
        if trials is not None and trials.open_study(path):
            return
        self._pending, self._derived, self._build_note = None, False, ""
        self._subject_dirty, self._subject_bad, self._subject_note = False, None, ""
        self._show_subject_message("")
        self.state.load_path(path)

    def _start_load(self, study):
        self._pending, self._derived, self._build_note = study, False, ""
        self.state.load(study)

    def _refresh_recent(self):
        self.recent_list.clear()
        entries = self.recent.entries()
        for path, exists in entries:
            name = os.path.basename(path)
            it = QListWidgetItem(name if exists else f"{name}  (missing)")
            it.setData(Qt.UserRole, path)
            it.setToolTip(path if exists else f"{path}\nno longer exists")
            if not exists:
                it.setForeground(QColor(150, 150, 150))
                f = it.font()
                f.setItalic(True)
                it.setFont(f)
            self.recent_list.addItem(it)
        if not entries:
            it = QListWidgetItem("No recent files yet.")
            it.setFlags(Qt.NoItemFlags)
            self.recent_list.addItem(it)
        self.forget_button.setEnabled(any(not ok for _, ok in entries))
        rows = min(max(self.recent_list.count(), 2), self.recent.max_items)
        self.recent_list.setFixedHeight(rows * self.recent_list.sizeHintForRow(0)
                                        + 2 * self.recent_list.frameWidth() + 4)

    def _recent_activated(self, item):
        path = item.data(Qt.UserRole)
        if path:
            self.open_recent(path)

    def open_recent(self, path):
        """Open a recent file; a file that has gone is dropped from the list."""
        if not os.path.exists(path):
            self.recent.remove(path)
            self._refresh_recent()
            self.show_error(f"{path}: the file no longer exists; removed from the recent "
                            "files.")
            return
        self.open_path(path)

    def forget_missing(self):
        self.recent.drop_missing()
        self._refresh_recent()

    # ================================================================ errors
    def show_error(self, text):
        self.last_error = text
        self.error_label.setText(text)
        self.error_frame.setVisible(True)

    def clear_error(self):
        self.last_error = ""
        self.error_label.setText("")
        self.error_frame.setVisible(False)
        if self._refused is not None:
            # Dismissed: the controls speak of the loaded study again.
            self._refused = self._refused_trial = None
            self._subject_dirty, self._subject_bad = False, None
            self._show_subject_message("")
            p = self.state.prepared
            self._map_study, self._map_trial = ((self.state.study, p.trial)
                                                if p is not None and p.trial.markers.shape[1]
                                                else (None, None))
            self._update_map_button()
            self._fill_build()

    def _on_message(self, level, text):
        if level != "error" or text.startswith(_NOT_LOADING):
            return
        self.show_error(text)
        if text.startswith((TASK_FULL, TASK_MAP)):
            self._update_map_button()
            return
        # A file or study was refused: the previous trial stays, and a marker set may help.
        self.build_busy.setVisible(False)
        self._show_build_message("Nothing was changed: the study loaded stays as it was "
                                 "(see the message above)." if self._derived else "", "error")
        self._build_note = ""
        self._set_window_message("")
        self._apply_note = ""
        derived, self._derived = self._derived, False
        refused = self._study_of_error(text)
        self._pending = None
        if derived and refused is not None and self._refused is not None:
            # Choices made for a refused trial add up (a marker set, then its static).
            self._refused = refused
        elif refused is not None and not derived and not self._same_trial(
                refused, self.state.study):
            # Another trial than the one loaded: the static, marker-set and side controls
            # now act on it (e.g. the static trial its marker set asked for), and its
            # labels are read to say what they can do.
            self._refused, self._refused_trial = refused, None
            self._probe(refused)
        if _MARKER_SET_PROBLEM.search(text) and refused is not None:
            self._map_study, self._map_trial = refused, None
        elif self._refused is not None and not derived:
            self._map_study = self._map_trial = None  # until its trial has been read
        # A measurement the marker set needs: its field is opened and highlighted.
        m = _SUBJECT_FIELD.search(text)
        key = m.group(1) if m and m.group(1) in self.subject_edits else None
        subject_change, self._subject_note = bool(self._subject_note), ""
        if not derived:
            self._subject_dirty = False
        self._subject_bad = key
        self._update_map_button()
        self._fill_build()
        if key is not None:
            self._show_subject_message(
                f"{self._subject_titles[key]} needed (see the message above): type it in mm "
                "and Apply." + (" Nothing was changed." if subject_change else ""), "error")
            self._show_subject_field(key)
        elif subject_change:
            self._show_subject_message("Nothing was changed (see the message above).",
                                       "error")

    @staticmethod
    def _same_trial(a, b):
        if a is None or b is None:
            return False
        return os.path.normpath(str(a.resolve("trial"))) == os.path.normpath(
            str(b.resolve("trial")))

    def _study_of_error(self, text):
        """The study whose loading failed: the one this panel asked for, or a default study
        around the file named in the message."""
        from solver.study.study_file import Study
        from solver.trials.trial import TrialError

        m = _FILE_OF_ERROR.match(text)
        path = m.group(1) if m else None
        p = self._pending
        # The message may name the study's static trial or marker-set file instead.
        files = () if p is None else {os.path.normpath(str(p.resolve(k))) for k in (
            "trial", "static", "marker_set", "reference", "static_reference") if p.resolve(k)}
        if p is not None and (path is None or os.path.normpath(path) in files
                              or path == p.path):
            return p
        if path and os.path.exists(path):
            try:
                return Study.for_trial(path)
            except TrialError:
                return None
        return None

    def _update_map_button(self):
        self.map_button.setEnabled(self._map_study is not None)

    # ================================================ static, marker set, side
    def _target(self):
        """The study the static, marker-set and side controls change: a refused one
        (another trial than the loaded one), else the loaded one (None: nothing)."""
        return self._refused if self._refused is not None else self.state.study

    def _target_trial(self):
        if self._refused is not None:
            return self._refused_trial
        p = self.state.prepared
        return None if p is None else p.trial

    def _fill_build(self):
        """Show the target study's static, marker set and side, and the comparison."""
        study, trial = self._target(), self._target_trial()
        refused = self._refused is not None
        self.target_label.setVisible(refused)
        if refused:
            name = os.path.basename(str(study.resolve("trial")))
            loaded = self.state.study is not None
            self.target_label.setText(
                f"For {name} (refused above): attach its static trial, choose its "
                "marker set or give its subject measurements here"
                + ("; the trial shown below is still the one loaded." if loaded else "."))
        static = study.resolve("static") if study is not None else None
        self.static_label.setText(os.path.basename(static) if static else "none")
        self.static_label.setToolTip(static or "No static trial: the model is built from "
                                     "the trial's own frames (or its reference poses)")
        self.static_button.setText("Change…" if static else "Attach…")
        self.static_button.setEnabled(study is not None)
        self.static_clear_button.setEnabled(bool(static))
        self._fill_marker_sets(study, trial)
        self._fill_side(study, trial)
        self._fill_subject(study, trial)
        text = self.state.comparison_label()
        self.comparison_label.setText(text or "–")
        self.comparison_label.setStyleSheet("color: #8a4b00;" if "not a bone reference" in text
                                            else "")

    def _detected(self, study, trial):
        """The preset the trial's labels select (as loading does: the study's side, else
        right then left), or None."""
        from solver.trials.marker_sets import find_preset

        if trial is None or not trial.labels:
            return None
        side = study.settings["side"] if study is not None else None
        for s in ([side] if side else ["right", "left"]):
            ms = find_preset(trial.labels, s)
            if ms is not None:
                return ms
        return None

    def _fill_marker_sets(self, study, trial):
        from solver.trials.marker_sets import preset_names

        c = self.marker_set_combo
        c.blockSignals(True)
        try:
            c.clear()
            detected = self._detected(study, trial)
            self._detected_set = detected
            c.addItem("auto (detected: " + (detected.name if detected else
                                            "no preset matches the labels"
                                            if trial is not None else "…") + ")", None)
            c.setItemData(0, "Detected from the labels each time the study is prepared",
                          Qt.ToolTipRole)
            for name in preset_names():
                ms = _preset(name)
                c.addItem(ms.name, f"preset:{name}")
                c.setItemData(c.count() - 1, f"preset {name}: {ms.description}\nSource: "
                              f"{ms.reference}", Qt.ToolTipRole)
            spec = study.settings["marker_set"] if study is not None else None
            if spec is not None and not str(spec).startswith("preset:"):
                path = study.resolve("marker_set")
                c.addItem(f"file: {os.path.basename(path)}", path)
                c.setItemData(c.count() - 1, path, Qt.ToolTipRole)
            c.addItem("from file…", _FROM_FILE)
            c.setItemData(c.count() - 1, "A marker-set .json file (e.g. saved by Map "
                          "markers…)", Qt.ToolTipRole)
            if spec is None:
                c.setCurrentIndex(0)
            else:
                want = spec if str(spec).startswith("preset:") else study.resolve("marker_set")
                c.setCurrentIndex(max(c.findData(want), 0))
            c.setEnabled(study is not None)
        finally:
            c.blockSignals(False)

    def _marker_set_in_use(self, study):
        from solver.trials.marker_sets import MarkerSet
        from solver.trials.trial import TrialError

        spec = study.settings["marker_set"]
        if spec is None:
            return self._detected_set
        try:
            return (_preset(spec[len("preset:"):]) if str(spec).startswith("preset:")
                    else MarkerSet.load(study.resolve("marker_set")))
        except TrialError:
            return None

    def _fill_side(self, study, trial):
        """The side chooser: shown when the marker set finds both legs in the file."""
        both = False
        if study is not None and trial is not None and trial.labels:
            ms = self._marker_set_in_use(study)
            both = ms is not None and all(ms.matches(trial.labels, side)
                                          for side in ("right", "left"))
        self.side_combo.setVisible(both)
        self.side_name.setVisible(both)
        if both:
            self.side_combo.blockSignals(True)
            self.side_combo.setCurrentIndex(max(self.side_combo.findData(
                study.settings["side"]), 0))
            self.side_combo.blockSignals(False)

    def _show_build_message(self, text, level="info"):
        self.build_message.setVisible(bool(text))
        self.build_message.setText(text)
        self.build_message.setStyleSheet("color: #1a5a1a;" if level == "info"
                                         else "color: #b00000;")

    def _rebuild(self, study, note, done):
        """Prepare a changed copy of the target study (``note`` meanwhile, ``done`` once
        loaded); the loaded one stays until it is ready, and for good if it is refused."""
        self._show_build_message(note)
        self._start_load(study)
        self._build_note, self._derived = done, True
        self.build_busy.setVisible(True)

    def static_dialog(self):
        study = self._target()
        if study is None:
            return
        where = study.resolve("static") or study.resolve("trial")
        path, _ = QFileDialog.getOpenFileName(
            self, "Choose the static (calibration) trial",
            os.path.dirname(str(where)) if where and where != "trial" else "", STATIC_FILTER)
        if path:
            self.attach_static(path)

    def attach_static(self, path):
        """Prepare the study again with ``path`` as its static trial: the model is built
        from the static's landmarks (the route becomes "static").

        Returns False when there is no study to attach it to.
        """
        study = self._target()
        if study is None:
            return False
        new = copy.deepcopy(study)
        s = new.settings
        s["static"] = os.path.abspath(os.fspath(path))
        note = f"Preparing the study with the static trial {os.path.basename(path)}…"
        if s["model_building"]["route"] == "reference":
            s["model_building"]["route"] = "static"
            note += " (the model is built from its landmarks, no longer from the reference)"
        self._rebuild(new, note, f"Static trial {os.path.basename(path)} attached: the model "
                      "is built from its landmarks.")
        return True

    def clear_static(self):
        """Prepare the study again without its static trial."""
        study = self._target()
        if study is None or not study.settings["static"]:
            return False
        new = copy.deepcopy(study)
        new.settings["static"] = None
        self._rebuild(new, "Preparing the study without a static trial…",
                      "Static trial cleared.")
        return True

    def set_marker_set(self, spec):
        """Prepare the study again with a marker set: None (detected from the labels),
        ``"preset:NAME"`` or a marker-set file (checked first: a bad file is one message
        and nothing is prepared)."""
        from solver.trials.marker_sets import MarkerSet
        from solver.trials.trial import TrialError

        study = self._target()
        if study is None:
            return False
        if spec is not None and not str(spec).startswith("preset:"):
            try:
                name = MarkerSet.load(spec).name
            except TrialError as err:
                self.show_error(str(err))
                self._fill_build()
                return False
            spec = os.path.abspath(os.fspath(spec))
        else:
            name = "detected from the labels" if spec is None else \
                _preset(spec[len("preset:"):]).name
        if spec == study.settings["marker_set"]:
            return False
        new = copy.deepcopy(study)
        new.settings["marker_set"] = spec
        self._rebuild(new, f"Preparing the study with the marker set {name}…",
                      f"Marker set: {name}.")
        return True

    def set_side(self, side):
        """Prepare the study again for the ``side`` knee (None: the file's default)."""
        study = self._target()
        if study is None or side == study.settings["side"]:
            return False
        new = copy.deepcopy(study)
        new.settings["side"] = side
        self._rebuild(new, f"Preparing the study for the {side or 'default'} knee…",
                      f"Knee: {side or 'the file default'}.")
        return True

    def _marker_set_chosen(self, index):
        data = self.marker_set_combo.itemData(index)
        if data == _FROM_FILE:
            study = self._target()
            where = study.resolve("trial") if study is not None else ""
            path, _ = QFileDialog.getOpenFileName(
                self, "Choose a marker-set file", os.path.dirname(str(where or "")),
                "Marker set (*.json);;All (*)")
            if not path:
                self._fill_build()
                return
            data = path
        if not self.set_marker_set(data):
            self._fill_build()

    def _side_chosen(self, index):
        self.set_side(self.side_combo.itemData(index))

    # ================================================== subject measurements
    @staticmethod
    def _file_subject(trial):
        """The measurements the trial file gives: {study key: (mm or None, where)}."""
        # The solver's own lookup (side letters, both legs' mean, BTS names), so the
        # placeholder is the value preparing will use.
        from solver.trials.marker_sets import SUBJECT_FIELDS, _subject_value
        from solver.trials.trial import TrialError

        out = {}
        if trial is None:
            return out
        for key, (study_key, _names, _bounds) in SUBJECT_FIELDS.items():
            try:
                v, where = _subject_value(trial, key, trial.side, None)
            except TrialError as err:
                v, where = None, f"the file's {err.field} is not plausible"
            out[study_key] = (v, where if v is not None else where.replace(
                f"the study field subject.{study_key} or ", ""))
        return out

    def _computes_centres(self, study):
        """Whether the target's marker set computes joint centres (from measurements)."""
        ms = self._marker_set_in_use(study) if study is not None else None
        if ms is None:
            return False
        alternatives = [a for v in ms.landmarks.values()
                        for a in (v if isinstance(v, list) else [v])]
        return any(isinstance(a, dict) and a.get("method") in _MEASURED for a in alternatives)

    def _fill_subject(self, study, trial):
        """Placeholders from the target trial, texts from the target study (unless the
        user is typing), the highlighted field and the summary. Shown when the marker
        set computes joint centres, a measurement is given or one is asked for."""
        given = study.settings["subject"] if study is not None else {}
        self.subject_box.setVisible(study is not None and (
            self._subject_bad is not None or any(v is not None for v in given.values())
            or self._computes_centres(study)))
        file_values = self._file_subject(trial)
        for key, edit in self.subject_edits.items():
            v, where = file_values.get(key, (None, ""))
            edit.setPlaceholderText(f"from the file: {v:g}" if v is not None else
                                    "not in the file" if trial is not None else "")
            lo_hi = edit.toolTip().split("\n", 1)[0]
            edit.setToolTip(lo_hi + (f"\nFile: {v:g} mm ({where})" if v is not None else
                                     f"\nFile: none ({where})" if where else ""))
            if not self._subject_dirty:
                x = given.get(key)
                edit.setText("" if x is None else f"{x:g}")
            edit.setEnabled(study is not None)
        self.subject_apply.setEnabled(study is not None)
        self._mark_subject(self._subject_bad)
        here = [f"{self._subject_titles[k].lower()} {v:g} mm" for k, v in given.items()
                if v is not None]
        n_file = sum(v is not None for v, _ in file_values.values())
        self.subject_summary.setText(
            ("Given here: " + ", ".join(here) + "; the others from the file." if here else
             "All from the file" + (f" ({n_file} of {len(self.subject_edits)} in it)"
                                    if trial is not None else "") + ".")
            + " Used for the joint centres the marker set computes.")
        if here or self._subject_bad:
            self.subject_toggle.setChecked(True)

    def _toggle_subject(self, shown):
        self.subject_toggle.setArrowType(Qt.DownArrow if shown else Qt.RightArrow)
        self.subject_body.setVisible(shown)

    def _mark_subject(self, key):
        for k, edit in self.subject_edits.items():
            edit.setStyleSheet("border: 1px solid #d00000; background: #fff0f0;"
                               if k == key else "")

    def _show_subject_message(self, text, level="info"):
        self.subject_message.setVisible(bool(text))
        self.subject_message.setText(text)
        self.subject_message.setStyleSheet("color: #1a5a1a;" if level == "info"
                                           else "color: #b00000;")

    def _subject_edited(self, *_):
        self._subject_dirty = True

    def _show_subject_field(self, key):
        """Open the measurements, highlight ``key``'s field and scroll to it."""
        self._subject_bad = key
        self.subject_toggle.setChecked(True)
        self._mark_subject(key)
        edit = self.subject_edits[key]
        self._scroll.ensureWidgetVisible(edit)
        edit.setFocus()

    def subject_from_fields(self):
        """The ``subject`` settings the fields describe, checked as a study is.

        Returns
        -------
        subject : dict or None
            {study key: mm or None (from the file)}; None when a value is refused.
        error : TrialError or None
            Naming the study (or trial) file, ``subject.<key>`` and the bounds.
        """
        from solver.trials.trial import TrialError

        study = self._target()
        values = {}
        for key, edit in self.subject_edits.items():
            text = edit.text().strip()
            if not text:
                values[key] = None
                continue
            number = re.sub(r"\s*mm$", "", text, flags=re.IGNORECASE).replace(",", ".")
            try:
                values[key] = float(number)
            except ValueError:
                values[key] = text  # the schema says what was expected
        new = copy.deepcopy(study)
        new.settings["subject"] = values
        try:
            new.check()
        except TrialError as err:
            where = study.path or str(study.resolve("trial"))
            problem = err.problem + ("; leave it empty for the file's value"
                                     if err.field.startswith("subject.") else "")
            return None, TrialError(where, err.field, problem)
        return new.settings["subject"], None

    def apply_subject(self):
        """Prepare the target study again with the measurements typed (checked first: a
        bad value is one message under the fields, its field highlighted, and nothing is
        prepared). Returns whether a study is being prepared."""
        study = self._target()
        if study is None:
            return False
        values, err = self.subject_from_fields()
        if err is not None:
            key = err.field.split(".", 1)[1] if err.field.startswith("subject.") else None
            self._show_subject_message(str(err).rstrip(".") + ". Nothing was changed.",
                                       "error")
            if key in self.subject_edits:
                self._show_subject_field(key)
            return False
        if values == study.settings["subject"]:
            self._subject_dirty = False
            self._show_subject_message("These are the measurements in use.", "info")
            return False
        new = copy.deepcopy(study)
        new.settings["subject"] = values
        here = [f"{self._subject_titles[k].lower()} {v:g} mm" for k, v in values.items()
                if v is not None]
        done = ("Subject measurements: " + ", ".join(here) + "; the others from the file."
                if here else "Subject measurements: all from the file.")
        self._subject_bad = None
        self._mark_subject(None)
        self._show_subject_message("")
        # Said under the measurements once loaded, not twice.
        self._rebuild(new, "Preparing the study with the subject measurements…", "")
        self._subject_note = done
        return True

    def revert_subject(self):
        """Show the target study's measurements again (typed text dropped)."""
        self._subject_dirty, self._subject_bad = False, None
        self._show_subject_message("")
        self._fill_subject(self._target(), self._target_trial())

    # =========================================================== marker sets
    def map_markers(self):
        """Open the marker-set dialog for the trial that needs one, then reload."""
        study = self._map_study
        if study is None:
            return
        if self._map_trial is not None:
            self._ask_and_reload(study, self._map_trial)
            return
        from solver.trials.load import load_trial

        path, side = study.resolve("trial"), study.settings["side"]
        self.map_button.setEnabled(False)
        self.state.runner.start(TASK_MAP, lambda progress, cancel: (
            study, load_trial(path, side=side)))

    def _ask_and_reload(self, study, trial):
        from ..dialogs.marker_set_dialog import MarkerSetDialog

        dlg = MarkerSetDialog(trial, self)
        try:
            if dlg.exec() != QDialog.Accepted or dlg.marker_set is None:
                self._update_map_button()
                return None
            ms, side = dlg.marker_set, dlg.side()
        finally:
            dlg.deleteLater()
        new = copy.deepcopy(study)
        s = new.settings
        s["marker_set"] = ms.source
        if side != trial.side:
            s["side"] = side
        notes = [f"Marker set saved to {ms.source}."]
        if (not s["static"] and s["reference"] is None and trial.reference is None
                and s["model_building"]["route"] == "auto"):
            # Neither a static trial nor reference poses: build the segments from this
            # trial's own landmarks.
            s["model_building"]["route"] = "static"
            notes.append("No static trial and no reference: the segments are built from "
                         "this trial's landmarks.")
        self.state.sig_message.emit("info", " ".join(notes))
        self._start_load(new)
        return ms

    def _on_task_done(self, name, result):
        if name == TASK_FULL:
            file, trial = result
            self._full = {"file": file, "frames": trial.n_frames, "time": np.array(trial.time),
                          "events": list(trial.events), "rate": trial.rate}
            if self.state.prepared is not None:
                self._show_conditioning()
        elif name == TASK_MAP:
            study, trial = result
            self._ask_and_reload(study, trial)
        elif name == TASK_PROBE:
            study, trial = result
            if study is not self._refused:
                return  # superseded
            if trial is None:
                # Unreadable: nothing here can mend it; the controls speak of the loaded
                # study again (the refusal stays shown).
                self._refused = None
                p = self.state.prepared
                self._map_study, self._map_trial = (
                    (self.state.study, p.trial) if p is not None and p.trial.markers.shape[1]
                    else (None, None))
            else:
                self._refused_trial = trial
                self._map_study, self._map_trial = ((study, trial) if trial.markers.shape[1]
                                                    else (None, None))
            self._update_map_button()
            self._fill_build()

    def _on_task_cancelled(self, name):
        if name == "load" and not self.state.runner.is_running("load"):
            self.build_busy.setVisible(False)

    def _probe(self, study):
        """Read a refused study's trial in the background (TASK_PROBE); an unreadable
        one gives None, never a second message."""
        from solver.trials.load import load_trial

        path, side = study.resolve("trial"), study.settings["side"]

        def task(progress, cancel):
            try:
                return study, load_trial(path, side=side)
            except Exception:  # noqa: BLE001 - the refusal is already shown, once
                return study, None

        self.state.runner.start(TASK_PROBE, task)

    def _load_full(self, study):
        """Read the uncropped trial in the background (frame range and events of the
        window controls when the study itself is cropped)."""
        from solver.trials.load import load_trial

        path, side = study.resolve("trial"), study.settings["side"]
        self.state.runner.start(TASK_FULL, lambda progress, cancel: (
            path, load_trial(path, side=side)))
