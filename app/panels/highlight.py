"""The marker highlighted across panels (a row of the artefact table, shown in 3D).

Panels never talk to each other: the highlighted marker belongs to the study state, as
a child object of the :class:`~app.state.StudyState` found by :func:`marker_highlight`
(the state itself has no such setting yet). A new study clears it.
"""

from __future__ import annotations

from PySide6.QtCore import QObject, Signal

_NAME = "marker_highlight"


class MarkerHighlight(QObject):
    """The label of the marker highlighted ("" none); ``sig_changed`` when it changes."""

    sig_changed = Signal(str)

    def __init__(self, state):
        super().__init__(state)
        self.setObjectName(_NAME)
        self.label = ""
        state.sig_study_loaded.connect(lambda: self.set(""))

    def set(self, label):
        """Highlight the marker ``label`` ("" or None: none)."""
        label = str(label or "")
        if label != self.label:
            self.label = label
            self.sig_changed.emit(label)


def marker_highlight(state):
    """The state's :class:`MarkerHighlight` (made on first use)."""
    hub = state.findChild(MarkerHighlight, _NAME)
    return hub if hub is not None else MarkerHighlight(state)
