"""Reports: what a study shows, as a PDF (Qt's own PDF writer) or a single HTML page.

The report is made from a results folder of ``kneemko run`` (``solver.study.results``),
so the command and the GUI's Export produce the same document. Figures are drawn with
pyqtgraph into offscreen widgets and embedded as PNG images; the PDF is a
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

from solver import __version__
from solver.files import atomic_write
from solver.kinematics import DOF_NAMES, DOF_UNITS

MODEL_COLOURS = {"none": (120, 120, 120), "spherical": (31, 119, 180), "hinge": (255, 127, 14),
                 "parallel": (44, 160, 44), "parallel_soft": (148, 103, 189),
                 "coupling": (214, 39, 40), "elastic": (23, 190, 207)}
MODEL_LABELS = {"none": "None", "spherical": "Spherical", "hinge": "Hinge",
                "parallel": "Parallel (R2016)", "parallel_soft": "Parallel (R2017)",
                "coupling": "Coupling", "elastic": "Elastic"}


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
    return MODEL_COLOURS.get(code, (0, 0, 0))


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


def figure_bland_altman(res):
    """Grid of DoFs x models: difference against the compared value, bias and limits."""
    import pyqtgraph as pg

    models = [m for m in res["settings"]["models"] if m in res["statistics"]["statistics"]]
    if not models:
        return None
    ref_t, ref = res["reference"] if res["reference"] is not None else (None, None)
    if ref is None:
        base = res["settings"]["compared_with"].split(":", 1)[-1]
        ref = res["comparison"][base][1]
    scored = _scored_frames(res, models, ref)
    with _layout(260 * len(models) + 60, 190 * 6 + 40) as w:
        for r, dof in enumerate(DOF_NAMES):
            for c, code in enumerate(models):
                p = w.addPlot(row=r, col=c)
                est = res["comparison"][code][1][:, r]
                ok = np.isfinite(est) & np.isfinite(ref[:, r]) & scored
                p.plot(ref[ok, r], est[ok] - ref[ok, r], pen=None, symbol="o", symbolSize=4,
                       symbolBrush=pg.mkBrush(*_colour(code), 160), symbolPen=None)
                st = res["statistics"]["statistics"][code][dof]
                for v, style in ((st["bias"], pg.QtCore.Qt.SolidLine),
                                 (st["loa_low"], pg.QtCore.Qt.DashLine),
                                 (st["loa_high"], pg.QtCore.Qt.DashLine)):
                    v = _finite(v)
                    if v is not None:
                        p.addLine(y=v, pen=pg.mkPen((0, 0, 0), width=1, style=style))
                if r == 0:
                    p.setTitle(_e(_label(code)), size="9pt")  # a rich-text item
                if c == 0:
                    p.setLabel("left", f"{dof} diff ({DOF_UNITS[r]})")
                if r == 5:
                    p.setLabel("bottom", "compared value")
        return _grab(w)


def figure_kinematics(res):
    """The six DoFs over time: reference (black) and every model."""
    import pyqtgraph as pg

    with _layout(900, 6 * 170 + 60) as w:
        models = res["settings"]["models"]
        for r, dof in enumerate(DOF_NAMES):
            p = w.addPlot(row=r, col=0)
            p.setLabel("left", f"{dof} ({DOF_UNITS[r]})")
            if r == 0:
                p.addLegend(offset=(10, 5), labelTextSize="8pt")
            if res["reference"] is not None:
                t, U = res["reference"]
                p.plot(t, U[:, r], pen=pg.mkPen("k", width=2), name="reference", connect="finite")
            for code in models:
                t, U = res["comparison"][code]
                p.plot(t, U[:, r], pen=pg.mkPen(_colour(code), width=1.5),
                       name=MODEL_LABELS.get(code, code), connect="finite")
            if r == 5:
                p.setLabel("bottom", "time (s)")
        return _grab(w)


def figure_sensitivity(res):
    """Corridors of the sensitivity analysis (mean +-1 and +-1.96 sd, nominal)."""
    import pyqtgraph as pg

    if "sensitivity_corridors" not in res:
        return None
    head, a = res["sensitivity_corridors"]
    col = {h: k for k, h in enumerate(head)}
    frame = a[:, 0]
    with _layout(900, 6 * 160 + 40) as w:
        for r, dof in enumerate(DOF_NAMES):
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


def report_html(res, image_src, image_width=640):
    """The report as HTML.

    Parameters
    ----------
    res : dict
        A results folder read by :func:`solver.study.results.read_results`.
    image_src : callable(str) -> str or None
        Each figure's ``src`` (a data URI or a document resource), None to leave it out.
    image_width : int
        Width of the figures in pixels.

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
    out.append(f"<p>KneeMKO {_e(s.get('version', __version__))}; study run "
               f"{_e(s.get('date', ''))}. Kinematics: {_e(s.get('convention', ''))}.</p>")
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
               f"Compared with: {_e(s.get('compared_with', ''))}.</p>")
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
    from solver.study.bland_altman import outside_envelope

    stats = res["statistics"]["statistics"]
    basis = res.get("basis") or res["statistics"].get("basis")
    out.append(_basis_html(basis, list(stats)))
    # R2017 measured against bone poses: its envelope says nothing of a baseline model.
    against_reference = s.get("compared_with") == "reference"
    if against_reference:
        out.append(_envelope_html())
    else:
        out.append(f"<p>R2017's envelope is not shown: it was measured against bone poses, "
                   f"and these statistics compare with {_e(s.get('compared_with', ''))}.</p>")
    lost = basis.get("left_out", {}) if isinstance(basis, dict) and \
        basis.get("frames") == "common" and isinstance(basis.get("left_out"), dict) else {}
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
                         _fmt(c["rmse"]), _fmt(c["r2"]), c["dof_status"]])
        extra = (f" (on the common frames: {lost[code]} frames it solved left out)"
                 if lost.get(code) else "")
        out.append(f"<p><b>{_e(_label(code))}</b>{_e(extra)}</p>")
        out.append(_table(["DoF", "unit", "n", "left out", "bias", "sd", "1.96 sd", "LoA",
                           "RMSE", "r2", "status"], rows))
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
    for name, title in (("bland_altman", "Bland-Altman grid"), ("kinematics", "Kinematics"),
                        ("sensitivity", "Sensitivity analysis of the stiffness coefficients"),
                        ("sweep", "w sweep")):
        src = image_src(name)
        if src:
            out.append(f"<h2 style='page-break-before: always'>{title}</h2>")
            out.append(f"<p><img src='{_e(src)}' width='{int(image_width)}'></p>")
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


def _figures(res):
    return {"bland_altman": figure_bland_altman(res), "kinematics": figure_kinematics(res),
            "sensitivity": figure_sensitivity(res), "sweep": figure_sweep(res)}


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
        A folder written by :func:`solver.study.results.write_results`.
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
    from solver.study.results import read_results
    from solver.trials import TrialError

    out_path = os.fspath(out_path)
    ext = os.path.splitext(out_path)[1].lower()
    if ext not in (".html", ".pdf"):
        raise TrialError(out_path, "", "the report must end in .pdf or .html")
    _ensure_app()
    res = read_results(results_folder)
    figs = {k: v for k, v in _figures(res).items() if v is not None}
    if ext == ".html":
        from PySide6.QtCore import QBuffer, QByteArray, QIODevice

        def data_uri(name):
            img = figs.get(name)
            if img is None:
                return None
            ba = QByteArray()
            buf = QBuffer(ba)
            buf.open(QIODevice.WriteOnly)
            img.save(buf, "PNG")
            return "data:image/png;base64," + base64.b64encode(bytes(ba)).decode()

        text = report_html(res, data_uri)

        def write(tmp):
            with open(tmp, "w", encoding="utf-8") as fh:
                fh.write(text)
    else:
        from PySide6.QtCore import QMarginsF, QSizeF, QUrl
        from PySide6.QtGui import QPageLayout, QPageSize, QPdfWriter, QTextDocument

        doc = QTextDocument()
        for name, img in figs.items():
            doc.addResource(QTextDocument.ImageResource, QUrl(f"fig://{name}"), img)
        doc.setHtml(report_html(res, lambda n: f"fig://{n}" if n in figs else None,
                                image_width=1000))

        def write(tmp):
            pdf = QPdfWriter(tmp)
            pdf.setPageLayout(QPageLayout(QPageSize(QPageSize.A4), QPageLayout.Portrait,
                                          QMarginsF(15, 15, 15, 15), QPageLayout.Millimeter))
            pdf.setResolution(150)
            pdf.setTitle(f"KneeMKO report: {res['settings'].get('name', '')}")
            pdf.setCreator(f"KneeMKO {__version__}")
            rect = pdf.pageLayout().paintRectPixels(pdf.resolution())
            doc.setPageSize(QSizeF(rect.width(), rect.height()))
            doc.print_(pdf)
            del pdf  # the writer closes its file
            _check_pdf(tmp, out_path, doc.pageCount())
    try:
        atomic_write(out_path, write, suffix=ext)
    except OSError as err:
        raise TrialError(out_path, "", f"the report cannot be written "
                         f"({err.strerror or err}); any previous report there is "
                         "unchanged") from None
    return out_path
