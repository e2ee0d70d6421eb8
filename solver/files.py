"""Writing files so that a crash never leaves half of one, and reading JSON documents.

Every file the project writes (studies, marker sets, pose CSV, results, reports)
goes through :func:`atomic_write`: a temporary file in the same folder, then a rename,
which is atomic on the same file system.

Temporary files and folders are named ``.<kind>-<pid>-<host>-<random>`` (see
:func:`temporary_prefix`), so that what a killed KneeMKO left behind is recognisable
as certainly KneeMKO's: :func:`remove_stale_temporaries` removes those whose process
is gone, and every write calls it on the folder it writes into.
"""

from __future__ import annotations

import json
import os
import re
import secrets
import shutil
import socket
import time
import unicodedata

#: Kinds of temporary entries KneeMKO creates (see :func:`temporary_prefix`):
#: results folders being written, previous results folders being replaced, demo
#: studies being written, files being written by :func:`atomic_write`.
TEMPORARY_KINDS = ("kneemko-results", "kneemko-old", "kneemko-demo", "tmp-kneemko")

#: Age (s) below which a temporary entry of a dead process is left alone (its pid may
#: belong to another machine sharing the folder, or be reused; a minute is safe).
STALE_AFTER_S = 60.0

_HOST = re.sub(r"[^A-Za-z0-9]", "", socket.gethostname())[:16] or "host"
_TEMPORARY = re.compile(r"^\.(" + "|".join(TEMPORARY_KINDS) + r")-(\d+)-([A-Za-z0-9]+)-")
# Characters never allowed in a file name (separators, Windows' reserved characters).
_UNSAFE = re.compile(r'[\\/:*?"<>|]+')
_WINDOWS_RESERVED = {"CON", "PRN", "AUX", "NUL", *(f"COM{i}" for i in range(1, 10)),
                     *(f"LPT{i}" for i in range(1, 10))}


def temporary_prefix(kind, pid=None):
    """The name prefix of a temporary entry of ``kind`` made by process ``pid``.

    Parameters
    ----------
    kind : str
        One of :data:`TEMPORARY_KINDS`.
    pid : int, optional
        Default: this process.

    Returns
    -------
    str
        ``.<kind>-<pid>-<host>-``; a random part (and a suffix) follow it.
    """
    if kind not in TEMPORARY_KINDS:
        raise ValueError(f"unknown temporary kind {kind!r}")
    return f".{kind}-{os.getpid() if pid is None else int(pid)}-{_HOST}-"


def is_temporary_name(name):
    """Whether a file name is one of KneeMKO's temporaries (any process, any host)."""
    return _TEMPORARY.match(name) is not None


def make_temporary_folder(folder, kind):
    """Create a new temporary folder of ``kind`` inside ``folder``; returns its path.

    Made by a plain ``os.mkdir`` (mode 0o777 less the umask), so that once renamed
    into place it has the permissions any folder the user makes would have.
    """
    for _ in range(100):
        path = os.path.join(folder, temporary_prefix(kind) + secrets.token_hex(4))
        try:
            os.mkdir(path, 0o777)
            return path
        except FileExistsError:
            continue
    raise FileExistsError(f"no free temporary name in {folder}")


def _make_temporary_file(folder, suffix):
    """Create an empty temporary file (mode 0o666 less the umask, as ``open`` would)."""
    for _ in range(100):
        path = os.path.join(folder, temporary_prefix("tmp-kneemko") + secrets.token_hex(4)
                            + suffix)
        try:
            os.close(os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666))
            return path
        except FileExistsError:
            continue
    raise FileExistsError(f"no free temporary name in {folder}")


def pid_alive(pid):
    """Whether process ``pid`` exists on this machine (True when it cannot be told).

    Used to tell a crashed KneeMKO's leftovers (temporaries, autosaves, synthetic
    folders) from a running one's. On Windows ``os.kill(pid, 0)`` would terminate the
    process, so the process is queried instead.
    """
    try:
        pid = int(pid)
    except (TypeError, ValueError, OverflowError):
        return False
    if pid <= 0:
        return False
    if os.name == "nt":
        return _windows_pid_alive(pid)
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except (OverflowError, ValueError):
        return False  # not a pid this system can have
    except OSError:
        return True  # exists, but belongs to another user
    return True


def _windows_pid_alive(pid):
    try:
        import ctypes

        kernel32 = ctypes.WinDLL("kernel32", use_last_error=True)
        handle = kernel32.OpenProcess(0x1000, False, pid)  # QUERY_LIMITED_INFORMATION
        if not handle:
            return ctypes.get_last_error() != 87  # ERROR_INVALID_PARAMETER: no such pid
        code = ctypes.c_ulong()
        ok = kernel32.GetExitCodeProcess(handle, ctypes.byref(code))
        kernel32.CloseHandle(handle)
        return not ok or code.value == 259  # STILL_ACTIVE
    except Exception:  # noqa: BLE001 - cannot tell: keep what may be in use
        return True


def remove_stale_temporaries(folder, min_age_s=STALE_AFTER_S):
    """Remove what killed KneeMKO processes left in ``folder``; never raises.

    Only entries named by :func:`temporary_prefix` with this machine's host name,
    whose process no longer exists and which were last modified more than
    ``min_age_s`` ago are touched. A previous results folder caught between the two
    renames of a replace (``.kneemko-old-*`` whose results folder is missing) is put
    back under its name instead of being removed.

    Returns
    -------
    list of str
        The names removed or put back.
    """
    done = []
    try:
        names = os.listdir(folder)
    except OSError:
        return done
    now = time.time()
    for name in names:
        m = _TEMPORARY.match(name)
        if not m or m.group(3) != _HOST or pid_alive(m.group(2)):
            continue
        path = os.path.join(folder, name)
        try:
            if now - os.lstat(path).st_mtime <= min_age_s:
                continue
            if m.group(1) == "kneemko-old" and _put_back(folder, path):
                done.append(name)
                continue
            if os.path.isdir(path) and not os.path.islink(path):
                shutil.rmtree(path)
            else:
                os.unlink(path)
            done.append(name)
        except OSError:
            continue
    return done


def _put_back(folder, path):
    """Rename a replaced results folder back to its name if nothing took its place."""
    try:
        name = read_json(os.path.join(path, ".kneemko-results"), "results marker").get("name")
    except (ValueError, AttributeError):  # TrialError included
        return False
    if not isinstance(name, str) or name != safe_file_name(name, "") or not name:
        return False
    target = os.path.join(folder, name)
    if os.path.lexists(target):
        return False
    os.rename(path, target)
    return True


def safe_file_name(text, fallback="untitled", max_bytes=100):
    """A file name made from free text (a study's name): one path component, safe anywhere.

    Path separators and the characters Windows forbids become ``_``, control
    characters are dropped, leading dots and surrounding spaces are removed (no
    ``.``, ``..`` or hidden names), Windows' reserved device names get a ``_`` in
    front, and the UTF-8 length is bounded.

    Parameters
    ----------
    text : str or object
        Converted with ``str`` (``None`` gives the fallback).
    fallback : str
        Returned when nothing usable is left.
    max_bytes : int
        Maximum length of the name in UTF-8 bytes (file systems allow 255).

    Returns
    -------
    str
    """
    if text is None:
        return fallback
    s = "".join(c for c in unicodedata.normalize("NFC", str(text))
                if unicodedata.category(c)[0] != "C" or c == "\t")
    s = _UNSAFE.sub("_", s.replace("\t", "_"))
    s = re.sub(r"_+", "_", s).strip(" _").lstrip(".").strip(" _.")
    while len(s.encode("utf-8")) > max_bytes:
        s = s[:-1]
    s = s.rstrip(" _.")
    if s.split(".")[0].upper() in _WINDOWS_RESERVED:
        s = "_" + s
    return s or fallback


def may_write(folder):
    """Whether new entries may be made in ``folder``.

    ``os.access``, and for root (whom permissions do not stop) the folder's own
    permission bits: a folder nobody may write (a read-only share, ``chmod a-w``)
    is not written by KneeMKO either.
    """
    if not os.access(folder, os.W_OK | os.X_OK):
        return False
    if hasattr(os, "geteuid") and os.geteuid() == 0:
        try:
            return bool(os.stat(folder).st_mode & 0o222)
        except OSError:
            return False
    return True


def nearest_existing_folder(path):
    """The deepest existing ancestor of ``path`` (``path`` itself if it exists)."""
    path = os.path.abspath(os.fspath(path))
    while not os.path.lexists(path):
        parent = os.path.dirname(path)
        if parent == path:
            break
        path = parent
    return path


def atomic_write(path, write, suffix=None):
    """Call ``write(tmp_path)`` and move the result to ``path`` in one rename.

    The temporary file is created beside ``path`` with the permissions a plain
    ``open`` would give; stale temporaries of killed KneeMKO processes in that folder
    are removed first (:func:`remove_stale_temporaries`).

    Parameters
    ----------
    path : str or path
    write : callable(str)
        Writes the whole file to the temporary path it is given.
    suffix : str, optional
        Suffix of the temporary file (some writers insist on an extension);
        default: the target's file name (its extension only when it is long).

    Returns
    -------
    str
        ``path``.
    """
    path = os.fspath(path)
    folder = os.path.dirname(os.path.abspath(path))
    if suffix is None:
        base = os.path.basename(path)
        suffix = base if len(base) <= 100 else os.path.splitext(base)[1][:100]
    remove_stale_temporaries(folder)
    tmp = _make_temporary_file(folder, suffix)
    try:
        write(tmp)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    return path


def atomic_write_text(path, text):
    """Write a text file (UTF-8) atomically."""
    def write(tmp):
        with open(tmp, "w", encoding="utf-8", newline="") as fh:
            fh.write(text)

    return atomic_write(path, write)


#: Largest JSON document read (studies, marker sets, sessions are a few kB).
MAX_JSON_BYTES = 64 * 1024 * 1024


def read_json(path, what, max_bytes=MAX_JSON_BYTES):
    """Parse a JSON file; a missing, unreadable or unusable file is a TrialError naming it.

    Only regular files up to ``max_bytes`` are read (a link to ``/dev/zero`` or a
    pipe must not read forever or exhaust memory); deep nesting and a UTF-8 BOM are
    handled.

    Parameters
    ----------
    what : str
        What the file should be ("study file", "marker-set file"), for the message.
    max_bytes : int
        Larger files are refused (default :data:`MAX_JSON_BYTES`).
    """
    import stat

    from .trials.trial import TrialError

    path = os.fspath(path)
    if "\0" in path:  # os.stat would raise a bare ValueError
        raise TrialError(repr(path), "", f"not a valid file name for a {what}")
    try:
        if not stat.S_ISREG(os.stat(path).st_mode):
            raise TrialError(path, "", f"not a {what} (not a regular file)")
        with open(path, "rb") as fh:
            data = fh.read(max_bytes + 1)
        if len(data) > max_bytes:
            raise TrialError(path, "", f"not a {what} (larger than {max_bytes:,} bytes; "
                             "is this the right file?)")
        return json.loads(data.decode("utf-8-sig"))  # Windows editors write a BOM
    except FileNotFoundError:
        raise TrialError(path, "", f"{what} not found") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as err:
        raise TrialError(path, "", f"not a JSON {what} ({err})") from None
    except RecursionError:
        raise TrialError(path, "", f"not a {what} (JSON nested too deeply)") from None
    except OSError as err:
        raise TrialError(path, "", f"{what} cannot be read ({err.strerror or err})") from None
