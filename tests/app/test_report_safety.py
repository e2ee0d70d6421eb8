"""Reports never crash the process, never replace a good report with a broken one, and
never let a study's text inject markup into the HTML page."""

import json
import os
import shutil
import subprocess
import sys

import pytest

from solver.trials import TrialError

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
EVIL = "<script>alert(1)</script>\"onload=alert(2) '"


@pytest.fixture(scope="module")
def results_folder(tmp_path_factory):
    """A small results folder (two models, no analyses) of the demo study."""
    from app.environment import demo_study_path
    from solver.study.results import write_results
    from solver.study.run import run_study
    from solver.study.study_file import Study

    study = Study.load(demo_study_path())
    study.settings["models"] = ["none", "elastic"]
    study.settings["sensitivity"]["enabled"] = False
    study.settings["w_sweep"]["enabled"] = False
    folder = tmp_path_factory.mktemp("res") / "demo"
    write_results(run_study(study), folder)
    return folder


@pytest.mark.parametrize("ext", ["pdf", "html"])
def test_report_command_exits_cleanly(tmp_path, ext):
    # Before: the process segfaulted (139) at exit, tearing down undeleted plot widgets.
    demo = tmp_path / "demo"
    shutil.copytree(os.path.join(ROOT, "resources", "demo"), demo)
    out = tmp_path / f"x.{ext}"
    env = dict(os.environ, QT_QPA_PLATFORM="offscreen")
    proc = subprocess.run([sys.executable, "-m", "kneemko", "report", str(demo / "study.json"),
                           "-o", str(out), "--results", str(tmp_path / "results")],
                          capture_output=True, text=True, timeout=300, env=env, cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert out.stat().st_size > 10000 and "report written" in proc.stdout


def test_report_leaves_no_plot_widget_alive(qapp, results_folder, tmp_path):
    import pyqtgraph as pg
    import shiboken6
    from PySide6.QtWidgets import QApplication

    from app.report import write_report

    def plots():  # other tests' windows may still be alive: compare before and after
        return {shiboken6.getCppPointer(w)[0] for w in QApplication.allWidgets()
                if isinstance(w, pg.GraphicsView)}

    before = plots()
    write_report(results_folder, str(tmp_path / "r.html"))
    assert plots() - before == set()


@pytest.mark.parametrize("keep", [0, 3000, -30])
def test_a_pdf_cut_short_by_a_full_disk_keeps_the_previous_report(results_folder, tmp_path,
                                                                   monkeypatch, keep):
    import PySide6.QtGui as QtGui

    from app.report import write_report

    out = tmp_path / "report.pdf"
    write_report(results_folder, str(out))
    good = out.read_bytes()
    assert good.startswith(b"%PDF") and good.rstrip().endswith(b"%%EOF")

    class Writer(QtGui.QPdfWriter):
        def __init__(self, path):
            super().__init__(path)
            self.path = path

    real_print = QtGui.QTextDocument.print_

    def print_on_a_full_disk(doc, writer):
        # The disk fills up: only the first `keep` bytes (negative: all but the last
        # -keep) reach the file, and neither QPdfWriter nor print_ says anything.
        real_print(doc, writer)
        size = os.path.getsize(writer.path)
        with open(writer.path, "r+b") as fh:
            fh.truncate(keep if keep >= 0 else size + keep)

    monkeypatch.setattr(QtGui, "QPdfWriter", Writer)
    monkeypatch.setattr(QtGui.QTextDocument, "print_", print_on_a_full_disk)
    with pytest.raises(TrialError) as err:
        write_report(results_folder, str(out))
    assert str(out) in str(err.value)
    assert out.read_bytes() == good
    assert [p for p in os.listdir(tmp_path) if p.startswith(".tmp-")] == []


def test_an_html_write_error_keeps_the_previous_report(results_folder, tmp_path, monkeypatch):
    import builtins
    import errno

    from app.report import write_report

    out = tmp_path / "report.html"
    out.write_text("the previous report", encoding="utf-8")
    real_open = builtins.open

    def full_open(path, mode="r", *a, **k):
        fh = real_open(path, mode, *a, **k)
        if "w" in mode and os.path.basename(str(path)).startswith(".tmp-"):
            def write(text):
                raise OSError(errno.ENOSPC, "No space left on device")
            fh.write = write
        return fh

    monkeypatch.setattr(builtins, "open", full_open)
    with pytest.raises(TrialError) as err:
        write_report(results_folder, str(out))
    monkeypatch.undo()
    assert str(out) in str(err.value) and "space" in str(err.value)
    assert out.read_text(encoding="utf-8") == "the previous report"
    assert [p for p in os.listdir(tmp_path) if p.startswith(".tmp-")] == []


def _poison(src, dst):
    """A copy of a results folder whose every text field holds markup."""
    shutil.copytree(src, dst)

    def edit(name, fn):
        p = dst / name
        d = json.loads(p.read_text(encoding="utf-8"))
        fn(d)
        p.write_text(json.dumps(d), encoding="utf-8")

    code = "none" + EVIL.replace("/", "|")  # a model code is part of a file name
    for kind in ("kinematics", "comparison"):
        os.rename(dst / f"{kind}_none.csv", dst / f"{kind}_{code}.csv")

    def settings(d):
        d["name"] = d["version"] = d["date"] = d["compared_with"] = EVIL
        d["convention"] = EVIL
        d["notes"] = [EVIL]
        d["models"] = [code if m == "none" else m for m in d["models"]]
        st = d["settings"]
        st["models"] = d["models"]
        st["elastic"]["stiffness"]["name"] = EVIL
        st["elastic"]["stiffness"]["provenance_upper_triangle"][0][0] = EVIL
        st["elastic"]["U0"] = [EVIL] * 6
        st["parallel"]["scale"] = EVIL
        st["parallel"]["calibration"] = EVIL

    def trial(d):
        for k in ("file", "format", "side", "task", "lab", "units", "frames", "rate_hz",
                  "acknowledgement"):
            d[k] = EVIL
        d["markers_per_segment"] = {"thigh": [EVIL, "T2"], "shank": [EVIL]}
        d["conditioning"] = [EVIL]
        d["reference"] = {"frames": EVIL, "rate_hz": EVIL, "source": EVIL}

    def rename(d):
        d[code] = d.pop("none")

    def statistics(d):
        rename(d["statistics"])
        for per in d["statistics"].values():
            for dof in per.values():
                dof["unit"] = dof["dof_status"] = dof["n"] = dof["left_out"] = EVIL
                dof["bias"] = EVIL

    def diagnostics(d):
        rename(d)
        for v in d.values():
            v["label"] = EVIL
            v["frames"] = v["converged"] = EVIL
            v["not_solved"] = [{"frame": 0, "reason": EVIL}]

    edit("settings.json", settings)
    edit("trial.json", trial)
    edit("statistics.json", statistics)
    edit("summary.json", lambda d: (rename(d["summary"]), d.update(compared_with=EVIL)))
    edit("diagnostics.json", diagnostics)
    return code


def test_html_report_escapes_every_value_from_the_study(results_folder, tmp_path):
    from app.report import write_report

    folder = tmp_path / "evil"
    _poison(results_folder, folder)
    out = tmp_path / "report.html"
    write_report(folder, str(out))
    text = out.read_text(encoding="utf-8").lower()
    assert "<script" not in text
    assert '"onload=' not in text and "'onload" not in text
    assert "&lt;script&gt;" in text  # the values are shown, as text


def test_pdf_report_of_the_same_values_is_written(results_folder, tmp_path):
    from app.report import write_report

    folder = tmp_path / "evil"
    _poison(results_folder, folder)
    out = tmp_path / "report.pdf"
    write_report(folder, str(out))
    assert out.read_bytes().startswith(b"%PDF")
