"""Start the desktop application.

The full main window (trial, models, stiffness editor, Bland-Altman panels, curves,
3D scene) is issue #5; until it lands, ``kneemko`` with no arguments opens a small
window that says what the solver can already do headless.
"""

from __future__ import annotations

import os
import sys


def run_gui(argv):
    """Open the application window; returns the Qt exit code."""
    if not os.environ.get("DISPLAY") and not os.environ.get("WAYLAND_DISPLAY"):
        os.environ.setdefault("QT_QPA_PLATFORM", "offscreen")
    from PySide6.QtWidgets import QApplication, QLabel

    from solver import __version__

    app = QApplication.instance() or QApplication([sys.argv[0]])
    label = QLabel(
        f"<h2>KneeMKO {__version__}</h2><p>The computational core is ready: six knee "
        "models and the batched MKO solver. Try <code>kneemko bench</code>.</p>"
        "<p>The main window (trials, Bland-Altman panels, 3D bones) is being built.</p>")
    label.setMargin(24)
    label.setWindowTitle("KneeMKO")
    label.show()
    if os.environ.get("QT_QPA_PLATFORM") == "offscreen":
        print("KneeMKO: no display found; the window was opened offscreen and closed. "
              "Headless commands: kneemko bench")
        return 0
    return app.exec()
