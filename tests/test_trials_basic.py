"""Trial model, marker sets, reference-pose CSV, conditioning and TRC files."""

import json

import numpy as np
import pytest

from solver.joint_models import make_model
from solver.kinematics import rotation_from_zxy
from solver.trials import ReferencePoses, Trial, TrialError, interpolate_to
from solver.trials.conditioning import crop_events, crop_frames, fill_gaps, lowpass
from solver.trials.marker_sets import (
    MarkerSet,
    assign_segments,
    find_preset,
    preset_names,
    segments_from_landmarks,
)
from solver.trials.poses_csv import fit_cluster_poses, read_poses_csv, write_poses_csv
from solver.trials.trc import read_trc


def make_trial(labels, F=50, rate=100.0, seed=0):
    rng = np.random.default_rng(seed)
    return Trial(rng.normal(size=(F, len(labels), 3)), labels, np.arange(F) / rate)


# ------------------------------------------------------------------ Trial basics
def test_trial_rejects_inconsistent_shapes():
    with pytest.raises(TrialError, match="labels"):
        Trial(np.zeros((3, 2, 3)), ["a"], np.arange(3.0))
    with pytest.raises(TrialError, match="time"):
        Trial(np.zeros((3, 1, 3)), ["a"], np.arange(4.0))


def test_gap_report_counts_gaps_and_longest():
    t = make_trial(["a", "b"], F=20)
    t.markers[3:6, 0] = np.nan
    t.markers[10, 0, 1] = np.nan
    rep = t.gap_report()
    assert rep["a"] == {"missing": 4, "gaps": 2, "longest_gap": 3}
    assert rep["b"] == {"missing": 0, "gaps": 0, "longest_gap": 0}


def test_interpolation_to_reference_times_without_extrapolation():
    t = np.arange(10) / 60.0
    v = np.stack([t * 2.0, t**0], -1)
    tr = np.arange(-1, 5) / 30.0
    out = interpolate_to(t, v, tr)
    assert np.isnan(out[0]).all()  # before the first marker sample
    np.testing.assert_allclose(out[1:, 0], 2 * tr[1:])
    assert np.isnan(interpolate_to(t, v, [1.0])).all()  # after the last


# ------------------------------------------------------------------ marker sets
def test_presets_load_and_have_both_segments():
    names = preset_names()
    assert {"r2016_10_markers", "clusters_hybrid_static", "isb_sta"} <= set(names)
    for n in names:
        ms = MarkerSet.preset(n)
        assert ms.tracking["thigh"] and ms.tracking["shank"]


def test_resolve_handles_prefixes_side_letters_and_wildcards():
    ms = MarkerSet.preset("clusters_hybrid_static")
    labels = ["Matt:L_THIGH_1", "Matt:L_THIGH_2", "Matt:L_THIGH_3", "Matt:L_THIGH_4",
              "Matt:L_SHANK_1", "Matt:L_SHANK_2", "Matt:L_SHANK_3", "Matt:L_SHANK_4",
              "Matt:L_KNEE_LAT"]
    seg, lm, missing = ms.resolve(labels, side="left")
    assert not missing and seg["Matt:L_THIGH_3"] == "thigh" and seg["Matt:L_SHANK_1"] == "shank"
    assert lm == {"lateral_epicondyle": "Matt:L_KNEE_LAT"}
    _, _, missing_right = ms.resolve(labels, side="right")
    assert len(missing_right) == 8
    isb = MarkerSet.preset("isb_sta")
    seg, _, missing = isb.resolve(["thigh_M01", "thigh_M02", "shank_M01"])
    assert not missing and set(seg.values()) == {"thigh", "shank"}
    assert find_preset(["thigh_M01", "shank_M03"]).name.startswith("ISB")


def test_missing_labels_are_listed():
    t = make_trial(["TH1", "TH2", "LE", "ME", "FH", "TT"])
    t.provenance.file = "trial.c3d"
    with pytest.raises(TrialError) as err:
        assign_segments(t, MarkerSet.preset("r2016_10_markers"))
    msg = str(err.value)
    assert "trial.c3d" in msg and "TH3" in msg and "TH4" in msg and "LM" in msg and "MM" in msg


def test_marker_set_file_round_trip_and_bad_files(tmp_path):
    ms = MarkerSet.preset("r2016_10_markers")
    p = tmp_path / "set.json"
    ms.save(p)
    again = MarkerSet.load(p)
    assert again.tracking == ms.tracking and again.landmarks == ms.landmarks
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"format": "something else"}))
    with pytest.raises(TrialError, match="not a marker-set file"):
        MarkerSet.load(bad)
    bad.write_text("{not json")
    with pytest.raises(TrialError, match="JSON"):
        MarkerSet.load(bad)
    with pytest.raises(TrialError, match="not found"):
        MarkerSet.load(tmp_path / "nope.json")


def _landmark_trial(side):
    """Landmarks of a knee in a known pose (ISB frames, rotated and translated)."""
    R = rotation_from_zxy(np.array([0.3, -0.2, 0.5]))
    o = np.array([0.2, 0.5, -0.1])
    s = 1.0 if side == "right" else -1.0
    local = {  # in a frame aligned with the thigh: X anterior, Y proximal, Z right
        "LE": [0.0, 0.0, s * 0.045], "ME": [0.0, 0.0, -s * 0.045],
        "LM": [0.0, -0.40, s * 0.035], "MM": [0.0, -0.40, -s * 0.035],
        "TH1": [0.06, 0.20, 0.03], "TH2": [0.05, 0.25, -0.03], "TH3": [0.07, 0.15, 0.0],
        "TH4": [0.04, 0.30, 0.02], "FH": [0.0, -0.05, s * 0.05], "TT": [0.05, -0.06, 0.0],
    }
    labels = list(local)
    pts = np.array([R @ np.array(v) + o for v in local.values()])[None]
    return Trial(pts, labels, [0.0], side=side), R, o


@pytest.mark.parametrize("side", ["right", "left"])
def test_segments_from_landmarks_follow_isb_frames(side):
    t, R, o = _landmark_trial(side)
    x, notes = segments_from_landmarks(t, MarkerSet.preset("r2016_10_markers"))
    u_t, P_t, D_t, w_t = x[0, 0:3], x[0, 3:6], x[0, 6:9], x[0, 9:12]
    np.testing.assert_allclose(D_t, o, atol=1e-12)  # knee centre = mid-epicondyles
    np.testing.assert_allclose(w_t, R[:, 2], atol=1e-12)  # Z to the right on both sides
    # u is normal to the frontal plane (v, w); the virtual P leans towards the thigh
    # markers, so u is near, not equal to, the bone's X (the aligned JCS removes this).
    v = P_t - D_t
    assert abs(u_t @ v) < 1e-12 and abs(u_t @ w_t) < 1e-12 and u_t @ R[:, 0] > 0.95
    assert np.linalg.norm(v) == pytest.approx(0.4)
    np.testing.assert_allclose(x[0, 12 + 3:12 + 6], o, atol=1e-12)  # shank P = knee centre
    np.testing.assert_allclose(x[0, 12 + 6:12 + 9], R @ [0, -0.4, 0] + o, atol=1e-12)
    assert any("virtual" in n for n in notes)


# ----------------------------------------------------------- reference poses CSV
def _poses(F=7, seed=1):
    rng = np.random.default_rng(seed)
    rot = {s: rotation_from_zxy(rng.normal(size=(F, 3))) for s in ("thigh", "shank")}
    org = {s: rng.normal(size=(F, 3)) for s in ("thigh", "shank")}
    rot["shank"][2] = np.nan
    org["shank"][2] = np.nan
    return ReferencePoses(np.arange(F) / 30.0, rot, org, "test")


def test_poses_csv_round_trip(tmp_path):
    p = tmp_path / "poses.csv"
    poses = _poses()
    write_poses_csv(p, poses, comment="made by a test")
    back = read_poses_csv(p)
    np.testing.assert_allclose(back.time, poses.time)
    for s in ("thigh", "shank"):
        np.testing.assert_allclose(back.rotation[s], poses.rotation[s], atol=1e-15)
        np.testing.assert_allclose(back.origin[s], poses.origin[s], atol=1e-15)
    assert back.rate == pytest.approx(30.0)


def test_poses_csv_quaternions_and_errors(tmp_path):
    p = tmp_path / "q.csv"
    p.write_text("time_s,segment,qw,qx,qy,qz,origin_x_m,origin_y_m,origin_z_m\n"
                 "0,thigh,1,0,0,0,1,2,3\n0,shank,0.7071067811865476,0.7071067811865476,0,0,0,0,0\n")
    poses = read_poses_csv(p)
    np.testing.assert_allclose(poses.rotation["shank"][0], [[1, 0, 0], [0, 0, -1], [0, 1, 0]],
                               atol=1e-12)
    np.testing.assert_allclose(poses.origin["thigh"][0], [1, 2, 3])
    p.write_text("time_s,segment,a,b\n0,thigh,1,2\n")
    with pytest.raises(TrialError, match="rotation columns"):
        read_poses_csv(p)
    p.write_text("time_s,segment,qw,qx,qy,qz,origin_x_mm,origin_y_mm,origin_z_mm\n"
                 "0,femur,1,0,0,0,0,0,0\n")
    with pytest.raises(TrialError, match="unknown segment 'femur'"):
        read_poses_csv(p)
    with pytest.raises(TrialError, match="not found"):
        read_poses_csv(tmp_path / "none.csv")


def test_cluster_fit_recovers_pose_and_reports_residual():
    rng = np.random.default_rng(3)
    local = rng.normal(0, 0.05, (4, 3))
    R = rotation_from_zxy(rng.normal(size=(20, 3)))
    t = rng.normal(size=(20, 3))
    m = np.einsum("fij,kj->fki", R, local) + t[:, None]
    m[5, :2] = np.nan  # two markers left: no pose
    Rf, tf, res = fit_cluster_poses(local, m)
    ok = np.arange(20) != 5
    np.testing.assert_allclose(Rf[ok], R[ok], atol=1e-12)
    np.testing.assert_allclose(tf[ok], t[ok], atol=1e-12)
    assert np.all(res[ok] < 1e-9) and np.isnan(res[5])
    noisy = m + rng.normal(0, 1e-3, m.shape)
    _, _, res = fit_cluster_poses(local, noisy)
    assert 0.3 < np.nanmean(res) < 1.5  # mm, for 1 mm noise on 4 markers


# ------------------------------------------------------------------ conditioning
def test_crop_frames_and_events_crop_reference_too():
    t = make_trial(["a"], F=100, rate=100.0)
    t.events = [("FS", 0.10), ("FO", 0.45), ("FS", 0.80)]
    t.reference = ReferencePoses(np.arange(50) / 50.0,
                                 {"thigh": np.broadcast_to(np.eye(3), (50, 3, 3))},
                                 {"thigh": np.zeros((50, 3))})
    c = crop_events(t, "FS", "FO")
    assert c.time[0] == pytest.approx(0.10) and c.time[-1] == pytest.approx(0.45)
    assert c.reference.time[0] >= 0.10 - 1e-9 and c.reference.time[-1] <= 0.45 + 1e-9
    assert "between events FS and FO" in c.provenance.conditioning[-1]
    assert t.provenance.conditioning == []  # input untouched
    with pytest.raises(TrialError, match="'HS'"):
        crop_events(t, "HS", "FO")
    with pytest.raises(TrialError, match="frame range"):
        crop_frames(t, 10, 200)


def test_fill_gaps_exact_on_a_cubic_and_leaves_long_gaps():
    F = 60
    time = np.arange(F) / 100.0
    x = np.stack([time**3 - time, 2 * time**2, np.ones(F)], -1)
    t = Trial(np.stack([x, x], 1), ["a", "b"], time)
    t.markers[10:13, 0] = np.nan  # 3 samples
    t.markers[30:40, 1] = np.nan  # 10 samples
    f = fill_gaps(t, max_gap=5)
    np.testing.assert_allclose(f.markers[10:13, 0], x[10:13], atol=1e-12)
    assert np.isnan(f.markers[30:40, 1]).all()
    assert f.provenance.filled_samples == {"a": 3}
    assert np.isnan(t.markers[10, 0]).all()  # input untouched


def test_lowpass_keeps_slow_motion_and_removes_fast_noise():
    F, rate = 400, 100.0
    time = np.arange(F) / rate
    slow = np.sin(2 * np.pi * 1.0 * time)
    fast = 0.1 * np.sin(2 * np.pi * 30.0 * time)
    m = np.stack([slow + fast, slow, slow], -1)[:, None, :]
    f = lowpass(Trial(m, ["a"], time), cutoff_hz=6.0)
    np.testing.assert_allclose(f.markers[50:-50, 0, 0], slow[50:-50], atol=5e-3)
    with pytest.raises(TrialError, match="cut-off"):
        lowpass(Trial(m, ["a"], time), cutoff_hz=80.0)


# -------------------------------------------------------------------------- TRC
def test_opensim_trc_files_load(shared_data):
    walk = read_trc(shared_data / "trc" / "subject01_walk1.trc")
    assert walk.markers.shape == (151, 41, 3)
    assert walk.rate == pytest.approx(60.0)
    assert walk.labels[0] == "R.ASIS"
    assert 0.2 < np.nanmean(np.abs(walk.markers)) < 1.5  # metres, not millimetres
    static = read_trc(shared_data / "trc" / "subject01_static.trc")
    assert static.markers.shape == (300, 49, 3)


def test_trc_errors_name_the_file(tmp_path):
    p = tmp_path / "x.trc"
    p.write_text("hello\n")
    with pytest.raises(TrialError, match="x.trc.*PathFileType"):
        read_trc(p)
    p.write_text("PathFileType\t4\n"
                 "DataRate\tCameraRate\tNumFrames\tNumMarkers\tUnits\n"
                 "60\t60\t1\t1\tinches\nFrame#\tTime\tA\n\t\tX1\tY1\tZ1\n1\t0\t1\t2\t3\n")
    with pytest.raises(TrialError, match="inches"):
        read_trc(p)


def test_opensim_static_and_walk_build_a_model_and_solve(shared_data):
    from dataclasses import replace

    from solver.joint_models import make_model
    from solver.solve import solve
    from solver.trials.load import load_trial
    from solver.trials.marker_sets import MarkerSet, build_model_from_static

    static = load_trial(shared_data / "trc" / "subject01_static.trc")
    walk = replace(load_trial(shared_data / "trc" / "subject01_walk1.trc"), static=static)
    assert walk.segment_markers("thigh") == ["R.Thigh.Upper", "R.Thigh.Front", "R.Thigh.Rear"]
    model, x_cal, notes = build_model_from_static(walk, MarkerSet.preset("opensim_gait2392"))
    m = np.stack([walk.marker(lab) for lab in model.marker_names], 1)
    # The aligned JCS reads (nearly: mean over a real static) zero rotation in the static.
    np.testing.assert_allclose(model.kinematics.U(x_cal)[:, :3].mean(0), 0.0, atol=1e-2)
    res = solve(model, make_model("none"), m)
    assert res.converged.all()
    assert res.rms_mm.max() < 3.0  # rigid clusters: small residuals
    flexion = -res.U[:, 0]
    assert 55.0 < flexion.max() < 75.0 and flexion.min() < 10.0  # level walking
    sph = solve(model, make_model("spherical").calibrate(model.kinematics, x_cal), m)
    assert sph.converged.all()
    np.testing.assert_allclose(sph.U[:, 3:], 0.0, atol=1e-9)  # spherical: no displacement


# -------------------------------------------------------------------- validation
def _assigned_trial():
    labels = ["TH1", "TH2", "TH3", "S1", "S2", "S3"]
    t = make_trial(labels, F=20)
    t.segment_of = {lab: ("thigh" if lab.startswith("T") else "shank") for lab in labels}
    t.provenance.file = "walk.c3d"
    return t


def test_validation_messages_name_file_and_problem():
    from solver.trials.validate import validate_for_mko

    t = _assigned_trial()
    assert validate_for_mko(t) == []
    t.markers[:, 4] = np.nan
    with pytest.raises(TrialError, match=r"walk.c3d.*S2 have no data"):
        validate_for_mko(t)
    t = _assigned_trial()
    t.markers[::2, 0] = np.nan
    t.markers[1::2, 1] = np.nan
    # Two visible thigh markers: model None cannot solve it, a spherical knee can.
    with pytest.raises(TrialError, match="thigh never has 3 visible markers.*none needs 3"):
        validate_for_mko(t, models=["none"])
    assert any("none cannot solve" in n for n in validate_for_mko(t, models=["none", "hinge"]))
    # One shank marker besides two thigh ones: no knee model can.
    t.segment_of = {k: v for k, v in t.segment_of.items() if k not in ("S2", "S3")}
    with pytest.raises(TrialError, match="no knee model asked for can solve it"):
        validate_for_mko(t)
    t = _assigned_trial()
    t.markers[:5, 3] = np.nan
    assert "shank: 5 of 20 frames" in validate_for_mko(t)[0]
    t.reference = ReferencePoses(np.array([5.0, 6.0]), {}, {})
    with pytest.raises(TrialError, match="no overlap"):
        validate_for_mko(t)
    t = _assigned_trial()
    t.segment_of = {}
    with pytest.raises(TrialError, match="no marker is assigned to the thigh"):
        validate_for_mko(t)


def _two_marker_shank(truth, keep=("S3", "S4"), seed=2):
    """A known-answer trial whose shank carries only two markers: the Trial and the
    model restricted to its markers."""
    from solver.model import MultibodyModel
    from solver.synthetic import make_trial as pose_trial

    tr = pose_trial(truth, 40, seed=seed)
    mb = tr.model
    idx = [i for i, n in enumerate(mb.marker_names) if not n.startswith("S") or n in keep]
    model = MultibodyModel(mb.kinematics, [mb.marker_names[i] for i in idx],
                           mb.marker_segment[idx], mb.marker_local[idx])
    labels = model.marker_names
    trial = Trial(tr.markers[:, idx], labels, tr.time,
                  segment_of={lab: ("thigh", "shank")[s] for lab, s in
                              zip(labels, model.marker_segment)})
    trial.provenance.file = "two_marker_shank.c3d"
    return tr, model, trial


def test_two_marker_shank_is_accepted_for_the_models_that_can_solve_it():
    from solver.solve import CONVERGED, UNDERDETERMINED, solve
    from solver.trials.validate import solvable_models, validate_for_mko

    for truth in ("hinge", "spherical"):
        tr, model, trial = _two_marker_shank(truth)
        ok, skipped, _ = solvable_models(trial, ["none", "spherical", "hinge", "elastic"],
                                         joints={"elastic": make_model("elastic", w=0.0)})
        assert ok == ["spherical", "hinge"]
        assert set(skipped) == {"none", "elastic"}
        assert "needs 3 visible markers on each segment" in skipped["none"]
        assert "the shank at most 2" in skipped["none"]
        notes = validate_for_mko(trial, models=["none", "hinge", "spherical"])
        assert any(n.startswith("model none cannot solve this trial") and "is skipped" in n
                   for n in notes), notes
        # Known answer: the model the knee obeys recovers the true poses exactly.
        joint = tr.joint if truth == "hinge" else make_model("spherical").calibrate(
            model.kinematics, tr.x_calibration)
        res = solve(model, joint, trial.markers)
        assert np.all(res.status == CONVERGED), res.summary()
        np.testing.assert_allclose(res.x, tr.x_true, atol=1e-9)
        # ... and the solver agrees that model None cannot.
        none = make_model("none").calibrate(model.kinematics, tr.x_calibration)
        assert np.all(solve(model, none, trial.markers).status == UNDERDETERMINED)
    # Refused for none and a zero-weight elastic knee (model None) together, naming both.
    with pytest.raises(TrialError, match=r"none needs 3 .*elastic needs 3") as exc:
        validate_for_mko(trial, models=["none", "elastic"],
                         joints={"elastic": make_model("elastic", w=0.0)})
    assert exc.value.file == "two_marker_shank.c3d" and exc.value.field == "markers"


def test_two_marker_shank_elastic_follows_the_solver():
    """An elastic knee with w > 0 constrains every DoF but flexion (relative_dofs 1),
    so the solver solves a two-marker shank with it: the energy fixes the rotation the
    two markers leave free. On a knee at U0 (zero energy) that is the exact answer."""
    from solver.solve import solve
    from solver.trials.validate import solvable_models

    tr, model, trial = _two_marker_shank("elastic")
    ok, skipped, _ = solvable_models(trial, ["none", "elastic"])
    assert ok == ["elastic"] and list(skipped) == ["none"]
    res = solve(model, tr.joint, trial.markers)
    assert res.converged.all()
    np.testing.assert_allclose(res.x, tr.x_true, atol=1e-9)


def test_two_proximal_shank_markers_with_a_hinge():
    # The start turns a two-marker segment about its marker line so that its knee point
    # meets the other segment's (solve._turn_to_knee); without it a hinge converged on a
    # wrong assembly (IER off by 174 deg, rms 67 mm) in 4 of 40 frames.
    from solver.solve import solve

    tr, model, trial = _two_marker_shank("hinge", keep=("S1", "S2"))
    res = solve(model, tr.joint, trial.markers)
    np.testing.assert_allclose(res.x, tr.x_true, atol=1e-9)


def test_pin_cluster_reference_carries_the_static_segment_frames():
    from solver.natural_coordinates import SegmentParameters, frame
    from solver.synthetic import make_trial as pose_trial
    from solver.trials.reference import reference_from_pin_clusters

    tr = pose_trial("none", 30, seed=8)
    # Pins: three points rigidly fixed in each segment (local coordinates n).
    n_pins = np.array([[0.3, 0.5, 0.2], [-0.2, 0.4, 0.3], [0.1, 0.2, -0.4]])
    from solver.natural_coordinates import points_from_Q

    labels, cols = [], []
    for s, seg in enumerate(("thigh", "shank")):
        p = points_from_Q(tr.x_true[:, 12 * s:12 * s + 12], n_pins)
        cols.append(p)
        labels += [f"{seg}_pin{k}" for k in range(3)]
    trial = Trial(np.concatenate(cols, 1), labels, np.arange(30) / 100.0)
    static_x = tr.x_true[0]
    static_pins = {seg: points_from_Q(static_x[12 * s:12 * s + 12], n_pins)
                   for s, seg in enumerate(("thigh", "shank"))}
    pins = {seg: [f"{seg}_pin{k}" for k in range(3)] for seg in ("thigh", "shank")}
    ref = reference_from_pin_clusters(trial, pins, static_x, static_pins)
    for s, seg in enumerate(("thigh", "shank")):
        Q = tr.x_true[:, 12 * s:12 * s + 12]
        R, o = frame(Q, SegmentParameters.from_Q(Q[0]))
        np.testing.assert_allclose(ref.rotation[seg], R, atol=1e-10)
        np.testing.assert_allclose(ref.origin[seg], o, atol=1e-10)
        assert np.all(ref.residual_mm[seg] < 1e-6)


def test_segments_from_markers_match_the_peer_library(shared_data):
    """bioNC's Q_from_markers for the right thigh and shank (its tests' expected values).

    Knee centre = mid-epicondyles, ankle centre = mid-malleoli, w = lateral - medial,
    u = unit(v x w): the same construction. bioNC's hip centre comes from a pelvis
    regression this project does not implement, so its value is given as a marker.
    """
    import csv

    peer = shared_data / "peer_expected"
    rows = list(csv.DictReader(open(peer / "right_side_lower_limb_static_2frames_markers_m.csv")))
    labels = list(dict.fromkeys(r["marker"] for r in rows))
    pts = np.zeros((2, len(labels), 3))
    for r in rows:
        pts[int(r["frame"]), labels.index(r["marker"])] = [float(r[k]) for k in
                                                            ("x_m", "y_m", "z_m")]
    exp = {}
    for r in csv.DictReader(open(peer / "expected_Q_from_markers.csv")):
        exp[(r["segment"], r["component"], r["axis"])] = (float(r["Q_frame0"]),
                                                          float(r["Q_frame1"]))

    def Q(seg):
        return np.array([[exp[(seg, c, a)][f] for c in ("u", "rp", "rd", "w") for a in "xyz"]
                         for f in (0, 1)])

    hip = Q("THIGH")[:, 3:6]
    t = Trial(np.concatenate([pts, hip[:, None]], 1), labels + ["HJC"], [0.0, 0.01])
    ms = MarkerSet.from_dict({
        "format": "kneemko-marker-set", "name": "bioNC right lower limb",
        "tracking": {"thigh": ["RKNE", "RKNI", "HJC"], "shank": ["RANE", "RANI"]},
        "landmarks": {"lateral_epicondyle": "RKNE", "medial_epicondyle": "RKNI",
                      "lateral_malleolus": "RANE", "medial_malleolus": "RANI",
                      "hip_centre": "HJC"},
        "hip": {"method": "marker"}})
    x, _ = segments_from_landmarks(t, ms)
    np.testing.assert_allclose(x[:, :12], Q("THIGH"), atol=1e-6)
    np.testing.assert_allclose(x[:, 12:], Q("SHANK"), atol=1e-6)


def test_hybrid_clusters_with_static_calibrate_and_solve(shared_data):
    """Qualisys static with anatomical markers, then walking with 4-marker clusters."""
    from dataclasses import replace

    from solver.joint_models import make_model
    from solver.solve import solve
    from solver.trials.load import load_trial
    from solver.trials.marker_sets import MarkerSet, build_model_from_static

    org = shared_data / "c3d" / "c3d_org"
    walk = load_trial(org / "Walking_Hybrid_1_1.c3d")
    walk = replace(walk, static=load_trial(org / "Standing_Hybrid_1.c3d"))
    model, x_cal, notes = build_model_from_static(walk,
                                                  MarkerSet.preset("clusters_hybrid_static"))
    m = np.stack([walk.marker(lab) for lab in model.marker_names], 1)
    from solver.solve import CONVERGED, NO_DATA, UNDERDETERMINED

    # The file writes gaps as (0, 0, 0): read as gaps, not as markers at the origin.
    assert any("exactly (0, 0, 0)" in w for w in walk.provenance.warnings)
    res = solve(model, make_model("none"), m)
    # Every frame is solved, or flagged because it has too few markers.
    assert set(np.unique(res.status)) <= {CONVERGED, UNDERDETERMINED, NO_DATA}
    assert res.converged.sum() > 400
    assert np.nanmedian(res.rms_mm) < 8.0
    flexion = -res.U[:, 0]
    assert 45.0 < np.nanmax(flexion) < 80.0  # walking
    # The shank cluster is not the same rigid arrangement as in the static: reported.
    assert any("shank" in n and "static" in n for n in notes)
    hinge = solve(model, make_model("hinge").calibrate(model.kinematics, x_cal), m)
    assert set(np.unique(hinge.status)) <= {CONVERGED, UNDERDETERMINED, NO_DATA}


def test_crop_between_two_occurrences_of_the_same_event_and_float32_times():
    t = make_trial(["a"], F=300, rate=100.0)
    t.events = [("FS", np.float32(0.3)), ("FS", np.float32(2.8)), ("FO", 1.0)]
    c = crop_events(t, "FS", "FS")  # first foot strike to the next one
    assert c.time[0] == pytest.approx(0.30) and c.time[-1] == pytest.approx(2.80)
