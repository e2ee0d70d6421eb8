"""Teaching: what each knee model constrains, its equations, its DoFs and its source.

Choose a model in the list; the text (simple HTML) says what the model imposes on the
shank relative to the thigh (METHOD Section 5), which DoFs of U it leaves free,
imposes or penalises (read from the model's ``dof_status``) and where it comes from
(``model.source``). A click on a DoF's status (free, imposed, penalised) opens the
matching cell of the Bland-Altman grid: its tab made current, the cell scrolled into
view and framed for a moment (a single trial or a multi-trial study's pooled view
alike). The numbers quoted (Walker's coefficients, the R2017 ligament
weights, R2016's w and U0) are read from the solver and its presets, so the text and
the computation cannot drift apart. "Generate a synthetic trial…" opens
:class:`app.dialogs.synthetic_dialog.SyntheticTrialDialog`. The "Guided experiments"
tab runs the shipped scenarios step by step (:mod:`app.panels.scenarios`).
"""

from __future__ import annotations

import html

import shiboken6
from PySide6.QtCore import Qt, QTimer, Signal
from PySide6.QtGui import QColor, QPen
from PySide6.QtWidgets import (
    QDockWidget,
    QGraphicsRectItem,
    QHBoxLayout,
    QLabel,
    QListWidget,
    QListWidgetItem,
    QPushButton,
    QScrollArea,
    QSplitter,
    QStackedWidget,
    QTabWidget,
    QTextBrowser,
    QVBoxLayout,
    QWidget,
)

from solver.joint_models import FREE, IMPOSED, MODELS, PENALISED
from solver.kinematics import DOF_NAMES, DOF_UNITS

from ..state import MODEL_ORDER, MODEL_SHORT

#: Clinical reading of each DoF of U (project signs, METHOD Section 1).
DOF_MEANING = ("extension (+) / flexion", "adduction (+) / abduction",
               "internal (+) / external rotation", "lateral (+) / medial displacement",
               "anterior (+) / posterior displacement", "proximal (+) / distal displacement")
STATUS_STYLE = {FREE: ("free", "#2c7a2c"), IMPOSED: ("imposed", "#b03030"),
                PENALISED: ("penalised", "#b07000")}
#: Scheme of the links a DoF status carries: ``kneemko-cell:<model>/<DoF>``.
CELL_LINK = "kneemko-cell"
#: The frame drawn around the Bland-Altman cell a status click opened, and how long (ms).
MARK_PEN = ("#f08000", 4)
MARK_MS = 2500


def _number(v):
    """A coefficient in HTML: 0.3695, 5.733×10<sup>−4</sup>."""
    if v == 0 or 1e-2 <= abs(v) < 1e4:
        return f"{v:.4g}"
    mant, exp = f"{v:.3e}".split("e")
    return f"{float(mant):.4g}×10<sup>{int(exp)}</sup>".replace("-", "−")


def _walker_text():
    """Walker 1988 polynomials as the solver uses them (plain HTML)."""
    from solver.joint_models.coupling import WALKER

    names = {"AA": "adduction (deg)", "IER": "internal rotation (deg)",
             "PD": "proximal, femur on tibia (mm)", "AP": "anterior, femur on tibia (mm)"}
    lines = []
    for key in ("AA", "IER", "PD", "AP"):
        expr = ""
        for p, c in enumerate(WALKER[key]):
            if c == 0:
                continue
            mono = "th" if p == 1 else f"th<sup>{p}</sup>"
            sign = ("−" if c < 0 else "") if not expr else (" − " if c < 0 else " + ")
            expr += f"{sign}{_number(abs(c))} {mono}"
        lines.append(f"<span style='color:#555;'>{names[key]}:</span><br>"
                     f"&nbsp;&nbsp;f<sub>{key}</sub>(th) = {expr or '0'}")
    return "<br>".join(lines)


def _ligament_weights():
    from solver.resources import load_json

    w = load_json("presets", "knee_geometry_gasparutto2015.json")["ligament_weights_R2017"]
    return ", ".join(f"{k} {v:g}" for k, v in w.items())


def _r2016_w_U0():
    from solver.stiffness import r2016_neutral_pose, r2016_weight

    U0 = r2016_neutral_pose()
    return r2016_weight(), ", ".join(f"{v:g}" for v in U0)


def _eq(*lines):
    """Equations, one a line, indented (HTML)."""
    return ("<p style='margin-left:10px; margin-top:2px;'>" + "<br>".join(lines) + "</p>")


def explanation_parts(code):
    """(what it constrains, equations HTML, remarks) of one model."""
    if code == "none":
        return ("Nothing: each segment (thigh, shank) is fitted to its own markers by "
                "single-body optimisation, so the knee may dislocate and every soft tissue "
                "artefact goes straight into the six DoFs.",
                _eq("Φ<sub>k</sub>(Q) = ∅ &nbsp; (no knee equation)"),
                "The baseline of R2016 and R2017: what MKO improves on.")
    if code == "spherical":
        return ("The thigh's distal point D and the shank's proximal point P coincide: "
                "a ball joint at the knee centre.",
                _eq("r<sub>D,thigh</sub> − r<sub>P,shank</sub> = 0 &nbsp; (3 equations)"),
                "The three displacements are then identically zero; the three rotations "
                "are free.")
    if code == "hinge":
        return ("Spherical, plus a flexion axis fixed in the shank: the thigh's w axis keeps "
                "constant angles θ<sub>1</sub>, θ<sub>2</sub> with the shank's v and u axes "
                "(measured in the calibration pose).",
                _eq("r<sub>D,thigh</sub> − r<sub>P,shank</sub> = 0",
                    "w<sub>thigh</sub> · v<sub>shank</sub> = L<sub>shank</sub> cos θ<sub>1</sub>",
                    "w<sub>thigh</sub> · u<sub>shank</sub> = cos θ<sub>2</sub>"),
                "5 equations, 1 DoF: flexion-extension only; adduction and internal "
                "rotation stay at their calibration values.")
    if code == "parallel":
        return ("Two sphere-on-plane contacts (the femoral condyles on the tibial "
                "plateaus) and three ligaments of constant length (ACL, PCL, MCL), with the "
                "generic geometry of Gasparutto et al. 2015 scaled to the subject.",
                _eq("(r<sub>centre,femur</sub> − r<sub>contact,tibia</sub>) · n<sub>tibia</sub>"
                    " − R = 0 &nbsp; (medial, lateral)",
                    "|r<sub>lig,femur</sub> − r<sub>lig,tibia</sub>|² − d² = 0 &nbsp; "
                    "(ACL, PCL, MCL)"),
                "5 equations, 1 DoF: every secondary DoF follows flexion along the "
                "mechanism's path. Radii R and lengths d are measured in one pose, so the "
                "mechanism assembles exactly there, and only as far along the path as it "
                "closes. By default (\"range\") that pose is the trial's pose nearest the "
                "calibration pose whose path spans the trial's whole flexion range; the "
                "trial-mean pose (\"mean\") of a flexed trial gives a mechanism that may "
                "not reach extension, and those frames then do not assemble.")
    if code == "parallel_soft":
        return ("The two contacts stay hard; the ligaments may stretch, their length "
                "variations being penalised as a weighted soft term next to the marker "
                "residuals (R2017).",
                _eq("(r<sub>centre,femur</sub> − r<sub>contact,tibia</sub>) · n<sub>tibia</sub>"
                    " − R = 0 &nbsp; (medial, lateral)",
                    "minimise ½ Σ<sub>k</sub> w<sub>k</sub> (l<sub>k</sub> − l<sub>k0</sub>)²"
                    " &nbsp; (ACL, PCL, MCL, LCL; l in metres)"),
                f"Weights (Gasparutto code): {_ligament_weights()}. l<sub>k0</sub> is the "
                "ligament's length in the calibration pose.")
    if code == "coupling":
        return ("The secondary DoFs are functions of flexion th (degrees, flexion positive, "
                "th = −θ<sub>1</sub>) given by Walker et al. 1988's coupling polynomials; the "
                "lateral displacement is impeded.",
                _eq(_walker_text(), "",
                    "θ<sub>2</sub> = f<sub>AA</sub>(−θ<sub>1</sub>), θ<sub>3</sub> = "
                    "f<sub>IER</sub>(−θ<sub>1</sub>), d<sub>1</sub> = 0,",
                    "d<sub>2</sub> = −f<sub>AP</sub>(−θ<sub>1</sub>), d<sub>3</sub> = "
                    "−f<sub>PD</sub>(−θ<sub>1</sub>) &nbsp; (5 equations)"),
                "Walker's translations describe the femur on the tibia, hence the minus "
                "signs (the project's reading; R2017's adaptation is not published). At "
                "45° of flexion: adduction +1.9°, internal rotation +11.3°, anterior "
                "+4.8 mm, proximal +1.6 mm. By default the curves are shifted to pass "
                "through the calibration pose U<sub>cal</sub>, since a lab's bone frames "
                "differ from Walker's: secondary<sub>k</sub>(θ<sub>1</sub>) = "
                "f<sub>k</sub>(θ<sub>1</sub>) − f<sub>k</sub>(θ<sub>1,cal</sub>) + "
                "U<sub>cal,k</sub>; the \"absolute\" option keeps Walker's values.")
    if code == "elastic":
        w, U0 = _r2016_w_U0()
        return ("No hard constraint: the deformation energy of a knee stiffness matrix S "
                "(measured on a robot at 45° of flexion, R2016) is added to the objective, "
                "pulling the secondary DoFs towards a neutral pose U0.",
                _eq("minimise ½ Σ |marker residuals|² + ½ w (U − U0)<sup>T</sup> S (U − U0)",
                    "with θ<sub>1</sub> of U0 replaced by the current θ<sub>1</sub> "
                    "(EF not penalised: only the 5×5 block of S without EF is used)"),
                f"R2016: w = {w:g}, U0 = [{U0}] (deg, deg, deg, mm, mm, mm). A penalty, not a "
                "constraint: larger w pulls the secondary DoFs harder towards U0 (see the "
                "w sweep tab); the Sensitivity tab perturbs S.")
    raise KeyError(code)


def _matrix_html(values):
    """A 6x6 matrix as a small HTML table with DoF headers."""
    head = "".join(f"<th>{n}</th>" for n in DOF_NAMES)
    rows = "".join(f"<tr><th>{n}</th>" + "".join(f"<td align='right'>{_number(float(v))}</td>"
                                                 for v in row) + "</tr>"
                   for n, row in zip(DOF_NAMES, values))
    return (f"<table cellspacing='0' cellpadding='2' border='0'><tr><th></th>{head}</tr>"
            f"{rows}</table>")


def current_values_html(code, state):
    """The model's settings in the loaded study (w, U0, S, geometry), "" with none."""
    if state is None or state.study is None:
        return ""
    s = state.settings
    lines = []
    if code == "elastic":
        w = s["elastic"]["w"]
        auto = state.auto_w
        lines.append(f"w = {_number(w) if isinstance(w, float) else html.escape(str(w))}"
                     + (f" (automatic value {_number(auto.w)})" if auto is not None else ""))
        if state.prepared is not None:
            U0 = ", ".join(f"{v:.3g}" for v in state.U0())
            how = " (the calibration pose)" if state.U0_from_calibration() else ""
            lines.append(f"U0 = [{U0}]{how} (deg, deg, deg, mm, mm, mm)")
        S = state.stiffness()
        lines.append(f"S ({html.escape(S.name)}):" + _matrix_html(S.values))
    elif code in ("parallel", "parallel_soft"):
        p = s["parallel"]
        lines.append(f"calibration pose: \"{html.escape(p['calibration'])}\"; geometry "
                     f"scale {p['scale']:g}")
    elif code == "coupling":
        lines.append(f"curves: \"{html.escape(s['coupling']['curves'])}\"")
    run = state.runs.get(code)
    cal = getattr(run, "calibration", None)
    if cal and cal.get("pose_U") is not None:
        lines.append("calibrated at U = [" + ", ".join(f"{v:.3g}" for v in cal["pose_U"])
                     + "] (deg, mm)")
    if cal and cal.get("flexion_range") is not None:
        lo, hi = cal["flexion_range"]
        lines.append(f"assembles for EF {lo:.1f} to {hi:.1f} deg")
    if not lines:
        return ""
    name = html.escape(state.trial_name() or "the study")
    return (f"<p style='margin-bottom:2px;'><b>In this study</b> ({name}):</p>"
            f"<p style='margin-left:10px; margin-top:2px;'>{'<br>'.join(lines)}</p>")


def explanation_html(code, state=None):
    """The whole explanation of one model, as shown in the panel (with the loaded
    study's values of its settings when ``state`` holds one)."""
    model = MODELS[code]
    what, equations, remarks = explanation_parts(code)
    rows = []
    for name, unit, meaning, status in zip(DOF_NAMES, DOF_UNITS, DOF_MEANING, model.dof_status):
        word, colour = STATUS_STYLE.get(status, (status, "#000"))
        # A link to the model's cell of this DoF in the Bland-Altman grid.
        tip = html.escape(f"Click: show the {MODEL_SHORT.get(code, code)} {name} cell of the "
                          "Bland-Altman grid", quote=True)
        rows.append(f"<tr><td><b>{name}</b> ({unit})</td><td>{meaning}</td>"
                    f"<td><a href='{CELL_LINK}:{code}/{name}' title='{tip}' "
                    f"style='color:{colour}; text-decoration:none;'><b>{word}</b></a></td></tr>")
    return (f"<h3 style='margin-bottom:2px;'>{html.escape(model.label)}</h3>"
            f"<p><b>Constrains:</b> {what}</p>"
            f"<p style='margin-bottom:0;'><b>Equations</b> (knee = thigh D and shank P):</p>"
            f"{equations}"
            f"<p>{remarks}</p>"
            f"<p style='margin-bottom:2px;'><b>Degrees of freedom</b> of the shank relative "
            f"to the thigh:</p>"
            f"<table cellspacing='0' cellpadding='2' border='0'>{''.join(rows)}</table>"
            f"<p style='color:#555; margin-top:2px;'>Click a status to see that DoF's "
            f"Bland-Altman cell.</p>"
            f"{current_values_html(code, state)}"
            f"<p><b>Source:</b> {html.escape(model.source)}</p>")


def _raise_ancestors(widget):
    """Make every tab and dock holding ``widget`` show it (the tab current, the dock
    shown and raised)."""
    w = widget
    while w is not None:
        parent = w.parentWidget()
        if isinstance(parent, QStackedWidget) and isinstance(parent.parentWidget(),
                                                             QTabWidget):
            parent.parentWidget().setCurrentWidget(w)
        if isinstance(w, QDockWidget):
            w.show()
            w.raise_()
        w = parent


def _cell_rect(plot, view, widget):
    """The rectangle (QRect) of grid cell ``plot`` in ``widget``'s coordinates (``view``:
    the grid's GraphicsLayoutWidget, ``widget`` one of its ancestors or itself)."""
    r = view.mapFromScene(plot.sceneBoundingRect()).boundingRect()
    return r.translated(view.viewport().mapTo(widget, r.topLeft()) - r.topLeft())


def _scroll_into_view(plot, view):
    """Scroll every scroll area holding the grid (innermost first) so that cell
    ``plot`` is in its viewport, whole when it fits."""
    w = view
    while w is not None:
        if isinstance(w, QScrollArea) and w.widget() is not None and (
                w.widget() is view or w.widget().isAncestorOf(view)):
            r = _cell_rect(plot, view, w.widget())
            w.ensureVisible(r.center().x(), r.center().y(), r.width() // 2 + 2,
                            r.height() // 2 + 2)
        w = w.parentWidget()


class TeachingPanel(QWidget):
    """Explanations of the knee models, guided experiments and the synthetic-trial
    generator."""

    sig_open_cell = Signal(str, str)
    """A DoF status was clicked: (model code, DoF name), the Bland-Altman cell shown."""

    def __init__(self, state, parent=None):
        super().__init__(parent)
        self.state = state
        self.list = QListWidget()
        for code in MODEL_ORDER:
            if code in MODELS:
                item = QListWidgetItem(MODEL_SHORT.get(code, code))
                item.setData(Qt.UserRole, code)
                item.setToolTip(MODELS[code].label)
                self.list.addItem(item)
        self.list.setMaximumWidth(150)
        self.text = QTextBrowser()
        self.text.setOpenExternalLinks(False)
        self.text.setOpenLinks(False)  # a status link opens a grid cell, not a page
        self.text.anchorClicked.connect(self._on_link)
        #: The frame around the cell a status click opened (None when none is shown).
        self.cell_mark = None
        self._fit_mark = (None, None)  # (plot, slot keeping the frame on the cell)
        self._mark_timer = QTimer(self)
        self._mark_timer.setSingleShot(True)
        self._mark_timer.timeout.connect(self._unmark)
        self.list.currentRowChanged.connect(self._show)
        split = QSplitter(Qt.Horizontal)
        split.addWidget(self.list)
        split.addWidget(self.text)
        split.setStretchFactor(1, 1)
        split.setSizes([130, 320])

        self.btn_generate = QPushButton("Generate a synthetic trial…")
        self.btn_generate.setToolTip("Make a trial whose truth is known, turn the soft "
                                     "tissue artefact up and watch each model cope")
        self.btn_generate.clicked.connect(self.open_generator)
        hint = QLabel("Synthetic trials know their truth: compare each model with it.")
        hint.setWordWrap(True)
        hint.setStyleSheet("color: #444; font-size: 9pt;")
        row = QHBoxLayout()
        row.addWidget(self.btn_generate)
        row.addStretch(1)
        from .scenarios import ScenarioView

        self.experiments = ScenarioView(state)
        self.tabs = QTabWidget()
        self.tabs.addTab(split, "Models")
        self.tabs.addTab(self.experiments, "Guided experiments")
        lay = QVBoxLayout(self)
        lay.addWidget(self.tabs, 1)
        lay.addLayout(row)
        lay.addWidget(hint)
        self.dialog = None
        self.list.setCurrentRow(0)
        # The current values (w, U0, S, calibration) follow the study.
        for sig in (state.sig_study_loaded, state.sig_settings_changed, state.sig_auto_w):
            sig.connect(self._refresh)
        state.sig_result.connect(lambda code: code == self._code() and self._refresh())

    def codes(self):
        """Model codes in list order."""
        return [self.list.item(i).data(Qt.UserRole) for i in range(self.list.count())]

    def select(self, code):
        """Show the explanation of the model ``code``."""
        self.list.setCurrentRow(self.codes().index(code))

    def _show(self, row):
        if row < 0:
            return
        self.text.setHtml(explanation_html(self.list.item(row).data(Qt.UserRole), self.state))

    def _code(self):
        item = self.list.currentItem()
        return None if item is None else item.data(Qt.UserRole)

    def _refresh(self, *_):
        self._show(self.list.currentRow())

    def _on_link(self, url):
        if url.scheme() == CELL_LINK and url.path().count("/") == 1:
            self.open_cell(*url.path().split("/"))

    def _grid(self):
        """The window's Bland-Altman grid, or None (a panel on its own, a broken grid)."""
        from .bland_altman import BlandAltmanGrid

        win = self.window()
        return None if win is self else win.findChild(BlandAltmanGrid)

    def open_cell(self, code, dof):
        """Show cell (``code``, ``dof``) of the window's Bland-Altman grid: its tab made
        current, the cell scrolled into view and framed for :data:`MARK_MS` ms.

        Parameters
        ----------
        code : str
            A model code (``"hinge"``).
        dof : str
            A DoF name (``"LM"``).

        Returns
        -------
        bool
            Whether the cell was shown; when the grid has no such cell (no study, the
            model not chosen or not in the pooled view) the status line says why.
        """
        grid = self._grid()
        short = MODEL_SHORT.get(code, code)
        if grid is None:
            return False
        cell = grid.cells.get((code, dof))
        if cell is None:
            why = ("open a study first" if not grid.cells else
                   f"choose {short} in the Models tab" if grid.pooled is None
                   else f"no trial of this pooled view has {short} results")
            self.state.sig_message.emit("info", f"The Bland-Altman grid has no {short} "
                                        f"column: {why}.")
            return False
        _raise_ancestors(grid)
        self._mark(cell.plot)
        _scroll_into_view(cell.plot, grid.view)
        # Once the tab just made current is laid out, again (its cells move then).
        QTimer.singleShot(0, self, lambda: self._scroll_again(grid, code, dof))
        self.state.sig_message.emit("info", f"Bland-Altman grid: {short} {dof}")
        self.sig_open_cell.emit(code, dof)
        return True

    def _scroll_again(self, grid, code, dof):
        cell = grid.cells.get((code, dof))
        if cell is not None and self._marked() is cell.plot:
            _scroll_into_view(cell.plot, grid.view)

    def _marked(self):
        """The grid cell's plot framed now, or None (the frame gone, the grid rebuilt)."""
        mark = self.cell_mark
        if mark is None or not shiboken6.isValid(mark):
            return None
        return mark.parentItem()

    def _mark(self, plot):
        """Frame grid cell ``plot`` (the previous frame removed) for MARK_MS ms."""
        if self._marked() is not plot:
            self._unmark()
            colour, width = MARK_PEN
            pen = QPen(QColor(colour), width)
            pen.setCosmetic(True)
            mark = QGraphicsRectItem(plot)
            mark.setPen(pen)
            mark.setZValue(1e6)
            mark.setAcceptedMouseButtons(Qt.NoButton)  # clicks reach the plot

            def fit():  # the frame follows the cell when the grid is laid out again
                if shiboken6.isValid(mark) and shiboken6.isValid(plot):
                    mark.setRect(plot.boundingRect().adjusted(2, 2, -2, -2))

            plot.geometryChanged.connect(fit)
            self.cell_mark, self._fit_mark = mark, (plot, fit)
            fit()
        self._mark_timer.start(MARK_MS)

    def _unmark(self):
        mark, self.cell_mark = self.cell_mark, None
        plot, fit = self._fit_mark
        self._fit_mark = (None, None)
        if plot is not None and shiboken6.isValid(plot):
            try:
                plot.geometryChanged.disconnect(fit)
            except (RuntimeError, TypeError):  # already gone with a rebuilt grid
                pass
        if mark is not None and shiboken6.isValid(mark):
            scene = mark.scene()
            if scene is not None:
                scene.removeItem(mark)

    def open_generator(self):
        """Open (or raise) the synthetic-trial dialog."""
        from ..dialogs.synthetic_dialog import SyntheticTrialDialog

        if self.dialog is None:
            self.dialog = SyntheticTrialDialog(self.state, self)
        self.dialog.show()
        self.dialog.raise_()
        self.dialog.activateWindow()
        return self.dialog
