"""Test configuration: headless Qt and the location of the shared third-party data."""

import os
from pathlib import Path

import pytest

# Before any QApplication exists (PLATFORM.md): Qt and VTK render offscreen.
os.environ.setdefault("QT_QPA_PLATFORM", "offscreen")
os.environ.setdefault("VTK_DEFAULT_OPENGL_WINDOW", "vtkEGLRenderWindow")

#: ../shared/data beside the project (read-only in CI; tests write under tmp_path only).
SHARED_DATA = Path(__file__).resolve().parents[2] / "shared" / "data"


@pytest.fixture
def shared_data():
    """Path of ../shared/data, or skip the test when it is absent."""
    if not SHARED_DATA.is_dir():
        pytest.skip(f"shared third-party data not found at {SHARED_DATA}")
    return SHARED_DATA
