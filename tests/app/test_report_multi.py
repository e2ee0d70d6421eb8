"""Reports of multi-trial results folders (issue 13) and the report's figures and words
(issue 14): the window's model colours, a legend of every curve off the axes, imposed
DoFs greyed, the date of a GUI export and the comparison in words."""

from __future__ import annotations

import csv
import json
import os
import shutil
import subprocess
from html.parser import HTMLParser

import numpy as np
import pytest

from solver.resources import resource_path
from solver.study.bland_altman import outside_envelope
from solver.study.multi_trial import run_many, task_table
from solver.study.results import read_marker, read_results, write_multi_results
from solver.study.study_file import FORMAT, trial_entries
from solver.trials.trial import TrialError

DEMO_DIR = os.path.dirname(str(resource_path("demo", "study.json")))
DOFS = ("EF", "AA", "IER", "LM", "AP", "PD")


def _entry(**over):
    d = {"name": "demo", "trial": os.path.join(DEMO_DIR, "dynamic.c3d"),
         "static": os.path.join(DEMO_DIR, "static.c3d"),
         "reference": os.path.join(DEMO_DIR, "reference_poses.csv"),
         "static_reference": os.path.join(DEMO_DIR, "static_reference_poses.csv"),
         "marker_set": os.path.join(DEMO_DIR, "markerset.json"),
         "labels": {"subject": "synthetic", "task": "stair ascent"}}
    d.update(over)
    return d


def _study_doc():
    """Two short demo trials of two tasks and one that fails; models none and hinge."""
    return {"format": FORMAT, "name": "two demos", "models": ["none", "hinge"],
            "trials": [_entry(), _entry(name="demo short", crop=[0, 80],
                                        labels={"subject": "s2", "task": "step-up",
                                                "condition": "short"}),
                       _entry(name="broken", trial=os.path.join(DEMO_DIR, "missing.c3d"))]}


@pytest.fixture(scope="module")
def multi(tmp_path_factory):
    """(MultiTrialResults, its results folder)."""
    root = tmp_path_factory.mktemp("multi")
    entries = trial_entries(_study_doc(), str(root), str(root / "study.json"))
    res = run_many(entries, workers=1, name="two demos")
    assert list(res.trials) == ["demo", "demo short"] and list(res.errors) == ["broken"]
    folder = root / "results"
    write_multi_results(res, folder)
    return res, folder


class _Tables(HTMLParser):
    """The tables of a page: [[cell text, ...] per row] per table (header row first)."""

    def __init__(self):
        super().__init__()
        self.tables, self._cell = [], None

    def handle_starttag(self, tag, attrs):
        if tag == "table":
            self.tables.append([])
        elif tag == "tr" and self.tables:
            self.tables[-1].append([])
        elif tag in ("td", "th"):
            self._cell = ""

    def handle_endtag(self, tag):
        if tag in ("td", "th") and self._cell is not None:
            self.tables[-1][-1].append(self._cell.strip())
            self._cell = None

    def handle_data(self, data):
        if self._cell is not None:
            self._cell += data


def _tables(text):
    p = _Tables()
    p.feed(text)
    return p.tables


def _text(page):
    import html
    import re

    return " ".join(html.unescape(re.sub(r"<[^>]+>", " ", page)).split())


def _count(img, rgb, box=None):
    """Pixels of exactly ``rgb`` in a QImage (inside ``box`` = (x0, y0, x1, y1))."""
    from PySide6.QtGui import QImage

    img = img.convertToFormat(QImage.Format_RGB888)
    w, h, bpl = img.width(), img.height(), img.bytesPerLine()
    a = np.frombuffer(bytes(img.constBits()), np.uint8).reshape(h, bpl)[:, :3 * w]
    a = a.reshape(h, w, 3)
    if box is not None:
        x0, y0, x1, y1 = (int(round(v)) for v in box)
        a = a[max(y0, 0):y1, max(x0, 0):x1]
    return int(np.all(a == np.array(rgb, np.uint8), axis=-1).sum())


def _rgb(hex_colour):
    v = hex_colour.lstrip("#")
    return tuple(int(v[i:i + 2], 16) for i in (0, 2, 4))


def test_multi_html_report_has_the_trials_and_the_task_table_of_the_folder(multi, tmp_path):
    from app.report import write_report

    res, folder = multi
    out = tmp_path / "study.html"
    write_report(folder, str(out))
    page = out.read_text(encoding="utf-8")
    tables = _tables(page)
    # The trials: name, labels, frames, what each was compared with, status or message.
    trials = next(t for t in tables if t[0][:2] == ["trial", "subject"])
    assert [r[0] for r in trials[1:]] == ["demo", "demo short", "broken"]
    assert trials[2][1:5] == ["s2", "step-up", "short",
                              str(read_results(folder / "trials" / "demo short")["trial"]
                                  ["frames"])]
    assert trials[1][5] == "reference bone poses (CSV reference_poses.csv)"
    assert trials[3][-1].startswith("failed: ") and "missing.c3d" in trials[3][-1]
    # R2017's per-task table: the numbers of table_by_task.csv (and of task_table).
    table = next(t for t in tables if t[0][:4] == ["task", "model", "trials", "frames"])
    with open(folder / "table_by_task.csv", encoding="utf-8") as fh:
        csv_rows = list(csv.DictReader(fh))
    ours = {(r["task"], r["model"]): r for r in task_table(res)}
    labels = {"none": "None", "hinge": "Hinge"}
    assert len(table) == 1 + len(csv_rows) + 1  # header, rows, R2017's envelope
    for row, want in zip(table[1:], csv_rows):
        assert row[:4] == [want["task"], labels[want["model"]], want["trials"], want["frames"]]
        mine = ours[(want["task"], want["model"])]
        for k, dof in enumerate(DOFS):
            for j, q in enumerate(("bias", "ci")):
                cell = row[4 + 2 * k + j]
                value = float(want[f"{dof}_{q}"])
                assert value == pytest.approx(mine[f"{dof}_{q}"], abs=1e-12)
                marked = outside_envelope(dof, mine[f"{dof}_bias"],
                                          mine[f"{dof}_ci"] / 1.96)[q]
                assert cell == (f"{value:.2f} *" if marked else f"{value:.2f}"), (row, dof, q)
        assert row[-1] == want["outside_envelope"]
    assert any(c.endswith(" *") for r in table[1:-1] for c in r)  # none's LM bias is out
    assert table[-1][0] == "R2017's envelope" and table[-1][4:6] == ["-10.2 to 13.2",
                                                                    "up to 14.8"]
    assert table[-1][10:12] == ["-10.2 to 7.2", "up to 11.1"]
    # The pooled agreement table (all trials) and the pooled grid, then each trial.
    pooled = json.loads((folder / "pooled_statistics.json").read_text())["pooled"]["all"]
    text = _text(page)
    assert "Pooled agreement, all trials" in text and "Pooled Bland-Altman grid" in text
    assert f"{pooled['statistics']['hinge']['IER']['rmse']:.2f}" in text
    assert page.count("data:image/png;base64,") == 1
    sub = read_results(folder / "trials" / "demo short")["statistics"]["statistics"]
    section = text[text.index("The trials"):]
    assert f"{sub['hinge']['EF']['bias']:.2f}" in section and "Failed:" in section
    assert "<script" not in page and page.rstrip().endswith("</html>")
    written = read_marker(folder)["date"].replace("T", " ").replace("+00:00", " UTC")
    assert f"results written {written}" in text


@pytest.mark.skipif(shutil.which("pdftoppm") is None, reason="poppler-utils not installed")
def test_multi_pdf_report_with_the_pooled_grid(multi, tmp_path):
    from app.report import write_report

    _, folder = multi
    out = tmp_path / "study.pdf"
    write_report(folder, str(out))
    text = subprocess.run(["pdftotext", str(out), "-"], capture_output=True, text=True).stdout
    flat = " ".join(text.split())
    for needle in ("KneeMKO report: two demos", "R2017's table by task", "stair ascent",
                   "step-up", "Pooled Bland-Altman grid", "demo short", "missing.c3d",
                   "Generated by KneeMKO"):
        assert needle in flat, needle
    images = subprocess.run(["pdfimages", "-list", str(out)], capture_output=True,
                            text=True).stdout.splitlines()[2:]
    assert len(images) == 1  # the pooled grid
    subprocess.run(["pdftoppm", "-r", "40", "-png", "-f", "2", "-l", "2", str(out),
                    str(tmp_path / "page")], check=True)
    assert any(p.startswith("page") for p in os.listdir(tmp_path))


def test_pooled_grid_colours_each_trial_and_greys_imposed_dofs(multi, qapp):
    from app.colours import IMPOSED_COLOUR
    from app.report import (
        IMPOSED_BACKGROUND,
        TRIAL_COLOURS,
        figure_pooled_bland_altman,
    )
    from solver.study.multi_results_reader import read_multi_results

    _, folder = multi
    keep = {}
    img = figure_pooled_bland_altman(read_multi_results(folder), keep)
    assert keep["trials"] == ["demo", "demo short"]
    status = read_results(folder / "trials" / "demo")["statistics"]["statistics"]["hinge"]
    for dof in DOFS:
        box = keep[("none", dof)]
        for colour in TRIAL_COLOURS[:2]:  # both trials' points, in their colours
            assert _count(img, _rgb(colour), box) > 10, dof
        assert _count(img, _rgb(IMPOSED_COLOUR), box) == 0
        box = keep[("hinge", dof)]
        if status[dof]["dof_status"] == "imposed":
            assert _count(img, _rgb(TRIAL_COLOURS[0]), box) == 0
            assert _count(img, _rgb(IMPOSED_COLOUR), box) > 10
            area = (box[2] - box[0]) * (box[3] - box[1])
            assert _count(img, _rgb(IMPOSED_BACKGROUND), box) > 0.5 * area
        else:
            assert _count(img, _rgb(TRIAL_COLOURS[0]), box) > 10
    assert [d for d in DOFS if status[d]["dof_status"] == "imposed"] == list(DOFS[1:])


@pytest.fixture(scope="module")
def single(multi):
    """One trial's results folder (the demo, models none and hinge)."""
    return multi[1] / "trials" / "demo"


def test_report_colours_are_the_windows_and_imposed_dofs_are_grey(single, qapp):
    import app.colours
    import app.report
    from app.colours import IMPOSED_COLOUR
    from app.report import IMPOSED_BACKGROUND, figure_bland_altman

    assert app.report.MODEL_COLOURS is app.colours.MODEL_COLOURS  # no table of its own
    res = read_results(single)
    keep = {}
    img = figure_bland_altman(res, keep)
    none, hinge = _rgb(app.colours.MODEL_COLOURS["none"]), \
        _rgb(app.colours.MODEL_COLOURS["hinge"])
    for dof in DOFS:
        assert _count(img, none, keep[("none", dof)]) > 10, dof
        box = keep[("hinge", dof)]
        area = (box[2] - box[0]) * (box[3] - box[1])
        if res["statistics"]["statistics"]["hinge"][dof]["dof_status"] == "imposed":
            assert _count(img, hinge, box) == 0, dof
            assert _count(img, _rgb(IMPOSED_COLOUR), box) > 10, dof
            assert _count(img, _rgb(IMPOSED_BACKGROUND), box) > 0.5 * area, dof
        else:
            assert _count(img, hinge, box) > 10, dof
            assert _count(img, _rgb(IMPOSED_BACKGROUND), box) < 0.01 * area, dof


def test_cells_write_bias_loa_and_rmse_and_say_imposed():
    from app.report import cell_text

    st = {"bias": -0.001, "loa_low": -1.234, "loa_high": 2.0, "rmse": 0.5, "r2": None}
    free = cell_text(st, "free")
    assert "bias 0.00" in free and "LoA [-1.23, 2.00]" in free and "RMSE 0.50" in free
    assert "imposed" not in free
    imposed = cell_text(st, "imposed")
    from app.colours import IMPOSED_COLOUR

    assert f"color:{IMPOSED_COLOUR}" in imposed and "imposed" in imposed
    assert "&lt;b&gt;" in cell_text({**st, "bias": "<b>"}, "free")  # escaped
    assert "not given by the comparison" in cell_text(st, "not given")  # lab angles: no LM


def test_kinematics_legend_names_every_curve_and_lies_under_the_plots(single, qapp):
    import app.colours
    from app.report import figure_kinematics

    keep = {}
    img = figure_kinematics(read_results(single), keep)
    names, (x0, y0, x1, y1), colours = keep["legend"]
    assert names == ["reference bone poses", "None", "Hinge"]
    assert colours == [app.colours.REFERENCE_COLOUR, app.colours.MODEL_COLOURS["none"],
                       app.colours.MODEL_COLOURS["hinge"]]
    for key, box in keep.items():
        if key == "legend":
            continue
        assert y0 >= box[3] - 1, key  # below every plot: it covers no curve
    assert x1 - x0 > 100 and y1 > y0
    for code in ("none", "hinge"):  # the curves are drawn in the window's colours
        assert _count(img, _rgb(app.colours.MODEL_COLOURS[code])) > 50


def test_a_gui_export_has_its_date_and_names_the_comparison(qtbot, tmp_path, demo_path):
    """The window's Export: its results have no run date (StudyResults.date is "");
    the report gives the folder's written time and the comparison in words."""
    from app.main_window import MainWindow

    w = MainWindow(session_folder=str(tmp_path / "session"))
    qtbot.addWidget(w)
    with qtbot.waitSignal(w.state.sig_study_loaded, timeout=60000):
        w.open_path(demo_path)
    w.state.set_models(["none", "hinge"])
    pending = set(w.state.models())
    w.state.sig_result.connect(lambda code: pending.discard(code))
    w.state.run_models()
    qtbot.waitUntil(lambda: not pending, timeout=120000)
    try:
        out = w.export_report(str(tmp_path / "r.html"))
        assert out == str(tmp_path / "r.html")
    finally:
        w.state.cancel()
        w.state.runner.wait(5000)
    folder = tmp_path / "r_results"
    assert json.loads((folder / "settings.json").read_text())["date"] == ""  # as it is
    written = read_marker(folder)["date"].replace("T", " ").replace("+00:00", " UTC")
    text = _text((tmp_path / "r.html").read_text(encoding="utf-8"))
    assert f"results written {written}" in text
    assert "Compared with: reference bone poses (CSV reference_poses.csv)" in text


def test_baseline_comparison_in_words_and_date_of_a_run(single, tmp_path):
    from app.report import report_html

    res = read_results(single)
    res["marker"] = read_marker(single)
    text = _text(report_html(res, lambda n: None))
    assert f"study run {res['settings']['date']}" in text
    res["settings"]["compared_with"] = "model:none"
    res["trial"]["reference"] = None
    text = _text(report_html(res, lambda n: None))
    assert "Compared with: the baseline model None (no reference)" in text


def test_kneemko_report_on_a_multi_trial_study_and_its_folder(multi, tmp_path, capsys):
    from kneemko.cli import main

    _, folder = multi
    out = tmp_path / "a.html"
    assert main(["report", str(folder), "-o", str(out)]) == 0  # the results folder itself
    assert "R2017's table by task" in out.read_text(encoding="utf-8")
    study = tmp_path / "study.json"
    study.write_text(json.dumps(_study_doc()))
    assert main(["report", str(study), "-o", str(out), "--results", str(folder)]) == 0
    # Without results: run (in this process) and written beside the study, then reported.
    assert main(["report", str(study), "-o", str(tmp_path / "b.pdf")]) == 0
    made = tmp_path / "kneemko_results" / "two demos"
    assert read_marker(made) is not None and (made / "trials" / "demo short").is_dir()
    assert (tmp_path / "b.pdf").read_bytes().startswith(b"%PDF")
    capsys.readouterr()
    # A single trial's results folder given as STUDY is reported as before.
    single_out = tmp_path / "single.html"
    assert main(["report", str(folder / "trials" / "demo"), "-o", str(single_out)]) == 0
    assert "Agreement statistics" in single_out.read_text(encoding="utf-8")


def test_a_damaged_multi_folder_is_one_message_and_no_report(multi, tmp_path):
    from app.report import write_report
    from solver.study.multi_results_reader import read_multi_results

    _, folder = multi
    bad = tmp_path / "bad"
    shutil.copytree(folder, bad, symlinks=True)
    index = json.loads((bad / "trials.json").read_text())
    index["trials"][0]["folder"] = "../../elsewhere"
    (bad / "trials.json").write_text(json.dumps(index))
    with pytest.raises(TrialError) as err:
        read_multi_results(bad)
    assert err.value.file == str(bad / "trials.json") and err.value.field == "trials[0].folder"
    shutil.copy(folder / "trials.json", bad / "trials.json")
    with open(bad / "table_by_task.csv", "w", encoding="utf-8") as fh:
        fh.write("task,model\nwalking,none\n")
    out = tmp_path / "r.html"
    with pytest.raises(TrialError) as err:
        write_report(bad, str(out))
    assert err.value.file == str(bad / "table_by_task.csv") and "missing" in str(err.value)
    assert not out.exists()
    assert np.isfinite(read_multi_results(folder)["table"][0]["EF_bias"])
    # Pooled statistics emptied or of the wrong type (a KeyError and a TypeError in the
    # report before): one message naming the folder, no report, no traceback.
    shutil.copy(folder / "table_by_task.csv", bad / "table_by_task.csv")
    pooled = json.loads((folder / "pooled_statistics.json").read_text())
    for damage in ({}, "x"):
        doc = json.loads(json.dumps(pooled))
        doc["pooled"]["all"]["statistics"] = {m: damage for m in
                                              doc["pooled"]["all"]["statistics"]}
        (bad / "pooled_statistics.json").write_text(json.dumps(doc))
        with pytest.raises(TrialError) as err:
            write_report(bad, str(out))
        assert err.value.file == str(bad) and "damaged" in str(err.value)
        assert not out.exists()


def test_wide_grids_are_split_in_figures_of_four_models(single):
    """Seven models side by side would be unreadable on A4: 4 + 3 models, each a page."""
    from app.report import _grid_names, report_html
    from solver.joint_models import MODELS

    codes = list(MODELS)
    assert len(codes) == 7
    assert _grid_names("bland_altman", codes) == {"bland_altman": codes[:4],
                                                   "bland_altman-2": codes[4:]}
    asked = []
    page = report_html(read_results(single), lambda n: asked.append(n) or f"fig://{n}")
    assert [n for n in asked if n.startswith("bland_altman")] == ["bland_altman"]
    assert "<h2 style='page-break-before: always'>Bland-Altman grid</h2>" in page


def test_multi_report_escapes_every_value_of_the_folder(multi, tmp_path):
    from app.report import write_report

    evil = "<script>alert(1)</script>\"onload=alert(2) '"
    _, folder = multi
    bad = tmp_path / "evil"
    shutil.copytree(folder, bad, symlinks=True)
    index = json.loads((bad / "trials.json").read_text())
    index["name"] = evil
    for t in index["trials"]:
        t["name"], t["labels"] = evil + t["name"], {"subject": evil, "task": evil,
                                                    "condition": evil}
    index["trials"][-1]["error"] = evil
    (bad / "trials.json").write_text(json.dumps(index))
    with open(bad / "table_by_task.csv", encoding="utf-8") as fh:
        rows = list(csv.reader(fh))
    for r in rows[1:]:
        r[0] = evil
    with open(bad / "table_by_task.csv", "w", encoding="utf-8", newline="") as fh:
        csv.writer(fh).writerows(rows)
    out = tmp_path / "r.html"
    write_report(bad, str(out))
    page = out.read_text(encoding="utf-8").lower()
    assert "<script" not in page and '"onload=' not in page and "'onload" not in page
    assert page.count("&lt;script&gt;") >= 10
