"""The artefact's parts (issue 15): the thigh/shank split, the modes (translation,
rotation, deformation) and the drivers (hip angles, knee flexion) of the synthetic
generator's STA, each shown alone; the defaults are today's trials, bitwise."""

import hashlib

import numpy as np
import pytest

from solver.study.study_file import Study
from solver.synthetic.demo import (
    DEMO_SETTINGS,
    make_demo,
    marker_format,
    recorded_settings,
    study_name,
)
from solver.synthetic.generator import _global_markers, generate_trial
from solver.synthetic.sta import STA_MODES, modal_parts, split_factors

QUIET = dict(noise_mm=0.0, n_cycles=1, rate=60.0)

#: sha256 of markers + STA + static markers of trials made before the parts existed
#: (the code of commit 050634b): the defaults must reproduce them bitwise.
BEFORE = {
    (): "9e0a087198811627bfc422e17ff6dcb803d7e183157e1b2ca53aa95988c3b0c4",
    (("marker_set", "clusters"),):
        "a42987f4bf50a1187c5be67dd97cabd609ab8c8601d32d48aef1aad0fe2719d7",
    (("task", "walking"), ("seed", 5), ("side", "left")):
        "2e952e34c9631ae5fa09c229b602a0cc3248fc132e3e3499e9d9497b4eb63b48",
    (("sta_scale", 0.3), ("knee_model", "hinge")):
        "d17c5864dfc6b6837eb0e1d15ca300b30cfe2361451dc6a218a9fd1b6668a57b",
}


def _digest(gt):
    return hashlib.sha256(gt.trial.markers.tobytes() + gt.sta.tobytes()
                          + gt.static.markers.tobytes()).hexdigest()


def _layout(gt):
    labels = gt.trial.labels
    seg = np.array([gt.subject.local[k][0] for k in labels])
    local = np.array([gt.subject.local[k][1] for k in labels])
    return labels, seg, local


@pytest.mark.parametrize("kw", list(BEFORE))
def test_defaults_reproduce_the_trials_of_before_bitwise(kw):
    gt = generate_trial(**dict(kw))
    assert _digest(gt) == BEFORE[kw]
    # Said explicitly, the defaults are the same trial; lists or any order are the same.
    explicit = generate_trial(**dict(kw), sta_split=0.5, sta_modes=list(reversed(STA_MODES)),
                              sta_drivers=["knee", "hip"])
    assert _digest(explicit) == BEFORE[kw]
    # ... and record what they recorded before (the bundled demo's files stay the same).
    assert not {"sta_split", "sta_modes", "sta_drivers"} & set(gt.settings.to_dict())


@pytest.mark.parametrize("marker_set", ["r2016", "clusters"])
def test_translation_only_moves_each_segments_markers_by_one_vector(marker_set):
    gt = generate_trial(**QUIET, marker_set=marker_set, sta_modes=["translation"])
    labels, seg, _ = _layout(gt)
    clean = _global_markers(gt.kinematics, gt.x_true, gt.subject, labels)
    moved = gt.trial.markers - clean  # in the laboratory
    for s in (0, 1):
        d = moved[:, seg == s]
        np.testing.assert_allclose(d, np.broadcast_to(d[:, :1], d.shape), atol=1e-15)
        assert np.abs(d).max() > 1e-3  # it does move: millimetres
    # Sanity: with every mode the markers of a segment do not move as one.
    full = generate_trial(**QUIET, marker_set=marker_set)
    assert np.ptp(full.sta[:, seg == 0], axis=1).max() > 1e-4


def test_rotation_only_keeps_the_centroid_and_the_distances_to_first_order():
    gt = generate_trial(**QUIET, sta_modes=["rotation"])
    _, seg, local = _layout(gt)
    for s in (0, 1):
        idx = np.flatnonzero(seg == s)
        d = gt.sta[:, idx]  # bone frame (m)
        assert np.abs(d).max() > 1e-3
        np.testing.assert_allclose(d.mean(axis=1), 0.0, atol=1e-16)
        # A linearised rotation: each relative displacement is orthogonal to the
        # relative position, so |p_ij + d_ij|^2 = |p_ij|^2 + |d_ij|^2 (second order).
        dd = d[:, :, None] - d[:, None, :]
        pp = local[idx][:, None] - local[idx][None]
        np.testing.assert_allclose(np.einsum("fijk,ijk->fij", dd, pp), 0.0, atol=1e-18)
    # The rigid clusters' rotation is exact: distances kept exactly, centroid fixed.
    gt = generate_trial(**QUIET, marker_set="clusters", sta_modes=["rotation"])
    labels, seg, local = _layout(gt)
    for s in (0, 1):
        idx = np.flatnonzero(seg == s)
        moved = local[idx] + gt.sta[:, idx]
        before = np.linalg.norm(local[idx][:, None] - local[idx][None], axis=-1)
        after = np.linalg.norm(moved[:, :, None] - moved[:, None, :], axis=-1)
        np.testing.assert_allclose(after, np.broadcast_to(before, after.shape), atol=1e-15)
        np.testing.assert_allclose(moved.mean(axis=1) - local[idx].mean(axis=0), 0.0,
                                   atol=1e-15)
        assert np.abs(gt.sta[:, idx]).max() > 1e-3


@pytest.mark.parametrize("marker_set", ["r2016", "clusters"])
def test_knee_driven_only_is_zero_at_static_flexion(marker_set):
    gt = generate_trial(**QUIET, marker_set=marker_set, sta_drivers=["knee"])
    _, _, local = _layout(gt)
    drivers = np.concatenate([gt.hip_angles, gt.flexion[:, None]], axis=1)
    at_static = drivers.copy()
    at_static[:, 3] = 0.0  # knee flexion at its static value, hips as in the trial
    assert np.abs(gt.sta_model.displacement(drivers, local)).max() > 1e-3
    assert np.array_equal(gt.sta_model.displacement(at_static, local),
                          np.zeros_like(gt.sta))
    # Both drivers on: the hip angles alone move the markers.
    full = generate_trial(**QUIET, marker_set=marker_set)
    assert np.abs(full.sta_model.displacement(at_static, local)).max() > 1e-3


def test_knee_driven_only_is_linear_in_knee_flexion():
    gt = generate_trial(**QUIET, sta_drivers=["knee"])
    f = gt.flexion
    assert np.abs(f).min() > 1.0  # stair ascent never fully extends
    per_degree = gt.sta / f[:, None, None]
    np.testing.assert_allclose(per_degree, np.broadcast_to(per_degree[:1], per_degree.shape),
                               rtol=0, atol=1e-18)
    hip = generate_trial(**QUIET, sta_drivers=["hip"])
    full = generate_trial(**QUIET)
    np.testing.assert_allclose(hip.sta + gt.sta, full.sta, atol=1e-17)


def test_thigh_share_zero_leaves_the_thigh_markers_without_sta_exactly():
    gt = generate_trial(**QUIET, sta_split=0.0)
    full = generate_trial(**QUIET)
    labels, seg, _ = _layout(gt)
    thigh = [k for k, s in zip(labels, seg) if s == 0]
    clean = _global_markers(gt.kinematics, gt.x_true, gt.subject, thigh)
    assert np.array_equal(gt.trial.markers[:, seg == 0], clean)
    # The shank keeps its whole artefact; share 1 is the opposite.
    assert np.array_equal(gt.sta[:, seg == 1], full.sta[:, seg == 1])
    assert np.abs(gt.sta[:, seg == 1]).max() > 1e-3
    one = generate_trial(**QUIET, sta_split=1.0)
    assert np.array_equal(one.sta[:, seg == 0], full.sta[:, seg == 0])
    assert not one.sta[:, seg == 1].any()
    quarter = generate_trial(**QUIET, sta_split=0.25)
    np.testing.assert_allclose(quarter.sta[:, seg == 0], 0.5 * full.sta[:, seg == 0],
                               atol=1e-18)
    assert split_factors(0.25) == (0.5, 1.0) and split_factors(0.5) == (1.0, 1.0)


def test_the_three_modes_add_up_to_the_artefact():
    full = generate_trial(**QUIET)
    parts = [generate_trial(**QUIET, sta_modes=[m]).sta for m in STA_MODES]
    np.testing.assert_allclose(sum(parts), full.sta, atol=1e-16)
    assert all(np.abs(p).max() > 1e-3 for p in parts)
    none = generate_trial(**QUIET, sta_modes=[])
    assert not none.sta.any()
    _, seg, local = _layout(full)
    t, r, d = modal_parts(full.sta_model.coefficients, local, seg)
    np.testing.assert_allclose(t + r + d, full.sta_model.coefficients, atol=1e-20)


@pytest.mark.parametrize("kw, field", [
    (dict(sta_split=1.5), "sta_split"), (dict(sta_split="half"), "sta_split"),
    (dict(sta_modes=["twist"]), "sta_modes"), (dict(sta_modes="translation"), "sta_modes"),
    (dict(sta_modes=["rotation", "rotation"]), "sta_modes"),
    (dict(sta_drivers=["ankle"]), "sta_drivers"), (dict(sta_drivers=None), "sta_drivers"),
])
def test_bad_parts_are_refused_naming_the_field(kw, field):
    with pytest.raises(ValueError, match=rf"synthetic trial: {field}: expected"):
        generate_trial(**kw)


def test_make_demo_records_and_names_the_parts(tmp_path):
    parts = dict(sta_split=0.0, sta_drivers=["knee"], sta_modes=["translation", "rotation"])
    paths = make_demo(tmp_path / "s", truth=True, **QUIET, **parts)
    study = Study.load(paths["study.json"])
    name = study.settings["name"]
    assert "STA 1.0 (thigh share 0.00; translation + rotation; knee-driven)" in name
    assert name == study_name({**QUIET, **parts})
    got = recorded_settings(study)
    assert got == {**DEMO_SETTINGS, **QUIET, "sta_split": 0.0, "sta_drivers": ("knee",),
                   "sta_modes": ("translation", "rotation")}
    # The record regenerates the same trial.
    gt = generate_trial(**got)
    assert np.array_equal(gt.sta, generate_trial(**{**DEMO_SETTINGS, **QUIET, **parts}).sta)
    readme = (tmp_path / "s" / "README.md").read_text(encoding="utf-8")
    assert "| sta_split | 0.0 |" in readme and "Only part of it is kept" in readme
    # A full artefact keeps today's name; nothing recorded in the bundled demo.
    assert "(" not in study_name(QUIET).split("STA")[1].split(",")[0]
    from solver.resources import resource_path

    assert recorded_settings(Study.load(resource_path("demo", "study.json"))) is None


def test_recorded_settings_need_a_truth(tmp_path):
    paths = make_demo(tmp_path / "s", **QUIET)  # no truth: a demo-like study
    assert recorded_settings(Study.load(paths["study.json"])) is None
    paths = make_demo(tmp_path / "t", truth=True, **QUIET)
    study = Study.load(paths["study.json"])
    (tmp_path / "t" / "truth_poses.csv").write_text("time_s,segment\n")  # no comment
    assert recorded_settings(study)["seed"] == DEMO_SETTINGS["seed"]  # from the reference


def test_no_artefact_part_is_written_at_full_precision():
    assert marker_format({"noise_mm": 0.0, "sta_modes": []}) == "trc"
    assert marker_format({"noise_mm": 0.0, "sta_drivers": ()}) == "trc"
    assert marker_format({"noise_mm": 0.0, "sta_split": 0.0}) == "c3d"
    assert marker_format({"noise_mm": 0.5, "sta_modes": []}) == "c3d"
