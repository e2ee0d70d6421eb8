"""A scenario may set the artefact's parts (thigh/shank split, modes, drivers)."""

import json

import pytest

from solver.teaching.scenarios import load_scenario, settings_at
from solver.trials import TrialError


def _write(tmp_path, synthetic):
    doc = {"format": "kneemko-scenario", "version": 1, "title": "t", "goal": "g",
           "setup": {"synthetic": dict({"task": "walking", "sta_scale": 1.0}, **synthetic),
                     "models": ["none"]},
           "steps": [{"do": {"synthetic": {"sta_modes": ["translation"]}},
                      "look": "l", "question": "q", "answer": "a"}]}
    p = tmp_path / "s.json"
    p.write_text(json.dumps(doc))
    return p


def test_sta_parts_accepted(tmp_path):
    sc = load_scenario(_write(tmp_path, {"sta_split": 0.0, "sta_drivers": ["knee"]}))
    syn = settings_at(sc, 1)["synthetic"]
    assert syn["sta_split"] == 0.0 and syn["sta_drivers"] == ["knee"]
    assert syn["sta_modes"] == ["translation"]
    # The generator takes them as a scenario gives them (JSON lists) and says so in the name.
    from solver.study.study_file import Study
    from solver.synthetic.demo import make_demo

    study = Study.load(make_demo(tmp_path / "trial", truth=True, **syn)["study.json"])
    assert "thigh share 0.00" in study.settings["name"]
    assert "translation" in study.settings["name"]


@pytest.mark.parametrize("key, value", [("sta_split", 1.5), ("sta_modes", ["shear"]),
                                        ("sta_drivers", ["ankle"])])
def test_sta_parts_checked(tmp_path, key, value):
    with pytest.raises(TrialError) as err:
        load_scenario(_write(tmp_path, {key: value}))
    assert key in str(err.value)
