"""The trial list of a multi-trial study (issue 13): a stub filled in by the GUI work.

The main window builds it in the trial dock, above the trial panel, and asks it first
when a study is opened, run or exported (:meth:`TrialList.open_study`,
:attr:`TrialList.active`, :meth:`TrialList.run_all`, :meth:`TrialList.export_report`).
"""

from __future__ import annotations

from PySide6.QtWidgets import QWidget


class TrialList(QWidget):
    """The trials of a multi-trial study; hidden while the study has one trial."""

    def __init__(self, state, parent=None):
        super().__init__(parent)
        self.state = state
        #: True while a multi-trial study is open: Run and Export go to the list.
        self.active = False
        self.hide()

    def open_study(self, path):
        """Open ``path`` if it is a multi-trial study; returns True when it was handled."""
        return False

    def run_all(self):
        """Run every trial of the open multi-trial study."""

    def export_report(self, path=None):
        """Export the multi-trial results and report; returns the report path or None."""
        return None
