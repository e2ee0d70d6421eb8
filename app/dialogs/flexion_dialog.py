"""The first-start question: show knee flexion as positive, or extension positive.

The solver, the files it writes and every export keep R2016's sign (extension +, the
ISB / Grood & Suntay EF angle); this choice is only how the window displays EF.
"""

from __future__ import annotations

from PySide6.QtWidgets import (
    QDialog,
    QDialogButtonBox,
    QLabel,
    QRadioButton,
    QVBoxLayout,
)


class FlexionDialog(QDialog):
    """Two choices and OK; :meth:`flexion_positive` is the answer once accepted.

    Parameters
    ----------
    flexion_positive : bool
        The choice selected when the dialog opens.
    parent : QWidget, optional
    """

    def __init__(self, flexion_positive=False, parent=None):
        super().__init__(parent)
        self.setObjectName("flexion_dialog")
        self.setWindowTitle("How to show knee flexion")
        lay = QVBoxLayout(self)
        intro = QLabel("How should the window show the knee's flexion-extension angle (EF)? "
                       "You can change it at any time with <b>Flexion +</b> in the toolbar "
                       "or the View menu; KneeMKO remembers it.")
        intro.setWordWrap(True)
        lay.addWidget(intro)
        self.clinical = QRadioButton("Flexion positive (clinical: a bent knee is +60°)")
        self.isb = QRadioButton("Extension positive (ISB / R2016 sign: a bent knee is −60°)")
        (self.clinical if flexion_positive else self.isb).setChecked(True)
        lay.addWidget(self.clinical)
        lay.addWidget(self.isb)
        note = QLabel("Results files and reports always say their own convention "
                      "(extension +), whatever you choose here.")
        note.setWordWrap(True)
        note.setStyleSheet("color: #555;")
        lay.addWidget(note)
        buttons = QDialogButtonBox(QDialogButtonBox.Ok)
        buttons.accepted.connect(self.accept)
        lay.addWidget(buttons)

    def flexion_positive(self):
        """Whether flexion is to be shown as positive."""
        return self.clinical.isChecked()
