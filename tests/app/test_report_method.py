"""The report states the method actually used, the statistics basis and R2017's envelope
(issue 10), and escapes every one of those values."""

import json
import re
import shutil
import subprocess

import pytest

from solver.study.bland_altman import outside_envelope
from solver.study.results import read_results, write_results

EVIL = "<script>alert(1)</script>\"onload=alert(2) '"
DOFS = ("EF", "AA", "IER", "LM", "AP", "PD")


@pytest.fixture(scope="module")
def demo_folder(tmp_path_factory):
    """The demo study (static route) with a coupling, a parallel and an elastic knee."""
    from app.environment import demo_study_path
    from solver.study.run import run_study
    from solver.study.study_file import Study

    study = Study.load(demo_study_path())
    study.settings["models"] = ["none", "hinge", "parallel", "coupling", "elastic"]
    study.settings["sensitivity"]["enabled"] = False
    study.settings["w_sweep"]["enabled"] = False
    folder = tmp_path_factory.mktemp("res") / "demo"
    write_results(run_study(study), folder)
    return folder


def _html(folder):
    from app.report import report_html

    return report_html(read_results(folder), lambda name: None)


def _text(html):
    """The page as a reader sees it: tags removed, entities decoded."""
    import html as h

    return h.unescape(re.sub(r"<[^>]+>", "", html))


def _edit(folder, name, fn):
    p = folder / name
    d = json.loads(p.read_text(encoding="utf-8"))
    fn(d)
    p.write_text(json.dumps(d), encoding="utf-8")


def test_method_section_states_what_was_used(demo_folder):
    method = json.loads((demo_folder / "method.json").read_text())
    text = _text(_html(demo_folder))
    section = text[text.index("Method"):text.index("Agreement statistics")]
    assert "Model built from: a static trial" in section
    assert "Compared with: reference bone poses" in section
    assert "Knee centre: anatomical: the mid-point of the epicondyles" in section
    assert "Coupling curves: calibrated: Walker's (1988) curves shifted to pass through " \
           "the calibration pose" in section
    assert "Parallel mechanism calibration: range" in section
    flexion = -method["parallel"]["pose_U"][0]
    assert f"calibration pose at {round(flexion, 1) + 0.0:.1f} deg of flexion" in section
    lo, hi = method["parallel"]["flexion_range"]  # extension angles
    assert f"assembles from {round(-hi, 1) + 0.0:.1f} to {round(-lo, 1) + 0.0:.1f}" in section
    el = method["elastic"]
    assert f"w used = {el['w_used']:g} (study setting: {el['w_setting']:g})" in section
    auto = el["auto"]
    assert "automatic w (R2016's rule" in section and f"= {auto['w']:g}" in section
    assert ("rule met" if auto["met"] else "rule not met") in section
    if auto["note"]:
        assert auto["note"] in section


def test_envelope_beside_the_statistics_and_cells_outside_it_marked(demo_folder):
    html = _html(demo_folder)
    text = _text(html)
    assert ("bias -10.2 to 13.2 deg for rotations and -10.2 to 7.2 mm for displacements; "
            "confidence interval 1.96 sd up to +-14.8 deg and +-11.1 mm") in text
    assert text.index("R2017's envelope") < text.index("Solver diagnostics")
    stats = json.loads((demo_folder / "statistics.json").read_text())["statistics"]
    want = sum(sum(outside_envelope(dof, c["bias"], c["sd"]).values())
               for per in stats.values() for dof, c in per.items())
    assert want > 0  # the demo's model None has an LM bias of about 10 mm
    marked = re.findall(r"<td style='background:#f6c6c6'><b>[^<]* \*</b></td>", html)
    assert len(marked) == want
    # A bias pushed outside is marked in its own row; within the envelope it is not.
    folder = demo_folder.parent / "outside"
    shutil.copytree(demo_folder, folder)

    def push(d):
        d["statistics"]["hinge"]["IER"]["bias"] = 13.3
        d["statistics"]["hinge"]["IER"]["sd"] = 1.0
        d["statistics"]["hinge"]["AA"]["bias"] = 13.2
        d["statistics"]["hinge"]["AA"]["sd"] = 14.8 / 1.96 - 1e-6
    _edit(folder, "statistics.json", push)
    html = _html(folder)
    hinge = html[html.index("<b>Hinge</b>"):]
    hinge = hinge[:hinge.index("</table>")]
    assert re.search(r"<td>IER</td>.*?<b>13\.30 \*</b>", hinge)
    aa = re.search(r"<tr><td>AA</td>.*?</tr>", hinge).group(0)
    assert "*" not in aa and "<td>13.20</td>" in aa


def test_no_envelope_marks_against_a_baseline_model_or_lab_angles(demo_folder):
    folder = demo_folder.parent / "baseline"
    shutil.copytree(demo_folder, folder)
    _edit(folder, "settings.json", lambda d: d.update(compared_with="model:none"))
    html = _html(folder)
    assert "R2017's envelope is not shown" in _text(html) and " *</b>" not in html
    assert "bias -10.2 to 13.2 deg" not in html
    assert ("these statistics compare with the baseline model None (the study's comparison "
            "is \"baseline\")") in _text(html)
    _edit(folder, "settings.json", lambda d: d.update(compared_with="lab"))
    _edit(folder, "method.json", lambda d: d.update(comparison={
        "kind": "lab", "label": "Plug-in Gait knee angles", "mapping": "EF = -RKneeAngles[0]"}))
    text = _text(_html(folder))
    assert ("Compared with: Plug-in Gait knee angles (the lab's own knee angles in the "
            "file: rotations only; EF = -RKneeAngles[0])") in text
    # The comparison in words (issue 14), not its code ("lab", "model:none").
    assert ("these statistics compare with the lab's own knee angles in the file: "
            "Plug-in Gait knee angles") in text


def test_basis_line_names_the_frames_left_out_per_model(demo_folder):
    basis = json.loads((demo_folder / "statistics.json").read_text())["basis"]
    text = _text(_html(demo_folder))
    assert (f"scored on the {basis['n_common']} frames all models solved (of "
            f"{basis['n_frames']} comparison frames); left out: None 0, Hinge 0, "
            "Parallel (R2016) 0, Coupling 0, Elastic 0") in text
    folder = demo_folder.parent / "lost"
    shutil.copytree(demo_folder, folder)
    _edit(folder, "statistics.json", lambda d: d.update(basis={
        "frames": "common", "n_frames": 85, "n_common": 71,
        "left_out": {"none": 0, "hinge": 0, "parallel": 14, "coupling": 0, "elastic": 0}}))
    text = _text(_html(folder))
    assert ("scored on the 71 frames all models solved (of 85 comparison frames); left out: "
            "None 0, Hinge 0, Parallel (R2016) 14, Coupling 0, Elastic 0") in text
    assert "Parallel (R2016) (on the common frames: 14 frames it solved left out)" in text
    assert "Hinge (on the common frames" not in text
    _edit(folder, "statistics.json", lambda d: d.update(basis={
        "frames": "own", "n_frames": 85, "n_common": None, "left_out": {"none": 0}}))
    assert "each model on the frames it solved (of 85 comparison frames" in \
        _text(_html(folder))


def test_a_real_trial_with_frames_left_out_and_a_functional_knee_centre(shared_data,
                                                                         tmp_path):
    from solver.study.run import run_study
    from solver.study.study_file import Study

    # The trial-mean parallel calibration does not assemble near extension on this trial.
    study = Study.for_trial(shared_data / "isb_sta" / "dataSample_NTU_stepUp.mat")
    study.settings["models"] = ["hinge", "parallel"]
    study.settings["parallel"]["calibration"] = "mean"
    study.settings["model_building"]["knee_centre"] = "functional"
    r = run_study(study)
    lost = r.basis["left_out"]["hinge"]
    assert lost > 0 and r.basis["left_out"]["parallel"] == 0
    write_results(r, tmp_path / "res")
    text = _text(_html(tmp_path / "res"))
    assert (f"scored on the {r.basis['n_common']} frames all models solved (of "
            f"{len(r.time)} comparison frames); left out: Hinge {lost}, Parallel (R2016) 0"
            ) in text
    kc = r.method["knee_centre"]
    assert kc["used"] == "functional"
    assert (f"Knee centre: functional: fitted to the reference bone poses (METHOD Section "
            f"10), fit residual {kc['residual_mm']:.2f} mm") in text
    assert "Model built from: the reference bone poses" in text
    assert "Parallel mechanism calibration: mean: lengths and radii measured at the " \
           "trial-mean pose" in text
    # The Bland-Altman figure plots the frames the statistics were scored on.
    from app.report import _scored_frames

    res = read_results(tmp_path / "res")
    scored = _scored_frames(res, ["hinge", "parallel"], res["reference"][1])
    assert scored.sum() == r.basis["n_common"] < len(r.time)


def test_an_older_folder_without_method_or_basis_still_reports(demo_folder):
    folder = demo_folder.parent / "old"
    shutil.copytree(demo_folder, folder)
    (folder / "method.json").unlink()
    _edit(folder, "statistics.json", lambda d: d.pop("basis"))
    text = _text(_html(folder))
    assert "Method: not recorded in this results folder" in text
    assert "Statistics basis: not recorded" in text
    assert "R2017's envelope" in text


def test_method_and_basis_values_are_escaped(demo_folder, tmp_path):
    from app.report import write_report

    folder = tmp_path / "evil"
    shutil.copytree(demo_folder, folder)

    def method(d):
        d["route"] = EVIL
        d["comparison"] = {"kind": "lab", "label": EVIL, "mapping": EVIL}
        d["knee_centre"] = {"asked": EVIL, "used": EVIL, "residual_mm": EVIL, "source": EVIL}
        d["coupling"] = {"curves": EVIL, "formula": EVIL}
        d["parallel"] = {"calibration": EVIL, "pose_U": [EVIL] * 6, "flexion_range": [EVIL] * 2}
        d["elastic"] = {"w_setting": EVIL, "w_used": EVIL,
                        "auto": {"w": EVIL, "marker_term": EVIL, "energy_term": EVIL,
                                 "met": EVIL, "note": EVIL}}

    def statistics(d):
        d["basis"] = {"frames": "common", "n_frames": EVIL, "n_common": EVIL,
                      "left_out": {"hinge": EVIL, EVIL: EVIL}}
        d["statistics"]["hinge"]["IER"]["bias"] = EVIL
        d["statistics"]["hinge"]["IER"]["sd"] = EVIL

    _edit(folder, "method.json", method)
    _edit(folder, "statistics.json", statistics)
    html = _html(folder).lower()
    assert "<script" not in html and '"onload=' not in html and "'onload" not in html
    assert html.count("&lt;script&gt;") >= 10
    # Values of the wrong type (a list for a name, a dict for a number) are shown, not fatal.
    _edit(folder, "method.json", lambda d: d.update(
        route=[EVIL], knee_centre={"used": [EVIL], "residual_mm": {"a": 1}},
        coupling={"curves": {"x": EVIL}}, parallel={"calibration": [1], "pose_U": {"a": 1}},
        elastic=[EVIL]))
    assert "<script" not in _html(folder).lower()
    out = tmp_path / "report.html"
    write_report(folder, str(out))
    assert "<script" not in out.read_text(encoding="utf-8").lower()


@pytest.mark.skipif(shutil.which("pdftotext") is None, reason="poppler-utils not installed")
def test_pdf_report_shows_the_method_and_the_envelope(demo_folder, tmp_path):
    from app.report import write_report

    out = tmp_path / "report.pdf"
    write_report(demo_folder, str(out))
    text = subprocess.run(["pdftotext", str(out), "-"], capture_output=True,
                          text=True).stdout
    flat = " ".join(text.split())
    stats = json.loads((demo_folder / "statistics.json").read_text())["statistics"]
    marked = [f"{c['bias']:.2f} *" for per in stats.values() for dof, c in per.items()
              if outside_envelope(dof, c["bias"], c["sd"])["bias"]]
    for needle in ("Method", "Knee centre: anatomical", "Coupling curves: calibrated",
                   "R2017's envelope", "scored on the", marked[0]):
        assert needle in flat, needle
