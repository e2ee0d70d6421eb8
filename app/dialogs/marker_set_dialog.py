"""Make a marker set for a file whose labels match no preset.

The dialog lists the file's labels, each with a choice (ignore / thigh / shank), the
landmark roles as combo boxes of labels, a preview of the markers in two projections
coloured by assignment, and writes a marker-set JSON file (the format of
:mod:`solver.trials.marker_sets`) that the study then names.

Hook: :func:`ask_marker_set`.
"""

from __future__ import annotations

import os
import re

import numpy as np
import pyqtgraph as pg
from PySide6.QtCore import Qt, Signal
from PySide6.QtGui import QColor
from PySide6.QtWidgets import (
    QAbstractItemView,
    QComboBox,
    QDialog,
    QDialogButtonBox,
    QDoubleSpinBox,
    QFileDialog,
    QFormLayout,
    QFrame,
    QGroupBox,
    QHBoxLayout,
    QHeaderView,
    QLabel,
    QLineEdit,
    QPushButton,
    QScrollArea,
    QSplitter,
    QTableWidget,
    QTableWidgetItem,
    QVBoxLayout,
    QWidget,
)

from solver.trials.marker_sets import (
    FORMAT,
    LANDMARK_ROLES,
    MarkerSet,
    find_preset,
    plain_label,
)
from solver.trials.trial import Trial, TrialError

#: The choices for each label, in combo-box order.
ASSIGNMENTS = ("ignore", "thigh", "shank")
#: Landmark roles the segments are built from (the hip centre is optional).
REQUIRED_ROLES = LANDMARK_ROLES[:4]
ROLE_TITLES = {"lateral_epicondyle": "Lateral epicondyle", "medial_epicondyle":
               "Medial epicondyle", "lateral_malleolus": "Lateral malleolus",
               "medial_malleolus": "Medial malleolus", "hip_centre": "Hip centre (optional)"}
ROLE_SHORT = {"lateral_epicondyle": "LE", "medial_epicondyle": "ME",
              "lateral_malleolus": "LM", "medial_malleolus": "MM", "hip_centre": "HC"}
#: Preview colours (colour-blind friendly: blue, orange, grey).
COLOURS = {"thigh": (0, 114, 178), "shank": (230, 159, 0), "ignore": (170, 170, 170)}
MIN_MARKERS = 3


# ------------------------------------------------------------------ helpers
def label_pattern(label):
    """The marker-set entry matching exactly ``label`` (prefix dropped, wildcards escaped)."""
    return re.sub(r"([\[\]*?])", r"[\1]", plain_label(label))


def preview_frame(markers):
    """Index of the first frame with the most markers visible (0 if there are none)."""
    markers = np.asarray(markers, float)
    if not markers.size:
        return 0
    visible = np.all(np.isfinite(markers), axis=2).sum(axis=1)
    return int(np.argmax(visible))


def projection_axes(points):
    """((horizontal, vertical) of the front view, (horizontal, vertical) of the side view).

    The vertical is the axis along which the markers spread most (Y in OpenSim files,
    Z in most C3D files); with Y vertical the views are X-Y and Z-Y.
    """
    pts = np.asarray(points, float).reshape(-1, 3)
    ok = np.all(np.isfinite(pts), axis=1)
    vertical = 1
    if ok.sum() >= 2:
        vertical = int(np.argmax(np.ptp(pts[ok], axis=0)))
    first, second = [a for a in range(3) if a != vertical]
    return (first, vertical), (second, vertical)


_SEP = r"[._\s-]?"
_SEGMENT_RULES = (("thigh", r"thigh|^th\d|^th[._\s-]|^thi|^tgh|^fem"),
                  ("shank", r"shank|^sk\d|^sh\d|^sh[._\s-]|^shk|^sha|^shn|^tib"))
_LANDMARK_RULES = (
    ("lateral_epicondyle", rf"^(le|lfe|lfc|lke|kne)$|knee{_SEP}lat|lat{_SEP}epi|epi{_SEP}lat"),
    ("medial_epicondyle", rf"^(me|mfe|mfc|mke|knm|knem)$|knee{_SEP}med|med{_SEP}epi|epi{_SEP}med"),
    ("lateral_malleolus", rf"^(lm|lma|lmal|ank)$|ankle{_SEP}lat|lat{_SEP}mal|mal{_SEP}lat"),
    ("medial_malleolus", rf"^(mm|mma|mmal|ankm|anm)$|ankle{_SEP}med|med{_SEP}mal|mal{_SEP}med"),
)


def _known(body):
    return any(re.search(p, body) for _, p in _SEGMENT_RULES + _LANDMARK_RULES)


def _side_and_body(name):
    """("r" | "l" | None, the rest) of a lower-case label: "r.thigh.upper", "lth1", "le"."""
    m = re.match(r"^(right|left)[._\s-]?(.+)$", name) or re.match(r"^([rl])[._\s-](.+)$", name)
    if m:
        return m.group(1)[0], m.group(2)
    m = re.match(r"^([rl])([a-z].*)$", name)
    if m and _known(m.group(2)):  # "rth1" is a right thigh marker, "le" is not a left "e"
        return m.group(1), m.group(2)
    return None, name


def guess_assignment(labels, side="right"):
    """A first guess from the names: ``(segment_of, landmark_of)``.

    Only markers of the chosen side (or with no side in their name) are guessed:
    "RTH1", "R.Thigh.Upper", "r_shank_2", "R.Knee.Lat", "LE"... Everything else stays
    ignored; the user checks and corrects the guess.
    """
    letter = side[0]
    segment_of, landmark_of = {}, {}
    for lab in labels:
        s, body = _side_and_body(plain_label(lab).lower())
        if s is not None and s != letter:
            continue
        for role, pat in _LANDMARK_RULES:
            if role not in landmark_of and re.search(pat, body):
                landmark_of[role] = lab
                break
        for seg, pat in _SEGMENT_RULES:
            if re.search(pat, body):
                segment_of[lab] = seg
                break
    return segment_of, landmark_of


def validate_mapping(labels, assignment, landmarks, name, markers=None):
    """Check a mapping before it is saved.

    Parameters
    ----------
    labels : sequence of str
        The file's labels.
    assignment : dict label -> "ignore" | "thigh" | "shank"
    landmarks : dict role -> label or ""
    name : str
    markers : array (F, m, 3), optional
        To refuse tracking markers that have no data at all.

    Returns
    -------
    errors : list of str
        Any of these blocks saving.
    warnings : list of str
    requires_static : bool
        Whether a static trial with the landmarks will be needed (a landmark is not
        chosen, or is not in this file).
    """
    errors, warnings = [], []
    if not str(name).strip():
        errors.append("Give the marker set a name.")
    for seg in ("thigh", "shank"):
        n = sum(1 for lab in labels if assignment.get(lab) == seg)
        if n < MIN_MARKERS:
            errors.append(f"{seg.capitalize()}: {n} marker{'s' if n != 1 else ''} assigned; "
                          f"at least {MIN_MARKERS} are needed to follow the segment.")
    if markers is not None and np.size(markers):
        empty = [lab for j, lab in enumerate(labels) if assignment.get(lab) in ("thigh", "shank")
                 and not np.isfinite(markers[:, j]).all(axis=1).any()]
        if empty:
            errors.append(f"No data in any frame for {', '.join(empty)}: set "
                          f"{'them' if len(empty) > 1 else 'it'} to ignore.")
    chosen = {r: (landmarks.get(r) or "").strip() for r in LANDMARK_ROLES}
    used = {}
    for role, lab in chosen.items():
        if lab:
            used.setdefault(lab, []).append(ROLE_TITLES[role].replace(" (optional)", "").lower())
    for lab, roles in used.items():
        if len(roles) > 1:
            errors.append(f"'{lab}' is chosen for several landmarks ({', '.join(roles)}).")
    missing = [ROLE_TITLES[r].lower() for r in REQUIRED_ROLES if not chosen[r]]
    elsewhere = [chosen[r] for r in LANDMARK_ROLES if chosen[r] and chosen[r] not in labels]
    if missing:
        warnings.append(f"No {', '.join(missing)}: the segments are built from the four "
                        "landmarks, so a static trial with them will be needed (type their "
                        "labels), unless the trial carries reference bone poses.")
    if elsewhere:
        warnings.append(f"{', '.join(elsewhere)} not in this file: a static trial with "
                        f"{'these landmarks' if len(elsewhere) > 1 else 'this landmark'} "
                        "will be needed.")
    requires_static = bool(missing) or any(chosen[r] not in labels for r in REQUIRED_ROLES
                                           if chosen[r])
    return errors, warnings, requires_static


# ------------------------------------------------------------------ preview
class MarkerPreview(pg.GraphicsLayoutWidget):
    """The markers of one frame in two projections, coloured by assignment."""

    sig_clicked = Signal(str)
    """A marker was clicked: its label."""

    def __init__(self, parent=None):
        super().__init__(parent)
        self.setBackground("w")
        self.setMinimumSize(360, 240)
        self.plots, self.scatters, self._texts = [], [], []
        for col in range(2):
            plot = self.addPlot(row=0, col=col)
            plot.setAspectLocked(True)
            plot.showGrid(x=True, y=True, alpha=0.2)
            plot.setMenuEnabled(False)
            scatter = pg.ScatterPlotItem(hoverable=True, tip=lambda x, y, data: data,
                                         hoverSize=14, pxMode=True)
            scatter.sigClicked.connect(self._clicked)
            plot.addItem(scatter)
            self.plots.append(plot)
            self.scatters.append(scatter)
        self.points = np.zeros((0, 3))
        self.labels = []

    def set_points(self, points, labels):
        self.points = np.asarray(points, float).reshape(-1, 3)
        self.labels = list(labels)
        names = "XYZ"
        self.axes = projection_axes(self.points)
        for plot, (h, v), title in zip(self.plots, self.axes, ("Front", "Side")):
            plot.setTitle(f"{title} ({names[h]}-{names[v]})", size="10pt")
            for side, axis in (("bottom", h), ("left", v)):
                plot.getAxis(side).enableAutoSIPrefix(False)
                plot.setLabel(side, f"{names[axis]} (m)")

    def update_colours(self, assignment, landmarks, selected=()):
        role_of = {lab: ROLE_SHORT[r] for r, lab in landmarks.items() if lab}
        for text in self._texts:
            text.scene() and text.getViewBox() and text.getViewBox().removeItem(text)
        for plot in self.plots:
            for text in self._texts:
                if text in plot.items:
                    plot.removeItem(text)
        self._texts = []
        ok = np.all(np.isfinite(self.points), axis=1)
        idx = np.flatnonzero(ok)
        selected = set(selected)
        for plot, scatter, (h, v) in zip(self.plots, self.scatters, self.axes):
            spots = []
            for j in idx:
                lab = self.labels[j]
                seg = assignment.get(lab, "ignore")
                colour = COLOURS[seg]
                lm = lab in role_of
                spots.append({
                    "pos": (self.points[j, h], self.points[j, v]), "data": lab,
                    "size": 13 if (lm or lab in selected) else (9 if seg != "ignore" else 6),
                    "symbol": "d" if lm else "o",
                    "brush": pg.mkBrush(*colour, 255 if seg != "ignore" else 140),
                    "pen": pg.mkPen("k", width=2) if lab in selected else
                    (pg.mkPen("k", width=1) if lm else pg.mkPen(None))})
                if lm:
                    t = pg.TextItem(role_of[lab], color=(0, 0, 0), anchor=(-0.2, 0.5))
                    t.setPos(self.points[j, h], self.points[j, v])
                    plot.addItem(t)
                    self._texts.append(t)
            scatter.setData(spots=spots)

    def fit(self, labels=()):
        """Frame the given markers (all markers when fewer than 3 are given)."""
        idx = [j for j, lab in enumerate(self.labels) if lab in set(labels)]
        pts = self.points[idx] if len(idx) >= 3 else self.points
        pts = pts[np.all(np.isfinite(pts), axis=1)]
        if not len(pts):
            return
        for plot, (h, v) in zip(self.plots, self.axes):
            lo, hi = pts[:, [h, v]].min(axis=0), pts[:, [h, v]].max(axis=0)
            pad = 0.15 * max(float(np.max(hi - lo)), 0.05)
            plot.setRange(xRange=(lo[0] - pad, hi[0] + pad), yRange=(lo[1] - pad, hi[1] + pad),
                          padding=0)

    def _clicked(self, _scatter, points, _event=None):
        if len(points):
            self.sig_clicked.emit(str(points[0].data()))


# ------------------------------------------------------------------- dialog
class MarkerSetDialog(QDialog):
    """Map a file's labels to thigh, shank and landmark roles, and save a marker set.

    Parameters
    ----------
    trial : Trial
        The loaded file (labels and marker positions; segments not needed).
    parent : QWidget, optional
    path : str, optional
        Where to save; default ``<trial file>.markerset.json`` beside the trial.

    Attributes
    ----------
    marker_set : MarkerSet or None
        The saved marker set (``source`` is the file written), after Save.
    """

    def __init__(self, trial: Trial, parent=None, path=None):
        super().__init__(parent)
        self.trial = trial
        self.marker_set: MarkerSet | None = None
        self.setWindowTitle("Map markers to segments")
        self.setObjectName("marker_set_dialog")
        self.setSizeGripEnabled(True)
        self._combos: dict[str, QComboBox] = {}
        self._building = True
        labels = list(trial.labels)
        k = preview_frame(trial.markers)
        self._frame = k
        self._points = trial.markers[k] if trial.n_frames else np.zeros((len(labels), 3))

        lay = QVBoxLayout(self)
        file = trial.provenance.file or "(no file)"
        preset = find_preset(labels, "right") or find_preset(labels, "left")
        match = ("Its labels match no marker-set preset" if preset is None else
                 f"The preset '{preset.name}' matches its labels; to use another mapping")
        intro = QLabel(
            f"<b>{_esc(os.path.basename(file))}</b> — {len(labels)} markers, {trial.n_frames} "
            f"frames. {_esc(match)}: say which markers follow the thigh and the shank (at "
            "least 3 each), and which are the anatomical landmarks the segments are built "
            "from.")
        intro.setWordWrap(True)
        intro.setToolTip(file)
        lay.addWidget(intro)

        split = QSplitter(Qt.Horizontal)
        lay.addWidget(split, 1)

        # Left: the labels, with a filter and buttons to assign the selection.
        left = QWidget()
        ll = QVBoxLayout(left)
        ll.setContentsMargins(0, 0, 0, 0)
        self.filter_edit = QLineEdit()
        self.filter_edit.setPlaceholderText("Filter labels…")
        self.filter_edit.setClearButtonEnabled(True)
        self.filter_edit.textChanged.connect(self._filter)
        ll.addWidget(self.filter_edit)
        self.table = QTableWidget(len(labels), 3)
        self.table.setHorizontalHeaderLabels(["Label", "Segment", "Visible"])
        self.table.verticalHeader().setVisible(False)
        self.table.setSelectionBehavior(QAbstractItemView.SelectRows)
        self.table.setEditTriggers(QAbstractItemView.NoEditTriggers)
        hh = self.table.horizontalHeader()
        hh.setSectionResizeMode(0, QHeaderView.Stretch)
        hh.setSectionResizeMode(1, QHeaderView.ResizeToContents)
        hh.setSectionResizeMode(2, QHeaderView.ResizeToContents)
        visible = (np.all(np.isfinite(trial.markers), axis=2).mean(axis=0) * 100
                   if trial.n_frames else np.zeros(len(labels)))
        for row, lab in enumerate(labels):
            item = QTableWidgetItem(lab)
            item.setData(Qt.UserRole, lab)
            self.table.setItem(row, 0, item)
            combo = QComboBox()
            combo.addItems(ASSIGNMENTS)
            combo.currentTextChanged.connect(self._changed)
            self.table.setCellWidget(row, 1, combo)
            self._combos[lab] = combo
            vis = QTableWidgetItem(f"{visible[row]:.0f} %")
            vis.setTextAlignment(Qt.AlignRight | Qt.AlignVCenter)
            if visible[row] == 0:
                vis.setForeground(QColor(180, 0, 0))
            self.table.setItem(row, 2, vis)
        self.table.itemSelectionChanged.connect(self._selection_changed)
        ll.addWidget(self.table, 1)
        row_btns = QHBoxLayout()
        row_btns.addWidget(QLabel("Selected:"))
        for seg in ASSIGNMENTS:
            b = QPushButton(seg.capitalize())
            b.setObjectName(f"assign_{seg}")
            b.clicked.connect(lambda _=False, s=seg: self.assign_selected(s))
            row_btns.addWidget(b)
        self.guess_button = QPushButton("Guess from names")
        self.guess_button.setToolTip("Guess thigh, shank and landmarks from the labels "
                                     "(check the result)")
        self.guess_button.clicked.connect(self.guess)
        row_btns.addStretch(1)
        row_btns.addWidget(self.guess_button)
        ll.addLayout(row_btns)
        split.addWidget(left)

        # Right: the set's name and side, landmarks (scrolled: a small screen keeps the
        # preview), then the preview, in a splitter.
        settings = QWidget()
        rl = QVBoxLayout(settings)
        rl.setContentsMargins(0, 0, 0, 0)
        form = QFormLayout()
        self.name_edit = QLineEdit(f"{os.path.splitext(os.path.basename(file))[0]} markers")
        self.name_edit.textChanged.connect(self._changed)
        form.addRow("Name", self.name_edit)
        self.side_combo = QComboBox()
        self.side_combo.addItems(["right", "left"])
        self.side_combo.setCurrentText(trial.side)
        self.side_combo.setToolTip("The knee studied (the segments' axes point to the right)")
        form.addRow("Knee", self.side_combo)
        rl.addLayout(form)

        box = QGroupBox("Anatomical landmarks")
        lform = QFormLayout(box)
        self.landmark_combos: dict[str, QComboBox] = {}
        for role in LANDMARK_ROLES:
            c = QComboBox()
            c.setEditable(True)
            c.setInsertPolicy(QComboBox.NoInsert)
            c.addItem("")
            c.addItems(labels)
            c.lineEdit().setPlaceholderText("none (type a static trial's label)")
            c.setToolTip("A label of this file, or typed: a label of the static trial")
            c.currentTextChanged.connect(self._changed)
            self.landmark_combos[role] = c
            lform.addRow(ROLE_TITLES[role], c)
        self.hip_distance = QDoubleSpinBox()
        self.hip_distance.setRange(0.05, 1.5)
        self.hip_distance.setSingleStep(0.05)
        self.hip_distance.setDecimals(2)
        self.hip_distance.setSuffix(" m")
        self.hip_distance.setValue(0.4)
        self.hip_distance.setToolTip("Without a hip centre, the thigh's proximal point lies "
                                     "this far from the knee centre towards the thigh markers")
        lform.addRow("Virtual hip distance", self.hip_distance)
        rl.addWidget(box)

        legend = QLabel(
            f"Frame {k}: <span style='color:rgb{COLOURS['thigh']}'>●</span> thigh &nbsp; "
            f"<span style='color:rgb{COLOURS['shank']}'>●</span> shank &nbsp; "
            f"<span style='color:rgb{COLOURS['ignore']}'>●</span> ignored &nbsp; "
            "◆ landmark. Click a marker to select its label.")
        legend.setWordWrap(True)
        rl.addWidget(legend)
        rl.addStretch(1)
        settings_area = QScrollArea()
        settings_area.setWidget(settings)
        settings_area.setWidgetResizable(True)
        settings_area.setFrameShape(QFrame.NoFrame)
        right = QSplitter(Qt.Vertical)
        right.setChildrenCollapsible(False)
        right.addWidget(settings_area)
        self.preview = MarkerPreview()
        self.preview.set_points(self._points, labels)
        self.preview.sig_clicked.connect(self.select_label)
        from PySide6.QtWidgets import QTabWidget

        from .marker_preview3d import MarkerPreview3D

        self.preview3d = MarkerPreview3D()
        self.preview3d.set_points(self._points, labels)
        views = QTabWidget()
        views.addTab(self.preview3d, "3D (drag to rotate)")
        views.addTab(self.preview, "Front and side")
        right.addWidget(views)
        right.setStretchFactor(1, 1)
        split.addWidget(right)
        split.setChildrenCollapsible(False)
        split.setSizes([420, 680])

        # Bottom: file, messages, buttons.
        path_row = QHBoxLayout()
        path_row.addWidget(QLabel("Save as"))
        self.path_edit = QLineEdit(path or self.default_path())
        self.path_edit.textChanged.connect(self._changed)
        path_row.addWidget(self.path_edit, 1)
        browse = QPushButton("Browse…")
        browse.clicked.connect(self.browse)
        path_row.addWidget(browse)
        lay.addLayout(path_row)
        self.messages = QLabel()
        self.messages.setObjectName("marker_set_messages")
        self.messages.setWordWrap(True)
        self.messages.setTextFormat(Qt.RichText)
        lay.addWidget(self.messages)
        self.buttons = QDialogButtonBox(QDialogButtonBox.Save | QDialogButtonBox.Cancel)
        self.buttons.accepted.connect(self.save)
        self.buttons.rejected.connect(self.reject)
        lay.addWidget(self.buttons)
        self.save_button = self.buttons.button(QDialogButtonBox.Save)

        self._building = False
        self.guess()
        self._fit_screen(parent)

    def _fit_screen(self, parent=None):
        """1100 x 760 where the screen allows, else 92% of its free area (1366 x 768
        laptops); the dialog stays resizable and its panes scroll."""
        screen = (parent.screen() if parent is not None else self.screen())
        free = screen.availableGeometry()
        self.resize(min(1100, int(0.92 * free.width())), min(760, int(0.9 * free.height())))

    # ------------------------------------------------------------- reading
    def default_path(self):
        """``<trial>.markerset.json`` beside the trial, or in the user's data folder when
        the trial's folder is read-only."""
        f = self.trial.provenance.file
        if not f:
            return ""
        folder = os.path.dirname(os.path.abspath(f))
        if not os.access(folder, os.W_OK):
            from PySide6.QtCore import QStandardPaths

            folder = os.path.join(QStandardPaths.writableLocation(
                QStandardPaths.AppDataLocation), "marker_sets")
        return os.path.join(folder, os.path.splitext(os.path.basename(f))[0]
                            + ".markerset.json")

    def assignment(self):
        """{label: "ignore" | "thigh" | "shank"}."""
        return {lab: c.currentText() for lab, c in self._combos.items()}

    def landmarks(self):
        """{role: label or ""}."""
        return {r: c.currentText().strip() for r, c in self.landmark_combos.items()}

    def side(self):
        return self.side_combo.currentText()

    def validate(self):
        """(errors, warnings, requires_static) of the current mapping."""
        errors, warnings, req = validate_mapping(self.trial.labels, self.assignment(),
                                                 self.landmarks(), self.name_edit.text(),
                                                 self.trial.markers)
        if not self.path_edit.text().strip():
            errors.append("Choose where to save the marker-set file.")
        return errors, warnings, req

    def to_dict(self):
        """The marker-set document (``solver.trials.marker_sets`` format)."""
        a = self.assignment()
        lm = self.landmarks()
        _, _, req = self.validate()
        tracking = {seg: [label_pattern(lab) for lab in self.trial.labels if a[lab] == seg]
                    for seg in ("thigh", "shank")}
        hip = ({"method": "marker", "distance_m": self.hip_distance.value()}
               if lm.get("hip_centre") else
               {"method": "virtual", "distance_m": self.hip_distance.value()})
        source = os.path.basename(self.trial.provenance.file) or "a trial"
        return {"format": FORMAT, "version": 1, "name": self.name_edit.text().strip(),
                "description": f"made with KneeMKO for {source} ({self.side()} knee)",
                "tracking": tracking,
                "landmarks": {r: (label_pattern(lm[r]) if lm[r] else None)
                              for r in LANDMARK_ROLES},
                "hip": hip, "requires_static": req}

    # ------------------------------------------------------------- editing
    def set_assignment(self, label, segment):
        self._combos[label].setCurrentText(segment)

    def set_landmark(self, role, label):
        self.landmark_combos[role].setCurrentText(label or "")

    def assign_selected(self, segment):
        rows = sorted({i.row() for i in self.table.selectedIndexes()})
        self._building = True
        for r in rows:
            self._combos[self.table.item(r, 0).data(Qt.UserRole)].setCurrentText(segment)
        self._building = False
        self._changed()

    def guess(self):
        """Fill the choices from the labels' names (only where a guess exists)."""
        seg, lm = guess_assignment(self.trial.labels, self.side())
        self._building = True
        for lab, c in self._combos.items():
            c.setCurrentText(seg.get(lab, "ignore"))
        for role, c in self.landmark_combos.items():
            c.setCurrentText(lm.get(role, ""))
        self._building = False
        self._changed()
        a, lm = self.assignment(), self.landmarks()
        self.preview.fit([lab for lab, v in a.items() if v != "ignore"]
                         + [lab for lab in lm.values() if lab])

    def select_label(self, label):
        for r in range(self.table.rowCount()):
            if self.table.item(r, 0).data(Qt.UserRole) == label:
                self.table.setRowHidden(r, False)
                self.table.selectRow(r)
                self.table.scrollToItem(self.table.item(r, 0))
                return

    def browse(self):
        path, _ = QFileDialog.getSaveFileName(self, "Save the marker set",
                                              self.path_edit.text(), "Marker set (*.json)")
        if path:
            if not path.lower().endswith(".json"):
                path += ".json"
            self.path_edit.setText(path)

    def save(self):
        """Validate, write the file, accept; on problems, say why and stay open."""
        errors, _, _ = self.validate()
        if errors:
            self._show(errors, [])
            return None
        path = os.path.abspath(self.path_edit.text().strip())
        try:
            ms = MarkerSet.from_dict(self.to_dict(), path)
            os.makedirs(os.path.dirname(path), exist_ok=True)
            ms.save(path)
        except (TrialError, OSError) as err:
            self._show([f"Could not save: {err}"], [])
            return None
        self.marker_set = ms
        self.accept()
        return ms

    # ------------------------------------------------------------ reactions
    def _filter(self, text):
        text = text.strip().lower()
        for r in range(self.table.rowCount()):
            lab = self.table.item(r, 0).text().lower()
            self.table.setRowHidden(r, bool(text) and text not in lab)

    def _selected_labels(self):
        return [self.table.item(r, 0).data(Qt.UserRole)
                for r in sorted({i.row() for i in self.table.selectedIndexes()})]

    def _selection_changed(self):
        self.preview.update_colours(self.assignment(), self.landmarks(), self._selected_labels())
        self.preview3d.update_colours(self.assignment(), self.landmarks(),
                                      self._selected_labels())

    def _changed(self, *_):
        if self._building:
            return
        errors, warnings, _ = self.validate()
        self._show(errors, warnings)
        self.save_button.setEnabled(not errors)
        a = self.assignment()
        n = {s: sum(1 for v in a.values() if v == s) for s in ("thigh", "shank")}
        self.setWindowTitle(f"Map markers to segments — thigh {n['thigh']}, "
                            f"shank {n['shank']}")
        self.preview.update_colours(a, self.landmarks(), self._selected_labels())
        self.preview3d.update_colours(a, self.landmarks(), self._selected_labels())

    def _show(self, errors, warnings):
        parts = [f"<span style='color:#b00000'>✖ {_esc(e)}</span>" for e in errors]
        parts += [f"<span style='color:#8a5a00'>⚠ {_esc(w)}</span>" for w in warnings]
        if not parts:
            parts = ["<span style='color:#1a6b1a'>✔ Ready to save.</span>"]
        self.messages.setText("<br>".join(parts))


def _esc(text):
    return (str(text).replace("&", "&amp;").replace("<", "&lt;").replace(">", "&gt;"))


def ask_marker_set(parent, trial, path=None) -> MarkerSet | None:
    """Show the dialog for ``trial``; the saved MarkerSet, or None if cancelled.

    The file written is ``result.source``.
    """
    dlg = MarkerSetDialog(trial, parent, path=path)
    try:
        if dlg.exec() == QDialog.Accepted:
            return dlg.marker_set
        return None
    finally:
        dlg.deleteLater()
