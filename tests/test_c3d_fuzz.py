"""Corrupted C3D files must never take the process down: they load or raise TrialError.

ezc3d segfaults or loops forever on some of these copies; the reader runs it in a
child process (solver.trials.c3d_worker). The stand-in workers below make the crash,
hang and start-up failure paths deterministic.
"""

import json
from collections import Counter

import numpy as np
import pytest

from solver.trials import TrialError, c3d_worker
from solver.trials.c3d import C3DContent, c3d_to_trial, describe_c3d, read_c3d, read_c3d_many

#: Source file -> number of corrupted copies (sizes 9 kB to 4.8 MB).
SOURCES = {
    "ezc3d_testfiles/FP_Type3.c3d": 80,
    "c3d_org/Eb015pi.c3d": 60,
    "ezc3d_testfiles/Vicon.c3d": 40,
    "kineticstoolkit/walk.c3d": 30,
}
SEED = 20240611


def _mutate(data, rng):
    """One random corruption, biased to the header and parameter section."""
    b = bytearray(data)
    p0 = (b[0] - 1) * 512
    p1 = min(len(b), p0 + max(b[p0 + 2], 1) * 512)
    kind = int(rng.integers(6))
    if kind == 0:  # byte flips anywhere
        for _ in range(rng.integers(1, 20)):
            b[rng.integers(len(b))] = rng.integers(256)
    elif kind == 1:  # byte flips in the parameter section
        for _ in range(rng.integers(1, 10)):
            b[rng.integers(p0, p1)] = rng.integers(256)
    elif kind == 2:  # truncation
        b = b[: rng.integers(0, len(b))]
    elif kind == 3:  # a zeroed 512-byte block, mostly header or parameters
        block = rng.integers(0, min(len(b) // 512, p1 // 512 + 3))
        b[block * 512:(block + 1) * 512] = bytes(512)
    elif kind == 4:  # a run of random bytes in the parameter section
        start = int(rng.integers(p0, p1))
        n = min(int(rng.integers(1, 64)), len(b) - start)
        b[start:start + n] = rng.integers(0, 256, n).astype(np.uint8).tobytes()
    else:  # one random header word (counts, frames, scale, data start, rate)
        w = int(rng.integers(1, 13))
        b[2 * w:2 * w + 2] = rng.integers(0, 256, 2).astype(np.uint8).tobytes()
    return bytes(b)


def _check_loaded(c):
    assert c.points.shape == (len(c.time), len(c.labels), 3)
    assert len(set(c.labels)) == len(c.labels) == len(c.plain_labels)
    assert np.isfinite(c.rate) and c.rate > 0
    json.dumps(describe_c3d(c))
    c3d_to_trial(c)


def test_corrupted_copies_load_or_raise_trial_error(shared_data, tmp_path, capsys):
    rng = np.random.default_rng(SEED)
    outcomes = Counter()
    for rel, n in SOURCES.items():
        data = (shared_data / "c3d" / rel).read_bytes()
        files = []
        for i in range(n):
            f = tmp_path / f"{i:03d}_{rel.split('/')[-1]}"
            f.write_bytes(_mutate(data, rng))
            files.append(f)
        # Legitimate reads take ~0.1 s; 5 s bounds the cost of each hang of ezc3d.
        for f, res in zip(files, read_c3d_many(files, timeout=5.0)):
            if isinstance(res, C3DContent):
                _check_loaded(res)
                outcomes["loaded"] += 1
            else:
                assert isinstance(res, TrialError), f"{f.name}: {res!r}"
                assert f.name in str(res)
                outcomes[res.kind] += 1
            f.unlink()  # several hundred MB otherwise
    assert sum(outcomes.values()) == sum(SOURCES.values()) >= 200
    assert outcomes["loaded"] > 0 and outcomes["startup"] == 0
    with capsys.disabled():
        print(f"\nC3D fuzz (seed {SEED}): {dict(sorted(outcomes.items()))}")


# --------------------------------------------------- deterministic child failures
_STAND_IN = '''
import importlib.util, os, sys, time
spec = importlib.util.spec_from_file_location("real_worker", {real!r})
worker = importlib.util.module_from_spec(spec)
spec.loader.exec_module(worker)
read = worker.read_one

def read_one(path):
    name = os.path.basename(path)
    if "segv" in name:
        import ctypes
        ctypes.string_at(0)  # a real segmentation fault
    if "hang" in name:
        time.sleep(600)
    return read(path)

worker.read_one = read_one
sys.exit(worker.main())
'''


@pytest.fixture
def stand_in(tmp_path, monkeypatch):
    script = tmp_path / "stand_in_worker.py"
    script.write_text(_STAND_IN.format(real=c3d_worker.WORKER_SCRIPT))
    monkeypatch.setattr(c3d_worker, "WORKER_SCRIPT", str(script))
    return script


def _copies(shared_data, tmp_path, names):
    data = (shared_data / "c3d/ezc3d_testfiles/FP_Type3.c3d").read_bytes()
    out = []
    for name in names:
        (tmp_path / name).write_bytes(data)
        out.append(tmp_path / name)
    return out


def test_a_crash_or_hang_costs_only_its_own_file(shared_data, tmp_path, stand_in):
    files = _copies(shared_data, tmp_path, ["a.c3d", "b_segv.c3d", "c.c3d", "d_hang.c3d",
                                            "e.c3d"])
    res = read_c3d_many(files, timeout=1.5)
    assert [type(r).__name__ for r in res] == ["C3DContent", "TrialError", "C3DContent",
                                               "TrialError", "C3DContent"]
    assert res[1].kind == "crash" and "crashed" in str(res[1]) and "SIGSEGV" in str(res[1])
    assert "b_segv.c3d" in str(res[1])
    assert res[3].kind == "timeout" and "1.5 s" in str(res[3])
    with pytest.raises(TrialError, match="corrupted or not a C3D file"):
        read_c3d(files[1])


def test_a_reader_that_cannot_start_is_not_blamed_on_the_file(shared_data, tmp_path,
                                                               monkeypatch):
    script = tmp_path / "broken.py"
    script.write_text("import sys\nsys.stderr.write('ImportError: no ezc3d\\n')\nsys.exit(3)\n")
    monkeypatch.setattr(c3d_worker, "WORKER_SCRIPT", str(script))
    files = _copies(shared_data, tmp_path, ["a.c3d", "b.c3d"])
    res = read_c3d_many(files)
    assert [r.kind for r in res] == ["startup", "startup"]
    assert "could not be started" in str(res[0]) and "no ezc3d" in str(res[0])
