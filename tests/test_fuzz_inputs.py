"""Mutated input files of every format KneeMKO reads end in success or one TrialError.

528 seeded cases (tests/fuzz_corpus.py builds them; benchmarks/fuzz_inputs.py
runs thousands): C3D, ISB STA .mat and .xml, TRC, reference-pose CSV, study JSON (a
quarter of them through run.prepare and run_study with three cheap models) and
marker-set JSON (assigned to the trial it is meant for, and calibrated when that
trial has a static). Every case runs in a child process with a 2 GB address-space
limit and a time limit, so a crash, a hang or a memory blow-up is reported as such
instead of taking pytest down. Without ../shared/data only the repository's demo
files are mutated: C3D, pose CSV, study and marker-set cases, 334 of the 528.

Besides the seeded cases, :data:`PINNED` replays cases of other seeds that the bigger
run found failing (one per distinct failure), so a fix stays fixed.

A failure prints one line per case (format:case:seed, outcome, exception, stage,
mutation, message, innermost frames); replay one with
``python benchmarks/fuzz_inputs.py --replay FORMAT:CASE:SEED``.
"""

import filecmp
import time

import pytest
from fuzz_corpus import (
    REGRESSION_STUDIES,
    SHARED,
    build,
    distinct,
    failures,
    plan,
    run_cases,
    sources,
    table,
)

SEED = 20261215
#: Cases per format. C3D and ISB .mat cases are the slowest (a guarded child process
#: reads C3D files, and some .mat files), the rest take milliseconds; a third of the
#: trial and marker-set cases also run a study (~0.3 s).
QUOTAS = {"c3d": 24, "isb_mat": 24, "isb_xml": 90, "trc": 80, "poses_csv": 100,
          "study": 130, "marker_set": 80}
#: Cases that failed in benchmarks/fuzz_inputs.py runs (one per signature; each fails on
#: the code of commit 02371a6 or earlier, all fixed since):
#: exact study documents (fuzz_corpus.REGRESSION_STUDIES), and (format, case, seed) from
#: parts of the generator that are kept stable.
PINNED = [("study_regression", k) for k in range(len(REGRESSION_STUDIES))] + [
    ("study", 104, SEED),  # marker_set a link to /dev/zero: MemoryError
    ("study", 148, SEED),  # trial path with a NUL byte: bare ValueError
    ("isb_xml", 213, SEED),  # ISB landmark coordinates as text: bare ValueError
    ("isb_mat", 106, SEED),  # a name element declaring 3.9 GB: allocated by scipy
    ("isb_mat", 43, 7),  # payload flips on which scipy's loadmat segfaults
]
#: Seconds per case: above the readers' own limits for small files (C3D: 5 s + 2 s/MB,
#: ISB .mat: 10 s + 2 s/MB), so a hang they already stop is not blamed on them.
CASE_TIMEOUT = 20.0


def test_mutated_inputs_load_or_raise_trial_error(tmp_path, capsys):
    srcs = sources(SHARED if SHARED.is_dir() else None)
    cases = plan(QUOTAS, srcs)
    assert len(cases) >= (500 if "trc" in srcs else 334)
    cases += [c for c in PINNED if c[0] in srcs or c[0] == "study_regression"]
    t0 = time.perf_counter()
    results = run_cases(cases, seed=SEED, shared=SHARED if SHARED.is_dir() else None,
                        folder=tmp_path, workers=2, timeout=CASE_TIMEOUT, budget=150)
    elapsed = time.perf_counter() - t0
    assert len(results) == len(cases)
    counts = {}
    for r in results:
        counts.setdefault(r["fmt"], {}).setdefault(r["outcome"], 0)
        counts[r["fmt"]][r["outcome"]] += 1
    with capsys.disabled():
        print(f"\ninput fuzz (seed {SEED}, {len(cases)} cases, {elapsed:.0f} s): {counts}")
    bad = failures(results)
    assert not bad, (f"{len(bad)} of {len(results)} mutated inputs did not end in success or "
                     f"a TrialError ({len(distinct(results))} distinct signatures):\n"
                     + table(results))


# ------------------------------------------------------------------- the harness itself
def test_runner_reports_crashes_hangs_memory_and_bare_exceptions(tmp_path):
    """Each misbehaviour of a case is classified, and costs only that case."""
    cases = [("selftest", k) for k in range(9)]
    results = run_cases(cases, seed=SEED, shared=None, folder=tmp_path, workers=1,
                        timeout=2.0, mem_limit=2 << 30)
    got = {r["k"]: r for r in results}
    assert [got[k]["outcome"] for k in range(9)] == [
        "ok", "TrialError", "exception", "crash", "timeout", "memory", "memory",
        "modified_input", "wrote_files"]
    assert got[2]["exc"] == "KeyError" and got[2]["where"][-1].endswith("_selftest")
    assert got[3]["exc"] == "SIGSEGV"
    assert any("_selftest" in w for w in got[4]["where"])  # where it hung
    assert got[5]["exc"] == "MemoryError"
    assert got[6]["exc"] == "TrialError"  # a TrialError hiding a MemoryError still counts
    assert len(failures(results)) == 7


@pytest.mark.parametrize("fmt", ["c3d", "poses_csv", "study", "marker_set"])
def test_cases_are_reproducible_from_the_seed(tmp_path, fmt):
    srcs = sources(None)
    for k in range(12):
        a = build(fmt, k, SEED, tmp_path / "a", srcs)
        b = build(fmt, k, SEED, tmp_path / "b", srcs)
        assert a.note == b.note
        assert filecmp.cmp(a.path, b.path, shallow=False), (fmt, k, a.note)
