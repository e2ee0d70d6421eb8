"""Statistics on common frames, angle wrapping, and the method record of a results folder
(issue 10: "Statistics", and the knee centre "stated in every results folder")."""

import json
import os

import numpy as np
import pytest

from solver.study.bland_altman import (
    R2017_ENVELOPE,
    agreement,
    agreement_table,
    common_frames,
    outside_envelope,
    wrap_degrees,
)
from solver.study.results import (
    MARKER,
    check_results_folder,
    describe_method,
    read_results,
    write_results,
)
from solver.trials import TrialError


# ------------------------------------------------------------------ wrapping
def test_angle_differences_are_wrapped_to_the_half_open_interval():
    np.testing.assert_array_equal(
        wrap_degrees([360.0, 180.0, -180.0, 181.0, -181.0, 540.0, 0.0, -359.5]),
        [0.0, 180.0, 180.0, -179.0, 179.0, 180.0, 0.0, 0.5])
    assert np.isnan(wrap_degrees(np.nan))


def test_359_against_minus_1_degree_is_no_difference():
    ref = np.array([-1.0, 10.0, -179.0, 30.0])
    est = np.array([359.0, 10.0, 179.0, 31.0])  # differences 0, 0, -2, 1 once wrapped
    U_ref = np.zeros((4, 6))
    U_est = np.zeros((4, 6))
    for k in range(3):  # EF, AA, IER
        U_ref[:, k], U_est[:, k] = ref, est
    U_ref[:, 3], U_est[:, 3] = ref, est  # LM in mm: a real 360 mm difference stays one
    t = agreement_table(U_est, U_ref)
    d = np.array([0.0, 0.0, -2.0, 1.0])
    for dof in ("EF", "AA", "IER"):
        assert t[dof].bias == pytest.approx(d.mean())
        assert t[dof].rmse == pytest.approx(np.sqrt(np.mean(d**2)))
        assert t[dof].sd == pytest.approx(np.std(d, ddof=1))
    assert t["LM"].bias == pytest.approx(np.mean(est - ref))  # (360 + 0 + 358 + 1) / 4
    one = agreement([359.0, 5.0], [-1.0, 5.0], wrap=True)
    assert one.bias == 0.0 and one.rmse == 0.0


# ------------------------------------------------------------- common frames
def _models():
    """Three models and a reference over 8 frames, with known unsolved frames."""
    rng = np.random.default_rng(4)
    ref = rng.normal(0, 10, (8, 6))
    U = {c: ref + rng.normal(0, 1, (8, 6)) + b for c, b in (("hinge", 1.0), ("parallel", -2.0),
                                                            ("elastic", 0.5))}
    U["parallel"][[0, 1, 2], :] = np.nan  # did not assemble near extension
    U["elastic"][5, :] = np.nan
    ref[7, :] = np.nan  # the reference misses a frame: no model loses it to the others
    U["hinge"][2, 4] = np.nan  # one DoF missing: the frame is not solved
    return U, ref


def test_common_frames_and_the_frames_each_model_loses():
    U, ref = _models()
    mask, left = common_frames(U, ref)
    np.testing.assert_array_equal(mask, [False, False, False, True, True, False, True, False])
    # hinge solved 0, 1 (not 2), 5 that others did not; parallel solved 5 (elastic did not);
    # elastic solved 0, 1, 2; frame 7 has no reference and counts for nobody.
    assert left == {"hinge": 3, "parallel": 1, "elastic": 3}
    with pytest.raises(ValueError, match="parallel"):
        common_frames({"hinge": U["hinge"], "parallel": U["parallel"][:5]}, ref)


def test_statistics_on_common_frames_equal_the_hand_computed_subset():
    U, ref = _models()
    mask, _ = common_frames(U, ref)
    keep = np.flatnonzero(mask)
    for Ue in U.values():
        t = agreement_table(Ue, ref, frames=mask)
        for k, dof in enumerate(("EF", "AA", "IER", "LM", "AP", "PD")):
            d = Ue[keep, k] - ref[keep, k]
            a = t[dof]
            assert a.n == 3 and a.left_out == 5
            assert a.bias == pytest.approx(d.mean())
            assert a.sd == pytest.approx(np.std(d, ddof=1))
            assert a.rmse == pytest.approx(np.sqrt(np.mean(d**2)))
            assert a.loa_high == pytest.approx(d.mean() + 1.96 * np.std(d, ddof=1))
            c = np.corrcoef(Ue[keep, k], ref[keep, k])[0, 1]
            assert a.r2 == pytest.approx(c * c)
        # Without the mask, each model is scored on its own frames (more of them).
        assert agreement_table(Ue, ref)["EF"].n > 3
    with pytest.raises(ValueError, match="boolean mask of 8 frames"):
        agreement_table(U["hinge"], ref, frames=np.ones(7, bool))
    with pytest.raises(ValueError, match="boolean mask"):
        agreement_table(U["hinge"], ref, frames=np.arange(8))


def test_r2017_envelope_marks():
    assert R2017_ENVELOPE["rotations"]["bias"] == (-10.2, 13.2)
    assert R2017_ENVELOPE["displacements"]["ci"] == 11.1
    assert outside_envelope("IER", 13.3, 1.0) == {"bias": True, "ci": False}
    assert outside_envelope("IER", 13.2, 14.8 / 1.96 + 0.01) == {"bias": False, "ci": True}
    assert outside_envelope("AP", -10.3, 11.1 / 1.96) == {"bias": True, "ci": False}
    assert outside_envelope("AP", 7.3, None) == {"bias": True, "ci": False}
    assert outside_envelope("PD", "not available", float("nan")) == {"bias": False,
                                                                      "ci": False}


# --------------------------------------------------------- the results folder
@pytest.fixture(scope="module")
def demo_results():
    """The demo study run with four models (no elastic: quick, and no auto w)."""
    from app.environment import demo_study_path
    from solver.study.run import run_study
    from solver.study.study_file import Study

    study = Study.load(demo_study_path())
    study.settings["models"] = ["none", "hinge", "parallel", "coupling"]
    study.settings["sensitivity"]["enabled"] = False
    study.settings["w_sweep"]["enabled"] = False
    return run_study(study)


def test_run_study_scores_every_model_on_the_common_frames(demo_results):
    r = demo_results
    assert r.basis["frames"] == "common"
    U = {c: run.U for c, run in r.runs.items()}
    mask, left = common_frames(U, r.U_reference)
    assert r.basis["n_common"] == int(mask.sum()) and r.basis["left_out"] == left
    assert r.basis["n_frames"] == len(r.time)
    for run in r.runs.values():
        want = agreement_table(run.U, r.U_reference, frames=mask)
        assert run.agreement["IER"].bias == pytest.approx(want["IER"].bias)
        assert run.agreement["AP"].n == want["AP"].n == mask.sum()


def test_statistics_json_has_the_basis_and_keeps_its_layout(demo_results, tmp_path):
    r = demo_results
    basis = {"frames": "common", "n_frames": len(r.time), "n_common": len(r.time) - 14,
             "left_out": {"none": 14, "hinge": 14, "parallel": 0, "coupling": 14}}
    r.basis, saved = basis, r.basis
    try:
        write_results(r, tmp_path / "res")
    finally:
        r.basis = saved
    d = json.loads((tmp_path / "res" / "statistics.json").read_text())
    assert set(d) == {"compared_with", "basis", "convention", "statistics"}
    assert d["basis"] == basis
    assert set(d["statistics"]) == set(r.runs)
    assert set(d["statistics"]["hinge"]) == {"EF", "AA", "IER", "LM", "AP", "PD"}
    assert d["statistics"]["hinge"]["EF"]["n"] == r.runs["hinge"].agreement["EF"].n
    back = read_results(tmp_path / "res")
    assert back["basis"] == basis
    diag = back["diagnostics"]
    for code, run in r.runs.items():  # each model's own converged count, whatever the basis
        assert diag[code]["converged"] == int(np.sum(run.result.status == 0))
        assert diag[code]["frames"] == len(run.result.status)


def test_method_json_is_written_listed_and_read_back(demo_results, tmp_path):
    r = demo_results
    out = tmp_path / "res"
    write_results(r, out)
    method = json.loads((out / "method.json").read_text())
    assert method == json.loads(json.dumps(r.method))
    assert method["knee_centre"]["used"] == "anatomical"
    assert method["coupling"]["curves"] == "calibrated"
    assert method["parallel"]["calibration"] == "range"
    assert "method.json" in json.loads((out / MARKER).read_text())["files"]
    back = read_results(out)
    assert back["method"] == method
    line = json.loads((out / "summary.json").read_text())["method"]
    assert "knee centre anatomical" in line and "coupling curves calibrated" in line
    assert "parallel calibration range on the pose at" in line
    # Without its marker, a folder holding method.json is still recognised as results of
    # an older KneeMKO (method.json is in the list of KneeMKO's result files).
    os.unlink(out / MARKER)
    with pytest.raises(TrialError, match="older KneeMKO"):
        check_results_folder(out)


def test_an_older_results_folder_without_basis_or_method_loads(demo_results, tmp_path):
    out = tmp_path / "old"
    write_results(demo_results, out)
    os.unlink(out / "method.json")
    st = json.loads((out / "statistics.json").read_text())
    del st["basis"]
    (out / "statistics.json").write_text(json.dumps(st))
    summary = json.loads((out / "summary.json").read_text())
    del summary["method"]
    (out / "summary.json").write_text(json.dumps(summary))
    back = read_results(out)
    assert back["method"] == {} and back["basis"] == {}
    assert set(back["statistics"]["statistics"]) == set(demo_results.runs)


def test_a_damaged_method_json_is_one_clear_message(demo_results, tmp_path):
    out = tmp_path / "res"
    write_results(demo_results, out)
    (out / "method.json").write_text("{not json")
    with pytest.raises(TrialError, match="method.json.*not a JSON method record"):
        read_results(out)


def test_describe_method_one_line():
    method = {"route": "reference", "comparison": {"kind": "reference",
                                                   "label": "reference bone poses"},
              "knee_centre": {"asked": "auto", "used": "functional", "residual_mm": 1.25},
              "coupling": {"curves": "absolute"},
              "parallel": {"calibration": "mean", "pose_U": [-23.14, 0, 0, 0, 0, 0],
                           "flexion_range": [-60.0, -8.0]},
              "elastic": {"w_setting": 1e-8, "w_used": 1e-8,
                          "auto": {"w": 2.5e-7, "marker_term": 1.0, "energy_term": 1.0,
                                   "met": True, "note": "", "solves": 9}}}
    assert describe_method(method) == (
        "reference route; compared with reference bone poses; knee centre functional "
        "(residual 1.25 mm; asked auto); coupling curves absolute; parallel calibration "
        "mean on the pose at 23.1 deg of flexion; "
        "elastic w 1e-08 (auto 2.5e-07, rule met)")
    method["elastic"] = {"w_setting": "auto", "w_used": 2.5e-7,
                         "auto": {"w": 2.5e-7, "met": False, "note": "bracket"}}
    assert describe_method(method).endswith("elastic w 2.5e-07 (automatic, rule not met)")
    assert describe_method({}) == describe_method(None) == ""
    assert describe_method({"knee_centre": {"used": "anatomical", "asked": "anatomical"},
                            "parallel": {"calibration": "range", "pose_U": "??"}}) == (
        "knee centre anatomical; parallel calibration range")


def test_a_real_trial_scores_every_model_on_the_frames_all_solved(shared_data, tmp_path):
    from solver.study.run import run_study
    from solver.study.study_file import Study

    # The trial-mean parallel calibration does not assemble near extension here, so the
    # hinge loses the frames only it solved.
    study = Study.for_trial(shared_data / "isb_sta" / "dataSample_NTU_stepUp.mat")
    study.settings["models"] = ["hinge", "parallel"]
    study.settings["parallel"]["calibration"] = "mean"
    r = run_study(study)
    ref = r.U_reference
    solved = {c: np.all(np.isfinite(run.U), axis=1) & np.all(np.isfinite(ref), axis=1)
              for c, run in r.runs.items()}
    common = solved["hinge"] & solved["parallel"]
    assert solved["hinge"].sum() > common.sum() > 0
    assert r.basis["n_common"] == common.sum()
    assert r.basis["left_out"] == {"hinge": int((solved["hinge"] & ~common).sum()),
                                   "parallel": 0}
    for code, run in r.runs.items():
        for k, dof in enumerate(("EF", "AA", "IER", "LM", "AP", "PD")):
            d = run.U[common, k] - ref[common, k]
            a = run.agreement[dof]
            assert a.n == common.sum() and a.left_out == len(ref) - common.sum()
            assert a.bias == pytest.approx(d.mean(), abs=1e-12), (code, dof)
            assert a.rmse == pytest.approx(np.sqrt(np.mean(d**2)), abs=1e-12)
    write_results(r, tmp_path / "res")
    saved = read_results(tmp_path / "res")
    assert saved["basis"] == r.basis
    assert saved["diagnostics"]["hinge"]["converged"] == int(r.runs["hinge"].result
                                                             .converged.sum())
    assert saved["diagnostics"]["parallel"]["converged"] < saved["diagnostics"]["hinge"][
        "converged"]
