"""GUI timings for ``kneemko bench`` (measured, never asserted in tests).

``python -m app.bench_gui`` starts the application :data:`START_RUNS` times, each in a
fresh process started the way ``kneemko`` starts it (:func:`app.main.start_window`:
the demo prepared while the window is built), and prints one JSON object with the
medians: start to the demo loaded (from the moment the process was spawned to the
window painted with the demo), and, in the last process, the elastic re-solve plus
redraw after a change of w (median of :data:`W_VALUES`) and Cancel to idle during a
sensitivity run. Each start is split into its phases (imports, each panel built, the
demo's preparation in its worker, the first paint) and each re-solve into its parts
(the coalescing timer and the worker's start, solve(), delivery to the GUI thread,
agreement, the panels' handlers of the result, painting what changed). A re-solve ends
when the changed panels have painted; a forced repaint of the whole window after it
(which the bench before issue 12 counted) is reported apart. ``start_cpu_s``, the
process's CPU time to the demo loaded, compares two versions on a busy machine better
than the wall times do.

Each process autosaves into a temporary session folder of its own and keeps its Qt
settings (recent files, window layout) in a temporary folder, both removed at the end:
the user's autosaves (and a crashed window's work waiting there to be recovered) and
settings are never touched.

``--load N`` measures "on a loaded machine": N busy processes (pure Python loops, one
core each) run from before the first start to after the last, and the load average is
sampled after each start. They are killed at the end, and each also ends by itself when
this process dies (it watches its parent) or after :data:`LOAD_MAX_S`, so none is ever
left behind.
"""

from __future__ import annotations

import json
import os
import sys
import time

T0 = time.perf_counter()
#: Environment of a measuring child: "start" (start only) or "full".
ENV_MODE = "KNEEMKO_BENCH_GUI"
#: Environment: ``time.time()`` when the parent spawned the child.
ENV_SPAWNED = "KNEEMKO_BENCH_GUI_SPAWNED"
START_RUNS = 3
#: w values of the re-solves (each a change from the one before).
W_VALUES = (2e-8, 5e-9, 1e-8, 3e-8, 1e-8, 2e-8, 5e-9, 3e-8, 1.5e-8)
START_GOAL_S = 3.0
RESOLVE_GOAL_MS = 100.0
CANCEL_GOAL_S = 0.5
#: Seconds the busy processes of ``--load`` run before the first start (their own start).
LOAD_WARMUP_S = 1.0
#: A busy process ends by itself after this long, whatever happens to its parent.
LOAD_MAX_S = 1800.0
#: One busy process: a pure Python loop while its parent lives (argv: parent pid, seconds).
BUSY_CODE = (
    "import os, sys, time\n"
    "parent, end = int(sys.argv[1]), time.monotonic() + float(sys.argv[2])\n"
    "while os.getppid() == parent and time.monotonic() < end:\n"
    "    for _ in range(100000):\n"
    "        pass\n"
)


def _median(values):
    v = sorted(values)
    n = len(v)
    return v[n // 2] if n % 2 else 0.5 * (v[n // 2 - 1] + v[n // 2])


class _Clock:
    """Seconds since the process was spawned (its parent's time), else since import."""

    def __init__(self):
        spawned = os.environ.get(ENV_SPAWNED)
        now = time.perf_counter()
        since = time.time() - float(spawned) if spawned else now - T0
        # perf_counter is steadier than time.time(); ``since`` ties it to the spawn.
        self.zero = now - since
        self.marks = [("python started, bench imported", self.now())]

    def now(self):
        return time.perf_counter() - self.zero

    def mark(self, name):
        self.marks.append((name, self.now()))

    def phases(self):
        """Durations (s) between consecutive marks, by the name of the later one."""
        out, prev = {}, 0.0
        for name, t in self.marks:
            out[name] = out.get(name, 0.0) + t - prev
            prev = t
        return out


def main():
    """One measurement in this process; prints its JSON object."""
    import tempfile

    with tempfile.TemporaryDirectory(prefix="kneemko-bench-session-") as folder:
        # Qt settings (recent files, last folder, layout) stay out of the user's.
        os.environ["XDG_CONFIG_HOME"] = os.path.join(folder, "config")
        if os.environ.get(ENV_MODE) == "start":
            _bench(folder, full=False)
        else:
            _bench(folder)


def _wait(signal, timeout=120.0, condition=None, already=None):
    """Run the event loop until ``signal`` (with ``condition(*args)``) or ``already()``."""
    from PySide6.QtCore import QEventLoop, QTimer

    if already is not None and already():
        return True
    loop = QEventLoop()
    done = {"hit": False}

    def hit(*args):
        if condition is None or condition(*args):
            done["hit"] = True
            loop.quit()

    signal.connect(hit)
    QTimer.singleShot(int(timeout * 1000), loop.quit)
    loop.exec()
    signal.disconnect(hit)
    return done["hit"]


def _until(condition, timeout=60.0):
    """Run the event loop until ``condition()`` (checked every 5 ms); whether it came."""
    from PySide6.QtCore import QEventLoop, QTimer

    loop, poll = QEventLoop(), QTimer()
    end = time.monotonic() + timeout
    poll.timeout.connect(lambda: (condition() or time.monotonic() > end) and loop.quit())
    poll.start(5)
    if not condition():
        loop.exec()
    poll.stop()
    return condition()


def _after_start(win, clock):
    """When the work left for after the first paint was done (not part of the start):
    the panels built then (the 3D scene, the curves) and the automatic w, whose worker's
    solves are the first to load the solver's compiled kernel."""
    out = {}
    panels = getattr(win.panels, "pending", None)
    if panels is not None and _until(lambda: not panels()):
        out["deferred panels built"] = clock.now()
    if _until(lambda: not win.state.auto_w_pending):
        out["automatic w computed (compiled kernel loaded)"] = clock.now()
    return out


def _instrument(clock, parts):
    """Wrap the steps a start and a re-solve go through, to time them (this process only).

    ``parts`` collects (name, start, end) tuples in ``clock``'s time; solve() and the
    preparation run in worker threads (perf_counter is process-wide).
    """
    import app.state as state_module
    import solver.solve as solve_module

    def timed(name, fn):
        def wrapper(*args, **kwargs):
            t = clock.now()
            try:
                return fn(*args, **kwargs)
            finally:
                parts.append((name, t, clock.now()))
        return wrapper

    state_module.prepare = timed("prepare", state_module.prepare)
    # run_models imports solve() from solver.solve when called: the wrapper is used.
    solve_module.solve = timed("solve", solve_module.solve)
    cls = state_module.StudyState
    # Before any StudyState exists: its connections bind these wrappers.
    cls._on_done = timed("on_done", cls._on_done)
    cls._agree = timed("agree", cls._agree)


def _bench(session_folder, full=True):
    clock = _Clock()
    parts = []
    from .environment import demo_study_path, headless_environment

    headless_environment()
    from PySide6.QtCore import QSettings
    from PySide6.QtWidgets import QApplication  # noqa: F401 - timed apart

    for fmt in (QSettings.NativeFormat, QSettings.IniFormat):  # not the user's settings
        QSettings.setPath(fmt, QSettings.UserScope, os.path.join(session_folder, "config"))
    clock.mark("Qt imported")
    import app.state  # noqa: F401 - solver, scipy: timed apart

    clock.mark("solver and state imported")
    _instrument(clock, parts)
    from .main import start_window

    def step(name):
        clock.mark(name)
        if name == "main window imported":
            import app.main_window as mw

            make = mw._make_panel

            def make_panel(key, *args, **kwargs):
                panel = make(key, *args, **kwargs)
                clock.mark(f"panel {key}")
                return panel

            mw._make_panel = make_panel

    app, win, early = start_window(demo_study_path(), session_folder=session_folder,
                                   on_step=step)
    win.autosave.start()  # as kneemko does: its session lock and first save are part of it
    # The window builds its deferred panels (the 3D scene, the curves) once it has
    # painted the demo: the first such build is the end of the start when it comes
    # before the bench's own turn of the event loop below.
    painted = []
    build_next = getattr(win.panels, "build_next", None)
    if build_next is not None:
        def first_build():
            if not painted:
                painted.append((clock.now(), time.process_time()))
            return build_next()

        win.panels.build_next = first_build
    win.show()
    clock.mark("window shown")
    s = win.state
    if not early:
        win.open_path(demo_study_path())
    if not _wait(s.sig_study_loaded, already=lambda: s.prepared is not None):
        raise RuntimeError("the demo study did not load within 120 s")
    done = [p for p in parts if p[0] == "on_done"]
    if done:  # the loop ran the window's first events, then the prepared study came
        clock.marks.append(("events before the prepared demo came", done[0][1]))
        clock.marks.append(("panels filled with the demo", done[0][2]))
    clock.mark("rest of that event loop iteration")
    if not painted:
        app.processEvents()  # the first paint of the loaded window
    t_loaded, cpu_loaded = painted[0] if painted else (clock.now(), time.process_time())
    # Panels built after the paint are not part of the start.
    clock.marks = [m for m in clock.marks if m[1] <= t_loaded]
    clock.marks.append(("first paint", t_loaded))
    clock.marks.sort(key=lambda m: m[1])
    prep = [p for p in parts if p[0] == "prepare"]
    out = {"start_to_demo_loaded_s": t_loaded, "start_cpu_s": cpu_loaded,
           "start_phases_s": clock.phases(),
           "prepare_s": prep[0][2] - prep[0][1] if prep else None,
           "prepare_started_s": prep[0][1] if prep else None,
           "process_spawn_counted": bool(os.environ.get(ENV_SPAWNED)),
           "after_start_s": _after_start(win, clock)}
    if full:
        out.update(_resolve_and_cancel(app, win, clock, parts))
    win.close()
    print(json.dumps(out))


def _resolve_and_cancel(app, win, clock, parts):
    s = win.state
    pending = set(s.models())

    def all_solved(code):
        # Counted in the condition: several results can arrive in one loop iteration,
        # and waiting for them one by one lost all but the first (a 120 s time-out).
        pending.discard(code)
        return not pending

    s.run_models()
    _wait(s.sig_result, timeout=300.0, condition=all_solved)
    app.processEvents()
    rows = _resolves(app, win, clock, parts)
    # The same with the 3D scene and the curves in front, the scene showing the elastic
    # model: what a user watching the knee while changing w waits for.
    win.docks["view"].raise_()
    scene = win.panels.get("scene")
    if hasattr(scene, "show_model"):
        scene.show_model("elastic")
    for _ in range(3):
        app.processEvents()
    view_rows = _resolves(app, win, clock, parts)
    s.run_sensitivity(runs=511)
    time.sleep(1.0)
    app.processEvents()
    t = time.perf_counter()
    s.cancel()
    app.processEvents()
    t_gui_idle = time.perf_counter() - t
    s.runner.wait(30000)
    t_thread_stop = time.perf_counter() - t
    keys = [k for k in rows[0] if all(k in r for r in rows)]
    view_keys = [k for k in view_rows[0] if all(k in r for r in view_rows)]
    return {"elastic_resolve_redraw_ms": _median([r["total"] for r in rows]),
            "elastic_resolve_runs_ms": [r["total"] for r in rows],
            "elastic_resolve_parts_ms": {k: _median([r[k] for r in rows]) for k in keys},
            "elastic_resolve_redraw_view_ms": _median([r["total"] for r in view_rows]),
            "elastic_resolve_view_runs_ms": [r["total"] for r in view_rows],
            "elastic_resolve_view_parts_ms": {k: _median([r[k] for r in view_rows])
                                              for k in view_keys},
            "cancel_to_gui_idle_s": t_gui_idle, "cancel_to_worker_stopped_s": t_thread_stop}


def _resolves(app, win, clock, parts):
    """One elastic re-solve and redraw per value of :data:`W_VALUES`, split in parts (ms)."""
    s = win.state
    rows = []
    for w in W_VALUES:
        del parts[:]
        t = clock.now()
        s.set_w(w, record=False)
        _wait(s.sig_result, condition=lambda code: code == "elastic")
        t_handled = clock.now()
        app.processEvents()  # the panels paint what changed: the user sees the result
        app.processEvents()  # (and whatever that painting posted)
        t_end = clock.now()
        # Not part of the re-solve: every widget painted again, changed or not (the
        # bench before issue 12 counted it).
        win.repaint()
        t_forced = clock.now() - t_end
        solve = [p for p in parts if p[0] == "solve"]
        done = [p for p in parts if p[0] == "on_done"]
        agree = sum(p[2] - p[1] for p in parts if p[0] == "agree")
        row = {"total": t_end - t, "paint": t_end - t_handled,
               "forced_full_repaint_not_counted": t_forced}
        if solve and done:
            (_, s0, s1), (_, d0, d1) = solve[-1], done[-1]
            row.update({"timer_and_worker_start": s0 - t, "solve": s1 - s0,
                        "to_gui_thread": d0 - s1, "agreement": agree,
                        "result_handlers": d1 - d0 - agree, "after_handlers": t_handled - d1})
        rows.append({k: v * 1e3 for k, v in row.items()})
    return rows


class BusyLoad:
    """``n`` busy CPU processes while the ``with`` block runs (``--load``).

    Each is a pure Python loop (no BLAS, no I/O: one core's worth of work at normal
    priority, as another user's job). They are killed on leaving the block, whatever
    raised; a busy process also ends by itself when its parent dies (SIGKILL included:
    it checks its parent every few milliseconds) or after ``max_s`` seconds.
    """

    def __init__(self, n, warmup_s=None, max_s=None):
        self.n = int(n)
        self.warmup_s = LOAD_WARMUP_S if warmup_s is None else warmup_s
        self.max_s = LOAD_MAX_S if max_s is None else max_s
        self.procs = []

    def __enter__(self):
        import subprocess

        try:
            for _ in range(self.n):
                self.procs.append(subprocess.Popen(
                    [sys.executable, "-c", BUSY_CODE, str(os.getpid()), repr(self.max_s)],
                    stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                    stderr=subprocess.DEVNULL))
        except BaseException:
            self.stop()
            raise
        if self.procs:
            time.sleep(self.warmup_s)  # their interpreters started: the load is there
        return self

    def __exit__(self, *exc):
        self.stop()
        return False

    def pids(self):
        return [p.pid for p in self.procs]

    def stop(self):
        """Kill and reap every busy process (idempotent)."""
        for p in self.procs:
            if p.poll() is None:
                p.kill()
        for p in self.procs:
            p.wait()
        self.procs = []


def run(runs=START_RUNS, timeout=600.0, load=0, bytecode_cache=False):
    """Start ``runs`` fresh processes (the last also times re-solves and Cancel).

    Parameters
    ----------
    runs : int
        Fresh processes started; the median of their starts is reported.
    timeout : float
        Seconds a process may take.
    load : int
        Busy CPU processes (:class:`BusyLoad`) running during the measurement: 2 on a
        2-core machine is "a loaded machine".
    bytecode_cache : bool
        Where the environment forbids writing .pyc files (``PYTHONDONTWRITEBYTECODE``),
        measure starts that read compiled modules as an installed copy does (one
        unmeasured start fills a temporary cache; ``python -m app.bench_gui`` does, unless
        ``--no-bytecode-cache``); False: as the environment is.

    Returns
    -------
    dict
        The medians and each run's numbers, or ``{"skipped": why}``. ``load_average``
        holds the load average before the busy processes started, after the last run
        (before they were killed) and, with ``load``, after each run ("during").
    """
    import tempfile

    with tempfile.TemporaryDirectory(prefix="kneemko-bench-pycache-") as cache:
        base = dict(os.environ)
        if not base.get("DISPLAY"):
            base.setdefault("QT_QPA_PLATFORM", "offscreen")
        bytecode = "the environment's (__pycache__ beside the sources)"
        if base.get("PYTHONDONTWRITEBYTECODE") and bytecode_cache:
            # Where no .pyc may be written, each start compiled KneeMKO's modules (0.2 s
            # of CPU measured): not what an installed copy does from its second start.
            # One unmeasured start fills a temporary cache the measured ones read.
            base.pop("PYTHONDONTWRITEBYTECODE")
            base["PYTHONPYCACHEPREFIX"] = cache
            warm = _child(dict(base, **{ENV_MODE: "start"}), timeout)
            if "skipped" in warm:
                return warm
            bytecode = ("cached in a temporary folder by one unmeasured start (this "
                        "environment sets PYTHONDONTWRITEBYTECODE)")
        # With busy processes, the load average climbs through the runs: sampled after each.
        load_samples = [] if load else None
        with BusyLoad(load) as busy:
            out = _run(runs, timeout, load_samples, base)
            out["load"] = {"busy_processes": busy.n, "cpus": os.cpu_count()}
            if "skipped" not in out and load_samples is not None:
                out["load_average"]["during"] = load_samples
        out["bytecode"] = bytecode
    return out


def _child(env, timeout):
    """One measuring child's JSON result, or ``{"skipped": why}``."""
    import subprocess

    env[ENV_SPAWNED] = repr(time.time())
    proc = subprocess.run([sys.executable, "-m", "app.bench_gui"], capture_output=True,
                          text=True, env=env, timeout=timeout)
    lines = [ln for ln in proc.stdout.splitlines() if ln.startswith("{")]
    if proc.returncode != 0 or not lines:
        return {"skipped": f"GUI bench failed: {proc.stderr.strip()[-300:]}"}
    return json.loads(lines[-1])


def _run(runs, timeout, load_samples, base):
    load_before = _load_average()
    results = []
    for i in range(runs):
        env = dict(base)
        env[ENV_MODE] = "full" if i == runs - 1 else "start"
        result = _child(env, timeout)
        if "skipped" in result:
            return result
        results.append(result)
        if load_samples is not None:
            load_samples.append(_load_average())
    full = results[-1]
    starts = [r["start_to_demo_loaded_s"] for r in results]
    names = list(full["start_phases_s"])
    return {
        "start_to_demo_loaded_s": _median(starts), "start_runs_s": starts,
        "start_goal_s": START_GOAL_S,
        # CPU of the process (every thread) to the demo loaded: what load cannot inflate
        # much, to compare two versions on a busy machine.
        "start_cpu_s": _median([r.get("start_cpu_s", float("nan")) for r in results]),
        "start_phases_s": {n: _median([r["start_phases_s"].get(n, 0.0) for r in results])
                           for n in names},
        "prepare_s": _median([r["prepare_s"] for r in results if r["prepare_s"] is not None]
                             or [float("nan")]),
        "after_start_s": {n: _median([r["after_start_s"][n] for r in results
                                      if n in r.get("after_start_s", {})])
                          for n in full.get("after_start_s", {})},
        "elastic_resolve_redraw_ms": full["elastic_resolve_redraw_ms"],
        "elastic_resolve_runs_ms": full["elastic_resolve_runs_ms"],
        "elastic_resolve_parts_ms": full["elastic_resolve_parts_ms"],
        **{k: full[k] for k in ("elastic_resolve_redraw_view_ms", "elastic_resolve_view_runs_ms",
                                "elastic_resolve_view_parts_ms") if k in full},
        "elastic_goal_ms": RESOLVE_GOAL_MS,
        "cancel_to_gui_idle_s": full["cancel_to_gui_idle_s"],
        "cancel_to_worker_stopped_s": full["cancel_to_worker_stopped_s"],
        "cancel_goal_s": CANCEL_GOAL_S,
        # The machine's load (1, 5, 15 min) before and after: wall times on a shared
        # machine mean little without it.
        "load_average": {"before": load_before, "after": _load_average()},
    }


def _load_average():
    """The load average (1, 5, 15 minutes), or None where the system has none."""
    try:
        return [round(v, 2) for v in os.getloadavg()]
    except (AttributeError, OSError):
        return None


def _print_summary(r, out=sys.stderr):
    """A readable account on stderr (stdout keeps the one JSON line)."""
    if "skipped" in r:
        print(r["skipped"], file=out)
        return
    load = r.get("load_average") or {}
    if load.get("before") and load.get("after"):
        print("load average (1, 5, 15 min) before: "
              + ", ".join(f"{v:.2f}" for v in load["before"]) + "; after: "
              + ", ".join(f"{v:.2f}" for v in load["after"]), file=out)
    busy = (r.get("load") or {}).get("busy_processes")
    if busy:
        print(f"  with {busy} busy CPU processes on {r['load'].get('cpus')} CPUs", file=out)
    during = [v for v in load.get("during") or [] if v]
    if during:
        print("  1-min load average after each start: "
              + ", ".join(f"{v[0]:.2f}" for v in during), file=out)
    if r.get("bytecode"):
        print(f"bytecode: {r['bytecode']}", file=out)
    print(f"start to demo loaded: median {r['start_to_demo_loaded_s']:.2f} s of "
          + ", ".join(f"{v:.2f}" for v in r["start_runs_s"]) + f" (goal < {START_GOAL_S} s; "
          f"CPU {r['start_cpu_s']:.2f} s)", file=out)
    for name, v in r["start_phases_s"].items():
        print(f"  {name:<40} {v * 1e3:7.0f} ms", file=out)
    print(f"  (the demo's preparation in its worker: {r['prepare_s'] * 1e3:.0f} ms)", file=out)
    for name, v in (r.get("after_start_s") or {}).items():
        print(f"  after the start: {name} at {v:.2f} s", file=out)
    print(f"elastic re-solve + redraw after a w change: median "
          f"{r['elastic_resolve_redraw_ms']:.0f} ms of "
          + ", ".join(f"{v:.0f}" for v in r["elastic_resolve_runs_ms"])
          + f" (goal < {RESOLVE_GOAL_MS:.0f} ms)", file=out)
    for name, v in r["elastic_resolve_parts_ms"].items():
        print(f"  {name:<40} {v:7.1f} ms", file=out)
    if "elastic_resolve_redraw_view_ms" in r:
        print(f"the same with the 3D scene (elastic) and the curves in front: median "
              f"{r['elastic_resolve_redraw_view_ms']:.0f} ms of "
              + ", ".join(f"{v:.0f}" for v in r["elastic_resolve_view_runs_ms"]), file=out)
        for name, v in r["elastic_resolve_view_parts_ms"].items():
            print(f"  {name:<40} {v:7.1f} ms", file=out)


def _parser():
    import argparse

    p = argparse.ArgumentParser(prog="python -m app.bench_gui", description=__doc__.split(
        "\n\n")[0])
    p.add_argument("--load", type=int, default=0, metavar="N",
                   help="run N busy CPU processes during the measurement (2 on a 2-core "
                        "machine: 'loaded'); default 0")
    p.add_argument("--runs", type=int, default=START_RUNS, metavar="R",
                   help=f"fresh starts measured (default {START_RUNS})")
    p.add_argument("--no-bytecode-cache", action="store_true",
                   help="where PYTHONDONTWRITEBYTECODE is set, let every start compile the "
                        "modules (default: one unmeasured start fills a temporary cache)")
    return p


if __name__ == "__main__":
    if os.environ.get(ENV_MODE):
        main()
    else:
        args = _parser().parse_args()
        if args.load < 0 or args.runs < 1:
            sys.exit("python -m app.bench_gui: --load must be >= 0 and --runs >= 1")
        result = run(runs=args.runs, load=args.load,
                     bytecode_cache=not args.no_bytecode_cache)
        _print_summary(result)
        print(json.dumps(result))
