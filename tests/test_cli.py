"""The ``kneemko`` command's headless verbs."""

import json
import subprocess
import sys

import numpy as np
import pytest

from kneemko.cli import main


def test_bench_json_is_one_object_with_side_by_side_numbers(capsys):
    assert main(["bench", "--json", "--no-study", "--no-gui", "--no-real", "--models",
                 "none,hinge", "--frames", "40", "--baseline-frames", "3", "--repeats", "1"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert "real" not in out
    rows = {r["model"]: r for r in out["solver"]}
    assert set(rows) == {"none", "hinge"}
    for r in rows.values():
        assert r["converged"] == 40
        assert r["us_per_frame"] > 0 and r["slsqp_us_per_frame"] > 0
        assert abs(r["speedup"] - r["slsqp_us_per_frame"] / r["us_per_frame"]) < 1e-6 * r["speedup"]
    assert out["goal"] == {"us_per_frame": 50.0, "speedup": 100.0}


ISB_FRAMES = {"dataSample_CSUOHIO_running.mat": 115, "dataSample_NTU_kneeFlex.mat": 120,
              "dataSample_NTU_stepUp.mat": 145, "dataSample_NTU_walking.mat": 89,
              "dataSample_OTTAWA_walking.mat": 120}


def test_bench_json_times_every_model_on_every_isb_trial(shared_data, capsys):
    assert main(["bench", "--json", "--no-study", "--no-gui", "--models", "none,hinge",
                 "--frames", "20", "--baseline-frames", "2", "--repeats", "1"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert {r["model"] for r in out["solver"]} == {"none", "hinge"}  # the same run
    rows = out["real"]
    # OTTAWA walking (.mat and .xml, the same content) counted once.
    assert sorted((r["model"], r["trial"]) for r in rows) == sorted(
        (m, t) for m in ("none", "hinge") for t in ISB_FRAMES)
    keys = {"model", "trial", "frames", "us_per_frame", "calibration_ms", "iterations",
            "converged_share", "us_per_frame_warm"}
    for r in rows:
        assert set(r) == keys
        assert r["frames"] == ISB_FRAMES[r["trial"]]
        assert r["us_per_frame"] > 0 and r["calibration_ms"] >= 0
        assert r["us_per_frame_warm"] > 0
        assert r["iterations"] >= (1.0 if r["model"] == "none" else 2.0)
        assert 0.9 <= r["converged_share"] <= 1.0
    for code, sm in out["real_summary"].items():
        us = [r["us_per_frame"] for r in rows if r["model"] == code]
        assert sm["median_us_per_frame"] == pytest.approx(float(np.median(us)))
        assert sm["worst_ratio"] == pytest.approx(max(us) / float(np.median(us)))


def test_bench_real_counts_a_trial_in_two_formats_once_and_notes_missing_data(tmp_path):
    from solver.bench import bench_real, isb_trials

    for name in ("a.xml", "a.mat", "b.xml", "notes.txt"):
        (tmp_path / name).write_text("x")
    assert [f.name for f in isb_trials(tmp_path)] == ["a.mat", "b.xml"]
    rows, note = bench_real(["none"], 1, folder=tmp_path / "absent")
    assert rows == [] and "absent" in note


def test_bench_rejects_unknown_models_without_traceback(capsys):
    assert main(["bench", "--models", "banana"]) == 2
    err = capsys.readouterr().err
    assert "banana" in err and "Traceback" not in err


def test_console_script_help_runs_in_a_fresh_process():
    proc = subprocess.run([sys.executable, "-m", "kneemko", "--help"], capture_output=True,
                          text=True, timeout=120)
    assert proc.returncode == 0
    assert "bench" in proc.stdout


def test_resources_are_read_through_importlib():
    from solver.resources import load_json

    d = load_json("presets", "stiffness_R2016.json")
    assert d["w"] == 1e-8 and len(d["upper_triangle"]) == 6


def test_inspect_reports_what_was_loaded(shared_data, capsys):
    f = shared_data / "isb_sta" / "dataSample_OTTAWA_walking.mat"
    assert main(["inspect", str(f), "--json"]) == 0
    d = json.loads(capsys.readouterr().out)
    assert d["frames"] == 120 and d["rate_hz"] == 120.0
    assert len(d["markers_per_segment"]["thigh"]) == 4 and d["usable_for_mko"]
    assert d["reference"]["frames"] == 120
    assert any("outside" in w for w in d["warnings"])  # the event past the last frame
    assert "Cereatti" in d["acknowledgement"]


def test_inspect_fails_cleanly_on_bad_files(shared_data, tmp_path, capsys):
    assert main(["inspect", str(shared_data / "c3d" / "c3d_org" / "Eb015si.c3d")]) == 1
    err = capsys.readouterr().err
    assert "SGI/MIPS" in err and "Traceback" not in err
    bad = tmp_path / "notes.c3d"
    bad.write_text("this is not a C3D file, just text " * 40)
    assert main(["inspect", str(bad)]) == 1
    assert "notes.c3d" in capsys.readouterr().err


def test_inspect_exits_non_zero_when_a_segment_cannot_be_solved(shared_data, tmp_path, capsys):
    from solver.trials.c3d import read_c3d, write_c3d

    src = read_c3d(shared_data / "c3d" / "c3d_org" / "Walking_Hybrid_1_1.c3d")
    pts = src.points.copy()
    for lab in ("R_SHANK_1", "R_SHANK_2"):
        pts[:, src.labels.index(lab)] = np.nan  # the shank keeps two markers
    out = tmp_path / "broken.c3d"
    write_c3d(out, src.labels, pts, src.rate)
    assert main(["inspect", str(out)]) == 1
    cap = capsys.readouterr()
    assert "shank marker(s) R_SHANK_1, R_SHANK_2 have no data" in cap.err


def test_bench_gui_load_reaches_the_gui_bench(monkeypatch, capsys):
    """``--gui-load N`` runs the GUI bench with N busy processes (app.bench_gui --load N);
    a count out of range is refused without a traceback."""
    import subprocess

    import solver.bench as B

    seen = []

    def fake_run(cmd, **kwargs):
        seen.append(cmd)
        return subprocess.CompletedProcess(cmd, 1, "", "no display here")

    monkeypatch.setattr(subprocess, "run", fake_run)
    assert B.bench_gui(2)["skipped"].startswith("GUI bench failed")
    assert seen[-1][-3:] == ["app.bench_gui", "--load", "2"]
    B.bench_gui()
    assert seen[-1][-1] == "app.bench_gui"
    assert main(["bench", "--gui-load", "-1", "--no-real", "--no-study"]) == 2
    assert "--gui-load must be from 0 to 16" in capsys.readouterr().err
