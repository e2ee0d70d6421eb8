"""The GUI benchmark's loaded machine (``python -m app.bench_gui --load N``): busy CPU
processes during the measurement, never left behind; and its bytecode cache."""

import json
import os
import signal
import subprocess
import sys
import textwrap
import time

import psutil
import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


def _busy_pids():
    """Pids of this process's busy children (the bench's BUSY_CODE loops)."""
    from app.bench_gui import BUSY_CODE

    out = []
    for child in psutil.Process().children():
        try:
            if BUSY_CODE in child.cmdline():
                out.append(child.pid)
        except (psutil.NoSuchProcess, psutil.ZombieProcess):
            pass
    return out


def _gone(pid, timeout=5.0):
    """Whether ``pid`` has ended (gone, or a zombie nobody reaped) within ``timeout``."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        try:
            if psutil.Process(pid).status() == psutil.STATUS_ZOMBIE:
                return True
        except psutil.NoSuchProcess:
            return True
        time.sleep(0.05)
    return False


def test_busy_processes_use_the_cpu_while_the_block_runs_and_are_gone_after():
    from app.bench_gui import BusyLoad

    with BusyLoad(2, warmup_s=0.3) as busy:
        pids = busy.pids()
        assert len(pids) == 2 and sorted(_busy_pids()) == sorted(pids)
        procs = [psutil.Process(p) for p in pids]
        before = [p.cpu_times().user for p in procs]
        time.sleep(0.6)
        # Each burns CPU (on a shared 2-core machine, at least a fraction of a core).
        assert all(p.cpu_times().user - b > 0.05 for p, b in zip(procs, before))
    assert all(_gone(p, timeout=0.5) for p in pids)
    assert _busy_pids() == []


def test_busy_processes_are_killed_when_the_measurement_raises():
    from app.bench_gui import BusyLoad

    with pytest.raises(RuntimeError, match="measurement failed"):
        with BusyLoad(1, warmup_s=0.0) as busy:
            pids = busy.pids()
            raise RuntimeError("measurement failed")
    assert pids and all(_gone(p, timeout=0.5) for p in pids)


PARENT = textwrap.dedent("""
    import sys, time
    from app.bench_gui import BusyLoad
    with BusyLoad(1, warmup_s=0.0) as busy:
        print(busy.pids()[0], flush=True)
        time.sleep(60)
""")


def test_a_busy_process_ends_by_itself_when_its_parent_is_killed():
    # SIGKILL runs no finally block: the busy process must notice its parent is gone.
    parent = subprocess.Popen([sys.executable, "-c", PARENT], cwd=ROOT, text=True,
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    try:
        pid = int(parent.stdout.readline())
        assert psutil.Process(pid).status() != psutil.STATUS_ZOMBIE
    finally:
        parent.send_signal(signal.SIGKILL)
        parent.wait(10)
    assert _gone(pid, timeout=5.0)


def _fake_child(start, full):
    out = {"start_to_demo_loaded_s": start, "start_phases_s": {"first paint": start},
           "prepare_s": 0.5, "prepare_started_s": 0.4, "process_spawn_counted": True,
           "after_start_s": {"deferred panels built": start + 0.3}}
    if full:
        out.update({"elastic_resolve_redraw_ms": 90.0, "elastic_resolve_runs_ms": [90.0],
                    "elastic_resolve_parts_ms": {"total": 90.0},
                    "cancel_to_gui_idle_s": 0.01, "cancel_to_worker_stopped_s": 0.02})
    return json.dumps(out)


def test_run_with_load_measures_every_start_among_busy_processes(monkeypatch):
    import app.bench_gui as bench

    monkeypatch.setattr(bench, "LOAD_WARMUP_S", 0.2)
    seen = []

    def fake_run(cmd, env, **kwargs):
        seen.append(_busy_pids())
        line = _fake_child(2.0, env[bench.ENV_MODE] == "full")
        return subprocess.CompletedProcess(cmd, 0, stdout=line + "\n", stderr="")

    monkeypatch.setattr(subprocess, "run", fake_run)
    r = bench.run(load=2)
    assert len(seen) == 3 and all(len(pids) == 2 for pids in seen)
    assert seen[0] == seen[1] == seen[2]  # the same busy processes, from before to after
    assert _busy_pids() == [] and all(_gone(p, timeout=0.5) for p in seen[0])
    assert r["load"] == {"busy_processes": 2, "cpus": os.cpu_count()}
    assert len(r["load_average"]["during"]) == 3
    assert r["after_start_s"] == {"deferred panels built": 2.3}


def test_a_failed_start_under_load_leaves_no_busy_process(monkeypatch):
    import app.bench_gui as bench

    monkeypatch.setattr(bench, "LOAD_WARMUP_S", 0.0)

    def fake_run(cmd, env, **kwargs):
        raise subprocess.TimeoutExpired(cmd, 600)

    monkeypatch.setattr(subprocess, "run", fake_run)
    with pytest.raises(subprocess.TimeoutExpired):
        bench.run(load=2)
    assert _busy_pids() == []


def test_where_no_bytecode_may_be_written_one_unmeasured_start_fills_a_cache(monkeypatch):
    import app.bench_gui as bench

    monkeypatch.setenv("PYTHONDONTWRITEBYTECODE", "1")
    calls = []

    def fake_run(cmd, env, **kwargs):
        calls.append(dict(env))
        assert os.path.isdir(env["PYTHONPYCACHEPREFIX"])
        line = _fake_child(2.0 + len(calls), env[bench.ENV_MODE] == "full")
        return subprocess.CompletedProcess(cmd, 0, stdout=line + "\n", stderr="")

    monkeypatch.setattr(subprocess, "run", fake_run)
    r = bench.run(bytecode_cache=True)
    assert [c[bench.ENV_MODE] for c in calls] == ["start", "start", "start", "full"]
    assert len({c["PYTHONPYCACHEPREFIX"] for c in calls}) == 1
    assert not any("PYTHONDONTWRITEBYTECODE" in c for c in calls)
    assert r["start_runs_s"] == [4.0, 5.0, 6.0]  # the first (warm-up) start not counted
    assert "cached" in r["bytecode"]
    assert not os.path.exists(calls[0]["PYTHONPYCACHEPREFIX"])  # removed at the end


def test_without_the_cache_the_environment_is_left_as_it_is(monkeypatch):
    import app.bench_gui as bench

    monkeypatch.setenv("PYTHONDONTWRITEBYTECODE", "1")
    calls = []

    def fake_run(cmd, env, **kwargs):
        calls.append(dict(env))
        line = _fake_child(2.0, env[bench.ENV_MODE] == "full")
        return subprocess.CompletedProcess(cmd, 0, stdout=line + "\n", stderr="")

    monkeypatch.setattr(subprocess, "run", fake_run)
    r = bench.run()
    assert len(calls) == 3 and all(c["PYTHONDONTWRITEBYTECODE"] == "1" for c in calls)
    assert not any("PYTHONPYCACHEPREFIX" in c for c in calls)
    assert "environment" in r["bytecode"]


def test_the_command_line_refuses_a_negative_load():
    proc = subprocess.run([sys.executable, "-m", "app.bench_gui", "--load", "-1"], cwd=ROOT,
                          capture_output=True, text=True, timeout=60,
                          env={k: v for k, v in os.environ.items()
                               if k != "KNEEMKO_BENCH_GUI"})
    assert proc.returncode != 0 and "--load must be >= 0" in proc.stderr
    assert proc.stdout == ""
