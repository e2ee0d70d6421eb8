"""Fuzz every input format KneeMKO reads with thousands of seeded mutated files.

The bigger run of ``tests/test_fuzz_inputs.py`` (same generator, tests/fuzz_corpus.py).
Each case runs in a child process (a pool of ``--workers`` children) with an
address-space limit and a time limit; crashes, hangs and memory blow-ups are counted
and the run goes on. Prints counts per format and outcome, and the distinct failure
signatures (format, outcome, exception type, where it was raised) with one case each.

Usage::

    .venv/bin/python benchmarks/fuzz_inputs.py [--cases 3000] [--seed 20261215]
    .venv/bin/python benchmarks/fuzz_inputs.py --replay isb_xml:213[:SEED] [--keep DIR]

``--replay`` rebuilds one case, says how it was made and runs it in this process
(under the same memory limit), printing the full traceback.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
import traceback
from collections import Counter
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import fuzz_corpus as fc  # noqa: E402

#: Share of the cases per format (renormalised over the formats that have sources).
WEIGHTS = {"c3d": 0.06, "isb_mat": 0.10, "isb_xml": 0.14, "trc": 0.17, "poses_csv": 0.17,
           "study": 0.20, "marker_set": 0.16}
OUTCOMES = ("ok", "TrialError", "exception", "crash", "timeout", "memory", "modified_input",
            "wrote_files", "generator", "not_run")


def quotas(n, srcs, only=None):
    w = {f: WEIGHTS[f] for f in WEIGHTS if f in srcs and (not only or f in only)}
    total = sum(w.values())
    q = {f: int(round(n * v / total)) for f, v in w.items()}
    return q


def report(results, seed, elapsed, out=sys.stdout):
    by = Counter((r["fmt"], r["outcome"]) for r in results)
    fmts = [f for f in fc.FORMATS if any(r["fmt"] == f for r in results)]
    # The six main outcomes always; the harness's own (generator, not_run...) when present.
    cols = [o for o in OUTCOMES if o in OUTCOMES[:6] or any(r["outcome"] == o for r in results)]
    print(f"\n{len(results)} cases, seed {seed}, {elapsed:.0f} s", file=out)
    print(f"{'format':<11}" + "".join(f"{c:>12}" for c in cols) + f"{'total':>8}", file=out)
    for f in fmts:
        print(f"{f:<11}" + "".join(f"{by[(f, c)]:>12}" for c in cols)
              + f"{sum(by[(f, c)] for c in cols):>8}", file=out)
    print(f"{'all':<11}" + "".join(f"{sum(by[(f, c)] for f in fmts):>12}" for c in cols)
          + f"{len(results):>8}", file=out)
    slow = sorted(results, key=lambda r: -r["seconds"])[:3]
    peak = max(results, key=lambda r: r["peak_mb"]) if results else None
    if results:
        print("slowest: " + ", ".join(f"{r['fmt']}:{r['k']} {r['seconds']:.1f} s"
                                      for r in slow), file=out)
        print(f"largest peak resident size: {peak['peak_mb']:.0f} MB "
              f"({peak['fmt']}:{peak['k']})", file=out)
    sigs = fc.distinct(results)
    print(f"\n{len(sigs)} distinct failure signatures", file=out)
    for (fmt, outcome, exc, where), (n, r) in sorted(sigs.items(), key=lambda x: -x[1][0]):
        print(f"- [{n}x] {fmt} {outcome} {exc} at {where}\n"
              f"    e.g. --replay {r['fmt']}:{r['k']}:{r['seed']} ({r['source']}: "
              f"{r['note'][:100]})\n"
              f"    stage {r['stage'] or '?'}: {r['msg'][:200]}\n"
              f"    frames: {' -> '.join(r['where'])}", file=out)


def replay(spec, seed, keep, mem_gb, shared):
    import resource

    fmt, k, *rest = spec.split(":")
    seed = int(rest[0]) if rest else seed
    folder = Path(keep) if keep else Path(tempfile.mkdtemp(prefix="kneemko-fuzz-"))
    srcs = fc.sources(shared)
    case = fc.build(fmt, int(k), seed, folder / "cases", srcs)
    if fmt in ("study", "study_regression"):
        import shutil

        for p in fc.DEMO.iterdir():
            if p.is_file() and p.name != "__init__.py":
                shutil.copy(p, folder / "cases" / "demo" / p.name)
    print(f"case {fmt}:{k} (seed {seed}): {case.source}: {case.note}\nfile: {case.path}")
    resource.setrlimit(resource.RLIMIT_AS, (mem_gb << 30, mem_gb << 30))
    stage = [""]
    try:
        fc.run_entry(case, shared, stage)
        print(f"ok (stage {stage[0]})")
    except Exception:  # noqa: BLE001 - printed for the reader
        print(f"raised in stage {stage[0]}:")
        traceback.print_exc()


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cases", type=int, default=3000)
    ap.add_argument("--seed", type=int, default=20261215)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--timeout", type=float, default=20.0, help="seconds per case")
    ap.add_argument("--mem-gb", type=int, default=2, help="RLIMIT_AS of each child (GB)")
    ap.add_argument("--formats", nargs="*", help=f"some of {', '.join(fc.FORMATS)}")
    ap.add_argument("--budget", type=float, default=None, help="seconds for the whole run")
    ap.add_argument("--no-shared", action="store_true", help="ignore ../shared/data")
    ap.add_argument("--json", help="write every case's result to this file")
    ap.add_argument("--replay", help="FORMAT:INDEX[:SEED]: rebuild one case, run it here")
    ap.add_argument("--keep", help="folder for --replay's files (default: a temporary one)")
    a = ap.parse_args(argv)
    shared = None if a.no_shared or not fc.SHARED.is_dir() else fc.SHARED
    if a.replay:
        replay(a.replay, a.seed, a.keep, a.mem_gb, shared)
        return 0
    srcs = fc.sources(shared)
    cases = fc.plan(quotas(a.cases, srcs, a.formats), srcs)
    done = Counter()

    def progress(r):
        done[r["outcome"]] += 1
        n = sum(done.values())
        if n % 100 == 0 or n == len(cases):
            print(f"  {n}/{len(cases)} {dict(done)}", file=sys.stderr, flush=True)

    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="kneemko-fuzz-") as tmp:
        results = fc.run_cases(cases, seed=a.seed, shared=shared, folder=tmp,
                               workers=a.workers, timeout=a.timeout,
                               mem_limit=a.mem_gb << 30, budget=a.budget, progress=progress)
    report(results, a.seed, time.perf_counter() - t0)
    if a.json:
        Path(a.json).write_text(json.dumps(results, indent=1))
    return 1 if fc.failures(results) else 0


if __name__ == "__main__":
    sys.exit(main())
