"""The knee centre of a model built from reference poses (METHOD Section 10, revised).

"anatomical" (mid-epicondyles, alias "epicondyles") where the file has LE and ME,
"functional" (fitted to the reference motion) otherwise, "auto" choosing between them
and saying so. Synthetic trials are built here; the ISB files come from ../shared/data.
"""

import numpy as np
import pytest

from solver.joint_models import make_model
from solver.solve import solve
from solver.trials.isb_sta import load_isb_sta
from solver.trials.reference_model import (
    KNEE_CENTRE_METHODS,
    build_from_reference,
    resolve_knee_centre,
)
from solver.trials.trial import Provenance, ReferencePoses, Trial, TrialError

#: The knee's true centre of rotation in the thigh and shank bone frames (m), and
#: epicondyles placed so that their midpoint is 12 mm away from it.
CENTRE_T, CENTRE_S = np.array([0.004, -0.010, 0.002]), np.array([0.006, 0.390, -0.003])
LE, ME = np.array([0.010, -0.002, 0.045]), np.array([0.006, -0.008, -0.040])


def _rot(axis, angle):
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    K = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + np.sin(angle) * K + (1 - np.cos(angle)) * K @ K


def _trial(landmarks=True, F=60):
    """Rigid markers on two bones turning about a fixed point (a spherical knee)."""
    rng = np.random.default_rng(11)
    a = np.linspace(0.0, 1.6, F)
    Rt = np.stack([_rot(rng.normal(size=3), 0.2) for _ in range(F)])
    rel = np.stack([_rot([0, 0, 1], -x) @ _rot([1, 0, 0], 0.15 * np.sin(x))
                    @ _rot([0, 1, 0], 0.2 * x) for x in a])
    Rs = Rt @ rel
    tt = rng.normal(size=(F, 3)) * 0.1 + [0, 0.9, 0]
    ts = np.einsum("fij,j->fi", Rt, CENTRE_T) + tt - np.einsum("fij,j->fi", Rs, CENTRE_S)
    local = {"thigh": [[0.06, 0.15, 0.04], [0.07, 0.25, -0.03], [0.02, 0.30, 0.06],
                       [-0.05, 0.20, 0.05]],
             "shank": [[0.05, 0.30, 0.04], [0.06, 0.20, -0.03], [0.03, 0.10, 0.05],
                       [-0.04, 0.25, 0.04]]}
    markers, labels, segment_of = [], [], {}
    for seg, R, t in (("thigh", Rt, tt), ("shank", Rs, ts)):
        for i, m in enumerate(local[seg]):
            markers.append(np.einsum("fij,j->fi", R, m) + t)
            labels.append(f"{seg}_M{i + 1}")
            segment_of[labels[-1]] = seg
    time = np.arange(F) / 50.0
    lms = {"LE": ("thigh", LE), "ME": ("thigh", ME)} if landmarks else {}
    return Trial(np.stack(markers, axis=1), labels, time, segment_of=segment_of,
                 reference=ReferencePoses(time.copy(), {"thigh": Rt, "shank": Rs},
                                          {"thigh": tt, "shank": ts}),
                 landmarks=lms, provenance=Provenance(file="synthetic.mat"))


def test_anatomical_centre_is_exactly_mid_epicondyles():
    trial = _trial()
    ref = trial.reference
    for requested in ("auto", "anatomical", "epicondyles"):
        rm = build_from_reference(trial, knee_centre=requested)
        assert rm.knee_centre_method == "anatomical"
        np.testing.assert_array_equal(rm.knee_centre_local["thigh"], 0.5 * (LE + ME))
        # The shank's knee point: that point's trial mean in the shank frame.
        g = np.einsum("fij,j->fi", ref.rotation["thigh"], 0.5 * (LE + ME)) + ref.origin["thigh"]
        in_s = np.einsum("fji,fj->fi", ref.rotation["shank"], g - ref.origin["shank"])
        np.testing.assert_allclose(rm.knee_centre_local["shank"], in_s.mean(axis=0),
                                   rtol=0, atol=1e-15)
        np.testing.assert_array_equal(rm.points["thigh"][1], 0.5 * (LE + ME))  # thigh D
        # Not the fixed point of the motion: that one is the functional fit, 12 mm away.
        np.testing.assert_allclose(rm.knee_fit.thigh, CENTRE_T, atol=1e-9)
        assert rm.knee_centre_residual_mm > 1.0 > rm.knee_fit.residual_mm
        assert any(n.startswith("knee centre: anatomical") for n in rm.notes)
        assert not any("because the file has no LE and ME" in n for n in rm.notes)


def test_default_falls_back_to_functional_with_a_note():
    trial = _trial(landmarks=False)
    rm = build_from_reference(trial)  # the default is "auto"
    assert rm.knee_centre_method == "functional"
    np.testing.assert_allclose(rm.knee_centre_local["thigh"], CENTRE_T, atol=1e-9)
    np.testing.assert_allclose(rm.knee_centre_local["shank"], CENTRE_S, atol=1e-9)
    assert rm.notes[0].startswith("knee centre: functional (fitted to the reference poses), "
                                  "because the file has no LE and ME thigh landmarks")
    assert resolve_knee_centre(trial) == ("functional", rm.notes[0])
    assert resolve_knee_centre(trial, "functional") == ("functional", None)
    assert resolve_knee_centre(_trial(), "auto") == ("anatomical", None)
    # An explicit request is not changed behind the user's back.
    rm_f = build_from_reference(_trial(), knee_centre="functional")
    assert rm_f.knee_centre_method == "functional"
    np.testing.assert_allclose(rm_f.knee_centre_local["thigh"], CENTRE_T, atol=1e-9)
    with pytest.raises(TrialError, match="LE and ME") as exc:
        build_from_reference(trial, knee_centre="anatomical")
    assert exc.value.field == "landmarks" and exc.value.file == "synthetic.mat"
    with pytest.raises(ValueError, match="knee_centre must be one of"):
        resolve_knee_centre(trial, "middle")
    assert {"auto", "anatomical", "functional", "epicondyles"} == set(KNEE_CENTRE_METHODS)


# ------------------------------------------------------------------ ISB trials
#: Which shared ISB files carry LE and ME (the NTU ones), hence the method "auto" picks.
AUTO_METHOD = {
    "dataSample_OTTAWA_walking.mat": "functional",
    "dataSample_OTTAWA_walking.xml": "functional",
    "dataSample_CSUOHIO_running.mat": "functional",
    "dataSample_NTU_stepUp.mat": "anatomical",
    "dataSample_NTU_walking.mat": "anatomical",
    "dataSample_NTU_kneeFlex.mat": "anatomical",
}


@pytest.mark.parametrize("name", sorted(AUTO_METHOD))
def test_isb_files_get_the_anatomical_centre_where_they_have_landmarks(shared_data, name):
    trial = load_isb_sta(shared_data / "isb_sta" / name)
    method, note = resolve_knee_centre(trial)
    assert method == AUTO_METHOD[name]
    assert (note is not None) == (method == "functional")


def test_spherical_ap_on_ntu_step_up_functional_vs_anatomical(shared_data):
    """Issue 10: the functional centre flatters displacements (AP RMSE 0.9 vs 11 mm)."""
    trial = load_isb_sta(shared_data / "isb_sta" / "dataSample_NTU_stepUp.mat")
    rmse = {}
    for kc in ("functional", "auto"):
        rm = build_from_reference(trial, knee_centre=kc)
        joint = make_model("spherical").calibrate(rm.model.kinematics, rm.x_calibration)
        d = solve(rm.model, joint, rm.markers).U - rm.U_reference
        rmse[rm.knee_centre_method] = np.sqrt(np.nanmean(d[:, 4] ** 2))
        # The shank point is the trial mean of the thigh's: the AP bias stays small.
        assert abs(np.nanmean(d[:, 4])) < 0.5
    assert rmse["functional"] == pytest.approx(0.9, abs=0.3)
    assert rmse["anatomical"] == pytest.approx(11.0, abs=1.0)


def test_a_functional_centre_outside_the_condyles_is_warned():
    from dataclasses import replace

    from solver.trials.reference_model import MAX_CENTRE_OFFSET_MM

    trial = _trial()  # epicondyles 12 mm from the true centre: no warning
    rm = build_from_reference(trial, knee_centre="functional")
    assert not any(n.startswith("warning: the functional knee centre") for n in rm.notes)
    far = 0.5 * (LE + ME) + np.array([0.0, 0.001 * (MAX_CENTRE_OFFSET_MM + 30.0), 0.0])
    moved = replace(trial, landmarks={"LE": ("thigh", LE + far - 0.5 * (LE + ME)),
                                      "ME": ("thigh", ME + far - 0.5 * (LE + ME))})
    rm = build_from_reference(moved, knee_centre="functional")
    w = [n for n in rm.notes if n.startswith("warning: the functional knee centre")]
    assert len(w) == 1 and "outside the condyles" in w[0]
    off = np.linalg.norm(CENTRE_T - far) * 1e3
    assert f"{off:.0f} mm" in w[0]
