"""Sessions: autosave while the user works, recovery after a crash, moved files.

Autosave writes the study being edited (its settings, with absolute paths) to
``<folder>/autosave.json`` atomically, a moment after each change, and keeps a
``session.lock`` naming the running process. A clean exit removes both. At start,
an autosave whose lock names a process that is no longer alive is a crash to
recover from. The default folder is Qt's per-user application data location.
"""

from __future__ import annotations

import json
import os
import time

from PySide6.QtCore import QObject, QStandardPaths, QTimer

from solver.files import atomic_write_text
from solver.study.study_file import Study

FILE_KEYS = ("trial", "static", "reference", "static_reference", "marker_set")


def default_folder():
    """Per-user folder for autosave and recovery (``KNEEMKO_SESSION_DIR`` overrides)."""
    env = os.environ.get("KNEEMKO_SESSION_DIR")
    if env:
        return env
    base = QStandardPaths.writableLocation(QStandardPaths.AppDataLocation) or os.path.expanduser(
        "~/.kneemko")
    return os.path.join(base, "session")


def _pid_alive(pid):
    try:
        os.kill(int(pid), 0)
    except (OSError, ValueError):
        return False
    return True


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


class Autosave(QObject):
    """Autosave of the StudyState's study; construct once per window."""

    def __init__(self, state, folder=None, delay_ms=500, parent=None):
        super().__init__(parent)
        self.state = state
        self.folder = folder or default_folder()
        os.makedirs(self.folder, exist_ok=True)
        self.path = os.path.join(self.folder, "autosave.json")
        self.lock = os.path.join(self.folder, "session.lock")
        self.source = None  # the file the study came from (or was saved to)
        self.dirty = False
        self._timer = QTimer(self)
        self._timer.setSingleShot(True)
        self._timer.setInterval(delay_ms)
        self._timer.timeout.connect(self.save_now)
        state.sig_settings_changed.connect(self._changed)
        state.sig_study_loaded.connect(self._loaded)

    # ---------------------------------------------------------------- recovery
    def pending_recovery(self):
        """The autosaved document left by a crashed session, or None."""
        if not os.path.exists(self.path):
            return None
        if os.path.exists(self.lock):
            try:
                with open(self.lock, encoding="utf-8") as fh:
                    pid = json.load(fh).get("pid")
            except (OSError, ValueError):
                pid = None
            if pid is not None and int(pid) != os.getpid() and _pid_alive(pid):
                return None  # another window is running and owns it
        try:
            with open(self.path, encoding="utf-8") as fh:
                doc = json.load(fh)
        except (OSError, ValueError):
            return None
        return doc

    def recovered_study(self, doc):
        """A Study from an autosave document (paths are absolute)."""
        return Study.from_dict(doc["settings"], folder=os.path.dirname(doc.get("source") or "."),
                               path=doc.get("source") or "")

    def discard(self):
        for p in (self.path,):
            if os.path.exists(p):
                os.unlink(p)

    # ------------------------------------------------------------------ saving
    def start(self):
        """Take the lock for this process."""
        atomic_write_text(self.lock, json.dumps({"pid": os.getpid(), "since": time.time()}))

    def _loaded(self):
        self.dirty = False
        self.source = self.state.study.path or self.source
        self.save_now()

    def _changed(self, key):
        if key == "display":
            return
        self.dirty = True
        self._timer.start()

    def save_now(self):
        if self.state.study is None:
            return
        doc = {"format": "kneemko-autosave", "saved": time.time(), "source": self.source,
               "dirty": self.dirty, "settings": absolute_settings(self.state.study)}
        atomic_write_text(self.path, json.dumps(doc, indent=1))

    def clean_exit(self):
        """Remove the autosave and the lock (nothing to recover)."""
        self._timer.stop()
        for p in (self.path, self.lock):
            if os.path.exists(p):
                os.unlink(p)
