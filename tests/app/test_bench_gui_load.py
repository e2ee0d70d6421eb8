"""The GUI benchmark says how loaded the machine was beside its wall times."""

import io
import json
import os
import subprocess


def _child(start, full):
    out = {"start_to_demo_loaded_s": start, "start_phases_s": {"first paint": start},
           "prepare_s": 0.5, "prepare_started_s": 0.4, "process_spawn_counted": True}
    if full:
        out.update({"elastic_resolve_redraw_ms": 90.0, "elastic_resolve_runs_ms": [90.0],
                    "elastic_resolve_parts_ms": {"total": 90.0},
                    "cancel_to_gui_idle_s": 0.01, "cancel_to_worker_stopped_s": 0.02})
    return json.dumps(out)


def test_the_load_average_before_and_after_is_reported_and_printed(monkeypatch):
    import app.bench_gui as bench

    loads = iter([(3.5, 2.25, 1.0), (4.0, 2.5, 1.125)])
    monkeypatch.setattr(os, "getloadavg", lambda: next(loads))

    def fake_run(cmd, env, **kwargs):
        line = _child(2.0, env[bench.ENV_MODE] == "full")
        return subprocess.CompletedProcess(cmd, 0, stdout=line + "\n", stderr="")

    monkeypatch.setattr(subprocess, "run", fake_run)
    r = bench.run()
    assert r["load_average"] == {"before": [3.5, 2.25, 1.0], "after": [4.0, 2.5, 1.12]}
    text = io.StringIO()
    bench._print_summary(r, out=text)
    assert text.getvalue().splitlines()[0] == (
        "load average (1, 5, 15 min) before: 3.50, 2.25, 1.00; after: 4.00, 2.50, 1.12")


def test_no_load_average_on_a_system_without_one(monkeypatch):
    import app.bench_gui as bench

    def no_load():
        raise OSError("no load average")

    monkeypatch.setattr(os, "getloadavg", no_load)
    assert bench._load_average() is None
