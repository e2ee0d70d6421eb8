"""The C3D reader's child process: both ends of the protocol.

ezc3d is C++ and can crash the whole process (segfault, abort) or loop forever on
some corrupted files, so :mod:`solver.trials.c3d` never calls it in the application
process. :func:`run_batch` (parent side) starts this script instead::

    python c3d_worker.py OUT_DIR [--mem-limit BYTES] < jobs.json

``jobs.json`` is a JSON list of ``[index, path]`` (or ``[index, path, kind]``: the
same guard serves the ISB reader's MATLAB files, :func:`probe_mat`). For each job, in
order, the worker writes ``OUT_DIR/<index>.npz`` (arrays and a JSON ``meta`` string)
and prints one status line, so that the parent knows which file was being read when
a crash or a hang happened and can restart a worker for the remaining files.

Only the standard library, numpy and ezc3d (scipy.io for MATLAB jobs) are imported:
a worker starts in about 0.1 s. All interpretation (units, labels, events) is done by the parent.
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
#: PROCESSING and SUBJECT hold the subject parameters (c3d_outputs.subject_parameters).
GROUPS = ("POINT", "EVENT", "ROTATION", "SUBJECTS", "MANUFACTURER", "TRIAL", "PROCESSING",
          "SUBJECT")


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


#: The 16-bit frame counts of the header and of an integer POINT:FRAMES stop here.
SHORT_FRAMES = 65535


def _param(params, group, name):
    try:
        value = params[group][name]["value"]
    except (KeyError, TypeError, IndexError):
        return []
    try:
        return [float(v) for v in (value.ravel() if hasattr(value, "ravel") else value)]
    except (TypeError, ValueError):
        return []


def _word32(values):
    # Two 16-bit words, least significant first (C3D.org, Vicon, BTK); integer
    # parameters are signed, so a word above 32767 reads negative.
    lo, hi = (int(v) & 0xFFFF for v in values[:2])
    return lo + 65536 * hi


def long_frame_count(params):
    """Frame count of a file longer than the 16-bit counts can say, or None.

    Other writers store it as POINT:LONG_FRAMES (float), as TRIAL:ACTUAL_START_FIELD
    and TRIAL:ACTUAL_END_FIELD (two 16-bit words each) or as a float POINT:FRAMES
    (C3D.org, "The C3D frame count").

    Returns
    -------
    (frames, first_frame or None, source) or None
    """
    long_frames = _param(params, "POINT", "LONG_FRAMES")
    start, end = _param(params, "TRIAL", "ACTUAL_START_FIELD"), \
        _param(params, "TRIAL", "ACTUAL_END_FIELD")
    first = _word32(start) if len(start) >= 2 else None
    if long_frames and long_frames[0] > SHORT_FRAMES:
        return int(long_frames[0]), first, "POINT:LONG_FRAMES"
    if first is not None and len(end) >= 2 and _word32(end) - first + 1 > SHORT_FRAMES:
        return _word32(end) - first + 1, first, "TRIAL:ACTUAL_START_FIELD/ACTUAL_END_FIELD"
    frames = _param(params, "POINT", "FRAMES")
    if frames and frames[0] > SHORT_FRAMES:
        return int(frames[0]), first, "POINT:FRAMES"
    return None


def _data_layout(path, n_points, scale):
    """(processor, data offset, values per frame, bytes per value, frames the data holds)."""
    import struct

    with open(path, "rb") as fh:
        head = fh.read(512)
        fh.seek((head[0] - 1) * 512 + 3)
        processor = fh.read(1)[0] - 83
        size = fh.seek(0, os.SEEK_END)
    per_frame_analog, = struct.unpack("<H", head[4:6])
    data_start, = struct.unpack("<H", head[16:18])
    item = 4 if scale < 0 else 2
    values = 4 * n_points + per_frame_analog
    offset = (data_start - 1) * 512
    return processor, offset, values, item, (size - offset) // max(1, values * item)


def read_points_raw(path, n_points, n_frames, scale):
    """Point data (F, n, 3) straight from the data section, for files longer than ezc3d
    reads (it stops at 65,535 frames). Intel and DEC formats.

    Returns
    -------
    points : array (F', n, 3)
        F' <= ``n_frames``: only the frames the file holds; NaN where the residual
        word is negative (as ezc3d does).
    """
    import numpy as np

    processor, offset, values, item, held = _data_layout(path, n_points, scale)
    floats = scale < 0
    n_frames = max(0, min(n_frames, held))
    if processor == 2:  # DEC: 16-bit words swapped, exponent biased by 2 (a factor 4)
        raw = np.fromfile(path, dtype="<u2", count=n_frames * values * item // 2, offset=offset)
        data = (raw.reshape(-1, 2)[:, ::-1].copy().view("<f4").ravel() / 4.0
                if floats else raw.view("<i2"))
    elif processor == 1:
        data = np.fromfile(path, dtype="<f4" if floats else "<i2", count=n_frames * values,
                           offset=offset)
    else:
        raise ValueError(f"processor type {processor} not supported for long files")
    frames = data.reshape(n_frames, values)[:, :4 * n_points].reshape(n_frames, n_points, 4)
    xyz = frames[..., :3].astype(float) * (1.0 if floats else scale)
    residual = frames[..., 3].astype(float)
    return np.where((residual >= 0)[..., None], xyz, np.nan)


def _check_layout(path, c, arrays):
    """Re-read the points when ezc3d's frame layout does not fit the file and the header's does.

    ezc3d sizes a frame from ANALOG:USED; some writers (a BTS file among the C3D.org
    samples) leave it 0 while the header and the data carry analog samples, and every
    frame after the first is then read shifted (garbage). The header's layout is used
    when it matches the data section's size and ezc3d's does not.

    Returns
    -------
    str or None
        A note for the parent when the points were re-read.
    """
    import numpy as np

    frames, n_points = arrays["points"].shape[:2]
    if frames < 2:
        return None
    scale = _param(c["parameters"], "POINT", "SCALE") or [-1.0]
    _, offset, values, item, _ = _data_layout(path, n_points, scale[0])
    analogs = np.asarray(c["data"]["analogs"])
    ez_values = 4 * n_points + (analogs.shape[1] * analogs.shape[2] // frames
                                if analogs.ndim == 3 and analogs.size else 0)
    if ez_values == values:
        return None
    available = os.path.getsize(path) - offset

    def fits(v):
        return frames * v * item <= available < frames * v * item + 512

    if not fits(values) or fits(ez_values):
        return None
    raw = read_points_raw(path, n_points, frames, scale[0])
    first = np.isfinite(raw[0]) & np.isfinite(arrays["points"][0])
    if len(raw) != frames or not np.allclose(raw[0][first], arrays["points"][0][first]):
        return None
    arrays["points"] = np.ascontiguousarray(raw)
    return (f"frames are {values} values long by the header ({values - 4 * n_points} analog "
            f"samples) but ANALOG gives {ez_values - 4 * n_points}; the header's layout fits "
            "the file's size and was used to read the points")


def read_one(path):
    """Read one C3D file with ezc3d.

    Returns
    -------
    arrays : dict of str -> ndarray
        ``points`` (F, n, 3) in POINT:UNITS, NaN where the residual is negative
        (all frames of a file longer than 65,535 frames that says how long it is:
        :func:`long_frame_count`);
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
    relaid = _check_layout(path, c, arrays)
    long = long_frame_count(c["parameters"])
    if long is not None and long[0] > arrays["points"].shape[0] >= SHORT_FRAMES:
        scale = _param(c["parameters"], "POINT", "SCALE") or [-1.0]
        full = read_points_raw(path, arrays["points"].shape[1], long[0], scale[0])
        short = arrays["points"]
        # The raw reading must agree with ezc3d's where both read: same layout understood.
        both = np.isfinite(full[:len(short)]) & np.isfinite(short)
        if len(full) < len(short) or not np.allclose(full[:len(short)][both], short[both],
                                                     rtol=1e-6, atol=1e-6):
            raise ValueError(f"the file declares {long[0]} frames ({long[2]}) but its data "
                             "section could not be read beyond frame 65535 consistently")
        arrays["points"] = np.ascontiguousarray(full)
        long = {"frames": long[0], "read": int(full.shape[0]), "first_frame": long[1],
                "source": long[2]}
    else:
        long = None
        if arrays["points"].shape[0] == SHORT_FRAMES:
            # Capped at the 16-bit count with no longer count given: say how much is left.
            scale = _param(c["parameters"], "POINT", "SCALE") or [-1.0]
            _, _, values, item, held = _data_layout(path, arrays["points"].shape[1], scale[0])
            if held > SHORT_FRAMES + 512 // max(1, values * item):  # more than block padding
                long = {"frames": SHORT_FRAMES, "read": SHORT_FRAMES, "first_frame": None,
                        "source": "", "unlisted": int(held)}
    start = _param(c["parameters"], "TRIAL", "ACTUAL_START_FIELD")
    meta = {
        "header": {
            "first_frame": int(head["points"]["first_frame"]),
            "last_frame": int(head["points"]["last_frame"]),
            "frame_rate": float(head["points"]["frame_rate"]),
            "rotation_rate": float(head["rotations"]["frame_rate"]),
            "events_time": [float(t) for t in head["events"]["events_time"]],
            "events_label": [_text(s) for s in head["events"]["events_label"]],
            "long_frames": long,
            "trial_first_frame": _word32(start) if len(start) >= 2 else None,
            "relaid": relaid,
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


def _nbytes(obj, depth=0):
    """Bytes held by what scipy.io.loadmat returned (arrays, structs, cells)."""
    import numpy as np

    if depth > 200:
        raise ValueError("structs nested deeper than 200 levels")
    if hasattr(obj, "_fieldnames"):
        return sum(_nbytes(getattr(obj, n), depth + 1) for n in obj._fieldnames)
    if isinstance(obj, np.ndarray):
        if obj.dtype == object:
            return obj.nbytes + sum(_nbytes(o, depth + 1) for o in obj.flat)
        return obj.nbytes
    if isinstance(obj, dict):
        return sum(_nbytes(v, depth + 1) for v in obj.values())
    return sys.getsizeof(obj)


def probe_mat(path):
    """Load a MATLAB file as :mod:`solver.trials.isb_sta` does; say how big it is.

    A compressed .mat can declare gigabytes in a few kilobytes: loading it here,
    under the memory and time limits of the child, tells the parent whether it can
    load the file itself.

    Returns
    -------
    arrays : dict (empty)
    meta : dict
        ``nbytes``: bytes of the loaded content.
    """
    import scipy.io

    data = scipy.io.loadmat(path, squeeze_me=True, struct_as_record=False)
    return {}, {"nbytes": int(_nbytes({k: v for k, v in data.items()
                                        if not k.startswith("__")}))}


#: What a job's kind runs in the child (looked up by name, so a test's stand-in for
#: read_one is the one called).
READERS = {"c3d": "read_one", "mat": "probe_mat"}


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
    kinds = {job[2] if len(job) > 2 else "c3d" for job in jobs}
    # Fail before "ready" if a reader is missing.
    if "c3d" in kinds:
        import ezc3d  # noqa: F401
    if "mat" in kinds:
        import scipy.io  # noqa: F401
    import numpy  # noqa: F401

    _say("ready")
    for job in jobs:
        index, path = job[0], job[1]
        try:
            arrays, meta = globals()[READERS[job[2] if len(job) > 2 else "c3d"]](path)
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


def run_batch(jobs, out_dir, limits, start_limit=30.0, mem_limit=None):
    """Read ``jobs`` [(index, path)] in one child; stop at the first crash or hang.

    Parameters
    ----------
    jobs : list of (int, str) or (int, str, kind)
        ``kind`` is a key of :data:`READERS` (default ``"c3d"``).
    out_dir : str
        Empty folder for the child's answers.
    limits : dict index -> float
        Seconds allowed for each file, counted from the previous answer.
    start_limit : float
        Seconds allowed for the child to start.
    mem_limit : int, optional
        Address-space limit of the child (bytes); default 2 GiB + 20 x the largest file.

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

    jobs = [[int(j[0]), str(j[1])] + list(j[2:]) for j in jobs]
    # ezc3d holds about 13 bytes per byte of float C3D (25 MB file: 325 MB).
    limit = mem_limit or 2 * 1024**3 + 20 * max(os.path.getsize(j[1]) for j in jobs)
    cmd = [sys.executable, WORKER_SCRIPT, out_dir, "--mem-limit", str(limit)]
    flags = {"creationflags": subprocess.CREATE_NO_WINDOW} if os.name == "nt" else {}
    results, remaining, ready, failure = {}, [j[0] for j in jobs], False, None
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
