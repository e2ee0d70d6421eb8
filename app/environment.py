"""Where the application runs: headless Qt/VTK settings and the bundled demo study.

Kept apart from ``app.main`` so that the report writer and the benchmark can use them
without importing the window (``app.main`` -> ``main_window`` -> ... -> ``report``).
"""

from __future__ import annotations

import os


def headless_environment():
    """Qt and VTK settings for machines without a display (PLATFORM.md)."""
    if not os.environ.get("DISPLAY") and not os.environ.get("WAYLAND_DISPLAY"):
        os.environ.setdefault("QT_QPA_PLATFORM", "offscreen")
    if os.environ.get("QT_QPA_PLATFORM") in ("offscreen", "minimal"):
        # The 3D view renders offscreen to an image; OSMesa needs no display at all.
        os.environ.setdefault("VTK_DEFAULT_OPENGL_WINDOW", "vtkOSOpenGLRenderWindow")


def demo_study_path():
    """Path of the bundled demo study file."""
    from solver.resources import resource_path

    return str(resource_path("demo", "study.json"))
