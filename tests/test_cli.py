"""The ``kneemko`` command's headless verbs."""

import json
import subprocess
import sys

from solver.cli import main


def test_bench_json_is_one_object_with_side_by_side_numbers(capsys):
    assert main(["bench", "--json", "--no-study", "--models", "none,hinge", "--frames", "40",
                 "--baseline-frames", "3", "--repeats", "1"]) == 0
    out = json.loads(capsys.readouterr().out)
    rows = {r["model"]: r for r in out["solver"]}
    assert set(rows) == {"none", "hinge"}
    for r in rows.values():
        assert r["converged"] == 40
        assert r["us_per_frame"] > 0 and r["slsqp_us_per_frame"] > 0
        assert abs(r["speedup"] - r["slsqp_us_per_frame"] / r["us_per_frame"]) < 1e-6 * r["speedup"]
    assert out["goal"] == {"us_per_frame": 50.0, "speedup": 100.0}


def test_bench_rejects_unknown_models_without_traceback(capsys):
    assert main(["bench", "--models", "banana"]) == 2
    err = capsys.readouterr().err
    assert "banana" in err and "Traceback" not in err


def test_console_script_help_runs_in_a_fresh_process():
    proc = subprocess.run([sys.executable, "-m", "solver.cli", "--help"], capture_output=True,
                          text=True, timeout=120)
    assert proc.returncode == 0
    assert "bench" in proc.stdout


def test_resources_are_read_through_importlib():
    from solver.resources import load_json

    d = load_json("presets", "stiffness_R2016.json")
    assert d["w"] == 1e-8 and len(d["upper_triangle"]) == 6
