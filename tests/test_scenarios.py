"""Scenario files of the teaching tab (solver.teaching.scenarios): format and promises."""

import copy
import json

import pytest

from solver.teaching.scenarios import (
    check_promises,
    load_scenario,
    settings_at,
    shipped,
    validate_scenario,
)
from solver.trials.trial import TrialError

#: What the issue asks the shipped scenarios to cover (knee model of the truth, what
#: the steps change).
COVERED = {"spherical truth", "sta", "elastic w", "stiffness", "parallel calibration",
           "hinge truth"}


def _covers(sc):
    setup, steps = sc["setup"], [s["do"] for s in sc["steps"]]
    out = set()
    knee = setup["synthetic"].get("knee_model")
    if knee == "spherical" and len(setup["models"]) >= 5:
        out.add("spherical truth")
    if knee == "hinge":
        out.add("hinge truth")
    if sum("sta_scale" in d.get("synthetic", {}) for d in steps) >= 2:
        out.add("sta")
    if sum("w" in d.get("elastic", {}) for d in steps) >= 2:
        out.add("elastic w")
    if any("stiffness" in d for d in steps):
        out.add("stiffness")
    if any("calibration" in d.get("parallel", {}) for d in steps):
        out.add("parallel calibration")
    return out


def test_every_shipped_scenario_validates_and_the_set_covers_the_issue():
    scenarios = shipped()
    assert len(scenarios) >= 6
    covered = set()
    for name, sc in scenarios.items():
        assert sc["title"] and sc["goal"] and sc["steps"] and sc["expect"], name
        for step in sc["steps"]:
            assert step["look"] and step["question"] and step["answer"], name
        covered |= _covers(sc)
    assert covered == COVERED


def _good():
    return copy.deepcopy(shipped()["2_sta_step_by_step.json"])


@pytest.mark.parametrize("edit, field, words", [
    (lambda d: d.update(format="kneemko-study"), "format", '"kneemko-scenario"'),
    (lambda d: d.pop("title"), "title", "missing"),
    (lambda d: d["setup"]["synthetic"].update(sta_scale=-1), "setup.synthetic.sta_scale",
     "a number in [0, 5]"),
    (lambda d: d["setup"]["synthetic"].update(stas=1), "setup.synthetic.stas",
     "unknown setting"),
    (lambda d: d["setup"].update(models=["none", "ball"]), "setup.models", "item 2"),
    (lambda d: d["setup"].pop("synthetic"), "setup.synthetic", "missing"),
    (lambda d: d["steps"][1]["do"].update(elastic={"w": "hard"}), "steps.2.do.elastic.w",
     "a number in"),
    (lambda d: d["steps"][2].pop("look"), "steps.3.look", "missing"),
    (lambda d: d["steps"][0]["do"].update(stiffness={"set": [["LM", "XX", 1]]}),
     "steps.1.do.stiffness.set", "row and column must be DoF names"),
    (lambda d: d["expect"][0].update(dof="knee"), "expect.1.dof", "one of"),
    (lambda d: d["expect"][0].update(rmse_min=1), "expect.1", "exactly one of"),
    (lambda d: d["expect"][0].update(step=9), "expect.1.step", "a step 0..3"),
    (lambda d: d["expect"][0].pop("dof"), "expect.1.dof", "missing"),
    (lambda d: d["setup"].update(model_building={"route": "bones"}),
     "setup.model_building.route", '"reference"'),
])
def test_a_bad_scenario_gets_one_message_naming_file_and_field(edit, field, words):
    doc = _good()
    edit(doc)
    with pytest.raises(TrialError) as info:
        validate_scenario(doc, "my_lecture.json")
    text = str(info.value)
    assert text.startswith(f"my_lecture.json [{field}]") and words in text, text
    assert "\n" not in text


def test_a_scenario_file_is_read_and_a_bad_one_named(tmp_path):
    good = tmp_path / "good.json"
    good.write_text(json.dumps(_good()), encoding="utf-8")
    assert load_scenario(good)["title"].startswith("Soft tissue artefact")
    bad = tmp_path / "bad.json"
    bad.write_text("{not json", encoding="utf-8")
    with pytest.raises(TrialError, match="bad.json"):
        load_scenario(bad)
    with pytest.raises(TrialError, match="regular file"):
        load_scenario(tmp_path)


def test_each_step_runs_with_the_setup_and_every_step_before():
    sc = shipped()["3_elastic_w.json"]
    assert settings_at(sc, 0)["elastic"]["w"] == 1e-12
    assert settings_at(sc, 2)["elastic"]["w"] == 1e-5
    assert settings_at(sc, 2)["synthetic"] == sc["setup"]["synthetic"]
    sc4 = shipped()["4_absurd_stiffness.json"]
    assert "stiffness" not in settings_at(sc4, 0)
    assert settings_at(sc4, 1)["stiffness"]["set"] == [["LM", "LM", 1e6]]
    assert "stiffness" not in sc4["setup"]  # the setup itself is left alone


def test_promises_are_checked_against_measured_rmse():
    sc = _good()  # none LM 0 at step 0, increasing LM and rotations, spherical AA rising
    rising = {k: {"none": {d: float(k) + (d == "LM") * 1e-5 for d in
                           ("EF", "AA", "IER", "LM", "AP", "PD")},
                  "spherical": {"AA": float(k)}} for k in range(4)}
    rising[0]["none"]["LM"] = 0.0
    assert [ok for _, ok, _ in check_promises(sc, rising)] == [True] * 4
    flat = copy.deepcopy(rising)
    flat[3]["none"]["LM"] = flat[2]["none"]["LM"]  # stops rising
    flat[2]["spherical"] = {}  # not solved at step 2
    oks = [ok for _, ok, _ in check_promises(sc, flat)]
    assert oks == [True, False, True, False]


def test_left_out_frames_are_promised_without_a_dof():
    sc = shipped()["5_parallel_calibration.json"]
    left = {m: {"left_out": 39} for m in ("none", "parallel")}
    full = {m: {"left_out": 0} for m in ("none", "parallel")}
    oks = [ok for p, ok, _ in check_promises(sc, {1: left, 2: full}) if "dof" not in p]
    assert oks == [True, True]
    oks = [ok for p, ok, _ in check_promises(sc, {1: full, 2: left}) if "dof" not in p]
    assert oks == [False, False]
