"""ISB STA reader and the reference-pose model (METHOD Sections 9 and 10).

Real files: ../shared/data/isb_sta (Cereatti et al. 2017, J Biomech 62:5-13, ISB STA data
sharing; skipped when absent). Malformed inputs are written under tmp_path only.
"""

import numpy as np
import pytest
import scipy.io

from solver.joint_models import make_model
from solver.solve import CONVERGED, NO_DATA, solve
from solver.trials.isb_sta import ACKNOWLEDGEMENT, load_isb_sta, parse_rate
from solver.trials.reference_model import build_from_reference, functional_knee_centre
from solver.trials.trial import TrialError

# file -> (frames, rate Hz, thigh markers, shank markers, side, frames without a pose)
EXPECTED = {
    "dataSample_OTTAWA_walking.mat": (120, 120.0, 4, 4, "right", 0),
    "dataSample_OTTAWA_walking.xml": (120, 120.0, 4, 4, "right", 0),
    "dataSample_CSUOHIO_running.mat": (115, 200.0, 5, 6, "right", 0),
    "dataSample_NTU_stepUp.mat": (145, 30.0, 6, 4, "right", 9),
    "dataSample_NTU_walking.mat": (89, 30.0, 6, 4, "right", 13),
    "dataSample_NTU_kneeFlex.mat": (120, 30.0, 6, 4, "left", 0),
}
FILES = sorted(EXPECTED)


def _path(shared_data, name):
    return shared_data / "isb_sta" / name


def _raw_segments(path):
    """The thigh and shank structs read straight from the .mat (independent of the reader)."""
    d = scipy.io.loadmat(path, squeeze_me=True, struct_as_record=False)
    root = d[next(k for k in d if not k.startswith("__"))]
    tr = root.subj01.trial01
    segs = {n.split("_")[1]: getattr(tr, n) for n in tr._fieldnames if "_" in n}
    return segs["thigh"], segs["shank"]


_models = {}


def _model(shared_data, name, knee_centre="functional"):
    """Trial and reference model, built once per file."""
    key = (name, knee_centre)
    if key not in _models:
        trial = load_isb_sta(_path(shared_data, name))
        _models[key] = trial, build_from_reference(trial, knee_centre=knee_centre)
    return _models[key]


# ------------------------------------------------------------------------- loading
@pytest.mark.parametrize("name", FILES)
def test_every_file_loads(shared_data, name):
    frames, rate, n_thigh, n_shank, side, no_pose = EXPECTED[name]
    trial = load_isb_sta(_path(shared_data, name))
    assert trial.n_frames == frames
    assert trial.rate == pytest.approx(rate)
    assert trial.side == side
    assert len(trial.segment_markers("thigh")) == n_thigh
    assert len(trial.segment_markers("shank")) == n_shank
    assert set(trial.segment_of) == set(trial.labels)
    assert len(set(trial.labels)) == len(trial.labels)  # unique across segments
    assert all(lab.startswith(("thigh_M", "shank_M")) for lab in trial.labels)
    ref = trial.reference
    assert ref is not None and np.array_equal(ref.time, trial.time)
    assert ref.rotation["thigh"].shape == (frames, 3, 3)
    for seg in ("thigh", "shank"):
        unknown = ~np.all(np.isfinite(ref.origin[seg]), axis=1)
        assert unknown.sum() == no_pose
        # NaN frames are kept as NaN, in the poses and in every marker.
        assert np.all(np.isnan(trial.markers[unknown]))
    prov = trial.provenance
    assert prov.acknowledgement == ACKNOWLEDGEMENT
    assert prov.task and prov.reference_source and prov.lab
    assert ref.source == prov.reference_source


def test_ntu_nan_frames_and_landmarks(shared_data):
    trial = load_isb_sta(_path(shared_data, "dataSample_NTU_walking.mat"))
    missing = ~np.all(np.isfinite(trial.reference.origin["thigh"]), axis=1)
    assert np.flatnonzero(missing).tolist() == list(range(51, 64))
    assert any("NaN" in w for w in trial.provenance.warnings)
    # Landmarks in the bone frames (m), with their segment.
    assert {k: v[0] for k, v in trial.landmarks.items()} == {
        "GT": "thigh", "LE": "thigh", "ME": "thigh",
        "TT": "shank", "HF": "shank", "LM": "shank", "MM": "shank"}
    assert trial.landmarks["GT"][1][1] == pytest.approx(0.39835020247)


def test_left_knee_from_segment_names(shared_data):
    trial = load_isb_sta(_path(shared_data, "dataSample_NTU_kneeFlex.mat"))
    assert trial.side == "left"
    # ISB frames: Z to the right, i.e. medial for a left knee (ME at +Z).
    assert trial.landmarks["ME"][1][2] > 0 > trial.landmarks["LE"][1][2]


def test_ottawa_event_outside_range_kept_and_warned(shared_data):
    trial = load_isb_sta(_path(shared_data, "dataSample_OTTAWA_walking.mat"))
    events = dict(trial.events)
    assert events["ToeOff"] == pytest.approx(19 / 120)  # frame numbers are 1-based
    assert events["HellStrike"] == pytest.approx(121 / 120)  # past the last frame (120)
    assert events["HellStrike"] > trial.time[-1]
    assert any("HellStrike" in w and "outside" in w for w in trial.provenance.warnings)


def test_xml_equals_mat(shared_data):
    a = load_isb_sta(_path(shared_data, "dataSample_OTTAWA_walking.mat"))
    b = load_isb_sta(_path(shared_data, "dataSample_OTTAWA_walking.xml"))
    assert a.labels == b.labels and a.side == b.side and a.events == b.events
    np.testing.assert_allclose(b.markers, a.markers, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(a.time, b.time)
    for seg in ("thigh", "shank"):
        np.testing.assert_allclose(b.reference.rotation[seg], a.reference.rotation[seg],
                                   rtol=0, atol=1e-12)
        np.testing.assert_allclose(b.reference.origin[seg], a.reference.origin[seg],
                                   rtol=0, atol=1e-12)
    for attr in ("lab", "task", "reference_source", "units", "warnings", "acknowledgement"):
        assert getattr(a.provenance, attr) == getattr(b.provenance, attr)


@pytest.mark.parametrize("name", [n for n in FILES if n.endswith(".mat")])
def test_global_markers_are_R_m_plus_t(shared_data, name):
    path = _path(shared_data, name)
    trial = load_isb_sta(path)
    for seg, raw in zip(("thigh", "shank"), _raw_segments(path)):
        R = raw.gRa.reshape(-1, 3, 3)  # row by row
        for mname in raw.mrk._fieldnames:
            m = getattr(raw.mrk, mname)
            expected = (np.einsum("fij,fj->fi", R, m) + raw.gta) / 1000.0
            np.testing.assert_allclose(trial.marker(f"{seg}_{mname}"), expected,
                                       rtol=0, atol=1e-12)


@pytest.mark.parametrize("name", [n for n in FILES if n.endswith(".mat")])
def test_row_by_row_reading_is_the_rigid_one(shared_data, name):
    """METHOD 9: only the C-order reading of gRa leaves a fixed knee point (mm residual)."""
    thigh, shank = _raw_segments(_path(shared_data, name))
    res = {}
    for order in "CF":
        fit = functional_knee_centre(thigh.gRa.reshape(-1, 3, 3, order=order), thigh.gta / 1e3,
                                     shank.gRa.reshape(-1, 3, 3, order=order), shank.gta / 1e3)
        res[order] = fit.residual_mm
    assert res["C"] < 3.0 < res["F"]


def test_parse_rate():
    assert parse_rate("120 Hz") == 120.0
    assert parse_rate("60 Hz downsample to 30Hz") == 30.0
    assert parse_rate("CT/fluoroscopy registration, 30fps") == 30.0
    assert parse_rate("200") == 200.0
    assert parse_rate("about sixty") is None
    assert parse_rate("60 Hz and 30 Hz") is None  # ambiguous
    assert parse_rate("") is None


# Every shared file's info.sampling_frequency, and other labs' phrasings (issue 10):
# the rate of the stored (synchronised) frames, or None where the text does not say.
RATE_TEXTS = {
    "120 Hz": 120.0, "200 Hz": 200.0, "60 Hz downsample to 30Hz": 30.0,
    "acquired at 50Hz and fluoroscopic data at 6Hz, thus sinchronised data are all "
    "downsampled st 6Hz": 6.0,
    "100 Hz": 100.0,
    "sampling frequency: 120": 120.0,
    "120Hz (markers), 30 Hz (fluoro) resampled to 30 Hz": 30.0,
    "f = 1.2 kHz": 1200.0,
    "rate=60": 60.0,
    "Fs = 100": 100.0,
    "markers 120 Hz, fluoroscopy 30 Hz, synchronised at 30": 30.0,
    "upsampled from 30 to 60 Hz": 60.0,
    "downsampled to 1.2 kHz": 1200.0,  # was 1.2: the unit after "to" was not read
    "100 frames per second": 100.0,
    "250 samples/s": 250.0,
    "recorded in 2005 at 100 Hz": 100.0,
    "markers and fluoroscopy synchronised with a trigger; 120 Hz": 120.0,
    # Not guessed: a factor, two rates without saying which frames are stored, a year.
    "60 Hz, downsampled by 2": None,
    "acquired at 50Hz and fluoroscopic data at 6Hz": None,
    "recorded in 2005": None,
}


@pytest.mark.parametrize("text", sorted(RATE_TEXTS))
def test_parse_rate_in_the_labs_styles(text):
    assert parse_rate(text) == RATE_TEXTS[text]


def test_every_shared_file_states_a_rate_the_parser_reads(shared_data):
    for name in FILES:
        path = _path(shared_data, name)
        if name.endswith(".mat"):
            d = scipy.io.loadmat(path, squeeze_me=True, struct_as_record=False)
            text = str(d[next(k for k in d if not k.startswith("__"))].info.sampling_frequency)
            assert parse_rate(text) == EXPECTED[name][1], text


def test_rate_from_free_text_and_the_override(tmp_path):
    text = next(t for t, r in RATE_TEXTS.items() if r == 6.0)
    path = _write(tmp_path, _isb(rate=text))
    trial = load_isb_sta(path)
    assert trial.rate == pytest.approx(6.0) and "from info.sampling_frequency" in \
        trial.provenance.units
    # The caller's rate wins over the text, and says so; load_trial passes it through.
    from solver.trials.load import load_trial

    for t in (load_isb_sta(path, rate=12.5), load_trial(path, rate=12.5)):
        assert t.rate == pytest.approx(12.5) and t.time[1] == pytest.approx(0.08)
        assert "given by the caller" in t.provenance.units
        assert any("differs from the file's" in w for w in t.provenance.warnings)
    with pytest.raises(TrialError) as exc:
        load_trial(path, rate=-1)
    assert exc.value.field == "rate"


def test_rate_override_refused_for_files_with_their_own_time_stamps(tmp_path):
    from solver.trials.load import load_trial
    from solver.trials.poses_csv import write_poses_csv
    from solver.trials.trial import ReferencePoses

    F = 5
    poses = ReferencePoses(np.arange(F) / 100.0, {s: np.repeat(np.eye(3)[None], F, 0)
                                                   for s in ("thigh", "shank")},
                           {s: np.zeros((F, 3)) + [0, i, 0] for i, s in
                            enumerate(("thigh", "shank"))})
    csv = tmp_path / "poses.csv"
    write_poses_csv(csv, poses)
    assert load_trial(csv, rate=100.0).n_frames == F  # the same rate: nothing to refuse
    with pytest.raises(TrialError, match="only for ISB STA files") as exc:
        load_trial(csv, rate=50.0)
    assert exc.value.field == "rate" and exc.value.file == str(csv)


def test_reference_angles_without_bone_poses_are_refused_with_the_reason(tmp_path):
    angles = np.zeros((10, 3))
    # Segments holding angles instead of gRa/gta, and a trial holding only knee angles.
    content = _isb()
    for seg in ("R_thigh", "R_shank"):
        for key in ("gRa", "gta"):
            del content["subj01"]["trial01"][seg][key]
    content["subj01"]["trial01"]["R_shank"]["angles"] = angles
    only = _isb()
    only["subj01"]["trial01"] = {"knee_angles": angles, "time": np.arange(10.0)}
    for c in (content, only):
        with pytest.raises(TrialError) as exc:
            load_isb_sta(_write(tmp_path, c))
        assert "reference angles" in exc.value.problem and "no bone poses" in \
            exc.value.problem and "gRa and gta" in exc.value.problem
        assert exc.value.field.endswith("angles")


# ---------------------------------------------------------------- reference model
# Flexion is theta1 < 0 (extension-positive convention): expected maximum flexion (deg).
MAX_FLEXION = {
    "dataSample_OTTAWA_walking.mat": 41.0,
    "dataSample_OTTAWA_walking.xml": 41.0,
    "dataSample_CSUOHIO_running.mat": 29.0,
    "dataSample_NTU_stepUp.mat": 78.0,
    "dataSample_NTU_walking.mat": 12.0,
    "dataSample_NTU_kneeFlex.mat": 119.0,
}


@pytest.mark.parametrize("name", FILES)
def test_functional_knee_centre_and_reference_kinematics(shared_data, name):
    trial, rm = _model(shared_data, name)
    # METHOD 10: 0.8-2.8 mm on these samples.
    assert 0.5 < rm.knee_centre_residual_mm < 3.5
    assert rm.knee_fit is not None and not rm.knee_fit.rank_deficient
    # The flexion axis is the ill-determined direction (mostly the bone frame's Z).
    assert abs(rm.knee_fit.weak_direction_thigh[2]) > 0.9
    c_t = rm.knee_centre_local["thigh"]
    assert np.linalg.norm(c_t) < 0.05  # every lab puts the thigh origin near the knee
    U = rm.U_reference
    np.testing.assert_allclose(U, rm.model.kinematics.U(rm.x_reference))
    ok = np.all(np.isfinite(U), axis=1)
    assert ok.sum() == trial.n_frames - EXPECTED[name][5]
    U = U[ok]
    # Physically plausible: flexion from about full extension to the task's maximum,
    # secondary rotations of a few degrees, knee point displacements of a few mm.
    assert -U[:, 0].max() < 10.0
    assert -U[:, 0].min() == pytest.approx(MAX_FLEXION[name], abs=3.0)
    assert np.all(np.abs(U[:, 1]) < 10.0)
    assert np.all(np.abs(U[:, 2]) < 25.0)
    assert np.all(np.abs(U[:, 3:]) < 10.0)
    # The model's segments: thigh v along the bone's +Y, lengths from the offsets.
    assert rm.model.kinematics.thigh.length == pytest.approx(0.4)
    assert rm.model.kinematics.side == trial.side
    assert rm.x_calibration.shape == (1, 24)
    Ucal = rm.model.kinematics.U(rm.x_calibration)[0]
    np.testing.assert_allclose(Ucal[3:], 0.0, atol=1e-9)  # knee points meet on average
    assert np.all(np.isfinite(rm.model.marker_local))


def test_kneeflex_max_flexion(shared_data):
    for kc in ("functional", "epicondyles"):
        _, rm = _model(shared_data, "dataSample_NTU_kneeFlex.mat", kc)
        assert np.nanmin(rm.U_reference[:, 0]) == pytest.approx(-119.0, abs=2.0)


def test_epicondyle_centre_and_mid_malleoli(shared_data):
    trial, rm = _model(shared_data, "dataSample_NTU_stepUp.mat", "epicondyles")
    le, me = trial.landmarks["LE"][1], trial.landmarks["ME"][1]
    np.testing.assert_allclose(rm.knee_centre_local["thigh"], (le + me) / 2)
    lm, mm = trial.landmarks["LM"][1], trial.landmarks["MM"][1]
    np.testing.assert_allclose(rm.points["shank"][1], (lm + mm) / 2)
    # Mid-epicondyles is not a fixed point of the relative motion: larger residual.
    assert rm.knee_centre_residual_mm > rm.knee_fit.residual_mm
    with pytest.raises(TrialError, match="LE"):
        build_from_reference(load_isb_sta(_path(shared_data, "dataSample_OTTAWA_walking.mat")),
                             knee_centre="epicondyles")


@pytest.mark.parametrize("name", FILES)
def test_mko_none_and_spherical(shared_data, name):
    trial, rm = _model(shared_data, name)
    kin = rm.model.kinematics
    # Markers and reference share their time stamps in these files.
    np.testing.assert_array_equal(rm.markers, trial.markers)
    has_data = np.any(np.all(np.isfinite(trial.markers), axis=-1), axis=1)
    res = {}
    for code in ("none", "spherical"):
        joint = make_model(code).calibrate(kin, rm.x_calibration)
        r = solve(rm.model, joint, trial.markers)
        assert np.all(r.status[has_data] == CONVERGED), r.summary()
        assert np.all(r.status[~has_data] == NO_DATA)
        assert np.nanmax(r.rms_mm) < 12.0
        err = r.U[has_data] - rm.U_reference[has_data]
        assert np.sqrt(np.mean(err[:, 0] ** 2)) < 8.0  # flexion within a few degrees
        res[code] = r
    # Spherical: displacements vanish (to rounding), and the constrained fit cannot beat
    # the unconstrained one.
    assert np.nanmax(np.abs(res["spherical"].U[:, 3:])) < 1e-8
    assert np.all(res["spherical"].rms_mm[has_data] >= res["none"].rms_mm[has_data] - 1e-6)


# ------------------------------------------------------------ synthetic known centre
def _rot(axis, angle):
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    K = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + np.sin(angle) * K + (1 - np.cos(angle)) * K @ K


def test_functional_centre_recovers_a_known_point():
    rng = np.random.default_rng(3)
    c_t, c_s = np.array([0.01, -0.02, 0.005]), np.array([0.02, 0.38, -0.01])
    F = 50
    Rt = np.stack([_rot(rng.normal(size=3), rng.uniform(0, 0.5)) for _ in range(F)])
    rel = np.stack([_rot([0, 0, 1], -a) @ _rot([1, 0, 0], 0.1 * np.sin(a))
                    for a in np.linspace(0, 1.5, F)])
    Rs = Rt @ rel
    tt = rng.normal(size=(F, 3))
    ts = np.einsum("fij,j->fi", Rt, c_t) + tt - np.einsum("fij,j->fi", Rs, c_s)
    Rt[5], ts[7] = np.nan, np.nan  # unknown poses are skipped
    fit = functional_knee_centre(Rt, tt, Rs, ts)
    np.testing.assert_allclose(fit.thigh, c_t, atol=1e-9)
    np.testing.assert_allclose(fit.shank, c_s, atol=1e-9)
    assert fit.residual_mm < 1e-6 and fit.n_frames == F - 2
    assert np.isnan(fit.residual_per_frame_mm[5])
    # A pure hinge leaves a line of solutions: flagged, and still a fixed point.
    Rs_h = Rt @ np.stack([_rot([0, 0, 1], -a) for a in np.linspace(0, 1.5, F)])
    ts_h = np.einsum("fij,j->fi", Rt, c_t) + tt - np.einsum("fij,j->fi", Rs_h, c_s)
    fit = functional_knee_centre(Rt, tt, Rs_h, ts_h)
    assert fit.rank_deficient and fit.residual_mm < 1e-6


# ----------------------------------------------------------------- malformed inputs
def _segment(F, n_markers=4, shank=False, rng=None):
    rng = rng or np.random.default_rng(0)
    R = np.stack([_rot(rng.normal(size=3), rng.uniform(0, 1)) for _ in range(F)])
    y = -200.0 if shank else 200.0
    return {"warning": "none", "gRa": R.reshape(F, 9), "gta": rng.normal(size=(F, 3)) * 10,
            "mrk": {f"M{i + 1:02d}": np.array([50.0 * i, y, 30.0 * (i % 2)])
                    + rng.normal(size=(F, 3)) for i in range(n_markers)}}


def _isb(F=10, rate="100 Hz", **trial_overrides):
    trial = {"R_thigh": _segment(F), "R_shank": _segment(F, shank=True)}
    trial.update(trial_overrides)
    return {"info": {"Motor_task_description": "test", "Reference_data_source": "synthetic",
                     "sampling_frequency": rate, "Contact_person": "nobody"},
            "subj01": {"trial01": trial}}


def _write(tmp_path, content, name="dataSample_TEST_task"):
    path = tmp_path / f"{name}.mat"
    scipy.io.savemat(path, {name: content})
    return path


def test_synthetic_file_round_trip(tmp_path):
    trial = load_isb_sta(_write(tmp_path, _isb()))
    assert trial.n_frames == 10 and trial.rate == pytest.approx(100.0)
    assert trial.provenance.lab.startswith("TEST")
    assert trial.landmarks == {} and trial.events == []


def test_missing_gRa(tmp_path):
    content = _isb()
    del content["subj01"]["trial01"]["R_thigh"]["gRa"]
    with pytest.raises(TrialError) as exc:
        load_isb_sta(_write(tmp_path, content))
    assert exc.value.field == "subj01.trial01.R_thigh.gRa"
    assert "dataSample_TEST_task.mat" in exc.value.file


def test_mismatched_frame_counts(tmp_path):
    content = _isb()
    content["subj01"]["trial01"]["R_shank"]["gta"] = np.zeros((9, 3))
    with pytest.raises(TrialError) as exc:
        load_isb_sta(_write(tmp_path, content))
    assert exc.value.field == "subj01.trial01.R_shank.gta" and "frames" in exc.value.problem
    content = _isb()
    content["subj01"]["trial01"]["R_shank"]["mrk"]["M02"] = np.zeros((12, 3))
    with pytest.raises(TrialError, match="M02"):
        load_isb_sta(_write(tmp_path, content))


def test_struct_without_thigh_and_shank(tmp_path):
    content = _isb()
    del content["subj01"]["trial01"]["R_shank"]
    with pytest.raises(TrialError, match="thigh and a shank") as exc:
        load_isb_sta(_write(tmp_path, content))
    assert exc.value.field == "subj01.trial01"
    with pytest.raises(TrialError, match="subject"):
        load_isb_sta(_write(tmp_path, {"info": {"sampling_frequency": "1 Hz"}}))


def test_bad_rotation_markers_and_side(tmp_path):
    content = _isb()
    content["subj01"]["trial01"]["R_thigh"]["gRa"][3] *= 2.0
    with pytest.raises(TrialError, match="frame 4 is not a rotation") as exc:
        load_isb_sta(_write(tmp_path, content))
    assert exc.value.field.endswith("R_thigh.gRa")
    content = _isb()
    del content["subj01"]["trial01"]["R_shank"]["mrk"]
    with pytest.raises(TrialError) as exc:
        load_isb_sta(_write(tmp_path, content))
    assert exc.value.field.endswith("R_shank.mrk")
    both = _isb(L_thigh=_segment(10), L_shank=_segment(10, shank=True))
    with pytest.raises(TrialError, match="both knees"):
        load_isb_sta(_write(tmp_path, both))
    assert load_isb_sta(_write(tmp_path, both), side="left").side == "left"


def test_unreadable_rate(tmp_path):
    path = _write(tmp_path, _isb(rate="unknown"))
    with pytest.raises(TrialError) as exc:
        load_isb_sta(path)
    assert exc.value.field == "info.sampling_frequency" and "rate=" in exc.value.problem
    trial = load_isb_sta(path, rate=50)
    assert trial.rate == pytest.approx(50.0) and "caller" in trial.provenance.units


def test_not_a_file_or_not_a_mat(tmp_path):
    with pytest.raises(TrialError, match="not found"):
        load_isb_sta(tmp_path / "absent.mat")
    junk = tmp_path / "junk.mat"
    junk.write_bytes(b"\x00\x01 this is not MATLAB" * 20)
    with pytest.raises(TrialError, match="not a readable MATLAB"):
        load_isb_sta(junk)
    bad_xml = tmp_path / "bad.xml"
    bad_xml.write_text("<data><info><sampling_frequency>120 Hz</info></data>")
    with pytest.raises(TrialError, match="XML"):
        load_isb_sta(bad_xml)
    bad_matrix = tmp_path / "matrix.xml"
    bad_matrix.write_text("<data><subj01><trial01><R_thigh><gRa>[1 2;3]</gRa></R_thigh>"
                          "</trial01></subj01></data>")
    with pytest.raises(TrialError) as exc:
        load_isb_sta(bad_matrix)
    assert exc.value.field == "subj01.trial01.R_thigh.gRa"
    empty = tmp_path / "empty.mat"
    scipy.io.savemat(empty, {"x": np.zeros(3)})
    with pytest.raises(TrialError, match="no MATLAB struct"):
        load_isb_sta(empty)


def test_reference_model_needs_reference(tmp_path):
    trial = load_isb_sta(_write(tmp_path, _isb()))
    trial.reference = None
    with pytest.raises(TrialError, match="no reference"):
        build_from_reference(trial)
