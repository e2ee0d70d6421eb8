"""Command-line options of run / sensitivity / sweep-w / report (issues 10 and 11):
--static, --marker-set, --side, --w auto|VALUE, --frames common|own, and the statistics
basis and method record they lead to."""

import json
import os

import numpy as np
import pytest

from kneemko.cli import main
from solver.study.run import prepare, run_study, scoring_basis
from solver.study.study_file import Study

DEMO = os.path.join(os.path.dirname(__file__), "..", "resources", "demo", "study.json")


@pytest.mark.parametrize("option, value, words", [
    ("--static", "no_such_static.c3d", ["--static", "no_such_static.c3d", "no such file"]),
    ("--marker-set", "banana", ["--marker-set", "banana", "presets"]),
    ("--side", "up", ["--side", "right or left", "'up'"]),
    ("--w", "heavy", ["--w", "auto or a number", "'heavy'"]),
    ("--w", "5", ["elastic.w", "1e-15..1"]),
    ("--frames", "some", ["--frames", "common or own"]),
])
@pytest.mark.parametrize("verb", ["run", "sensitivity", "sweep-w", "report"])
def test_bad_option_values_are_one_message_and_write_nothing(verb, option, value, words,
                                                             tmp_path, capsys):
    out = tmp_path / "out"
    args = [verb, DEMO, option, value]
    args += ["-o", str(tmp_path / "r.html")] if verb == "report" else ["--out", str(out)]
    assert main(args) == 1
    err = capsys.readouterr().err
    for w in words:
        assert w in err, err
    assert "Traceback" not in err
    assert not out.exists() and not (tmp_path / "r.html").exists()


def test_scoring_basis_counts_what_each_model_loses():
    U_ref = np.zeros((6, 6))
    U_ref[0] = np.nan  # no reference at frame 0
    a, b = np.ones((6, 6)), np.ones((6, 6))
    a[1] = np.nan  # model a did not solve frame 1
    b[2:4] = np.nan  # model b did not solve frames 2, 3
    frames, basis = scoring_basis({"a": a, "b": b}, U_ref, "common")
    assert frames.tolist() == [False, False, False, False, True, True]
    assert basis == {"frames": "common", "n_frames": 6, "n_common": 2,
                     "left_out": {"a": 2, "b": 1}}
    frames, basis = scoring_basis({"a": a, "b": b}, U_ref, "own")
    assert frames is None and basis["left_out"] == {"a": 0, "b": 0}
    # a comparison without displacements (a lab model's angles) still has common frames
    U_lab = U_ref.copy()
    U_lab[:, 3:] = np.nan
    frames, basis = scoring_basis({"a": a}, U_lab, "common")
    assert basis["n_common"] == 4


@pytest.fixture(scope="module")
def demo_with_a_two_marker_shank():
    """The demo with three frames where the shank shows only two markers: model None
    cannot solve them, the hinge can (METHOD Section 3)."""
    study = Study.load(DEMO)
    study.settings["models"] = ["none", "hinge"]
    p = prepare(study)
    shank = [k for k, seg in enumerate(p.model.marker_segment) if seg == 1]
    p.markers[10:13, shank[2:]] = np.nan
    return study, p


@pytest.mark.parametrize("how", ["common", "own"])
def test_common_frames_score_every_model_on_the_same_frames(demo_with_a_two_marker_shank,
                                                            how):
    study, p = demo_with_a_two_marker_shank
    study.settings["statistics"]["frames"] = how
    r = run_study(study, prepared=p)
    none_solved = np.all(np.isfinite(r.runs["none"].U), axis=1)
    hinge_solved = np.all(np.isfinite(r.runs["hinge"].U), axis=1)
    lost = int((hinge_solved & ~none_solved & np.all(np.isfinite(r.U_reference), axis=1)).sum())
    assert lost >= 1  # the comparison frames interpolated from the three solve frames
    n_hinge = r.runs["hinge"].agreement["EF"].n
    n_none = r.runs["none"].agreement["EF"].n
    assert r.basis["frames"] == how
    if how == "common":
        assert n_hinge == n_none == r.basis["n_common"]
        assert r.basis["left_out"] == {"none": 0, "hinge": lost}
        assert any("left out: hinge" in n for n in r.notes)
    else:
        assert n_hinge == n_none + lost and r.basis["left_out"] == {"none": 0, "hinge": 0}


def test_cli_frames_and_w_auto_reach_the_results(tmp_path, capsys):
    out = tmp_path / "res"
    assert main(["run", DEMO, "--models", "none,elastic", "--w", "auto", "--frames", "own",
                 "--out", str(out), "--json"]) == 0
    d = json.loads(capsys.readouterr().out)
    assert d["basis"]["frames"] == "own"
    el = d["method"]["elastic"]
    # the demo's artefact keeps E/M below 1 for every w (auto_w.py): the best balance
    assert el["w_setting"] == "auto" and el["auto"]["note"] and 0.1 < el["auto"]["ratio"] < 1
    assert el["w_used"] == pytest.approx(el["auto"]["w"], rel=1e-12)
    stats = json.loads((out / "statistics.json").read_text())
    assert stats["basis"]["frames"] == "own"
    assert set(stats) >= {"compared_with", "basis", "statistics"}


def test_cli_static_and_marker_set_options_build_the_static_route(shared_data, tmp_path,
                                                                  capsys):
    """Clusters with a static (C3D.ORG hybrid files) through --static and --marker-set."""
    folder = shared_data / "c3d" / "c3d_org"
    out = tmp_path / "res"
    assert main(["run", str(folder / "Walking_Hybrid_1_1.c3d"),
                 "--static", str(folder / "Standing_Hybrid_1.c3d"),
                 "--marker-set", "clusters_hybrid_static", "--side", "right",
                 "--models", "none,hinge", "--out", str(out), "--json"]) == 0
    d = json.loads(capsys.readouterr().out)
    assert d["method"]["route"] == "static"
    # 117 of the 672 frames lack markers for model None (gaps at the start and end);
    # the hinge solves some of those with two markers on a segment.
    assert d["converged_share"]["hinge"] > d["converged_share"]["none"] > 0.6
    trial = json.loads((out / "trial.json").read_text())
    assert trial["side"] == "right"


def test_static_route_gives_the_parallel_calibration_marker_only_motion():
    study = Study.load(DEMO)
    study.settings["models"] = ["none", "hinge"]
    assert prepare(study).x_motion is None  # no parallel model: no extra solve
    study.settings["models"] = ["parallel"]
    p = prepare(study)
    U = p.model.kinematics.U(p.x_motion)
    assert len(p.x_motion) > 0.9 * len(p.time_solve)
    # the motion's flexion range, not the static pose's
    assert U[:, 0].min() < -60.0 and U[:, 0].max() > -10.0


def test_a_measurement_the_joint_centres_need_is_asked_for_then_used(shared_data, tmp_path,
                                                                     capsys):
    """A Plug-in Gait file without the subject's leg length (kineticstoolkit tennis serve):
    one message naming the study field; with it in the study, the run completes."""
    f = shared_data / "c3d" / "kineticstoolkit" / "kinematics_tennis_serve_nan.c3d"
    out = tmp_path / "res"
    assert main(["run", str(f), "--models", "none", "--out", str(out)]) == 1
    err = capsys.readouterr().err
    assert "subject.leg_length_mm" in err and "LegLength" in err and "Traceback" not in err
    assert not out.exists()
    study = tmp_path / "study.json"
    study.write_text(json.dumps({"format": "kneemko-study", "trial": str(f),
                                 "subject": {"leg_length_mm": 900, "knee_width_mm": 100,
                                             "ankle_width_mm": 70},
                                 "models": ["none", "hinge"]}))
    assert main(["run", str(study), "--out", str(out), "--json"]) == 0
    d = json.loads(capsys.readouterr().out)
    assert d["converged_share"]["hinge"] > 0.9
    study.write_text(json.dumps({"format": "kneemko-study", "trial": str(f),
                                 "subject": {"leg_length_mm": 9e6}}))
    assert main(["run", str(study), "--out", str(tmp_path / "r2")]) == 1
    assert "subject.leg_length_mm" in capsys.readouterr().err


def test_inspect_takes_the_same_options_and_refuses_bad_values(shared_data, capsys):
    f = str(shared_data / "c3d" / "kineticstoolkit" / "walk.c3d")
    assert main(["inspect", f, "--marker-set", "banana"]) == 1
    err = capsys.readouterr().err
    assert "banana" in err and "plugin_gait_lower_body" in err and "Traceback" not in err
    assert main(["inspect", f, "--static", "no_such_static.c3d"]) == 1
    assert "no_such_static.c3d" in capsys.readouterr().err
    with pytest.raises(SystemExit) as exc:  # argparse: one usage line, exit 2
        main(["inspect", f, "--side", "up"])
    assert exc.value.code == 2 and "invalid choice: 'up'" in capsys.readouterr().err
    assert main(["inspect", f, "--marker-set", "plugin_gait_lower_body", "--side", "left",
                 "--json"]) == 0
    d = json.loads(capsys.readouterr().out)
    assert d["side"] == "left" and len(d["markers_per_segment"]["thigh"]) == 3


def test_inspect_prints_computed_joint_centres_as_notes(shared_data, capsys):
    f = str(shared_data / "c3d" / "kineticstoolkit" / "walk.c3d")
    assert main(["inspect", f]) == 0
    out = capsys.readouterr().out
    assert "  note: RHJC (Davis 1991): hip joint centre by" in out
    assert "warning: RHJC (Davis 1991)" not in out
    assert "warning: RKJC (chord)" not in out
