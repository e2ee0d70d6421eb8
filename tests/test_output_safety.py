"""KneeMKO never deletes or overwrites a user's files when it writes results, reports or
the demo; every command says where it wrote; write failures end in one clear message."""

import errno
import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest

from kneemko.cli import main
from solver import files
from solver.study import results as results_mod
from solver.study.results import MARKER, read_results, write_results
from solver.study.run import run_study
from solver.study.study_file import Study
from solver.trials import TrialError

DEMO = Path(__file__).resolve().parents[1] / "resources" / "demo"


def _permissions_ignored():
    """True where chmod does not stop this process: root with CAP_DAC_OVERRIDE."""
    if not hasattr(os, "geteuid"):
        return False
    try:
        with open("/proc/self/status") as fh:
            caps = next(int(ln.split()[1], 16) for ln in fh if ln.startswith("CapEff:"))
        return bool(caps & (1 << 1))  # CAP_DAC_OVERRIDE
    except (OSError, StopIteration, ValueError):
        return os.geteuid() == 0


#: Tests of read-only folders fake the refusal where chmod does not stop this process.
IS_ROOT = _permissions_ignored()


def _study_copy(folder, **changes):
    """A copy of the bundled demo study in ``folder`` (only its model none, for speed)."""
    folder.mkdir(parents=True, exist_ok=True)
    for name in ("static.c3d", "dynamic.c3d", "reference_poses.csv",
                 "static_reference_poses.csv", "markerset.json"):
        shutil.copyfile(DEMO / name, folder / name)
    d = json.loads((DEMO / "study.json").read_text())
    d.update(models=["none"], **changes)
    (folder / "study.json").write_text(json.dumps(d))
    return folder / "study.json"


def _tree(folder):
    """Every path below ``folder`` with its content (files) or None (folders)."""
    out = {}
    for root, dirs, names in os.walk(folder):
        for n in dirs:
            out[os.path.relpath(os.path.join(root, n), folder)] = None
        for n in names:
            p = os.path.join(root, n)
            out[os.path.relpath(p, folder)] = Path(p).read_bytes()
    return out


@pytest.fixture(scope="module")
def demo_results(tmp_path_factory):
    return run_study(Study.load(_study_copy(tmp_path_factory.mktemp("study") / "s")))


@pytest.fixture
def study(tmp_path):
    return _study_copy(tmp_path / "study")


@pytest.fixture
def dead_pid():
    """The pid of a process that has ended."""
    proc = subprocess.Popen([sys.executable, "-c", "pass"])
    proc.wait()
    return proc.pid


# ---------------------------------------------------------------- 1. what may be replaced
def test_run_refuses_a_folder_kneemko_did_not_write(study, tmp_path, capsys):
    v = tmp_path / "v"
    v.mkdir()
    (v / "thesis.txt").write_text("four years of work")
    assert main(["run", str(study), "--out", str(v)]) == 1
    err = capsys.readouterr().err
    assert str(v) in err and "--out" in err and "thesis.txt" in err and "Traceback" not in err
    assert _tree(v) == {"thesis.txt": b"four years of work"}


def test_run_refuses_the_current_folder_and_the_study_folder(study, monkeypatch, capsys):
    before = _tree(study.parent)
    monkeypatch.chdir(study.parent)
    assert main(["run", str(study), "--out", "."]) == 1
    assert "--out" in capsys.readouterr().err
    assert main(["run", str(study), "--out", str(study.parent)]) == 1
    assert "not written by KneeMKO" in capsys.readouterr().err
    assert _tree(study.parent) == before


def test_run_refuses_an_existing_file_as_results_folder(study, tmp_path, capsys):
    f = tmp_path / "results.txt"
    f.write_text("mine")
    assert main(["run", str(study), "--out", str(f)]) == 1
    err = capsys.readouterr().err
    assert str(f) in err and "is a file" in err and "Traceback" not in err
    assert f.read_text() == "mine"
    assert [p for p in os.listdir(tmp_path) if p.startswith(".")] == []


def test_an_empty_folder_is_filled_in_place_and_marked(demo_results, tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    inode = out.stat().st_ino
    assert write_results(demo_results, out) == str(out)
    assert out.stat().st_ino == inode  # the user's folder itself is kept
    marker = json.loads((out / MARKER).read_text())
    assert marker["format"] == "kneemko-results" and marker["version"] == 1
    assert marker["written_by"].startswith("KneeMKO") and marker["date"]
    assert sorted(marker["files"]) == sorted(set(os.listdir(out)) - {MARKER})
    assert read_results(out)["diagnostics"]["none"]["converged_share"] == 1.0
    assert [p for p in os.listdir(tmp_path) if p != "out"] == []


def test_a_kneemko_folder_is_replaced_but_not_one_holding_a_users_file(demo_results, tmp_path):
    out = tmp_path / "res"
    write_results(demo_results, out)
    (out / "statistics.csv").write_text("stale")
    write_results(demo_results, out)
    assert (out / "statistics.csv").read_text() != "stale"
    (out / "my_notes.txt").write_text("notes")
    with pytest.raises(TrialError, match="my_notes.txt"):
        write_results(demo_results, out)
    assert (out / "my_notes.txt").read_text() == "notes"
    assert [p for p in os.listdir(tmp_path) if p.startswith(".")] == []


def test_rerun_from_inside_the_results_folder_keeps_the_folder(demo_results, tmp_path,
                                                               monkeypatch):
    out = tmp_path / "res"
    write_results(demo_results, out)
    (out / "statistics.csv").write_text("stale")
    inode = out.stat().st_ino
    monkeypatch.chdir(out)  # a shell sitting in the folder: kneemko run ... --out .
    assert results_mod.check_results_folder(".") == "refill"
    assert write_results(demo_results, ".") == str(out)
    assert os.stat(".").st_ino == inode and os.path.samefile(os.getcwd(), out)
    assert (out / "statistics.csv").read_text() != "stale"
    assert sorted(os.listdir(out)) == sorted(json.loads((out / MARKER).read_text())["files"]
                                             + [MARKER])
    # A failure while swapping the files puts the previous ones back.
    before = _tree(out)
    real_replace = os.replace

    def fail_on_marker(src, dst):
        if os.path.basename(os.path.dirname(src)).startswith(".kneemko-results-"):
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        return real_replace(src, dst)

    monkeypatch.setattr(os, "replace", fail_on_marker)
    with pytest.raises(TrialError, match="No space left"):
        write_results(demo_results, ".")
    assert _tree(out) == before


def test_results_of_an_older_kneemko_without_marker_are_refused_with_advice(demo_results,
                                                                            tmp_path):
    out = tmp_path / "res"
    write_results(demo_results, out)
    os.unlink(out / MARKER)
    before = _tree(out)
    with pytest.raises(TrialError, match="older KneeMKO"):
        write_results(demo_results, out)
    assert _tree(out) == before


# ---------------------------------------------------------------- 2. names and default place
@pytest.mark.parametrize("text, expected", [
    ("Synthetic stair ascent demo (seed 2016)", "Synthetic stair ascent demo (seed 2016)"),
    ("..", "results"), (".", "results"), ("", "results"), ("  ", "results"),
    ("../../x", "x"), ("/etc/passwd", "etc_passwd"), ("a\\b", "a_b"),
    ("tab\there\x00\x1f", "tab_here"), ("...hidden", "hidden"), ("CON", "_CON"),
    ("what?*<>|:\"", "what"), (None, "results"), (42, "42"),
])
def test_safe_file_name(text, expected):
    assert files.safe_file_name(text, "results") == expected


def test_safe_file_name_is_bounded_in_bytes():
    name = files.safe_file_name("é" * 400)
    assert 0 < len(name.encode("utf-8")) <= 100 and set(name) == {"é"}


@pytest.mark.parametrize("name", ["..", "../../victim", "ABSOLUTE"])
def test_a_study_name_cannot_escape_the_results_folder(tmp_path, monkeypatch, capsys, name):
    victim = tmp_path / "victim"
    victim.mkdir()
    (victim / "data.txt").write_text("keep")
    if name == "ABSOLUTE":
        name = str(victim)
    study = _study_copy(tmp_path / "a" / "b" / "study", name=name)
    cwd = tmp_path / "cwd"
    cwd.mkdir()
    (cwd / "cwd.txt").write_text("keep")
    inputs = _tree(study.parent)
    monkeypatch.chdir(cwd)
    assert main(["run", str(study)]) == 0
    out = capsys.readouterr().out
    assert _tree(victim) == {"data.txt": b"keep"} and _tree(cwd) == {"cwd.txt": b"keep"}
    written = [p for p in _tree(study.parent) if p not in inputs]
    results_dir = study.parent / "kneemko_results"
    (folder,) = os.listdir(results_dir)
    assert folder not in ("", ".", "..") and os.sep not in folder
    assert str(results_dir / folder) in out
    assert all(p.startswith("kneemko_results") for p in written)


def test_nothing_is_written_into_the_current_folder(study, tmp_path, monkeypatch, capsys):
    cwd = tmp_path / "X"
    cwd.mkdir()
    monkeypatch.chdir(cwd)
    assert main(["run", str(study), "--out", str(tmp_path / "other")]) == 0
    assert main(["run", str(study)]) == 0  # default: beside the study file
    assert os.listdir(cwd) == []
    out = capsys.readouterr().out
    default = study.parent / "kneemko_results" / "Synthetic stair ascent demo (seed 2016)"
    assert f"results written to {default}" in out
    assert (default / "statistics.json").is_file()


def test_a_trial_run_writes_beside_the_trial(tmp_path, monkeypatch, capsys):
    src = _study_copy(tmp_path / "s")
    st = Study.load(src)
    assert results_mod.default_results_folder(st) == os.path.join(
        str(tmp_path / "s"), "kneemko_results", "Synthetic stair ascent demo (seed 2016)")
    st2 = Study.for_trial(tmp_path / "s" / "walk.mat")
    assert results_mod.default_results_folder(st2) == os.path.join(
        str(tmp_path / "s"), "kneemko_results", "walk")


def test_an_unwritable_study_folder_is_refused_naming_out(study, capsys):
    """A read-only share (no write permission: refused even by root, whom chmod does not
    stop) is not written into; the message says to choose a folder with --out."""
    folder = str(study.parent)
    os.chmod(folder, 0o555)
    try:
        before = _tree(study.parent)
        assert main(["run", str(study)]) == 1
        err = capsys.readouterr().err
        assert "not writable" in err and "--out" in err and "Traceback" not in err
        assert _tree(study.parent) == before
    finally:
        os.chmod(folder, 0o755)


def test_report_reads_the_results_where_run_wrote_them(study, tmp_path, monkeypatch, capsys):
    cwd = tmp_path / "X"
    cwd.mkdir()
    monkeypatch.chdir(cwd)
    assert main(["run", str(study)]) == 0
    capsys.readouterr()
    import solver.study.run as run_mod

    def no_rerun(*a, **k):
        raise AssertionError("the report re-ran the study")

    monkeypatch.setattr(run_mod, "run_study", no_rerun)
    out = tmp_path / "report.html"
    assert main(["report", str(study), "-o", str(out)]) == 0
    assert "Generated by KneeMKO" in out.read_text(encoding="utf-8")
    assert f"report written to {out}" in capsys.readouterr().out
    assert os.listdir(cwd) == []


def test_report_runs_the_study_into_the_default_place_and_says_so(study, tmp_path,
                                                                  monkeypatch, capsys):
    cwd = tmp_path / "X"
    cwd.mkdir()
    monkeypatch.chdir(cwd)
    out = tmp_path / "report.html"
    assert main(["report", str(study), "-o", str(out)]) == 0
    default = study.parent / "kneemko_results" / "Synthetic stair ascent demo (seed 2016)"
    printed = capsys.readouterr().out
    assert f"results written to {default}" in printed and f"report written to {out}" in printed
    assert (default / MARKER).is_file() and os.listdir(cwd) == []
    # A second report over the first one (a KneeMKO report) is allowed...
    assert main(["report", str(study), "-o", str(out)]) == 0
    # ...but not over a user's file.
    mine = tmp_path / "thesis.html"
    mine.write_text("<html>my thesis</html>")
    assert main(["report", str(study), "-o", str(mine)]) == 1
    err = capsys.readouterr().err
    assert "thesis.html" in err and "-o" in err and "Traceback" not in err
    assert mine.read_text() == "<html>my thesis</html>"
    # The same for PDF (KneeMKO is the creator of its reports).
    pdf = tmp_path / "report.pdf"
    assert main(["report", str(study), "-o", str(pdf)]) == 0
    assert main(["report", str(study), "-o", str(pdf)]) == 0
    mine = tmp_path / "thesis.pdf"
    mine.write_bytes(b"%PDF-1.4 my thesis, which cites KneeMKO")
    assert main(["report", str(study), "-o", str(mine)]) == 1
    assert "thesis.pdf" in capsys.readouterr().err
    assert mine.read_bytes() == b"%PDF-1.4 my thesis, which cites KneeMKO"


# ---------------------------------------------------------------- 3. every command says where
def test_sensitivity_and_sweep_say_where_they_wrote(study, tmp_path, capsys):
    out = tmp_path / "sens"
    assert main(["sensitivity", str(study), "--runs", "3", "--candidates", "200",
                 "--out", str(out)]) == 0
    assert f"results written to {out}" in capsys.readouterr().out
    out = tmp_path / "sweep"
    assert main(["sweep-w", str(study), "--w-range", "1e-9", "1e-7", "2", "--out",
                 str(out), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["results"] == str(out)


def test_demo_says_where_it_wrote_as_an_absolute_path(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    from solver.synthetic.demo import demo_main

    assert demo_main("d") == 0
    assert f"written to {tmp_path / 'd'}" in capsys.readouterr().out


# ---------------------------------------------------------------- 4. write failures
def test_a_full_disk_leaves_the_previous_results_and_one_message(study, tmp_path, monkeypatch,
                                                                 capsys):
    out = tmp_path / "res"
    assert main(["run", str(study), "--out", str(out)]) == 0
    capsys.readouterr()
    before = _tree(out)
    calls = []
    real = results_mod._write

    def full(folder, name, text):
        calls.append(name)
        if len(calls) == 3:
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        real(folder, name, text)

    monkeypatch.setattr(results_mod, "_write", full)
    assert main(["run", str(study), "--out", str(out)]) == 1
    err = capsys.readouterr().err
    assert "No space left on device" in err and str(out) in err and "Traceback" not in err
    assert _tree(out) == before
    assert sorted(os.listdir(tmp_path)) == ["res", "study"]


def _read_only(monkeypatch, folder):
    """Make ``folder`` read-only (chmod; where that does not stop this process, root,
    os.mkdir and os.open also refuse new entries in it)."""
    os.chmod(folder, 0o555)
    if not IS_ROOT:
        return
    folder = str(folder)
    real_mkdir, real_open = os.mkdir, os.open

    def refuse(path):
        if os.path.dirname(os.path.abspath(os.fspath(path))) == folder:
            raise PermissionError(errno.EACCES, os.strerror(errno.EACCES), os.fspath(path))

    def mkdir(path, *a, **k):
        refuse(path)
        return real_mkdir(path, *a, **k)

    def open_(path, flags, *a, **k):
        if flags & os.O_CREAT:
            refuse(path)
        return real_open(path, flags, *a, **k)

    monkeypatch.setattr(os, "mkdir", mkdir)
    monkeypatch.setattr(os, "open", open_)


def test_a_read_only_folder_ends_in_one_message(study, demo_results, tmp_path, monkeypatch,
                                                capsys):
    ro = tmp_path / "ro"
    ro.mkdir()
    write_results(demo_results, ro / "res")
    before = _tree(ro)
    _read_only(monkeypatch, ro)
    try:
        # Preflight: refused before the study is run.
        assert main(["run", str(study), "--out", str(ro / "new")]) == 1
        err = capsys.readouterr().err
        assert str(ro) in err and "not writable" in err and "Traceback" not in err
        # At write time (the preflight passed, the folder then refused): the same message.
        # At write time, where the check said yes (NFS, root squash) but the folder says no.
        monkeypatch.setattr(results_mod, "may_write", lambda folder: True)
        with pytest.raises(TrialError, match="cannot write the results folder .*Permission"):
            write_results(demo_results, ro / "res")
        monkeypatch.setattr(results_mod, "may_write", files.may_write)
        assert main(["report", str(study), "--results", str(ro / "res"), "-o",
                     str(ro / "report.html")]) == 1
        err = capsys.readouterr().err
        assert "report.html" in err and "Traceback" not in err
        assert _tree(ro) == before
    finally:
        os.chmod(ro, 0o755)


# ---------------------------------------------------------------- 5. symbolic links
def test_a_symlink_to_a_users_folder_is_refused_and_kept(demo_results, tmp_path):
    user = tmp_path / "user"
    user.mkdir()
    (user / "a.txt").write_text("a")
    link = tmp_path / "link"
    link.symlink_to(user, target_is_directory=True)
    with pytest.raises(TrialError, match="a.txt"):
        write_results(demo_results, link)
    assert link.is_symlink() and _tree(user) == {"a.txt": b"a"}
    dangling = tmp_path / "dangling"
    dangling.symlink_to(tmp_path / "nowhere")
    with pytest.raises(TrialError, match="symbolic link"):
        write_results(demo_results, dangling)
    assert dangling.is_symlink() and not (tmp_path / "nowhere").exists()


def test_a_symlink_to_a_results_folder_keeps_the_link_and_replaces_the_target(demo_results,
                                                                              tmp_path):
    disk = tmp_path / "big_disk"
    disk.mkdir()
    write_results(demo_results, disk / "run1")
    (disk / "run1" / "statistics.csv").write_text("stale")
    link = tmp_path / "results"
    link.symlink_to(disk / "run1", target_is_directory=True)
    assert write_results(demo_results, link) == str(link)
    assert link.is_symlink() and os.readlink(link) == str(disk / "run1")
    assert (disk / "run1" / "statistics.csv").read_text() != "stale"
    assert sorted(os.listdir(disk)) == ["run1"] and sorted(os.listdir(tmp_path)) == [
        "big_disk", "results"]


# ---------------------------------------------------------------- 6. permissions
def test_results_folder_has_the_permissions_of_a_plain_mkdir(demo_results, tmp_path):
    old = os.umask(0o027)
    try:
        write_results(demo_results, tmp_path / "res")
    finally:
        os.umask(old)
    assert (tmp_path / "res").stat().st_mode & 0o777 == 0o750
    assert (tmp_path / "res" / "statistics.json").stat().st_mode & 0o777 == 0o640


# ---------------------------------------------------------------- 7. the demo
SHORT = dict(n_cycles=1, static_s=0.5)


def test_demo_does_not_overwrite_a_users_files(tmp_path, capsys):
    from solver.synthetic.demo import DEMO_FILES, DEMO_MARKER, demo_main, make_demo

    d = tmp_path / "d"
    d.mkdir()
    (d / "study.json").write_text("my study")
    (d / "other.txt").write_text("other")
    assert demo_main(d) == 1
    err = capsys.readouterr().err
    assert "study.json" in err and str(d) in err and "Traceback" not in err
    assert _tree(d) == {"study.json": b"my study", "other.txt": b"other"}
    ro = tmp_path / "ro"
    ro.mkdir()
    os.chmod(ro, 0o555)  # refused by permission bits, for root too
    try:
        assert demo_main(ro / "demo") == 1
        assert "not writable" in capsys.readouterr().err and os.listdir(ro) == []
    finally:
        os.chmod(ro, 0o755)
    # A folder the demo wrote is regenerated; files it did not write stay as they are.
    e = tmp_path / "e"
    make_demo(e, **SHORT)
    (e / "other.txt").write_text("other")
    marker = json.loads((e / DEMO_MARKER).read_text())
    assert marker["format"] == "kneemko-demo" and set(marker["files"]) == set(DEMO_FILES)
    make_demo(e, seed=3, **SHORT)
    assert (e / "other.txt").read_text() == "other"
    assert "seed 3" in (e / "README.md").read_text() or "| seed | 3 |" in (
        e / "README.md").read_text()
    # A demo file the user changed since is theirs now.
    (e / "study.json").write_text("edited")
    with pytest.raises(TrialError, match="study.json"):
        make_demo(e, **SHORT)
    assert (e / "study.json").read_text() == "edited"
    assert sorted(p for p in os.listdir(e) if p.startswith(".")) == [DEMO_MARKER]


# ---------------------------------------------------------------- 8. debris of a kill -9
def test_stale_temporaries_of_dead_kneemko_processes_are_cleaned(demo_results, tmp_path,
                                                                 dead_pid):
    old = time.time() - 3600
    stale, kept = [], []
    for kind in ("kneemko-results", "kneemko-old"):
        p = tmp_path / (files.temporary_prefix(kind, pid=dead_pid) + "abcd1234")
        p.mkdir()
        (p / "x.csv").write_text("x")
        stale.append(p)
    p = tmp_path / (files.temporary_prefix("tmp-kneemko", pid=dead_pid) + "abcd1234study.json")
    p.write_text("{")
    stale.append(p)
    alive = tmp_path / (files.temporary_prefix("kneemko-results", pid=os.getpid()) + "zz")
    alive.mkdir()
    fresh = tmp_path / (files.temporary_prefix("kneemko-old", pid=dead_pid) + "fresh123")
    fresh.mkdir()
    other_host = tmp_path / f".kneemko-results-{dead_pid}-otherhost-abcd1234"
    other_host.mkdir()
    users = tmp_path / ".tmp-notes"
    users.write_text("mine")
    kept = [alive, fresh, other_host, users]
    for p in stale + kept:
        if p is not fresh:
            os.utime(p, (old, old))
    write_results(demo_results, tmp_path / "res")
    assert [p for p in stale if os.path.lexists(p)] == []
    assert all(p.exists() for p in kept)
    # atomic_write cleans its folder too
    sub = tmp_path / "sub"
    sub.mkdir()
    p = sub / (files.temporary_prefix("tmp-kneemko", pid=dead_pid) + "abcd1234a.json")
    p.write_text("{")
    os.utime(p, (old, old))
    files.atomic_write_text(sub / "a.json", "{}")
    assert sorted(os.listdir(sub)) == ["a.json"]


def test_previous_results_caught_mid_replace_by_a_kill_are_put_back(demo_results, tmp_path,
                                                                    dead_pid):
    write_results(demo_results, tmp_path / "res")
    moved = tmp_path / (files.temporary_prefix("kneemko-old", pid=dead_pid) + "abcd1234")
    os.rename(tmp_path / "res", moved)  # killed between the two renames
    old = time.time() - 3600
    os.utime(moved, (old, old))
    files.atomic_write_text(tmp_path / "note.json", "{}")  # any later write in the folder
    assert (tmp_path / "res" / MARKER).is_file() and not moved.exists()


def test_atomic_write_temporaries_are_named_with_pid_and_permissions_of_open(tmp_path):
    seen = []

    def write(tmp):
        seen.append(os.path.basename(tmp))
        Path(tmp).write_text("x")

    old = os.umask(0o027)
    try:
        files.atomic_write(tmp_path / "a.txt", write)
    finally:
        os.umask(old)
    assert seen[0].startswith(files.temporary_prefix("tmp-kneemko"))
    assert (tmp_path / "a.txt").stat().st_mode & 0o777 == 0o640


# ---------------------------------------------------------------- reading JSON documents
def test_read_json_refuses_devices_pipes_and_deep_nesting_with_one_message(tmp_path):
    """Before: a marker set linked to /dev/zero read until memory ran out (MemoryError),
    a pipe blocked forever, deep nesting raised RecursionError."""
    zero = tmp_path / "zero.json"
    zero.symlink_to("/dev/zero")
    with pytest.raises(TrialError, match="zero.json.*not a regular file"):
        files.read_json(zero, "marker-set file")
    if hasattr(os, "mkfifo"):
        pipe = tmp_path / "pipe.json"
        os.mkfifo(pipe)
        with pytest.raises(TrialError, match="not a regular file"):
            files.read_json(pipe, "study file")
    deep = tmp_path / "deep.json"
    deep.write_text("[" * 100_000)
    with pytest.raises(TrialError, match="nested too deeply"):
        files.read_json(deep, "study file")
    bom = tmp_path / "bom.json"
    bom.write_text('{"a": 1}', encoding="utf-8-sig")  # as Windows Notepad saves it
    assert files.read_json(bom, "study file") == {"a": 1}


def test_fifos_where_kneemko_looks_for_its_own_files_never_block(tmp_path, capsys):
    """A FIFO as a results marker, a demo marker or the report named by -o blocked the
    command forever (each was opened without the checks read_json makes)."""
    import threading

    from solver.study.results import check_results_folder
    from solver.synthetic.demo import check_demo_folder

    out = tmp_path / "out"
    out.mkdir()
    os.mkfifo(out / ".kneemko-results")
    demo = tmp_path / "demo"
    demo.mkdir()
    os.mkfifo(demo / ".kneemko-demo")
    (demo / "study.json").write_text("{}")
    report = tmp_path / "r.html"
    os.mkfifo(report)
    study = _study_copy(tmp_path / "study")
    outcome = {}

    def attempt():
        for key, call in (("results", lambda: check_results_folder(out, "--out")),
                          ("demo", lambda: check_demo_folder(demo)),
                          ("report", lambda: main(["report", str(study), "-o", str(report)]))):
            try:
                outcome[key] = call()
            except TrialError as err:
                outcome[key] = err

    t = threading.Thread(target=attempt, daemon=True)
    t.start()
    t.join(60)
    assert not t.is_alive(), f"blocked after {sorted(outcome)}"
    assert isinstance(outcome["results"], TrialError)  # not KneeMKO's folder: refused
    assert isinstance(outcome["demo"], TrialError)  # study.json not written by demo
    assert outcome["report"] == 1 and "never" in capsys.readouterr().err
