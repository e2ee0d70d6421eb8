"""Study files, the study runner, the results folder and ``kneemko run``."""

import json
import os

import numpy as np
import pytest

from kneemko.cli import main
from solver.study import results as results_mod
from solver.study.results import read_results, write_results
from solver.study.run import run_study
from solver.study.study_file import Study
from solver.trials import TrialError


def test_study_defaults_validation_and_round_trip(tmp_path):
    d = {"format": "kneemko-study", "trial": "data/walk.c3d", "static": "data/static.c3d",
         "models": ["none", "elastic"], "elastic": {"w": 1e-9}}
    st = Study.from_dict(d, folder=str(tmp_path))
    assert st.settings["elastic"]["w"] == 1e-9
    assert st.settings["sensitivity"]["runs"] == 511
    assert st.stiffness().provenance[4, 5] == "assumed"
    assert st.resolve("trial") == os.path.join(str(tmp_path), "data", "walk.c3d")
    out = tmp_path / "sub" / "study.json"
    out.parent.mkdir()
    st.save(out)
    saved = json.loads(out.read_text())
    assert saved["trial"] == os.path.join("..", "data", "walk.c3d")  # relative to the file
    again = Study.load(out)
    assert again.resolve("static") == st.resolve("static")
    with pytest.raises(TrialError, match="unknown setting 'wieght'"):
        Study.from_dict({**d, "elastic": {"wieght": 1}})
    with pytest.raises(TrialError, match="banana"):
        Study.from_dict({**d, "models": ["banana"]})
    with pytest.raises(TrialError, match="names no trial"):
        Study.from_dict({"format": "kneemko-study"})
    with pytest.raises(TrialError, match="not a study file"):
        Study.from_dict({"trial": "x"})


@pytest.fixture(scope="module")
def ottawa_results():
    from pathlib import Path

    shared = Path(__file__).resolve().parents[2] / "shared" / "data"
    path = shared / "isb_sta" / "dataSample_OTTAWA_walking.mat"
    if not path.exists():
        pytest.skip("shared data not available")
    return run_study(Study.for_trial(path))


def test_isb_study_runs_every_model_against_the_reference(ottawa_results):
    r = ottawa_results
    assert r.compared_with == "reference"
    assert set(r.runs) == {"none", "spherical", "hinge", "parallel", "parallel_soft",
                           "coupling", "elastic"}
    for run in r.runs.values():
        assert run.result.converged.all()
    sph = r.runs["spherical"]
    np.testing.assert_allclose(sph.U[:, 3:], 0.0, atol=1e-8)
    for k, dof in enumerate(("LM", "AP", "PD")):
        a = sph.agreement[dof]
        assert a.r2 is None  # constant estimate: not available
        assert a.bias == pytest.approx(-np.nanmean(r.U_reference[:, 3 + k]), abs=1e-8)
    hinge = r.runs["hinge"]
    assert hinge.agreement["AA"].r2 is None and hinge.agreement["EF"].r2 > 0.9
    none = r.runs["none"].agreement
    # No constraint: errors of the order of the soft tissue artefact (mm, degrees).
    assert 1.0 < none["AP"].rmse < 20.0 and 0.5 < none["EF"].rmse < 10.0


def test_results_folder_round_trip_and_atomicity(ottawa_results, tmp_path, monkeypatch):
    out = tmp_path / "res"
    write_results(ottawa_results, out)
    back = read_results(out)
    np.testing.assert_allclose(back["comparison"]["hinge"][1], ottawa_results.runs["hinge"].U,
                               rtol=1e-15, atol=1e-12)
    assert back["statistics"]["statistics"]["spherical"]["LM"]["r2"] == "not available"
    assert back["diagnostics"]["none"]["converged_share"] == 1.0
    assert "degrees and millimetres" in back["settings"]["convention"]
    stats = (out / "statistics.csv").read_text()
    assert "not available" in stats and stats.count("\n") == 1 + 7 * 6
    # An interrupted write leaves the previous folder untouched and no debris.
    before = sorted(os.listdir(out))

    def boom(*a, **k):
        raise RuntimeError("disk full")

    monkeypatch.setattr(results_mod, "_write_all", boom)
    with pytest.raises(RuntimeError):
        write_results(ottawa_results, out)
    assert sorted(os.listdir(out)) == before
    assert [p for p in os.listdir(tmp_path) if p.startswith(".kneemko")] == []


def test_cli_run_json_keyed_by_model_and_dof(shared_data, tmp_path, capsys):
    out = tmp_path / "cli"
    rc = main(["run", str(shared_data / "isb_sta" / "dataSample_CSUOHIO_running.mat"),
               "--models", "none,spherical", "--out", str(out), "--json"])
    assert rc == 0
    d = json.loads(capsys.readouterr().out)
    assert set(d["statistics"]) == {"none", "spherical"}
    assert set(d["statistics"]["none"]) == {"EF", "AA", "IER", "LM", "AP", "PD"}
    assert d["converged_share"]["none"] == 1.0
    assert (out / "statistics.json").exists()


def test_cli_run_bad_input_writes_nothing(tmp_path, capsys):
    bad = tmp_path / "study.json"
    bad.write_text(json.dumps({"format": "kneemko-study", "trial": "missing.c3d"}))
    out = tmp_path / "out"
    assert main(["run", str(bad), "--out", str(out)]) == 1
    err = capsys.readouterr().err
    assert "missing.c3d" in err and "not found" in err and "Traceback" not in err
    assert not out.exists()
    assert main(["run", str(bad), "--models", "none,banana"]) == 1
    assert "banana" in capsys.readouterr().err


def test_trial_without_reference_compares_models_with_a_baseline(shared_data, tmp_path):
    d = {"format": "kneemko-study", "trial": str(shared_data / "trc" / "subject01_walk1.trc"),
         "static": str(shared_data / "trc" / "subject01_static.trc"),
         "marker_set": "preset:opensim_gait2392", "models": ["none", "spherical", "hinge"]}
    r = run_study(Study.from_dict(d, folder=str(tmp_path)))
    assert r.U_reference is None and r.compared_with == "model:none"
    assert r.runs["none"].agreement is None  # the baseline is not compared with itself
    assert r.runs["hinge"].agreement["EF"].n == 151
    assert any("no reference is available" in n for n in r.notes)
    write_results(r, tmp_path / "res")
    assert read_results(tmp_path / "res")["reference"] is None


def test_results_written_back_to_c3d_read_back_identically(tmp_path):
    from solver.study.export_c3d import export_c3d, read_exported_kinematics
    from solver.study.run import prepare
    from solver.trials.c3d import read_c3d

    demo = Study.load(os.path.join(os.path.dirname(__file__), "..", "resources", "demo",
                                   "study.json"))
    demo.settings["models"] = ["none", "spherical"]
    p = prepare(demo)
    r = run_study(demo, prepared=p)
    r.runs["none"].result.x[5] = np.nan  # a frame a model could not solve: a gap
    r.runs["none"].result.U[5] = np.nan
    out = tmp_path / "mko.c3d"
    export_c3d(out, r, p)
    back = read_exported_kinematics(out)
    for code in ("none", "spherical"):
        np.testing.assert_allclose(back[code], r.runs[code].result.U, atol=2e-4, rtol=1e-6)
    assert np.isnan(back["none"][5]).all()
    content = read_c3d(out)
    j = content.labels.index("spherical:LE")
    le = p.model.marker_names.index("LE")
    expect = p.model.markers_from_x(r.runs["spherical"].result.x)[:, le]
    np.testing.assert_allclose(content.points[:, j], expect, atol=1e-6)  # float32 in mm


def test_parallel_calibration_at_extension_assembles_over_the_whole_trial(shared_data):
    """Calibrated at the trial-mean pose (METHOD 10), the generic mechanism of NTU
    knee flexion cannot reach extension; calibrated at the geometry's own pose, or by
    default on a pose whose path spans the trial ("range"), it can."""
    path = shared_data / "isb_sta" / "dataSample_NTU_kneeFlex.mat"
    mean = run_study(Study.for_trial(path, models=["parallel"],
                                     parallel={"calibration": "mean"}))
    assert run_study(Study.for_trial(path, models=["parallel"])).runs[
        "parallel"].result.converged.all()
    ext = run_study(Study.for_trial(path, models=["parallel"],
                                    parallel={"calibration": "extension"}))
    assert not mean.runs["parallel"].result.converged.all()
    assert ext.runs["parallel"].result.converged.all()
    with pytest.raises(TrialError, match="parallel.calibration"):
        Study.for_trial(path, parallel={"calibration": "knee"})
