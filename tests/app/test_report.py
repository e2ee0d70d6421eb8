"""Reports from a results folder: PDF (Qt's writer) and HTML."""

import os
import shutil
import subprocess

import pytest

from solver.study.results import write_results
from solver.study.run import run_study
from solver.study.study_file import Study


@pytest.fixture(scope="module")
def results_folder(tmp_path_factory):
    from app.environment import demo_study_path

    study = Study.load(demo_study_path())
    study.settings["models"] = ["none", "spherical", "elastic"]
    study.settings["sensitivity"].update(enabled=True, runs=20, candidates=3000)
    study.settings["w_sweep"].update(enabled=True, n=5)
    folder = tmp_path_factory.mktemp("res") / "demo"
    write_results(run_study(study), folder)
    return folder


@pytest.mark.skipif(shutil.which("pdftoppm") is None, reason="poppler-utils not installed")
def test_pdf_report_has_pages_figures_and_text(results_folder, tmp_path):
    from app.report import write_report

    out = tmp_path / "report.pdf"
    write_report(results_folder, str(out))
    info = subprocess.run(["pdfinfo", str(out)], capture_output=True, text=True).stdout
    pages = int(next(ln.split()[-1] for ln in info.splitlines() if ln.startswith("Pages")))
    assert pages >= 4
    images = subprocess.run(["pdfimages", "-list", str(out)], capture_output=True,
                            text=True).stdout.splitlines()[2:]
    assert len(images) >= 4  # Bland-Altman, kinematics, sensitivity, w sweep
    text = subprocess.run(["pdftotext", str(out), "-"], capture_output=True, text=True).stdout
    for needle in ("Agreement statistics", "assumed", "Solver diagnostics", "Spherical",
                   "R2016-style summary", "n.a."):
        assert needle in text
    # Pages render to images (what a reader sees).
    subprocess.run(["pdftoppm", "-r", "30", "-png", "-f", "1", "-l", "1", str(out),
                    str(tmp_path / "page")], check=True)
    assert any(p.startswith("page") and p.endswith(".png") for p in os.listdir(tmp_path))


def test_html_report_is_one_self_contained_page(results_folder, tmp_path):
    from app.report import write_report

    out = tmp_path / "report.html"
    write_report(results_folder, str(out))
    text = out.read_text(encoding="utf-8")
    assert text.count("data:image/png;base64,") >= 4
    assert "Stiffness matrix" in text and "w = 1e-08" in text
    assert "<script" not in text


def test_report_command_runs_headless_and_refuses_bad_names(tmp_path, capsys):
    from kneemko.cli import main

    assert main(["report", "x.json", "-o", str(tmp_path / "r.docx")]) == 1
    assert "pdf or .html" in capsys.readouterr().err
