"""The artefact made visible and live: a synthetic trial's STA controls and table.

Shown in the trial dock for a synthetic study KneeMKO generated (it has a truth and
its files record the generator settings, :func:`solver.synthetic.demo.recorded_settings`),
hidden for any other study. Its controls are the artefact's amplitude, its thigh/shank
split and its parts (translation, rotation, deformation; knee-flexion- and hip-driven,
:mod:`solver.synthetic.sta`). A change, once the controls have been still for
:data:`DEBOUNCE_MS`, generates the trial again with the same seed and every other
setting in a worker (a newer change supersedes an older one), into a new session folder
of KneeMKO's (:func:`app.dialogs.synthetic_dialog.session_dir`, never a user's folder),
loads it keeping the study's other settings (the chosen models, w, U0, S ...) and the
time cursor, and solves the chosen models again.

The table has one row per marker: its segment, its peak and RMS artefact over the trial
and its artefact at the time cursor (mm; the distance between the measured marker and
where it would be without STA, noise included), sortable by any column. Selecting rows
highlights the marker (:mod:`app.panels.highlight`; the 3D scene rings it).
"""

from __future__ import annotations

import copy
import os
import shutil
import warnings

import numpy as np
from PySide6.QtCore import Qt, QTimer
from PySide6.QtWidgets import (
    QAbstractItemView,
    QCheckBox,
    QFormLayout,
    QGridLayout,
    QGroupBox,
    QHBoxLayout,
    QHeaderView,
    QLabel,
    QProgressBar,
    QSlider,
    QTableWidget,
    QTableWidgetItem,
    QVBoxLayout,
    QWidget,
)

from .highlight import marker_highlight

#: Task name in the state's runner ("trial:" tasks are the trial dock's background work:
#: a superseded one is dropped without a message).
TASK_NAME = "trial:artefact"
#: Quiet time (ms) after the last change before the trial is generated again.
DEBOUNCE_MS = 400
#: Slider steps per unit of sta_scale and of the thigh share.
STEPS = 100
#: The artefact's parts as check boxes: (label, generator setting, value, tooltip).
PARTS = (("translation", "sta_modes", "translation",
          "each segment's markers moving together (the cluster's translation)"),
         ("rotation", "sta_modes", "rotation",
          "the markers turning about their centroid (the cluster's rotation)"),
         ("deformation", "sta_modes", "deformation",
          "what is left: the markers moving relative to each other"),
         ("knee-flexion-driven", "sta_drivers", "knee",
          "the artefact that follows knee flexion (zero at the static pose's flexion)"),
         ("hip-driven", "sta_drivers", "hip", "the artefact that follows the hip angles"))
#: The generator's canonical orders (:data:`solver.synthetic.sta.STA_MODES`,
#: ``STA_DRIVERS``; not imported here: that module imports scipy).
ORDER = {"sta_modes": ("translation", "rotation", "deformation"),
         "sta_drivers": ("hip", "knee")}
#: Table columns (the numbers are mm; the caption above the table says so).
COLUMNS = ("Marker", "Segment", "Peak", "RMS", "Now")
COLUMN_TIPS = ("Marker label", "The segment it is on",
               "Largest artefact over the trial (mm)", "RMS artefact over the trial (mm)",
               "Artefact at the time cursor (mm)")


class _Number(QTableWidgetItem):
    """A table cell showing a number with one decimal and sorting by its value."""

    def __init__(self, value=np.nan):
        super().__init__()
        self.setTextAlignment(Qt.AlignRight | Qt.AlignVCenter)
        self.set(value)

    def set(self, value):
        self.value = float(value)
        self.setText("–" if not np.isfinite(self.value) else f"{self.value:.1f}")

    def __lt__(self, other):
        a, b = self.value, getattr(other, "value", np.nan)
        # Missing values sort last whichever way.
        return (a < b) if np.isfinite(a) and np.isfinite(b) else np.isfinite(a)


def artefact_norms(prepared):
    """Distance (mm) between each measured marker and where it would be without STA.

    Parameters
    ----------
    prepared : solver.study.run.Prepared
        With a truth holding the STA-free markers (``truth["markers"]``).

    Returns
    -------
    array (F, m) or None
        At the solve frames, model marker order; NaN where a marker is missing; None
        without STA-free markers.
    """
    truth = getattr(prepared, "truth", None) or {}
    if truth.get("markers") is None:
        return None
    from solver.trials.trial import interpolate_to

    clean = interpolate_to(truth["time"], truth["markers"], prepared.time_solve)
    return 1000.0 * np.linalg.norm(np.asarray(prepared.markers) - clean, axis=-1)


def _nearest(t_from, t_to):
    """Index into ``t_from`` nearest to each time of ``t_to``."""
    t_from, t_to = np.asarray(t_from, float), np.asarray(t_to, float)
    if len(t_from) < 2:
        return np.zeros(len(t_to), dtype=int)
    i = np.clip(np.searchsorted(t_from, t_to), 1, len(t_from) - 1)
    return np.where(np.abs(t_to - t_from[i - 1]) <= np.abs(t_from[i] - t_to), i - 1, i)


class ArtefactPanel(QGroupBox):
    """Live STA controls and the per-marker STA table of a synthetic study."""

    def __init__(self, state, parent=None):
        super().__init__("Soft tissue artefact (synthetic trial)", parent)
        self.state = state
        #: The generator settings of the loaded study (None: not a synthetic one).
        self.settings = None
        self.norms = None  # (F, m) mm of the loaded trial
        self._solve_of = np.zeros(0, dtype=int)  # comparison frame -> solve frame
        self._now = []  # the "Now" cells, marker order
        self._folder = None  # the folder of the latest generation
        self._made = set()  # every folder this panel made (kept until the session ends)
        self._time = 0  # time cursor to restore after the load
        self._base = None  # the study a generation started from
        self._marker = ""  # the marker highlighted when the generation was loaded
        self._loading = False
        self._build()
        self._timer = QTimer(self)
        self._timer.setSingleShot(True)
        self._timer.setInterval(DEBOUNCE_MS)
        self._timer.timeout.connect(self.regenerate)
        self._hub = marker_highlight(state)
        s = state
        s.sig_study_loaded.connect(self._on_loaded)
        s.sig_time.connect(self._on_time)
        s.runner.sig_done.connect(self._on_done)
        s.runner.sig_failed.connect(self._on_failed)
        s.runner.sig_cancelled.connect(self._on_cancelled)
        self.setVisible(False)
        if s.prepared is not None:
            self._on_loaded()

    # ---------------------------------------------------------------- layout
    def _build(self):
        self.sta = QSlider(Qt.Horizontal)
        self.sta.setRange(0, 2 * STEPS)
        self.sta.setPageStep(25)
        self.sta.setToolTip("Multiplies the artefact: 0 none, 1 the literature's amplitude")
        self.sta_label = QLabel()
        self.sta_label.setMinimumWidth(48)
        self.split = QSlider(Qt.Horizontal)
        self.split.setRange(0, STEPS)
        self.split.setPageStep(10)
        self.split.setToolTip("The thigh's share: left the shank's artefact only, middle "
                              "both in full, right the thigh's only")
        self.split_label = QLabel()
        self.split_label.setMinimumWidth(48)
        form = QFormLayout()
        for title, slider, label in (("Amplitude", self.sta, self.sta_label),
                                     ("Shank ◀ ▶ thigh", self.split, self.split_label)):
            row = QWidget()
            rl = QHBoxLayout(row)
            rl.setContentsMargins(0, 0, 0, 0)
            rl.addWidget(slider, 1)
            rl.addWidget(label)
            form.addRow(title, row)
        self.parts = {}
        grid = QGridLayout()
        grid.setContentsMargins(0, 0, 0, 0)
        for k, (text, key, value, tip) in enumerate(PARTS):
            box = QCheckBox(text)
            box.setToolTip(tip)
            box.setChecked(True)
            self.parts[(key, value)] = box
            grid.addWidget(box, k // 3 if key == "sta_modes" else 1, k % 3 if key ==
                           "sta_modes" else k - 3)
        self.status = QLabel()
        self.status.setWordWrap(True)
        self.status.setStyleSheet("color: #444;")
        self.status.setTextInteractionFlags(Qt.TextSelectableByMouse)
        self.busy = QProgressBar()
        self.busy.setRange(0, 0)
        self.busy.setMaximumHeight(8)
        self.busy.setTextVisible(False)
        self.busy.setVisible(False)
        self.caption = QLabel("STA per marker (mm): measured minus without STA")
        self.caption.setStyleSheet("color: #444;")
        self.table = QTableWidget(0, len(COLUMNS))
        self.table.setHorizontalHeaderLabels(COLUMNS)
        for c, tip in enumerate(COLUMN_TIPS):
            self.table.horizontalHeaderItem(c).setToolTip(tip)
        self.table.verticalHeader().setVisible(False)
        # Compact rows, every row shown (the trial dock scrolls, not the table).
        self.table.verticalHeader().setDefaultSectionSize(self.fontMetrics().height() + 6)
        self.table.setHorizontalScrollBarPolicy(Qt.ScrollBarAlwaysOff)
        self.table.setVerticalScrollBarPolicy(Qt.ScrollBarAlwaysOff)
        self.table.setEditTriggers(QAbstractItemView.NoEditTriggers)
        self.table.setSelectionBehavior(QAbstractItemView.SelectRows)
        self.table.setSelectionMode(QAbstractItemView.SingleSelection)
        self.table.setSortingEnabled(True)
        self.table.sortItems(2, Qt.DescendingOrder)  # the markers that move most first
        self.table.horizontalHeader().setSectionResizeMode(QHeaderView.Stretch)
        self.table.setToolTip("Each marker's artefact: the distance between the measured "
                              "marker and where it would be without STA (noise included). "
                              "Select a row to see the marker in the 3D view.")
        self.table.itemSelectionChanged.connect(self._row_selected)
        lay = QVBoxLayout(self)
        lay.setContentsMargins(6, 6, 6, 6)
        lay.addLayout(form)
        lay.addLayout(grid)
        lay.addWidget(self.busy)
        lay.addWidget(self.status)
        lay.addWidget(self.caption)
        lay.addWidget(self.table)
        for w in (self.sta, self.split):
            w.valueChanged.connect(self._labels)
            w.valueChanged.connect(self._changed)
        for box in self.parts.values():
            box.toggled.connect(self._changed)
        self._labels()

    def _labels(self):
        self.sta_label.setText(f"{self.sta.value() / STEPS:.2f}")
        self.split_label.setText(f"{self.split.value() / STEPS:.2f}")

    # ---------------------------------------------------------------- values
    def values(self):
        """The artefact settings the controls ask for (``make_demo`` keywords)."""
        pick = {key: tuple(v for v in order if self.parts[(key, v)].isChecked())
                for key, order in ORDER.items()}
        return dict(sta_scale=self.sta.value() / STEPS, sta_split=self.split.value() / STEPS,
                    **pick)

    def set_values(self, sta_scale=None, sta_split=None, sta_modes=None, sta_drivers=None):
        """Set controls (a change regenerates, as by hand); None leaves one as it is."""
        if sta_scale is not None:
            self.sta.setMaximum(max(self.sta.maximum(), int(np.ceil(sta_scale * STEPS))))
            self.sta.setValue(int(round(float(sta_scale) * STEPS)))
        if sta_split is not None:
            self.split.setValue(int(round(float(sta_split) * STEPS)))
        for key, chosen in (("sta_modes", sta_modes), ("sta_drivers", sta_drivers)):
            if chosen is not None:
                for (k, v), box in self.parts.items():
                    if k == key:
                        box.setChecked(v in chosen)

    def _show_settings(self, s):
        widgets = [self.sta, self.split, *self.parts.values()]
        for w in widgets:
            w.blockSignals(True)
        try:
            self.set_values(s["sta_scale"], s["sta_split"], s["sta_modes"], s["sta_drivers"])
        finally:
            for w in widgets:
                w.blockSignals(False)
        self._labels()

    def _wanted(self):
        """The generator settings the controls ask for (None: nothing to generate)."""
        if self.settings is None:
            return None
        return {**self.settings, **self.values()}

    def _changed(self, *_):
        if self.settings is None:
            return
        busy = self._loading or self.state.runner.is_running(TASK_NAME)
        if self._wanted() == self.settings and not busy:
            self._timer.stop()  # back where it was: nothing to do
            self.status.setText("")
            return
        self._timer.start()  # (back while another trial is on its way: that one again)

    # ------------------------------------------------------------ regenerate
    def regenerate(self):
        """Generate the trial again with the controls' settings in a worker, then load
        and solve it (a newer call supersedes this one)."""
        from ..dialogs.synthetic_dialog import session_dir

        self._timer.stop()
        settings = self._wanted()
        if settings is None or self.state.study is None:
            return
        folder = session_dir()
        self._made.add(folder)
        self._folder, self._base = folder, self.state.study

        def task(progress, cancel):
            # Imported here: the generator imports scipy (the window's start does not).
            from solver.study.study_file import Study
            from solver.synthetic.demo import make_demo, marker_format

            progress(0.0, "generating the synthetic trial")
            try:
                paths = make_demo(folder, truth=True, marker_format=marker_format(settings),
                                  **settings)
                study = Study.load(paths["study.json"])
            except (ValueError, OSError) as err:  # said in the panel, not as a refusal
                shutil.rmtree(folder, ignore_errors=True)
                return folder, None, str(err)
            if cancel():
                shutil.rmtree(folder, ignore_errors=True)  # superseded: never loaded
            return folder, study, ""

        from solver.synthetic.demo import sta_parts_text

        parts = sta_parts_text(settings)
        self.status.setText(f"Generating the trial with STA {settings['sta_scale']:.2f}"
                            f"{f' ({parts})' if parts else ''}…")
        self.busy.setVisible(True)
        self.state.sig_busy.emit(True)
        self.state.runner.start(TASK_NAME, task)

    def _on_done(self, name, result):
        if name == TASK_NAME:
            folder, study, error = result
            if study is None:
                self.busy.setVisible(False)
                self.status.setText(f"Could not generate the trial: {error}")
                self._folder = None
                return
            st = self.state
            other = st.runner.is_running("load") and not self._loading
            if st.study is not self._base or other:
                # Another study was opened meanwhile: it stays, this trial is dropped.
                shutil.rmtree(folder, ignore_errors=True)
                self.busy.setVisible(False)
                self.status.setText("")
                return
            # Everything but the files and the name: models, w, U0, S, side ...
            from ..session import FILE_KEYS

            kept = {k: v for k, v in copy.deepcopy(st.settings).items()
                    if k not in FILE_KEYS + ("name",)}
            study.settings.update(kept)
            self._time, self._marker = st.time_index, self._hub.label
            self._loading = True
            self.status.setText("Loading the new trial…")
            st.load(study)
        elif name.startswith("solve:"):
            self._solved()

    def _solved(self):
        if not any(n.startswith("solve:") for n in self.state.runner.running()) and not \
                self._loading and not self.state.runner.is_running(TASK_NAME):
            self.busy.setVisible(False)
            if self.status.text().startswith("Loaded: "):
                self.status.setText(self.status.text().split(". Solving")[0] + ". Solved.")

    def _on_failed(self, name, message):
        if name == "load" and self._loading:
            self._loading, self._folder = False, None
            self.busy.setVisible(False)
            self.status.setText(f"Could not load the new trial: {message.splitlines()[0]}")
        elif name.startswith("solve:"):
            self._solved()

    def _on_cancelled(self, name):
        if name == "load" and self._loading and not self.state.runner.is_running("load"):
            self._loading = False  # another study was opened meanwhile
            self.busy.setVisible(self.state.runner.is_running(TASK_NAME))

    # ---------------------------------------------------------------- loaded
    def _ours(self, study):
        """Whether ``study`` is one this panel generated."""
        trial = study.resolve("trial") if study is not None else None
        return bool(trial and trial != "trial" and os.path.dirname(os.path.abspath(
            trial)) in {os.path.abspath(d) for d in self._made})

    def _on_loaded(self):
        st = self.state
        self.settings = None
        if st.study is not None and st.study.settings.get("truth"):
            from solver.synthetic.demo import recorded_settings

            self.settings = recorded_settings(st.study)
        self.setVisible(self.settings is not None)
        ours = self._loading and self._ours(st.study)
        if not ours:
            # Another study: the controls show what it was made with, and a generation
            # from the previous one is dropped.
            self._timer.stop()
            st.runner.cancel(TASK_NAME)
            self._loading = False
            if self.settings is not None:
                self._show_settings(self.settings)
        self._fill_table()
        if not ours:
            self.busy.setVisible(False)
            self.status.setText("")
            return
        self._loading = False
        if st.n_frames():
            st.set_time(min(self._time, st.n_frames() - 1))
        if self._marker:
            self.select_marker(self._marker)  # the marker watched stays highlighted
        if self._timer.isActive() or st.runner.is_running(TASK_NAME):
            # A newer change is on its way: solving this trial would be wasted.
            self.status.setText(f"Loaded: {st.settings.get('name', '')}; a newer change "
                                "is being generated…")
            return
        self.status.setText(f"Loaded: {st.settings.get('name', '')}. Solving "
                            f"{', '.join(st.models()) or 'no model'}…")
        st.run_models()
        self._solved()

    # ----------------------------------------------------------------- table
    def _fill_table(self):
        st, p = self.state, self.state.prepared
        self.table.setSortingEnabled(False)
        self.table.clearSelection()
        self.table.setRowCount(0)
        self._now = []
        self.norms = artefact_norms(p) if (p is not None and self.settings is not None) \
            else None
        if self.norms is None:
            self.table.setSortingEnabled(True)
            self._fit_height()
            return
        n = self.norms
        with warnings.catch_warnings():  # a marker missing throughout: NaN, quietly
            warnings.simplefilter("ignore", RuntimeWarning)
            peak = np.nanmax(n, axis=0)
            rms = np.sqrt(np.nanmean(n**2, axis=0))
        self._solve_of = _nearest(p.time_solve, p.time_compare)
        names = list(p.model.marker_names)
        segs = np.asarray(p.model.marker_segment)
        self.table.setRowCount(len(names))
        for j, label in enumerate(names):
            self.table.setItem(j, 0, QTableWidgetItem(label))
            self.table.setItem(j, 1, QTableWidgetItem(("thigh", "shank")[int(segs[j])]))
            self.table.setItem(j, 2, _Number(peak[j]))
            self.table.setItem(j, 3, _Number(rms[j]))
            now = _Number()
            self.table.setItem(j, 4, now)
            self._now.append(now)
        self._update_now(st.time_index)
        self.table.setSortingEnabled(True)
        self._fit_height()

    def _fit_height(self):
        """As tall as its rows: the dock scrolls, a table scrolling inside it would not
        show its last markers."""
        t = self.table
        h = t.horizontalHeader().height() + t.verticalHeader().length() + 2 * t.frameWidth()
        t.setFixedHeight(h)

    def _update_now(self, index):
        if self.norms is None or not len(self._solve_of):
            return
        k = int(self._solve_of[int(np.clip(index, 0, len(self._solve_of) - 1))])
        sorting = self.table.isSortingEnabled()
        self.table.setSortingEnabled(False)  # rows stay put while their cells change
        for j, item in enumerate(self._now):
            item.set(self.norms[k, j])
        self.table.setSortingEnabled(sorting)  # ... then follow the sort again

    def _on_time(self, index):
        if self.settings is not None:
            self._update_now(index)

    def rows(self):
        """The table as shown: [(label, segment, peak, rms, now)], in display order."""
        out = []
        for r in range(self.table.rowCount()):
            label, seg = self.table.item(r, 0).text(), self.table.item(r, 1).text()
            out.append((label, seg, *(self.table.item(r, c).value for c in (2, 3, 4))))
        return out

    def _row_selected(self):
        rows = {i.row() for i in self.table.selectedItems()}
        label = self.table.item(min(rows), 0).text() if rows else ""
        self._hub.set(label)

    def select_marker(self, label):
        """Select the row of marker ``label`` (highlighting it)."""
        for r in range(self.table.rowCount()):
            if self.table.item(r, 0).text() == label:
                self.table.selectRow(r)
                return True
        return False

