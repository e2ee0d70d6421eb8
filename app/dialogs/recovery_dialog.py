"""The list of autosaves left by sessions that did not close properly, at start.

One line per autosave (newest first): when it was saved, the study's name (a multi-trial
study's with its number of trials) and the file it came from. The user recovers the one
selected, discards them all, or leaves them for a later start.
"""

from __future__ import annotations

import os
import time

from PySide6.QtCore import Qt
from PySide6.QtWidgets import (
    QDialog,
    QDialogButtonBox,
    QLabel,
    QListWidget,
    QListWidgetItem,
    QVBoxLayout,
)


def describe(entry):
    """One line for an autosave entry of :func:`app.session.pending_recoveries`."""
    try:
        when = time.strftime("%Y-%m-%d %H:%M:%S", time.localtime(entry["saved"]))
    except (OverflowError, OSError, ValueError):
        when = "unknown time"
    settings = entry["doc"].get("settings", {})
    name = settings.get("name") or os.path.basename(str(settings.get("trial") or "")) or "study"
    trials = settings.get("trials")
    if isinstance(trials, list):  # a multi-trial study (its trial list is recovered)
        name = (f"{settings.get('name') or 'multi-trial study'} "
                f"({len(trials)} trial{'' if len(trials) == 1 else 's'})")
    source = entry.get("source") or "never saved"
    dirty = " (unsaved changes)" if entry["doc"].get("dirty") else ""
    return f"{when} – {name}{dirty} – {source}"


class RecoveryDialog(QDialog):
    """Choose which crashed session's study to recover.

    After ``exec()``, :attr:`choice` is "recover" (with :meth:`selected`), "discard" or
    "later".
    """

    def __init__(self, entries, parent=None):
        super().__init__(parent)
        self.setWindowTitle("KneeMKO – recover unsaved work")
        self.entries = list(entries)
        self.choice = "later"
        n = len(self.entries)
        text = ("KneeMKO did not close properly. Recover the study you were working on?"
                if n == 1 else f"{n} KneeMKO windows did not close properly. Choose the "
                "study to recover (the others are kept for the next start):")
        label = QLabel(text)
        label.setWordWrap(True)
        self.list = QListWidget()
        for k, entry in enumerate(self.entries):
            item = QListWidgetItem(describe(entry))
            item.setData(Qt.UserRole, k)
            item.setToolTip(entry["path"])
            self.list.addItem(item)
        self.list.setCurrentRow(0)
        self.list.itemDoubleClicked.connect(lambda _item: self._done("recover"))
        buttons = QDialogButtonBox()
        self.btn_recover = buttons.addButton("Recover", QDialogButtonBox.AcceptRole)
        self.btn_discard = buttons.addButton("Discard" if n == 1 else "Discard all",
                                             QDialogButtonBox.DestructiveRole)
        self.btn_later = buttons.addButton("Not now", QDialogButtonBox.RejectRole)
        self.btn_recover.clicked.connect(lambda: self._done("recover"))
        self.btn_discard.clicked.connect(lambda: self._done("discard"))
        self.btn_later.clicked.connect(lambda: self._done("later"))
        lay = QVBoxLayout(self)
        lay.addWidget(label)
        lay.addWidget(self.list)
        lay.addWidget(buttons)
        self.setMinimumWidth(560)

    def _done(self, choice):
        self.choice = choice
        (self.accept if choice == "recover" else self.reject)()

    def selected(self):
        """The entry selected in the list (the newest by default)."""
        row = max(self.list.currentRow(), 0)
        return self.entries[row]
