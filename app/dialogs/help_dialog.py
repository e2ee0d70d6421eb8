"""Help: the project's README and ARCHITECTURE shown in a window, and About.

The documents are read from the project folder (beside ``app/``, where ``.ci/install``
leaves them); an installed package without them falls back on the package metadata's
description (the README) and otherwise says where they are published.
"""

from __future__ import annotations

from pathlib import Path

from PySide6.QtCore import QUrl
from PySide6.QtWidgets import QDialog, QDialogButtonBox, QTextBrowser, QVBoxLayout

#: The project folder: README.md, ARCHITECTURE.md and docs/ live here.
PROJECT = Path(__file__).resolve().parents[2]
#: Where the method is written up (the derivations, Sections 1-10 the code cites).
METHOD_NOTE = ("The method (natural coordinates, the knee models, the solver, the statistics) "
               "is described section by section in METHOD.md, which the code's docstrings "
               "cite as \"METHOD Section N\"; ARCHITECTURE.md says which module implements "
               "which section.")


def document_text(name):
    """(markdown text, folder it was read from or None) of a project document."""
    path = PROJECT / name
    try:
        return path.read_text(encoding="utf-8"), PROJECT
    except OSError:
        pass
    if name == "README.md":
        try:
            from importlib.metadata import metadata

            text = metadata("kneemko").get("Description")
            if text:
                return text, None
        except Exception:  # noqa: BLE001 - no metadata: say so below
            pass
    return (f"# {name}\n\n{name} was not found beside the application ({path}). It is "
            "part of the KneeMKO source folder."), None


def show_document(name, parent=None):
    """Open a non-modal window showing the project document ``name``; returns it."""
    text, folder = document_text(name)
    if name == "ARCHITECTURE.md":
        text = f"> {METHOD_NOTE}\n\n{text}"
    dialog = QDialog(parent)
    dialog.setObjectName("help_dialog")
    dialog.setWindowTitle(f"KneeMKO – {name}")
    lay = QVBoxLayout(dialog)
    view = QTextBrowser()
    view.setObjectName("help_text")
    view.setOpenExternalLinks(True)
    if folder is not None:  # the README's screenshot is a relative path
        view.setSearchPaths([str(folder)])
        view.document().setBaseUrl(QUrl.fromLocalFile(str(folder) + "/"))
    view.setMarkdown(text)
    lay.addWidget(view, 1)
    buttons = QDialogButtonBox(QDialogButtonBox.Close)
    buttons.rejected.connect(dialog.close)
    lay.addWidget(buttons)
    screen = (parent.screen() if parent is not None else dialog.screen()).availableGeometry()
    dialog.resize(min(900, int(0.9 * screen.width())), min(760, int(0.85 * screen.height())))
    dialog.setModal(False)
    dialog.show()
    return dialog


def about_text():
    """The About box's text (rich text): version, what it does, whom to cite."""
    try:
        from importlib.metadata import version

        v = version("kneemko")
    except Exception:  # noqa: BLE001 - running from a source folder
        v = "(source folder)"
    return (f"<b>KneeMKO</b> {v}<br>Knee multi-body kinematics optimisation: how knee joint "
            "models (none, spherical, hinge, parallel mechanisms, coupling curves, elastic) "
            "compensate the soft tissue artefact of skin markers, after Richard et al. "
            "2016 and 2017.<br><br>Help &gt; README for the commands and conventions; "
            f"Help &gt; Method and architecture for how it works.<br><br>{METHOD_NOTE}"
            "<br><br>ISB soft tissue artefact samples: please acknowledge Cereatti et al. "
            "2017 (J Biomech 62:5-13) when you use them.")
