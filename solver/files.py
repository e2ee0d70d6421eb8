"""Writing files so that a crash never leaves half of one, and reading JSON documents.

Every file the project writes (studies, marker sets, pose CSV, results, reports)
goes through :func:`atomic_write`: a temporary file in the same folder, then a rename,
which is atomic on the same file system.
"""

from __future__ import annotations

import json
import os
import tempfile


def atomic_write(path, write, suffix=None):
    """Call ``write(tmp_path)`` and move the result to ``path`` in one rename.

    Parameters
    ----------
    path : str or path
    write : callable(str)
        Writes the whole file to the temporary path it is given.
    suffix : str, optional
        Suffix of the temporary file (some writers insist on an extension);
        default: the target's file name.
    """
    path = os.fspath(path)
    folder = os.path.dirname(os.path.abspath(path))
    fd, tmp = tempfile.mkstemp(dir=folder, prefix=".tmp-",
                               suffix=suffix if suffix is not None else os.path.basename(path))
    os.close(fd)
    try:
        write(tmp)
        # mkstemp creates 0600; give the file the permissions a plain open() would.
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)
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


def read_json(path, what):
    """Parse a JSON file; a missing or unreadable file is a TrialError naming it.

    Parameters
    ----------
    what : str
        What the file should be ("study file", "marker-set file"), for the message.
    """
    from .trials.trial import TrialError

    path = os.fspath(path)
    try:
        with open(path, encoding="utf-8") as fh:
            return json.load(fh)
    except FileNotFoundError:
        raise TrialError(path, "", f"{what} not found") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as err:
        raise TrialError(path, "", f"not a JSON {what} ({err})") from None
    except OSError as err:
        raise TrialError(path, "", f"{what} cannot be read ({err.strerror or err})") from None
