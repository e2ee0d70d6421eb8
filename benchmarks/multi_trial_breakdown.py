"""Where the time of a multi-trial run on local dask workers goes (issue 13).

    .venv/bin/python benchmarks/multi_trial_breakdown.py [--runs N] [--workers K]
                                                         [--synthetic]

Runs the benchmark's study (:mod:`multi_trial_speed`) once on K local workers and prints:
the CPU seconds of every process (this one, which also runs the scheduler, and each
worker and nanny), the wall time of the cluster's start, of the tasks and of the close,
and a task timeline from the scheduler's task stream (per kind of task: count, compute
seconds, transfer and deserialisation seconds; per worker: busy and idle seconds, when
its first task started and its last ended).
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from collections import defaultdict
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))


def _cpu(proc):
    t = proc.cpu_times()
    return t.user + t.system


#: The task functions of multi_trial, timed one by one (CPU and wall seconds).
TASKS = ("_prepare_task", "_model_task", "_sample_task", "_sensitivity_task", "_sweep_task")


def _timed(kind, fn, log):
    """``fn`` recording (kind, CPU s, wall s) of each call: in ``log`` here, in a list
    on the worker when it runs on one (fetched with Client.run)."""

    def task(*args, **kw):
        c, t = time.process_time(), time.perf_counter()
        out = fn(*args, **kw)
        rec = (kind, time.process_time() - c, time.perf_counter() - t)
        try:
            from distributed import get_worker

            get_worker().__dict__.setdefault("_bench", []).append(rec)
        except ValueError:  # not on a worker
            log.append(rec)
        return out

    return task


def _thread_cpu():
    """{thread name: CPU s} of this process's Python threads (others: "other")."""
    import threading

    import psutil

    names = {t.native_id: t.name for t in threading.enumerate()}
    out = defaultdict(float)
    for t in psutil.Process().threads():
        out[names.get(t.id, "other")] += t.user_time + t.system_time
    return dict(out)


def _per_kind(records):
    d = defaultdict(lambda: [0, 0.0, 0.0])
    for kind, cpu, wall in records:
        d[kind][0] += 1
        d[kind][1] += cpu
        d[kind][2] += wall
    return d


def main(argv=None):
    import multi_trial_speed as mts
    import psutil

    from solver.joint_models import MODELS
    from solver.study import multi_trial as mt
    from solver.trials import isb_sta

    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--runs", type=int, default=511)
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--synthetic", action="store_true")
    p.add_argument("--serial", action="store_true", help="also the serial run's tasks")
    p.add_argument("--timeline", action="store_true", help="every task, per worker")
    a = p.parse_args(argv)
    box = {}
    real_client = mt._client

    def client(workers, scheduler):
        t0 = time.perf_counter()
        c, cluster = real_client(workers, scheduler)
        box["start_s"] = time.perf_counter() - t0
        c.get_task_stream()  # installs the scheduler's task stream plugin from now on
        real_close = c.close

        def close(*args, **kw):
            t1 = time.perf_counter()
            box["stream"] = c.get_task_stream(start=0)
            box["procs"] = {}
            me = psutil.Process()
            for ch in me.children(recursive=True):
                try:
                    box["procs"][ch.pid] = (" ".join(ch.cmdline()[-3:])[:60], _cpu(ch))
                except psutil.Error:
                    pass
            box["threads"] = c.run(_thread_cpu)
            box["tasks"] = [r for v in c.run(lambda dask_worker: getattr(
                dask_worker, "_bench", [])).values() for r in v]
            box["client_cpu_before_close"] = _cpu(me)
            box["t_close"] = t1
            return real_close(*args, **kw)

        c.close = close
        return c, cluster

    mt._client = client
    log = []
    for name in TASKS:
        setattr(mt, name, _timed(name.strip("_").removesuffix("_task"), getattr(mt, name), log))
    models = list(MODELS)
    with tempfile.TemporaryDirectory() as tmp:
        files = None if a.synthetic else mts.isb_files()
        if files is None:
            files = mts.synthetic_files(tmp)
        me = psutil.Process()
        if a.serial:
            es = mts.entries(files, a.runs, models)
            isb_sta._PROBED.clear()
            c0, t0 = _cpu(me), time.perf_counter()
            mt.run_many(es, workers=1)
            print(f"serial: {time.perf_counter() - t0:.2f} s wall, {_cpu(me) - c0:.2f} CPU s; "
                  "tasks (n, CPU s, wall s):")
            for kind, (n, cpu, w) in sorted(_per_kind(log).items()):
                print(f"  {kind:12s} n={n:3d} CPU {cpu:6.2f} wall {w:6.2f}")
        es = mts.entries(files, a.runs, models)
        isb_sta._PROBED.clear()  # as a new command (and the serial run) probes them
        ch0 = os.times()
        c0, t0 = _cpu(me), time.perf_counter()
        res = mt.run_many(es, workers=a.workers)
        wall = time.perf_counter() - t0
        c_end = _cpu(me)
        time.sleep(0.5)
        ch1 = os.times()
        reaped = (ch1.children_user + ch1.children_system - ch0.children_user
                  - ch0.children_system)
        left = me.children(recursive=True)
    assert not res.errors, res.errors
    print(f"wall {wall:.2f} s; cluster start {box['start_s']:.2f} s; close "
          f"{t0 + wall - box['t_close']:.2f} s")
    print(f"this process (client + scheduler): {box['client_cpu_before_close'] - c0:.2f} CPU s "
          f"until close, {c_end - c0:.2f} in all")
    print(f"  ended children (os.times): {reaped:.2f} CPU s; still alive: {left}")
    for pid, (cmd, cpu) in box["procs"].items():
        print(f"  child {pid}: {cpu:6.2f} CPU s  {cmd}")
    for w, d in box["threads"].items():
        print(f"  worker {w} threads: " + ", ".join(
            f"{n} {c:.2f}" for n, c in sorted(d.items(), key=lambda kv: -kv[1])))
    print("  this process's threads: " + ", ".join(
        f"{n} {c:.2f}" for n, c in sorted(_thread_cpu().items(), key=lambda kv: -kv[1])))
    print("tasks in the workers (n, CPU s, wall s):")
    for kind, (n, cpu, w) in sorted(_per_kind(box["tasks"]).items()):
        print(f"  {kind:12s} n={n:3d} CPU {cpu:6.2f} wall {w:6.2f}")
    stream = box["stream"]
    if not stream:
        return
    t_first = min(s["start"] for r in stream for s in r["startstops"])
    kinds = defaultdict(lambda: defaultdict(float))
    workers = defaultdict(list)
    for r in stream:
        kind = r["key"].split("-")[0]
        kinds[kind]["n"] += 1
        for s in r["startstops"]:
            kinds[kind][s["action"]] += s["stop"] - s["start"]
            if s["action"] == "compute":
                workers[r["worker"]].append((s["start"], s["stop"], r["key"]))
    print("tasks (seconds summed over tasks):")
    for kind, d in sorted(kinds.items()):
        extra = ", ".join(f"{k} {v:.2f}" for k, v in d.items() if k not in ("n", "compute"))
        print(f"  {kind:12s} n={int(d['n']):3d} compute {d['compute']:6.2f}  {extra}")
    t_start_rel = box["t_close"] - t0
    for w, spans in workers.items():
        spans.sort()
        busy = sum(b - a_ for a_, b, _ in spans)
        first, last = spans[0][0], spans[-1][1]
        gaps = [spans[i + 1][0] - spans[i][1] for i in range(len(spans) - 1)]
        if a.timeline:
            for b, e, key in spans:
                print(f"    {b - t_first:7.2f} {e - t_first:7.2f}  {key.rsplit('-', 1)[0]}")
        print(f"  worker {w}: busy {busy:.2f} s, idle between tasks {sum(gaps):.2f} s "
              f"(largest {max(gaps, default=0):.2f}), first task at +{first - t_first:.2f} s, "
              f"last ends +{last - t_first:.2f} s")
    print(f"  first task starts {t_first - (time.time() - (time.perf_counter() - t0))}"
          f" (epoch delta, rough); close at +{t_start_rel:.2f} s from run_many's start")


if __name__ == "__main__":
    main()
