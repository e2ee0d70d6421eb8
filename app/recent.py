"""Recently opened studies and trials, kept in the user's settings (QSettings).

Most recent first, at most :data:`MAX_RECENT` entries, no duplicates (paths are
compared in their absolute, normalised form). Files that have since disappeared stay
listed (marked missing by :meth:`RecentFiles.entries`) until dropped with
:meth:`RecentFiles.drop_missing` or :meth:`RecentFiles.remove`.

Tests point QSettings elsewhere (``QSettings(path, QSettings.IniFormat)``) so that they
never touch the user's own list.
"""

from __future__ import annotations

import os

from PySide6.QtCore import QSettings

#: How many files the list keeps.
MAX_RECENT = 10
#: The settings key holding the list.
KEY = "recent_files"


def _normal(path):
    return os.path.normpath(os.path.abspath(os.fspath(path)))


class RecentFiles:
    """The recent-files list.

    Parameters
    ----------
    settings : QSettings, optional
        Where the list lives; default ``QSettings()`` (the application's organisation
        and name, set in ``app.main``).
    max_items : int
    """

    def __init__(self, settings: QSettings | None = None, max_items=MAX_RECENT):
        self.settings = settings if settings is not None else QSettings()
        self.max_items = int(max_items)

    def paths(self):
        """The stored paths, most recent first."""
        value = self.settings.value(KEY, [])
        if value is None:
            return []
        if isinstance(value, str):  # QSettings gives a lone string for a one-item list
            value = [value]
        return [str(p) for p in value if p][: self.max_items]

    def entries(self):
        """``[(path, exists)]``, most recent first."""
        return [(p, os.path.exists(p)) for p in self.paths()]

    def add(self, path):
        """Put ``path`` at the top (moving it if already listed); keep ``max_items``."""
        path = _normal(path)
        items = [p for p in self.paths() if _normal(p) != path]
        self._store([path] + items)

    def remove(self, path):
        path = _normal(path)
        self._store([p for p in self.paths() if _normal(p) != path])

    def drop_missing(self):
        """Forget the files that no longer exist; returns the dropped paths."""
        gone = [p for p, ok in self.entries() if not ok]
        if gone:
            self._store([p for p, ok in self.entries() if ok])
        return gone

    def clear(self):
        self._store([])

    def _store(self, items):
        self.settings.setValue(KEY, list(items[: self.max_items]))
        self.settings.sync()
