"""C3D points split into skin markers and model outputs (angles, forces, moments,
powers, scalars, virtual points), subject parameters, and what a Trial and
``kneemko inspect`` make of them."""

import json

import numpy as np
import pytest

from solver.trials import TrialError
from solver.trials.c3d import c3d_to_trial, describe_c3d, read_c3d, write_c3d
from solver.trials.c3d_outputs import classify_points
from solver.trials.load import describe, format_description, load_trial

F = 6


def _vicon_file(path, labels, values, descriptions=None, **params):
    """A C3D file as a lab's pipeline writes it: ``values`` (F, n, 3) as stored (mm for
    positions), POINT parameters ``params`` as given (lists of text or numbers)."""
    import ezc3d

    c = ezc3d.c3d()
    c["parameters"]["POINT"]["RATE"]["value"] = np.array([100.0])
    c["parameters"]["POINT"]["LABELS"]["value"] = list(labels)
    c["parameters"]["POINT"]["UNITS"]["value"] = ["mm"]
    if descriptions is not None:
        c["parameters"]["POINT"]["DESCRIPTIONS"]["value"] = list(descriptions)
    for name, value in params.items():
        c.add_parameter("POINT", name, value)
    v = np.asarray(values, float)
    data = np.ones((4, v.shape[1], v.shape[0]))
    data[:3] = v.transpose(2, 1, 0)
    c["data"]["points"] = data
    c["data"]["meta_points"] = {"residuals": np.zeros((1, v.shape[1], v.shape[0])),
                                "camera_masks": np.zeros((7, v.shape[1], v.shape[0]),
                                                         dtype=bool)}
    c.write(str(path))
    return path


def _values(n, seed=0):
    rng = np.random.default_rng(seed)
    return 100.0 + 500.0 * rng.random((F, n, 3))  # mm, well inside a lab


# ------------------------------------------------------------- written by KneeMKO
def test_written_outputs_read_back_split_and_exact(tmp_path):
    markers = np.random.default_rng(1).random((F, 3, 3))  # metres
    angles = np.arange(F * 3, dtype=float).reshape(F, 3) - 4.0
    force = 100.0 * angles
    jc = markers[:, 0] + 0.05
    path = tmp_path / "t.c3d"
    write_c3d(path, ["RTHI", "RKNE", "RTIB"], markers, 100.0,
              outputs={"angles": {"RKneeAngles": angles},
                       "forces": {"RKneeForce": force},
                       "moments": {"RKneeMoment": 1e4 * angles},
                       "powers": {"RKneePower": angles / 10},
                       "scalars": {"RSomething": angles * 2},
                       "virtual": {"RKJC": jc}},
              processing={"RKneeWidth": 105.0, "RLegLength": 880.0})
    c = read_c3d(path)
    assert c.marker_labels == ("RTHI", "RKNE", "RTIB")
    assert c.kinds == ("marker",) * 3 + ("angles", "forces", "moments", "powers", "scalars",
                                         "virtual")
    np.testing.assert_allclose(c.markers, markers, atol=1e-6)
    np.testing.assert_allclose(c.outputs["angles"]["RKneeAngles"], angles, rtol=1e-6)
    np.testing.assert_allclose(c.outputs["forces"]["RKneeForce"], force, rtol=1e-6)
    np.testing.assert_allclose(c.outputs["moments"]["RKneeMoment"], 1e4 * angles, rtol=1e-6)
    np.testing.assert_allclose(c.outputs["virtual"]["RKJC"], jc, atol=1e-6)  # metres
    assert c.output_units == {"angles": "deg", "forces": "N", "moments": "Nmm", "powers": "W",
                              "scalars": "", "virtual": "m"}
    assert c.parameters == {"RKneeWidth": 105.0, "RLegLength": 880.0}
    # The Trial: markers only; the outputs beside them, with their clock.
    t = c3d_to_trial(c)
    assert t.labels == ("RTHI", "RKNE", "RTIB") and t.markers.shape == (F, 3, 3)
    assert set(t.gap_report()) == {"RTHI", "RKNE", "RTIB"}
    assert set(t.outputs) == {"angles", "forces", "moments", "powers", "scalars", "virtual"}
    np.testing.assert_array_equal(t.outputs_time, t.time)
    assert t.subject == {"RKneeWidth": 105.0, "RLegLength": 880.0}
    assert t.outputs_units["moments"] == "Nmm"


def test_zero_angles_are_values_zero_markers_are_gaps(tmp_path):
    v = _values(2)
    v[2] = 0.0  # frame 2: the marker and the angle at exactly (0, 0, 0)
    c = read_c3d(_vicon_file(tmp_path / "z.c3d", ["RKNE", "RKneeAngles"], v,
                             ANGLES=["RKneeAngles"]))
    assert np.isnan(c.markers[2]).all()
    np.testing.assert_array_equal(c.outputs["angles"]["RKneeAngles"][2], [0.0, 0.0, 0.0])
    assert any("(0, 0, 0) treated as gaps (in 1 markers)" in w for w in c.warnings)


def test_large_moments_are_not_positions(tmp_path):
    # 5e5 N mm would be 500 m as a position: a moment must not refuse the file.
    v = _values(2)
    v[:, 1] = 5e5
    c = read_c3d(_vicon_file(tmp_path / "m.c3d", ["RKNE", "RKneeMoment"], v,
                             MOMENTS=["RKneeMoment"], MOMENT_UNITS=["Nmm"]))
    assert c.outputs["moments"]["RKneeMoment"][0, 0] == pytest.approx(5e5)
    # Without its group, a corrupted marker still refuses the file.
    with pytest.raises(TrialError, match="not physical"):
        read_c3d(_vicon_file(tmp_path / "m2.c3d", ["RKNE", "RTHI"], v))


def test_far_virtual_points_cost_their_samples_only(tmp_path):
    v = _values(2)
    v[3, 1] = 1e6  # 1 km
    c = read_c3d(_vicon_file(tmp_path / "v.c3d", ["RKNE", "RKJC"], v,
                             MODELED_MARKERS=["RKJC"]))
    jc = c.outputs["virtual"]["RKJC"]
    assert np.isnan(jc[3]).all() and np.isfinite(np.delete(jc, 3, axis=0)).all()
    assert any("virtual points" in w and "dropped" in w for w in c.warnings)


# ----------------------------------------------------------- groups, robustly
def test_subject_prefixes_duplicates_and_groups_naming_absent_points(tmp_path):
    labels = ["Matt:RKNE", "Matt:RKneeAngles", "Matt:RKneeAngles", "Matt:LKneeAngles",
              "Matt:RHipForce"]
    c = read_c3d(_vicon_file(
        tmp_path / "p.c3d", labels, _values(5),
        # Listed with and without the prefix, and names the file has no point for.
        ANGLES=["Matt:RKneeAngles", "LKneeAngles", "RAnkleAngles", "LAnkleAngles",
                "RHipAngles"],
        FORCES=["Matt:RHipForce", "Other:LHipForce"]))
    assert c.kinds == ("marker", "angles", "angles", "angles", "forces")
    assert c.marker_labels == ("Matt:RKNE",)
    # Prefix stripped, the duplicate kept under its "#2" name.
    assert list(c.outputs["angles"]) == ["RKneeAngles", "RKneeAngles#2", "LKneeAngles"]
    assert any("duplicate marker label 'Matt:RKneeAngles'" in w for w in c.warnings)
    t = c3d_to_trial(c)
    assert t.labels == ("RKNE",) and list(t.outputs["forces"]) == ["RHipForce"]


def test_type_groups_claim_further_groups(tmp_path):
    c = read_c3d(_vicon_file(
        tmp_path / "tg.c3d", ["RKNE", "RFootContact", "RJointCentre"], _values(3),
        TYPE_GROUPS=["CONTACTS", "SCALAR", "CENTRES", "MODELED_MARKER"],
        CONTACTS=["RFootContact"], CENTRES=["RJointCentre"]))
    assert c.kinds == ("marker", "scalars", "virtual")
    assert c.output_rules == {"scalars": "POINT:CONTACTS", "virtual": "POINT:CENTRES"}


def test_descriptions_say_virtual(tmp_path):
    c = read_c3d(_vicon_file(
        tmp_path / "d.c3d", ["RKNE", "MidASIS", "X1", "LKNE", "X2"], _values(5),
        descriptions=["knee marker", "Virtual marker", "Angles",
                      "Plug-in Gait model marker", "model output"]))
    assert c.kinds == ("marker", "virtual", "angles", "marker", "virtual")


def test_radian_angles_are_converted_to_degrees(tmp_path):
    v = _values(2)
    v[:, 1] = 0.5
    c = read_c3d(_vicon_file(tmp_path / "r.c3d", ["RKNE", "RKneeAngles"], v,
                             ANGLES=["RKneeAngles"], ANGLE_UNITS=["rad"]))
    np.testing.assert_allclose(c.outputs["angles"]["RKneeAngles"], np.degrees(0.5))
    assert c.output_units["angles"] == "deg"
    assert any("converted to degrees" in w for w in c.warnings)


# --------------------------------------------------- vendor names, no groups
#: Skin markers of Plug-in Gait, CGM 2.x clusters, ISB, Qualisys and cluster sets,
#: some ending in O, A, L or P: they must stay markers.
MARKER_NAMES = ["LASI", "RASI", "LPSI", "RPSI", "SACR", "RTHI", "RKNE", "RTIB", "RANK",
                "RHEE", "RTOE", "RTHAP", "RTHAD", "RTIAP", "RTIAD", "RKNM", "RMED", "RPAT",
                "R_FLE", "R_FME", "R_FAL", "R_TAM", "TH1", "TH2", "LE", "ME", "LM", "MM",
                "RTHLD", "LFEO", "L_IAS", "CV7", "r knee 1", "R_THIGH_1", "RSHO", "RWRA",
                "V1", "VMH", "RVMH", "JCK", "L_SACR"]
#: name -> kind of the points Vicon Nexus / pyCGM2 write, recognised by name alone.
OUTPUT_NAMES = {
    "RKneeAngles": "angles", "LAbsAnkleAngle": "angles", "RPelvisAnglesROT": "angles",
    "RKneeAngles_cgm2_4": "angles", "LHipAngles_CGM1": "angles",
    "RGroundReactionForce": "forces", "LNormalisedGRF": "forces", "RHipForce": "forces",
    "LKneeMoment": "moments", "RKneePower": "powers",
    "PELO": "virtual", "PELA": "virtual", "PELL": "virtual", "PELP": "virtual",
    "RFEMUR_CGM_2.4O": "virtual", "RFEMUR_CGM_2.4A": "virtual",
    "RFEMUR_CGM_2.4L": "virtual", "RFEMUR_CGM_2.4P": "virtual",
    "RTIO_cgm2": "virtual", "RTIA_cgm2": "virtual", "RTIL_cgm2": "virtual",
    "RTIP_cgm2": "virtual", "LHJC_CGM": "virtual", "CentreOfMass": "virtual",
    "CentreOfMassFloor": "virtual", "RKJC": "virtual", "LAJC": "virtual",
    "RHJC_cgm2_4": "virtual", "V_virtual_knee": "virtual", "V_Sacral": "virtual",
    "V_Mid_ASIS": "virtual", "R_Knee_JC": "virtual", "RightHipJointCentre": "virtual",
}


def test_vendor_names_without_groups():
    names = MARKER_NAMES + list(OUTPUT_NAMES)
    kinds, rules = classify_points({}, names)
    assert dict(zip(names, kinds)) == {**{n: "marker" for n in MARKER_NAMES}, **OUTPUT_NAMES}
    assert "O/A/L/P quartets" in rules["virtual"]
    # A prefix changes nothing; an incomplete quartet is not one.
    kinds, _ = classify_points({}, ["S1:PELO", "S1:PELA", "S1:PELL", "S1:PELP", "S1:RKNE",
                                    "LFEO", "LFEA", "LFEL"])
    assert kinds == ("virtual",) * 4 + ("marker",) * 4


def test_every_shared_file_keeps_its_markers(shared_data):
    """No marker of the third-party files is taken for a model output, and walk.c3d's
    Plug-in Gait outputs are all recognised."""
    from solver.trials.c3d import read_c3d_many

    files = sorted(p for p in (shared_data / "c3d").rglob("*") if p.suffix.lower() == ".c3d")
    for path, c in zip(files, read_c3d_many(files)):
        if isinstance(c, TrialError):
            continue
        if path.name == "walk.c3d":
            assert len(c.marker_labels) == 18 and "RKNE" in c.marker_labels
            assert {k: len(v) for k, v in c.outputs.items()} == {
                "angles": 14, "forces": 10, "moments": 8, "powers": 6, "virtual": 40}
            assert {"RKJC", "LAJC", "PELO", "RFEP"} <= set(c.outputs["virtual"])
        else:
            assert c.outputs == {} and c.marker_labels == c.labels, path.name


# ------------------------------------------------------------ subject, inspect
def test_walk_subject_parameters_and_inspect(shared_data, capsys):
    from kneemko.cli import main

    path = shared_data / "c3d" / "kineticstoolkit" / "walk.c3d"
    trial = c3d_to_trial(read_c3d(path))
    assert trial.markers.shape == (221, 18, 3)
    # Loaded with its marker set, too: no model output among the markers.
    loaded = load_trial(path)
    every_output = {lab for labs in loaded.outputs.values() for lab in labs}
    assert len(every_output) == 78 and not every_output & set(loaded.labels)
    assert set(trial.labels) <= set(loaded.labels)
    # Plug-in Gait's measurements, in mm and kg as the file stores them.
    assert {k: trial.subject[k] for k in ("RKneeWidth", "LKneeWidth", "RAnkleWidth",
                                         "LLegLength", "InterAsisDistance", "Bodymass")} \
        == {"RKneeWidth": 109.0, "LKneeWidth": 109.0, "RAnkleWidth": 63.0,
            "LLegLength": 886.0, "InterAsisDistance": 227.0, "Bodymass": 73.4}
    d = describe(trial)
    json.dumps(d)
    assert set(d["gaps"]) == set(trial.labels) and not {"RGroundReactionForce", "RKneeAngles",
                                                        "PELO"} & set(d["gaps"])
    assert len(d["model_outputs"]["angles"]) == 14 and d["output_units"]["moments"] == "Nmm"
    assert d["lab_knee_angles"] == {"right": "RKneeAngles", "left": "LKneeAngles"}
    text = format_description(d)
    assert "other markers: 18" in text
    assert "model outputs (not markers): 14 angles [deg] (LHipAngles" in text
    assert "10 forces [N]" in text and "40 virtual [m]" in text
    assert "subject parameters (file units): Bodymass 73.4, Height 1639" in text
    assert main(["inspect", str(path)]) == 0
    out = capsys.readouterr().out
    gaps = out[out.index("  gaps:"):]
    assert "Force" not in gaps and "Angles" not in gaps
    dc = describe_c3d(read_c3d(path))
    assert dc["marker_sets"] == ["pyCGM2-LowerLimb_CGM21_PATELLA"]


def test_processing_entries_about_the_recording_are_not_subject_parameters(shared_data):
    c = read_c3d(shared_data / "c3d" / "ezc3d_testfiles" / "Qualisys.c3d")
    assert c.parameters == {}
    old = read_c3d(shared_data / "c3d" / "c3d_org" / "Sample28_dynamic.C3D")
    assert old.parameters["SUBJECT:Right Knee"] == 95.0


def test_upper_limb_vicon_file_is_refused_by_validation(shared_data):
    """ezc3d's Vicon.c3d (an upper limb and a box): loads, then validation refuses it."""
    from solver.trials.validate import validate_for_mko

    path = shared_data / "c3d" / "ezc3d_testfiles" / "Vicon.c3d"
    trial = load_trial(path)
    assert trial.outputs == {} and trial.segment_of == {}
    assert any("none of the 51 markers is named like a thigh or shank marker" in w
               for w in trial.provenance.warnings)
    with pytest.raises(TrialError, match=r"Vicon\.c3d.*no marker is assigned to the thigh"):
        validate_for_mko(trial)


def test_damaged_groups_never_raise():
    """Corrupted group values (numbers, nesting, None, odd TYPE_GROUPS) cost the split
    at most, never the reading."""
    labels = ["RKNE", "RTHI", "RKneeAngles"]
    junk = [{"ANGLES": [1, 2.5, None]}, {"TYPE_GROUPS": [3, [4, "ANGLES"]], "ANGLES": 7},
            {"DESCRIPTIONS": [[1, 2], None]}, {"TYPE_GROUPS": ["LABELS", "UNITS", "X"]},
            {"ANGLES": [[["RKneeAngles"]]], "ANGLES2": ["RTHI"], "ANGLES3": 5},
            {"MODELED_MARKERS": "", "DESCRIPTIONS": ""}]
    expected = [("marker", "marker", "angles"), ("marker", "marker", "angles"),
                ("marker", "marker", "angles"), ("marker", "marker", "angles"),
                ("marker", "angles", "angles"), ("marker", "marker", "angles")]
    for point, kinds in zip(junk, expected):
        assert classify_points(point, labels)[0] == kinds, point
