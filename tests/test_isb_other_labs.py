"""ISB STA files of labs and tasks nobody here has tried (issue 10).

The shared samples come from three labs and four tasks. These files are written here
in the ISB format from synthetic trials with a known truth, in layouts the shared ones
do not have: a left knee, sit-to-stand to 95 deg of flexion, hopping, the thigh origin
at the hip and the shank origin at the ankle, six or three markers on a segment,
landmarks or none, other wordings of the rate. Every model must solve every frame
(the parallel mechanisms included: issue 10's calibration), and with no artefact the
knee centre and the kinematics must come out as the truth says.
"""

import numpy as np
import pytest
import scipy.io

from solver.study.run import prepare, run_study
from solver.study.study_file import ALL_MODELS, Study
from solver.synthetic.generator import generate_trial

LABS = {
    # name: (task, side, rate text, thigh origin offset, shank origin offset (m, bone frame),
    #        landmarks, markers dropped, STA scale)
    "HIPORIGIN_sitToStand": ("sit_to_stand", "left", "sampling rate: 100 Hz (markers and "
                             "bone poses)", [0.0, 0.38, 0.0], [0.0, -0.39, 0.0], True, (), 1.0),
    "ANKLE_hopping": ("hopping", "right", "data captured at 100 frames per second",
                      [0.0, 0.0, 0.0], [0.0, -0.40, 0.0], False, ("TH4", "LE", "MM"), 1.0),
    "NOSTA_stepUp": ("step_up", "right", "Fs=100", [0.01, 0.02, 0.0], [0.0, -0.02, 0.01],
                     True, (), 0.0),
}


def _isb_file(tmp_path, name, task, side, rate, off_t, off_s, landmarks, dropped, sta):
    gt = generate_trial(task=task, seed=7, side=side, sta_scale=sta,
                        noise_mm=0.0 if sta == 0 else 0.5,
                        reference_error=(0.0, 0.0) if sta == 0 else (0.5, 0.6))
    tr, ref = gt.trial, gt.trial.reference
    S = "L" if side == "left" else "R"
    trial = {}
    for seg, off in (("thigh", np.array(off_t)), ("shank", np.array(off_s))):
        R, t = ref.rotation[seg], ref.origin[seg] + np.einsum("fij,j->fi", ref.rotation[seg],
                                                               off)
        node = {"warning": "none", "gRa": R.reshape(-1, 9), "gta": t * 1000.0, "mrk": {}}
        labels = [lab for lab in tr.labels if tr.segment_of[lab] == seg and lab not in dropped]
        for k, lab in enumerate(labels):
            m = tr.markers[:, tr.labels.index(lab)]
            node["mrk"][f"M{k + 1:02d}"] = np.einsum("fji,fj->fi", R, m - t) * 1000.0
        if landmarks:
            # Landmarks in the bone frame: the true (artefact-free) local positions.
            Rt, tt = gt.true_poses.rotation[seg], gt.true_poses.origin[seg] + np.einsum(
                "fij,j->fi", gt.true_poses.rotation[seg], off)
            node["ALs"] = {}
            for lab, al in ((("LE", "LE"), ("ME", "ME")) if seg == "thigh" else
                            (("LM", "LM"), ("MM", "MM"))):
                j = tr.labels.index(lab)
                loc = np.einsum("fji,fj->fi", Rt, tr.markers[:, j] - tt) - gt.sta[:, j]
                node["ALs"][al] = np.nanmean(loc, axis=0) * 1000.0
        trial[f"{S}_{seg}"] = node
    content = {"info": {"Motor_task_description": task, "Reference_data_source": "synthetic",
                        "sampling_frequency": rate, "Contact_person": "nobody"},
               "subj01": {"trial01": trial}}
    path = tmp_path / f"dataSample_{name}.mat"
    scipy.io.savemat(path, {f"dataSample_{name}": content})
    return path, gt


@pytest.fixture(scope="module", params=sorted(LABS))
def lab_run(request, tmp_path_factory):
    name = request.param
    path, gt = _isb_file(tmp_path_factory.mktemp(name), name, *LABS[name])
    study = Study.for_trial(str(path))
    p = prepare(study)
    return name, gt, p, run_study(study, prepared=p)


def test_every_model_solves_every_frame(lab_run):
    name, gt, p, r = lab_run
    assert p.trial.side == LABS[name][1] and p.trial.rate == pytest.approx(100.0)
    assert set(r.runs) == set(ALL_MODELS)
    for code, run in r.runs.items():
        assert run.result.converged.all(), (code, run.result.summary())
    # every model scored on every frame: nothing left out of the common basis
    assert r.basis["n_common"] == len(p.time_compare)
    assert r.method["knee_centre"]["used"] == ("anatomical" if LABS[name][5] else "functional")


def test_the_parallel_mechanism_spans_the_tasks_flexion(lab_run):
    name, gt, p, r = lab_run
    lo, hi = r.method["parallel"]["flexion_range"]
    U_ref = p.U_reference[np.all(np.isfinite(p.U_reference), axis=1)]
    assert lo <= U_ref[:, 0].min() and hi >= U_ref[:, 0].max()


def test_without_artefact_the_free_models_recover_the_reference(lab_run):
    name, gt, p, r = lab_run
    if LABS[name][7] != 0.0:
        pytest.skip("the trial has soft tissue artefact")
    # No artefact, no noise, no reference error: model None is the reference exactly.
    np.testing.assert_allclose(r.runs["none"].U, p.U_reference, atol=1e-6)
    # The elastic model with U0 at the calibration pose moves off it only where the
    # secondary DoFs leave U0; the coupling curves pass through the calibration pose.
    assert abs(r.runs["coupling"].agreement["EF"].bias) < 0.5
