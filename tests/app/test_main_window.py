"""The whole window driven as a user would: open the demo, Run, look at every panel."""

import os
import subprocess
import sys

import numpy as np
import pytest


def _image_stats(img, rect=None):
    """Mean and standard deviation of the grey levels of a QImage (or a part of it)."""
    from PySide6.QtGui import QImage

    if rect is not None:
        img = img.copy(*rect)
    img = img.convertToFormat(QImage.Format_Grayscale8)
    w, h, bpl = img.width(), img.height(), img.bytesPerLine()
    a = np.frombuffer(img.constBits(), dtype=np.uint8, count=bpl * h).reshape(h, bpl)[:, :w]
    return float(a.mean()), float(a.std())


@pytest.fixture
def solved_window(qtbot, window, demo_path):
    with qtbot.waitSignal(window.state.sig_study_loaded, timeout=60000):
        window.open_path(demo_path)
    pending = set(window.state.models())
    window.state.sig_result.connect(lambda code: pending.discard(code))
    window.act_run.trigger()  # the user clicks Run
    qtbot.waitUntil(lambda: not pending, timeout=180000)
    return window


def test_one_click_on_run_fills_every_panel_with_the_solvers_numbers(qtbot, solved_window):
    w = solved_window
    s = w.state
    ba, curves = w.panels["bland_altman"], w.panels["curves"]
    for code in s.models():
        run = s.runs[code]
        assert run.result.converged.all()
        t, U = curves.curve_data(code)
        assert len(t) == len(run.U) and np.isfinite(U).any()
        for dof in ("EF", "AA", "IER", "LM", "AP", "PD"):
            assert ba.n_points(code, dof) > 0
            shown, a = ba.cell_values(code, dof), run.agreement[dof]
            assert shown["bias"] == pytest.approx(a.bias)
            assert shown["rmse"] == pytest.approx(a.rmse)
            assert (shown["r2"] is None) == (a.r2 is None)


def test_the_3d_view_and_plots_are_not_blank(qtbot, solved_window):
    w = solved_window
    scene = w.panels["scene"]
    getattr(scene, "render_now", lambda: None)()
    qtbot.wait(200)
    mean, sd = _image_stats(scene.grab().toImage())
    assert sd > 10.0  # a blank (uniform or black) view has a tiny spread
    for key in ("bland_altman", "curves"):
        mean, sd = _image_stats(w.panels[key].grab().toImage())
        assert sd > 10.0


def test_corrupted_file_shows_its_message_and_the_app_stays_alive(qtbot, solved_window,
                                                                   tmp_path):
    w = solved_window
    bad = tmp_path / "corrupted.c3d"
    data = bytearray(open(os.path.join(os.path.dirname(w.state.study.resolve("trial")),
                                       "dynamic.c3d"), "rb").read())
    data[512:1024] = b"\xff" * 512  # trash the parameter section
    bad.write_bytes(bytes(data))
    before = w.state.prepared
    with qtbot.waitSignal(w.state.sig_message, timeout=60000,
                          check_params_cb=lambda level, text: level == "error"):
        w.open_path(str(bad))
    assert "corrupted.c3d" in w.last_error
    assert w.state.prepared is before  # nothing changed
    w.act_run.trigger()  # still usable
    qtbot.waitUntil(lambda: not w.state.runner.is_running(), timeout=120000)


def test_cancel_stops_a_run(qtbot, solved_window):
    import time

    w = solved_window
    s = w.state
    s.run_sensitivity(runs=511)
    qtbot.wait(300)
    t = time.perf_counter()
    w.act_cancel.trigger()
    assert s.runner.wait(5000)
    # Cancel works (the 0.5 s goal is measured by kneemko bench, not asserted here).
    assert time.perf_counter() - t < 5.0
    assert s.sensitivity is None


def test_screenshot_command_writes_a_non_blank_picture(tmp_path):
    png = tmp_path / "window.png"
    env = dict(os.environ, QT_QPA_PLATFORM="offscreen",
               KNEEMKO_SESSION_DIR=str(tmp_path / "session"))
    proc = subprocess.run([sys.executable, "-m", "kneemko", "--screenshot", str(png), "--run"],
                          capture_output=True, text=True, timeout=300, env=env)
    assert proc.returncode == 0, proc.stderr[-2000:]
    from PySide6.QtGui import QImage

    img = QImage(str(png))
    assert img.width() >= 1600 and img.height() >= 1000
    mean, sd = _image_stats(img)
    assert sd > 20.0


def test_after_run_the_analyses_fill_too_and_export_writes_report_and_csv(qtbot,
                                                                         solved_window,
                                                                         tmp_path):
    w = solved_window
    s = w.state
    qtbot.waitUntil(lambda: s.sweep is not None and s.sensitivity is not None,
                    timeout=180000)
    out = tmp_path / "report.pdf"
    assert w.export_report(str(out)) == str(out)
    assert out.stat().st_size > 10000
    folder = tmp_path / "report_results"
    assert (folder / "statistics.csv").exists() and (folder / "kinematics_elastic.csv").exists()
    assert (folder / "sensitivity_corridors.csv").exists() and (folder / "w_sweep.csv").exists()
