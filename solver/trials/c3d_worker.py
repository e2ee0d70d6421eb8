"""The C3D reader's child process: both ends of the protocol.

ezc3d is C++ and can crash the whole process (segfault, abort) or loop forever on
some corrupted files, so :mod:`solver.trials.c3d` never calls it in the application
process. :func:`run_batch` (parent side) starts this script instead::

    python c3d_worker.py OUT_DIR [--mem-limit BYTES] < jobs.json

``jobs.json`` is a JSON list of ``[index, path]``. For each job, in order, the worker
writes ``OUT_DIR/<index>.npz`` (arrays and a JSON ``meta`` string) and prints one
status line, so that the parent knows which file was being read when a crash or a
hang happened and can restart a worker for the remaining files.

Only the standard library, numpy and ezc3d are imported: a worker starts in about
0.1 s. All interpretation (units, labels, events) is done by the parent.
"""

from __future__ import annotations

import json
import os
import sys

#: Prefix of the status lines (ezc3d may print its own text on stdout).
TAG = "KNEEMKO-C3D"

#: The script run in the child (a test may point it at a stand-in).
WORKER_SCRIPT = os.path.abspath(__file__)

#: Parameter groups handed back to the parent (the rest is listed by name only).
GROUPS = ("POINT", "EVENT", "ROTATION", "SUBJECTS", "MANUFACTURER", "TRIAL")


def _drop_script_dir():
    # Run as a script, sys.path[0] is this folder: its modules (c3d.py, trial.py...)
    # must not shadow top-level modules imported by numpy, ezc3d or the stdlib.
    here = os.path.dirname(os.path.abspath(__file__))
    if sys.path and os.path.abspath(sys.path[0] or os.curdir) == here:
        del sys.path[0]


def _limit_memory(limit):
    # A corrupted count (frames x points) can make ezc3d allocate without bound; with
    # an address-space limit the allocation fails inside the child instead of
    # swapping the machine. POSIX only.
    if not limit:
        return
    try:
        import resource

        resource.setrlimit(resource.RLIMIT_AS, (limit, limit))
    except (ImportError, ValueError, OSError):
        pass


def _text(s):
    # SWIG decodes C strings as UTF-8 with surrogateescape; old files use Latin-1.
    raw = s.encode("utf-8", "surrogateescape")
    try:
        return raw.decode("utf-8")
    except UnicodeDecodeError:
        return raw.decode("latin-1")


def _plain(value):
    """JSON-ready copy of a parameter value (arrays to nested lists, text fixed)."""
    if hasattr(value, "tolist"):
        value = value.tolist()
    if isinstance(value, str):
        return _text(value)
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    return value


def read_one(path):
    """Read one C3D file with ezc3d.

    Returns
    -------
    arrays : dict of str -> ndarray
        ``points`` (F, n, 3) in POINT:UNITS, NaN where the residual is negative;
        ``rotations`` (Fr, n_rot, 4, 4) homogeneous poses, NaN where invalid.
    meta : dict
        Header (``first_frame`` 0-based as ezc3d gives it, rates, header events) and
        the parameters of :data:`GROUPS`.
    """
    import ezc3d
    import numpy as np

    c = ezc3d.c3d(path)
    points = np.asarray(c["data"]["points"], dtype=float)
    rotations = np.asarray(c["data"]["rotations"], dtype=float)
    arrays = {
        "points": np.ascontiguousarray(points[:3].transpose(2, 1, 0)),
        "rotations": np.ascontiguousarray(rotations.transpose(3, 2, 0, 1))
        if rotations.ndim == 4 else np.zeros((0, 0, 4, 4)),
    }
    head = c["header"]
    meta = {
        "header": {
            "first_frame": int(head["points"]["first_frame"]),
            "last_frame": int(head["points"]["last_frame"]),
            "frame_rate": float(head["points"]["frame_rate"]),
            "rotation_rate": float(head["rotations"]["frame_rate"]),
            "events_time": [float(t) for t in head["events"]["events_time"]],
            "events_label": [_text(s) for s in head["events"]["events_label"]],
        },
        "groups": [_text(g) for g in c["parameters"].keys()],
        "parameters": {},
    }
    for group in GROUPS:
        if group not in c["parameters"]:
            continue
        out = meta["parameters"][group] = {}
        for name, param in c["parameters"][group].items():
            if name == "__METADATA__":
                continue
            try:
                out[_text(name)] = _plain(param["value"])
            except (TypeError, ValueError, KeyError):
                pass  # an unreadable parameter is left out; the parent copes
    return arrays, meta


def _save(out_dir, index, arrays, meta):
    import numpy as np

    final = os.path.join(out_dir, f"{index}.npz")
    tmp = final + ".part.npz"
    np.savez(tmp, meta=np.array(json.dumps(meta)), **arrays)
    os.replace(tmp, final)  # the parent never sees half a file


def _say(*words):
    print(TAG, *words, flush=True)


def main(argv=None):
    """Entry point: ``c3d_worker.py OUT_DIR [--mem-limit BYTES]``, jobs on stdin."""
    _drop_script_dir()
    argv = list(sys.argv[1:] if argv is None else argv)
    out_dir = argv[0]
    if "--mem-limit" in argv:
        _limit_memory(int(argv[argv.index("--mem-limit") + 1]))
    jobs = json.loads(sys.stdin.read())
    import ezc3d  # noqa: F401  (fail before "ready" if the reader is missing)
    import numpy  # noqa: F401

    _say("ready")
    for index, path in jobs:
        try:
            arrays, meta = read_one(path)
            _save(out_dir, index, arrays, meta)
        except MemoryError:
            _say(index, "error", json.dumps("MemoryError: the file declares more data "
                                            "than can be held in memory"))
        except Exception as exc:  # ezc3d raises RuntimeError, IndexError, ...
            _say(index, "error", json.dumps(f"{type(exc).__name__}: {exc}"))
        else:
            _say(index, "ok")
    return 0


# ------------------------------------------------------------------- parent side
def _worker_env():
    env = dict(os.environ)
    # One BLAS thread: faster start, smaller address space under the memory limit.
    env.update(OPENBLAS_NUM_THREADS="1", OMP_NUM_THREADS="1", MKL_NUM_THREADS="1")
    return env


def _pump(stream, lines):
    for raw in iter(stream.readline, b""):
        text = raw.decode("utf-8", "replace")
        at = text.find(TAG)
        if at >= 0:  # ezc3d's own prints may share the line
            lines.put(text[at + len(TAG):].strip())
    lines.put(None)


def _load(path):
    import numpy as np

    with np.load(path, allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files if k != "meta"}
        meta = json.loads(str(z["meta"]))
    os.remove(path)
    return arrays, meta


def _how_it_died(rc, stderr_tail):
    import signal

    if rc is not None and rc < 0:
        try:
            how = signal.Signals(-rc).name
        except ValueError:
            how = f"signal {-rc}"
    else:
        how = f"exit code {rc}"
    tail = stderr_tail.strip().splitlines()
    return how + (f"; it said: {tail[-1][:200]}" if tail else "")


def run_batch(jobs, out_dir, limits, start_limit=30.0):
    """Read ``jobs`` [(index, path)] in one child; stop at the first crash or hang.

    Parameters
    ----------
    jobs : list of (int, str)
    out_dir : str
        Empty folder for the child's answers.
    limits : dict index -> float
        Seconds allowed for each file, counted from the previous answer.
    start_limit : float
        Seconds allowed for the child to start.

    Returns
    -------
    dict index -> tuple
        ``("ok", arrays, meta)`` or ``(kind, detail)`` with kind ``"reader"``,
        ``"crash"``, ``"timeout"`` or ``"startup"``, for the files that got an answer
        (always at least one: the file being read when the child failed).
    """
    # Parent-only modules, imported here to keep the child's start light.
    import queue
    import subprocess
    import tempfile
    import threading

    jobs = [[int(i), str(p)] for i, p in jobs]
    limit = 2 * 1024**3 + 64 * max(os.path.getsize(p) for _, p in jobs)
    cmd = [sys.executable, WORKER_SCRIPT, out_dir, "--mem-limit", str(limit)]
    flags = {"creationflags": subprocess.CREATE_NO_WINDOW} if os.name == "nt" else {}
    results, remaining, ready, failure = {}, [i for i, _ in jobs], False, None
    with tempfile.TemporaryFile() as err:
        proc = subprocess.Popen(cmd, stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                stderr=err, env=_worker_env(), **flags)
        lines = queue.Queue()
        threading.Thread(target=_pump, args=(proc.stdout, lines), daemon=True).start()
        try:
            proc.stdin.write(json.dumps(jobs).encode())
            proc.stdin.close()
        except OSError:
            pass  # the child died already; reported below
        while remaining:
            try:
                line = lines.get(timeout=limits[remaining[0]] if ready else start_limit)
            except queue.Empty:
                proc.kill()
                failure = "timeout"
                break
            if line is None:
                failure = "died"
                break
            words = line.split(maxsplit=2)
            if words[0] == "ready":
                ready = True
                continue
            index = int(words[0])
            results[index] = (("ok", *_load(os.path.join(out_dir, f"{index}.npz")))
                              if words[1] == "ok" else ("reader", json.loads(words[2])))
            remaining.remove(index)
        try:
            rc = proc.wait(timeout=start_limit)
        except subprocess.TimeoutExpired:
            proc.kill()
            rc = proc.wait()
        proc.stdout.close()
        err.seek(0)
        said = err.read()[-2000:].decode("utf-8", "replace")
    if failure is None:
        return results
    first = remaining[0]
    if not ready:  # nothing to do with the files: the reader itself is broken
        detail = ("no answer within the time limit" if failure == "timeout"
                  else _how_it_died(rc, said))
        results.update({index: ("startup", detail) for index in remaining})
    elif failure == "timeout":
        results[first] = ("timeout", f"{limits[first]:g}")
    else:
        results[first] = ("crash", _how_it_died(rc, said))
    return results


if __name__ == "__main__":
    sys.exit(main())
