"""Guided experiments in the teaching tab: run a scenario's steps on the study state.

A scenario (:mod:`solver.teaching.scenarios`) is a synthetic trial plus settings;
:class:`ScenarioRunner` drives the :class:`~app.state.StudyState` through its public
API (``load_path``, ``set_models``, ``set_w``, ``set_stiffness``, ``set_parallel``,
``run_models``): a step whose synthetic settings differ from the trial loaded generates
a new one with :func:`solver.synthetic.demo.make_demo` in a session folder of the
synthetic-trial dialog (:func:`app.dialogs.synthetic_dialog.session_dir`; as the dialog,
with its truth, and with full-precision TRC markers when there is no artefact and no
noise: :func:`solver.synthetic.demo.marker_format`), otherwise it
applies the settings and solves again (a change of ``model_building`` also opens a new
trial: the model is built at preparation). When every model of the step is solved the
RMSE of each model and DoF and its frames left out are kept in ``stats`` and the
scenario's promises are checked. :class:`ScenarioView` is the widget: list, goal, Set
up, the step's "look" and question, Show the answer, Previous and Next.
"""

from __future__ import annotations

import html
import re

from PySide6.QtCore import QObject, Qt, Signal
from PySide6.QtWidgets import (
    QFileDialog,
    QHBoxLayout,
    QLabel,
    QListWidget,
    QListWidgetItem,
    QPushButton,
    QSplitter,
    QTextBrowser,
    QVBoxLayout,
    QWidget,
)

from solver.kinematics import DOF_NAMES
from solver.teaching.scenarios import DOF_GROUPS, check_promises, promise_text, settings_at

#: Name of the generation task in the state's runner.
TASK_NAME = "scenario"
_DOF_WORD = re.compile(r"\b(" + "|".join(DOF_NAMES) + r")\b")


def step_dof(scenario, step):
    """The DoF (a Bland-Altman grid row) step ``step`` is about, or None.

    The first DoF its "look" text names ("None's LM cell": LM); else the first DoF
    of a promise about that step (a group, "rotations", gives its first DoF). The setup
    (step 0) is about what the first step looks at.
    """
    if scenario is None:
        return None
    n = len(scenario["steps"])
    k = min(max(int(step), 1), n)
    found = _DOF_WORD.search(scenario["steps"][k - 1]["look"])
    if found:
        return found.group(1)
    for p in scenario["expect"]:
        dof = p.get("dof")
        if dof is not None and p.get("step", n) == k:
            return DOF_GROUPS.get(dof, (dof,))[0]
    return None


#: How a "look" text names a model (capitalised, as the window's labels).
_MODEL_WORDS = {"None": ("none",), "Spherical": ("spherical",), "Hinge": ("hinge",),
                "Parallel": ("parallel", "parallel_soft"), "Coupling": ("coupling",),
                "Elastic": ("elastic",)}
_MODEL_WORD = re.compile(r"\b(" + "|".join(_MODEL_WORDS) + r")\b")


def step_model(scenario, step):
    """The model (code) step ``step`` looks at first ("Hinge's IER column": hinge), among
    the step's models, or None; the setup looks at what the first step does."""
    if scenario is None:
        return None
    n = len(scenario["steps"])
    k = min(max(int(step), 1), n)
    models = settings_at(scenario, k)["models"]
    for word in _MODEL_WORD.findall(scenario["steps"][k - 1]["look"]):
        for code in _MODEL_WORDS[word]:
            if code in models:
                return code
    return None


class ScenarioRunner(QObject):
    """Apply a scenario's steps to a study state and measure each step's results."""

    sig_step = Signal(int)
    """A step (0: the setup) was applied; its models are being solved."""
    sig_solved = Signal(int)
    """Every model of the step is solved (or failed): ``stats[step]`` is filled."""
    sig_status = Signal(str)
    """What is happening, in words."""

    def __init__(self, state, parent=None):
        super().__init__(parent)
        self.state = state
        self.scenario = None
        self.step = 0
        #: {step: {model: {dof: rmse}}} of the steps solved so far.
        self.stats: dict = {}
        #: {step: {model: message}} of the models that could not be solved.
        self.failures: dict = {}
        self.folder = None
        self._synthetic = None  # the synthetic settings of the study loaded
        self._study = None  # ... and that study (another one loaded meanwhile: regenerate)
        self._base = None  # (S, w, parallel calibration) of the study as loaded
        self._waiting_load = False
        self._pending: set = set()
        self._old: dict = {}
        state.runner.sig_done.connect(self._on_done)
        state.runner.sig_failed.connect(self._on_failed)
        state.sig_study_loaded.connect(self._on_loaded)
        state.sig_result.connect(self._on_result)

    def start(self, scenario):
        """Set up ``scenario`` (a validated dict): generate its trial, apply, solve."""
        self.scenario = scenario
        self.stats, self.failures = {}, {}
        self._synthetic = None  # always a fresh trial: the setup is one click from scratch
        self.go(0)

    def n_steps(self):
        return 0 if self.scenario is None else len(self.scenario["steps"])

    def step_text(self, step=None):
        """What step ``step`` (default: the current one) shows, as plain text.

        Returns
        -------
        dict or None
            ``title``, ``step`` (0: the setup), ``n`` (steps), ``label`` ("Setup",
            "Step 2 of 3"), ``look``, ``question``, ``answer`` ("" at the setup, whose
            "look" is the scenario's goal), ``dof`` (:func:`step_dof`) and ``model``
            (:func:`step_model`); None when no scenario is set up.
        """
        sc = self.scenario
        if sc is None:
            return None
        step = self.step if step is None else int(step)
        n = len(sc["steps"])
        out = {"title": sc["title"], "step": step, "n": n, "dof": step_dof(sc, step),
               "model": step_model(sc, step)}
        if step == 0:
            out.update(label="Setup", look=sc["goal"], answer="",
                       question="Its results are on screen: press Next step for the first "
                                "question.")
        else:
            s = sc["steps"][step - 1]
            out.update(label=f"Step {step} of {n}", look=s["look"],
                       question=s["question"], answer=s["answer"])
        return out

    def go(self, step):
        """Apply step ``step`` (0..n: setup merged with steps 1..step) and solve."""
        if self.scenario is None:
            return
        step = max(0, min(int(step), self.n_steps()))
        self.step = step
        settings = settings_at(self.scenario, step)
        trial = (settings["synthetic"], settings.get("model_building", {}))
        st = self.state
        if trial != self._synthetic or st.study is not self._study or st.prepared is None:
            self._generate(*trial)
        else:
            self._apply(settings)
        self.sig_step.emit(step)

    def _generate(self, synthetic, model_building):
        from solver.study.study_file import Study
        from solver.synthetic.demo import make_demo, marker_format

        from ..dialogs.synthetic_dialog import session_dir

        folder = session_dir()
        keywords, building = dict(synthetic), dict(model_building)
        # As the synthetic-trial dialog: a trial with no artefact and no noise in full
        # precision (TRC), where C3D's 32-bit floats would leave ~1e-5 deg/mm; its truth
        # drawn (ghost bones, the truth's curves).
        fmt = marker_format(keywords)

        def task(progress, cancel):
            progress(0.0, "generating the scenario's trial")
            paths = make_demo(folder, truth=True, marker_format=fmt, **keywords)
            study = Study.load(paths["study.json"])
            study.settings["model_building"].update(building)
            return (keywords, building), study

        self.folder = folder
        self._pending = set()
        self.sig_status.emit("Generating the synthetic trial…")
        self.state.sig_busy.emit(True)
        self.state.runner.start(TASK_NAME, task)

    def _on_done(self, name, result):
        if name != TASK_NAME:
            return
        self._synthetic, study = result
        self._waiting_load = True
        self.sig_status.emit("Loading the trial…")
        self.state.load(study)

    def _on_failed(self, name, message):
        if name == TASK_NAME:
            self._waiting_load = False
            self.sig_status.emit(f"Could not generate the trial: {message.splitlines()[0]}")
        elif name.startswith("solve:") and name[6:] in self._pending:
            self.failures.setdefault(self.step, {})[name[6:]] = message.splitlines()[0]
            self._pending.discard(name[6:])
            self._maybe_solved()

    def _on_loaded(self):
        if not self._waiting_load:
            return
        self._waiting_load = False
        st = self.state
        self._study = st.study
        self._base = (st.stiffness(), st.settings["elastic"]["w"],
                      st.settings["parallel"]["calibration"])
        self._apply(settings_at(self.scenario, self.step))

    def _apply(self, settings):
        st = self.state
        S, w, calibration = self._base
        for i, j, value in settings.get("stiffness", {}).get("set", []):
            S = S.with_value(DOF_NAMES.index(i), DOF_NAMES.index(j), value)
        live, st.live_elastic = st.live_elastic, False  # one solve below, not one per setting
        try:
            st.set_models(settings["models"])
            w = settings.get("elastic", {}).get("w", w)
            if isinstance(w, float) and w != st.settings["elastic"]["w"]:
                st.set_w(w, record=False)
            if S.to_dict() != st.settings["elastic"]["stiffness"]:
                st.set_stiffness(S, record=False)
            st.set_parallel(calibration=settings.get("parallel", {}).get("calibration",
                                                                         calibration))
        finally:
            st.live_elastic = live
        self._old = {c: st.runs.get(c) for c in st.models()}
        self._pending = set(st.models())
        self.sig_status.emit(f"Solving {', '.join(st.models())}…")
        st.run_models()
        # A model refused at once (a stiffness matrix it cannot use) started no task.
        for code in list(self._pending):
            if not st.runner.is_running(f"solve:{code}"):
                self.failures.setdefault(self.step, {})[code] = "not solved (see messages)"
                self._pending.discard(code)
        self._maybe_solved()

    def _on_result(self, code):
        # A result re-scored from the step before is not this step's.
        run = self.state.runs.get(code)
        if code in self._pending and run is not None and run is not self._old.get(code):
            self._pending.discard(code)
            self._maybe_solved()

    def _maybe_solved(self):
        if self._pending or self.scenario is None:
            return
        st = self.state
        stats = {}
        for code in st.models():
            run = st.runs.get(code)
            if run is not None and run.agreement:
                stats[code] = {d: float(a.rmse) for d, a in run.agreement.items()}
                stats[code]["left_out"] = int(run.agreement[DOF_NAMES[0]].left_out)
        self.stats[self.step] = stats
        self.sig_status.emit("Solved.")
        self.sig_solved.emit(self.step)

    def promises(self):
        """(promise, holds, measured) of the promises whose steps were all solved."""
        if self.scenario is None:
            return []
        last = self.n_steps()
        out = []
        for p, ok, text in check_promises(self.scenario, self.stats):
            steps = [p.get("step", last)] if ("rmse_max" in p or "rmse_min" in p) \
                else range(last + 1)
            if all(k in self.stats for k in steps):
                out.append((p, ok, text))
        return out


class ScenarioView(QWidget):
    """The guided experiments: a scenario list and the current step."""

    sig_selected = Signal()
    """Another scenario is selected in the list (:meth:`current`)."""

    def __init__(self, state, parent=None):
        super().__init__(parent)
        self.state = state
        self.runner = ScenarioRunner(state, self)
        self.scenarios = {}
        self._listed = False  # the shipped scenarios are read when first shown
        self._presentation = False
        self.list = QListWidget()
        self.list.setWordWrap(True)
        self.goal = QTextBrowser()
        self.btn_setup = QPushButton("Set up")
        self.btn_setup.setToolTip("Generate the scenario's synthetic trial, choose its "
                                  "models and settings, and solve")
        self.btn_open = QPushButton("Open a scenario file…")
        self.step_label = QLabel()
        self.step_text = QLabel()
        self.answer = QLabel()
        for lab in (self.step_text, self.answer):
            lab.setWordWrap(True)
            lab.setTextFormat(Qt.RichText)
        self.btn_answer = QPushButton("Show the answer")
        self.btn_prev = QPushButton("◀ Previous step")
        self.btn_next = QPushButton("Next step ▶")
        self.status = QLabel()
        self.status.setWordWrap(True)
        self.status.setStyleSheet("color: #444;")
        self.checks = QLabel()
        self.checks.setWordWrap(True)

        top = QHBoxLayout()
        top.addWidget(self.btn_setup)
        top.addWidget(self.btn_open)
        top.addStretch(1)
        nav = QHBoxLayout()
        nav.addWidget(self.btn_prev)
        nav.addWidget(self.step_label, 1, Qt.AlignCenter)
        nav.addWidget(self.btn_next)
        right = QWidget()
        rl = QVBoxLayout(right)
        rl.setContentsMargins(0, 0, 0, 0)
        rl.addWidget(self.goal, 1)
        rl.addLayout(top)
        rl.addLayout(nav)
        rl.addWidget(self.step_text)
        rl.addWidget(self.btn_answer, 0, Qt.AlignLeft)
        rl.addWidget(self.answer)
        rl.addWidget(self.status)
        rl.addWidget(self.checks)
        # Above each other: the teaching dock is narrow, and titles are sentences.
        split = QSplitter(Qt.Vertical)
        split.addWidget(self.list)
        split.addWidget(right)
        split.setStretchFactor(1, 1)
        split.setSizes([110, 500])
        lay = QVBoxLayout(self)
        lay.setContentsMargins(0, 0, 0, 0)
        lay.addWidget(split)

        self.list.currentRowChanged.connect(self._selected)
        self.btn_setup.clicked.connect(self.set_up)
        self.btn_open.clicked.connect(self.open_file)
        self.btn_answer.clicked.connect(self.show_answer)
        self.btn_prev.clicked.connect(lambda: self.runner.go(self.runner.step - 1))
        self.btn_next.clicked.connect(lambda: self.runner.go(self.runner.step + 1))
        self.runner.sig_step.connect(self._show_step)
        self.runner.sig_status.connect(self.status.setText)
        self.runner.sig_solved.connect(self._solved)
        self._selected(-1)

    def set_presentation(self, on, scale=1.6):
        """Larger text for a projector (the goal, the step, the answer, the checks)."""
        self._presentation = bool(on)
        for w in (self.goal, self.step_text, self.answer, self.checks, self.step_label,
                  self.status, self.list):
            base = w.property("normal_pt")
            if base is None:
                base = w.font().pointSizeF()
                w.setProperty("normal_pt", base)
            font = w.font()
            font.setPointSizeF(base * (scale if on else 1.0))
            w.setFont(font)

    def presentation(self):
        return self._presentation

    def showEvent(self, event):
        self.ensure_listed()
        super().showEvent(event)

    def ensure_listed(self):
        """Read the shipped scenarios into the list (once; validating them imports the
        synthetic generator and scipy, which the window's start does not need)."""
        if self._listed:
            return
        from solver.teaching.scenarios import shipped

        self._listed = True
        for row, (name, sc) in enumerate(shipped().items()):
            item = self._add(name, sc)
            self.list.insertItem(row, self.list.takeItem(self.list.row(item)))
        if self.list.currentRow() < 0:
            self.list.setCurrentRow(0)

    def _add(self, name, sc):
        self.scenarios[name] = sc
        item = QListWidgetItem(sc["title"])
        item.setData(Qt.UserRole, name)
        item.setToolTip(sc["goal"])
        self.list.addItem(item)
        return item

    def names(self):
        self.ensure_listed()
        return [self.list.item(i).data(Qt.UserRole) for i in range(self.list.count())]

    def current(self):
        item = self.list.currentItem()
        return None if item is None else self.scenarios[item.data(Qt.UserRole)]

    def select(self, name):
        self.list.setCurrentRow(self.names().index(name))

    def _selected(self, row):
        sc = self.current()
        running = sc is not None and self.runner.scenario is sc
        for w in (self.btn_prev, self.btn_next, self.btn_answer):
            w.setEnabled(running)
        self.btn_setup.setEnabled(sc is not None)
        self.sig_selected.emit()
        if sc is None:
            return
        promises = "".join(f"<li>{html.escape(promise_text(p))}</li>" for p in sc["expect"])
        self.goal.setHtml(f"<h3>{html.escape(sc['title'])}</h3><p>{html.escape(sc['goal'])}"
                          f"</p><p><b>Steps:</b> {len(sc['steps'])}. Press <b>Set up</b> to "
                          "generate its trial and solve.</p>"
                          + (f"<p><b>It shows:</b></p><ul>{promises}</ul>" if promises else ""))
        if not running:
            self.step_label.setText("")
            self.step_text.setText("")
            self.answer.setText("")
            self.checks.setText("")

    def set_up(self):
        """One click: generate the selected scenario's trial, set its models, w, S, solve."""
        sc = self.current()
        if sc is not None:
            self.runner.start(sc)
            self._selected(self.list.currentRow())

    def open_file(self, path=None):
        """Add a scenario file (a teacher's) to the list and select it."""
        from solver.teaching.scenarios import load_scenario
        from solver.trials.trial import TrialError

        self.ensure_listed()
        if not path:
            path, _ = QFileDialog.getOpenFileName(self, "Open a scenario", "",
                                                  "Scenarios (*.json)")
            if not path:
                return None
        try:
            sc = load_scenario(path)
        except TrialError as err:
            self.status.setText(str(err))
            return None
        item = self._add(str(path), sc)
        self.list.setCurrentItem(item)
        return sc

    def _show_step(self, step):
        sc = self.runner.scenario
        n = len(sc["steps"])
        self.step_label.setText("Setup" if step == 0 else f"Step {step} of {n}")
        self.btn_prev.setEnabled(step > 0)
        self.btn_next.setEnabled(step < n)
        # The setup shows the first step's look and question: what to notice first.
        s = sc["steps"][max(step - 1, 0)] if step else None
        if s is None:
            self.step_text.setText("<i>The setup: its results are in the grid. Press Next "
                                   "step for the first question.</i>")
            self.btn_answer.setEnabled(False)
        else:
            self.step_text.setText(f"<b>Look:</b> {html.escape(s['look'])}<br><b>Question:"
                                   f"</b> {html.escape(s['question'])}")
            self.btn_answer.setEnabled(bool(s["answer"]))
        self.answer.setText("")

    def show_answer(self):
        step = self.runner.step
        if self.runner.scenario is None or step == 0:
            return
        text = self.runner.scenario["steps"][step - 1]["answer"]
        self.answer.setText(f"<b>Answer:</b> {html.escape(text)}")

    def _solved(self, step):
        lines = []
        for _, ok, text in self.runner.promises():
            mark = "<span style='color:#2c7a2c;'>✓</span>" if ok else \
                "<span style='color:#b03030;'>✗</span>"
            lines.append(f"{mark} {html.escape(text)}")
        fails = self.runner.failures.get(step, {})
        lines += [f"<span style='color:#b03030;'>{html.escape(c)}: {html.escape(m)}</span>"
                  for c, m in fails.items()]
        self.checks.setText("<br>".join(lines))
