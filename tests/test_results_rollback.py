"""A results folder write that fails while swapping the folders, and whose undoing fails
too, never loses the previous results silently: they are byte-equal at their path, or
the message names the folder where they are kept (and no later clean-up removes it).

Every rename of the swap (``os.rename`` and ``os.replace``, counted together) is made to
fail in turn: alone (the undo works), with the next one (the undo's first step fails
too) and with every later one (nothing can be moved back)."""

import errno
import json
import os
import shutil
from pathlib import Path

import pytest

from solver import files
from solver.study.results import MARKER, read_marker, write_results
from solver.study.run import run_study
from solver.study.study_file import Study
from solver.trials import TrialError

DEMO = Path(__file__).resolve().parents[1] / "resources" / "demo"
OLD = b"model,dof\nprevious results: not what this run writes\n"


@pytest.fixture(scope="module")
def demo_results(tmp_path_factory):
    """The bundled demo study solved with the model none only (about a second)."""
    folder = tmp_path_factory.mktemp("study")
    for name in ("static.c3d", "dynamic.c3d", "reference_poses.csv",
                 "static_reference_poses.csv", "markerset.json"):
        shutil.copyfile(DEMO / name, folder / name)
    d = json.loads((DEMO / "study.json").read_text())
    d.update(models=["none"])
    (folder / "study.json").write_text(json.dumps(d))
    return run_study(Study.load(folder / "study.json"))


def _tree(folder):
    """{relative path: bytes (files) or None (folders)} below ``folder``."""
    out = {}
    for root, dirs, names in os.walk(folder):
        for n in dirs:
            out[os.path.relpath(os.path.join(root, n), folder)] = None
        for n in names:
            p = os.path.join(root, n)
            out[os.path.relpath(p, folder)] = Path(p).read_bytes()
    return out


def _previous(demo_results, out):
    """A results folder KneeMKO wrote, one file changed so that the new write differs."""
    write_results(demo_results, out)
    (out / "statistics.csv").write_bytes(OLD)
    return _tree(out)


def _failing_renames(monkeypatch, fail):
    """Make ``os.rename`` / ``os.replace`` raise EIO on the calls ``fail(n)`` says (n from 1);
    returns the call counter (a one-element list)."""
    calls = [0]

    def wrap(real):
        def move(src, dst, *args, **kwargs):
            calls[0] += 1
            if fail(calls[0]):
                raise OSError(errno.EIO, os.strerror(errno.EIO))
            return real(src, dst, *args, **kwargs)
        return move

    monkeypatch.setattr(os, "rename", wrap(os.rename))
    monkeypatch.setattr(os, "replace", wrap(os.replace))
    return calls


def _folders(root):
    """Every folder below ``root`` (itself included)."""
    return [Path(r) for r, _, _ in os.walk(root)]


def _check_kept(before, out, message, search_root):
    """Each previous file is byte-equal at its path or in a folder the message names; a
    message saying "nothing was changed" means the whole folder is as it was."""
    if "nothing was changed" in message:
        assert _tree(out) == before, message
        return
    named = [d for d in _folders(search_root) if d != out and str(d) in message]
    assert named, f"the message names no folder holding the previous results: {message}"
    for rel, content in before.items():
        if content is None:
            continue
        places = [out / rel] + [d / rel for d in named]
        if rel == MARKER:
            # KneeMKO's own bookkeeping: kept byte-equal aside, or a marker in the folder
            # that still lists every previous file (the folder stays KneeMKO's).
            marker = read_marker(out) if out.is_dir() else None
            assert any(p.is_file() and p.read_bytes() == content for p in places) or (
                marker is not None and set(before) - {MARKER} <= set(marker["files"])), message
            continue
        assert any(p.is_file() and p.read_bytes() == content for p in places), (rel, message)


def _still_somewhere(before, root):
    """Each previous results file exists byte-equal below ``root`` (by content)."""
    contents = {c for p, c in _tree(root).items() if c is not None}
    for rel, content in before.items():
        if content is not None and rel != MARKER:
            assert content in contents, rel


def _count_renames(monkeypatch, demo_results, out):
    with monkeypatch.context() as m:
        calls = _failing_renames(m, lambda n: False)
        write_results(demo_results, out)
    return calls[0]


@pytest.mark.parametrize("mode", ["replace", "refill"])
def test_every_failed_swap_keeps_the_previous_results_or_names_where(demo_results, tmp_path,
                                                                     monkeypatch, mode):
    out = tmp_path / "res"
    _previous(demo_results, out)
    if mode == "refill":
        monkeypatch.chdir(out)  # a shell sitting in the folder: its files are swapped
    target = "." if mode == "refill" else out
    n = _count_renames(monkeypatch, demo_results, target)
    assert n >= (2 if mode == "replace" else 10)
    patterns = []
    for i in range(1, n + 1):
        patterns += [(f"only call {i}", lambda c, i=i: c == i),
                     (f"calls {i} and {i + 1}", lambda c, i=i: c in (i, i + 1)),
                     (f"every call from {i}", lambda c, i=i: c >= i)]
    for what, fail in patterns:
        # A fresh previous folder for each pattern (the last one may have been moved).
        if mode == "refill":
            monkeypatch.chdir(tmp_path)
        for entry in tmp_path.iterdir():
            if entry.is_dir():
                shutil.rmtree(entry)
        before = _previous(demo_results, out)
        if mode == "refill":
            monkeypatch.chdir(out)
        with monkeypatch.context() as m:
            _failing_renames(m, fail)
            with pytest.raises(TrialError) as info:
                write_results(demo_results, target)
        message = str(info.value)
        try:
            _check_kept(before, out, message, tmp_path)
        except AssertionError as err:
            raise AssertionError(f"{mode}, {what}: {err}") from None
        # Nothing a later write cleans up (this process gone) removes them.
        with monkeypatch.context() as m:
            m.setattr(files, "pid_alive", lambda pid: False)
            for folder in [tmp_path, *([out] if out.is_dir() else [])]:
                files.remove_stale_temporaries(folder, min_age_s=-1)
        _still_somewhere(before, tmp_path)


def test_a_replace_whose_undo_fails_names_the_kept_folder(demo_results, tmp_path,
                                                          monkeypatch):
    """Another program makes the results folder between the two renames of a replace:
    neither the new results nor the previous ones can take its place."""
    out = tmp_path / "res"
    before = _previous(demo_results, out)
    real_rename = os.rename
    calls = []

    def rename(src, dst):
        calls.append((src, dst))
        if len(calls) == 2:  # the previous folder is aside, the new one not yet in
            os.mkdir(out)
            (out / "theirs.txt").write_text("someone else's file")
        return real_rename(src, dst)

    monkeypatch.setattr(os, "rename", rename)
    with pytest.raises(TrialError) as info:
        write_results(demo_results, out)
    monkeypatch.setattr(os, "rename", real_rename)
    message = str(info.value)
    assert "nothing was changed" not in message
    assert _tree(out) == {"theirs.txt": b"someone else's file"}  # theirs, untouched
    kept = tmp_path / "res.previous"
    assert f"they are kept in {kept} " in message and _tree(kept) == before
    assert not files.is_temporary_name(kept.name)
    # Not a temporary: no clean-up of KneeMKO's temporaries (this process gone) removes it.
    with monkeypatch.context() as m:
        m.setattr(files, "pid_alive", lambda pid: False)
        files.remove_stale_temporaries(tmp_path, min_age_s=-1)
    assert _tree(kept) == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["res", "res.previous"]


def test_a_refill_whose_undo_fails_names_the_folder_holding_the_previous_files(
        demo_results, tmp_path, monkeypatch):
    """A shell sits in the results folder (it must stay): its previous files are moved
    aside one by one; the disk fails after three, so that none can be moved back."""
    out = tmp_path / "res"
    before = _previous(demo_results, out)
    monkeypatch.chdir(out)
    with monkeypatch.context() as m:
        # Call 1: the marker listing old and new files; 2-4: three previous files aside.
        _failing_renames(m, lambda c: c >= 5)
        with pytest.raises(TrialError) as info:
            write_results(demo_results, ".")
    message = str(info.value)
    assert "nothing was changed" not in message and "could not be put back" in message
    _check_kept(before, out, message, tmp_path)
    aside = [d for d in out.iterdir() if d.is_dir() and str(d) in message]
    assert len(aside) == 1 and len(os.listdir(aside[0])) == 3 + 1  # and its marker
    # Once the process has gone, the clean-up of its temporaries puts that folder under
    # a visible name in the results folder instead of removing it; the next run then
    # refuses the folder (it holds files KneeMKO would not replace) until the user acts.
    with monkeypatch.context() as m:
        m.setattr(files, "pid_alive", lambda pid: False)
        files.remove_stale_temporaries(out, min_age_s=-1)
    kept = out / "previous-results"
    assert kept.is_dir() and not aside[0].exists()
    for name in os.listdir(kept):
        if name != MARKER:
            assert (kept / name).read_bytes() == before[name]
    with pytest.raises(TrialError, match="did not write"):
        write_results(demo_results, ".")
    _still_somewhere(before, tmp_path)


def test_filling_an_empty_folder_that_fails_leaves_it_empty_or_says_what_is_left(
        demo_results, tmp_path, monkeypatch):
    out = tmp_path / "res"
    out.mkdir()
    n = _count_renames(monkeypatch, demo_results, out)
    shutil.rmtree(out)
    for i in range(1, n + 1):
        out.mkdir()
        with monkeypatch.context() as m:
            _failing_renames(m, lambda c, i=i: c >= i)
            with pytest.raises(TrialError, match="nothing was changed"):
                write_results(demo_results, out)
        assert os.listdir(out) == [], i  # the user's empty folder, as it was
        out.rmdir()
    # The new files moved in cannot be removed again either: the message says so.
    out.mkdir()
    with monkeypatch.context() as m:
        _failing_renames(m, lambda c: c >= 3)
        m.setattr(os, "unlink", lambda path, *a, **k: (_ for _ in ()).throw(
            OSError(errno.EIO, os.strerror(errno.EIO))))
        with pytest.raises(TrialError) as info:
            write_results(demo_results, out)
    message = str(info.value)
    left = sorted(n for n in os.listdir(out) if not files.is_temporary_name(n))
    assert len(left) == 2 and MARKER in left  # the marker goes in first
    assert "nothing was changed" not in message and all(n in message for n in left)
