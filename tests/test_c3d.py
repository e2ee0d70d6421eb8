"""C3D reading on real third-party files, writing, round trip, Trial and inspect summary."""

import json
import struct

import numpy as np
import pytest

from solver.trials import Trial, TrialError
from solver.trials import c3d as c3dmod
from solver.trials.c3d import (
    C3DContent,
    c3d_to_trial,
    describe_c3d,
    read_c3d,
    read_c3d_many,
    write_c3d,
)

#: name -> (frames, markers, rate Hz) for every real file that loads.
EXPECTED = {
    "Eb015pi.c3d": (450, 26, 50.0),
    "Sample28_dynamic.C3D": (296, 34, 100.0),
    "Standing_Hybrid_1.c3d": (1200, 37, 240.0),
    "Walking_Hybrid_1_1.c3d": (672, 25, 240.0),
    "Walking_Hybrid_2.c3d": (541, 73, 240.0),
    "pc_real.c3d": (89, 36, 50.0),
    "BTS.c3d": (675, 22, 100.0),
    "C3DRotationExample.c3d": (340, 0, 85.0),
    "FP_Type1.c3d": (634, 22, 100.0),
    "FP_Type3.c3d": (2, 34, 250.0),
    "Optotrak.c3d": (29, 54, 30.0),
    "Qualisys.c3d": (340, 55, 200.0),
    "Vicon.c3d": (580, 51, 100.0),
    "read_NOTworking2.c3d": (670, 23, 25.0),
    "duplicate_labels.c3d": (1050, 48, 100.0),
    "kinematics_tennis_serve_nan.c3d": (1092, 39, 50.0),
    "walk.c3d": (221, 96, 100.0),
}

_CACHE = {}


@pytest.fixture
def real(shared_data):
    """Every real C3D file, read once in one batch: name -> C3DContent or TrialError."""
    if not _CACHE:
        files = sorted(p for p in (shared_data / "c3d").rglob("*") if p.suffix.lower() == ".c3d")
        _CACHE.update(zip((p.name for p in files), read_c3d_many(files)))
    return _CACHE


def _raw_point(path, frame, point):
    """Coordinates of one sample exactly as stored (no scale applied), and POINT:SCALE."""
    b = path.read_bytes()
    n_points, n_analog, _, _, _, scale, data_start = struct.unpack("<HHHHHfH", b[2:18])
    size = 4 if scale < 0 else 2  # negative scale: float storage
    at = (data_start - 1) * 512 + (frame * (n_points * 4 + n_analog) + point * 4) * size
    return np.array(struct.unpack("<3f" if size == 4 else "<3h", b[at:at + 3 * size])), scale


# ------------------------------------------------------------------ real files
#: Files whose points are not all markers: name -> skin markers among the points.
MARKERS_ONLY = {"walk.c3d": 18}


def test_every_real_file_loads_or_gives_the_expected_error(real):
    assert set(real) == set(EXPECTED) | {"Eb015si.c3d"}
    for name, (frames, points, rate) in EXPECTED.items():
        c = real[name]
        assert isinstance(c, C3DContent), f"{name}: {c}"
        assert c.points.shape == (frames, points, 3), name
        assert c.rate == rate and len(c.time) == frames, name
        assert len(set(c.labels)) == len(c.labels) == len(c.plain_labels) == points, name
        np.testing.assert_allclose(np.diff(c.time), 1 / rate, rtol=1e-9)
        markers = MARKERS_ONLY.get(name, points)
        assert c.markers.shape == (frames, markers, 3), name
        assert (len(c.outputs) > 0) == (markers < points), name
        # Metres: no real file has typical marker coordinates outside 1 mm .. 10 m.
        if markers:
            assert 1e-3 < np.nanmedian(np.abs(c.markers)) < 10, name
    mips = real["Eb015si.c3d"]
    assert isinstance(mips, TrialError) and mips.kind == "unsupported"


def test_vicon_numbers(real):
    c = real["Vicon.c3d"]
    assert c.points.shape == (580, 51, 3) and c.units == "mm" and c.unit_factor == 1e-3
    assert np.isnan(c.points).sum() == 915  # NaN coordinates: 305 invalid samples x 3
    assert np.isnan(c.points).any(axis=2).sum() == 305
    mm = c.points * 1000
    assert np.nanmean(c.points) == pytest.approx(0.483985367700298, rel=1e-12)
    # The documented 362.2979849093196 is ezc3d's nanmean over its (4, n, F) array,
    # whose 4th (homogeneous) row of ones is never NaN.
    ones = c.points.shape[0] * c.points.shape[1]
    mean4 = (np.nansum(mm) + ones) / (np.isfinite(mm).sum() + ones)
    assert mean4 == pytest.approx(362.2979849093196, rel=1e-12)
    assert set(c.subjects) == {"boite", "Daphnee"}
    assert c.labels[0] == "boite:gauche_ext" and c.plain_labels[0] == "gauche_ext"


def test_units_in_metres_are_not_scaled(real):
    c = real["FP_Type1.c3d"]
    assert c.units == "m" and c.unit_factor == 1.0 and "'m'" in c.units_note
    assert not any("UNITS" in w for w in c.warnings)


def test_walk_events_scale_and_first_frame(real, shared_data):
    c = real["walk.c3d"]
    assert c.points.shape == (221, 96, 3) and c.rate == 100.0
    assert c.first_frame == 153 and c.time[0] == pytest.approx(1.52)
    assert len(c.events) == 8 and c.events_source == "EVENT group"
    assert [t for _, t in c.events] == sorted(t for _, t in c.events)
    assert {lab for lab, _ in c.events} == {"Left Foot Strike", "Left Foot Off",
                                            "Right Foot Strike", "Right Foot Off"}
    assert all(c.time[0] <= t <= c.time[-1] for _, t in c.events)
    assert not any("outside" in w for w in c.warnings)
    # POINT:SCALE -0.01 means float storage: the stored floats are already mm.
    assert c.point_scale == pytest.approx(-0.01)
    frame = int(np.flatnonzero(np.isfinite(c.points[:, 0, 0]))[0])
    raw, scale = _raw_point(shared_data / "c3d/kineticstoolkit/walk.c3d", frame, 0)
    assert scale < 0
    np.testing.assert_allclose(c.points[frame, 0] * 1000, raw, rtol=1e-12)


def test_integer_storage_is_scaled_and_header_events_used(real, shared_data):
    c = real["Eb015pi.c3d"]
    frame = int(np.flatnonzero(np.isfinite(c.points[:, 0, 0]))[0])
    raw, scale = _raw_point(shared_data / "c3d/c3d_org/Eb015pi.c3d", frame, 0)
    assert scale > 0 and c.point_scale == pytest.approx(scale)
    np.testing.assert_allclose(c.points[frame, 0] * 1000, raw * scale, rtol=1e-6)
    assert c.events_source == "header"
    assert [lab for lab, _ in c.events] == ["RIC", "RHS", "RTO"]
    assert c.events[0][1] == pytest.approx(2.72)


def test_gaps_are_nan_and_reported(real):
    c = real["kinematics_tennis_serve_nan.c3d"]
    missing = ~np.isfinite(c.points).all(axis=2)
    assert missing.any() and np.isnan(c.points[missing]).all()
    gaps = describe_c3d(c)["gaps"]
    assert sum(g["missing"] for g in gaps.values()) == missing.sum()
    worst = max(gaps.values(), key=lambda g: g["longest_gap"])
    assert worst["longest_gap"] >= 1 and worst["gaps"] >= 1
    assert c.units == "m" and c.subjects == ("Derrick",)
    assert c.labels[0] == "Derrick:C7" and c.plain_labels[0] == "C7"


def test_duplicate_labels_are_kept_renamed_and_reported(real):
    c = real["duplicate_labels.c3d"]
    assert c.file_labels.count("T8") == 3
    t8 = [lab for lab in c.labels if lab.split("#")[0] == "T8"]
    assert t8 == ["T8", "T8#2", "T8#3"]
    assert any("'T8'" in w and "'T8#2'" in w for w in c.warnings)
    for name, columns in (("Walking_Hybrid_2.c3d", 73), ("Sample28_dynamic.C3D", 34)):
        c = real[name]
        assert len(c.labels) == columns and len(set(c.labels)) == columns
        assert len(set(c.file_labels)) < columns
        assert any(w.startswith("duplicate marker label") for w in c.warnings), name
    # Qualisys repeated whole blocks of columns: same data, and the warning says so.
    hybrid = real["Walking_Hybrid_2.c3d"].warnings
    assert any("R_ASIS" in w and "identical data" in w for w in hybrid)


def test_empty_units_are_an_assumption(real):
    c = real["Sample28_dynamic.C3D"]
    assert c.units == "" and c.unit_factor == 1e-3
    assert "empty" in c.units_note and "assumed" in c.units_note
    assert any("POINT:UNITS is empty" in w for w in c.warnings)


def test_rotation_group(real):
    c = real["C3DRotationExample.c3d"]
    rot = c.rotations
    assert rot.rotations.shape == (340, 21, 3, 3) and rot.translations.shape == (340, 21, 3)
    assert rot.rate == 85.0 and len(rot.labels) == 21 and "r_thigh_4X4" in rot.labels
    np.testing.assert_allclose(rot.time, c.time)
    ok = np.isfinite(rot.rotations).all(axis=(2, 3))
    assert ok.mean() > 0.9 and not ok.all()  # a few invalid poses are NaN
    R = rot.rotations[ok]
    np.testing.assert_allclose(R @ np.swapaxes(R, 1, 2), np.broadcast_to(np.eye(3), R.shape),
                               atol=1e-6)
    np.testing.assert_allclose(np.linalg.det(R), 1.0, atol=1e-6)
    pelvis = rot.translations[:, rot.labels.index("pelvis_4X4")]
    assert 0.5 < np.nanmedian(pelvis[:, 2]) < 1.5  # metres (the file is in mm)
    trial = c3d_to_trial(c)
    assert trial.markers.shape == (340, 0, 3)
    assert set(trial.reference.rotation) == {"thigh", "shank"}
    assert "r_thigh_4X4" in trial.reference.source
    left = c3d_to_trial(c, side="left").reference
    np.testing.assert_array_equal(left.origin["shank"],
                                  rot.translations[:, rot.labels.index("l_shank_4X4")])


def test_mips_file_is_refused_with_advice(shared_data):
    with pytest.raises(TrialError) as err:
        read_c3d(shared_data / "c3d/c3d_org/Eb015si.c3d")
    msg = str(err.value)
    assert "Eb015si.c3d" in msg and "SGI/MIPS" in msg and "convert" in msg


def test_read_not_working2_loads(real):
    c = real["read_NOTworking2.c3d"]  # DEC floats; header first frame 0
    assert c.processor == "DEC" and c.first_frame == 1
    assert any("first frame 0" in w for w in c.warnings)


def test_missing_and_non_c3d_files(tmp_path):
    with pytest.raises(TrialError, match="file not found") as err:
        read_c3d(tmp_path / "nope.c3d")
    assert err.value.kind == "missing"
    text = tmp_path / "notes.c3d"
    text.write_text("This is a lab notebook, not motion capture.\n" * 40)
    with pytest.raises(TrialError, match=r"not a C3D file \(expected") as err:
        read_c3d(text)
    assert "notes.c3d" in str(err.value)
    short = tmp_path / "short.c3d"
    short.write_text("hello")
    with pytest.raises(TrialError, match="not a C3D file"):
        read_c3d(short)
    with pytest.raises(TrialError, match="folder"):
        read_c3d(tmp_path)


def test_unknown_and_missing_units(tmp_path):
    import ezc3d  # our own clean file: safe in this process

    c = ezc3d.c3d()
    c["parameters"]["POINT"]["RATE"]["value"] = np.array([100.0])
    c["parameters"]["POINT"]["LABELS"]["value"] = ["A"]
    c["parameters"]["POINT"]["UNITS"]["value"] = ["furlong"]
    c["data"]["points"] = np.ones((4, 1, 5))
    path = tmp_path / "furlong.c3d"
    c.write(str(path))
    with pytest.raises(TrialError) as err:
        read_c3d(path)
    assert err.value.field == "POINT:UNITS" and "furlong" in str(err.value)
    assert "mm, cm, dm, m, in" in str(err.value) and "furlong.c3d" in str(err.value)
    found, factor, note, warning = c3dmod._units("x.c3d", {})
    assert (found, factor) == ("", 1e-3) and "missing" in note and warning == note
    assert c3dmod._units("x.c3d", {"UNITS": ["Millimetres"]})[1] == 1e-3


# ---------------------------------------------------------------------- writing
def _sample(rng, frames=50, markers=4):
    pts = rng.normal(0.0, 0.4, (frames, markers, 3)) + [0.2, 0.5, 0.9]
    pts[5:12, 1] = np.nan  # a gap
    pts[-1, 3] = np.nan
    return pts


@pytest.mark.parametrize("units", ["mm", "m"])
def test_round_trip(tmp_path, units):
    rng = np.random.default_rng(4)
    pts = _sample(rng)
    labels = ["RTH1", "RTH2", "Matt:RSK1", "RSK2"]
    events = [("Right Foot Strike", 1.25), ("General Start", 1.1), ("MyEvent", 1.3)]
    path = tmp_path / "trial.c3d"
    write_c3d(path, labels, pts, 120.0, first_frame=121, events=events, units=units,
              description="round trip")
    c = read_c3d(path)
    assert c.labels == tuple(labels) and c.plain_labels[2] == "RSK1"
    assert c.rate == 120.0 and c.first_frame == 121 and c.units == units
    np.testing.assert_array_equal(np.isnan(c.points), np.isnan(pts))
    np.testing.assert_allclose(c.points, pts, atol=1e-6, equal_nan=True)  # float32 storage
    np.testing.assert_allclose(c.time, (120 + np.arange(50)) / 120.0)
    assert [lab for lab, _ in c.events] == ["General Start", "Right Foot Strike", "MyEvent"]
    np.testing.assert_allclose([t for _, t in c.events], [1.1, 1.25, 1.3], atol=1e-6)
    assert c.warnings == []
    assert list(tmp_path.iterdir()) == [path]  # no temporary file left behind


def test_missing_samples_are_written_with_negative_residuals(tmp_path):
    import ezc3d

    pts = _sample(np.random.default_rng(1))
    path = tmp_path / "gaps.c3d"
    write_c3d(path, list("ABCD"), pts, 100.0)
    data = ezc3d.c3d(str(path))["data"]
    residual = data["meta_points"]["residuals"][0].T  # (F, m)
    missing = np.isnan(pts).any(axis=2)
    assert (residual[missing] < 0).all() and (residual[~missing] >= 0).all()


def test_write_is_atomic_and_checks_its_arguments(tmp_path):
    path = tmp_path / "keep.c3d"
    pts = _sample(np.random.default_rng(2))
    write_c3d(path, list("ABCD"), pts, 100.0)
    before = path.read_bytes()
    with pytest.raises(TrialError, match="unique labels"):
        write_c3d(path, list("ABCA"), pts, 100.0)
    with pytest.raises(TrialError, match="POINT:UNITS"):
        write_c3d(path, list("ABCD"), pts, 100.0, units="furlong")
    with pytest.raises(TrialError, match="frames"):
        write_c3d(path, list("ABCD"), pts[0], 100.0)
    with pytest.raises(TrialError, match="cannot write"):
        write_c3d(tmp_path / "no_such_dir" / "x.c3d", list("ABCD"), pts, 100.0)
    assert path.read_bytes() == before
    write_c3d(path, list("WXYZ"), pts[:10], 50.0)  # replaces the old file
    assert read_c3d(path).labels == tuple("WXYZ")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["keep.c3d"]


def test_events_outside_the_frames_are_kept_with_a_warning(tmp_path):
    path = tmp_path / "late.c3d"
    write_c3d(path, ["A"], np.zeros((10, 1, 3)), 100.0, events=[("Left Foot Off", 5.0)])
    c = read_c3d(path)
    assert c.events == [("Left Foot Off", pytest.approx(5.0))]
    assert any("outside the frames" in w for w in c.warnings)


# ----------------------------------------------------------- trial and inspect
def test_c3d_to_trial(real):
    c = real["kinematics_tennis_serve_nan.c3d"]
    trial = c3d_to_trial(c, segment_of={"RKNE": "thigh"}, side="left")
    assert isinstance(trial, Trial) and trial.side == "left"
    assert trial.labels == c.plain_labels and "C7" in trial.labels
    assert trial.provenance.format == "C3D" and trial.provenance.units == c.units_note
    assert any("Derrick:" in s for s in trial.provenance.conditioning)
    assert trial.rate == pytest.approx(50.0) and trial.reference is None
    walk = c3d_to_trial(real["walk.c3d"], path="elsewhere.c3d")
    assert walk.provenance.file == "elsewhere.c3d" and len(walk.events) == 8
    sample = c3d_to_trial(real["Sample28_dynamic.C3D"])
    assert any("assumed" in w for w in sample.provenance.warnings)


def test_describe_c3d_is_json_ready(real):
    d = describe_c3d(real["walk.c3d"])
    json.dumps(d)
    assert (d["frames"], d["points"], d["markers"], d["rate"], d["first_frame"]) \
        == (221, 96, 18, 100.0, 153)
    assert {k: len(v) for k, v in d["outputs"].items()} == {
        "angles": 14, "forces": 10, "moments": 8, "powers": 6, "virtual": 40}
    assert d["parameters"]["RKneeWidth"] == 109.0
    assert d["units"]["found"] == "mm" and d["units"]["factor"] == 1e-3
    assert len(d["events"]) == 8 and set(d["gaps"]) == set(d["labels"])
    assert d["start_s"] == pytest.approx(1.52) and d["end_s"] == pytest.approx(3.72)
    rot = describe_c3d(real["C3DRotationExample.c3d"])
    json.dumps(rot)
    assert rot["rotations"]["frames"] == 340 and rot["markers"] == 0
