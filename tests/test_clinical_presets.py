"""Clinical marker-set presets: detection, joint centres as tracked virtual points,
subject measurements, calibration without a static trial, and the shared lab files."""

from dataclasses import replace

import numpy as np
import pytest

from solver.joint_models import make_model
from solver.solve import solve
from solver.trials import Trial, TrialError
from solver.trials import joint_centres as jc
from solver.trials.marker_sets import (
    MarkerSet,
    apply_marker_set,
    assign_segments,
    build_model_from_static,
    find_preset,
    segments_from_landmarks,
    standing_frames,
)

PIG = ["LASI", "RASI", "LPSI", "RPSI", "LTHI", "LKNE", "LTIB", "LANK", "LHEE", "LTOE",
       "RTHI", "RKNE", "RTIB", "RANK", "RHEE", "RTOE"]
SUBJECT = {"LLegLength": 900.0, "RLegLength": 900.0, "RKneeWidth": 100.0, "LKneeWidth": 100.0,
           "RAnkleWidth": 63.0, "LAnkleWidth": 63.0, "InterAsisDistance": 240.0}


def _name(ms):
    return None if ms is None else ms.source.removeprefix("preset:")


# ------------------------------------------------------------------ detection
@pytest.mark.parametrize("labels, side, expected", [
    (PIG, "right", "plugin_gait_lower_body"),
    ([f"Pat:{x.lower()}" for x in PIG], "right", "plugin_gait_lower_body"),  # prefix, case
    ([x for x in PIG if "PSI" not in x] + ["SACR"], "left", "plugin_gait_lower_body"),
    (PIG + ["RKNM", "RMED"], "right", "plugin_gait_lower_body_medial"),
    (PIG + ["RTHAP", "RTHAD", "RTIAP", "RTIAD", "LTHAP", "LTHAD", "LTIAP", "LTIAD"], "right",
     "cgm2_lower_body_clusters"),
    (["RTH1", "RTH2", "RTH3", "RSK1", "RSK2", "RSK3"], "right", "clusters_generic"),
    (["RTH1", "RTH2", "RSK1", "RSK2", "RSK3"], "right", None),  # 2 thigh markers: no match
    ([f"R_{s}_{i}" for s in ("THIGH", "SHANK") for i in range(1, 5)], "right",
     "clusters_hybrid_static"),  # the exact names beat the generic wildcards
    (["r asis", "l asis", "sacrum", "r bar 1", "r knee 1", "r bar 2", "r mall"], "right",
     "davis_bts"),
    (["R_FTC", "R_FLE", "R_FME", "R_FAX", "R_TTC", "R_FAL", "R_TAM"], "right", "anatomical_ior"),
    (["Daphnee:ASISr", "Daphnee:ASISl", "Daphnee:EPICl", "Daphnee:STYLr"], "right", None),
    ([x for x in PIG if x.startswith("L")] + ["RASI", "LPSI", "RPSI"], "right", None),
])
def test_find_preset_picks_the_most_specific_match(labels, side, expected):
    assert _name(find_preset(labels, side)) == expected


def test_presets_document_their_source_and_how_segments_are_built():
    from solver.trials.marker_sets import preset_names

    for name in ("plugin_gait_lower_body", "plugin_gait_lower_body_medial",
                 "cgm2_lower_body_clusters", "clusters_generic", "davis_bts", "anatomical_ior"):
        ms = MarkerSet.preset(name)
        assert name in preset_names()
        assert "(19" in ms.reference or "(20" in ms.reference  # a dated citation
        assert set(ms.construction) == {"thigh", "shank"}
        for text in ms.construction.values():
            assert "P =" in text and "D =" in text and "w =" in text
    assert "Davis" in MarkerSet.preset("plugin_gait_lower_body").reference
    assert "Harrington" in MarkerSet.preset("cgm2_lower_body_clusters").reference


# ------------------------------------------------------------------ a synthetic PiG leg
def _pig_trial(F=60, subject=SUBJECT, medial=False, seed=0):
    """A right Plug-in Gait leg whose knee flexes about a known axis.

    Lab frame x anterior, y left, z up. The thigh wand lies in the plane of the hip
    centre, KNE and the flexion axis (Plug-in Gait's placement rule), KNE is
    (knee width + 14 mm)/2 lateral of the knee centre, ANK (ankle width + 14)/2
    lateral of the ankle centre: the chord function must give back these centres.
    Returns the trial, the imposed flexion (deg) and the true knee centre.
    """
    y = np.array([0.0, 1.0, 0.0])
    lasi, rasi, lpsi, rpsi = ([0.0, 0.12, 1.0], [0.0, -0.12, 1.0], [-0.16, 0.045, 1.02],
                              [-0.16, -0.045, 1.02])
    post = jc.posterior_pelvis(None, np.array([lpsi]), np.array([rpsi]))
    hjc = jc.davis1991_hip(np.array([lasi]), np.array([rasi]), post, "right", 900.0, 240.0)[0]
    kjc = hjc + [0.01, 0.0, -0.42]  # HJC-KJC perpendicular to the knee axis (y)
    kne = kjc - (100.0 + 14.0) / 2000 * y
    thi = kjc + 0.5 * (hjc - kjc) - 0.12 * y
    ajc0 = kjc + [0.0, 0.0, -0.40]
    ank0 = ajc0 - (63.0 + 14.0) / 2000 * y
    tib0 = kjc + 0.5 * (ajc0 - kjc) - 0.10 * y
    flex = 30.0 * (1 - np.cos(np.linspace(0, 2 * np.pi, F)))  # 0..60 deg
    c, s = np.cos(np.radians(flex)), np.sin(np.radians(flex))

    def shank(p):  # rotation about the knee axis (y through the knee centre)
        r = np.asarray(p) - kjc
        return kjc + np.stack([c * r[0] + s * r[2], np.full(F, r[1]), -s * r[0] + c * r[2]], -1)

    fixed = {"LASI": lasi, "RASI": rasi, "LPSI": lpsi, "RPSI": rpsi, "RTHI": thi, "RKNE": kne}
    if medial:
        fixed["RKNM"] = kjc + (kjc - kne)
    moving = {"RTIB": tib0, "RANK": ank0}
    if medial:
        moving["RMED"] = ajc0 + (ajc0 - ank0)
    labels = list(fixed) + list(moving)
    pts = np.stack([np.broadcast_to(np.asarray(v, float), (F, 3)) for v in fixed.values()]
                   + [shank(v) for v in moving.values()], axis=1)
    pts = pts + np.random.default_rng(seed).normal(scale=1e-5, size=pts.shape)
    t = Trial(pts, labels, np.arange(F) / 100.0, subject=dict(subject or {}))
    t.provenance.file = "synthetic_pig.c3d"
    return t, flex, kjc


def test_pig_trial_tracks_three_points_per_segment_with_computed_joint_centres():
    trial, _, kjc = _pig_trial()
    before = trial.labels
    ms = find_preset(trial.labels, "right")
    assert _name(ms) == "plugin_gait_lower_body"
    t = assign_segments(trial, ms)
    assert t.segment_markers("thigh") == ["RTHI", "RKNE", "RHJC (Davis 1991)"]
    assert t.segment_markers("shank") == ["RTIB", "RANK", "RKJC (chord)"]
    # The chord function gives back the knee centre the leg was built with.
    np.testing.assert_allclose(t.marker("RKJC (chord)"), np.broadcast_to(kjc, (60, 3)),
                               atol=1e-4)
    notes = " ".join(t.provenance.warnings)
    assert "RHJC (Davis 1991): hip joint centre by the Davis et al. 1991 regression" in notes
    assert "leg length 900 mm" in notes and "knee width 100 mm, PROCESSING:RKneeWidth" in notes
    assert trial.labels == before and not trial.provenance.warnings  # the given trial unchanged


def test_pig_without_static_calibrates_on_its_most_extended_frames_and_follows_flexion():
    trial, flex, _ = _pig_trial()
    ms = find_preset(trial.labels, "right")
    t = assign_segments(trial, ms)
    model, x_cal, notes = build_model_from_static(t, ms)
    assert any("no static trial: calibrated on the trial's own 10 frames nearest a standing "
               "pose" in n for n in notes)
    assert len(x_cal) == 10
    m = np.stack([t.marker(lab) for lab in model.marker_names], axis=1)
    for code in ("none", "hinge"):
        res = solve(model, make_model(code).calibrate(model.kinematics, x_cal), m)
        assert res.converged.all()
        # The 10 most extended frames read zero on average: the imposed flexion less
        # their mean.
        np.testing.assert_allclose(-res.U[:, 0], flex - np.sort(flex)[:10].mean(), atol=0.3)


def test_missing_measurement_is_one_clear_error_asking_for_it():
    trial, _, _ = _pig_trial(subject={"LLegLength": 900.0, "RLegLength": 900.0})
    ms = find_preset(trial.labels, "right")
    t = assign_segments(trial, ms)  # reading a file: the knee centre is skipped, said so
    assert "RKJC (chord)" not in t.labels
    assert any("RKJC not computed" in w and "subject.knee_width_mm" in w
               for w in t.provenance.warnings)
    with pytest.raises(TrialError) as err:
        build_model_from_static(t, ms)
    e = err.value
    assert e.field == "subject.knee_width_mm" and e.file == "synthetic_pig.c3d"
    assert "knee width" in e.problem and "RKneeWidth" in e.problem
    # The study's subject field gives it (and wins over the file).
    model, _, _ = build_model_from_static(t, ms, subject_overrides={"knee_width_mm": 100.0,
                                                                    "ankle_width_mm": 63.0})
    assert "RKJC (chord)" in model.marker_names
    for bad in ("wide", 5000.0, True):
        with pytest.raises(TrialError, match=r"\[subject.knee_width_mm\].*expected a number"):
            build_model_from_static(t, ms, subject_overrides={"knee_width_mm": bad})
    # A study run: computed now, the warning of the file reading replaced by how.
    with pytest.raises(TrialError, match=r"\[subject.knee_width_mm\]"):
        apply_marker_set(t, ms)
    done = apply_marker_set(t, ms, {"knee_width_mm": 100.0, "ankle_width_mm": 63.0})
    assert done.segment_markers("shank") == ["RTIB", "RANK", "RKJC (chord)"]
    assert not any("not computed" in w for w in done.provenance.warnings)
    assert any("knee width 100 mm, subject.knee_width_mm" in w for w in done.provenance.warnings)
    no_leg, _, _ = _pig_trial(subject={})
    with pytest.raises(TrialError, match=r"\[subject.leg_length_mm\].*Davis 1991 hip centre "
                       r"needs the subject's leg length"):
        build_model_from_static(no_leg, ms)


def test_implausible_file_measurement_names_its_field():
    trial, _, _ = _pig_trial(subject={**SUBJECT, "RKneeWidth": 10.0})
    with pytest.raises(TrialError, match=r"\[PROCESSING:RKneeWidth\].*not plausible"):
        build_model_from_static(trial, find_preset(trial.labels, "right"))


def test_medial_markers_of_the_static_give_the_mid_epicondyle_centres():
    dyn, _, kjc = _pig_trial()
    static, _, _ = _pig_trial(F=5, medial=True, seed=1)
    ms = MarkerSet.preset("plugin_gait_lower_body")
    x, notes = segments_from_landmarks(static, ms)
    knee = 0.5 * (static.marker("RKNE") + static.marker("RKNM"))
    np.testing.assert_allclose(x[:, 6:9], knee)  # thigh D
    np.testing.assert_allclose(x[:, 12 + 3:12 + 6], knee)  # shank P
    assert not any("no medial marker" in n for n in notes)
    model, x_cal, notes = build_model_from_static(replace(assign_segments(dyn, ms),
                                                          static=static), ms)
    assert len(x_cal) == 5 and not any("no static trial" in n for n in notes)


def test_standing_frames_are_the_most_extended():
    x = np.zeros((6, 24))
    x[:, 3:6] = [0, 0, 1]  # thigh v up
    angles = np.radians([40, 5, 0, 60, 2, np.nan])
    x[:, 15:18] = np.stack([np.zeros(6), np.sin(angles), np.cos(angles)], -1)  # shank v
    assert standing_frames(x, 3).tolist() == [1, 2, 4]


@pytest.mark.parametrize("landmarks, tracking, field", [
    ({"knee_centre": {"method": "chord", "proximal": "hip_centre"}}, None,
     "landmarks.knee_centre"),
    ({"hip_centre": {"method": "davis1991", "left_asis": "LASI", "right_asis": "RASI"}}, None,
     "landmarks.hip_centre"),  # no posterior marker
    ({"hip_centre": {"method": "regression"}}, None, "landmarks.hip_centre"),
    ({"knee_centre": {"method": "chord", "proximal": "knee_centre", "lateral":
                      "lateral_epicondyle", "plane": "THI", "width": "knee_width"}}, None,
     "landmarks.knee_centre"),  # its own proximal centre
    ({}, {"thigh": ["A", "B", {"joint_centre": "hip_centre"}], "shank": ["C"]},
     "tracking.thigh"),  # tracked centre without a landmark
])
def test_bad_joint_centre_definitions_are_one_error_naming_the_field(landmarks, tracking,
                                                                     field):
    doc = {"format": "kneemko-marker-set", "name": "x",
           "tracking": tracking or {"thigh": ["A", "B"], "shank": ["C"]},
           "landmarks": landmarks}
    with pytest.raises(TrialError) as err:
        MarkerSet.from_dict(doc, "set.json")
    assert err.value.field == field and err.value.file == "set.json"


def test_marker_set_with_joint_centres_round_trips(tmp_path):
    ms = MarkerSet.preset("plugin_gait_lower_body")
    ms.save(tmp_path / "pig.json")
    back = MarkerSet.load(tmp_path / "pig.json")
    assert back.to_dict() == ms.to_dict()
    assert back.reference == ms.reference and back.construction == ms.construction


# ------------------------------------------------------------------ shared lab files
def _flexion_r(trial, model, x_cal, code):
    m = np.stack([trial.marker(lab) for lab in model.marker_names], axis=1)
    res = solve(model, make_model(code).calibrate(model.kinematics, x_cal), m)
    ours = -res.U[:, 0]
    nexus = trial.outputs["angles"]["RKneeAngles"][:, 0]  # Plug-in Gait: flexion +
    ok = np.isfinite(ours) & np.isfinite(nexus)
    return np.corrcoef(ours[ok], nexus[ok])[0, 1], ok.sum()


def test_walk_c3d_opens_with_no_mapping_and_follows_nexus_knee_angles(shared_data):
    """Plug-in Gait walking with no static: the preset is found, the hip and knee
    centres are computed from the file's PROCESSING measurements, the trial calibrates
    on its own frames, and None and Hinge flexion follow Nexus's RKneeAngles."""
    from solver.trials.load import load_trial

    trial = load_trial(shared_data / "c3d" / "kineticstoolkit" / "walk.c3d")
    assert trial.side == "right"  # both legs, no side asked: the right knee
    assert trial.segment_markers("thigh") == ["RTHI", "RKNE", "RHJC (Davis 1991)"]
    assert trial.segment_markers("shank") == ["RTIB", "RANK", "RKJC (chord)"]
    # RTHI is on the front of the knee in this file: the lateral wand RTHI2 is chosen.
    assert any("wand marker RTHI2 chosen" in w for w in trial.provenance.warnings)
    ms = find_preset(trial.labels, trial.side)
    model, x_cal, notes = build_model_from_static(trial, ms)
    assert any("no static trial: calibrated on the trial's own" in n for n in notes)
    for code in ("none", "hinge"):
        r, n = _flexion_r(trial, model, x_cal, code)
        assert n == trial.n_frames and r >= 0.97, (code, r)


@pytest.mark.parametrize("folder, name, preset, thigh, shank", [
    ("c3d_org", "Walking_Hybrid_1_1.c3d", "clusters_hybrid_static", 4, 4),
    ("c3d_org", "Sample28_dynamic.C3D", "davis_bts", 3, 3),
    ("c3d_org", "pc_real.c3d", "clusters_generic", 3, 3),
    ("c3d_org", "Eb015pi.c3d", "clusters_generic", 4, 4),
    ("ezc3d_testfiles", "FP_Type3.c3d", "clusters_generic", 4, 4),
    ("ezc3d_testfiles", "Qualisys.c3d", "anatomical_ior", 3, 4),
    ("kineticstoolkit", "walk.c3d", "plugin_gait_lower_body", 3, 3),
    # Plug-in Gait without PROCESSING measurements: the joint centres wait for them.
    ("kineticstoolkit", "kinematics_tennis_serve_nan.c3d", "plugin_gait_lower_body", 2, 2),
    ("ezc3d_testfiles", "Vicon.c3d", None, 0, 0),
])
def test_shared_files_match_their_preset(shared_data, folder, name, preset, thigh, shank):
    from solver.trials.load import load_trial

    trial = load_trial(shared_data / "c3d" / folder / name)
    assert _name(find_preset(trial.labels, trial.side)) == preset
    assert len(trial.segment_markers("thigh")) == thigh
    assert len(trial.segment_markers("shank")) == shank


def test_shared_files_build_a_model(shared_data):
    """Model building succeeds on each lab's file (with its static where it has one)."""
    from solver.trials.load import load_trial

    c3d = shared_data / "c3d"
    walk = load_trial(c3d / "c3d_org" / "Walking_Hybrid_1_1.c3d")
    walk = replace(walk, static=load_trial(c3d / "c3d_org" / "Standing_Hybrid_1.c3d"))
    cases = [walk, load_trial(c3d / "c3d_org" / "Sample28_dynamic.C3D"),
             load_trial(c3d / "ezc3d_testfiles" / "Qualisys.c3d")]
    for trial in cases:
        ms = find_preset(trial.labels, trial.side)
        model, x_cal, _ = build_model_from_static(trial, ms)
        assert len(model.marker_names) >= 6 and np.isfinite(x_cal).all()
    # Plug-in Gait without measurements: one message asking for them.
    tennis = load_trial(c3d / "kineticstoolkit" / "kinematics_tennis_serve_nan.c3d")
    with pytest.raises(TrialError, match=r"subject.leg_length_mm"):
        build_model_from_static(tennis, find_preset(tennis.labels, tennis.side))
