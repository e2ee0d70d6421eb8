"""Reader of the ISB soft tissue artefact data-sharing format (METHOD Section 9).

The ISB STA samples (Cereatti et al. 2017, J Biomech 62:5-13) come as one MATLAB
file per trial (or the same content as XML, e.g. ``dataSample_OTTAWA_walking.xml``)::

    <root>.info                    lab, task, reference source, sampling_frequency (text)
    <root>.subjNN.info             subject description
    <root>.subjNN.trialNN.R_thigh  (or L_thigh) and R_shank (or L_shank):
        gRa    (F, 9)  bone (anatomical) rotation to global, row by row:
                       R = gRa[i].reshape(3, 3) in C order
        gta    (F, 3)  anatomical frame origin in global, mm
        mrk.Mnn (F, 3) each skin marker in the bone's anatomical frame, mm
        ALs.XX (3,)    anatomical landmarks in the anatomical frame, mm (some labs)
    <root>.subjNN.trialNN.evt.Name  event frame numbers (1-based, MATLAB)
    warning fields at any level    free text, "none" when there is nothing to say

Global marker positions are ``R m + t``: the markers and the reference poses share
their frames and time stamps. Frames where a bone pose is unknown are NaN and stay
NaN. The reader converts mm to m, labels the markers ``thigh_Mnn`` / ``shank_Mnn``
(unique across segments), takes the knee side from the segment names and the
sampling rate of the stored frames from the info text (:func:`parse_rate`: "120 Hz",
"60 Hz downsample to 30Hz" -> 30 Hz, "... thus sinchronised data are all downsampled
st 6Hz" -> 6 Hz, "f = 1.2 kHz", "rate=60"), unless the caller gives one. A file with
reference angles but no bone poses is refused with the reason. Everything it assumed
is recorded in the trial's provenance.
"""

from __future__ import annotations

import os
import re
import struct
import xml.etree.ElementTree as ET
import zlib
from xml.parsers import expat

import numpy as np

from .trial import (
    Provenance,
    ReferencePoses,
    Trial,
    TrialError,
    check_input_file,
    check_positions,
    check_rate,
)

#: The citation the data's authors ask for whenever the samples are used.
ACKNOWLEDGEMENT = "Cereatti et al. 2017, J Biomech 62:5-13 (ISB STA data sharing)"

_SEGMENT_RE = re.compile(r"^([RL])_(thigh|shank)$", re.IGNORECASE)
_SIDE = {"R": "right", "L": "left"}
#: Rotations further than this from orthonormal (max |R R^T - I|) are rejected.
_ROTATION_TOLERANCE = 1e-4
#: Values of a "warning" field that mean "nothing to report".
_NO_WARNING = {"", "none", "no", "n/a", "na", "-"}
#: A .mat that is not a v5/v7 file (whose content size cannot be read from its tags)
#: is first loaded in a child process with this address-space limit (bytes)...
MAT_CHILD_MEMORY = 2 * 1024**3
#: ... and within this many seconds at most.
MAT_TIMEOUT = 60.0
#: A .mat whose variables hold more than this once decompressed (bytes) is refused
#: (ISB trials hold about 1 MB; scipy's objects add a few times this in memory).
MAX_MAT_CONTENT = 64_000_000


# ----------------------------------------------------------------------------- reading
def _from_mat(obj):
    """Nested dicts / lists / arrays / str from scipy's mat_struct objects."""
    if hasattr(obj, "_fieldnames"):
        return {name: _from_mat(getattr(obj, name)) for name in obj._fieldnames}
    if isinstance(obj, np.ndarray) and obj.dtype == object:
        # Cell or struct arrays (several subjects as one struct array, ...).
        return [_from_mat(o) for o in obj.flat]
    if isinstance(obj, np.ndarray) and obj.dtype.kind in "US":
        return str(obj) if obj.ndim == 0 else " ".join(str(s) for s in obj.flat)
    return obj


#: Files a child has loaded without harm: (real path, size, mtime, inode) -> True.
_PROBED = {}


def _probe_mat(path, size):
    """Load the .mat once in a child process with memory and time limits (as the C3D
    reader does): a compressed file can declare gigabytes in a few kilobytes, and
    scipy would allocate them in this process before anything could refuse it; on
    some corrupted files scipy's reader crashes the process (SIGSEGV, found by the
    input fuzz). A file is probed once per content (about 0.3 s)."""
    import tempfile

    from .c3d_worker import run_batch

    st = os.stat(path)
    key = (os.path.realpath(path), st.st_size, st.st_mtime_ns, st.st_ino)
    if key in _PROBED:
        return

    seconds = min(MAT_TIMEOUT, 10.0 + 2.0 * size / 1e6)
    with tempfile.TemporaryDirectory(prefix="kneemko-mat-") as out_dir:
        kind, *res = run_batch([(0, path, "mat")], out_dir, {0: seconds},
                               mem_limit=MAT_CHILD_MEMORY)[0]
    if kind == "ok":
        nbytes = res[1]["nbytes"]
        if nbytes > MAX_MAT_CONTENT:
            raise TrialError(path, "", f"the file holds {nbytes / 1e6:.0f} MB of data once "
                             f"decompressed; more than {MAX_MAT_CONTENT / 1e6:.0f} MB is not "
                             "read (an ISB STA trial holds a few MB)")
        _PROBED[key] = True
        return
    detail = res[0]
    if kind == "reader" and detail.startswith("NotImplementedError"):  # v7.3 (HDF5)
        raise TrialError(path, "", f"MATLAB v7.3 (HDF5) files are not supported ({detail}); "
                         "re-save it in MATLAB with save(..., '-v7')")
    if kind == "reader" and detail.startswith("MemoryError"):
        raise TrialError(path, "", "the file declares more data than can be held in memory "
                         f"(over {MAT_CHILD_MEMORY / 1e9:.1f} GB once decompressed); it is "
                         "corrupted or not an ISB STA trial")
    problem = {"reader": "not a readable MATLAB .mat file ({})",
               "crash": "the MATLAB reader crashed on the file ({}); it is corrupted",
               "timeout": "reading took longer than {} s and was stopped; the file is "
                          "probably corrupted",
               "startup": "the MATLAB reader could not be started ({})"}[kind]
    raise TrialError(path, "", problem.format(detail))


def _declared_elements(buf, order, depth=0):
    """Elements the arrays of a run of MAT v5 data elements declare (dims products).

    scipy allocates what the dimensions declare (an object array for a cell or a
    struct array) before reading the elements, so a cell of 100000 x 100000 empty
    elements costs 80 GB from a few bytes. Nested arrays are found generically: every
    sub-element of type miMATRIX after the flags, dimensions and name.
    """
    if depth > 100:
        raise ValueError("arrays nested deeper than 100 levels")
    total, pos, end = 0, 0, len(buf)
    while pos + 8 <= end:
        kind, nbytes = struct.unpack_from(order + "II", buf, pos)
        if kind >> 16:  # small data element: type and size in one word, data in the tag
            pos += 8
            continue
        if pos + 8 + nbytes > end:
            # scipy allocates what a tag declares before reading it: a flipped size
            # word in a name or data element would cost gigabytes.
            raise ValueError(f"a data element declares {nbytes:,} bytes where "
                             f"{end - pos - 8:,} remain; the file is corrupted")
        body = buf[pos + 8:pos + 8 + nbytes]
        pos += 8 + nbytes + (-nbytes % 8)
        if kind != 14 or len(body) < 16:  # not an miMATRIX
            continue
        sub = 16  # array flags
        dkind, dbytes = struct.unpack_from(order + "II", body, sub)
        if dkind >> 16:
            dims, sub = [struct.unpack_from(order + "i", body, sub + 4)[0]], sub + 8
        else:
            dims = struct.unpack_from(order + f"{dbytes // 4}i", body, sub + 8)
            sub += 8 + dbytes + (-dbytes % 8)
        count = 1
        for d in dims:
            count *= max(int(d), 0)
        total += count + _declared_elements(body[sub:], order, depth + 1)
    return total


def mat_v5_content_bytes(path, stop=None):
    """Bytes the variables of a MATLAB v5/v7 file hold and declare, or None.

    Reads the element tags and streams each compressed element through zlib, so a
    few kilobytes that inflate to gigabytes are measured (up to ``stop``) without
    being held. Within the limit, the arrays' declared sizes count too (8 bytes per
    declared element): scipy allocates them before reading anything.

    Parameters
    ----------
    path : str
    stop : int, optional
        Stop counting (and return a value above it) once this is exceeded.

    Returns
    -------
    int or None
        None when the file is not a v5/v7 MAT-file (v4, v7.3/HDF5, not MATLAB).
    """
    with open(path, "rb") as fh:
        head = fh.read(128)
        if len(head) < 128 or head[126:128] not in (b"IM", b"MI") or head[:6] != b"MATLAB":
            return None
        if head[124:126] not in (b"\x00\x01", b"\x01\x00"):  # version 0x0100
            return None
        order = "<" if head[126:128] == b"IM" else ">"
        total, declared = 0, 0
        while True:
            tag = fh.read(8)
            if len(tag) < 8:
                return max(total, 8 * declared)
            kind, nbytes = struct.unpack(order + "II", tag)
            if kind >> 16:  # small data element: the data sits in the tag itself
                continue
            if kind != 15:  # not miCOMPRESSED
                total += nbytes
                if stop is not None and total > stop:
                    return total
                data = tag + fh.read(nbytes)
                fh.seek(-nbytes % 8, os.SEEK_CUR)
            else:
                inflate, left, parts = zlib.decompressobj(), nbytes, []
                while left > 0:
                    chunk = fh.read(min(left, 1 << 16))
                    if not chunk:
                        break
                    left -= len(chunk)
                    # Bounded output per call: a bomb is counted, never held.
                    out = inflate.decompress(chunk, 1 << 20)
                    while out:
                        total += len(out)
                        if stop is not None and total > stop:
                            return total
                        parts.append(out)
                        out = inflate.decompress(inflate.unconsumed_tail, 1 << 20)
                data = b"".join(parts)
            declared += _declared_elements(data, order)
            if stop is not None and 8 * declared > stop:
                return 8 * declared


def _read_mat(path, size=0):
    """Root struct of a .mat file, as nested dicts, and the variable name."""
    import scipy.io

    try:
        content = mat_v5_content_bytes(path, stop=MAX_MAT_CONTENT)
    except (zlib.error, struct.error, OSError, ValueError) as exc:
        raise TrialError(path, "", f"not a readable MATLAB .mat file ({exc})") from None
    if content is not None and content > MAX_MAT_CONTENT:
        raise TrialError(path, "", f"the file holds or declares more than "
                         f"{MAX_MAT_CONTENT / 1e6:.0f} MB of data once decompressed; it is not "
                         "read (an ISB STA trial holds a few MB)")
    # Every file is loaded first in the guarded child (v4 and unusual files are
    # measured there; scipy can crash on corrupted ones), then here.
    _probe_mat(path, size)
    try:
        data = scipy.io.loadmat(path, squeeze_me=True, struct_as_record=False)
    except NotImplementedError as exc:  # MATLAB v7.3 (HDF5) files
        raise TrialError(path, "", f"MATLAB v7.3 (HDF5) files are not supported ({exc}); "
                         "re-save it in MATLAB with save(..., '-v7')") from None
    except Exception as exc:  # scipy raises several types on foreign content
        raise TrialError(path, "", "not a readable MATLAB .mat file "
                         f"({type(exc).__name__}: {exc})") from None
    try:
        variables = {k: _from_mat(v) for k, v in data.items() if not k.startswith("__")}
    except RecursionError:
        raise TrialError(path, "", "structs nested too deeply for an ISB STA trial") from None
    structs = {k: v for k, v in variables.items() if isinstance(v, dict)}
    if not structs:
        raise TrialError(path, "", "the file holds no MATLAB struct; expected one struct per "
                         "trial in the ISB STA layout (info, subjNN.trialNN.R_thigh ...)")
    if len(structs) > 1:
        # Prefer the struct that looks like a trial container.
        likely = {k: v for k, v in structs.items() if any(_is_subject(f) for f in v)}
        if len(likely) != 1:
            raise TrialError(path, "", "several structs in the file ("
                             f"{', '.join(structs)}); expected one ISB STA trial")
        structs = likely
    name, root = next(iter(structs.items()))
    return name, root


def _xml_value(text):
    """A leaf of the XML variant: a MATLAB matrix literal, a number or a string."""
    t = (text or "").strip()
    if t.startswith("[") and t.endswith("]"):
        inner = t[1:-1].replace(",", " ").strip()
        if not inner:
            return np.empty(0)
        rows = [r.split() for r in inner.split(";") if r.strip()]
        if len({len(r) for r in rows}) != 1:
            raise ValueError("rows of different lengths")
        arr = np.array(rows, dtype=float)  # float() reads NaN and Inf
        # Same squeezing as scipy.io.loadmat(squeeze_me=True), so both variants match.
        arr = np.squeeze(arr)
        return arr.item() if arr.ndim == 0 else arr
    for cast in (int, float):
        try:
            return cast(t)
        except ValueError:
            pass
    return t


def _xml_tree(elem, where):
    children = list(elem)
    if not children:
        try:
            return _xml_value(elem.text)
        except ValueError as exc:
            raise ValueError(f"{where}: bad matrix ({exc})") from None
    out = {}
    for child in children:
        value = _xml_tree(child, _join(where, child.tag))
        if child.tag in out:  # repeated element: a list, like a struct array
            prev = out[child.tag]
            out[child.tag] = (prev if isinstance(prev, list) else [prev]) + [value]
        else:
            out[child.tag] = value
    return out


class _DTDRefused(Exception):
    pass


def _refuse_dtd(*_):
    raise _DTDRefused


def _check_no_dtd(path):
    """Refuse a document type declaration before the tree is built.

    The ISB layout needs none; entities declared there can expand a small file into
    gigabytes (expat >= 2.4 also limits the amplification, but a refusal is clearer).
    """
    parser = expat.ParserCreate()
    parser.StartDoctypeDeclHandler = _refuse_dtd
    parser.EntityDeclHandler = _refuse_dtd
    try:
        with open(path, "rb") as fh:
            parser.ParseFile(fh)
    except _DTDRefused:
        raise TrialError(path, "DOCTYPE", "the XML declares a document type (DTD or "
                         "entities); the ISB STA layout has none and they are not read") \
            from None
    except expat.ExpatError as exc:
        raise TrialError(path, "", f"not a well-formed XML file ({exc})") from None


def _read_xml(path):
    """Root element of the XML variant as nested dicts, and the root tag."""
    _check_no_dtd(path)
    try:
        root = ET.parse(path).getroot()
    except ET.ParseError as exc:
        raise TrialError(path, "", f"not a well-formed XML file ({exc})") from None
    try:
        tree = _xml_tree(root, "")  # field paths relative to the root, as for .mat
    except RecursionError:
        raise TrialError(path, root.tag, "elements nested too deeply for an ISB STA "
                         "trial") from None
    except ValueError as exc:
        field, _, problem = str(exc).partition(": ")
        raise TrialError(path, field or root.tag, problem) from None
    if not isinstance(tree, dict):
        raise TrialError(path, root.tag, "empty XML document; expected the ISB STA layout")
    return root.tag, tree


def _sniff_xml(path):
    with open(path, "rb") as fh:
        head = fh.read(64).lstrip(b"\xef\xbb\xbf \t\r\n")
    return head.startswith(b"<")


# ------------------------------------------------------------------------ navigation
def _is_subject(name):
    return str(name).lower().startswith("subj")


def _is_trial(name):
    return str(name).lower().startswith("trial")


def _segments_in(node):
    return {k: _SEGMENT_RE.match(k) for k in node if _SEGMENT_RE.match(k)} \
        if isinstance(node, dict) else {}


def _pick(path, node, where, test, wanted, kind, prov):
    """Choose one child of ``node`` whose name passes ``test`` (the wanted one or the first)."""
    names = [k for k in node if test(k) and isinstance(node[k], dict)]
    if not names:
        raise TrialError(path, where or "(root)",
                         f"no {kind} struct (expected fields like {kind}01); found "
                         f"{', '.join(node) or 'nothing'}")
    if wanted is not None:
        if wanted not in names:
            raise TrialError(path, where or "(root)",
                             f"no {kind} named {wanted!r}; the file has {', '.join(names)}")
        return wanted
    if len(names) > 1:
        prov.warn(f"the file holds {len(names)} {kind}s ({', '.join(names)}); "
                  f"{names[0]} was read")
    return names[0]


def _join(*parts):
    return ".".join(p for p in parts if p)


#: Field names that hold joint angles or kinematics rather than bone poses.
_ANGLES_RE = re.compile(r"angle|^ang(?:_|$|s$)|kinemat|jcs|euler|cardan|flex|^rot(?:ation)?s?$",
                        re.IGNORECASE)


def _fields(node, where="", depth=0):
    """(dotted path, name) of every field of the nested dicts (bounded depth)."""
    if not isinstance(node, dict) or depth > 8:
        return []
    out = []
    for k, v in node.items():
        out.append((_join(where, k), str(k)))
        out += _fields(v, _join(where, k), depth + 1)
    return out


def _refuse_angles_only(path, root):
    """Refuse, explaining why, a file that holds reference angles but no bone poses.

    KneeMKO builds the model and the reference kinematics from the bone poses with its
    own points and frames (METHOD Section 10); angles computed with another lab's
    axes cannot be compared with them, nor place the markers on the bones.
    """
    fields = _fields(root)
    names = {name for _, name in fields}
    if {"gRa", "gta"} <= names:
        return
    angles = [f for f, name in fields if _ANGLES_RE.search(name)]
    if not angles:
        return
    has_landmarks = "ALs" in names
    raise TrialError(path, angles[0], "the file holds reference angles ("
                     f"{', '.join(angles[:4])}{', ...' if len(angles) > 4 else ''}) but no bone "
                     "poses (gRa and gta for thigh and shank)"
                     + ("" if has_landmarks else " and no anatomical landmarks (ALs)")
                     + ": KneeMKO computes the reference kinematics from the bone poses with "
                     "the model's own points and frames, so angles computed elsewhere, in "
                     "another lab's axes, cannot be compared with its estimates; a file with "
                     "gRa and gta per segment is needed")


def _find_trial(path, root, subject, trial, prov):
    """The struct holding the segments, and its dotted path in the file."""
    if _segments_in(root):
        return root, ""
    s = _pick(path, root, "", _is_subject, subject, "subject", prov)
    node, where = root[s], s
    if _segments_in(node):
        return node, where
    t = _pick(path, node, where, _is_trial, trial, "trial", prov)
    return node[t], _join(where, t)


# ---------------------------------------------------------------------------- fields
def _array(path, node, key, where, ncols, n_frames=None):
    """A (F, ncols) float array from a field, un-squeezing single-frame files."""
    field = _join(where, key)
    if not isinstance(node, dict) or key not in node:
        raise TrialError(path, field, f"missing; expected an array (frames, {ncols})")
    try:
        arr = np.array(node[key], dtype=float)
    except (TypeError, ValueError):
        raise TrialError(path, field, f"not numeric; expected an array (frames, {ncols})") \
            from None
    if arr.ndim == 1 and arr.size == ncols:  # squeeze_me turned one frame into a vector
        arr = arr[None, :]
    if arr.ndim != 2 or arr.shape[1] != ncols:
        raise TrialError(path, field,
                         f"expected an array (frames, {ncols}), got shape {arr.shape}")
    if n_frames is not None and arr.shape[0] != n_frames:
        raise TrialError(path, field, f"{arr.shape[0]} frames, but {n_frames} elsewhere in "
                         "the trial (every gRa, gta and mrk array must have the same frames)")
    return arr


def _text(value):
    if value is None:
        return ""
    if isinstance(value, (list, tuple)):
        return "; ".join(_text(v) for v in value)
    return str(value).strip()


#: A number as people write it (scientific notation included, so that "3e38 Hz" is
#: read whole and refused rather than taken as 38 Hz).
_NUMBER = r"(?<![\w.+-])(\d+(?:\.\d*)?(?:[eE][+-]?\d+)?)"
#: Units of a rate, and what they multiply the number by.
_UNIT = (r"(k?hz|k?hertz|fps|frames?\s*(?:/|per)\s*s(?:ec(?:ond)?)?|samples?\s*(?:/|per)\s*"
         r"s(?:ec(?:ond)?)?|s\^?-1|/s)(?![a-z])")
_RATE_RE = re.compile(_NUMBER + r"\s*" + _UNIT, re.IGNORECASE)
#: Words after which the rate of the stored frames follows: the data were down-, re-
#: or up-sampled, synchronised (also misspelt "sinchronised"), interpolated or
#: decimated to it.
_RESAMPLED_RE = re.compile(r"(?:(?:down|re|sub|up|over)[- ]?sampl|s[iy]nch?roni[sz]|interpolat"
                           r"|decimat)\w*", re.IGNORECASE)
#: A label that makes a bare number a rate ("sampling frequency: 120", "rate=60", "fs 100").
_LABELLED_RE = re.compile(r"(?:freq\w*|rate|fs|f|sampl\w*)\s*(?:[:=]|is|of)?\s*" + _NUMBER
                          + r"(?!\s*[a-z%])", re.IGNORECASE)


def _rate_value(number, unit):
    return float(number) * (1000.0 if unit and unit.lower().startswith("k") else 1.0)


def _resampled_rate(text):
    """The rate named right after the last resampling word ("downsampled st 6Hz",
    "resampled from 60 to 30 Hz", "synchronised at 30"), None without one, NaN when
    it names a factor ("downsampled by 2")."""
    for m in reversed(list(_RESAMPLED_RE.finditer(text))):
        tail = text[m.end():]
        # "from A to B": B; otherwise the first number within a few words.
        hit = re.match(r"[^\d;]{0,40}?\bfrom\s+\d[^;]{0,30}?\b(?:to|at)\s+" + _NUMBER
                       + r"\s*(?:" + _UNIT + ")?", tail, re.IGNORECASE) \
            or re.match(r"[^\d;]{0,40}?" + _NUMBER + r"\s*(?:" + _UNIT + ")?", tail, re.IGNORECASE)
        if hit and re.search(r"\bby\b|factor", hit.group(0), re.IGNORECASE):
            return np.nan  # "downsampled by 2": a factor, not a rate; not guessed
        if hit:
            return _rate_value(hit.group(1), hit.group(2))
    return None


def parse_rate(text):
    """Sampling rate (Hz) of the stored frames from an ISB info text, or None.

    Rules, in order:

    1. after a resampling word ("downsampled", "resampled", "synchronised",
       "interpolated", ...), the rate named next is the one of the stored frames:
       "acquired at 50Hz and fluoroscopic data at 6Hz, thus sinchronised data are all
       downsampled st 6Hz" -> 6, "120Hz (markers), 30 Hz (fluoro) resampled to 30 Hz"
       -> 30, "upsampled from 30 to 60 Hz" -> 60;
    2. otherwise every rate with a unit (Hz, kHz, fps, frames/s, samples/s, s^-1) must
       agree: "100 Hz", "f = 1.2 kHz" -> 1200; two different ones are ambiguous (None);
    3. a bare number is a rate when it is the whole text ("120") or follows a label
       ("sampling frequency: 120", "rate=60", "fs 100"), and no other number does.

    Examples
    --------
    >>> parse_rate("120 Hz"), parse_rate("60 Hz downsample to 30Hz"), parse_rate("30fps")
    (120.0, 30.0, 30.0)
    """
    t = _text(text)
    if not t:
        return None
    resampled = _resampled_rate(t)
    if resampled is not None:
        return None if np.isnan(resampled) else resampled
    rates = {_rate_value(n, u) for n, u in _RATE_RE.findall(t)}
    if len(rates) == 1:
        return rates.pop()
    if rates:
        return None
    if re.fullmatch(_NUMBER, t):
        return float(t)
    labelled = {float(x) for x in _LABELLED_RE.findall(t)}
    return labelled.pop() if len(labelled) == 1 else None


def _warnings_of(node, where, out):
    """Collect every non-trivial "warning" field of the file (any depth)."""
    if isinstance(node, dict):
        for k, v in node.items():
            if k.lower() == "warning" and not isinstance(v, dict):
                text = _text(v)
                if text.lower() not in _NO_WARNING:
                    out.append(f"{_join(where, k)}: {text}")
            else:
                _warnings_of(v, _join(where, k), out)
    elif isinstance(node, list):
        for i, v in enumerate(node):
            _warnings_of(v, f"{where}[{i}]", out)
    return out


def _frame_ranges(idx):
    """'79-87, 90' from sorted 0-based indices (printed 1-based like the file's events)."""
    if len(idx) == 0:
        return ""
    parts, start, prev = [], idx[0], idx[0]
    for i in list(idx[1:]) + [None]:
        if i is not None and i == prev + 1:
            prev = i
            continue
        parts.append(f"{start + 1}" if start == prev else f"{start + 1}-{prev + 1}")
        if i is not None:
            start = prev = i
    return ", ".join(parts)


# ------------------------------------------------------------------------------ main
def load_isb_sta(path, subject=None, trial=None, side=None, rate=None):
    """Read one ISB STA data-sharing trial (.mat, or its .xml variant).

    Parameters
    ----------
    path : str or path-like
    subject, trial : str, optional
        Which ``subjNN`` / ``trialNN`` struct to read (default: the first, with a
        provenance warning when there are several).
    side : {"right", "left"}, optional
        Only needed when a trial holds both knees (R_ and L_ segments).
    rate : float, optional
        Sampling rate (Hz) to use instead of the one parsed from
        ``info.sampling_frequency``; required when that text cannot be read.

    Returns
    -------
    Trial
        Global skin markers (m) labelled ``thigh_Mnn`` / ``shank_Mnn``, reference
        poses (bone rotations, origins in m) at the same time stamps, landmarks
        ``{name: (segment, xyz in the bone frame, m)}``, events ``(label, s)`` and
        provenance (lab, task, reference source, acknowledgement, warnings).

    Raises
    ------
    TrialError
        Missing or unreadable file, no thigh/shank segments, a missing or misshapen
        field, frame counts that differ, a gRa row that is not a rotation, or a rate
        that cannot be determined.
    """
    path = os.fspath(path)
    size = check_input_file(path, "XML" if path.lower().endswith(".xml") else "MATLAB",
                            "an ISB STA .mat or .xml file")
    try:
        is_xml = path.lower().endswith(".xml") or _sniff_xml(path)
        fmt = "xml" if is_xml else "mat"
        name, root = _read_xml(path) if is_xml else _read_mat(path, size)
    except OSError as exc:  # e.g. no permission to read it
        raise TrialError(path, "", f"cannot be read ({exc.strerror or exc})") from None
    prov = Provenance(file=path, format=f"ISB STA data sharing (.{fmt})",
                      acknowledgement=ACKNOWLEDGEMENT)

    _refuse_angles_only(path, root)
    node, where = _find_trial(path, root, subject, trial, prov)
    found = _segments_in(node)
    by_side = {}
    for key, m in found.items():
        by_side.setdefault(m.group(1).upper(), {})[m.group(2).lower()] = key
    complete = {s: segs for s, segs in by_side.items() if len(segs) == 2}
    if not complete:
        raise TrialError(path, where or "(root)",
                         "expected a thigh and a shank struct (R_thigh and R_shank, or "
                         f"L_thigh and L_shank); found {', '.join(node) or 'nothing'}")
    if side is not None:
        letter = {"right": "R", "left": "L"}.get(side)
        if letter not in complete:
            raise TrialError(path, where, f"no {side} thigh and shank in this trial")
    elif len(complete) > 1:
        raise TrialError(path, where, "the trial holds both knees; pass side='right' or "
                         "side='left'")
    else:
        letter = next(iter(complete))
    knee_side = _SIDE[letter]
    seg_keys = complete[letter]

    # Bone poses, markers and landmarks per segment.
    n_frames = None
    rotation, origin, markers, labels, segment_of, landmarks = {}, {}, [], [], {}, {}
    for seg in ("thigh", "shank"):
        key = seg_keys[seg]
        sw = _join(where, key)
        snode = node[key]
        if not isinstance(snode, dict):
            raise TrialError(path, sw, "expected a struct with gRa, gta and mrk")
        gRa = _array(path, snode, "gRa", sw, 9, n_frames)
        n_frames = gRa.shape[0]
        gta = _array(path, snode, "gta", sw, 3, n_frames)
        R = gRa.reshape(-1, 3, 3)  # row by row (C order), METHOD Section 9
        known = np.all(np.isfinite(gRa), axis=1) & np.all(np.isfinite(gta), axis=1)
        if known.any():
            Rk = R[known]
            err = np.abs(Rk @ np.swapaxes(Rk, 1, 2) - np.eye(3)).max(axis=(1, 2))
            det = np.linalg.det(Rk)
            bad = np.flatnonzero((err > _ROTATION_TOLERANCE) | (det <= 0))
            if bad.size:
                f = int(np.flatnonzero(known)[bad[0]])
                raise TrialError(path, _join(sw, "gRa"),
                                 f"frame {f + 1} is not a rotation matrix (|R R^T - I| = "
                                 f"{err[bad[0]]:.2g}, det = {det[bad[0]]:.3g}); expected "
                                 "9 numbers per frame, row by row")
        # A pose is known only when rotation and origin both are.
        R = np.where(known[:, None, None], R, np.nan)
        t = np.where(known[:, None], gta / 1000.0, np.nan)
        check_positions(path, _join(sw, "gta"), gta / 1000.0)  # mm in the file
        rotation[seg], origin[seg] = R, t

        mrk = snode.get("mrk")
        if not isinstance(mrk, dict) or not mrk:
            raise TrialError(path, _join(sw, "mrk"),
                             "missing or empty; expected one (frames, 3) array per skin "
                             "marker, in mm in the bone's anatomical frame")
        for mname in mrk:
            local = check_positions(path, _join(sw, "mrk", mname),
                                    _array(path, mrk, mname, _join(sw, "mrk"), 3,
                                           n_frames) / 1000.0)
            label = f"{seg}_{mname}"
            markers.append(np.einsum("fij,fj->fi", R, local) + t)
            labels.append(label)
            segment_of[label] = seg

        als = snode.get("ALs")
        if isinstance(als, dict):
            for lname, value in als.items():
                try:
                    arr = np.asarray(value, dtype=float)
                except (TypeError, ValueError):
                    raise TrialError(path, _join(sw, "ALs", lname), "not numeric; expected 3 "
                                     "coordinates (mm) in the bone's anatomical frame") from None
                if arr.ndim == 2 and arr.shape[1] == 3:  # per-frame: use the mean
                    prov.warn(f"{_join(sw, 'ALs', lname)} is given per frame; its mean "
                              "over the trial is used")
                    arr = np.nanmean(arr, axis=0)
                if arr.shape != (3,):
                    raise TrialError(path, _join(sw, "ALs", lname),
                                     f"expected 3 coordinates (mm), got shape {arr.shape}")
                check_positions(path, _join(sw, "ALs", lname), arr[None] / 1000.0)
                landmarks.setdefault(lname, []).append((seg, arr / 1000.0))
        elif als is not None:
            raise TrialError(path, _join(sw, "ALs"), "expected a struct of landmarks")

    # Landmark names stay as in the file unless two segments use the same one.
    lm_out = {}
    for lname, entries in landmarks.items():
        if len(entries) == 1:
            lm_out[lname] = entries[0]
        else:
            for seg, xyz in entries:
                lm_out[f"{seg}_{lname}"] = (seg, xyz)

    # Sampling rate and time stamps.
    info = root.get("info") if isinstance(root.get("info"), dict) else {}
    rate_text = _text(info.get("sampling_frequency"))
    ref_source = _text(info.get("Reference_data_source"))
    parsed = parse_rate(rate_text)
    if rate is not None:
        rate = float(rate)
        prov.units = f"rate {rate:g} Hz given by the caller"
        if parsed is not None and abs(parsed - rate) > 1e-9 * rate:
            prov.warn(f"the caller's rate {rate:g} Hz differs from the file's "
                      f"info.sampling_frequency {rate_text!r}")
    elif parsed is None:
        raise TrialError(path, "info.sampling_frequency",
                         f"cannot read a sampling rate from {rate_text!r} (expected e.g. "
                         "'120 Hz' or '60 Hz downsample to 30Hz'); pass rate=... to "
                         "load_isb_sta")
    else:
        rate = parsed
        prov.units = f"rate {rate:g} Hz from info.sampling_frequency {rate_text!r}"
    check_rate(path, "info.sampling_frequency", rate)
    prov.units += "; positions mm in the file, converted to m; gRa read row by row"
    ref_rate = parse_rate(ref_source)
    if ref_rate is not None and abs(ref_rate - rate) > 1e-6 * rate:
        # Markers and poses share frames in this format, so they cannot differ.
        prov.warn(f"info.Reference_data_source says {ref_source!r} but the frames are at "
                  f"{rate:g} Hz; the frames' rate is used for both")
    time = np.arange(n_frames) / rate

    # Events: MATLAB frame numbers (1-based); out-of-range ones are kept and flagged.
    events = []
    evt = node.get("evt")
    if isinstance(evt, dict):
        for ename, value in evt.items():
            try:
                frames = np.atleast_1d(np.asarray(value, dtype=float)).ravel()
            except (TypeError, ValueError):
                raise TrialError(path, _join(where, "evt", ename),
                                 "expected frame numbers") from None
            for fr in frames[np.isfinite(frames)]:
                events.append((ename, float((fr - 1) / rate)))
                if not 1 <= fr <= n_frames:
                    prov.warn(f"event {ename} at frame {fr:g} lies outside the trial's "
                              f"frames 1-{n_frames}; kept at {(fr - 1) / rate:.3f} s")
        events.sort(key=lambda e: e[1])

    # Provenance: who, what, and what the file itself warns about.
    lab_code = re.match(r"^dataSample_([A-Za-z0-9]+)_", os.path.basename(path)) \
        or re.match(r"^dataSample_([A-Za-z0-9]+)_", name)
    lab_bits = [b for b in (_text(info.get("Contact_person")),
                            _text(info.get("Experiment_date_and_location"))) if b]
    prov.lab = (lab_code.group(1) if lab_code else "") + \
        (f" ({'; '.join(lab_bits)})" if lab_bits else "")
    prov.lab = prov.lab.strip()
    prov.task = _text(info.get("Motor_task_description"))
    prov.reference_source = ref_source
    acs = _text(info.get("Anatomical_coordinate_definition_adopted_for_each_segment"))
    if acs:
        prov.format += f"; anatomical frames: {acs}"
    for w in _warnings_of(root, "", []):
        prov.warn(f"file says: {w}")
    for seg in ("thigh", "shank"):
        unknown = np.flatnonzero(~np.all(np.isfinite(origin[seg]), axis=1))
        if unknown.size:
            prov.warn(f"{seg} pose unknown (NaN) in {unknown.size} of {n_frames} frames "
                      f"({_frame_ranges(unknown)}); markers are NaN there too")

    reference = ReferencePoses(time=time.copy(), rotation=rotation, origin=origin,
                               source=ref_source)
    return Trial(markers=np.stack(markers, axis=1), labels=labels, time=time,
                 segment_of=segment_of, side=knee_side, reference=reference,
                 landmarks=lm_out, events=events, provenance=prov)
