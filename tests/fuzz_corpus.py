"""Seeded mutations of every input format KneeMKO reads, and a crash-proof case runner.

Used by ``tests/test_fuzz_inputs.py`` (a few hundred cases) and by
``benchmarks/fuzz_inputs.py`` (thousands). A case is ``(format, index)``: with the seed
it fixes the source file, the mutation and every random choice, so any case can be
rebuilt and replayed alone (``benchmarks/fuzz_inputs.py --replay FORMAT:INDEX``).

Cases run in child processes (this file run as a script with ``--child``), each under
an address-space limit (``RLIMIT_AS``, set in the child only) and a per-case time
limit (``faulthandler.dump_traceback_later``, which also dumps where a hang was); the
parent kills a child that stops answering and carries on with the next case in a new
child, so a segfault, a hang or a memory blow-up costs one case, not the run.

Outcomes: ``ok`` and ``TrialError`` are acceptable; ``exception`` (any other type),
``memory`` (MemoryError, also when a reader wrapped it in a TrialError, or a peak
resident size above :data:`PEAK_LIMIT_MB`), ``timeout``, ``crash``, ``modified_input``
/ ``wrote_files`` (a user's file changed, or a reader wrote a file) are failures, and
``generator`` is a bug of this harness.
"""

from __future__ import annotations

import copy
import csv
import faulthandler
import functools
import hashlib
import io
import json
import os
import re
import shutil
import signal
import struct
import subprocess
import sys
import threading
import time
import traceback
import warnings
import zlib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
DEMO = ROOT / "resources" / "demo"
PRESETS = ROOT / "resources" / "presets" / "marker_sets"
#: ../shared/data beside the project, as in tests/conftest.py.
SHARED = ROOT.parent / "shared" / "data"

FORMATS = ("c3d", "isb_mat", "isb_xml", "trc", "poses_csv", "study", "marker_set")
ACCEPTABLE = ("ok", "TrialError")
#: A case whose peak resident size exceeds this (inputs are < 1 MB) is a memory blow-up.
PEAK_LIMIT_MB = 1024
TAG = "KNEEMKO-FUZZ"

# Values that are the wrong type or out of range for nearly every field.
WRONG = [None, True, False, 0, -1, 1.5, 1e308, -1e308, float("nan"), float("inf"), "",
         "x", "none", [], [1], [None], {}, {"a": 1}, [[1, 2]], "preset:nope", 2 ** 70]
NUMBERS = ["nan", "NaN", "inf", "-inf", "1e308", "-1e308", "1e999", "1e-400", "0", "-0",
           "", " ", "abc", "1,5", "0x1p3", "9" * 400, "1e", "--1", "\x00"]


# ============================================================================ sources
def sources(shared=SHARED):
    """Source files per format: the repository's demo files, plus ../shared/data when
    it is there. Formats with no source are absent from the dict."""
    shared = Path(shared) if shared else None
    out = {"c3d": [DEMO / "dynamic.c3d", DEMO / "static.c3d"],
           "poses_csv": [DEMO / "reference_poses.csv", DEMO / "static_reference_poses.csv"],
           "study": [DEMO / "study.json"],
           "marker_set": [DEMO / "markerset.json"] + sorted(PRESETS.glob("*.json"))}
    if shared is not None and shared.is_dir():
        isb = shared / "isb_sta"
        out["isb_mat"] = sorted(isb.glob("*.mat"))
        out["isb_xml"] = sorted(isb.glob("*.xml"))
        out["trc"] = sorted((shared / "trc").glob("*.trc"))
    return {k: [p for p in v if p.is_file()] for k, v in out.items() if v}


@functools.cache
def _bytes(path):
    return Path(path).read_bytes()


def _rng(seed, fmt, k):
    return np.random.default_rng([int(seed), FORMATS.index(fmt) if fmt in FORMATS else 99,
                                  int(k)])


def _pick(rng, seq):
    return seq[int(rng.integers(len(seq)))]


# ====================================================================== byte mutations
def flip_bytes(rng, data, lo=0, hi=None, n=None):
    """``n`` random bytes of ``data[lo:hi]`` replaced by random values."""
    b = bytearray(data)
    hi = len(b) if hi is None else min(hi, len(b))
    if hi <= lo:
        return bytes(b)
    for _ in range(n or int(rng.integers(1, 20))):
        b[int(rng.integers(lo, hi))] = int(rng.integers(256))
    return bytes(b)


def truncate(rng, data):
    return data[:int(rng.integers(0, max(len(data), 1)))]


def garbage(rng, n=None):
    return rng.integers(0, 256, n or int(rng.integers(1, 4096))).astype(np.uint8).tobytes()


def degenerate(rng, pts):
    """Markers (F, m, 3) that read fine but cannot make a model: coincident, frozen,
    collinear, missing... Returns (points, note)."""
    pts = np.array(pts, float)
    op = _pick(rng, ["coincident", "zeros", "collinear", "marker missing", "one frame",
                     "scaled 1e4", "scaled 1e-9", "frozen", "swapped", "jitter 1 m"])
    j = int(rng.integers(pts.shape[1])) if pts.shape[1] else 0
    if op == "coincident":
        pts[:] = pts[:, :1]
    elif op == "zeros":
        pts[:] = 0.0
    elif op == "collinear":
        pts[..., 1:] = 0.0
    elif op == "marker missing" and pts.shape[1]:
        pts[:, j] = np.nan
    elif op == "one frame":
        pts[1:] = np.nan
    elif op == "scaled 1e4":
        pts *= 1e4
    elif op == "scaled 1e-9":
        pts *= 1e-9
    elif op == "frozen":
        pts[:] = pts[:1]
    elif op == "swapped" and pts.shape[1] > 1:
        pts[:, [0, j]] = pts[:, [j, 0]]
    elif op == "jitter 1 m":
        pts += rng.normal(0, 1.0 if np.nanmax(np.abs(pts)) < 10 else 1000.0, pts.shape)
    return pts, op


def _byte_mutation(rng, data):
    """Flips, truncation, a random block inserted, or pure garbage."""
    kind = int(rng.integers(4))
    if kind == 0:
        return flip_bytes(rng, data), "byte flips"
    if kind == 1:
        return truncate(rng, data), "truncated"
    if kind == 2:
        at = int(rng.integers(len(data) + 1))
        return data[:at] + garbage(rng, int(rng.integers(1, 256))) + data[at:], \
            f"random bytes inserted at {at}"
    return garbage(rng), "random bytes only"


# =========================================================== nested (JSON-like) trees
def _paths(tree, prefix=()):
    """Every path (tuple of keys / indices) of a nested dict/list tree, nodes and leaves."""
    out = [prefix]
    if isinstance(tree, dict):
        for k, v in tree.items():
            out += _paths(v, prefix + (k,))
    elif isinstance(tree, list):
        for i, v in enumerate(tree):
            out += _paths(v, prefix + (i,))
    return out


def _get(tree, path):
    for p in path:
        tree = tree[p]
    return tree


def _set(tree, path, value):
    _get(tree, path[:-1])[path[-1]] = value


def _delete(tree, path):
    parent = _get(tree, path[:-1])
    del parent[path[-1]]


def _dotted(path):
    return ".".join(str(p) for p in path) or "(root)"


def _deep(depth, leaf=1, kind="list"):
    """A value nested ``depth`` levels (lists or objects), built without recursion."""
    v = leaf
    for _ in range(depth):
        v = [v] if kind == "list" else {"a": v}
    return v


def _deep_json_text(depth, kind="list"):
    # json.dumps itself recurses: write deep nesting as text.
    return ("[" * depth + "1" + "]" * depth) if kind == "list" else \
        ('{"a":' * depth + "1" + "}" * depth)


def _json_bytes(tree):
    return json.dumps(tree, indent=1).encode()


def _json_text_mutation(rng, text):
    """Mutations of the JSON text itself (encoding, BOM, duplicates, top-level type)."""
    kind = int(rng.integers(7))
    if kind == 0:
        return b"\xef\xbb\xbf" + text.encode(), "UTF-8 BOM"
    if kind == 1:
        return text.encode("utf-16"), "UTF-16"
    if kind == 2:
        return text.replace("\n", "\r\n").encode(), "CRLF"
    if kind == 3:
        return _pick(rng, [b"[]", b"null", b"42", b'"x"', b"", b"{", b"{}"]), "top-level value"
    if kind == 4:
        at = int(rng.integers(len(text)))
        return (text[:at] + "\x00" + text[at:]).encode(), f"NUL at {at}"
    if kind == 5:
        return text.replace("{", '{"format": 1, ', 1).encode(), "duplicate key format"
    return text.encode("latin-1", "replace").replace(b"e", b"\xe9", 3), "latin-1 bytes"


def _json_structural(rng, tree, keys_only=None):
    """One structure-aware mutation of a parsed JSON document. Returns (tree, note, text)
    where ``text`` is set when the result cannot be produced by json.dumps."""
    tree = copy.deepcopy(tree)
    paths = [p for p in _paths(tree) if p and (keys_only is None or p[0] in keys_only)]
    kind = int(rng.integers(6))
    path = _pick(rng, paths)
    if kind <= 1:  # wrong type
        v = _pick(rng, WRONG)
        _set(tree, path, copy.deepcopy(v))
        return tree, f"{_dotted(path)} = {json.dumps(v)}", None
    if kind == 2:  # delete
        _delete(tree, path)
        return tree, f"{_dotted(path)} deleted", None
    if kind == 3:  # unknown key
        parent = _get(tree, path[:-1])
        if isinstance(parent, dict):
            parent["unknown_key"] = 1
            return tree, f"unknown key beside {_dotted(path)}", None
        parent.append(parent[-1] if parent else 1)
        return tree, f"element appended to {_dotted(path[:-1])}", None
    if kind == 4:  # huge array / string
        v = _pick(rng, [[0.0] * 200_000, ["x"] * 200_000, "x" * 1_000_000])
        _set(tree, path, v)
        return tree, f"{_dotted(path)} = huge {type(v).__name__} ({len(v)})", None
    # deep nesting, 10,000 levels, at that path (as text)
    depth, k = 10_000, _pick(rng, ["list", "dict"])
    _set(tree, path, "__DEEP__")
    text = json.dumps(tree).replace('"__DEEP__"', _deep_json_text(depth, k))
    return tree, f"{_dotted(path)} nested {depth} levels ({k})", text


# ================================================================================= C3D
def c3d_parameters(data):
    """{(GROUP, NAME): (type, dims, data_offset)} of a C3D parameter section (Intel)."""
    start = (data[0] - 1) * 512 + 4
    groups, params, o = {}, {}, start
    while o + 2 <= len(data):
        nchar, gid = struct.unpack("<bb", data[o:o + 2])
        if nchar == 0:
            break
        nchar = abs(nchar)
        name = data[o + 2:o + 2 + nchar].decode("latin-1").upper()
        p = o + 2 + nchar
        (nxt,) = struct.unpack("<h", data[p:p + 2])
        if gid < 0:
            groups[-gid] = name
        else:
            typ, ndim = struct.unpack("<bB", data[p + 2:p + 4])
            dims = tuple(data[p + 4:p + 4 + ndim])
            params[(gid, name)] = (typ, dims, p + 4 + ndim)
        if nxt == 0:
            break
        o = p + nxt
    return {(groups.get(g, str(g)), n): v for (g, n), v in params.items()}


def _c3d_param_mutation(rng, data):
    """Set one POINT parameter to a bad value, in place in the file's bytes."""
    b = bytearray(data)
    params = c3d_parameters(data)
    key = _pick(rng, [("POINT", n) for n in ("RATE", "UNITS", "SCALE", "USED", "LABELS",
                                             "FRAMES", "DATA_START") if ("POINT", n) in params])
    typ, dims, off = params[key]
    if typ == 4:
        v = _pick(rng, [0.0, -60.0, float("nan"), float("inf"), 1e-30, 3.4e38])
        b[off:off + 4] = struct.pack("<f", v)
        return bytes(b), f"{key[0]}:{key[1]} = {v}"
    if typ == 2:
        v = _pick(rng, [0, -1, 32767, -32768, 1, 2])
        b[off:off + 2] = struct.pack("<h", v)
        return bytes(b), f"{key[0]}:{key[1]} = {v}"
    n = int(np.prod(dims)) if dims else 0
    width = dims[0] if dims else 0
    kind = int(rng.integers(4))
    if key[1] == "LABELS" and len(dims) == 2 and dims[1] >= 2 and kind == 0:
        b[off + width:off + 2 * width] = b[off:off + width]  # label 2 = label 1
        return bytes(b), "POINT:LABELS second label = first"
    fill = [b" ", b"\xff", b"\x00", b"?"][kind]
    j = int(rng.integers(max(n, 1)))
    b[off + j:off + min(n, j + 4)] = fill * (min(n, j + 4) - j)
    return bytes(b), f"{key[0]}:{key[1]} bytes {j}.. = {fill!r}"


def _c3d_written(rng, out, static=False):
    """A C3D written by the project's own writer from bad-but-writable content."""
    from solver.trials.c3d import write_c3d

    trial = _demo_trial()
    if static:
        trial = trial.static
    pts, labels = trial.markers.copy(), list(trial.labels)
    kind = int(rng.integers(8))
    rate, units, events, note = 60.0, "mm", None, ""
    if kind == 0:
        pts[rng.integers(len(pts), size=5), int(rng.integers(pts.shape[1]))] = \
            _pick(rng, [np.inf, 1e30, -1e30, 1e300])
        note = "huge / infinite points"
    elif kind == 1:
        rate = _pick(rng, [1e-300, 1e-9, 1e308, 1e6])
        note = f"rate {rate}"
    elif kind == 2:
        labels[int(rng.integers(len(labels)))] = _pick(rng, ["é", "x" * 200, "Matt:LE", " ",
                                                              "TH1 ", "a:b:c"])
        note = f"label {labels}"
    elif kind == 3:
        pts = pts[:1] if rng.integers(2) else np.full_like(pts, np.nan)
        note = "one frame" if len(pts) == 1 else "all points missing"
    elif kind == 4:
        events = [(_pick(rng, ["Left Foot Strike", "", "General x"]),
                   _pick(rng, [float("nan"), -5.0, 1e9, 0.0])) for _ in range(3)]
        note = f"events {events}"
    elif kind == 5:
        units = _pick(rng, ["in", "dm", "m", "cm"])
        note = f"units {units}"
    else:
        pts, note = degenerate(rng, pts)
        note = f"degenerate markers: {note}"
    try:
        write_c3d(out, labels, pts, rate, units=units, events=events)
    except Exception as exc:  # the writer refused: a byte mutation of the demo instead
        out.write_bytes(flip_bytes(rng, _bytes(DEMO / "dynamic.c3d"), 0, 1024))
        return f"write_c3d refused ({type(exc).__name__}); header flips instead"
    return "written by write_c3d: " + note


@functools.lru_cache(maxsize=1)
def _c3d_mutate():
    sys.path.insert(0, str(Path(__file__).parent))
    from test_c3d_fuzz import _mutate  # the existing C3D corruption (header biased)

    return _mutate


def build_c3d(rng, src, out):
    kind = int(rng.integers(3))
    data = _bytes(src)
    if kind == 0:
        out.write_bytes(_c3d_mutate()(data, rng))
        return "test_c3d_fuzz._mutate"
    if kind == 1:
        mutated, note = _c3d_param_mutation(rng, data)
        out.write_bytes(mutated)
        return note
    return _c3d_written(rng, out, static="static" in Path(src).name)


# ============================================================================= ISB .mat
@functools.cache
def _isb_tree(path):
    """(variable name, nested dict) of an ISB .mat (or of the .mat beside an .xml)."""
    import scipy.io

    from solver.trials.isb_sta import _from_mat  # the reader's own reading of the tree

    path = Path(path)
    if path.suffix.lower() == ".xml":
        path = path.with_suffix(".mat")
    d = scipy.io.loadmat(path, squeeze_me=True, struct_as_record=False)
    name = next(k for k in d if not k.startswith("__"))
    return name, _from_mat(d[name])


def _segment_paths(tree):
    return [p for p in _paths(tree) if p and isinstance(p[-1], str)
            and re.match(r"^[RL]_(thigh|shank)$", p[-1])]


def _isb_semantic(rng, tree, mat=True):
    """One mutation of the ISB trial's meaning (shapes, names, rates, events...)."""
    tree = copy.deepcopy(tree)
    segs = _segment_paths(tree)
    seg = _pick(rng, segs)
    snode = _get(tree, seg)
    trial = seg[:-1]
    kind = int(rng.integers(15))
    if kind in (13, 14):  # readable numbers that make no model
        op = _pick(rng, ["coincident markers", "frozen poses", "thigh = shank",
                         "one marker per segment", "markers at the origin"])
        parent = _get(tree, trial)
        segnodes = [parent[k] for k in parent if re.match(r"^[RL]_(thigh|shank)$", k)
                    and isinstance(parent[k], dict)]
        for sn in segnodes:
            mrk = sn.get("mrk") if isinstance(sn.get("mrk"), dict) else {}
            names = list(mrk)
            if op == "coincident markers" and names:
                for m in names:
                    mrk[m] = copy.deepcopy(mrk[names[0]])
            elif op == "markers at the origin":
                for m in names:
                    mrk[m] = np.zeros_like(np.asarray(mrk[m], float))
            elif op == "one marker per segment":
                for m in names[1:]:
                    del mrk[m]
            elif op == "frozen poses":
                for f in ("gRa", "gta"):
                    a = np.asarray(sn.get(f), float)
                    if a.ndim == 2:
                        sn[f] = np.repeat(a[:1], len(a), axis=0)
        if op == "thigh = shank" and len(segnodes) == 2:
            for f in ("gRa", "gta"):
                segnodes[1][f] = copy.deepcopy(segnodes[0].get(f))
        return tree, op
    if kind == 0:
        p = _pick(rng, [p for p in _paths(tree) if p])
        _delete(tree, p)
        return tree, f"{_dotted(p)} deleted"
    if kind == 1:
        leaves = [p for p in _paths(tree) if p and isinstance(_get(tree, p), np.ndarray)]
        p = _pick(rng, leaves)
        a = np.asarray(_get(tree, p), float)
        choices = {"string": "abc", "empty": np.empty((0, 0)), "scalar": 1.0,
                   "nan": np.full_like(a, np.nan), "inf": np.full_like(a, np.inf),
                   "1e308": np.full_like(a, 1e308), "transposed": a.T.copy(),
                   "one row": a[:1].copy(), "zero rows": a[:0].copy(),
                   "extra column": np.concatenate([a.reshape(len(a), -1),
                                                   np.ones((len(a), 1))], axis=1)
                   if a.ndim else a, "int64": a.astype(np.int64) if np.all(
                       np.isfinite(a)) else a}
        if mat:
            choices["3d"] = np.ones((2, 2, 2))
            choices["complex"] = a.astype(complex) * 1j
        name = _pick(rng, sorted(choices))
        _set(tree, p, choices[name])
        return tree, f"{_dotted(p)} -> {name}"
    if kind == 2:
        new = _pick(rng, ["X_thigh", "R_Thigh", "r_thigh ", "L_" + seg[-1][2:], "R_femur"])
        parent = _get(tree, trial)
        parent[new] = parent.pop(seg[-1])
        return tree, f"segment {seg[-1]} renamed {new!r}"
    if kind == 3:
        parent = _get(tree, trial)
        for s in list(parent):
            if re.match(r"^[RL]_(thigh|shank)$", s):
                other = ("L" if s[0] == "R" else "R") + s[1:]
                parent[other] = copy.deepcopy(parent[s])
        return tree, "both knees (other side copied)"
    if kind == 4:
        v = _pick(rng, ["0 Hz", "-120 Hz", "1e400 Hz", "abc", "", "120 Hz and 60 Hz", 120,
                        float("nan"), "99999999999999999999 Hz", "0.0000001 Hz", [1, 2],
                        "60 Hz downsample to 0Hz"])
        info = tree.get("info")
        if not isinstance(info, dict):
            tree["info"] = info = {}
        info["sampling_frequency"] = v
        return tree, f"info.sampling_frequency = {v!r}"
    if kind == 5:
        v = _pick(rng, ["abc", np.array([1e308, -1e308]), np.array([np.nan]), -5,
                        np.ones((2, 2)), {"x": 1}, 10 ** 20, np.array([], float)])
        parent = _get(tree, trial)
        evt = parent.get("evt") if isinstance(parent.get("evt"), dict) else {}
        evt[_pick(rng, ["HellStrike", "Bad"])] = v
        parent["evt"] = evt
        return tree, f"evt = {v!r}"[:120]
    if kind == 6:
        g = np.asarray(snode.get("gRa"), float)
        op = _pick(rng, ["x2", "zeros", "nan rows", "reflection"])
        g = {"x2": g * 2, "zeros": g * 0, "nan rows": np.where(rng.random(g.shape) < .3,
                                                              np.nan, g),
             "reflection": g * np.array([-1, -1, -1, 1, 1, 1, 1, 1, 1])}[op]
        snode["gRa"] = g
        return tree, f"{_dotted(seg)}.gRa {op}"
    if kind == 7:
        mrk = snode.get("mrk")
        op = _pick(rng, ["empty struct", "array", "fewer frames", "string"])
        if op == "empty struct":
            snode["mrk"] = {}
        elif op == "array":
            snode["mrk"] = np.ones((3, 3))
        elif op == "string":
            snode["mrk"] = "M01"
        elif isinstance(mrk, dict) and mrk:
            k = next(iter(mrk))
            mrk[k] = np.asarray(mrk[k])[:-5]
        return tree, f"{_dotted(seg)}.mrk -> {op}"
    if kind == 8:
        v = _pick(rng, ["LE", np.ones(4), np.ones((2, 3)), {"LE": "x"}, {"LE": np.ones(2)}])
        snode["ALs"] = v
        return tree, f"{_dotted(seg)}.ALs = {v!r}"[:120]
    if kind == 9:
        parent = _get(tree, trial[:-1]) if len(trial) else tree
        parent[_pick(rng, ["subj02", "trial02", "subjXX"])] = _pick(rng, [
            "garbage", {"x": 1}, copy.deepcopy(_get(tree, trial))])
        return tree, "extra subject/trial"
    if kind == 10:
        depth = 300 if mat else 3000
        node = _get(tree, trial)
        _set(tree, trial, _deep(depth, node, "dict")) if trial else None
        return tree, f"trial nested {depth} levels deeper"
    if kind == 11:
        v = _pick(rng, [1, np.ones(3), {"x": "y"}, ["a", 2]])
        snode["warning"] = v
        return tree, f"{_dotted(seg)}.warning = {v!r}"
    tree["info"] = _pick(rng, ["text", 5, np.ones(3)])
    return tree, "info is not a struct"


def _savemat(out, name, tree, compress=True):
    import scipy.io

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        scipy.io.savemat(out, {name: tree}, do_compression=compress, long_field_names=True)


def _mat_elements(data):
    """[(type, payload)] of the top-level data elements of a v5 .mat file."""
    out, o = [], 128
    while o + 8 <= len(data):
        t, n = struct.unpack("<II", data[o:o + 8])
        out.append((t, data[o + 8:o + 8 + n]))
        o += 8 + n + ((-n) % 8 if t != 15 else 0)
    return out


def _mat_matrix(name, rows, cols, data_nbytes=None, data=b"", whole=False):
    """A miMATRIX element of doubles, its header as declared (sizes may lie);
    ``whole``: the matrix tag counts the declared data (it follows elsewhere)."""
    def el(t, payload, declared=None):
        n = len(payload) if declared is None else declared
        return struct.pack("<II", t, n) + payload + b"\0" * ((-len(payload)) % 8)

    nm = name.encode()
    body = (el(6, struct.pack("<II", 6, 0)) + el(5, struct.pack("<ii", rows, cols)) + el(1, nm)
            + struct.pack("<II", 9, len(data) if data_nbytes is None else data_nbytes) + data)
    extra = (data_nbytes or 0) - len(data) if whole else 0
    return struct.pack("<II", 14, len(body) + extra) + body


@functools.lru_cache(maxsize=4)
def _zeros_bomb(n_bytes):
    """zlib stream of a miMATRIX holding ``n_bytes`` of zero doubles, small on disk:
    one compressed 16 MB zero block, repeated (full flushes make the blocks equal)."""
    chunk = 1 << 24
    n_bytes -= n_bytes % chunk
    n = n_bytes // 8
    head = _mat_matrix("bomb", 1, n, data_nbytes=n_bytes, whole=True)
    c = zlib.compressobj(9)
    start = c.compress(head) + c.flush(zlib.Z_FULL_FLUSH)
    block = c.compress(bytes(chunk)) + c.flush(zlib.Z_FULL_FLUSH)
    tail = c.flush(zlib.Z_FINISH)[:-4]
    adler = zlib.adler32(head)
    zero = bytes(chunk)
    for _ in range(n_bytes // chunk):
        adler = zlib.adler32(zero, adler)
    return start + block * (n_bytes // chunk) + tail + struct.pack(">I", adler)


def _mat_with(data, element):
    """The file with one more top-level element."""
    return data + element + b"\0" * ((-len(element)) % 8)


def build_isb_mat(rng, src, out):
    data = _bytes(src)
    kind = int(rng.integers(8))
    if kind == 0:
        out.write_bytes(flip_bytes(rng, data))
        return "byte flips"
    if kind == 1:
        out.write_bytes(truncate(rng, data))
        return "truncated"
    if kind == 2:  # flips inside the decompressed payload, recompressed
        t, payload = _mat_elements(data)[0]
        raw = zlib.decompress(payload)
        hi = 512 if rng.integers(2) else len(raw)  # the first struct headers, or anywhere
        raw = flip_bytes(rng, raw, 0, hi, int(rng.integers(1, 6)))
        z = zlib.compress(raw)
        out.write_bytes(data[:128] + struct.pack("<II", 15, len(z)) + z)
        return f"payload flips in bytes 0..{hi}"
    if kind == 3:  # a zlib bomb: real zeros, 320 MB or 3 GB once decompressed
        size = _pick(rng, [3 << 30, 320 << 20])
        z = _zeros_bomb(size)
        out.write_bytes(_mat_with(data, struct.pack("<II", 15, len(z)) + z))
        return f"zlib bomb: {size >> 20} MB of zero doubles in {len(z) >> 10} kB"
    if kind == 4:  # absurd declared sizes, little data
        rows, cols, nb = _pick(rng, [(2 ** 31 - 1, 2 ** 31 - 1, 64), (1, 2 ** 28, 2 ** 31),
                                     (100000, 100000, 0xFFFFFFF0), (-1, 5, 40), (3, 3, 72)])
        el = _mat_matrix("big", rows, cols, nb, b"\0" * 64)
        if rng.integers(2):
            z = zlib.compress(el)
            el = struct.pack("<II", 15, len(z)) + z
        out.write_bytes(_mat_with(data, el))
        return f"matrix dims {rows}x{cols}, data declared {nb} B, 64 B given"
    if kind == 5:  # top-level element declaring more bytes than the file has
        t, payload = _mat_elements(data)[0]
        n = _pick(rng, [0xFFFFFFFF, len(payload) + 1, 0, 7])
        out.write_bytes(data[:128] + struct.pack("<II", _pick(rng, [15, 14, 99]), n) + payload)
        return f"top-level tag declares {n} bytes"
    name, tree = _isb_tree(src)
    tree, note = _isb_semantic(rng, tree, mat=True)
    try:
        _savemat(out, name, tree, compress=bool(rng.integers(2)))
    except Exception as exc:  # savemat cannot express it: flips instead
        out.write_bytes(flip_bytes(rng, data))
        return f"{note}: savemat refused ({type(exc).__name__}); byte flips instead"
    return note


# ============================================================================= ISB .xml
def _xml_literal(v):
    from xml.sax.saxutils import escape

    if isinstance(v, np.ndarray):
        if v.size == 0:
            return "[]"
        a = np.atleast_2d(v) if v.ndim < 2 else v.reshape(len(v), -1)
        return "[" + ";".join(" ".join(_xml_number(x) for x in row) for row in a) + "]"
    if isinstance(v, (bool, int, float, np.number)):
        return repr(v)
    return escape(str(v))


def _xml_number(x):
    from xml.sax.saxutils import escape

    try:
        return repr(float(x))
    except (TypeError, ValueError):
        return escape(str(x))


def _xml_of(tag, v, out, depth=0):
    """Serialise a nested dict tree as the ISB XML variant (iteratively deep-safe)."""
    stack = [(tag, v, False)]
    while stack:
        tag, v, closing = stack.pop()
        if closing:
            out.append(f"</{tag}>")
        elif isinstance(v, dict):
            out.append(f"<{tag}>")
            stack.append((tag, None, True))
            for k, c in reversed(list(v.items())):
                stack.append((k, c, False))
        elif isinstance(v, list) and v and all(isinstance(c, dict) for c in v):
            for c in reversed(v):
                stack.append((tag, c, False))
        else:
            out.append(f"<{tag}>{_xml_literal(np.asarray(v) if isinstance(v, list) else v)}"
                       f"</{tag}>")
    return out


def _xml_text_mutation(rng, text):
    kind = int(rng.integers(9))
    if kind == 0:  # a number in a matrix literal
        nums = [m.span() for m in re.finditer(r"-?\d+\.\d+(e-?\d+)?", text[:200_000])]
        a, b = _pick(rng, nums)
        v = _pick(rng, NUMBERS[:-1] + ["1;2", "]", "[", "1 2"])
        return text[:a] + v + text[b:], f"number at {a} -> {v!r}"
    if kind == 1:  # a tag renamed or unbalanced
        tags = [m.span(1) for m in re.finditer(r"<(/?[A-Za-z_][\w]*)>", text)]
        a, b = _pick(rng, tags)
        v = _pick(rng, ["x", "R_thigh", "1bad", "", "a b"])
        return text[:a] + v + text[b:], f"tag {text[a:b]!r} -> {v!r}"
    if kind == 2:  # billion laughs
        ents = '<!ENTITY a "aaaaaaaaaa">' + "".join(
            f'<!ENTITY {chr(98 + i)} "{("&" + chr(97 + i) + ";") * 10}">' for i in range(9))
        body = text.split("?>", 1)[-1].replace("<Motor_task_description>",
                                                "<Motor_task_description>&j;", 1)
        return f'<?xml version="1.0"?><!DOCTYPE data [{ents}]>{body}', "entity expansion"
    if kind == 3:  # external entity
        body = text.split("?>", 1)[-1].replace("<Motor_task_description>",
                                                "<Motor_task_description>&x;", 1)
        return ('<?xml version="1.0"?><!DOCTYPE data [<!ENTITY x SYSTEM '
                f'"file:///etc/hostname">]>{body}'), "external entity"
    if kind == 4:  # deep nesting
        depth = _pick(rng, [5000, 100_000])
        return text.replace("<trial01>", "<trial01>" + "<d>" * depth, 1).replace(
            "</trial01>", "</d>" * depth + "</trial01>", 1), f"{depth} nested elements"
    if kind == 5:  # huge number literal
        v = _pick(rng, ["9" * 100_000, "1e" + "9" * 50, "0." + "0" * 100_000 + "1"])
        a = text.find("<age>") + 5
        b = text.find("</age>")
        if rng.integers(2):
            a = text.find("<gta>") + 6
            b = a + text[a:].find(" ")
        return text[:a] + v + text[b:], f"huge number ({len(v)} chars)"
    if kind == 6:  # encoding declaration lies / BOM / CRLF
        op = int(rng.integers(3))
        if op == 0:
            return text.replace('encoding="utf-8"', 'encoding="utf-16"'), "encoding lies"
        if op == 1:
            return "\ufeff" + text.replace("\n", "\r\n"), "BOM + CRLF"
        return text.replace("Benoit", "Beno\udcff", 1), "lone surrogate"
    if kind == 7:  # an element duplicated / removed
        m = _pick(rng, list(re.finditer(r"<(gRa|gta|M0\d|R_thigh|R_shank|info|evt)>", text)))
        end = text.find(f"</{m.group(1)}>", m.end()) + len(m.group(1)) + 3
        if rng.integers(2):
            return text[:end] + text[m.start():end] + text[end:], f"{m.group(1)} duplicated"
        return text[:m.start()] + text[end:], f"{m.group(1)} removed"
    return text.replace("<data>", '<data a="1" b="&lt;">', 1).replace(
        "<info>", "<info><![CDATA[]]><?pi x?><!-- c -->", 1), "attributes, CDATA, PI"


def build_isb_xml(rng, src, out):
    text = _bytes(src).decode("utf-8")
    kind = int(rng.integers(4))
    if kind == 0:
        data, note = _byte_mutation(rng, _bytes(src))
        out.write_bytes(data)
        return note
    if kind == 1:
        t, note = _xml_text_mutation(rng, text)
        out.write_bytes(t.encode("utf-8", "surrogateescape"))
        return note
    name, tree = _isb_tree(src)
    tree, note = _isb_semantic(rng, tree, mat=False)
    root = Path(src).stem if kind == 2 else "data"
    body = "".join(_xml_of(root, tree, []))
    out.write_text('<?xml version="1.0" encoding="utf-8"?>\n' + body, encoding="utf-8")
    return note


# ================================================================================= TRC
def _ragged(rng, row, extra):
    """A row cut short, or with extra cells."""
    if rng.integers(2):
        del row[int(rng.integers(1, len(row))):]
    else:
        row.extend(extra)


def _trc_parts(path):
    lines = _bytes(path).decode("utf-8").splitlines()
    return lines[:5], [ln.split("\t") for ln in lines[5:] if ln.strip()]


def build_trc(rng, src, out):
    head, rows = _trc_parts(src)
    head = list(head)
    rows = [list(r) for r in rows[:int(rng.integers(5, 40))]]
    kind = int(rng.integers(16))
    keys, vals = head[1].split("\t"), head[2].split("\t")
    note = ""
    if kind == 0:
        j = int(rng.integers(len(keys)))
        v = _pick(rng, NUMBERS + ["60", "151", "99999999999", "-3"])
        vals[j] = v
        head[2] = "\t".join(vals)
        note = f"{keys[j]} = {v!r}"
    elif kind == 1:
        j = int(rng.integers(len(keys)))
        del keys[j]
        del vals[j]
        head[1], head[2] = "\t".join(keys), "\t".join(vals)
        note = "header key deleted"
    elif kind == 2:
        v = _pick(rng, ["MM", "millimeters", "", "m ", "cm", "km", "in", "mm\tmm"])
        vals[keys.index("Units")] = v
        head[2] = "\t".join(vals)
        note = f"Units = {v!r}"
    elif kind in (3, 4):
        cells = head[3].split("\t")
        names = [j for j, c in enumerate(cells) if j >= 2 and c.strip()]
        a, b = _pick(rng, names), _pick(rng, names)
        if kind == 3:
            cells[b] = cells[a]
            note = f"label {b} duplicates {cells[a]!r}"
        else:
            cells[a] = _pick(rng, ["", " ", "\x00"])
            note = f"label column {a} emptied"
        head[3] = "\t".join(cells)
    elif kind == 5:
        for _ in range(int(rng.integers(1, 30))):
            r = _pick(rng, rows)
            r[int(rng.integers(2, len(r)))] = _pick(rng, NUMBERS)
        note = "bad numbers in marker cells"
    elif kind == 6:
        for r in rows[::int(rng.integers(1, 4))]:
            _ragged(rng, r, ["1"] * 7)
        note = "ragged rows"
    elif kind == 7:
        op = _pick(rng, ["reversed", "repeated", "nan", "1e308", "negative", "constant"])
        col = [r[1] for r in rows]
        if op == "reversed":
            col = col[::-1]
        elif op == "repeated":
            col[len(col) // 2] = col[0]
        elif op == "nan":
            col[0] = "nan"
        elif op == "1e308":
            col = [repr(1e308 * (i + 1) / len(col)) for i in range(len(col))]
        elif op == "negative":
            col = [repr(-float(c)) for c in col]
        else:
            col = ["0.5"] * len(col)
        for r, c in zip(rows, col):
            r[1] = c
        note = f"time column {op}"
    elif kind == 8:
        rows = rows[:int(rng.integers(0, 3))]
        note = f"{len(rows)} data rows"
    elif kind == 9:
        text = "\n".join(head + ["\t".join(r) for r in rows])
        op = int(rng.integers(3))
        text = ("\ufeff" + text) if op == 0 else text.replace("\n", "\r\n") if op == 1 \
            else text.replace("\n", "\r")
        out.write_text(text, encoding="utf-8", newline="")
        return ["BOM", "CRLF", "CR only"][op]
    elif kind == 10:
        text = "\n".join(head + ["\t".join(r) for r in rows]).encode()
        at = int(rng.integers(len(text)))
        out.write_bytes(text[:at] + garbage(rng, 64) + text[at:])
        return f"binary garbage at {at}"
    elif kind == 11:
        text = "\n".join(head + ["\t".join(r) for r in rows])
        sep = _pick(rng, [" ", ",", "  "])
        out.write_text(text.replace("\t", sep), encoding="utf-8")
        return f"separator {sep!r}"
    elif kind == 12:
        del head[4 if rng.integers(2) else 0]
        note = "a header line removed"
    elif kind in (14, 15):  # readable numbers that make no model
        n = (len(rows[0]) - 2) // 3
        a = np.array([[float(c) if c.strip() else np.nan for c in r[2:2 + 3 * n]]
                      + [np.nan] * (3 * n - len(r[2:2 + 3 * n])) for r in rows])
        pts, note = degenerate(rng, a.reshape(len(rows), n, 3))
        rows = [r[:2] + ["" if not np.isfinite(v) else repr(float(v)) for v in p.ravel()]
                for r, p in zip(rows, pts)]
        note = f"degenerate markers: {note}"
    else:
        data, note = _byte_mutation(rng, _bytes(src)[:20000])
        out.write_bytes(data)
        return note
    out.write_text("\n".join(head + ["\t".join(r) for r in rows]) + "\n", encoding="utf-8")
    return note


# ======================================================================= pose CSV files
@functools.cache
def _csv_parts(path):
    lines = _bytes(path).decode("utf-8").splitlines()
    comments = [ln for ln in lines if ln.startswith("#")]
    table = [r for r in csv.reader(ln for ln in lines if not ln.startswith("#") and ln)]
    return comments, table[0], table[1:]


def _csv_text(comments, header, rows, eol="\n"):
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator=eol)
    for c in comments:
        buf.write(c + eol)
    w.writerow(header)
    w.writerows(rows)
    return buf.getvalue()


def _quaternion_table(header, rows, rng):
    """The table with r11..r33 replaced by qw..qz (identity, some zero or not unit)."""
    i = header.index("r11")
    header = header[:i] + ["qw", "qx", "qy", "qz"] + header[i + 9:]
    q = _pick(rng, [["0", "0", "0", "0"], ["2", "0", "0", "0"], ["nan", "0", "0", "0"],
                    ["1e308", "1e308", "0", "0"], ["1e-320", "0", "0", "0"]])
    out = []
    for k, r in enumerate(rows):
        out.append(r[:i] + (q if k % 3 == 0 else ["1", "0", "0", "0"]) + r[i + 9:])
    return header, out


def build_poses_csv(rng, src, out):
    comments, header, rows = _csv_parts(src)
    header, rows = list(header), [list(r) for r in rows[:int(rng.integers(4, 60))]]
    kind = int(rng.integers(16))
    eol, note = "\n", ""
    if kind == 0:
        j = int(rng.integers(len(header)))
        name = header.pop(j)
        for r in rows:
            del r[j]
        note = f"column {name} dropped"
    elif kind == 1:
        j = int(rng.integers(len(header)))
        new = _pick(rng, [header[j].upper(), " " + header[j], "r11", "origin_x_cm", "", "x"])
        note = f"column {header[j]} renamed {new!r}"
        header[j] = new
    elif kind == 2:
        for r in rows[::int(rng.integers(1, 4))]:
            _ragged(rng, r, ["1", "2"])
        note = "ragged rows"
    elif kind == 3:
        header, rows = _quaternion_table(header, rows, rng)
        note = f"quaternions, every third {rows[0][2:6]}"
    elif kind == 4:
        for _ in range(int(rng.integers(1, 10))):
            r = _pick(rng, rows)
            j = int(rng.integers(len(r)))
            r[j] = _pick(rng, NUMBERS)
        note = "bad numbers"
    elif kind == 5:
        op = _pick(rng, ["nan", "duplicate", "reversed", "1e308", "inf"])
        for k, r in enumerate(rows):
            r[0] = {"nan": "nan", "inf": "inf", "1e308": repr(1e308 - k),
                    "duplicate": "0.0", "reversed": repr(100.0 - k)}[op] \
                if op != "nan" or k < 2 else r[0]
        note = f"time_s {op}"
    elif kind == 6:
        seg = _pick(rng, ["thigh", "shank"])
        rows = [r for r in rows if r[1] != seg] or rows[:1]
        note = f"only one segment ({seg} rows removed)"
    elif kind == 7:
        rows[int(rng.integers(len(rows)))][1] = _pick(rng, ["Thigh ", "femur", "", "THIGH",
                                                            "shank\x00"])
        note = "segment name changed"
    elif kind == 8:
        rows = [r for k, r in enumerate(rows) if k != 1]
        note = "one shank row removed (segments with different frames)"
    elif kind == 9:
        text = _csv_text(comments, header, rows)
        op = int(rng.integers(4))
        if op == 0:
            data = b"\xef\xbb\xbf" + text.encode()
        elif op == 1:
            data = text.replace("\n", "\r\n").encode()
        elif op == 2:
            data = text.replace(",", ";").encode()
        else:
            data = text.replace("\n", "\r").encode()
        out.write_bytes(data)
        return ["BOM", "CRLF", "semicolons", "CR only"][op]
    elif kind == 10:
        op = int(rng.integers(4))
        data = [b"", b"#only\n#comments\n", (",".join(header) + "\n").encode(),
                ("#" + "x" * 100_000 + "\n").encode() + _csv_text([], header, rows).encode()][op]
        out.write_bytes(data)
        return ["empty", "comments only", "header only", "100 kB comment"][op]
    elif kind == 11:
        header = header + header[2:5]
        rows = [r + r[2:5] for r in rows]
        note = "duplicate columns r11 r12 r13"
    elif kind == 12:
        header = header + ["origin_x_m", "origin_y_m", "origin_z_m"]
        rows = [r + ["1e9", "x", ""] for r in rows]
        note = "origin columns in both mm and m"
    elif kind in (14, 15):  # readable poses that make no model
        op = _pick(rng, ["identity at the origin", "thigh = shank", "frozen", "nan origins",
                         "origins 1e6 mm"])
        first = {}
        for r in rows:
            if op == "identity at the origin":
                r[2:14] = ["1", "0", "0", "0", "1", "0", "0", "0", "1", "0", "0", "0"]
            elif op == "thigh = shank":
                if r[1] == "thigh":
                    first["thigh"] = r[2:]
                elif "thigh" in first:
                    r[2:] = first["thigh"]
            elif op == "frozen":
                r[2:] = first.setdefault(r[1], r[2:])
            elif op == "nan origins":
                r[11:14] = ["nan"] * 3
            else:
                r[11:14] = ["1e6"] * 3
        note = f"degenerate poses: {op}"
    else:
        data, note = _byte_mutation(rng, _bytes(src)[:8000])
        out.write_bytes(data)
        return note
    out.write_text(_csv_text(comments, header, rows, eol), encoding="utf-8")
    return note


# ========================================================================= study JSON
#: Study keys that prepare() reads (mutated in the share of cases that run prepare).
PREPARE_KEYS = ("trial", "static", "reference", "static_reference", "marker_set", "side",
                "conditioning", "model_building", "models", "baseline", "elastic",
                "parallel", "solver")
#: Conditioning of the trial files' study runs, in turn.
PIPELINE_CONDITIONING = [{}, {"lowpass_hz": 6.0}, {"fill_gaps": 10}, {"crop": [0, 5]},
                         {"fill_gaps": 100000, "lowpass_hz": 6.0}]
#: Cheap knee models for the cases that run the study (about 60 ms on the demo).
CHEAP_MODELS = ["none", "hinge", "elastic"]
FILE_KEYS = ("trial", "static", "reference", "static_reference", "marker_set")
#: In-range but extreme settings for the demo (169 frames at 60 Hz, five gait events).
EDGES = {
    ("conditioning", "crop"): [[0, 0], [0, 1], [168, 168], [0, 168], [5, 10 ** 9], [3, 2]],
    ("conditioning", "between_events"): [["Right Foot Strike", "Right Foot Strike"],
                                         ["Right Foot Off", "Right Foot Strike", 100000],
                                         ["Right Foot Strike", "Right Foot Off", 1],
                                         ["Right Foot Off", "Right Foot Off"]],
    ("conditioning", "fill_gaps"): [0, 1, 100000],
    ("conditioning", "lowpass_hz"): [1e-300, 1e-6, 0.01, 29.99, 30.0, 100000.0, 0.003,
                                     0.0031, 29.999],
    ("elastic", "w"): [1e-300, 5e-324, 1.0, 0.5, 1e-15, 2e-15],
    ("elastic", "U0"): [[180, 180, 180, 200, 200, 200], [-180, -180, -180, -200, -200, -200],
                        "calibration"],
    ("parallel", "scale"): [0.1, 10.0],
    ("parallel", "calibration"): ["extension"],
    ("solver", "max_iterations"): [1, 2, 10000],
    ("solver", "step_tolerance"): [1e-300, 0.999, 1e-15, 0.01],
    ("solver", "constraint_tolerance"): [1e-300, 0.999, 1e-15, 0.01],
    ("model_building", "knee_centre"): ["functional", "epicondyles"],
    ("model_building", "route"): ["reference", "static"],
    ("model_building", "align"): [False],
    ("", "side"): ["left", "right"],
    ("", "baseline"): ["parallel", "coupling", "elastic"],
    ("", "models"): [["parallel", "coupling"], ["parallel_soft"], ["spherical"]],
    ("", "reference"): [None, "trial"],
    ("", "static"): [None],
    # Small but extreme analyses (each a few solves of the demo).
    ("", "sensitivity"): [{"enabled": True, "runs": 1, "candidates": 1},
                          {"enabled": True, "runs": 2, "candidates": 3, "spread": 1e-300},
                          {"enabled": True, "runs": 3, "candidates": 3, "spread": 10000.0,
                           "zero_spread": 100.0},
                          {"enabled": True, "runs": 3, "candidates": 2, "seed": 2 ** 32 - 1}],
    ("", "w_sweep"): [{"enabled": True, "lo": 1e-300, "hi": 1e-300, "n": 2},
                      {"enabled": True, "lo": 1e-5, "hi": 1e-11, "n": 3},
                      {"enabled": True, "lo": 5e-324, "hi": 1.0, "n": 3},
                      {"enabled": True, "lo": 1e-8, "hi": 1e-8, "n": 2}],
}


def _special_path(rng, folder, key):
    """A path to a folder, a missing file, /dev/zero, a FIFO... (made in ``folder``)."""
    ext = {"trial": ".trc", "static": ".c3d", "reference": ".csv",
           "static_reference": ".csv", "marker_set": ".json"}[key]
    kind = _pick(rng, ["folder", "missing", "dev_zero", "zero_link", "fifo", "dotdot",
                       "escape", "abs", "empty", "nul", "long", "wrong_type_file", "upper",
                       "preset"])
    if kind == "zero_link":
        link = folder / f"zero{ext}"
        if not link.is_symlink():
            os.symlink("/dev/zero", link)
        return link.name, kind
    if kind == "fifo":
        fifo = folder / f"fifo{ext}"
        if not fifo.exists():
            os.mkfifo(fifo)
        return fifo.name, kind
    return {"folder": ".", "missing": f"missing{ext}", "dev_zero": "/dev/zero",
            "dotdot": "..", "escape": "../../x" + ext, "abs": "/abs/x" + ext, "empty": "",
            "nul": "a\x00b" + ext, "long": "x" * 5000 + ext,
            "wrong_type_file": "study.json" if key != "marker_set" else "dynamic.c3d",
            "upper": "DYNAMIC.C3D" if key != "marker_set" else "MARKERSET.JSON",
            "preset": "preset:../../etc/passwd"}[kind], kind


@functools.cache
def _json_of(path):
    return json.loads(_bytes(path))


def build_study(rng, src, out, run_share):
    """A mutated study in the demo folder copy; ``run_share``: mutate what prepare reads."""
    from solver.study.study_file import default_settings

    base = _json_of(src)
    if run_share:
        base = dict(base, models=list(CHEAP_MODELS))
    kind = int(rng.integers(6))
    if run_share and kind in (3, 4):  # the run share: in-range extremes, two at once
        d = dict(base)
        notes = []
        if rng.integers(3) == 0:  # a valid stiffness matrix, scaled to an extreme
            st = json.loads(json.dumps(default_settings()["elastic"]["stiffness"]))
            f = _pick(rng, [1e-300, 1e-30, 1e30, 1e300, 1e-9, 1e-3, 1e3, 1e5])
            st["upper_triangle"] = [[v * f for v in row] for row in st["upper_triangle"]]
            d["elastic"] = {"stiffness": st}
            notes.append(f"elastic.stiffness x {f:g}")
        for _ in range(2):
            (sec, key), values = _pick(rng, list(EDGES.items()))
            v = _pick(rng, values)
            if sec:
                d[sec] = dict(d.get(sec) or {}, **{key: v})
            else:
                d[key] = v
            notes.append(f"{sec + '.' if sec else ''}{key} = {json.dumps(v)}")
        out.write_text(json.dumps(d), encoding="utf-8")
        return "extremes: " + ", ".join(notes)
    if kind <= 1:  # a path setting
        key = _pick(rng, FILE_KEYS)
        value, how = _special_path(rng, out.parent, key)
        out.write_text(json.dumps(dict(base, **{key: value})), encoding="utf-8")
        return f"{key} = {how} ({value[:40]!r})"
    if kind == 2:  # a full settings document, one leaf changed (every key reachable)
        full = json.loads(json.dumps(default_settings()))
        full.update(base)
        keys = PREPARE_KEYS if run_share else None
        paths = [p for p in _paths(full) if p and p[0] not in ("format", "version")
                 and (keys is None or p[0] in keys) and "stiffness" not in p[:2]]
        p = _pick(rng, paths)
        v = _pick(rng, WRONG + [[5, 2], [-1, 10], [0, 10 ** 9], [0], ["a", "b"], 0.5, 1e-300,
                                ["HellStrike", "HellStrike"], 10 ** 9])
        _set(full, p, copy.deepcopy(v))
        out.write_text(json.dumps(full), encoding="utf-8")
        return f"{_dotted(p)} = {json.dumps(v)}"
    if kind == 3:
        data, note = _json_text_mutation(rng, json.dumps(base, indent=1))
        out.write_bytes(data)
        return "text: " + note
    if kind == 4 and rng.integers(2):
        data, note = _byte_mutation(rng, json.dumps(base, indent=1).encode())
        out.write_bytes(data)
        return note
    if kind == 5 and rng.integers(2):  # the elastic stiffness matrix, one leaf changed
        st = json.loads(json.dumps(default_settings()["elastic"]))
        p = _pick(rng, [q for q in _paths(st) if q])
        v = _pick(rng, WRONG + [-1e9, 1e9])
        _set(st, p, copy.deepcopy(v))
        out.write_text(json.dumps(dict(base, elastic=st)), encoding="utf-8")
        return f"elastic.{_dotted(p)} = {json.dumps(v)}"
    tree, note, text = _json_structural(rng, base)
    out.write_text(text if text is not None else json.dumps(tree), encoding="utf-8")
    return note


# ===================================================================== marker-set JSON
def build_marker_set(rng, src, out):
    base = _json_of(src)
    kind = int(rng.integers(8))
    tree = copy.deepcopy(base)
    if kind == 0:
        tree["tracking"] = {"thigh": tree["tracking"]["shank"], "shank": tree["tracking"]["thigh"]}
        note = "segments swapped"
    elif kind == 1:
        seg = _pick(rng, ["thigh", "shank"])
        lab = tree["tracking"][seg][0]
        other = "shank" if seg == "thigh" else "thigh"
        target = _pick(rng, [seg, other])
        tree["tracking"][target].append(copy.deepcopy(lab))
        note = f"label {lab!r} of the {seg} repeated in the {target}"
    elif kind == 2:
        roles = list(tree.get("landmarks") or {})
        if roles:
            r = _pick(rng, roles)
            op = _pick(rng, ["deleted", "null", "absent label", "[]", "number"])
            if op == "deleted":
                del tree["landmarks"][r]
            else:
                tree["landmarks"][r] = {"null": None, "absent label": "NOPE", "[]": [],
                                        "number": 3}[op]
            note = f"landmark role {r} {op}"
        else:
            tree["landmarks"] = {"lateral_epicondyle": 5}
            note = "landmarks with a number"
    elif kind == 3:
        v = _pick(rng, [0, -1, float("nan"), 1e308, "0.4", None, [0.4], float("inf")])
        tree["hip"] = dict(tree.get("hip") or {}, distance_m=v)
        note = f"hip.distance_m = {v!r}"
    elif kind == 4:
        seg = _pick(rng, ["thigh", "shank"])
        v = _pick(rng, [["*"], ["["], [["{S}"]], [tree["tracking"][seg][0]], [5], [[5, None]],
                        tree["tracking"][seg][:2], ["{S}{S}*"]])
        tree["tracking"][seg] = v
        note = f"tracking.{seg} = {json.dumps(v)}"
    elif kind == 5:
        data, note = _json_text_mutation(rng, json.dumps(base, indent=1))
        if rng.integers(2):
            data, note = _byte_mutation(rng, json.dumps(base, indent=1).encode())
        out.write_bytes(data)
        return note
    else:
        tree, note, text = _json_structural(rng, base)
        if text is not None:
            out.write_text(text, encoding="utf-8")
            return note
    out.write_text(json.dumps(tree), encoding="utf-8")
    return note


# ================================================================ trials the runs need
@functools.lru_cache(maxsize=1)
def _demo_trial():
    """The demo's dynamic trial with its static, segments unassigned."""
    from dataclasses import replace

    from solver.trials.load import load_trial

    dyn = load_trial(DEMO / "dynamic.c3d")
    static = load_trial(DEMO / "static.c3d")
    return replace(dyn, segment_of={}, static=replace(static, segment_of={}))


@functools.cache
def _paired_trial(src, shared):
    """The trial a marker set is meant for (the demo trial when its file is absent)."""
    from dataclasses import replace

    from solver.trials.load import load_trial

    shared = Path(shared) if shared else None
    name = Path(src).stem
    files = {"isb_sta": ("isb_sta/dataSample_NTU_stepUp.mat", None),
             "opensim_gait2392": ("trc/subject01_walk1.trc", "trc/subject01_static.trc"),
             "clusters_hybrid_static": ("c3d/c3d_org/Walking_Hybrid_1_1.c3d",
                                        "c3d/c3d_org/Standing_Hybrid_1.c3d")}
    if name in files and shared is not None and (shared / files[name][0]).is_file():
        dyn, stat = files[name]
        t = replace(load_trial(shared / dyn), segment_of={})
        if stat and (shared / stat).is_file():
            t = replace(t, static=replace(load_trial(shared / stat), segment_of={}))
        return t
    return _demo_trial()


# ================================================================== cases and running
BUILDERS = {"c3d": (build_c3d, ".c3d"), "isb_mat": (build_isb_mat, ".mat"),
            "isb_xml": (build_isb_xml, ".xml"), "trc": (build_trc, ".trc"),
            "poses_csv": (build_poses_csv, ".csv"), "study": (build_study, ".json"),
            "marker_set": (build_marker_set, ".json")}


@dataclass
class Case:
    fmt: str
    k: int
    source: str = ""
    note: str = ""
    path: str = ""
    run_share: bool = False
    fmt_entry: str = ""  # the entry points to drive, when not those of ``fmt``


#: Study documents that failed once (found by the fuzz runs), rebuilt exactly whatever the
#: generator becomes: (what, settings over the demo study with CHEAP_MODELS). In
#: "elastic", "stiffness_scale" scales the R2016 matrix and "stiffness_set" sets one
#: upper-triangle entry [row, column, value].
REGRESSION_STUDIES = [
    ("lowpass 1e-300 Hz: LinAlgError in conditioning.lowpass",
     {"conditioning": {"lowpass_hz": 1e-300}}),
    ("elastic.w 5e-324: LinAlgError (SVD) in solve._dense_step",
     {"elastic": {"w": 5e-324}}),
    ("stiffness x 1e-300 and w 1e-300: LinAlgError (SVD) in solve._dense_step",
     {"elastic": {"stiffness_scale": 1e-300, "w": 1e-300}, "static": None}),
    ("w sweep from 5e-324: LinAlgError (SVD) in solve._dense_step",
     {"w_sweep": {"enabled": True, "lo": 5e-324, "hi": 1.0, "n": 3}}),
    ("reduced stiffness not SPD: StiffnessMatrixError from joint_models.elastic",
     {"elastic": {"stiffness_set": [3, 2, 1e308]}}),
    ("sensitivity draws no SPD candidate: StiffnessMatrixError from sample_stiffness",
     {"sensitivity": {"enabled": True, "runs": 3, "candidates": 3, "spread": 10000.0,
                      "zero_spread": 100.0}}),
]


def _regression_study(k, out):
    from solver.study.study_file import default_settings

    what, over = REGRESSION_STUDIES[k % len(REGRESSION_STUDIES)]
    d = dict(_json_of(DEMO / "study.json"), models=list(CHEAP_MODELS))
    for sec, v in over.items():
        if not isinstance(v, dict):
            d[sec] = v
            continue
        v = dict(v)
        st = json.loads(json.dumps(default_settings()["elastic"]["stiffness"]))
        if "stiffness_scale" in v:
            f = v.pop("stiffness_scale")
            st["upper_triangle"] = [[x * f for x in row] for row in st["upper_triangle"]]
            v["stiffness"] = st
        if "stiffness_set" in v:
            i, j, x = v.pop("stiffness_set")
            st["upper_triangle"][i][j] = x
            v["stiffness"] = st
        d[sec] = v
    out.write_text(json.dumps(d), encoding="utf-8")
    return what


def build(fmt, k, seed, folder, srcs):
    """Write case ``(fmt, k)`` into ``folder`` (study files go in its ``demo/`` copy)."""
    rng = _rng(seed, fmt, k)
    case = Case(fmt, k)
    if fmt == "study_regression":  # exact documents, run like the study run share
        case.fmt_entry, case.run_share, case.source = "study", True, "study.json"
        path = Path(folder) / "demo" / f"regression{k}.json"
        path.parent.mkdir(parents=True, exist_ok=True)
        case.note, case.path = _regression_study(k, path), str(path)
        return case
    if fmt == "selftest":
        case.note = SELFTESTS[k % len(SELFTESTS)]
        case.path = str(Path(folder) / f"self{k}.txt")
        Path(case.path).write_text("x")
        return case
    src = srcs[fmt][int(rng.integers(len(srcs[fmt])))]
    case.source = src.name
    fn, ext = BUILDERS[fmt]
    (Path(folder) / "demo").mkdir(parents=True, exist_ok=True)
    if fmt == "study":
        case.run_share = k % 4 == 0  # a quarter of the study cases run prepare + 3 models
        path = Path(folder) / "demo" / f"case{k}{ext}"
        case.note = fn(rng, src, path, case.run_share)
    else:
        path = Path(folder) / f"case{k}{ext}"
        case.note = fn(rng, src, path)
    case.path = str(path)
    return case


#: Deterministic misbehaviours that prove the runner classifies them (tests only).
SELFTESTS = ("ok", "trial_error", "key_error", "segfault", "hang", "allocate", "wrapped_memory",
             "modify_input", "write_file")


def _selftest(kind, path):
    from solver.trials.trial import TrialError

    if kind == "trial_error":
        raise TrialError(path, "field", "expected something")
    if kind == "key_error":
        return {}["missing"]
    if kind == "segfault":
        import ctypes

        ctypes.string_at(0)
    if kind == "hang":
        while True:
            time.sleep(0.01)
    if kind == "allocate":
        return np.ones(3 << 30, dtype=np.uint8).sum()
    if kind == "modify_input":
        Path(path).write_text("changed")
    if kind == "write_file":
        Path(path).with_name("written.txt").write_text("x")
    if kind == "wrapped_memory":
        try:
            bytearray(8 << 30)
        except MemoryError:
            raise TrialError(path, "", "not readable (MemoryError)") from None


def run_entry(case, shared, stage):
    """Drive the entry points for one case; ``stage[0]`` says how far it got."""
    fmt, path = case.fmt_entry or case.fmt, case.path
    if fmt == "selftest":
        stage[0] = "selftest"
        return _selftest(case.note, path)
    if fmt == "study":
        from solver.study.run import prepare, run_study
        from solver.study.study_file import Study

        stage[0] = "Study.load"
        study = Study.load(path)
        if case.run_share:
            stage[0] = "run.prepare"
            p = prepare(study)
            stage[0] = "run.run_study"
            run_study(study, prepared=p)
        return None
    if fmt == "marker_set" and case.k % 3 == 0:  # a third through a study run
        from solver.study.run import prepare, run_study

        stage[0] = "pipeline: study"
        study = _marker_set_study(case, shared)
        stage[0] = "pipeline: run.prepare"
        p = prepare(study)
        stage[0] = "pipeline: run.run_study"
        run_study(study, prepared=p)
        return None
    if fmt == "marker_set":
        from solver.trials.marker_sets import MarkerSet, assign_segments, build_model_from_static
        from solver.trials.validate import validate_for_mko

        stage[0] = "MarkerSet.load"
        ms = MarkerSet.load(path)
        stage[0] = "(paired trial)"
        trial = _paired_trial(case.source, shared)
        stage[0] = "assign_segments"
        assigned = assign_segments(trial, ms)
        stage[0] = "validate_for_mko"
        validate_for_mko(assigned)
        if trial.static is not None:
            stage[0] = "build_model_from_static"
            build_model_from_static(trial, ms)
        return None
    from solver.trials.load import describe, format_description, load_trial

    if fmt == "poses_csv":
        from solver.trials.poses_csv import read_poses_csv

        stage[0] = "read_poses_csv"
        read_poses_csv(path)
    stage[0] = "load_trial"
    trial = load_trial(path)
    stage[0] = "describe (kneemko inspect)"
    format_description(json.loads(json.dumps(describe(trial))))
    if trial.segment_of:  # as kneemko inspect does
        from solver.trials.validate import validate_for_mko

        stage[0] = "validate_for_mko (kneemko inspect)"
        validate_for_mko(trial)
    if case.k % 3 == 0:  # a third of the trial files go on through a study run
        from solver.study.run import prepare, run_study

        stage[0] = "pipeline: study"
        study = _pipeline_study(case, shared)
        if study is not None:
            stage[0] = "pipeline: run.prepare"
            p = prepare(study)
            stage[0] = "pipeline: run.run_study"
            run_study(study, prepared=p)
    return None


def _marker_set_study(case, shared):
    """A study naming the mutated marker set, around the trial it is meant for."""
    from solver.study.study_file import Study

    path = os.path.abspath(case.path)
    sh = Path(shared) if shared else None
    name = Path(case.source).stem
    kw = dict(marker_set=path, models=list(CHEAP_MODELS))
    if sh is not None and name == "isb_sta":
        return Study.for_trial(str(sh / "isb_sta/dataSample_NTU_stepUp.mat"), **kw)
    if sh is not None and name == "opensim_gait2392":
        return Study.for_trial(str(sh / "trc/subject01_walk1.trc"),
                               static=str(sh / "trc/subject01_static.trc"), **kw)
    if sh is not None and name == "clusters_hybrid_static":
        c = sh / "c3d/c3d_org"
        return Study.for_trial(str(c / "Walking_Hybrid_1_1.c3d"),
                               static=str(c / "Standing_Hybrid_1.c3d"), **kw)
    d = dict(_json_of(DEMO / "study.json"), **kw)
    return Study.from_dict(d, folder=str(DEMO), path=str(DEMO / "study.json"))


def _pipeline_study(case, shared):
    """The study ``kneemko run`` would make of the mutated file (three cheap models):
    the demo study with the file in its place, ISB files on their own, a TRC with the
    other OpenSim trial as static or dynamic."""
    from solver.study.study_file import Study

    path = os.path.abspath(case.path)
    # Conditioning too (kneemko inspect --lowpass/--fill-gaps/--crop): one per case.
    kw = dict(models=list(CHEAP_MODELS), conditioning=PIPELINE_CONDITIONING[
        (case.k // 3) % len(PIPELINE_CONDITIONING)])
    if case.fmt in ("isb_mat", "isb_xml"):
        centre = ("functional", "epicondyles")[(case.k // 3) % 2]
        return Study.for_trial(path, model_building={"knee_centre": centre}, **kw)
    if case.fmt == "trc":
        trc = Path(shared or SHARED) / "trc"
        if "static" in case.source:
            return Study.for_trial(str(trc / "subject01_walk1.trc"), static=path, **kw)
        return Study.for_trial(path, static=str(trc / "subject01_static.trc"), **kw)
    key = {("c3d", True): "static", ("c3d", False): "trial",
           ("poses_csv", True): "static_reference",
           ("poses_csv", False): "reference"}[(case.fmt, "static" in case.source)]
    d = dict(_json_of(DEMO / "study.json"), **kw, **{key: path})
    return Study.from_dict(d, folder=str(DEMO), path=str(DEMO / "study.json"))


def _where(tb, n=2):
    """The last ``n`` frames of a traceback as 'file:line func', paths from the repo,
    preceded by the innermost project frame when it is not among them."""
    frames = [f"{_short_path(f.filename)}:{f.lineno} {f.name}"
              for f in traceback.extract_tb(tb)]
    return _with_origin(frames, n)


def _with_origin(frames, n=2):
    """``frames`` (outermost first) cut to the last ``n``, plus the innermost frame of
    the project's own code (solver/, app/, kneemko/) if it is not among them."""
    own = [f for f in frames if f.startswith(("solver/", "app/", "kneemko/"))]
    last = frames[-n:]
    if own and own[-1] not in last:
        last = [own[-1]] + last
    return last


def _short_path(p):
    p = str(p)
    for base in (str(ROOT) + os.sep, sys.prefix + os.sep):
        if p.startswith(base):
            return p[len(base):]
    return re.sub(r".*/site-packages/", "", p)


def _memory_in_chain(exc):
    seen = set()
    while exc is not None and id(exc) not in seen:
        seen.add(id(exc))
        if isinstance(exc, MemoryError) or "MemoryError" in str(exc)[:2000]:
            return True
        exc = exc.__cause__ or exc.__context__
    return False


def _peak_reset():
    try:
        with open("/proc/self/clear_refs", "w") as fh:
            fh.write("5")
    except OSError:
        pass


def _peak_mb():
    try:
        with open("/proc/self/status") as fh:
            for line in fh:
                if line.startswith("VmHWM:"):
                    return int(line.split()[1]) / 1024
    except OSError:
        pass
    import resource

    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def _listing(folder):
    out = {}
    for dirpath, _, files in os.walk(folder):
        for f in files:
            p = os.path.join(dirpath, f)
            try:
                st = os.lstat(p)
                out[p] = (st.st_size, st.st_mtime_ns)
            except OSError:
                pass
    return out


def _digest(path):
    p = Path(path)
    if p.is_file() and not p.is_symlink():
        return hashlib.sha1(p.read_bytes()).hexdigest()
    return None


def run_one(case, shared):
    """Run one built case in this process; the result as a JSON-friendly dict."""
    from solver.trials.trial import TrialError

    res = {"fmt": case.fmt, "k": case.k, "source": case.source, "note": case.note[:160],
           "stage": "", "outcome": "ok", "exc": "", "msg": "", "where": [], "seconds": 0.0,
           "peak_mb": 0.0}
    folder = Path(case.path).parent
    before, digest = _listing(folder), _digest(case.path)
    stage = [""]
    _peak_reset()
    t0 = time.perf_counter()
    try:
        run_entry(case, shared, stage)
    except Exception as exc:  # noqa: BLE001 - every exception is classified below
        res.update(exc=type(exc).__name__, msg=str(exc).splitlines()[0][:300] if str(exc)
                   else "", where=_where(exc.__traceback__))
        if isinstance(exc, MemoryError) or _memory_in_chain(exc):
            res["outcome"] = "memory"
        elif type(exc) is TrialError:
            res["outcome"] = "TrialError"
        else:
            res["outcome"] = "exception"
    res["seconds"] = round(time.perf_counter() - t0, 4)
    res["stage"] = stage[0]
    res["peak_mb"] = round(_peak_mb(), 1)
    if res["outcome"] in ACCEPTABLE and res["peak_mb"] > PEAK_LIMIT_MB:
        res.update(outcome="memory", msg=f"peak resident size {res['peak_mb']:.0f} MB "
                   f"(limit {PEAK_LIMIT_MB} MB) for a {_size(case.path)} input; "
                   + res["msg"])
    after = _listing(folder)
    if digest is not None and _digest(case.path) != digest:
        res.update(outcome="modified_input", msg="the input file was changed")
    new = sorted(set(after) - set(before))
    if new:
        res.update(outcome="wrote_files", msg="files appeared: " + ", ".join(
            os.path.relpath(p, folder) for p in new[:5]))
    return res


def _size(path):
    try:
        return f"{os.path.getsize(path) / 1024:.0f} kB"
    except OSError:
        return "?"


# ------------------------------------------------------------------------ child side
def _say(obj):
    sys.stdout.write(f"{TAG} {json.dumps(obj)}\n")
    sys.stdout.flush()


def child_main():
    """Run the cases of the JSON job on stdin, one status line per case on stdout."""
    job = json.loads(sys.stdin.read())
    if job.get("mem_limit"):
        import resource

        resource.setrlimit(resource.RLIMIT_AS, (job["mem_limit"], job["mem_limit"]))
    sys.path.insert(0, str(ROOT))
    warnings.simplefilter("ignore")
    faulthandler.enable()
    folder = Path(job["folder"])
    (folder / "cases").mkdir(parents=True, exist_ok=True)
    if not (folder / "cases" / "demo").is_dir():
        shutil.copytree(DEMO, folder / "cases" / "demo",
                        ignore=shutil.ignore_patterns("__init__.py", "__pycache__"))
    srcs = sources(job["shared"])
    _say({"ready": True})
    for fmt, k, seed in job["cases"]:
        _say({"start": [fmt, k, seed]})
        faulthandler.dump_traceback_later(job["timeout"], exit=True)
        try:
            case = build(fmt, k, seed, folder / "cases", srcs)
        except Exception as exc:  # noqa: BLE001 - a harness bug, reported as such
            faulthandler.cancel_dump_traceback_later()
            _say({"result": {"fmt": fmt, "k": k, "seed": seed, "source": "", "note": "",
                             "stage": "build",
                             "outcome": "generator", "exc": type(exc).__name__,
                             "msg": str(exc)[:300], "where": _where(exc.__traceback__),
                             "seconds": 0.0, "peak_mb": 0.0}})
            continue
        _say({"built": {"source": case.source, "note": case.note[:160]}})
        try:
            res = run_one(case, job["shared"])
        finally:
            faulthandler.cancel_dump_traceback_later()
        _cleanup(case)
        _say({"result": dict(res, seed=seed)})
    return 0


def _cleanup(case):
    p = Path(case.path)
    try:
        if p.is_symlink() or p.exists():
            p.unlink()
    except OSError:
        pass


# ----------------------------------------------------------------------- parent side
def _faulthandler_frames(stderr, n=2):
    """Innermost frames of the case's thread in a faulthandler dump (most recent first)."""
    blocks = re.split(r"\n(?=(?:Current thread|Thread) 0x)", stderr)
    blocks = [b for b in blocks if "File " in b]
    main = next((b for b in reversed(blocks) if "run_entry" in b), blocks[-1] if blocks else "")
    frames = re.findall(r'File "([^"]+)", line (\d+) in (\S+)', main)
    return _with_origin([f"{_short_path(f)}:{line} {fn}" for f, line, fn in frames][::-1], n)


def _died(case_fmt, k, seed, rc, stderr, timeout):
    res = {"fmt": case_fmt, "k": k, "seed": seed, "source": "", "note": "", "stage": "",
           "exc": "",
           "msg": "", "where": _faulthandler_frames(stderr), "seconds": timeout,
           "peak_mb": 0.0}
    if "Timeout (" in stderr or rc == "watchdog":
        res.update(outcome="timeout", exc="Timeout",
                   msg=f"no answer within {timeout:g} s")
    else:
        try:
            how = signal.Signals(-rc).name if rc < 0 else f"exit code {rc}"
        except (ValueError, TypeError):
            how = f"exit {rc}"
        tail = [ln for ln in stderr.strip().splitlines() if ln.strip()][-1:] or [""]
        res.update(outcome="crash", exc=how, msg=f"the process died ({how}): {tail[0][:200]}")
    return res


def _drive(cases, out, *, shared, folder, timeout, mem_limit, deadline, on_result):
    """Run ``cases`` in successive children until all have a result (thread body)."""
    import queue
    import tempfile

    todo = list(cases)
    env = dict(os.environ, OPENBLAS_NUM_THREADS="1", OMP_NUM_THREADS="1",
               MKL_NUM_THREADS="1", PYTHONDONTWRITEBYTECODE="1")
    while todo:
        if time.monotonic() > deadline:
            for fmt, k, seed in todo:
                on_result(out, {"fmt": fmt, "k": k, "seed": seed, "outcome": "not_run",
                                "exc": "",
                                "msg": "the run's time budget was spent", "where": [],
                                "note": "", "source": "", "stage": "", "seconds": 0.0,
                                "peak_mb": 0.0})
            return
        job = {"shared": str(shared) if shared else None, "folder": str(folder),
               "timeout": timeout, "mem_limit": mem_limit, "cases": todo}
        with tempfile.TemporaryFile() as err:
            proc = subprocess.Popen([sys.executable, str(Path(__file__).resolve()), "--child"],
                                    stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=err,
                                    cwd=str(ROOT), env=env, start_new_session=True)
            lines = queue.Queue()

            def pump(stream=proc.stdout, lines=lines):
                for raw in iter(stream.readline, b""):
                    text = raw.decode("utf-8", "replace")
                    at = text.find(TAG)  # a library's own print may share the line
                    if at >= 0:
                        lines.put(json.loads(text[at + len(TAG):]))
                lines.put(None)

            threading.Thread(target=pump, daemon=True).start()
            proc.stdin.write(json.dumps(job).encode())
            proc.stdin.close()
            current, rc, built = None, None, {}
            while True:
                try:
                    msg = lines.get(timeout=timeout + (60 if current is None else 15))
                except queue.Empty:
                    rc = "watchdog"
                    break
                if msg is None:
                    break
                if "start" in msg:
                    current, built = tuple(msg["start"]), {}
                elif "built" in msg:
                    built = msg["built"]
                elif "result" in msg:
                    on_result(out, msg["result"])
                    todo.pop(0)
                    current = None
            _kill_group(proc)
            code = proc.wait()
            err.seek(0)
            stderr = err.read()[-20000:].decode("utf-8", "replace")
        if current is not None:  # the child died or hung in this case
            on_result(out, dict(_died(*current, code if rc is None else rc, stderr, timeout),
                                **built))
            todo.pop(0)
        elif todo:  # died or hung between cases (start-up): give up on the rest
            for fmt, k, seed in todo:
                on_result(out, _died(fmt, k, seed, code, stderr, timeout))
            return


def _kill_group(proc):
    """End the child and whatever it started (its own session: same process group)."""
    try:
        os.killpg(proc.pid, signal.SIGKILL)
    except (ProcessLookupError, PermissionError):
        pass


def run_cases(cases, *, seed, shared, folder, workers=2, timeout=10.0, mem_limit=2 << 30,
              budget=None, progress=None):
    """Run cases ``[(fmt, k)]`` or ``[(fmt, k, seed)]`` (default ``seed``) in ``workers``
    children in parallel; results in order.

    Parameters
    ----------
    timeout : float
        Seconds allowed per case (the child dumps its stack and exits; the parent
        also kills a child silent for longer).
    mem_limit : int
        RLIMIT_AS of each child, bytes.
    budget : float, optional
        Seconds after which no new child is started (remaining cases: ``not_run``).
    """
    folder = Path(folder)
    cases = [(c[0], int(c[1]), int(c[2] if len(c) > 2 else seed)) for c in cases]
    deadline = time.monotonic() + (budget if budget else 1e9)
    chunks = [cases[i::workers] for i in range(workers)]
    results, lock = [], threading.Lock()

    def on_result(out, res):
        with lock:
            out.append(res)
            if progress:
                progress(res)

    threads = [threading.Thread(target=_drive, args=(chunk, results), kwargs=dict(
        shared=shared, folder=folder / f"w{i}", timeout=timeout,
        mem_limit=mem_limit, deadline=deadline, on_result=on_result))
        for i, chunk in enumerate(chunks) if chunk]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    order = {c: i for i, c in enumerate(cases)}
    return sorted(results, key=lambda r: order.get((r["fmt"], r["k"], r["seed"]), 1 << 30))


def plan(quotas, srcs):
    """Cases [(fmt, k)] for the formats that have a source, ``quotas[fmt]`` each."""
    return [(fmt, k) for fmt in FORMATS if fmt in srcs for k in range(quotas.get(fmt, 0))]


# ------------------------------------------------------------------------- reporting
def signature(res):
    """What identifies one bug: format, outcome, exception type, and where it was raised
    (the innermost frame of the project's code, else the innermost frame)."""
    w = res["where"]
    own = [f for f in w if f.startswith(("solver/", "app/", "kneemko/"))]
    return (res["fmt"], res["outcome"], res["exc"], (own or w or [""])[-1])


def failures(results):
    return [r for r in results if r["outcome"] not in ACCEPTABLE]


def table(results, limit=200):
    """A compact table of failures: one line per case, enough to replay it
    (``--replay FORMAT:CASE:SEED``)."""
    rows = [f"{'format:case:seed':<26} {'outcome':<14} {'exception':<18} stage | source "
            "mutation | message | frames (innermost first)"]
    for r in failures(results)[:limit]:
        rows.append(f"{r['fmt'] + ':' + str(r['k']) + ':' + str(r['seed']):<26} "
                    f"{r['outcome']:<14} {r['exc'][:18]:<18} "
                    f"{r['stage']} | {r['source']} {r['note'][:80]} | {r['msg'][:120]} | "
                    f"{' <- '.join(reversed(r['where']))}")
    if len(failures(results)) > limit:
        rows.append(f"... {len(failures(results)) - limit} more")
    return "\n".join(rows)


def distinct(results):
    """{signature: (count, first result)} of the failures."""
    out = {}
    for r in failures(results):
        s = signature(r)
        n, first = out.get(s, (0, r))
        out[s] = (n + 1, first)
    return out


if __name__ == "__main__" and "--child" in sys.argv:
    sys.exit(child_main())
