"""A file the user saves into an old KneeMKO results folder while new results are being
computed for it is never lost: the swap is refused and nothing changes."""

import os

import pytest

from solver.study import results as R
from solver.trials import TrialError


def _fill(names):
    def fill(tmp):
        for n in names:
            with open(os.path.join(tmp, n), "w") as fh:
                fh.write(n)
    return fill


@pytest.mark.parametrize("stay", [False, True])
def test_a_file_added_during_the_write_stops_the_swap(tmp_path, monkeypatch, stay):
    out = tmp_path / "res"
    R._write_folder(str(out), "--out", _fill(["statistics.json", "a.csv"]))
    assert R.read_marker(str(out)) is not None
    before = {n: (out / n).read_bytes() for n in os.listdir(out)}
    if stay:  # the folder that must stay where it is (refill)
        monkeypatch.setattr(R, "_must_stay", lambda folder: True)

    def fill_and_user(tmp):
        _fill(["statistics.json", "b.csv"])(tmp)
        (out / "my_notes.txt").write_text("the user's")  # saved meanwhile

    with pytest.raises(TrialError) as err:
        R._write_folder(str(out), "--out", fill_and_user)
    assert "my_notes.txt" in str(err.value) and "--out" in str(err.value)
    assert (out / "my_notes.txt").read_text() == "the user's"
    assert {n: (out / n).read_bytes() for n in os.listdir(out) if n != "my_notes.txt"} \
        == before
    assert not [n for n in os.listdir(tmp_path) if n.startswith(".")]


def test_a_file_added_in_the_last_instant_is_kept_in_a_visible_folder(tmp_path, monkeypatch):
    """After the check, before the old folder goes: it is kept as <name>.previous."""
    out = tmp_path / "res"
    R._write_folder(str(out), "--out", _fill(["statistics.json"]))
    real_rename = os.rename

    def rename(a, b):
        real_rename(a, b)
        if os.path.basename(str(b)) == "res":  # the new folder just swapped in
            old = [n for n in os.listdir(tmp_path) if "kneemko-old" in n][0]
            (tmp_path / old / "late.txt").write_text("late")

    monkeypatch.setattr(R.os, "rename", rename)
    R._write_folder(str(out), "--out", _fill(["statistics.json", "c.csv"]))
    monkeypatch.undo()
    assert (out / "c.csv").is_file()
    kept = tmp_path / "res.previous"
    assert (kept / "late.txt").read_text() == "late"
