"""The realistic synthetic trial generator and the bundled demo study.

- determinism (seeded), task flexion ranges against the literature, hip and secondary
  knee motion of realistic size;
- soft tissue artefact amplitudes per marker (thigh larger near the knee), rigid
  clusters, scaling;
- reference error statistics and rate;
- exact recovery of the truth by static calibration + MKO with STA and noise off;
- the demo study: files that load back, size, MKO on it, and the bundled copy is
  what ``make_demo`` writes.
"""

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from solver.joint_models import make_model
from solver.resources import resource_path
from solver.solve import solve
from solver.synthetic import (
    TASKS,
    U_from_bone_frames,
    demo_main,
    generate_trial,
    make_demo,
    make_trial,
)
from solver.synthetic.demo import DEMO_FILES, DEMO_SETTINGS
from solver.synthetic.generator import MARKER_SETS, true_marker_locals
from solver.trials.marker_sets import MarkerSet, build_model_from_static, segments_from_landmarks
from solver.trials.trial import interpolate_to

EXACT = dict(sta_scale=0.0, noise_mm=0.0, reference_error=(0.0, 0.0))
THIGH_R2016 = ("TH1", "TH2", "TH3", "TH4", "LE", "ME")
SHANK_R2016 = ("FH", "TT", "LM", "MM")


def _mko(trial, marker_set, code):
    """Static calibration (R2016 route) then MKO with one knee model."""
    model, x_cal, _ = build_model_from_static(trial, marker_set)
    joint = make_model(code).calibrate(model.kinematics, x_cal)
    idx = [trial.labels.index(lab) for lab in model.marker_names]
    return model, solve(model, joint, trial.markers[:, idx])


# ------------------------------------------------------------------ determinism
def test_same_seed_gives_identical_arrays_and_different_seeds_differ():
    a = generate_trial("walking", seed=3, rate=60.0, reference_rate=30.0)
    b = generate_trial("walking", seed=3, rate=60.0, reference_rate=30.0)
    c = generate_trial("walking", seed=4, rate=60.0, reference_rate=30.0)
    for get in (lambda g: g.trial.markers, lambda g: g.static.markers, lambda g: g.U_true,
                lambda g: g.x_true, lambda g: g.sta,
                lambda g: g.trial.reference.rotation["shank"],
                lambda g: g.trial.reference.origin["thigh"]):
        np.testing.assert_array_equal(get(a), get(b))
        assert not np.array_equal(get(a), get(c))
    assert a.settings == b.settings and a.settings.seed == 3


def test_options_draw_from_separate_streams():
    # Turning noise off leaves the anatomy, the knee motion and the artefact as they were.
    a = generate_trial(seed=7, noise_mm=0.5)
    b = generate_trial(seed=7, noise_mm=0.0)
    np.testing.assert_array_equal(a.U_true, b.U_true)
    np.testing.assert_array_equal(a.sta, b.sta)
    noise = (a.trial.markers - b.trial.markers) * 1000
    assert noise.std() == pytest.approx(0.5, rel=0.1)


def test_unknown_options_are_refused():
    with pytest.raises(ValueError, match="unknown task"):
        generate_trial("skiing")
    with pytest.raises(ValueError, match="marker set"):
        generate_trial(marker_set="pelvis")
    with pytest.raises(ValueError, match="knee model"):
        generate_trial(knee_model="ball")


# ----------------------------------------------------------------- task motion
@pytest.mark.parametrize("task", sorted(TASKS))
def test_flexion_and_hip_ranges_follow_the_literature(task):
    gt = generate_trial(task, n_cycles=2, rate=100.0, noise_mm=0.0)
    lo, hi = TASKS[task].literature_flexion
    f = gt.flexion
    assert lo - 5.0 <= f.min() <= lo + 15.0
    assert hi - 10.0 <= f.max() <= hi + 5.0
    np.testing.assert_allclose(gt.U_true[:, 0], -f, atol=1e-9)  # extension positive
    hip = gt.hip_angles
    assert -20.0 <= hip[:, 0].min() and hip[:, 0].max() <= 110.0
    assert np.ptp(hip[:, 0]) > 20.0  # hip flexion/extension moves a lot
    for k in (1, 2):  # ab/adduction and rotation: a few degrees to about 15
        assert 2.0 < np.ptp(hip[:, k]) < 30.0
        assert np.abs(hip[:, k]).max() < 20.0
    # Secondary knee DoFs: a few degrees and millimetres, all moving.
    U = gt.U_true
    assert np.abs(U[:, 1]).max() < 6.0 and np.abs(U[:, 2]).max() < 20.0
    assert np.abs(U[:, 3:]).max() < 10.0
    assert np.all(np.ptp(U[:, 1:], axis=0) > 0.5)
    # The trial lasts the cycles asked for, and events fall inside it.
    assert gt.trial.time[-1] == pytest.approx(2 * TASKS[task].cycle_s)
    assert all(0.0 <= t <= gt.trial.time[-1] for _, t in gt.trial.events)


def test_realistic_knee_follows_walker_coupling_with_small_variation():
    from solver.joint_models.coupling import coupled_secondary

    gt = generate_trial("stair_ascent", n_cycles=3)
    walker = coupled_secondary(gt.U_true[:, 0])
    # Internal rotation grows with flexion as in Walker's curve (gains 0.7-1.0).
    r = np.corrcoef(gt.U_true[:, 2], walker[:, 1])[0, 1]
    assert r > 0.9
    exact = generate_trial("stair_ascent", n_cycles=3, knee_model="coupling")
    np.testing.assert_allclose(exact.U_true[:, 1:], coupled_secondary(exact.U_true[:, 0]),
                               atol=1e-9)


def test_trial_fields_and_provenance():
    gt = generate_trial(rate=60.0, reference_rate=30.0)
    tr = gt.trial
    assert tr.labels == THIGH_R2016 + SHANK_R2016
    assert all(tr.segment_of[k] == "thigh" for k in THIGH_R2016)
    assert all(tr.segment_of[k] == "shank" for k in SHANK_R2016)
    assert tr.provenance.format == "synthetic"
    assert any('"seed": 0' in c for c in tr.provenance.conditioning)
    assert tr.static is gt.static and gt.static.labels == tr.labels
    assert np.ptp(gt.static.markers, axis=0).max() < 0.005  # standing still (noise only)
    np.testing.assert_allclose(gt.kinematics.U(gt.x_static), 0.0, atol=1e-9)
    assert tr.events[0] == ("Right Foot Strike", 0.0)
    cl = generate_trial(marker_set="clusters", side="left")
    assert "L_KNEE_LAT" in cl.static.labels and "L_KNEE_LAT" not in cl.trial.labels
    assert set(cl.trial.segment_of.values()) == {"thigh", "shank"}


# ------------------------------------------------------------------------ STA
@pytest.mark.parametrize("task,seed", [("stair_ascent", 0), ("walking", 1), ("running", 2),
                                       ("sit_to_stand", 3), ("hopping", 4)])
def test_sta_peaks_per_marker(task, seed):
    gt = generate_trial(task, seed=seed)
    peak = gt.sta_peak_mm()
    for k in THIGH_R2016:
        assert 20.0 <= peak[k] <= 32.0, (k, peak[k])
    for k in SHANK_R2016:
        assert 8.0 <= peak[k] <= 17.0, (k, peak[k])
    # Thigh markers near the knee move most.
    assert min(peak["LE"], peak["ME"]) > max(peak[k] for k in ("TH1", "TH2"))
    assert np.mean([peak["LE"], peak["ME"]]) > np.mean([peak[f"TH{i}"] for i in range(1, 5)])


def test_sta_is_what_moves_the_markers_and_scales():
    a = generate_trial(seed=5, noise_mm=0.0)
    none = generate_trial(seed=5, noise_mm=0.0, sta_scale=0.0)
    half = generate_trial(seed=5, noise_mm=0.0, sta_scale=0.5)
    assert np.all(none.sta == 0.0)
    np.testing.assert_allclose(half.sta, 0.5 * a.sta, atol=1e-15)
    # Displacements are in the bone frames: their norms show up unchanged in the lab.
    moved = np.linalg.norm(a.trial.markers - none.trial.markers, axis=2)
    np.testing.assert_allclose(moved, np.linalg.norm(a.sta, axis=2), atol=1e-12)
    # The static trial has no artefact.
    np.testing.assert_array_equal(a.static.markers, none.static.markers)


def test_rigid_clusters_keep_their_shape():
    gt = generate_trial(marker_set="clusters", noise_mm=0.0)
    m = gt.trial.markers
    for seg in ("thigh", "shank"):
        idx = [gt.trial.labels.index(k) for k in gt.trial.segment_markers(seg)]
        d = np.linalg.norm(m[:, idx, None] - m[:, None, idx], axis=-1)
        np.testing.assert_allclose(d, np.broadcast_to(d[0], d.shape), atol=1e-12)
    peak = gt.sta_peak_mm()
    assert 15.0 < np.mean([peak[k] for k in gt.trial.segment_markers("thigh")]) < 35.0
    assert 6.0 < np.mean([peak[k] for k in gt.trial.segment_markers("shank")]) < 18.0


# ------------------------------------------------------------------ reference
def test_reference_error_statistics_and_rate():
    gt = generate_trial("stair_ascent", n_cycles=15, rate=60.0, reference_rate=30.0)
    ref, true = gt.trial.reference, gt.reference_true
    assert ref.rate == pytest.approx(30.0)
    assert gt.trial.rate == pytest.approx(60.0)
    assert ref.n_frames == int(np.floor(gt.trial.time[-1] * 30.0 + 1e-9)) + 1
    np.testing.assert_array_equal(ref.time, true.time)
    for seg in ("thigh", "shank"):
        e = (ref.origin[seg] - true.origin[seg]) * 1000.0
        assert np.all(np.abs(e.std(axis=0) - 0.5) < 0.05)
        assert np.all(np.abs(e.mean(axis=0)) < 0.08)  # 4 standard errors
        dR = np.swapaxes(true.rotation[seg], 1, 2) @ ref.rotation[seg]
        rv = np.rad2deg(np.stack([dR[:, 2, 1] - dR[:, 1, 2], dR[:, 0, 2] - dR[:, 2, 0],
                                  dR[:, 1, 0] - dR[:, 0, 1]], axis=1) / 2.0)
        assert np.all(np.abs(rv.std(axis=0) - 0.6) < 0.06)
        np.testing.assert_allclose(ref.rotation[seg] @ np.swapaxes(ref.rotation[seg], 1, 2),
                                   np.broadcast_to(np.eye(3), dR.shape), atol=1e-12)
    # Reference kinematics then differ from the truth by about a degree and a millimetre.
    rms = np.sqrt(np.mean((gt.reference_U() - gt.U_reference_true) ** 2, axis=0))
    assert np.all(rms[:3] < 1.5) and np.all(rms[3:] < 1.5) and np.all(rms > 0.3)


def test_reference_defaults_to_marker_rate_and_is_exact_without_error():
    gt = generate_trial(rate=50.0, **EXACT)
    np.testing.assert_allclose(gt.trial.reference.time, gt.trial.time, atol=1e-12)
    np.testing.assert_allclose(gt.reference_U(), gt.U_true, atol=1e-9)
    np.testing.assert_allclose(gt.U_reference_true, gt.U_true, atol=1e-9)


# ------------------------------------------------------------- exact recovery
@pytest.mark.parametrize("code,marker_set,side", [
    ("none", "r2016", "right"), ("spherical", "r2016", "right"), ("none", "r2016", "left"),
    ("spherical", "clusters", "left"), ("hinge", "r2016", "right"),
    ("coupling", "clusters", "right"), ("parallel", "r2016", "right")])
def test_mko_recovers_the_truth_without_sta_and_noise(code, marker_set, side):
    gt = generate_trial("stair_ascent", seed=11, rate=60.0, side=side, marker_set=marker_set,
                        knee_model=code, **EXACT)
    ms = MarkerSet.preset(MARKER_SETS[marker_set])
    # The landmark-built segments of the static trial are the generator's segments.
    x, _ = segments_from_landmarks(gt.static, ms)
    np.testing.assert_allclose(x, np.broadcast_to(gt.x_static, x.shape), atol=1e-12)
    model, res = _mko(gt.trial, ms, code)
    np.testing.assert_allclose(model.marker_local, true_marker_locals(gt, model.marker_names),
                               atol=1e-12)
    assert res.converged.all()
    np.testing.assert_allclose(res.U, gt.U_true, atol=1e-6)
    np.testing.assert_allclose(res.x, gt.x_true, atol=1e-9)
    if code in ("spherical", "hinge"):
        np.testing.assert_array_equal(gt.U_true[:, 3:], 0.0)
    if code == "none":
        assert np.all(np.ptp(gt.U_true[:, 3:], axis=0) > 0.5)  # displacements really move


def test_mko_error_is_of_the_order_of_the_artefact():
    gt = generate_trial("stair_ascent", seed=2, rate=60.0, noise_mm=0.5)
    ms = MarkerSet.preset("r2016_10_markers")
    _, res = _mko(gt.trial, ms, "none")
    assert res.converged.all()
    err = np.sqrt(np.mean((res.U - gt.U_true) ** 2, axis=0))
    assert 3.0 < err[3:].max() < 40.0  # mm: thigh STA peaks 25-30 mm, shank 10-15 mm
    assert 0.5 < err[:3].max() < 15.0  # deg
    _, clean = _mko(replace(gt.trial, markers=generate_trial(
        "stair_ascent", seed=2, rate=60.0, noise_mm=0.5, sta_scale=0.0).trial.markers), ms,
        "none")
    assert np.sqrt(np.mean((clean.U - gt.U_true) ** 2, axis=0))[3:].max() < 0.2 * err[3:].max()


def test_make_trial_still_works():
    tr = make_trial("spherical", 20, seed=1)
    assert tr.markers.shape == (20, 10, 3)


# ------------------------------------------------------------------------ demo
def _load_demo(folder):
    from solver.trials.c3d import c3d_to_trial, read_c3d
    from solver.trials.poses_csv import read_poses_csv

    folder = Path(folder)
    static = c3d_to_trial(read_c3d(folder / "static.c3d"), side="right")
    dynamic = c3d_to_trial(read_c3d(folder / "dynamic.c3d"), side="right")
    return (replace(dynamic, static=static), read_poses_csv(folder / "reference_poses.csv"),
            MarkerSet.load(folder / "markerset.json"))


@pytest.fixture(scope="module")
def demo_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("demo")
    make_demo(out)
    return out


def test_demo_files_load_back(demo_dir):
    from solver.trials.c3d import read_c3d

    sizes = {n: (demo_dir / n).stat().st_size for n in DEMO_FILES}
    assert sum(sizes.values()) < 2 * 1024 * 1024
    gt = generate_trial(**DEMO_SETTINGS)
    dyn = read_c3d(demo_dir / "dynamic.c3d")
    assert dyn.labels == gt.trial.labels and dyn.rate == pytest.approx(60.0)
    np.testing.assert_allclose(dyn.points, gt.trial.markers, atol=1e-6)  # float32 in mm
    np.testing.assert_allclose(dyn.time, gt.trial.time, atol=1e-9)
    assert [e[0] for e in dyn.events] == [e[0] for e in gt.trial.events]
    np.testing.assert_allclose([e[1] for e in dyn.events], [e[1] for e in gt.trial.events],
                               atol=1e-6)
    st = read_c3d(demo_dir / "static.c3d")
    np.testing.assert_allclose(st.points, gt.static.markers, atol=1e-6)
    trial, ref, ms = _load_demo(demo_dir)
    assert ref.rate == pytest.approx(30.0)
    np.testing.assert_allclose(ref.time, gt.trial.reference.time, atol=1e-12)
    for seg in ("thigh", "shank"):
        np.testing.assert_allclose(ref.rotation[seg], gt.trial.reference.rotation[seg],
                                   atol=1e-12)
        np.testing.assert_allclose(ref.origin[seg], gt.trial.reference.origin[seg],
                                   atol=1e-12)
    assert ms.to_dict() == MarkerSet.preset("r2016_10_markers").to_dict()
    text = (demo_dir / "README.md").read_text(encoding="utf-8")
    assert "synthetic" in text.lower() and "| seed | 2016 |" in text


def test_mko_runs_on_the_demo_study(demo_dir):
    trial, ref, ms = _load_demo(demo_dir)
    U_ref = U_from_bone_frames(ref.rotation["thigh"], ref.origin["thigh"],
                               ref.rotation["shank"], ref.origin["shank"], trial.side)
    errors = {}
    for code in ("none", "spherical"):
        _, res = _mko(trial, ms, code)
        assert res.converged.all(), res.summary()
        e = interpolate_to(trial.time, res.U, ref.time) - U_ref
        errors[code] = np.sqrt(np.nanmean(e**2, axis=0))
    # Model none: errors of the order of the artefact (tens of mm at most, a few degrees).
    assert 3.0 < errors["none"][3:].max() < 40.0
    assert 0.5 < errors["none"][:3].max() < 15.0
    # A spherical knee removes most of the displacement error.
    assert errors["spherical"][3:].max() < errors["none"][3:].max()


def test_bundled_demo_is_what_make_demo_writes(demo_dir):
    bundled = Path(resource_path("demo"))
    assert (bundled / "__init__.py").is_file()
    for name in DEMO_FILES:
        assert (bundled / name).read_bytes() == (demo_dir / name).read_bytes(), name


def test_demo_main_prints_and_reports_failure(tmp_path, capsys):
    assert demo_main(tmp_path / "out") == 0
    out = capsys.readouterr().out
    assert all(name in out for name in DEMO_FILES) and "synthetic" in out.lower()
    blocker = tmp_path / "file"
    blocker.write_text("not a folder")
    assert demo_main(blocker / "sub") == 1
    assert "cannot write" in capsys.readouterr().err
