"""Reports: what a study shows, as a PDF (Qt's own PDF writer) or a single HTML page.

The report is made from a results folder of ``kneemko run`` (``solver.study.results``),
so the command and the GUI's Export produce the same document. A multi-trial results
folder (``write_multi_results``, read by
:func:`solver.study.multi_results_reader.read_multi_results`) gives one report of the
study: its trials, R2017's per-task table, a pooled Bland-Altman grid and a short
section per trial. Figures are drawn with pyqtgraph into offscreen widgets, in the
window's model colours (:mod:`app.colours`), and embedded as PNG images; the PDF is a
``QTextDocument`` printed by ``QPdfWriter`` (no browser involved). Files are written
atomically (temporary file, then rename).
"""

from __future__ import annotations

import base64
import contextlib
import html
import os
import re

import numpy as np

from app.colours import MODEL_COLOURS, REFERENCE_COLOUR, model_rgb
from solver import __version__
from solver.files import atomic_write
from solver.kinematics import DOF_NAMES, DOF_UNITS

MODEL_LABELS = {"none": "None", "spherical": "Spherical", "hinge": "Hinge",
                "parallel": "Parallel (R2016)", "parallel_soft": "Parallel (R2017)",
                "coupling": "Coupling", "elastic": "Elastic"}
#: Background of a Bland-Altman cell whose DoF the model imposes (its points and lines
#: take the window's grey, ``app.colours.IMPOSED_COLOUR``).
IMPOSED_BACKGROUND = "#efefef"
#: Colours and symbols of the trials in the pooled grid (cycled; colour-blind safe
#: Dark2 without its grey, which marks imposed DoFs).
TRIAL_COLOURS = ("#1b9e77", "#d95f02", "#7570b3", "#e7298a", "#66a61e", "#e6ab02",
                 "#a6761d")
TRIAL_SYMBOLS = ("o", "s", "t", "d", "+", "x", "star")
#: Models per Bland-Altman figure: more are split over several figures, so that a grid
#: of seven models stays legible on an A4 page.
GRID_COLUMNS = 4


def _ensure_app():
    from app.environment import headless_environment

    headless_environment()
    from PySide6.QtWidgets import QApplication

    return QApplication.instance() or QApplication(["kneemko-report"])


def _grab(widget):
    """Render an offscreen widget to a QImage."""
    from PySide6.QtWidgets import QApplication

    widget.show()
    QApplication.processEvents()
    img = widget.grab().toImage()
    widget.hide()
    return img


def _dispose(widget):
    """Delete a figure widget now, not at interpreter exit.

    ``deleteLater`` alone is never honoured outside an event loop (``kneemko report``),
    and PySide tearing down live pyqtgraph widgets at exit crashes the process.
    """
    import shiboken6
    from PySide6.QtCore import QCoreApplication, QEvent

    if not shiboken6.isValid(widget):
        return
    widget.hide()
    widget.deleteLater()
    QCoreApplication.sendPostedEvents(widget, QEvent.Type.DeferredDelete)
    if shiboken6.isValid(widget):  # not deleted (posted in an outer event loop): do it now
        shiboken6.delete(widget)


@contextlib.contextmanager
def _layout(width, height):
    """An offscreen pyqtgraph layout, deleted when the figure is done (even on error)."""
    import pyqtgraph as pg

    pg.setConfigOptions(antialias=True, background="w", foreground="k")
    w = pg.GraphicsLayoutWidget()
    w.resize(width, height)
    try:
        yield w
    finally:
        _dispose(w)


def _colour(code):
    """The window's colour of a model, as (r, g, b)."""
    return model_rgb(code)


def _imposed_colour():
    """The window's grey for imposed DoFs (one source: app/colours.py)."""
    from app.colours import IMPOSED_COLOUR

    return IMPOSED_COLOUR


# ------------------------------------------------------------------- figures
def _scored_frames(res, models, ref):
    """The frames the statistics were scored on (bool (F,)): on common frames, those
    every compared model and the comparison have (as ``run_study`` found them); all
    frames otherwise, or when the folder's counts do not match (an edited folder)."""
    from solver.study.bland_altman import common_frames

    everything = np.ones(len(ref), bool)
    basis = res.get("basis")
    if not isinstance(basis, dict) or basis.get("frames") != "common":
        return everything
    cols = np.any(np.isfinite(ref), axis=0)  # DoFs the comparison never has do not count
    try:
        mask, _ = common_frames({c: res["comparison"][c][1][:, cols] for c in models},
                                ref[:, cols])
    except ValueError:
        return everything
    return mask if basis.get("n_common") == int(mask.sum()) else everything


def _compared_values(res):
    """(U compared with (Fc, 6), models scored) of a trial's results, or (None, [])."""
    stats = res["statistics"]["statistics"]
    models = [m for m in res["settings"]["models"] if m in stats and m in res["comparison"]]
    if res["reference"] is not None:
        return res["reference"][1], models
    base = str(res["settings"].get("compared_with", "")).split(":", 1)[-1]
    if base not in res["comparison"]:  # a baseline model not asked for: not written
        return None, []
    return res["comparison"][base][1], models


def dof_status(res, code, dof):
    """How model ``code`` treats ``dof`` in a trial's results: "free", "imposed" or
    "penalised" (statistics.json's, else diagnostics.json's; "free" when unknown)."""
    cell = res["statistics"]["statistics"].get(code, {}).get(dof, {})
    status = cell.get("dof_status") if isinstance(cell, dict) else None
    if status is None:
        status = (res.get("diagnostics", {}).get(code, {}).get("dof_status") or {}).get(dof)
    return status or "free"


def cell_text(st, status):
    """A Bland-Altman cell's statistics as the figure writes them in the cell (HTML).

    Parameters
    ----------
    st : dict
        The cell's agreement (bias, loa_low, loa_high, rmse, r2; None or "not
        available" where undefined).
    status : str
        "free", "imposed" or "penalised": an imposed DoF's text is greyed and says so;
        "not given": the comparison has no value of this DoF (a lab model's angles).
    """
    def num(v):  # as the window's cells: no "-0.00"
        text = _fmt(v)
        return _e(text[1:] if text.startswith("-") and _finite(text) == 0 else text)

    line1 = f"bias {num(st.get('bias'))}  LoA [{num(st.get('loa_low'))}, " \
            f"{num(st.get('loa_high'))}]"
    line2 = f"RMSE {num(st.get('rmse'))}"
    if status == "not given":  # the lab's own angles carry no displacements
        return (f"<span style='color:{_imposed_colour()}'><i>not given by the "
                f"comparison</i></span>")
    if status == "imposed":
        return (f"<span style='color:{_imposed_colour()}'>{line1}<br>{line2} · "
                f"<b>imposed</b></span>")
    if status == "penalised":
        return f"{line1}<br>{line2} · <i>penalised</i>"
    return f"{line1}<br>{line2}"


def _ba_grid(w, models, cell, x_label):
    """Fill a layout with a DoFs x models Bland-Altman grid.

    ``cell(code, r)`` gives ``(series, stats, status)``: ``series`` a list of
    ``(x, y, rgb, symbol, name)`` point sets, ``stats`` the cell's agreement and
    ``status`` the model's DoF status. A header row names the models in their colour;
    each cell writes its bias, LoA and RMSE; an imposed DoF is greyed (points, lines,
    text and background), as the window's grid greys it.

    A generator (``plots = yield from _ba_grid(...)``): it yields before each plot,
    so that an export in the window builds the grid in short steps between
    which the event loop turns (:class:`ReportPlan`).

    Returns
    -------
    dict
        ``(code, dof) -> PlotItem``, and ``"series"`` -> {name: the first coloured
        point item of that name} (for a legend).
    """
    import pyqtgraph as pg

    grey = _imposed_colour()
    for c, code in enumerate(models):
        w.addLabel(f"<b>{_e(_label(code))}</b>", row=0, col=c + 1, size="10pt",
                   color=MODEL_COLOURS.get(code, "#000000"))
    plots, first = {}, {}
    for r, dof in enumerate(DOF_NAMES):
        w.addLabel(f"{dof} ({DOF_UNITS[r]})", row=r + 1, col=0, angle=-90, size="9pt")
        for c, code in enumerate(models):
            yield
            p = w.addPlot(row=r + 1, col=c + 1)
            series, st, status = cell(code, r)
            imposed = status == "imposed"
            if imposed:
                p.getViewBox().setBackgroundColor(IMPOSED_BACKGROUND)
            for x, y, rgb, symbol, name in series:
                item = p.plot(x, y, pen=None, symbol=symbol, symbolSize=4, symbolPen=None,
                              symbolBrush=pg.mkBrush(grey if imposed else rgb), name=name)
                if not imposed:
                    first.setdefault(name, item)
            line = grey if imposed else (0, 0, 0)
            for key, style in (("bias", pg.QtCore.Qt.SolidLine),
                               ("loa_low", pg.QtCore.Qt.DashLine),
                               ("loa_high", pg.QtCore.Qt.DashLine)):
                v = _finite(st.get(key))
                if v is not None:
                    p.addLine(y=v, pen=pg.mkPen(line, width=1, style=style))
            p.setTitle(cell_text(st, status), size="7pt")
            if c == 0:
                p.setLabel("left", "difference")
            if r == 5:
                p.setLabel("bottom", x_label)
            plots[(code, dof)] = p
    plots["series"] = first
    return plots


def _short_comparison(res, legend=False):
    """What a trial is compared with, in a few words (axes; ``legend``: a curve's name)."""
    what = str(res["settings"].get("compared_with", ""))
    if what == "lab":
        return "lab's knee angles (not a bone reference)" if legend else "lab angles"
    if what.startswith("model:"):
        return f"baseline {_label(what.split(':', 1)[1])}"
    return "reference bone poses" if legend else "reference"


def _bland_altman_cells(res):
    """(models, cell function) of one trial's Bland-Altman grid, or (None, None)."""
    ref, models = _compared_values(res)
    if ref is None or not models:
        return None, None
    scored = _scored_frames(res, models, ref)
    stats = res["statistics"]["statistics"]
    given = np.any(np.isfinite(ref), axis=0)

    def cell(code, r):
        est = res["comparison"][code][1][:, r]
        ok = np.isfinite(est) & np.isfinite(ref[:, r]) & scored
        series = [(ref[ok, r], est[ok] - ref[ok, r], _colour(code), "o", _label(code))]
        status = dof_status(res, code, DOF_NAMES[r]) if given[r] else "not given"
        return series, stats[code][DOF_NAMES[r]], status
    return models, cell


def _grid_names(prefix, models):
    """{figure name: its models}: the grid split in figures of :data:`GRID_COLUMNS`
    models ("bland_altman", "bland_altman-2", ...)."""
    chunks = [models[i:i + GRID_COLUMNS] for i in range(0, len(models), GRID_COLUMNS)]
    return {prefix if k == 0 else f"{prefix}-{k + 1}": c for k, c in enumerate(chunks)}


def _complete(steps):
    """Run a figure's steps (a generator, :class:`ReportPlan`) to the end; its image."""
    try:
        while True:
            next(steps)
    except StopIteration as done:
        return done.value


def _in_one_step(figure, *args):
    """A figure drawn in one step (a generator for :class:`ReportPlan`)."""
    yield
    return figure(*args)


def figure_bland_altman(res, keep=None, models=None):
    """Grid of DoFs x models: difference against the compared value, bias and limits,
    each cell's bias, LoA and RMSE written in it, imposed DoFs greyed.

    ``models`` (optional) limits the grid to those models. ``keep`` (a dict, optional)
    receives each plot's view box in the picture's pixels (``(code, dof) -> (x0, y0,
    x1, y1)``), for tests that read its colours.
    """
    return _complete(_bland_altman_steps(res, keep, models))


def _bland_altman_steps(res, keep=None, models=None):
    """:func:`figure_bland_altman` in steps (a plot each, then the picture)."""
    codes, cell = _bland_altman_cells(res)
    if codes is None:
        return None
    models = codes if models is None else [m for m in codes if m in models]
    if not models:
        return None
    with _layout(260 * len(models) + 90, 190 * 6 + 70) as w:
        plots = yield from _ba_grid(w, models, cell, f"{_short_comparison(res)} value")
        yield
        img = _grab(w)
        if keep is not None:
            keep.update(_geometry(w, plots))
        return img


def _geometry(w, plots):
    """Each plot's view box in the grabbed image's pixels (tests read colours there)."""
    out = {}
    for key, p in plots.items():
        if key == "series":
            continue
        rect = p.getViewBox().sceneBoundingRect()
        tl = w.mapFromScene(rect.topLeft())
        br = w.mapFromScene(rect.bottomRight())
        out[key] = (tl.x(), tl.y(), br.x(), br.y())
    return out


def _legend_row(w, row, entries, cols):
    """A legend in its own row under the plots (it never covers a curve)."""
    import pyqtgraph as pg

    legend = pg.LegendItem(colCount=max(1, len(entries)), labelTextSize="9pt", frame=False)
    for item, name in entries:
        legend.addItem(item, _e(name))  # a label is rich text: a trial's name is not markup
    w.addItem(legend, row=row, col=0, colspan=cols)
    return legend


def figure_kinematics(res, keep=None):
    """The six DoFs over time: the comparison (black) and every model, with a legend of
    them all in a row under the plots (``keep``: as :func:`figure_bland_altman`, plus
    ``"legend"``: its names, its rectangle and its samples' colours)."""
    return _complete(_kinematics_steps(res, keep))


def _kinematics_steps(res, keep=None):
    """:func:`figure_kinematics` in steps (a DoF each, then the picture)."""
    import pyqtgraph as pg

    models = [m for m in res["settings"]["models"] if m in res["comparison"]]
    with _layout(900, 6 * 170 + 100) as w:
        plots, entries = {}, []
        for r, dof in enumerate(DOF_NAMES):
            yield
            p = w.addPlot(row=r, col=0)
            p.setLabel("left", f"{dof} ({DOF_UNITS[r]})")
            if res["reference"] is not None:
                t, U = res["reference"]
                item = p.plot(t, U[:, r], pen=pg.mkPen(REFERENCE_COLOUR, width=2),
                              connect="finite")
                if r == 0:
                    entries.append((item, _short_comparison(res, legend=True)))
            for code in models:
                t, U = res["comparison"][code]
                item = p.plot(t, U[:, r], pen=pg.mkPen(_colour(code), width=1.5),
                              connect="finite")
                if r == 0:
                    entries.append((item, _label(code)))
            if r == 5:
                p.setLabel("bottom", "time (s)")
            plots[("kinematics", dof)] = p
        legend = _legend_row(w, 6, entries, 1)
        yield
        img = _grab(w)
        if keep is not None:
            keep.update(_geometry(w, plots))
            rect = legend.sceneBoundingRect()
            tl, br = w.mapFromScene(rect.topLeft()), w.mapFromScene(rect.bottomRight())
            keep["legend"] = ([name for _, name in entries], (tl.x(), tl.y(), br.x(), br.y()),
                              [item.opts["pen"].color().name() for item, _ in entries])
        return img


def figure_sensitivity(res):
    """Corridors of the sensitivity analysis (mean +-1 and +-1.96 sd, nominal)."""
    return _complete(_sensitivity_steps(res))


def _sensitivity_steps(res):
    """:func:`figure_sensitivity` in steps (a DoF each, then the picture)."""
    import pyqtgraph as pg

    if "sensitivity_corridors" not in res:
        return None
    head, a = res["sensitivity_corridors"]
    col = {h: k for k, h in enumerate(head)}
    frame = a[:, 0]
    with _layout(900, 6 * 160 + 40) as w:
        for r, dof in enumerate(DOF_NAMES):
            yield
            p = w.addPlot(row=r, col=0)
            p.setLabel("left", f"{dof} ({DOF_UNITS[r]})")
            c2a = p.plot(frame, a[:, col[f"{dof}_mean-1.96sd"]], pen=None)
            c2b = p.plot(frame, a[:, col[f"{dof}_mean+1.96sd"]], pen=None)
            p.addItem(pg.FillBetweenItem(c2a, c2b, brush=pg.mkBrush(23, 190, 207, 50)))
            c1a = p.plot(frame, a[:, col[f"{dof}_mean-sd"]], pen=None)
            c1b = p.plot(frame, a[:, col[f"{dof}_mean+sd"]], pen=None)
            p.addItem(pg.FillBetweenItem(c1a, c1b, brush=pg.mkBrush(23, 190, 207, 110)))
            p.plot(frame, a[:, col[f"{dof}_mean"]], pen=pg.mkPen((0, 90, 110), width=2))
            p.plot(frame, a[:, col[f"{dof}_nominal"]], pen=pg.mkPen("k", width=1,
                                                                     style=pg.QtCore.Qt.DashLine))
            if r == 5:
                p.setLabel("bottom", "frame")
        yield
        return _grab(w)


def figure_sweep(res):
    """Marker residual, deformation energy and RMSE against w."""
    import pyqtgraph as pg

    if "w_sweep" not in res:
        return None
    head, a = res["w_sweep"]
    col = {h: k for k, h in enumerate(head)}
    lw = np.log10(a[:, col["w"]])
    with _layout(900, 3 * 220 + 40) as w:
        p = w.addPlot(row=0, col=0)
        p.plot(lw, a[:, col["rms_mm"]], pen=pg.mkPen("k", width=2), symbol="o", symbolSize=5)
        p.setLabel("left", "marker RMS (mm)")
        p = w.addPlot(row=1, col=0)
        p.plot(lw, a[:, col["energy"]], pen=pg.mkPen("k", width=2), symbol="o", symbolSize=5)
        p.setLabel("left", "energy")
        p = w.addPlot(row=2, col=0)
        p.addLegend(labelTextSize="8pt")
        for k, dof in enumerate(DOF_NAMES):
            y = a[:, col[f"rmse_{dof}"]]
            if np.isfinite(y).any():
                p.plot(lw, y, pen=pg.mkPen(pg.intColor(k, 6), width=2), name=dof)
        p.setLabel("left", "RMSE vs reference")
        p.setLabel("bottom", "log10 w")
        return _grab(w)


# ---------------------------------------------------------------------- text
def _e(v):
    """Any value from the study or the results, as HTML text (never as markup)."""
    return html.escape(str(v), quote=True)


def _finite(v):
    """``v`` as a finite float, or None (missing, "not available", text, nan)."""
    try:
        f = float(v)
    except (TypeError, ValueError):
        return None
    return f if np.isfinite(f) else None


def _fmt(v, digits=2):
    """A number for a table cell (plain text: :func:`_table` escapes it)."""
    if v is None or v == "not available":
        return "n.a."
    try:
        f = float(v)
    except (TypeError, ValueError):
        return str(v)
    return "nan" if not np.isfinite(f) else f"{f:.{digits}f}"


def _g(v):
    """A number in ``%g`` form, or the value as it is."""
    try:
        return f"{float(v):g}"
    except (TypeError, ValueError):
        return str(v)


class _Outside(str):
    """A table cell outside R2017's envelope: shown marked (escaped like any cell)."""


def _cell(x):
    if isinstance(x, _Outside):
        return f"<td style='background:#f6c6c6'><b>{_e(x)} *</b></td>"
    return f"<td>{_e(x)}</td>"


def _table(header, rows):
    """An HTML table; every header and cell is escaped here, so callers pass raw values."""
    h = "".join(f"<th>{_e(x)}</th>" for x in header)
    body = "".join("<tr>" + "".join(_cell(x) for x in row) + "</tr>" for row in rows)
    return f"<table border='1' cellspacing='0' cellpadding='3'><tr>{h}</tr>{body}</table>"


def _label(code):
    return MODEL_LABELS.get(code, code)


def comparison_words(res):
    """What a trial's models are compared with, in words.

    E.g. "reference bone poses (CSV reference_poses.csv)", "the lab's own knee angles
    in the file: lab model (Vicon Plug-in Gait RKneeAngles), not a bone reference" or
    "the baseline model None (no reference)", from settings.json's ``compared_with``,
    method.json's comparison and trial.json's reference (what ``run.py``'s
    ``comparison_label`` says, with the reference's source).
    """
    what = str(res["settings"].get("compared_with") or "")
    method = res.get("method") if isinstance(res.get("method"), dict) else {}
    cmp_ = method.get("comparison") if isinstance(method.get("comparison"), dict) else {}
    ref = (res.get("trial") or {}).get("reference")
    ref = ref if isinstance(ref, dict) else {}
    if what == "reference":
        label = cmp_.get("label") or "reference bone poses"
        return label + (f" ({ref['source']})" if ref.get("source") else "")
    if what == "lab":
        label = cmp_.get("label")
        return "the lab's own knee angles in the file" + (
            f": {label}" if label else " (a lab model, not a bone reference)")
    if what.startswith("model:"):
        why = "no reference" if not ref else "the study's comparison is \"baseline\""
        return f"the baseline model {_label(what.split(':', 1)[1])} ({why})"
    return what or "not recorded"


def _written(marker):
    """When a results folder was written (its marker's UTC date), in words, or ""."""
    date = marker.get("date") if isinstance(marker, dict) else None
    if not isinstance(date, str) or not date:
        return ""
    return date.replace("T", " ").replace("+00:00", " UTC")


def _dates_text(res):
    """The report's dates: when the study ran (kneemko run records it) and when its
    results folder was written (every folder's marker has it; a GUI export's only
    date)."""
    parts = []
    if res["settings"].get("date"):
        parts.append(f"study run {res['settings']['date']}")
    written = _written(res.get("marker"))
    if written:
        parts.append(f"results written {written}")
    return "; ".join(parts) or "date not recorded"


_KNEE_CENTRE = {
    "anatomical": "anatomical: the mid-point of the epicondyles (the segments' distal "
                  "point in natural coordinates)",
    "functional": "functional: fitted to the reference bone poses (METHOD Section 10)",
    "static": "from the static trial's landmarks",
}
_COUPLING = {
    "calibrated": "calibrated: Walker's (1988) curves shifted to pass through the calibration "
                  "pose, each coupled DoF = its Walker value at the flexion angle, minus its "
                  "Walker value at the calibration pose's flexion, plus its value in the "
                  "calibration pose",
    "absolute": "absolute: Walker's (1988) values as published (zero at full extension), "
                "whatever the calibration pose",
}
_PARALLEL = {
    "range": "range: lengths and radii measured on the motion pose whose assembly path "
             "spans the trial's flexion range",
    "mean": "mean: lengths and radii measured at the trial-mean pose (R2016)",
    "extension": "extension: lengths and radii of the generic geometry's own pose "
                 "(femur and tibia frames coinciding, U = 0)",
}


def _words(table, key):
    """``table``'s words for a recorded choice, else the choice itself (any JSON value)."""
    return table.get(key, key) if isinstance(key, str) else key


def _fmt1(v):
    """One decimal, without a "-0.0"."""
    f = _finite(v)
    return _fmt(v) if f is None else f"{round(f, 1) + 0.0:.1f}"


def _flexion(theta):
    """A knee angle stored extension + (deg) as degrees of flexion, or None."""
    f = _finite(theta)
    return None if f is None else -f


def _method_html(method):
    """The "Method" section's items: how the model was built, as it was actually run."""
    from solver.study.results import pose_flexion

    if not method:
        return ["<p>Method: not recorded in this results folder (written by an older "
                "KneeMKO).</p>"]
    items = []
    route = method.get("route")
    if route:
        items.append("Model built from: " + _e(_words(
            {"reference": "the reference bone poses (reference route, METHOD Section 10)",
             "static": "a static trial (static route)"}, route)))
    cmp_ = method.get("comparison")
    if isinstance(cmp_, dict) and cmp_.get("kind"):
        text = f"Compared with: {_e(cmp_.get('label') or cmp_['kind'])}"
        if cmp_["kind"] == "lab":
            text += " (the lab's own knee angles in the file: rotations only"
            text += f"; {_e(cmp_['mapping'])})" if cmp_.get("mapping") else ")"
        items.append(text)
    kc = method.get("knee_centre")
    if isinstance(kc, dict) and kc.get("used"):
        text = f"Knee centre: {_e(_words(_KNEE_CENTRE, kc['used']))}"
        res = _finite(kc.get("residual_mm"))
        if kc["used"] == "functional":
            text += (f", fit residual {_e(_fmt(res))} mm" if res is not None
                     else ", fit residual not recorded")
        if kc.get("source") and str(kc["source"]) not in str(_words(_KNEE_CENTRE, kc["used"])):
            text += f"; {_e(kc['source'])}"
        if kc.get("asked") not in (None, kc["used"]):
            text += f"; the study asked for {_e(kc['asked'])}"
        items.append(text)
    cp = method.get("coupling")
    if isinstance(cp, dict) and cp.get("curves"):
        text = f"Coupling curves: {_e(_words(_COUPLING, cp['curves']))}"
        if cp.get("formula"):
            text += f" ({_e(cp['formula'])})"
        items.append(text)
    pa = method.get("parallel")
    if isinstance(pa, dict) and pa.get("calibration"):
        text = f"Parallel mechanism calibration: " \
               f"{_e(_words(_PARALLEL, pa['calibration']))}"
        flex = pose_flexion(pa.get("pose_U"))
        if flex is not None:
            pose = ", ".join(f"{n} {_fmt1(v)}" for n, v in zip(DOF_NAMES, pa["pose_U"]))
            text += (f"; calibration pose at {_e(_fmt1(flex))} deg of flexion "
                     f"(U = {_e(pose)} deg, mm)")
        rng = pa.get("flexion_range")
        if isinstance(rng, (list, tuple)) and len(rng) == 2:
            a, b = _flexion(rng[1]), _flexion(rng[0])
            if a is not None and b is not None:
                text += (f"; it assembles from {_e(_fmt1(a))} to {_e(_fmt1(b))} deg of "
                         "flexion")
        items.append(text)
    el = method.get("elastic")
    if isinstance(el, dict):
        used, setting = el.get("w_used"), el.get("w_setting")
        text = "Elastic weight: w used = " + _e(_g(used) if used is not None else "-")
        text += f" (study setting: {_e(_g(setting))})"
        auto = el.get("auto")
        if isinstance(auto, dict) and auto.get("w") is not None:
            met = "met" if auto.get("met") else "not met"
            text += (f"; automatic w (R2016's rule: the marker term and the energy term, "
                     f"each summed over the solved frames, equal at the solution) = "
                     f"{_e(_g(auto['w']))}, marker term {_e(_g(auto.get('marker_term')))}, "
                     f"energy term {_e(_g(auto.get('energy_term')))}, rule {met}")
            if auto.get("note"):
                text += f" ({_e(auto['note'])})"
        items.append(text)
    return ["<ul>" + "".join(f"<li>{x}</li>" for x in items) + "</ul>"] if items else []


def _basis_html(basis, models):
    """Which frames the statistics cover, and the frames each model lost to the basis."""
    if not isinstance(basis, dict) or not basis.get("frames"):
        return ("<p>Statistics basis: not recorded (an older KneeMKO): each model on the "
                "frames it solved.</p>")
    left = basis.get("left_out") if isinstance(basis.get("left_out"), dict) else {}
    n_all = basis.get("n_frames")
    if basis["frames"] == "common" and basis.get("n_common") is not None:
        order = [c for c in models if c in left] + [c for c in left if c not in models]
        lost = ", ".join(f"{_label(c)} {left[c]}" for c in order) or "none"
        return (f"<p><b>Statistics basis:</b> scored on the {_e(basis['n_common'])} frames "
                f"all models solved (of {_e(n_all)} comparison frames); left out: "
                f"{_e(lost)} (frames a model solved but another did not).</p>")
    return (f"<p><b>Statistics basis:</b> each model on the frames it solved (of "
            f"{_e(n_all)} comparison frames; column n), so models may be scored on "
            f"different frames.</p>")


def _envelope_html():
    from solver.study.bland_altman import R2017_ENVELOPE

    r, d = R2017_ENVELOPE["rotations"], R2017_ENVELOPE["displacements"]
    return (f"<p><b>R2017's envelope</b> (Richard et al. 2017, over walking, hopping, "
            f"cutting, running, sit-to-stand, step-up and all six of its models): bias "
            f"{r['bias'][0]:g} to {r['bias'][1]:g} deg for rotations and {d['bias'][0]:g} "
            f"to {d['bias'][1]:g} mm for displacements; confidence interval 1.96 sd up to "
            f"+-{r['ci']:g} deg and +-{d['ci']:g} mm. Cells outside it are marked *.</p>")


def _statistics_html(stats, basis, against_reference, status=None):
    """One agreement table per model (DoF rows), cells outside R2017's envelope marked
    when the comparison is the reference bone poses.

    ``status(code, dof)`` gives a DoF's status where the cells do not hold it (pooled
    statistics); ``basis`` names the frames each model lost to the common frames.
    """
    from solver.study.bland_altman import outside_envelope

    lost = basis.get("left_out", {}) if isinstance(basis, dict) and \
        basis.get("frames") == "common" and isinstance(basis.get("left_out"), dict) else {}
    out = []
    for code, per in stats.items():
        rows = []
        for dof in DOF_NAMES:
            c = per[dof]
            mark = outside_envelope(dof, c["bias"], c["sd"]) if against_reference else {}
            sd = _finite(c["sd"])
            ci = _fmt(None if sd is None else 1.96 * sd)
            rows.append([dof, c["unit"], c["n"], c["left_out"],
                         _Outside(_fmt(c["bias"])) if mark.get("bias") else _fmt(c["bias"]),
                         _fmt(c["sd"]), _Outside(ci) if mark.get("ci") else ci,
                         f"[{_fmt(c['loa_low'])}, {_fmt(c['loa_high'])}]",
                         _fmt(c["rmse"]), _fmt(c["r2"]),
                         c.get("dof_status") or (status(code, dof) if status else "")])
        extra = (f" (on the common frames: {lost[code]} frames it solved left out)"
                 if lost.get(code) else "")
        out.append(f"<p><b>{_e(_label(code))}</b>{_e(extra)}</p>")
        out.append(_table(["DoF", "unit", "n", "left out", "bias", "sd", "1.96 sd", "LoA",
                           "RMSE", "r2", "status"], rows))
    return out


def _img(src, name, image_width):
    """A figure's paragraph; ``image_width`` an int or a function of the figure's name."""
    width = image_width(name) if callable(image_width) else image_width
    return f"<p><img src='{_e(src)}' width='{int(width)}'></p>"


def _grid_html(grids, title, image_src, image_width, intro=""):
    """The figures of a grid split by :func:`_grid_names`, one page each."""
    out = []
    for k, (name, models) in enumerate(grids.items()):
        src = image_src(name)
        if not src:
            continue
        part = "" if len(grids) == 1 else \
            f" ({k + 1} of {len(grids)}: {', '.join(_label(m) for m in models)})"
        out.append(f"<h2 style='page-break-before: always'>{_e(title + part)}</h2>")
        if intro:
            out.append(intro)
        out.append(_img(src, name, image_width))
    return out


def report_html(res, image_src, image_width=640):
    """The report as HTML.

    Parameters
    ----------
    res : dict
        A results folder read by :func:`solver.study.results.read_results`.
    image_src : callable(str) -> str or None
        Each figure's ``src`` (a data URI or a document resource), None to leave it out.
    image_width : int or callable(str) -> int
        Width of the figures in pixels (or each figure's, by name).

    Returns
    -------
    str
        The page. Every value read from the results (names, notes, labels, statuses,
        settings) is escaped: a study cannot put markup or scripts into the report.
    """
    s = res["settings"]
    st = s["settings"]
    trial = res["trial"]
    out = ["<html><head><meta charset='utf-8'><title>KneeMKO report</title>",
           "<style>body{font-family:sans-serif;font-size:10pt} h1{font-size:16pt}"
           " h2{font-size:13pt} table{border-collapse:collapse;font-size:8pt}"
           " th{background:#eee}</style></head><body>"]
    out.append(f"<h1>KneeMKO report: {_e(s.get('name') or '')}</h1>")
    out.append(f"<p>KneeMKO {_e(s.get('version', __version__))}; {_e(_dates_text(res))}. "
               f"Compared with: <b>{_e(comparison_words(res))}</b>. "
               f"Kinematics: {_e(s.get('convention', ''))}.</p>")
    out.append("<h2>Trial</h2>")
    markers = trial.get("markers_per_segment") or {}
    rows = [["file", trial.get("file")], ["format", trial.get("format")],
            ["frames / rate", f"{trial.get('frames')} / {trial.get('rate_hz')} Hz"],
            ["knee side", trial.get("side")],
            ["task / lab", f"{trial.get('task') or '-'} / {trial.get('lab') or '-'}"],
            ["units", trial.get("units")],
            ["thigh markers", ", ".join(map(str, markers.get("thigh", [])))],
            ["shank markers", ", ".join(map(str, markers.get("shank", [])))]]
    ref = trial.get("reference")
    rows.append(["reference", "none" if not ref else
                 f"{ref.get('frames')} frames at {ref.get('rate_hz')} Hz ({ref.get('source')})"])
    for c in trial.get("conditioning", []):
        rows.append(["conditioning", c])
    out.append(_table(["", ""], rows))
    if trial.get("acknowledgement"):
        out.append(f"<p><b>Data acknowledgement:</b> {_e(trial['acknowledgement'])}</p>")
    for note in s.get("notes", []):
        out.append(f"<p><i>{_e(note)}</i></p>")
    # Models and parameters.
    out.append("<h2>Models and parameters</h2>")
    out.append(f"<p>Models: {_e(', '.join(_label(m) for m in s['models']))}. "
               f"Compared with: {_e(comparison_words(res))}.</p>")
    el = st["elastic"]
    S = el["stiffness"]
    prov_mark = {"published": "", "assumed": " (assumed)", "user": " (user)"}
    prov = S.get("provenance_upper_triangle", [[""] * 6] * 6)
    rows = []
    for i in range(6):
        row = [DOF_NAMES[i]]
        for j in range(6):
            a, b = min(i, j), max(i, j)
            p = prov[a][b - a]
            mark = prov_mark.get(p, f" ({p})" if p else "")
            row.append(f"{_g(S['upper_triangle'][a][b - a])}{mark}")
        rows.append(row)
    out.append(f"<p>Stiffness matrix <b>{_e(S.get('name', ''))}</b> (U order; "
               "coefficients marked <i>assumed</i> are the project's assumption, not "
               "published; EF is not penalised):</p>")
    out.append(_table([""] + list(DOF_NAMES), rows))
    U0 = el["U0"]
    U0_text = ("U of the calibration pose" if U0 == "calibration" else
               ", ".join(f"{n} {_g(v)}" for n, v in zip(DOF_NAMES, U0)))
    out.append(f"<p>w = {_e(_g(el['w']))}; U0 = {_e(U0_text)} (deg, mm; the EF value is "
               f"never used). Parallel mechanism scale {_e(st['parallel']['scale'])}, "
               f"calibration: {_e(st['parallel']['calibration'])}.</p>")
    out.append("<h2>Method</h2>")
    out += _method_html(res.get("method") or {})
    # Statistics.
    out.append("<h2>Agreement statistics</h2>")
    out.append("<p>Difference = estimate - compared value; bias, sd, limits of agreement "
               "(bias +- 1.96 sd), RMSE; r2 = squared Pearson correlation (n.a. when the "
               "estimate is constant). Rotation differences are wrapped to (-180, 180] deg "
               "(359 against -1 is 0); r2 correlates the unwrapped angles.</p>")
    stats = res["statistics"]["statistics"]
    basis = res.get("basis") or res["statistics"].get("basis")
    out.append(_basis_html(basis, list(stats)))
    # R2017 measured against bone poses: its envelope says nothing of a baseline model.
    against_reference = s.get("compared_with") == "reference"
    if against_reference:
        out.append(_envelope_html())
    else:
        out.append(f"<p>R2017's envelope is not shown: it was measured against bone poses, "
                   f"and these statistics compare with {_e(comparison_words(res))}.</p>")
    out += _statistics_html(stats, basis, against_reference)
    summ = res["summary"]["summary"]
    if summ:
        rows = [[_label(c), _fmt(v["rotations"]["mean_abs_bias"]),
                 _fmt(v["rotations"]["mean_sd"]), _fmt(v["rotations"]["mean_rmse"]),
                 _fmt(v["displacements"]["mean_abs_bias"]), _fmt(v["displacements"]["mean_sd"]),
                 _fmt(v["displacements"]["mean_rmse"])] for c, v in summ.items()]
        out.append("<p><b>R2016-style summary</b> (means over the three rotations, deg, and "
                   "the three displacements, mm)</p>")
        out.append(_table(["model", "|bias| rot", "sd rot", "RMSE rot", "|bias| disp",
                           "sd disp", "RMSE disp"], rows))
    grids = _grid_names("bland_altman", _bland_altman_cells(res)[0] or [])
    out += _grid_html(grids, "Bland-Altman grid", image_src, image_width)
    for name, title in (("kinematics", "Kinematics"),
                        ("sensitivity", "Sensitivity analysis of the stiffness coefficients"),
                        ("sweep", "w sweep")):
        src = image_src(name)
        if src:
            out.append(f"<h2 style='page-break-before: always'>{title}</h2>")
            out.append(_img(src, name, image_width))
    out.append("<h2>Solver diagnostics</h2>")
    rows = []
    for code, d in res["diagnostics"].items():
        reasons = {}
        for x in d["not_solved"]:
            reasons[x["reason"]] = reasons.get(x["reason"], 0) + 1
        rows.append([_label(code), f"{d['converged']}/{d['frames']}",
                     _fmt(d["mean_iterations"]), _fmt(d["mean_rms_mm"]),
                     "; ".join(f"{k}: {v}" for k, v in reasons.items()) or "-"])
    out.append(_table(["model", "converged", "mean iterations", "mean marker RMS (mm)",
                       "frames not solved"], rows))
    out.append(f"<p>Generated by KneeMKO {_e(__version__)}.</p></body></html>")
    return "\n".join(out)


# ------------------------------------------------------------- multi-trial report
def _completed(mres):
    """The trials of a multi-trial folder that completed (their results read)."""
    return [t for t in mres["trials"] if t["results"] is not None]


def _pooled_all(mres):
    """The pooled group of every trial (pooled_statistics.json's "all"), or {}."""
    grp = mres["pooled"]["pooled"].get("all")
    return grp if isinstance(grp, dict) and isinstance(grp.get("statistics"), dict) else {}


def _pooled_models(mres):
    """The models pooled over all trials, in the trials' own order."""
    stats = _pooled_all(mres).get("statistics", {})
    order = []
    for t in _completed(mres):
        order += [m for m in t["results"]["settings"]["models"] if m not in order]
    return [m for m in order if m in stats] + [m for m in stats if m not in order]


def _pooled_status(mres):
    """``status(code, dof)``: a DoF's status for a model, from the first trial scoring it."""
    def status(code, dof):
        for t in _completed(mres):
            if code in t["results"]["statistics"]["statistics"]:
                return dof_status(t["results"], code, dof)
        return "free"
    return status


def trial_style(k):
    """The colour (r, g, b) and symbol of the ``k``-th completed trial in the pooled grid."""
    value = TRIAL_COLOURS[k % len(TRIAL_COLOURS)].lstrip("#")
    rgb = tuple(int(value[i:i + 2], 16) for i in (0, 2, 4))
    return rgb, TRIAL_SYMBOLS[(k // len(TRIAL_COLOURS)) % len(TRIAL_SYMBOLS)]


def figure_pooled_bland_altman(mres, keep=None, models=None):
    """The pooled grid: DoFs x models, every trial's scored frames (a colour and symbol
    per trial, named in a legend under the grid), the pooled bias, LoA and RMSE in each
    cell, imposed DoFs greyed (``models``, ``keep``: as :func:`figure_bland_altman`)."""
    return _complete(_pooled_bland_altman_steps(mres, keep, models))


def _pooled_bland_altman_steps(mres, keep=None, models=None):
    """:func:`figure_pooled_bland_altman` in steps (a plot each, then the picture)."""
    models = [m for m in _pooled_models(mres) if models is None or m in models]
    if not models:
        return None
    stats = _pooled_all(mres)["statistics"]
    status = _pooled_status(mres)
    per_trial = []  # (name, style, models, cell function) of each trial with a grid
    for k, t in enumerate(_completed(mres)):
        codes, fn = _bland_altman_cells(t["results"])
        if codes is not None:
            per_trial.append((t["name"], trial_style(k), codes, fn))

    def cell(code, r):
        series = []
        for name, (rgb, symbol), codes, fn in per_trial:
            if code in codes:
                x, y, *_ = fn(code, r)[0][0]
                series.append((x, y, rgb, symbol, name))
        return series, stats[code][DOF_NAMES[r]], status(code, DOF_NAMES[r])

    compared = {_short_comparison(t["results"]) for t in _completed(mres)}
    x_label = f"{compared.pop()} value" if len(compared) == 1 else "compared value"
    with _layout(260 * len(models) + 90, 190 * 6 + 70 + 22 * (len(per_trial) // 4 + 1)) as w:
        plots = yield from _ba_grid(w, models, cell, x_label)
        first = plots["series"]
        entries = [(first[n], n) for n, *_ in per_trial if n in first]
        legend = _legend_row(w, 7, entries, len(models) + 1)
        legend.setColumnCount(min(4, max(1, len(entries))))
        yield
        img = _grab(w)
        if keep is not None:
            keep.update(_geometry(w, plots))
            keep["trials"] = [n for n, *_ in per_trial]
        return img


def _label_text(v):
    return "-" if v in (None, "") else v


def _envelope_row(width_before):
    """R2017's envelope as a table row beside the per-task table's bias and 1.96 sd."""
    from solver.study.bland_altman import R2017_ENVELOPE, ROTATIONS

    row = ["R2017's envelope"] + [""] * (width_before - 1)
    for dof in DOF_NAMES:
        env = R2017_ENVELOPE["rotations" if dof in ROTATIONS else "displacements"]
        row += [f"{env['bias'][0]:g} to {env['bias'][1]:g}", f"up to {env['ci']:g}"]
    return row + [""]


def _task_table_html(mres):
    """R2017's table: task x model rows, bias and 1.96 sd per DoF (table_by_task.csv),
    R2017's envelope in the last row; cells outside it marked, for tasks compared with
    the reference bone poses only."""
    from solver.study.bland_altman import outside_envelope

    by_task = mres["pooled"]["pooled"].get("by_task") or {}
    header = ["task", "model", "trials", "frames"]
    for dof, unit in zip(DOF_NAMES, DOF_UNITS):
        header += [f"{dof} bias ({unit})", f"{dof} 1.96 sd"]
    header.append("outside R2017")
    rows, unmarked = [], set()
    for r in mres["table"]:
        grp = by_task.get(r["task"]) if isinstance(by_task.get(r["task"]), dict) else {}
        against_reference = grp.get("compared_with") == ["reference"]
        if not against_reference:
            unmarked.add(r["task"])
        row = [r["task"], _label(r["model"]), r["trials"], r["frames"]]
        for dof in DOF_NAMES:
            bias, ci = r[f"{dof}_bias"], r[f"{dof}_ci"]
            sd = ci / 1.96 if np.isfinite(ci) else None
            mark = outside_envelope(dof, bias, sd) if against_reference else {}
            row += [_Outside(_fmt(bias)) if mark.get("bias") else _fmt(bias),
                    _Outside(_fmt(ci)) if mark.get("ci") else _fmt(ci)]
        row.append(" ".join(r["outside_envelope"]) if against_reference else "-")
        rows.append(row)
    rows.append(_envelope_row(4))
    out = [_table(header, rows)]
    if unmarked:
        out.append(f"<p>Not marked (compared with something other than reference bone "
                   f"poses, where R2017's envelope says nothing): "
                   f"{_e(', '.join(sorted(unmarked)))}.</p>")
    return out


def _comparisons_text(mres):
    """What the study's trials are compared with, in words (one phrase per kind)."""
    words = []
    for t in _completed(mres):
        w = comparison_words(t["results"])
        if w not in words:
            words.append(w)
    return "; ".join(words) or "nothing (no trial completed)"


def multi_report_html(mres, image_src, image_width=640):
    """The report of a multi-trial study as HTML.

    Parameters
    ----------
    mres : dict
        A multi-trial results folder read by
        :func:`solver.study.multi_results_reader.read_multi_results`.
    image_src : callable(str) -> str or None
        The pooled grid's figures' ``src`` (names ``"pooled_bland_altman"``,
        ``"pooled_bland_altman-2"``... of :data:`GRID_COLUMNS` models each), None to
        leave one out.
    image_width : int or callable(str) -> int
        As :func:`report_html`'s.

    Returns
    -------
    str
        The page: the trials, R2017's per-task table with its envelope, the pooled
        agreement and grid, then a short section per trial. Every value read from the
        folder is escaped.
    """
    from solver.study.results import CONVENTION

    done = _completed(mres)
    title = f"KneeMKO report: {mres['name'] or 'trials'}"
    out = [f"<html><head><meta charset='utf-8'><title>{_e(title)}</title>",
           "<style>body{font-family:sans-serif;font-size:10pt} h1{font-size:16pt}"
           " h2{font-size:13pt} h3{font-size:11pt} table{border-collapse:collapse;"
           "font-size:8pt} th{background:#eee}</style></head><body>"]
    out.append(f"<h1>{_e(title)}</h1>")
    written = _written(mres["marker"]) or "date not recorded"
    workers = mres.get("workers") or "not recorded"
    workers = "in one process" if workers == "in-process" else f"on {workers}"
    out.append(f"<p>KneeMKO {_e(__version__)}; a study of {len(mres['trials'])} trials "
               f"({len(done)} completed); results written {_e(written)}; run "
               f"{_e(workers)}. Compared with: "
               f"<b>{_e(_comparisons_text(mres))}</b>. Kinematics: "
               f"{_e(mres['pooled'].get('convention') or CONVENTION)}.</p>")
    out.append("<h2>Trials</h2>")
    rows = []
    for t in mres["trials"]:
        lab = t["labels"]
        if t["results"] is not None:
            tr = t["results"]["trial"]
            frames, cmp_, status = tr.get("frames"), comparison_words(t["results"]), "ok"
        else:
            frames, cmp_, status = "-", "-", f"failed: {t.get('error') or 'not run'}"
        rows.append([t["name"], _label_text(lab.get("subject")), _label_text(lab.get("task")),
                     _label_text(lab.get("condition")), frames, cmp_, status])
    out.append(_table(["trial", "subject", "task", "condition", "frames", "compared with",
                       "status"], rows))
    out.append("<h2>R2017's table by task</h2>")
    out.append("<p>Per task and model, the agreement over every frame of the task's trials "
               "(each trial on its own scored frames; rotation differences wrapped to "
               "(-180, 180] deg): bias and confidence interval 1.96 sd per DoF, in deg and "
               "mm; frames counted on EF.</p>")
    out.append(_envelope_html())
    out += _task_table_html(mres)
    grp = _pooled_all(mres)
    if grp:
        against_reference = grp.get("compared_with") == ["reference"]
        out.append("<h2>Pooled agreement, all trials</h2>")
        out.append(f"<p>Every model over the frames of the {len(grp.get('trials', []))} "
                   f"trials that scored it (difference = estimate - compared value).</p>")
        out += _statistics_html({m: grp["statistics"][m] for m in _pooled_models(mres)},
                                None, against_reference, status=_pooled_status(mres))
    out += _grid_html(_grid_names("pooled_bland_altman", _pooled_models(mres)),
                      "Pooled Bland-Altman grid", image_src, image_width,
                      "<p>Every trial's scored frames, one colour and symbol per trial; the "
                      "lines and the numbers in each cell are the pooled bias and limits of "
                      "agreement; imposed DoFs are grey.</p>")
    out.append("<h2 style='page-break-before: always'>The trials</h2>")
    for t in mres["trials"]:
        out.append(f"<h3>{_e(t['name'])}</h3>")
        if t["results"] is None:
            out.append(f"<p>Failed: {_e(t.get('error') or 'not run')}</p>")
            continue
        res = t["results"]
        tr, s = res["trial"], res["settings"]
        lab = t["labels"]
        out.append(f"<p>Subject {_e(_label_text(lab.get('subject')))}, task "
                   f"{_e(_label_text(lab.get('task')))}, condition "
                   f"{_e(_label_text(lab.get('condition')))}; file {_e(tr.get('file'))}, "
                   f"{_e(tr.get('frames'))} frames at {_e(tr.get('rate_hz'))} Hz, "
                   f"{_e(tr.get('side'))} knee. Compared with: {_e(comparison_words(res))}. "
                   f"Its figures: <code>kneemko report \"{_e(t['folder'])}\" -o FILE</code>"
                   f".</p>")
        for note in s.get("notes", []):
            out.append(f"<p><i>{_e(note)}</i></p>")
        stats = res["statistics"]["statistics"]
        basis = res.get("basis") or res["statistics"].get("basis")
        out.append(_basis_html(basis, list(stats)))
        out += _statistics_html(stats, basis, s.get("compared_with") == "reference")
    out.append(f"<p>Generated by KneeMKO {_e(__version__)}.</p></body></html>")
    return "\n".join(out)


def _figure_steps(res):
    """{figure name: a function giving its steps} of one trial's report, in order."""
    codes = _bland_altman_cells(res)[0] or []
    steps = {name: (lambda chunk=chunk: _bland_altman_steps(res, models=chunk))
             for name, chunk in _grid_names("bland_altman", codes).items()}
    steps["kinematics"] = lambda: _kinematics_steps(res)
    steps["sensitivity"] = lambda: _sensitivity_steps(res)
    steps["sweep"] = lambda: _in_one_step(figure_sweep, res)
    return steps


def _check_pdf(tmp, out_path, pages):
    """Refuse a PDF the writer did not finish.

    QPdfWriter and ``QTextDocument.print_`` report no error: on a full disk they leave
    an empty or truncated file. A complete one starts with ``%PDF``, ends with ``%%EOF``
    and holds one page object per page of the document.
    """
    from solver.trials import TrialError

    with open(tmp, "rb") as fh:
        data = fh.read()
    found = len(re.findall(rb"/Type\s*/Page(?![A-Za-z])", data))
    if not data.startswith(b"%PDF") or b"%%EOF" not in data[-64:] or found != pages:
        raise TrialError(out_path, "", f"the PDF could not be written completely ({len(data)} "
                         f"bytes, {found} of {pages} pages; is the disk full?); any previous "
                         "report there is unchanged")


def write_report(results_folder, out_path):
    """Write a PDF or HTML report (by extension) from a results folder.

    Parameters
    ----------
    results_folder : str or path
        A folder written by :func:`solver.study.results.write_results` (one trial) or
        :func:`solver.study.results.write_multi_results` (several trials: one report
        of the study, :func:`multi_report_html`).
    out_path : str or path
        ``*.pdf`` or ``*.html``. Written atomically: a failed write (full disk, no
        permission, an incomplete PDF) leaves any previous file there as it was.

    Returns
    -------
    str
        ``out_path``.

    Raises
    ------
    TrialError
        Not a results folder, a wrong extension, or the file could not be written
        (the message names it). No plot widget is left alive either way.
    """
    plan = ReportPlan(results_folder, out_path)
    _ensure_app()
    for _ in plan.figure_steps():
        pass
    return plan.write()


@contextlib.contextmanager
def _damaged(results_folder):
    """A results folder edited or damaged past what its reader checks: one message naming
    the folder, never a traceback; no report is written."""
    from solver.trials import TrialError

    try:
        yield
    except (KeyError, IndexError, TypeError, AttributeError) as err:
        raise TrialError(os.fspath(results_folder), "", f"the results folder is damaged or "
                         f"was not written by this version of KneeMKO ({type(err).__name__}: "
                         f"{err}); no report was written") from None


def _rename_folders(mres, folder, named):
    """Name ``named`` where a multi-trial report read from ``folder`` names it."""
    def renamed(path):
        rel = os.path.relpath(path, folder)
        return named if rel == "." else os.path.join(named, rel)

    mres["folder"] = renamed(mres["folder"])
    for t in mres["trials"]:
        if t.get("folder"):
            t["folder"] = renamed(t["folder"])


class ReportPlan:
    """A report made in three parts, so that the window's export blocks nothing
    (:mod:`app.export`): reading the results folder (any thread), drawing the figures
    (pyqtgraph widgets: the GUI thread, in short steps, :meth:`figure_steps`) and
    writing the file (``QTextDocument`` and ``QPdfWriter`` on images: any thread,
    :meth:`write`). :func:`write_report` does the three at once.

    Parameters
    ----------
    results_folder, out_path
        As :func:`write_report`.
    named_folder : str, optional
        The folder the report names as its results' (the trials' folders of a
        multi-trial report), when ``results_folder`` is a copy that will be moved there;
        default: ``results_folder``.

    Raises
    ------
    TrialError
        As :func:`write_report` (not a results folder, a damaged one, a wrong extension).
    """

    def __init__(self, results_folder, out_path, named_folder=None):
        from solver.study.multi_results_reader import is_multi_results, read_multi_results
        from solver.study.results import read_marker, read_results
        from solver.trials import TrialError

        self.folder, self.out_path = os.fspath(results_folder), os.fspath(out_path)
        self.ext = os.path.splitext(self.out_path)[1].lower()
        if self.ext not in (".html", ".pdf"):
            raise TrialError(self.out_path, "", "the report must end in .pdf or .html")
        #: name -> QImage, filled by :meth:`figure_steps`.
        self.figures = {}
        self._running = None  # the figure being drawn (a generator), closed on cancel
        with _damaged(self.folder):
            if is_multi_results(self.folder):
                mres = read_multi_results(self.folder)
                if named_folder is not None:
                    _rename_folders(mres, self.folder, os.fspath(named_folder))
                self._steps = {name: (lambda chunk=chunk: _pooled_bland_altman_steps(
                    mres, models=chunk)) for name, chunk in _grid_names(
                        "pooled_bland_altman", _pooled_models(mres)).items()}
                self._page = lambda src, width: multi_report_html(mres, src, width)
                self.name = mres["name"]
            else:
                res = read_results(self.folder)
                res["marker"] = read_marker(self.folder)  # when the folder was written
                self._steps = _figure_steps(res)
                self._page = lambda src, width: report_html(res, src, width)
                self.name = res["settings"].get("name", "")

    def n_figures(self):
        """How many figures :meth:`figure_steps` draws (some may come out empty)."""
        return len(self._steps)

    def figure_steps(self):
        """Draw the figures (GUI thread), one short step per item of this generator.

        Yields
        ------
        (int, str)
            The index and name of the figure being drawn. Between two items the caller
            may let the event loop turn; closing the generator (a cancel) deletes the
            figure widget being drawn.
        """
        with _damaged(self.folder):
            for k, (name, steps) in enumerate(self._steps.items()):
                self._running = steps()
                try:
                    while True:
                        next(self._running)
                        yield k, name
                except StopIteration as done:
                    if done.value is not None:
                        self.figures[name] = done.value
                finally:
                    self._running.close()  # a cancel: the widget is deleted now
                    self._running = None

    def write(self, before_commit=None):
        """Write the report file atomically (any thread) from the figures drawn.

        Parameters
        ----------
        before_commit : callable(), optional
            Called once the file is complete in its temporary place and before it is
            renamed into place; what it raises (a cancel) leaves no report file and any
            previous one as it was.

        Returns
        -------
        str
            The report's path.
        """
        with _damaged(self.folder):
            _write_page(self.out_path, self.ext, self._page, self.figures, self.name,
                        before_commit)
        return self.out_path


def _write_page(out_path, ext, page, figs, name, before_commit=None):
    """Write ``page(image_src, image_width)`` with its figures as HTML or PDF, atomically
    (``before_commit``: :meth:`ReportPlan.write`)."""
    from solver.trials import TrialError

    if ext == ".html":
        from PySide6.QtCore import QBuffer, QByteArray, QIODevice

        def data_uri(fig):
            img = figs.get(fig)
            if img is None:
                return None
            ba = QByteArray()
            buf = QBuffer(ba)
            buf.open(QIODevice.WriteOnly)
            img.save(buf, "PNG")
            return "data:image/png;base64," + base64.b64encode(bytes(ba)).decode()

        text = page(data_uri, 640)

        def write(tmp):
            with open(tmp, "w", encoding="utf-8") as fh:
                fh.write(text)
            if before_commit is not None:
                before_commit()
    else:
        from PySide6.QtCore import QMarginsF, QSizeF, QUrl
        from PySide6.QtGui import QPageLayout, QPageSize, QPdfWriter, QTextDocument

        layout = QPageLayout(QPageSize(QPageSize.A4), QPageLayout.Portrait,
                             QMarginsF(15, 15, 15, 15), QPageLayout.Millimeter)
        page_h = layout.paintRectPixels(150).height()

        def width(fig):
            # 1000 px wide, narrower where the figure would be taller than a page (with
            # its heading): a tall grid of few models must not be cut across pages.
            img = figs[fig]
            return int(min(1000, 0.85 * page_h * img.width() / max(1, img.height())))

        doc = QTextDocument()
        for fig, img in figs.items():
            doc.addResource(QTextDocument.ImageResource, QUrl(f"fig://{fig}"), img)
        doc.setHtml(page(lambda n: f"fig://{n}" if n in figs else None, width))

        def write(tmp):
            pdf = QPdfWriter(tmp)
            pdf.setPageLayout(layout)
            pdf.setResolution(150)
            pdf.setTitle(f"KneeMKO report: {name}")
            pdf.setCreator(f"KneeMKO {__version__}")
            rect = pdf.pageLayout().paintRectPixels(pdf.resolution())
            doc.setPageSize(QSizeF(rect.width(), rect.height()))
            doc.print_(pdf)
            del pdf  # the writer closes its file
            _check_pdf(tmp, out_path, doc.pageCount())
            if before_commit is not None:
                before_commit()
    try:
        atomic_write(out_path, write, suffix=ext)
    except OSError as err:
        raise TrialError(out_path, "", f"the report cannot be written "
                         f"({err.strerror or err}); any previous report there is "
                         "unchanged") from None
