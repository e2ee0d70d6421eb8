"""Schemas and bounds: study files and marker-set files are checked against a documented
schema (types, allowed values, ranges), every size is bounded, settings changed after
loading are checked before a run, and implausible results carry a warning."""

import json
import shutil
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from kneemko.cli import main
from solver.resources import resource_path
from solver.solve import SolverOptions, solve
from solver.stiffness import StiffnessMatrix, StiffnessMatrixError
from solver.study.plausibility import implausibility_notes
from solver.study.run import prepare, run_study
from solver.study.sensitivity import SensitivitySettings, sample_stiffness
from solver.study.study_file import SCHEMA, Study, default_settings
from solver.study.w_sweep import log_range
from solver.synthetic import generate_trial
from solver.synthetic.poses import make_trial
from solver.trials import TrialError
from solver.trials.load import load_trial
from solver.trials.marker_sets import MarkerSet, build_model_from_static

BASE = {"format": "kneemko-study", "trial": "walk.c3d"}


def _deep(levels):
    """A list nested ``levels`` deep, built without recursion."""
    v = []
    for _ in range(levels):
        v = [v]
    return v


def _demo_copy(folder, swap=False):
    """The bundled demo study copied to ``folder`` (optionally with thigh and shank swapped
    in its marker set); returns the study file's path."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    demo = Path(str(resource_path("demo")))
    for f in demo.iterdir():
        if f.suffix in (".c3d", ".csv", ".json"):
            shutil.copy(f, folder / f.name)
    if swap:
        ms = json.loads((demo / "markerset.json").read_text())
        t = ms["tracking"]
        t["thigh"], t["shank"] = t["shank"], t["thigh"]
        (folder / "markerset.json").write_text(json.dumps(ms))
    return folder / "study.json"


# ------------------------------------------------------------------ study file schema
BAD_STUDY = [
    # wrong JSON types (tracebacks or odd messages before)
    ({"models": "hinge"}, "models"),
    ({"models": 3}, "models"),
    ({"models": [["hinge"]]}, "models"),
    ({"elastic": []}, "elastic"),
    ({"elastic": {"w": "big"}}, "elastic.w"),
    ({"elastic": {"w": [1e-8]}}, "elastic.w"),
    ({"elastic": {"U0": {"a": 1}}}, "elastic.U0"),
    ({"elastic": {"U0": [[0.0]] * 6}}, "elastic.U0"),
    ({"conditioning": {"crop": "x"}}, "conditioning.crop"),
    ({"conditioning": {"crop": [10, 5]}}, "conditioning.crop"),
    ({"conditioning": {"between_events": [1, 2]}}, "conditioning.between_events"),
    ({"conditioning": {"fill_gaps": 2.5}}, "conditioning.fill_gaps"),
    ({"conditioning": {"lowpass_hz": -6.0}}, "conditioning.lowpass_hz"),
    ({"side": 5}, "side"),
    ({"side": "up"}, "side"),
    ({"name": 7}, "name"),
    ({"static": 3}, "static"),
    ({"trial": ["a.c3d"]}, "trial"),
    ({"sensitivity": {"seed": 1.5}}, "sensitivity.seed"),
    ({"sensitivity": {"runs": "many"}}, "sensitivity.runs"),
    ({"sensitivity": 5}, "sensitivity"),
    ({"solver": None}, "solver"),
    # silently accepted before
    ({"model_building": {"align": "no"}}, "model_building.align"),
    ({"sensitivity": {"enabled": 1}}, "sensitivity.enabled"),
    ({"model_building": {"knee_centre": "middle"}}, "model_building.knee_centre"),
    ({"solver": {"max_iterations": 0}}, "solver.max_iterations"),
    ({"solver": {"max_iterations": -1}}, "solver.max_iterations"),
    ({"parallel": {"scale": -1.0}}, "parallel.scale"),
    ({"elastic": {"w": 0}}, "elastic.w"),
    ({"elastic": {"w": -1e-8}}, "elastic.w"),
    ({"solver": {"step_tolerance": 0}}, "solver.step_tolerance"),
    ({"solver": {"constraint_tolerance": -1e-9}}, "solver.constraint_tolerance"),
    ({"sensitivity": {"spread": -50}}, "sensitivity.spread"),
    ({"w_sweep": {"lo": 1e-5, "hi": 1e-11}}, "w_sweep.hi"),
    ({"w_sweep": {"lo": 5e-324}}, "w_sweep.lo"),
    ({"solver": {"constraint_tolerance": 1e-300}}, "solver.constraint_tolerance"),
    ({"elastic": {"w": 1e-15, "stiffness": {"upper_triangle": [[1.0] * 6, [1e-20, 0, 0, 0, 0],
                                                                [1e-20, 0, 0, 0], [1e-20, 0, 0],
                                                                [1e-20, 0], [1e-20]]}}},
     "elastic.w"),
    ({"elastic": {"stiffness": {"upper_triangle": [[1.0] * 6, [1e300, 0, 0, 0, 0],
                                                   [1, 0, 0, 0], [1, 0, 0], [1, 0], [1]]}}},
     "elastic.stiffness"),
    ({"models": ["none", "none"]}, "models"),
    ({"version": 2}, "version"),
    # unbounded before: MemoryError or endless runs
    ({"w_sweep": {"n": 1e7}}, "w_sweep.n"),
    ({"sensitivity": {"candidates": 1e12}}, "sensitivity.candidates"),
    ({"sensitivity": {"runs": 10**9, "candidates": 10**9}}, "sensitivity.runs"),
    ({"solver": {"max_iterations": 1e9, "step_tolerance": 0}}, "solver.max_iterations"),
    # nesting where a number or text is expected: a short message, no RecursionError
    ({"name": _deep(10_000)}, "name"),
    ({"elastic": {"U0": _deep(10_000)}}, "elastic.U0"),
]


@pytest.mark.parametrize("override, field", BAD_STUDY,
                         ids=[f"{f}-{k}" for k, (_, f) in enumerate(BAD_STUDY)])
def test_bad_study_settings_are_one_clear_error_naming_the_field(override, field):
    with pytest.raises(TrialError) as info:
        Study.from_dict({**BASE, **override}, path="study.json")
    err = info.value
    assert err.file == "study.json"
    assert err.field == field
    # What was expected and what was found, in a message of bounded length.
    assert "expected" in err.problem and "got" in err.problem
    assert len(str(err)) < 600


def test_message_names_the_bound_and_the_value():
    with pytest.raises(TrialError, match=r"\[w_sweep\.n\]: expected an integer 2\.\.1000, "
                                         r"got 10000000 "):
        Study.from_dict({**BASE, "w_sweep": {"n": 10_000_000}}, path="s.json")


def test_integral_numbers_are_accepted_and_normalised():
    st = Study.from_dict({**BASE, "sensitivity": {"candidates": 1e5, "runs": 511.0},
                          "w_sweep": {"n": 13.0}, "elastic": {"w": 1}})
    s = st.settings
    assert s["sensitivity"]["candidates"] == 100_000 and type(s["sensitivity"]["candidates"]) \
        is int
    assert type(s["sensitivity"]["runs"]) is int and type(s["w_sweep"]["n"]) is int
    assert type(s["elastic"]["w"]) is float


def test_schema_covers_every_setting_and_the_defaults_pass():
    def leaves(d, prefix=""):
        for k, v in d.items():
            if isinstance(v, dict) and k != "stiffness":
                yield from leaves(v, f"{prefix}{k}.")
            else:
                yield f"{prefix}{k}"

    assert set(leaves(default_settings())) - {"format"} == set(SCHEMA)
    for key, (rule, why) in SCHEMA.items():
        assert rule.expected and isinstance(why, str), key
    Study.from_dict({**BASE, **{k: v for k, v in default_settings().items()
                                if k not in ("trial",)}})
    Study.load(Path(str(resource_path("demo", "study.json"))))


def test_deeply_nested_study_file_is_refused_without_recursion_error(tmp_path):
    p = tmp_path / "deep.json"
    p.write_text('{"format": "kneemko-study", "trial": "a.c3d", "name": '
                 + "[" * 100_000 + "]" * 100_000 + "}")
    with pytest.raises(TrialError, match="nested too deeply") as info:
        Study.load(p)
    assert str(p) in str(info.value)


def test_stiffness_with_nested_coefficients_is_a_short_error():
    S = StiffnessMatrix.r2016().to_dict()
    S["upper_triangle"][1][0] = _deep(10_000)
    with pytest.raises(StiffnessMatrixError, match="row 2") as info:
        StiffnessMatrix.from_dict(S)
    assert len(str(info.value)) < 300
    with pytest.raises(TrialError) as info:
        Study.from_dict({**BASE, "elastic": {"stiffness": S}}, path="s.json")
    assert info.value.field == "elastic.stiffness"


# ------------------------------------------------- settings changed after loading
@pytest.mark.parametrize("args, field", [
    (["sensitivity", "--candidates", "1000000000000"], "sensitivity.candidates"),
    (["sweep-w", "--w-range", "1e-11", "1e-5", "10000000"], "w_sweep.n"),
    (["sensitivity", "--runs", "-5"], "sensitivity.runs"),
    (["run", "--models", "none,none"], "models"),
])
def test_cli_overrides_are_validated_before_anything_runs(tmp_path, capsys, args, field):
    study = _demo_copy(tmp_path / "study")
    out = tmp_path / "o"
    code = main([args[0], str(study), *args[1:], "--out", str(out)])
    err = capsys.readouterr().err
    assert code == 1
    assert f"[{field}]: expected" in err and str(study) in err
    assert "Traceback" not in err
    assert not out.exists()


def test_run_study_and_prepare_check_settings_changed_after_loading(tmp_path):
    st = Study.load(_demo_copy(tmp_path))
    st.settings["solver"]["max_iterations"] = 10**9
    with pytest.raises(TrialError, match=r"solver\.max_iterations"):
        run_study(st)
    st.settings["solver"]["max_iterations"] = 60
    st.settings["model_building"]["align"] = "no"
    with pytest.raises(TrialError, match=r"model_building\.align"):
        prepare(st)
    st.settings["model_building"]["align"] = True
    with pytest.raises(TrialError, match=r"\[models\]"):
        run_study(st, models="hinge")


def test_runs_times_frames_is_bounded_after_preparing(tmp_path):
    st = Study.load(_demo_copy(tmp_path))
    st.settings["models"] = ["none"]
    st.settings["sensitivity"].update(enabled=True, runs=100_000, candidates=1_000_000)
    with pytest.raises(TrialError, match=r"sensitivity\.runs.*problems"):
        run_study(st)


# ------------------------------------------------------------- solver and analyses
@pytest.fixture(scope="module")
def small():
    return make_trial("hinge", 5, seed=1)


@pytest.mark.parametrize("opts, name", [
    (dict(max_iterations=10**9, step_tolerance=0.0), "max_iterations"),
    (dict(max_iterations=0), "max_iterations"),
    (dict(max_iterations=2.5), "max_iterations"),
    (dict(step_tolerance=0.0), "step_tolerance"),
    (dict(constraint_tolerance=-1.0), "constraint_tolerance"),
    (dict(step_tolerance=float("nan")), "step_tolerance"),
    (dict(chunk_size=0), "chunk_size"),
])
def test_solver_options_are_bounded(small, opts, name):
    with pytest.raises(ValueError, match=f"solver option {name}: expected"):
        solve(small.model, small.joint, small.markers, options=SolverOptions(**opts))


def test_solver_iteration_limit_ends_a_solve(small):
    res = solve(small.model, small.joint, small.markers,
                options=SolverOptions(max_iterations=3, step_tolerance=1e-15))
    assert res.iterations.max() <= 3


def test_sensitivity_and_sweep_sizes_are_bounded_before_allocating():
    S = StiffnessMatrix.r2016()
    with pytest.raises(ValueError, match="candidates: expected an integer 1..4,000,000"):
        sample_stiffness(S, SensitivitySettings(candidates=10**12))
    with pytest.raises(ValueError, match="runs"):
        SensitivitySettings(runs=2.5).check()
    with pytest.raises(ValueError, match="spread"):
        SensitivitySettings(spread=float("inf")).check()
    with pytest.raises(ValueError, match="2..1000 values"):
        log_range(1e-11, 1e-5, 10**7)
    with pytest.raises(ValueError, match="lo < hi"):
        log_range(float("nan"), 1e-5, 5)
    assert len(log_range(1e-11, 1e-5, 13.0)) == 13


@pytest.mark.parametrize("kwargs", [dict(n_cycles=10**6), dict(n_cycles=1.5),
                                    dict(rate=1e9), dict(sta_scale=-1.0),
                                    dict(subject_scale=0.0), dict(static_s=1e9),
                                    dict(reference_error=(0.5,))])
def test_synthetic_generator_parameters_are_bounded(kwargs):
    with pytest.raises(ValueError, match="synthetic trial"):
        generate_trial(**kwargs)


# ------------------------------------------------------------------- marker sets
MS = {"format": "kneemko-marker-set", "version": 1, "name": "m",
      "tracking": {"thigh": ["A", "B", "C"], "shank": ["D", "E", "F"]},
      "landmarks": {"lateral_epicondyle": "A", "medial_epicondyle": "B",
                    "lateral_malleolus": "E", "medial_malleolus": "F"},
      "hip": {"method": "virtual", "distance_m": 0.4}, "requires_static": False}
BAD_MS = [
    ({"tracking": {"thigh": ["A", 5], "shank": ["D"]}}, "tracking.thigh"),
    ({"tracking": {"thigh": ["A", [["B"]]], "shank": ["D"]}}, "tracking.thigh"),
    ({"tracking": {"thigh": ["A", "B"], "shank": ["B", "C"]}}, "tracking.shank"),
    ({"tracking": {"thigh": ["A", ["B", "A"]], "shank": ["C"]}}, "tracking.thigh"),
    ({"tracking": {"thigh": ["A"] * 2, "shank": ["C"]}}, "tracking.thigh"),
    ({"tracking": {"thigh": [], "shank": ["C"]}}, "tracking.thigh"),
    ({"tracking": {"thigh": [""], "shank": ["C"]}}, "tracking.thigh"),
    ({"tracking": {"thigh": ["A"], "shank": ["C"], "foot": ["X"]}}, "tracking"),
    ({"tracking": ["A"]}, "tracking"),
    ({"landmarks": ["A"]}, "landmarks"),
    ({"landmarks": {"lateral_epicondyle": 5}}, "landmarks.lateral_epicondyle"),
    ({"landmarks": {"knee": "A"}}, "landmarks"),
    ({"hip": "virtual"}, "hip"),
    ({"hip": {"method": "virtual", "distance_m": -0.4}}, "hip.distance_m"),
    ({"hip": {"method": "virtual", "distance_m": "far"}}, "hip.distance_m"),
    ({"hip": {"method": "marker"}}, "hip.method"),
    ({"hip": {"method": "virtual", "distnace_m": 0.4}}, "hip"),
    ({"name": 7}, "name"),
    ({"requires_static": "no"}, "requires_static"),
    ({"landmark": {}}, "landmark"),
    ({"version": "1"}, "version"),
    ({"name": _deep(10_000)}, "name"),
]


@pytest.mark.parametrize("override, field", BAD_MS,
                         ids=[f"{f}-{k}" for k, (_, f) in enumerate(BAD_MS)])
def test_bad_marker_sets_are_one_clear_error_naming_the_field(override, field):
    with pytest.raises(TrialError) as info:
        MarkerSet.from_dict({**MS, **override}, "set.json")
    assert info.value.file == "set.json" and info.value.field == field
    assert len(str(info.value)) < 600


def test_label_in_thigh_and_shank_is_named():
    with pytest.raises(TrialError, match="'B' is in both thigh and shank"):
        MarkerSet.from_dict({**MS, "tracking": {"thigh": ["A", "B"], "shank": ["B", "C"]}})


def test_valid_marker_sets_and_presets_still_load(tmp_path):
    ms = MarkerSet.from_dict(MS)
    assert ms.tracking["thigh"] == ["A", "B", "C"] and ms.hip["distance_m"] == 0.4
    assert MarkerSet.from_dict({**MS, "landmarks": None, "hip": None}).landmarks == {}
    from solver.trials.marker_sets import preset_names

    for name in preset_names():
        MarkerSet.preset(name)
    p = tmp_path / "deep.json"
    p.write_text('{"format": "kneemko-marker-set", "tracking": ' + "[" * 100_000
                 + "]" * 100_000 + "}")
    with pytest.raises(TrialError, match="nested too deeply"):
        MarkerSet.load(p)


def test_landmark_missing_from_the_static_trial_is_a_clear_error():
    demo = Path(str(resource_path("demo")))
    dyn = load_trial(demo / "dynamic.c3d")
    static = load_trial(demo / "static.c3d")
    keep = [k for k, lab in enumerate(static.labels) if lab != "ME"]
    static = replace(static, markers=static.markers[:, keep],
                     labels=tuple(static.labels[k] for k in keep),
                     segment_of={k: v for k, v in static.segment_of.items() if k != "ME"})
    ms = MarkerSet.load(demo / "markerset.json")
    with pytest.raises(TrialError) as info:
        build_model_from_static(replace(dyn, static=static), ms)
    msg = str(info.value)
    assert info.value.field == "landmarks"
    assert "medial_epicondyle" in msg and "ME or RME" in msg


# ------------------------------------------------------------- implausible results
def test_swapped_thigh_and_shank_markers_are_warned_in_the_results(tmp_path, monkeypatch):
    # The pre-run check (trials/validate.py) already refuses this trial from its reference
    # poses; the post-run check is the net for what a pre-run check cannot see, so it is
    # tested here on its own.
    monkeypatch.setattr("solver.study.run.validate_for_mko", lambda trial, **kw: [])
    st = Study.load(_demo_copy(tmp_path / "swapped", swap=True))
    st.settings["models"] = ["none", "hinge"]
    res = run_study(st)
    for code in ("none", "hinge"):
        w = res.runs[code].warnings
        assert len(w) == 1 and w[0].startswith(f"warning: {code}: implausible results"), w
        assert "flexion RMSE against the reference" in w[0] and "hyperextends" in w[0]
        assert w[0] in res.notes and "swapped" in w[0]


def test_swapped_markers_are_warned_without_a_reference(tmp_path):
    path = _demo_copy(tmp_path / "swapped", swap=True)
    d = json.loads(path.read_text())
    d.update(reference=None, static_reference=None)
    path.write_text(json.dumps(d))
    st = Study.load(path)
    st.settings["models"] = ["none", "elastic"]
    res = run_study(st)
    assert res.compared_with == "model:none"
    assert any(n.startswith("warning: elastic: implausible results (the knee hyperextends")
               for n in res.notes)
    assert res.runs["none"].warnings  # the baseline is checked too


def test_the_demo_as_shipped_carries_no_implausibility_warning(tmp_path):
    st = Study.load(_demo_copy(tmp_path / "demo"))
    st.settings["models"] = ["none", "elastic"]
    res = run_study(st)
    assert not any(n.startswith("warning:") and "implausible" in n for n in res.notes)
    assert all(not r.warnings for r in res.runs.values())


class _Result:
    def __init__(self, U, rms):
        self.U, self.rms_mm = np.asarray(U, float), np.asarray(rms, float)


def test_translation_and_residual_bounds_without_a_reference():
    U = np.zeros((100, 6))
    U[:, 0] = -40.0
    ok = _Result(U, np.full(100, 8.0))
    assert implausibility_notes("none", ok) == []
    far = U.copy()
    far[:10, 4] = 60.0  # 10% of the frames 60 mm anterior
    notes = implausibility_notes("none", _Result(far, np.full(100, 8.0)))
    assert len(notes) == 1 and "translation above 50 mm" in notes[0]
    few = U.copy()
    few[:3, 4] = 60.0  # 3%: outliers, not a finding
    assert implausibility_notes("none", _Result(few, np.full(100, 8.0))) == []
    notes = implausibility_notes("hinge", _Result(U, np.full(100, 70.0)))
    assert len(notes) == 1 and "residual 70 mm" in notes[0]


def test_unusable_stiffness_in_a_study_is_a_trial_error_naming_the_field(tmp_path):
    st = Study.load(_demo_copy(tmp_path))
    st.settings["models"] = ["elastic"]
    S = StiffnessMatrix.r2016().to_dict()
    S["upper_triangle"][1][0] = -1.0  # AA-AA: the reduced block is not positive definite
    st.settings["elastic"]["stiffness"] = S
    with pytest.raises(TrialError, match="not positive definite") as info:
        run_study(st)
    assert info.value.field == "elastic.stiffness" and info.value.file == st.path
    st.settings["elastic"]["stiffness"] = StiffnessMatrix.r2016().to_dict()
    st.settings["sensitivity"].update(enabled=True, runs=3, candidates=3, spread=10_000.0)
    with pytest.raises(TrialError, match="positive definite") as info:
        run_study(st)
    assert info.value.field == "sensitivity"


def test_a_preset_name_is_never_read_as_a_path(tmp_path, monkeypatch):
    """"preset:../../x" named a file relative to the current folder, which was read."""
    from solver.study.run import prepare
    from solver.study.study_file import Study
    from solver.trials import TrialError
    from solver.trials.marker_sets import MarkerSet

    study = _demo_copy(tmp_path / "demo")
    demo = study.parent
    shutil.copyfile(demo / "markerset.json", tmp_path / "evil")  # a valid marker set
    cwd = tmp_path / "a" / "b"
    cwd.mkdir(parents=True)
    monkeypatch.chdir(cwd)
    d = json.loads((demo / "study.json").read_text())
    d["marker_set"] = "preset:../../evil"
    (demo / "study.json").write_text(json.dumps(d))
    with pytest.raises(TrialError, match="no marker-set preset named '../../evil'"):
        prepare(Study.load(demo / "study.json"))
    with pytest.raises(TrialError, match="no marker-set preset"):
        MarkerSet.preset("../marker_sets/r2016_10_markers")


def test_hyperextension_a_clinician_would_question_is_warned_apart():
    from types import SimpleNamespace

    from solver.study.plausibility import implausibility_notes

    U = np.zeros((100, 6))
    res = SimpleNamespace(U=U, rms_mm=np.full(100, 5.0))
    assert implausibility_notes("hinge", res) == []
    U[:10, 0] = 25.0  # 10% of the frames at 25 deg of hyperextension (extension +)
    notes = implausibility_notes("hinge", res)
    assert len(notes) == 1 and notes[0].startswith("warning: hinge: questionable results")
    assert "more than 20 deg in 10%" in notes[0] and "up to 25 deg" in notes[0]
    U[:10, 0] = 35.0  # beyond the implausible bound: one warning, the implausible one
    notes = implausibility_notes("hinge", res)
    assert len(notes) == 1 and "implausible" in notes[0]
