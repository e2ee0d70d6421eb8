"""The trial list of a multi-trial study (issue 13), in the trial dock above the trial panel.

The main window asks it first when a path is opened (:meth:`TrialList.open_study`: a
study file with ``trials``, or a folder of trial files), and while it is
:attr:`~TrialList.active` sends Run to :meth:`~TrialList.run_all` and Export report to
:meth:`~TrialList.export_report`. For a single-trial study it is hidden and inactive.

- Trials: add files or a folder (a folder pairs statics and references by file name as
  ``kneemko run FOLDER`` does: :func:`solver.study.multi_trial.folder_trials`), remove
  them; the labels (subject, task, condition) are edited in place and saved with the
  study (:meth:`TrialList.save_study`, the same file ``kneemko run`` reads).
- Running: :func:`~solver.study.multi_trial.run_many` in the state's task runner (so the
  toolbar's Cancel stops it and the window shows it busy), in this process, on N local
  workers or on a dask cluster at an address ("Run on", remembered with QSettings). Each
  trial shows pending / running n% / finished / done / failed (the message as its tool
  tip).
- Autosave: every edit of the list (trials added or removed, labels, the shared
  settings edited in the window) is announced by :attr:`TrialList.sig_changed`; the
  window's :class:`app.session.Autosave` then writes :meth:`TrialList.autosave_settings`
  in its own folder (never over the study file), and after a crash
  :meth:`TrialList.recover` puts the list back.
- Showing: the selected trial fills the whole window (its prepared trial and results go
  into the state with :meth:`~app.state.StudyState.show_trial`, nothing is solved again);
  a pooled row ("Pooled (all trials)", per task, per subject) shows
  :mod:`app.pooled`'s view in the Bland-Altman grid, and a click on one of its points
  shows that trial at that frame.
"""

from __future__ import annotations

import copy
import json
import os
from urllib.parse import urlsplit

from PySide6.QtCore import QSettings, Qt, Signal
from PySide6.QtGui import QFont
from PySide6.QtWidgets import (
    QAbstractItemView,
    QComboBox,
    QFileDialog,
    QHBoxLayout,
    QHeaderView,
    QLabel,
    QLineEdit,
    QProgressBar,
    QPushButton,
    QSpinBox,
    QTableWidget,
    QTableWidgetItem,
    QVBoxLayout,
    QWidget,
)

from solver.study.study_file import FORMAT, LABEL_SCHEMA, TrialEntry, trial_entries
from solver.trials.trial import TrialError

from ..workers import TaskRunner

#: Table columns; the labels (1..3) are editable.
COLUMNS = ("Trial", "Subject", "Task", "Condition", "Status")
LABELS = ("subject", "task", "condition")
#: The run's task name in the state's runner (the toolbar's Cancel stops it).
RUN_TASK = "trials"
#: The view's preparation, in the list's own runner (a failure is the list's message).
VIEW_TASK = "view"
#: Settings that are paths, relative to the study file (shared and per trial).
FILE_KEYS = ("trial", "static", "reference", "static_reference", "marker_set", "truth")
#: "Run on" choices: (key, text); remembered under ``trial_list/`` in QSettings.
RUN_ON = (("process", "this process"), ("local", "local workers"),
          ("cluster", "cluster at"))
ADDRESS_SCHEMES = ("tcp", "tls")
TRIAL_FILTER = "Trials (*.c3d *.C3D *.mat *.xml *.trc);;All (*)"
#: Settings the window edits (``sig_settings_changed`` key -> the setting): shared by
#: every trial, so an edit made while one trial is shown is the study's.
SHARED_EDITS = {"models": ("models",), "elastic.w": ("elastic", "w"),
                "elastic.U0": ("elastic", "U0"), "stiffness": ("elastic", "stiffness"),
                "parallel": ("parallel",)}


def check_address(text):
    """A dask scheduler's address, checked: ``tcp://HOST:PORT`` (or ``tls://``).

    Returns
    -------
    str
        The address, stripped.

    Raises
    ------
    TrialError
        Naming the setting and what is expected.
    """
    addr = (text or "").strip()
    problem = None
    try:
        parts = urlsplit(addr)
        port = parts.port
    except ValueError as err:
        parts, port, problem = None, None, str(err)
    if problem is None and (parts.scheme not in ADDRESS_SCHEMES or not parts.hostname
                            or port is None or parts.path not in ("", "/")
                            or parts.query or parts.fragment):
        problem = "no host and port" if addr else "empty"
    if problem is not None:
        raise TrialError(addr or "(no address)", "Run on: cluster at",
                         f"expected a dask scheduler address tcp://HOST:PORT, e.g. "
                         f"tcp://192.168.1.10:8786 ({problem})")
    return addr


def _absolute(d, folder):
    """The file settings of ``d`` made absolute against ``folder`` (in place)."""
    for key in FILE_KEYS:
        v = d.get(key)
        if isinstance(v, str) and v and v != "trial" and not v.startswith("preset:"):
            d[key] = os.path.normpath(os.path.join(folder, v))


def _relative(d, old_folder, new_folder):
    """The file settings of ``d`` made relative to ``new_folder`` (in place)."""
    for key in FILE_KEYS:
        v = d.get(key)
        if not isinstance(v, str) or not v or v == "trial" or v.startswith("preset:"):
            continue
        p = v if os.path.isabs(v) else os.path.normpath(os.path.join(old_folder, v))
        try:
            d[key] = os.path.relpath(p, new_folder)
        except ValueError:  # another drive (Windows): keep it absolute
            d[key] = p


class TrialList(QWidget):
    """The trials of a multi-trial study; hidden while the study has one trial.

    Parameters
    ----------
    state : app.state.StudyState
    parent : QWidget, optional
    """

    sig_changed = Signal(str)
    """The study changed: "opened" (as its file holds it), "edited" (unsaved changes),
    "saved", or "closed" (no multi-trial study open any more); the autosave listens."""
    #: (run token, trial name, fraction, message) from ``run_many``'s ``trial_progress``,
    #: emitted on the run's thread and delivered on the GUI thread.
    sig_trial_progress = Signal(int, str, float, str)

    def __init__(self, state, parent=None):
        super().__init__(parent)
        self.state = state
        #: True while a multi-trial study is open: Run and Export go to the list.
        self.active = False
        self.shared = {}  # the study's shared settings (the document without "trials")
        self.raw = []  # the study's "trials" entries, as the file holds them
        self.entries = []  # TrialEntry of each, from trial_entries(shared + raw)
        self.folder = "."
        self.path = None  # the study file, None until saved (files or a folder added)
        #: The last run's MultiTrialResults, or None.
        self.results = None
        #: name -> {"kind": pending|running|finished|done|failed|cancelled, "fraction",
        #: "message"}.
        self.status = {}
        self._prepared = {}  # name -> Prepared (the view's cache)
        self._rows = []  # row -> ("trial", name) | ("pooled", by, group)
        self._want = None  # the trial asked to be shown
        self._pick = None  # (trial, frame) to show once that trial is shown
        self._plan = None  # the running run: {"names", "here", "token"}
        self._presented = None  # the Study the list put into the state
        self.view_runner = TaskRunner(self, max_threads=1)
        self.view_runner.sig_done.connect(self._on_view_done)
        self.view_runner.sig_failed.connect(self._on_view_failed)
        self._build()
        r = state.runner
        r.sig_progress.connect(self._on_run_progress)
        self.sig_trial_progress.connect(self._on_trial_progress)
        self._run_token = 0
        r.sig_done.connect(self._on_run_done)
        r.sig_failed.connect(self._on_run_failed)
        r.sig_cancelled.connect(self._on_run_cancelled)
        state.sig_pick.connect(self._on_pick)
        state.sig_settings_changed.connect(self._on_settings)
        state.sig_study_loaded.connect(self._on_state_loaded)
        self.hide()

    # ------------------------------------------------------------------ layout
    def _build(self):
        lay = QVBoxLayout(self)
        lay.setContentsMargins(4, 4, 4, 4)
        lay.setSpacing(3)
        self.title = QLabel("<b>Trials</b>")
        lay.addWidget(self.title)
        row = QHBoxLayout()
        self.add_files_button = QPushButton("Add files…")
        self.add_files_button.clicked.connect(lambda: self.add_files())
        self.add_folder_button = QPushButton("Add folder…")
        self.add_folder_button.setToolTip("Every trial file of a folder; one file named "
                                          "*static* is the static of its C3D/TRC trials")
        self.add_folder_button.clicked.connect(lambda: self.add_folder())
        self.open_button = QPushButton("Open study…")
        self.open_button.clicked.connect(self._open_dialog)
        self.remove_button = QPushButton("Remove")
        self.remove_button.clicked.connect(self.remove_selected)
        for b in (self.add_files_button, self.add_folder_button, self.open_button,
                  self.remove_button):
            row.addWidget(b)
        row.addStretch(1)
        lay.addLayout(row)

        self.table = QTableWidget(0, len(COLUMNS))
        self.table.setObjectName("trial_table")
        self.table.setHorizontalHeaderLabels(COLUMNS)
        self.table.verticalHeader().setVisible(False)
        self.table.setSelectionBehavior(QAbstractItemView.SelectRows)
        self.table.setSelectionMode(QAbstractItemView.ExtendedSelection)
        head = self.table.horizontalHeader()
        head.setSectionResizeMode(QHeaderView.Interactive)
        head.setStretchLastSection(True)
        self.table.setColumnWidth(0, 150)
        for c in (1, 2, 3):
            self.table.setColumnWidth(c, 72)
        self.table.itemChanged.connect(self._on_item_changed)
        self.table.itemSelectionChanged.connect(self._on_selection)
        lay.addWidget(self.table, 1)

        run = QHBoxLayout()
        run.addWidget(QLabel("Run on:"))
        self.run_on = QComboBox()
        for key, text in RUN_ON:
            self.run_on.addItem(text, key)
        self.workers = QSpinBox()
        self.workers.setRange(1, 512)
        self.workers.setSuffix(" workers")
        self.address = QLineEdit()
        self.address.setPlaceholderText("tcp://HOST:8786")
        self.address.setToolTip("The address `dask scheduler` prints; the workers need "
                                "KneeMKO and the trial files under the same paths")
        st = QSettings("KneeMKO", "KneeMKO")
        keys = [k for k, _ in RUN_ON]
        saved = str(st.value("trial_list/run_on", "process"))
        self.run_on.setCurrentIndex(keys.index(saved) if saved in keys else 0)
        try:
            n = int(st.value("trial_list/workers", os.cpu_count() or 1))
        except (TypeError, ValueError):
            n = os.cpu_count() or 1
        self.workers.setValue(max(1, min(n, 512)))
        self.address.setText(str(st.value("trial_list/scheduler", "") or ""))
        self.run_on.currentIndexChanged.connect(self._on_run_on)
        self.workers.valueChanged.connect(self._remember)
        self.address.textChanged.connect(self._remember)
        for w in (self.run_on, self.workers, self.address):
            run.addWidget(w)
        self.cancel_button = QPushButton("Cancel")
        self.cancel_button.setEnabled(False)
        self.cancel_button.clicked.connect(self.cancel)
        run.addWidget(self.cancel_button)
        lay.addLayout(run)
        self.progress = QProgressBar()
        self.progress.setRange(0, 100)
        self.progress.setValue(0)
        self.progress.setMaximumHeight(14)
        self.progress.setTextVisible(False)
        lay.addWidget(self.progress)
        self.note = QLabel()
        self.note.setObjectName("trial_list_note")
        self.note.setWordWrap(True)
        self.note.setStyleSheet("color: #555; font-size: 8pt")
        lay.addWidget(self.note)
        self._on_run_on()

    def _on_run_on(self):
        key = self.run_on.currentData()
        self.workers.setVisible(key == "local")
        self.address.setVisible(key == "cluster")
        self._remember()

    def _remember(self):
        """Keep the "Run on" setting (QSettings); mark an address that is not valid."""
        st = QSettings("KneeMKO", "KneeMKO")
        st.setValue("trial_list/run_on", self.run_on.currentData())
        st.setValue("trial_list/workers", self.workers.value())
        st.setValue("trial_list/scheduler", self.address.text().strip())
        try:
            check_address(self.address.text())
            self.address.setStyleSheet("")
            self.address.setToolTip("The address `dask scheduler` prints")
        except TrialError as err:
            self.address.setStyleSheet("QLineEdit { border: 1px solid #c00; }")
            self.address.setToolTip(str(err))

    def run_settings(self):
        """(workers, scheduler) for ``run_many`` from "Run on"; TrialError for a bad
        address."""
        key = self.run_on.currentData()
        if key == "cluster":
            return 1, check_address(self.address.text())
        if key == "local":
            return int(self.workers.value()), None
        return 1, None

    def set_run_on(self, key, workers=None, address=None):
        """Choose where trials run ("process", "local", "cluster") (tests, scripts)."""
        if workers is not None:
            self.workers.setValue(int(workers))
        if address is not None:
            self.address.setText(address)
        self.run_on.setCurrentIndex([k for k, _ in RUN_ON].index(key))

    # ------------------------------------------------------------------ opening
    def _message(self, level, text):
        self.state.sig_message.emit(level, text)

    def _open_dialog(self):
        path, _ = QFileDialog.getOpenFileName(self, "Open a multi-trial study",
                                              self.folder, "Study (*.json)")
        if path and not self.open_study(path):
            self._message("error", f"{path} [trials]: not a multi-trial study (it has no "
                          "\"trials\"); open it with File > Open")

    def open_study(self, path):
        """Open ``path`` if it is a multi-trial study (or a folder of trials).

        Returns
        -------
        bool
            True when it was handled (opened, or refused with its message: nothing
            changed); False for anything else (the list is then hidden and inactive).
        """
        from solver.files import read_json
        from solver.study.study_file import MAX_FILE_BYTES, is_multi_trial

        path = os.fspath(path)
        if os.path.isdir(path):  # its trials as a new study (a refused folder: a message)
            if self._busy():
                return True  # refused while the trials run: their results are this study's
            return self.add_folder(path, new=True)
        if not path.lower().endswith(".json"):
            self._deactivate()
            return False
        try:
            doc = read_json(path, "study file", max_bytes=MAX_FILE_BYTES)
        except TrialError:
            self._deactivate()
            return False  # the window's own reading says why
        if not is_multi_trial(doc):
            self._deactivate()
            return False
        if self._busy():
            # Another study opened while the trials run would be given their results.
            return True
        path = os.path.abspath(path)
        folder = os.path.dirname(path)
        try:
            entries = trial_entries(doc, folder, path)
        except TrialError as err:
            self._message("error", str(err))
            return True
        self._set_study({k: v for k, v in doc.items() if k != "trials"},
                        copy.deepcopy(doc["trials"]), entries, folder, path)
        return True

    def recover(self, doc, source=None):
        """Put back a multi-trial study autosaved before a crash (its unsaved edits).

        Parameters
        ----------
        doc : dict
            :meth:`autosave_settings` as the autosave holds it (paths absolute).
        source : str, optional
            The study file it came from (Save writes there again), or None.

        Returns
        -------
        Study or None
            The first trial's single-trial study, for the window to load as it loads a
            recovered study (the list then shows it); None without trials.

        Raises
        ------
        TrialError
            A document that is not a multi-trial study, or while trials run.
        """
        from solver.study.study_file import Study

        if self.state.runner.is_running(RUN_TASK):
            raise TrialError(source or "(autosave)", "trials", "the trials are running")
        folder = os.path.dirname(source) if source else os.getcwd()
        entries = trial_entries(doc, folder, source or "")
        self._set_study({k: v for k, v in doc.items() if k != "trials"},
                        copy.deepcopy(doc["trials"]), entries, folder, source or None,
                        changed="edited", show=False)
        if not self.entries:
            return None
        e = self.entries[0]
        # Loaded by the caller (state.load): the list keeps showing it (_on_state_loaded).
        self._presented = Study(copy.deepcopy(e.study.settings), e.study.folder, "")
        self._want = e.name
        self.table.blockSignals(True)
        self.table.selectRow(0)
        self.table.blockSignals(False)
        return self._presented

    def _set_study(self, shared, raw, entries, folder, path, changed="opened", show=True):
        self.shared, self.raw, self.entries = shared, raw, entries
        self.folder, self.path = folder, path
        self.results, self._prepared, self._pick = None, {}, None
        self.status = {e.name: self._pending() for e in entries}
        self._activate(show)
        self.sig_changed.emit(changed)

    def autosave_settings(self):
        """The study document with every path absolute (what the autosave keeps: it
        opens again from anywhere)."""
        doc = self.study_document()
        _absolute(doc, self.folder)
        for t in doc["trials"]:
            _absolute(t, self.folder)
        return doc

    def _activate(self, show=True):
        self.active = True
        # Until the main window's Save study asks save_study, keep it from writing the
        # shown trial's single-trial study over a study file: it asks for a place.
        autosave = getattr(self.window(), "autosave", None)
        if autosave is not None:
            autosave.source = None
        self.show()
        self._set_title()
        self._fill_table()
        if self.entries and show:
            self.select_trial(self.entries[0].name)

    def _deactivate(self):
        if not self.active:
            return
        self.active = False
        self.hide()
        self.view_runner.cancel_all()
        if self.state.pooled is not None:
            self.state.set_pooled(None)
        self.sig_changed.emit("closed")

    def study_name(self):
        """The study's name (results, report): its ``name``, else the file's."""
        if self.shared.get("name"):
            return str(self.shared["name"])
        if self.path:
            return os.path.splitext(os.path.basename(self.path))[0]
        return "trials"

    @staticmethod
    def _pending():
        return {"kind": "pending", "fraction": 0.0, "message": ""}

    # ------------------------------------------------------------ adding trials
    def _new_shared(self):
        # kneemko run FILE... uses Study.for_trial's defaults: the neutral pose of each
        # trial's own calibration.
        return {"format": FORMAT, "name": "", "elastic": {"U0": "calibration"}}

    def _raw_for(self, path, static=None):
        d = {"trial": os.path.abspath(path)}
        if path.lower().endswith((".mat", ".xml")):
            d["reference"] = "trial"  # an ISB file carries its reference
        if static and path.lower().endswith((".c3d", ".trc")):
            d["static"] = os.path.abspath(static)
        return d

    def _unique_names(self, raws, taken):
        from solver.files import safe_file_name

        used = {safe_file_name(n, "trial") for n in taken}
        for d in raws:
            stem = os.path.splitext(os.path.basename(d["trial"]))[0]
            name, k = stem, 2
            while safe_file_name(name, "trial") in used:  # a.mat and a.xml: a, a_2
                name, k = f"{stem}_{k}", k + 1
            used.add(safe_file_name(name, "trial"))
            d["name"] = name
        return raws

    def _busy(self):
        if self.state.runner.is_running(RUN_TASK):
            self._message("warning", "the trials are running: cancel or wait before changing "
                          "the list")
            return True
        return False

    def _extend(self, raws, new, folder):
        """Add trial entries (a new study when ``new`` or no study is open)."""
        new = new or not self.active
        shared = self._new_shared() if new else self.shared
        base = [] if new else self.raw
        raws = self._unique_names(raws, [] if new else [e.name for e in self.entries])
        doc = {**shared, "trials": base + raws}
        fld = folder if new else self.folder
        try:
            entries = trial_entries(doc, fld, "" if new else (self.path or ""))
        except TrialError as err:
            self._message("error", str(err))
            return False
        if new:  # not saved anywhere yet: unsaved work from the start
            self._set_study(shared, base + raws, entries, fld, None, changed="edited")
            return True
        self.raw, self.entries = base + raws, entries
        for e in entries:
            self.status.setdefault(e.name, self._pending())
        self._fill_table()
        self.sig_changed.emit("edited")
        return True

    def add_files(self, paths=None, new=False):
        """Add trial files (a dialog when ``paths`` is None); returns whether added."""
        if self._busy():
            return False
        if paths is None:
            paths, _ = QFileDialog.getOpenFileNames(self, "Add trials", self.folder,
                                                    TRIAL_FILTER)
        paths = [os.fspath(p) for p in paths or []]
        if not paths:
            return False
        return self._extend([self._raw_for(p) for p in paths], new,
                            os.path.dirname(os.path.abspath(paths[0])))

    def add_folder(self, folder=None, new=False):
        """Add a folder's trials as ``kneemko run FOLDER`` takes them
        (:func:`~solver.study.multi_trial.folder_pairs`: statics and reference poses paired
        with trials by file name; an ISB .xml beside its .mat is the same trial); returns
        whether added."""
        from solver.study.multi_trial import folder_pairs

        if self._busy():
            return False
        if folder is None:
            folder = QFileDialog.getExistingDirectory(self, "Add a folder of trials",
                                                      self.folder)
        if not folder:
            return False
        try:
            pairs = folder_pairs(folder)
        except (TrialError, OSError) as err:
            self._message("error", str(err) if isinstance(err, TrialError) else
                          f"{folder}: the folder cannot be read ({err.strerror or err})")
            return True if new else False
        raws = []
        for pair in pairs:
            raw = self._raw_for(pair["trial"], pair["static"])
            for key in ("reference", "static_reference"):
                if pair[key] is not None:
                    raw[key] = os.path.abspath(pair[key])
            raws.append(raw)
        ok = self._extend(raws, new, os.path.abspath(folder))
        return ok or new

    def remove_selected(self):
        """Remove the selected trials from the study (their files stay)."""
        if self._busy():
            return
        names = {self._rows[i.row()][1] for i in self.table.selectionModel().selectedRows()
                 if self._rows[i.row()][0] == "trial"}
        if not names:
            return
        keep = [i for i, e in enumerate(self.entries) if e.name not in names]
        self.raw = [self.raw[i] for i in keep]
        self.entries = [self.entries[i] for i in keep]
        for n in names:
            self.status.pop(n, None)
            self._prepared.pop(n, None)
        r = self.results
        if r is not None:  # the pooled views follow the list
            r.order = [n for n in r.order if n not in names]
            for d in (r.trials, r.errors, r.scores, r.labels):
                for n in names:
                    d.pop(n, None)
        if self.state.pooled is not None:
            self.state.set_pooled(None)
        self._fill_table()
        self.sig_changed.emit("edited")
        if self.entries:
            self.select_trial(self.entries[0].name)

    # ----------------------------------------------------------------- the table
    def _fill_table(self):
        from ..pooled import group_title, groups

        t = self.table
        current = self._current_key()
        t.blockSignals(True)
        try:
            self._rows = [("trial", e.name) for e in self.entries]
            pooled = groups(self.results) if self.results is not None and \
                self.results.scores else []
            self._rows += [("pooled", by, g) for by, g in pooled]
            members = {by: self.results.pooled(by) for by in {b for b, _ in pooled}}
            t.setRowCount(len(self._rows))
            italic = QFont()
            italic.setItalic(True)
            for i, key in enumerate(self._rows):
                if key[0] == "trial":
                    e = self.entries[i]
                    cells = [e.name] + [e.labels.get(k) or "" for k in LABELS]
                    for c, text in enumerate(cells):
                        item = QTableWidgetItem(text)
                        flags = Qt.ItemIsSelectable | Qt.ItemIsEnabled
                        if c:
                            flags |= Qt.ItemIsEditable
                        item.setFlags(flags)
                        if c == 0:
                            item.setToolTip(e.study.resolve("trial") or "")
                        t.setItem(i, c, item)
                    t.setItem(i, 4, QTableWidgetItem(""))
                    t.item(i, 4).setFlags(Qt.ItemIsSelectable | Qt.ItemIsEnabled)
                    self._set_status_cell(i, e.name)
                else:
                    by, g = key[1], key[2]
                    n = len(members[by][g]["trials"])
                    for c, text in enumerate([group_title(by, g), "", "", "",
                                              f"{n} trial{'' if n == 1 else 's'}"]):
                        item = QTableWidgetItem(text)
                        item.setFlags(Qt.ItemIsSelectable | Qt.ItemIsEnabled)
                        item.setFont(italic)
                        t.setItem(i, c, item)
                    t.removeCellWidget(i, 4)
            self._restore_selection(current)
        finally:
            t.blockSignals(False)

    def _restore_selection(self, key):
        if key in self._rows:
            self.table.selectRow(self._rows.index(key))

    def _current_key(self):
        rows = self.table.selectionModel().selectedRows() if self.table.rowCount() else []
        i = rows[0].row() if rows else -1
        return self._rows[i] if 0 <= i < len(self._rows) else None

    def status_text(self, name):
        """What the status column says for trial ``name``."""
        s = self.status.get(name) or self._pending()
        kind = s["kind"]
        if kind == "running":
            return f"running {int(100 * s['fraction'])}%"
        return kind

    def _set_status_cell(self, row, name):
        bar = self.table.cellWidget(row, 4)
        if not isinstance(bar, QProgressBar):
            bar = QProgressBar()
            bar.setRange(0, 100)
            bar.setMaximumHeight(18)
            self.table.setCellWidget(row, 4, bar)
        s = self.status.get(name) or self._pending()
        text = self.status_text(name)
        bar.setValue(100 if s["kind"] in ("done", "finished") else int(100 * s["fraction"]))
        bar.setFormat(text)
        colour = {"failed": "#c62828", "done": "#2e7d32", "cancelled": "#9e9e9e"}.get(
            s["kind"], "#1f5fbf")
        sheet = (f"QProgressBar::chunk {{ background: {colour}; }}"
                 "QProgressBar { text-align: center; }")
        if bar.styleSheet() != sheet:  # restyling costs: only when the status kind changes
            bar.setStyleSheet(sheet)
        if s["kind"] == "failed":
            bar.setValue(100)
        tip = s["message"] or text
        bar.setToolTip(tip)
        item = self.table.item(row, 4)
        if item is not None:
            item.setToolTip(tip)

    def _refresh_status(self, names=None):
        for i, key in enumerate(self._rows):
            if key[0] == "trial" and (names is None or key[1] in names):
                self._set_status_cell(i, key[1])

    def _on_item_changed(self, item):
        row, col = item.row(), item.column()
        if not (0 <= row < len(self.entries)) or col not in (1, 2, 3):
            return
        e, key = self.entries[row], LABELS[col - 1]
        value = item.text().strip() or None
        labels = {**e.labels, key: value}
        try:
            from solver.schema import validate

            validate({"labels": labels}, LABEL_SCHEMA, self.path or "(study)",
                     prefix=f"trials[{row}].")
        except TrialError as err:
            self._message("error", str(err))
            self.table.blockSignals(True)
            item.setText(e.labels.get(key) or "")
            self.table.blockSignals(False)
            return
        e.labels[key] = value
        self.raw[row]["labels"] = {**(self.raw[row].get("labels") or {}), key: value}
        self.sig_changed.emit("edited")
        if self.results is not None and e.name in self.results.labels:
            # Labels do not change what was solved: the pooled groups follow at once.
            self.results.labels[e.name][key] = value
            current = self._current_key()
            self._fill_table()
            if current is not None and current[0] == "pooled" and current not in self._rows:
                self.select_pooled()

    def set_label(self, name, key, value):
        """Edit a trial's label as the table does (``key``: subject, task, condition)."""
        row = [e.name for e in self.entries].index(name)
        self.table.item(row, 1 + LABELS.index(key)).setText(value or "")

    # ------------------------------------------------------------------ showing
    def _on_selection(self):
        key = self._current_key()
        if key is None:
            return
        if key[0] == "trial":
            self._show_trial(key[1])
        else:
            self._show_pooled(key[1], key[2])

    def select_trial(self, name):
        """Show trial ``name`` in the window (as selecting its row does)."""
        if self._current_key() == ("trial", name):
            self._show_trial(name)  # already selected: show it again
        else:
            self.table.selectRow(self._rows.index(("trial", name)))

    def select_pooled(self, by=None, group="all"):
        """Show a pooled view (``by``: None, "task", "subject")."""
        self.table.selectRow(self._rows.index(("pooled", by, group)))

    def _entry(self, name):
        return next(e for e in self.entries if e.name == name)

    def _show_trial(self, name):
        if self.state.pooled is not None:
            self.state.set_pooled(None)
        self._want = name
        if name in self._prepared:
            self._present(name)
            return
        study = copy.deepcopy(self._entry(name).study)
        self.note.setText(f"preparing {name}…")

        def task(progress, cancel):
            from solver.solve import SolveCancelled
            from solver.study.run import prepare

            if cancel():  # another trial was chosen meanwhile: only the last one counts
                raise SolveCancelled()
            return name, prepare(study)

        self.view_runner.start(VIEW_TASK, task)

    def _on_view_done(self, task, result):
        name, prepared = result
        self._prepared[name] = prepared
        if self._want == name and self._current_key() in (("trial", name), None):
            self._present(name)

    def _on_view_failed(self, task, message):
        # The window keeps showing the trial it showed; the list says why not this one.
        self.note.setText(f"{self._want} cannot be shown: {message.splitlines()[0]}")
        self.note.setToolTip(message)

    def _present(self, name):
        """Put trial ``name`` (prepared, with its results if it has any) in the state."""
        from solver.study.study_file import Study

        e, p = self._entry(name), self._prepared[name]
        res = self.results.trials.get(name) if self.results is not None else None
        settings = copy.deepcopy(res.settings if res is not None else e.study.settings)
        # No path: the window's autosave and Save must not take the trial for the study.
        study = Study(settings, e.study.folder, "")
        kwargs = {}
        if res is not None:
            settings["models"] = list(res.runs)
            base = None
            if res.compared_with.startswith("model:"):
                code = res.compared_with.split(":", 1)[1]
                if code not in res.runs:
                    base = next((v[1] for v in self.results.scores.get(name, {}).values()),
                                None)
            # Copies: the window may score them again (models dropped), the results stay.
            kwargs = {"runs": copy.deepcopy(res.runs), "baseline_U": base,
                      "sensitivity": res.sensitivity, "sweep": res.sweep}
        self._presented = study
        try:
            self.state.show_trial(study, p, **kwargs)
        except ValueError as err:
            self._message("error", str(err))
            return
        s = self.status.get(name) or self._pending()
        self.note.setText(f"{name}: {s['kind']}" + (f" ({s['message'].splitlines()[0]})"
                                                    if s["message"] else ""))
        self.note.setToolTip(s["message"])
        if self._pick is not None and self._pick[0] == name:
            frame = self._pick[1]
            self._pick = None
            self.state.set_time(frame)
            self.state.select_frames([frame])

    def _show_pooled(self, by, group):
        from ..pooled import pooled_view
        from ..state import MODEL_ORDER

        try:
            view = pooled_view(self.results, by, group, order=MODEL_ORDER)
        except KeyError:
            return
        self.state.set_pooled(view)
        shown = self.state.trial_name()
        self.note.setText(f"{view.title}: {len(view.trials)} trials in the Bland-Altman grid; "
                          "click a point to show its trial and frame"
                          + (f" (curves and 3D: {shown})" if shown else ""))

    def _on_state_loaded(self):
        # Another study was loaded (the trial panel's Open, a recent file, a synthetic
        # trial): the window no longer shows one of these trials, Run is its own again.
        if self.active and self.state.study is not self._presented:
            self._deactivate()

    def _on_pick(self, trial, frame):
        if not self.active or ("trial", trial) not in self._rows:
            return
        self._pick = (trial, int(frame))
        self.select_trial(trial)

    def _on_settings(self, key):
        """A setting edited in the window while one of these trials is shown is the
        study's (every trial shares it): the next run and Save use it."""
        where = SHARED_EDITS.get(key)
        if (where is None or not self.active or self.state.study is None
                or self.state.study is not self._presented):
            return
        value = self.state.settings
        for k in where:
            value = value[k]
        shared = copy.deepcopy(self.shared)
        target = shared
        for k in where[:-1]:
            target = target.setdefault(k, {})
        if target.get(where[-1]) == value:
            return
        target[where[-1]] = copy.deepcopy(value)
        try:
            entries = trial_entries({**shared, "trials": self.raw}, self.folder,
                                    self.path or "")
        except TrialError as err:
            self._message("error", str(err))
            return
        for old, new in zip(self.entries, entries):
            new.labels = old.labels
        self.shared, self.entries = shared, entries
        self.sig_changed.emit("edited")

    # ------------------------------------------------------------------ running
    def run_all(self):
        """Run every trial of the open multi-trial study (``run_many`` in a worker)."""
        from solver.study.multi_trial import run_many

        if not self.entries:
            self._message("warning", "add trials first")
            return
        if self.state.runner.is_running(RUN_TASK):
            self._message("info", "the trials are running")
            return
        from ..export import export_of

        busy = export_of(self.state).busy_message()
        if busy:  # its results are being exported: a new run would replace them
            self._message("warning", busy)
            return
        try:
            workers, scheduler = self.run_settings()
        except TrialError as err:
            self._message("error", str(err))
            return
        entries = [TrialEntry(e.name, dict(e.labels), copy.deepcopy(e.study))
                   for e in self.entries]
        # Which trials run (their settings pass), for the per-trial progress.
        names = []
        for e in entries:
            try:
                copy.deepcopy(e.study).check()
                names.append(e.name)
            except TrialError:
                pass
        self._run_token += 1
        self._plan = {"names": names, "here": scheduler is None and workers == 1,
                      "token": self._run_token}
        self.results = None
        self.status = {e.name: self._pending() for e in self.entries}
        if self.state.pooled is not None:
            self.state.set_pooled(None)
        self._fill_table()
        self.progress.setValue(0)
        self.cancel_button.setEnabled(True)
        where = ("this process" if self._plan["here"] else scheduler
                 or f"{workers} local workers")
        self.note.setText(f"running {len(entries)} trials on {where}…")
        name = self.study_name()
        self.state.sig_busy.emit(True)
        trial_progress = self._trial_progress_callback(self._run_token)
        self.state.runner.start(RUN_TASK, lambda progress, cancel: run_many(
            entries, workers=workers, scheduler=scheduler, progress=progress, cancel=cancel,
            name=name, trial_progress=trial_progress))

    def _trial_progress_callback(self, token, interval=0.05):
        """``run_many``'s ``trial_progress`` for run ``token``: thinned (a trial's bar moves
        at most every ``interval`` s unless it gained 1% or ended) and sent to the GUI
        thread by a queued signal."""
        import time

        last = {}  # name -> (time, fraction) of the last report sent

        def report(name, fraction, message):
            now = time.monotonic()
            t, f = last.get(name, (-1e9, -1.0))
            if fraction >= 1.0 or fraction - f >= 0.01 or now - t >= interval:
                last[name] = (now, fraction)
                self.sig_trial_progress.emit(token, name, float(fraction), str(message))

        return report

    def cancel(self):
        """Stop the run (as the toolbar's Cancel does)."""
        self.state.runner.cancel(RUN_TASK)

    def _on_run_progress(self, task, fraction, message):
        if task != RUN_TASK or self._plan is None:
            return
        # The study's bar; each trial's own comes by sig_trial_progress.
        self.progress.setValue(int(100 * fraction))

    def _on_trial_progress(self, token, name, fraction, message):
        """A trial's own fraction done (every planned task of it, by cost: run_many's
        ``trial_progress``); 1.0 when its results are assembled, or it failed."""
        plan = self._plan
        if plan is None or token != plan["token"] or name not in self.status:
            return  # a previous run's report, or a trial removed meanwhile
        if self.status[name]["kind"] not in ("pending", "running"):
            return
        if fraction < 1.0:
            self.status[name] = {"kind": "running", "fraction": fraction, "message": message}
        elif message == f"{name}: done":  # solved, the run goes on
            self.status[name] = {"kind": "finished", "fraction": 1.0, "message": ""}
        else:  # a failed trial's message is its error
            self.status[name] = {"kind": "failed", "fraction": 0.0, "message": message}
        self._refresh_status({name})

    def _on_run_done(self, task, results):
        if task != RUN_TASK:
            return
        self._plan = None
        self.cancel_button.setEnabled(False)
        self.progress.setValue(100)
        self.results = results
        # A future run_many may hand its prepared trials over: no need to prepare again.
        self._prepared.update(getattr(results, "prepared", None) or {})
        for e in self.entries:
            if e.name in results.trials:
                self.status[e.name] = {"kind": "done", "fraction": 1.0, "message": ""}
            elif e.name in results.errors:
                self.status[e.name] = {"kind": "failed", "fraction": 0.0,
                                       "message": results.errors[e.name]}
        n_ok, n_bad = len(results.trials), len(results.errors)
        self.note.setText(f"{n_ok} trial{'' if n_ok == 1 else 's'} done"
                          + (f", {n_bad} failed (hover its status)" if n_bad else "")
                          + f" in {results.elapsed_s:.1f} s on {results.workers}")
        if n_bad:
            self._message("warning", f"{n_bad} of {n_ok + n_bad} trials failed: "
                          + "; ".join(f"{n}: {m.splitlines()[0]}"
                                      for n, m in results.errors.items()))
        current = self._current_key()
        self._fill_table()
        if current is not None and current[0] == "trial":
            self._show_trial(current[1])  # now with its results

    def _end_run(self, kind, message):
        self._plan = None
        self.cancel_button.setEnabled(False)
        for n, s in self.status.items():
            if s["kind"] in ("pending", "running", "finished"):
                self.status[n] = {"kind": kind, "fraction": 0.0, "message": message}
        self._refresh_status()

    def _on_run_failed(self, task, message):
        if task != RUN_TASK:
            return
        # The whole run failed (e.g. the cluster cannot be reached): the state says so
        # once; the trials are as before the run.
        self._end_run("pending", message)
        self.note.setText(f"the run failed: {message.splitlines()[0]}")

    def _on_run_cancelled(self, task):
        if task != RUN_TASK or self._plan is None:
            return
        self._end_run("cancelled", "cancelled: run again to solve it")
        self.note.setText("cancelled")

    # ---------------------------------------------------------- saving, exporting
    def study_document(self, folder=None):
        """The study file's document (paths relative to ``folder``, default its own)."""
        doc = copy.deepcopy({**self.shared, "trials": self.raw})
        doc.setdefault("format", FORMAT)
        if folder is not None:
            _relative(doc, self.folder, folder)
            for t in doc["trials"]:
                _relative(t, self.folder, folder)
        return doc

    def save_study(self, path=None, ask=False):
        """Save the multi-trial study (the file ``kneemko run`` reads; paths relative to
        it); returns the path written or None (cancelled or refused: a message says why).
        """
        from solver.files import atomic_write_text

        if not self.active:
            return None
        if not path and not ask:
            path = self.path
        if not path:
            path, _ = QFileDialog.getSaveFileName(self, "Save multi-trial study",
                                                  self.folder, "Study (*.json)")
            if not path:
                return None
            if not path.lower().endswith(".json"):
                path += ".json"
        path = os.path.abspath(os.fspath(path))
        folder = os.path.dirname(path)
        doc = self.study_document(folder)
        try:
            entries = trial_entries(doc, folder, path)  # it reads back as it is
            atomic_write_text(path, json.dumps(doc, indent=2) + "\n")
        except (TrialError, OSError) as err:
            self._message("error", str(err) if isinstance(err, TrialError) else
                          f"{path}: the study could not be saved ({err.strerror or err})")
            return None
        self.shared = {k: v for k, v in doc.items() if k != "trials"}
        self.raw, self.folder, self.path = doc["trials"], folder, path
        for old, new in zip(self.entries, entries):
            new.labels = old.labels
        self.entries = entries
        self._set_title()
        self.sig_changed.emit("saved")
        self._message("info", f"Study saved to {path}")
        return path

    def _set_title(self):
        where = self.path or "not saved"
        self.title.setText(f"<b>Trials</b> of {self.study_name()} "
                           f"<span style='color:#666'>({where})</span>")

    def export_report(self, path=None, wait=True):
        """Write the multi-trial results folder (``<report>_results``, or beside a folder
        KneeMKO did not write) and the report on it, off the GUI thread
        (:mod:`app.export`: progress in the status bar, the toolbar's Cancel stops it;
        a failure or a cancel leaves nothing written).

        Parameters
        ----------
        path : str, optional
            The report (``.pdf`` or ``.html``); default: asked.
        wait : bool
            Return once the export has ended; False returns once it has started.

        Returns
        -------
        str or None
            The report's path (with ``wait=False``: the path being written); None when
            there is nothing to export, an export is running, the dialog was cancelled,
            or the export failed or was cancelled (one message says why).
        """
        from ..export import Outcome, choose_results_folder, export_of, snapshot_multi

        export = export_of(self.state)
        if export.running:
            self._message("warning", export.busy_message())
            return None
        r = self.results
        if r is None or not r.trials:
            self._message("warning", "run the trials before exporting a report")
            return None
        if not path:
            path, chosen = QFileDialog.getSaveFileName(self, "Export report", self.folder,
                                                       "PDF (*.pdf);;HTML (*.html)")
            if not path:
                return None
            if not path.lower().endswith((".pdf", ".html")):
                path += ".html" if "html" in (chosen or "").lower() else ".pdf"
        path = os.path.abspath(os.fspath(path))
        try:
            folder, beside = choose_results_folder(path)
        except TrialError as err:
            self._export_done(Outcome("failed", path, "", error=err))
            return None
        export.start("multi", snapshot_multi(r), path, folder, beside, done=self._export_done)
        if not wait:
            return path
        outcome = export.wait()
        return path if outcome is not None and outcome.status == "done" else None

    def _export_done(self, outcome):
        from ..export import outcome_message

        self._message(*outcome_message(outcome))

    def shutdown(self):
        """The window closes: stop preparing a trial to show."""
        self.view_runner.cancel_all()
        self.view_runner.wait(2000)

    # ------------------------------------------------------------- for tests
    def trial_names(self):
        return [e.name for e in self.entries]

    def row_keys(self):
        """What each row is: ("trial", name) or ("pooled", by, group)."""
        return list(self._rows)
