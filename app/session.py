"""Sessions: autosave while the user works, recovery after a crash, moved files.

Every window has its own autosave: ``<folder>/autosave-<pid>-<n>.json`` (n counts the
windows of one process), written atomically a moment after each change, and its own
lock ``session-<pid>-<n>.lock`` naming the running process. A clean exit removes that
window's two files only, never another window's or another process's. At start, every
autosave whose process is no longer alive is a crash to recover from
(:func:`pending_recoveries`, newest first; ``app.main`` lists them when there are
several). The default folder is Qt's per-user application data location; ``kneemko
bench`` uses a folder of its own. A full or read-only disk turns autosave off (the
window says so) instead of stopping the application.

While a multi-trial study is open (the window's trial list, :meth:`Autosave.watch_trials`),
the autosave holds that study instead of the trial shown: its ``settings`` are the
multi-trial study document (with ``trials``, every path absolute) and ``source`` the
study file, which is never written here. Its edits (trials added or removed, labels,
shared settings) are autosaved like any other, a moment after each, and recovered into
the trial list (:meth:`Autosave.recovered_study`).
"""

from __future__ import annotations

import itertools
import json
import os
import re
import time

from PySide6.QtCore import QObject, QStandardPaths, QTimer, Signal

from solver.files import atomic_write_text, pid_alive, read_json
from solver.study.study_file import Study, is_multi_trial

FILE_KEYS = ("trial", "static", "reference", "static_reference", "marker_set", "truth")


def default_folder():
    """Per-user folder for autosave and recovery (``KNEEMKO_SESSION_DIR`` overrides)."""
    env = os.environ.get("KNEEMKO_SESSION_DIR")
    if env:
        return env
    base = QStandardPaths.writableLocation(QStandardPaths.AppDataLocation) or os.path.expanduser(
        "~/.kneemko")
    return os.path.join(base, "session")


def absolute_settings(study: Study):
    """The study's settings with every file path made absolute (for recovery)."""
    d = study.to_dict()
    for key in FILE_KEYS:
        p = study.resolve(key)
        if p and p != "trial" and not str(p).startswith("preset:"):
            d[key] = os.path.abspath(p)
    return d


def missing_files(study: Study):
    """(setting, path) of every file the study names that does not exist."""
    out = []
    for key in FILE_KEYS:
        p = study.resolve(key)
        if p and p != "trial" and not str(p).startswith("preset:") and not os.path.exists(p):
            out.append((key, p))
    return out


def relocate(study: Study, key, new_path):
    """Point setting ``key`` of the study to ``new_path`` (absolute)."""
    study.settings[key] = os.path.abspath(os.fspath(new_path))
    return study


_AUTOSAVE = re.compile(r"autosave-(\d+)-(\d+)\.json$")
#: The single autosave of versions before per-window autosaves (still recovered).
_LEGACY = ("autosave.json", "session.lock")
_counter = itertools.count(1)
#: Autosaves written by this process's windows. Another file with this process's pid was
#: left by an earlier process that had the same pid (pids are reused, often the same one
#: in a container): that process is dead, so its work is recoverable, not ours.
_OWN: set[str] = set()


def _read_json(path):
    """The document, or None when it cannot be used (damaged, not a regular file...)."""
    from solver.trials.trial import TrialError

    try:
        return read_json(path, "autosave")
    except TrialError:
        return None


def pending_recoveries(folder):
    """Every autosave in ``folder`` left by a session whose process is dead.

    Parameters
    ----------
    folder : str
        The session folder.

    Returns
    -------
    list of dict
        Newest first; each has ``path`` (the autosave), ``lock``, ``pid``, ``saved``
        (time of the autosave), ``source`` (the study file it came from, or None) and
        ``doc`` (the autosave document). Unreadable autosaves are left out (and left
        in place).
    """
    try:
        names = os.listdir(folder)
    except OSError:
        return []
    out = []
    for name in names:
        m = _AUTOSAVE.match(name)
        if m:
            pid, lock = int(m.group(1)), f"session-{m.group(1)}-{m.group(2)}.lock"
        elif name == _LEGACY[0]:
            pid, lock = None, _LEGACY[1]
        else:
            continue
        lock = os.path.join(folder, lock)
        info = _read_json(lock) if os.path.exists(lock) else None
        if isinstance(info, dict) and info.get("pid") is not None:
            pid = info["pid"]
        try:
            pid = None if pid is None else int(pid)
        except (TypeError, ValueError):
            pid = None
        path = os.path.join(folder, name)
        if os.path.abspath(path) in _OWN:
            continue  # one of this process's windows
        if pid is not None and pid != os.getpid() and pid_alive(pid):
            continue  # a running window owns it
        doc = _read_json(path)
        if not isinstance(doc, dict) or not isinstance(doc.get("settings"), dict):
            continue
        try:
            saved = float(doc.get("saved") or 0.0)
        except (TypeError, ValueError):
            saved = 0.0  # a damaged time: still recoverable, listed last
        out.append({"path": path, "lock": lock, "pid": pid,
                    "saved": saved, "source": doc.get("source"),
                    "doc": doc})
    out.sort(key=lambda e: e["saved"], reverse=True)
    return out


def autosave_files(folder):
    """Every file path named by every autosave in ``folder`` (live or not).

    Used at start so that a temporary folder an autosave still needs is not cleaned.
    """
    paths = []
    try:
        names = os.listdir(folder)
    except OSError:
        return paths
    for name in names:
        if _AUTOSAVE.match(name) or name == _LEGACY[0]:
            doc = _read_json(os.path.join(folder, name))
            settings = doc.get("settings") if isinstance(doc, dict) else None
            if not isinstance(settings, dict):
                continue
            trials = settings.get("trials") if is_multi_trial(settings) else None
            for d in [settings] + [t for t in trials or [] if isinstance(t, dict)]:
                paths += [d[k] for k in FILE_KEYS if isinstance(d.get(k), str)]
    return paths


def discard(entry):
    """Remove a dead session's autosave and lock (the user chose not to recover it)."""
    for p in (entry["path"], entry["lock"]):
        try:
            os.unlink(p)
        except FileNotFoundError:
            pass


class Autosave(QObject):
    """Autosave of the StudyState's study, one per window.

    Writing failures (full disk, read-only folder) never raise: autosave is then off,
    :attr:`error` says why and :attr:`sig_state` tells the window; it is tried again at
    the next change and comes back on when a write succeeds.
    """

    sig_state = Signal(bool, str)
    """Autosave turned on (True, "") or off (False, why)."""

    def __init__(self, state, folder=None, delay_ms=500, parent=None):
        super().__init__(parent)
        self.state = state
        self.folder = folder or default_folder()
        while True:  # never the name of a file a dead process with our pid left
            n = next(_counter)
            self.path = os.path.join(self.folder, f"autosave-{os.getpid()}-{n}.json")
            self.lock = os.path.join(self.folder, f"session-{os.getpid()}-{n}.lock")
            if not (os.path.lexists(self.path) or os.path.lexists(self.lock)):
                break
        _OWN.add(os.path.abspath(self.path))
        self.source = None  # the file the study came from (or was saved to)
        self.dirty = False
        self.error = None  # why autosave is off, or None
        #: Dead sessions' autosaves this window recovered: removed once its own is saved.
        self.adopted = []
        #: The window's trial list (:meth:`watch_trials`), or None.
        self.trials = None
        self._timer = QTimer(self)
        self._timer.setSingleShot(True)
        self._timer.setInterval(delay_ms)
        self._timer.timeout.connect(self.save_now)
        state.sig_settings_changed.connect(self._changed)
        state.sig_study_loaded.connect(self._loaded)

    @property
    def enabled(self):
        return self.error is None

    def _write(self, path, text):
        """Write one of this window's files; False (autosave off) when that fails."""
        try:
            os.makedirs(self.folder, exist_ok=True)
            atomic_write_text(path, text)
        except OSError as err:
            was_on, self.error = self.error is None, (
                f"autosave is off: {self.folder} cannot be written "
                f"({err.strerror or err}); save the study yourself")
            if was_on:
                self.sig_state.emit(False, self.error)
            return False
        if self.error is not None:
            self.error = None
            self.sig_state.emit(True, "")
        return True

    # ---------------------------------------------------------------- recovery
    def pending_recoveries(self):
        """Autosaves of dead sessions in this window's folder (:func:`pending_recoveries`)."""
        return pending_recoveries(self.folder)

    def recovered_study(self, doc):
        """A Study from an autosave document (paths are absolute), to load.

        A multi-trial study's autosave is put back into the trial list
        (:meth:`~app.panels.trial_list.TrialList.recover`: its trials, labels and shared
        settings, unsaved, its study file as the place Save writes to); the Study
        returned is then its first trial's, which the list shows once loaded.

        Raises
        ------
        TrialError
            A multi-trial autosave in a window without a trial list, or one that is not
            a valid study (it is kept for a later start).
        """
        settings = doc["settings"]
        if is_multi_trial(settings):
            from solver.trials.trial import TrialError

            if self.trials is None:
                raise TrialError(doc.get("source") or "(autosave)", "trials",
                                 "this window has no trial list to recover it into")
            return self.trials.recover(settings, doc.get("source"))
        return Study.from_dict(settings, folder=os.path.dirname(doc.get("source") or "."),
                               path=doc.get("source") or "")

    def watch_trials(self, trials):
        """Autosave the window's multi-trial study while its trial list is active.

        Parameters
        ----------
        trials : app.panels.trial_list.TrialList
            Its ``sig_changed`` says when the study was opened, edited, saved or closed;
            :meth:`~app.panels.trial_list.TrialList.autosave_settings` gives it.
        """
        self.trials = trials
        trials.sig_changed.connect(self._trials_changed)

    def _multi(self):
        return self.trials is not None and getattr(self.trials, "active", False)

    def _trials_changed(self, what):
        if what == "edited":
            self.dirty = True
            self._timer.start()  # one write for a burst of edits
            return
        if what in ("opened", "saved"):
            self.dirty = False
        self._timer.stop()
        self.save_now()  # opened, saved or closed: what the window holds now

    def adopt(self, entry):
        """This window continues a dead session's work: its autosave goes once ours exists."""
        self.adopted.append(entry)

    # ------------------------------------------------------------------ saving
    def start(self):
        """Take this window's lock; returns False (autosave off) if it cannot be written."""
        return self._write(self.lock, json.dumps({"pid": os.getpid(), "since": time.time(),
                                                  "autosave": os.path.basename(self.path)}))

    def _loaded(self):
        if not self._multi():  # a trial of the multi-trial study shown: no save of it
            self.dirty = False
        self.source = self.state.study.path or self.source
        self.save_now()

    def _changed(self, key):
        if key == "display":
            return
        self.dirty = True
        self._timer.start()

    def save_now(self):
        """Write the autosave now; returns whether it was written."""
        if self._multi():
            source, settings = self.trials.path, self.trials.autosave_settings()
        elif self.state.study is None:
            return False
        else:
            source, settings = self.source, absolute_settings(self.state.study)
        doc = {"format": "kneemko-autosave", "saved": time.time(), "source": source,
               "dirty": self.dirty, "settings": settings}
        if not self._write(self.path, json.dumps(doc, indent=1)):
            return False
        while self.adopted:  # the recovered work is safe in our own autosave now
            discard(self.adopted.pop())
        return True

    def clean_exit(self):
        """Remove this window's autosave and lock (nothing to recover), and only those."""
        self._timer.stop()
        for p in (self.path, self.lock):
            try:
                os.unlink(p)
            except OSError:
                pass
