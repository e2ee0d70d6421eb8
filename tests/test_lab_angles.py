"""The lab's own knee angles (Plug-in Gait / pyCGM2 KneeAngles in a C3D file) mapped
to KneeMKO's convention as a comparison."""

import numpy as np
import pytest

from solver.trials import TrialError
from solver.trials.c3d import c3d_to_trial, read_c3d, write_c3d
from solver.trials.conditioning import crop_frames
from solver.trials.lab_angles import MAPPING_TEXT, lab_knee_angles

F = 40


def _trial(tmp_path, angles, name="lab.c3d", **kw):
    """A C3D trial with three markers and the given ``{label: (F, 3)}`` angle outputs."""
    markers = 0.1 + np.random.default_rng(0).random((F, 3, 3))
    path = tmp_path / name
    write_c3d(path, ["RTHI", "RKNE", "RTIB"], markers, 100.0, first_frame=11,
              outputs={"angles": angles}, **kw)
    return c3d_to_trial(read_c3d(path))


def _pig(flexion, varus, internal):
    return np.stack([flexion, varus, internal], axis=1)


def test_plug_in_gait_signs_mapped_for_both_knees(tmp_path):
    t = np.linspace(0, 1, F)
    right = _pig(60 * np.sin(np.pi * t), 5 * t - 1, 10 * t - 3)
    left = _pig(40 * t, -2 * t, 7 - t)
    trial = _trial(tmp_path, {"RKneeAngles": right, "LKneeAngles": left})
    for side, pig in (("right", right), ("left", left)):
        lab = lab_knee_angles(trial, side)
        assert lab.side == side and lab.source == ("RKneeAngles" if side == "right"
                                                   else "LKneeAngles")
        # Flexion + becomes extension +; varus (adduction) and internal rotation keep +.
        np.testing.assert_allclose(lab.U[:, 0], -pig[:, 0], rtol=1e-6, atol=1e-5)
        np.testing.assert_allclose(lab.U[:, 1], pig[:, 1], rtol=1e-6, atol=1e-5)
        np.testing.assert_allclose(lab.U[:, 2], pig[:, 2], rtol=1e-6, atol=1e-5)
        assert np.isnan(lab.U[:, 3:]).all()
        np.testing.assert_array_equal(lab.time, trial.time)
        assert lab.valid_frames == F
        assert lab.label == f"lab model (Vicon Plug-in Gait {lab.source}), not a bone reference"
        assert lab.mapping == MAPPING_TEXT and "EF = -X" in lab.mapping
    # The trial's side by default.
    assert lab_knee_angles(trial).source == "RKneeAngles"


def test_pycgm2_suffix_and_the_choice_among_several(tmp_path):
    a = _pig(np.full(F, 30.0), np.zeros(F), np.zeros(F))
    only = _trial(tmp_path, {"RKneeAngles_cgm2_4": a})
    lab = lab_knee_angles(only, "right")
    assert lab.source == "RKneeAngles_cgm2_4" and lab.model == "pyCGM2 cgm2_4"
    np.testing.assert_allclose(lab.U[:, 0], -30.0)
    assert lab_knee_angles(only, "left") is None
    both = _trial(tmp_path, {"RKneeAngles_cgm1": a, "RKneeAngles": 2 * a}, name="b.c3d")
    lab = lab_knee_angles(both, "right")
    assert lab.source == "RKneeAngles" and "also found: RKneeAngles_cgm1" in lab.mapping
    np.testing.assert_allclose(lab.U[:, 0], -60.0)


def test_marker_sets_name_the_model(tmp_path):
    trial = _trial(tmp_path, {"RKneeAngles": _pig(np.ones(F), np.ones(F), np.ones(F))})
    trial.provenance.settings["c3d_marker_sets"] = ["pyCGM2-LowerLimb_CGM24_Medial"]
    assert lab_knee_angles(trial).label == ("lab model (pyCGM2-LowerLimb_CGM24_Medial "
                                            "RKneeAngles), not a bone reference")


def test_none_without_angles_or_with_only_gaps(tmp_path):
    nan = np.full((F, 3), np.nan)
    assert lab_knee_angles(_trial(tmp_path, {"RHipAngles": np.zeros((F, 3))})) is None
    assert lab_knee_angles(_trial(tmp_path, {"RKneeAngles": nan}, name="n.c3d")) is None
    with pytest.raises(TrialError, match="knee side must be 'right' or 'left', got 'up'"):
        lab_knee_angles(_trial(tmp_path, {"RKneeAngles": nan}, name="m.c3d"), "up")


def test_cropped_trial_gets_the_angles_of_its_own_frames(tmp_path):
    pig = _pig(np.arange(F, dtype=float), np.zeros(F), np.zeros(F))
    trial = crop_frames(_trial(tmp_path, {"RKneeAngles": pig}), 5, 24)
    assert trial.n_frames == 20 and len(trial.outputs_time) == F
    lab = lab_knee_angles(trial, "right")
    np.testing.assert_allclose(lab.U[:, 0], -np.arange(5, 25), atol=1e-9)
    np.testing.assert_array_equal(lab.time, trial.time)


def test_walk_gives_a_gait_flexion_curve(shared_data):
    """kineticstoolkit's walk.c3d (Nexus, pyCGM2 CGM 2.1): in swing the knee flexes
    50-75 deg (extension negative in KneeMKO's convention)."""
    trial = c3d_to_trial(read_c3d(shared_data / "c3d" / "kineticstoolkit" / "walk.c3d"))
    for side, word in (("right", "Right"), ("left", "Left")):
        lab = lab_knee_angles(trial, side)
        assert lab.source == ("RKneeAngles" if side == "right" else "LKneeAngles")
        assert lab.valid_frames == trial.n_frames
        assert "not a bone reference" in lab.label
        ef = lab.U[:, 0]
        assert (ef < 0).all()  # flexed all through walking: EF is negative
        off = [t for e, t in trial.events if e == f"{word} Foot Off"]
        strike = [t for e, t in trial.events if e == f"{word} Foot Strike"]
        swing = np.zeros(trial.n_frames, dtype=bool)
        for t_off in off:  # each foot off to the next foot strike
            after = [t for t in strike if t > t_off]
            swing |= (trial.time >= t_off) & (trial.time <= (after[0] if after else np.inf))
        peak = -ef[swing].min()
        assert 50.0 <= peak <= 75.0, (side, peak)
        assert peak == -ef.min()  # the largest flexion is in swing
        assert -ef[~swing].min() < peak - 10  # stance flexes far less
        # Adduction and rotation: a few degrees, not flexion-sized.
        assert np.abs(lab.U[:, 1]).max() < 20 and np.abs(lab.U[:, 2]).max() < 30
