"""Issue 11 acceptance on a Plug-in Gait walking trial with no static
(kineticstoolkit walk.c3d): no mapping step, every model runs, the lab's knee angles are
the comparison and the estimated flexion follows them."""

import json

import numpy as np
import pytest

from kneemko.cli import main
from solver.study.run import run_study
from solver.study.study_file import ALL_MODELS, Study


@pytest.fixture(scope="module")
def walk(request):
    from pathlib import Path

    f = Path(__file__).resolve().parents[2] / "shared" / "data" / "c3d" / "kineticstoolkit" / \
        "walk.c3d"
    if not f.exists():
        pytest.skip("shared data absent")
    study = Study.for_trial(str(f))
    return f, run_study(study)


def test_every_model_runs_on_a_plug_in_gait_trial_without_a_static(walk):
    _, r = walk
    assert set(r.runs) == set(ALL_MODELS)
    for code, run in r.runs.items():
        assert run.result.converged.mean() > 0.95, code
    assert any("no static trial" in n and "own" in n for n in r.notes)
    assert r.compared_with == "lab" and "not a bone reference" in r.comparison_label
    assert r.method["comparison"]["kind"] == "lab"


@pytest.mark.parametrize("code", ["none", "hinge"])
def test_flexion_follows_the_labs_knee_angles(walk, code):
    _, r = walk
    est, lab = r.runs[code].U[:, 0], r.U_reference[:, 0]
    ok = np.isfinite(est) & np.isfinite(lab)
    assert ok.sum() > 200
    rho = np.corrcoef(est[ok], lab[ok])[0, 1]
    assert rho >= 0.97, rho
    # the offset is the calibration pose's (the aligned JCS reads zero at the trial's most
    # extended frames, Plug-in Gait reads some flexion there): removed, the curves agree
    d = est[ok] - lab[ok]
    assert np.sqrt(np.mean((d - d.mean()) ** 2)) < 5.0


def test_cli_run_labels_the_comparison(walk, tmp_path, capsys):
    f, _ = walk
    out = tmp_path / "res"
    assert main(["run", str(f), "--models", "none,hinge", "--out", str(out), "--json"]) == 0
    d = json.loads(capsys.readouterr().out)
    assert d["compared_with"] == "lab"
    assert d["statistics"]["hinge"]["EF"]["n"] > 200
    assert d["statistics"]["hinge"]["AP"]["n"] == 0  # the lab model gives no displacements


def test_a_plug_in_gait_trial_with_its_static(walk, tmp_path):
    """The static route for Plug-in Gait: a static C3D (here the walk's own most extended
    frames, written with the file's subject measurements) attached with --static."""
    from solver.trials.c3d import read_c3d, write_c3d

    f, r_own = walk
    c = read_c3d(str(f))
    frames = np.argsort(r_own.runs["none"].U[:, 0])[-5:]  # the most extended (EF +)
    labels = [lab for lab, kind in zip(c.plain_labels, c.kinds) if kind == "marker"]
    pts = c.points[:, [k for k, kind in enumerate(c.kinds) if kind == "marker"]]
    static = tmp_path / "static.c3d"
    write_c3d(static, labels, np.repeat(pts[frames].mean(axis=0)[None], 20, axis=0), c.rate,
              processing=c.parameters)
    study = Study.for_trial(str(f), static=str(static), models=["none", "hinge"])
    r = run_study(study)
    assert r.method["route"] == "static"
    for code in ("none", "hinge"):
        est, lab = r.runs[code].U[:, 0], r.U_reference[:, 0]
        ok = np.isfinite(est) & np.isfinite(lab)
        assert np.corrcoef(est[ok], lab[ok])[0, 1] >= 0.97


def test_the_studys_measurements_override_the_files(walk):
    """walk.c3d has its own knee width (PROCESSING:RKneeWidth 109 mm): a study value moves
    the chord knee centre by half the difference."""
    from solver.study.run import prepare

    f, _ = walk
    before = prepare(Study.for_trial(str(f))).trial
    after = prepare(Study.for_trial(str(f), subject={"knee_width_mm": 140.0})).trial
    kne = before.marker("RKNE")
    d_before = np.linalg.norm(before.marker("RKJC (chord)") - kne, axis=1)
    d_after = np.linalg.norm(after.marker("RKJC (chord)") - kne, axis=1)
    np.testing.assert_allclose(d_after - d_before, (140.0 - 109.0) / 2000.0, atol=1e-9)
    assert any("140 mm" in str(n) and "subject.knee_width_mm" in str(n)
               for n in after.provenance.warnings)
