"""Generate a synthetic trial whose truth is known, and open it as the current study.

The dialog asks for a motor task (:data:`solver.synthetic.tasks.TASKS`), the soft
tissue artefact amplitude (``sta_scale``: 0 none, 1 the literature's amplitude, up to
2), the marker noise, the seed and the knee model the truth obeys, then writes a
complete study with :func:`solver.synthetic.demo.make_demo` (with the true bone poses,
``truth=True``; full-precision TRC markers when there is no artefact and no noise, see
:func:`solver.synthetic.demo.marker_format`) into a temporary folder
(one per trial, kept for the session and removed when the application exits; one
left by a killed process is removed at the next start) in a
worker of the state's runner, and loads its ``study.json``. A teacher can turn the
artefact up and watch each model cope; with "solve the models after loading" the
chosen models run as soon as the trial is open. Once it is open, the trial dock's soft
tissue artefact panel (:mod:`app.panels.artefact`) changes the artefact live (its
amplitude, thigh/shank split and parts), generating the trial again with the same seed.
"""

from __future__ import annotations

import atexit
import os
import re
import shutil
import stat
import tempfile
from pathlib import Path

from PySide6.QtCore import Qt, Signal
from PySide6.QtWidgets import (
    QCheckBox,
    QComboBox,
    QDialog,
    QDialogButtonBox,
    QDoubleSpinBox,
    QFormLayout,
    QHBoxLayout,
    QLabel,
    QPushButton,
    QSlider,
    QSpinBox,
    QVBoxLayout,
    QWidget,
)

from solver.files import pid_alive
from solver.joint_models import MODELS
from solver.synthetic.demo import DEMO_SETTINGS, marker_format
from solver.synthetic.generator import KNEE_MODELS
from solver.synthetic.tasks import TASKS

#: Name of the generation task in the state's runner.
TASK_NAME = "synthetic"
#: What the truth's knee does under each generator setting (generate_trial's docstring).
TRUTH_TEXT = {
    "none": ("Realistic knee (no model)",
             "Walker-like coupling with seeded gains plus a smooth random variation: no "
             "joint constraint matches it."),
    "spherical": ("Spherical", "The realistic rotations, no displacement."),
    "hinge": ("Hinge", "Flexion only."),
    "coupling": ("Coupling curves", "Exactly Walker's polynomials."),
    "parallel": ("Parallel mechanism (R2016)",
                 "The R2016 mechanism calibrated in the static pose."),
    "elastic": ("Elastic", "Secondary DoFs at the elastic model's default U0: the elastic "
                "model recovers the truth only while its U0 equals the truth's secondary "
                "DoFs (the default study's does)."),
}
#: The dialog's promise, tested by tests/test_synthetic_truth.py. A trial with no
#: artefact and no noise is written as full-precision TRC text, not C3D: the C3D's 32-bit
#: floats (about 3e-5 mm at 1 m from the origin) alone left 4e-6 to 1.4e-5 deg/mm.
RECOVERY_TEXT = ("With STA 0, noise 0 and reference error 0, MKO with the {model} model "
                 "recovers the truth: RMSE at most 1e-6 deg/mm on every DoF (such a trial "
                 "is written as full-precision TRC files, without events: C3D's 32-bit "
                 "floats alone would leave about 1e-5).")
#: Slider steps per unit of sta_scale.
STA_STEPS = 100

#: Temporary folders are named ``<PREFIX><pid>_<random>`` in the system's temporary
#: folder: the pid says which process owns one, so a later start can remove those of a
#: process that was killed (:func:`clean_stale_session_dirs`).
PREFIX = "kneemko_synthetic_"
_NAME = re.compile(re.escape(PREFIX) + r"(\d+)_[A-Za-z0-9_]{8}$")

_SESSION_DIRS: list[str] = []


def _remove_session_dirs():
    for d in _SESSION_DIRS:
        shutil.rmtree(d, ignore_errors=True)


atexit.register(_remove_session_dirs)


def session_dir():
    """A new temporary folder for one synthetic study (removed when the process exits)."""
    d = tempfile.mkdtemp(prefix=f"{PREFIX}{os.getpid()}_")
    _SESSION_DIRS.append(d)
    return d


def is_session_path(path):
    """Whether ``path`` lies in a KneeMKO temporary folder (this process's or another's)."""
    if not path:
        return False
    tmp = os.path.realpath(tempfile.gettempdir())
    rel = os.path.relpath(os.path.realpath(os.fspath(path)), tmp)
    first = rel.split(os.sep, 1)[0]
    return not rel.startswith("..") and first.startswith(PREFIX)


def clean_stale_session_dirs(keep=()):
    """Remove the temporary folders of KneeMKO processes that were killed.

    Only folders that are certainly KneeMKO's and abandoned are removed: in the system's
    temporary folder, named by :func:`session_dir` (with the owner's pid), real folders
    (not links) owned by this user, whose process is no longer alive, and holding none
    of the paths in ``keep`` (e.g. the trial of an autosave still to be recovered).

    Returns
    -------
    list of str
        The folders removed.
    """
    tmp = tempfile.gettempdir()
    keep = [os.path.realpath(os.fspath(k)) for k in keep if k]
    removed = []
    try:
        names = os.listdir(tmp)
    except OSError:
        return removed
    for name in names:
        m = _NAME.match(name)
        d = os.path.join(tmp, name)
        pid = int(m.group(1)) if m else None
        # Our own pid but not our folder: left by an earlier process with the same pid.
        if m is None or d in _SESSION_DIRS or (pid != os.getpid() and pid_alive(pid)):
            continue
        try:
            st = os.lstat(d)
        except OSError:
            continue
        if not stat.S_ISDIR(st.st_mode) or st.st_uid != os.getuid():
            continue
        real = os.path.realpath(d)
        if any(k == real or k.startswith(real + os.sep) for k in keep):
            continue
        shutil.rmtree(d, ignore_errors=True)
        if not os.path.exists(d):
            removed.append(d)
    return removed


class SyntheticTrialDialog(QDialog):
    """Choose the generator's settings, generate, and load the trial (non-modal)."""

    sig_generated = Signal(str)
    """A synthetic study was written: the path of its study.json (loading follows)."""

    def __init__(self, state, parent=None):
        super().__init__(parent)
        self.setWindowTitle("Generate a synthetic trial")
        self.setModal(False)
        self.state = state
        self.folder = None
        self._run_after_load = False

        self.task = QComboBox()
        for name, tk in TASKS.items():
            lo, hi = tk.literature_flexion
            self.task.addItem(tk.label, name)
            self.task.setItemData(self.task.count() - 1,
                                  f"knee flexion about {lo:g}-{hi:g} deg; {tk.source}",
                                  Qt.ToolTipRole)
        self.task.setCurrentIndex(list(TASKS).index(DEMO_SETTINGS["task"]))

        self.sta = QSlider(Qt.Horizontal)
        self.sta.setRange(0, 2 * STA_STEPS)
        self.sta.setSingleStep(5)
        self.sta.setPageStep(25)
        self.sta.setTickInterval(STA_STEPS // 2)
        self.sta.setTickPosition(QSlider.TicksBelow)
        self.sta.setValue(int(round(DEMO_SETTINGS["sta_scale"] * STA_STEPS)))
        self.sta_label = QLabel()
        self.sta_label.setMinimumWidth(190)
        self.sta.valueChanged.connect(self._sta_text)
        self._sta_text()
        sta_row = QWidget()
        sl = QHBoxLayout(sta_row)
        sl.setContentsMargins(0, 0, 0, 0)
        sl.addWidget(self.sta, 1)
        sl.addWidget(self.sta_label)

        self.noise = QDoubleSpinBox()
        self.noise.setRange(0.0, 10.0)
        self.noise.setSingleStep(0.1)
        self.noise.setDecimals(2)
        self.noise.setSuffix(" mm")
        self.noise.setValue(DEMO_SETTINGS["noise_mm"])
        self.noise.setToolTip("Standard deviation of white noise on every marker coordinate")
        # The reference the models are compared with: the truth plus a random error per
        # frame (0 and 0: the truth itself, so a matching model's RMSE shows recovery).
        e_mm, e_deg = DEMO_SETTINGS["reference_error"]
        self.ref_mm = QDoubleSpinBox()
        self.ref_mm.setRange(0.0, 10.0)
        self.ref_mm.setSingleStep(0.1)
        self.ref_mm.setDecimals(2)
        self.ref_mm.setSuffix(" mm")
        self.ref_mm.setValue(e_mm)
        self.ref_deg = QDoubleSpinBox()
        self.ref_deg.setRange(0.0, 10.0)
        self.ref_deg.setSingleStep(0.1)
        self.ref_deg.setDecimals(2)
        self.ref_deg.setSuffix(" deg")
        self.ref_deg.setValue(e_deg)
        for w in (self.ref_mm, self.ref_deg):
            w.setToolTip("Standard deviation of the reference bone poses' random error per "
                         "frame (fluoroscopy-like: 0.5 mm, 0.6 deg); 0 and 0: a perfect "
                         "reference, the truth itself")
            w.valueChanged.connect(self._knee_text)
        ref_row = QWidget()
        rl = QHBoxLayout(ref_row)
        rl.setContentsMargins(0, 0, 0, 0)
        rl.addWidget(self.ref_mm)
        rl.addWidget(self.ref_deg)
        rl.addStretch(1)
        self.seed = QSpinBox()
        self.seed.setRange(0, 2**31 - 1)
        self.seed.setValue(DEMO_SETTINGS["seed"])
        self.seed.setToolTip("Same seed and settings: identical files")
        self.knee = QComboBox()
        for code in KNEE_MODELS:
            label, _ = TRUTH_TEXT.get(code, (MODELS[code].label if code in MODELS else code,
                                             ""))
            self.knee.addItem(label, code)
        self.knee_note = QLabel()
        self.knee_note.setWordWrap(True)
        self.knee_note.setStyleSheet("color: #444; font-size: 9pt;")
        self.knee.currentIndexChanged.connect(self._knee_text)
        self.cycles = QSpinBox()
        self.cycles.setRange(1, 20)
        self.cycles.setValue(1)
        self.cycles.setToolTip("Cycles of the task (each template is one periodic cycle)")
        self.run_after = QCheckBox("solve the chosen models after loading")
        self.run_after.setChecked(True)
        self.sta.valueChanged.connect(self._knee_text)
        self.noise.valueChanged.connect(self._knee_text)
        self._knee_text()

        form = QFormLayout()
        form.addRow("Task", self.task)
        form.addRow("STA amplitude", sta_row)
        form.addRow("Marker noise", self.noise)
        form.addRow("Reference error", ref_row)
        form.addRow("Seed", self.seed)
        form.addRow("Truth's knee", self.knee)
        form.addRow("", self.knee_note)
        form.addRow("Cycles", self.cycles)
        form.addRow("", self.run_after)

        self.status = QLabel("The trial is written to a temporary folder kept for this "
                             "session, then opened as the current study.")
        self.status.setWordWrap(True)
        self.status.setTextInteractionFlags(Qt.TextSelectableByMouse)
        self.btn_generate = QPushButton("Generate")
        self.btn_generate.setDefault(True)
        self.btn_generate.clicked.connect(self.generate)
        buttons = QDialogButtonBox(QDialogButtonBox.Close)
        buttons.addButton(self.btn_generate, QDialogButtonBox.ActionRole)
        buttons.rejected.connect(self.reject)

        lay = QVBoxLayout(self)
        lay.addLayout(form)
        lay.addWidget(self.status)
        lay.addWidget(buttons)
        self.setMinimumWidth(520)

        runner = state.runner
        runner.sig_done.connect(self._on_done)
        runner.sig_failed.connect(self._on_failed)
        runner.sig_cancelled.connect(self._on_cancelled)
        state.sig_study_loaded.connect(self._on_loaded)

    # ------------------------------------------------------------- values
    def sta_scale(self):
        return self.sta.value() / STA_STEPS

    def set_sta_scale(self, value):
        self.sta.setValue(int(round(float(value) * STA_STEPS)))

    def overrides(self):
        """The generator settings chosen (keyword arguments of ``make_demo``)."""
        return dict(task=self.task.currentData(), sta_scale=self.sta_scale(),
                    noise_mm=float(self.noise.value()), seed=int(self.seed.value()),
                    knee_model=self.knee.currentData(), n_cycles=int(self.cycles.value()),
                    reference_error=(float(self.ref_mm.value()),
                                     float(self.ref_deg.value())))

    def exact(self):
        """Whether the settings promise recovery: no artefact, no noise, perfect reference."""
        return (self.sta.value() == 0 and self.noise.value() == 0
                and self.ref_mm.value() == 0 and self.ref_deg.value() == 0)

    def _knee_text(self):
        code = self.knee.currentData()
        note = TRUTH_TEXT.get(code, ("", ""))[1]
        model = "None (no constraint)" if code == "none" else TRUTH_TEXT.get(code, (code,))[0]
        if code in TRUTH_TEXT:
            note += " " + RECOVERY_TEXT.format(model=model)
            if code != "none":
                note += " So does None, which imposes nothing."
            if not self.exact():
                note += " Now: " + ", ".join(w for w, on in (
                    ("STA is on", self.sta.value() != 0), ("noise is on", self.noise.value() != 0),
                    ("the reference has an error", self.ref_mm.value() != 0
                     or self.ref_deg.value() != 0)) if on) + ", so no model is exact."
        self.knee_note.setText(note)

    def _sta_text(self):
        v = self.sta_scale()
        what = "no artefact" if v == 0 else ("literature amplitude" if v == 1 else
                                             "× literature amplitude")
        self.sta_label.setText(f"{v:.2f}  ({what})" if v in (0, 1) else f"{v:.2f} {what}")

    # ------------------------------------------------------------ generate
    def generate(self, **extra):
        """Write the study in a worker, then load it (``extra``: more make_demo overrides)."""
        from solver.synthetic.demo import make_demo

        settings = {**self.overrides(), **extra}
        fmt = marker_format(settings)
        folder = session_dir()

        def task(progress, cancel):
            progress(0.0, "generating")
            paths = make_demo(folder, truth=True, marker_format=fmt, **settings)
            return str(paths["study.json"])

        self.folder = folder
        self.btn_generate.setEnabled(False)
        self.status.setText(f"Generating {settings['task'].replace('_', ' ')} "
                            f"(STA × {settings['sta_scale']:.2f}, noise "
                            f"{settings['noise_mm']:g} mm, seed {settings['seed']}, truth: "
                            f"{settings['knee_model']})…")
        self.state.sig_busy.emit(True)
        self.state.runner.start(TASK_NAME, task)

    def _on_done(self, name, result):
        if name != TASK_NAME:
            return
        self.btn_generate.setEnabled(True)
        self.status.setText(f"Written to {Path(result).parent}; loading…")
        self._run_after_load = self.run_after.isChecked()
        self.sig_generated.emit(result)
        self.state.load_path(result)

    def _on_failed(self, name, message):
        if name == TASK_NAME:
            self.btn_generate.setEnabled(True)
            self.status.setText(f"Could not generate the trial: {message.splitlines()[0]}")

    def _on_cancelled(self, name):
        if name == TASK_NAME:
            self.btn_generate.setEnabled(True)
            self.status.setText("Generation cancelled.")

    def _on_loaded(self):
        if self.folder is None or self.state.prepared is None:
            return
        prov = self.state.prepared.trial.provenance
        if not str(getattr(prov, "file", "")).startswith(self.folder):
            return
        truth = getattr(self.state.prepared, "truth", None) or {}
        amp = truth.get("sta_rms_mm")
        sta = ""
        if amp is not None:
            names = self.state.prepared.model.marker_names
            sta = ("\nSTA amplitude per marker (RMS of measured minus without STA, noise "
                   "included, mm): " + ", ".join(f"{n} {a:.1f}" for n, a in zip(names, amp)))
        self.status.setText(f"Loaded: {self.state.settings.get('name', '')} — "
                            f"{self.state.n_frames()} frames compared with the truth's "
                            f"reference. Folder: {self.folder}{sta}\nThe soft tissue "
                            "artefact panel at the top of the trial dock changes the "
                            "artefact live (amplitude, thigh/shank split, modes).")
        if self._run_after_load:
            self._run_after_load = False
            self.state.run_models()
