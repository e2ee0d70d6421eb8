"""The GUI's start does not pay for what it does not use yet (issue 12: start < 3 s).

scipy (about 1 s: its spline, filter and statistics modules) and dask.distributed (about
1 s) are imported where they are used, never by building the window's panels.
"""

import json
import subprocess
import sys

import pytest

pytest.importorskip("PySide6")

HEAVY = ("scipy", "distributed", "dask")

CODE = """
import importlib, json, sys
from app.environment import headless_environment
headless_environment()
from app.main_window import PANELS
for module, _ in PANELS.values():
    importlib.import_module(module)
import app.main, app.state, app.report
print(json.dumps(sorted({m.split('.')[0] for m in sys.modules})))
"""


def test_window_modules_import_no_scipy_nor_dask():
    out = subprocess.run([sys.executable, "-c", CODE], capture_output=True, text=True,
                         timeout=120, check=True).stdout
    loaded = set(json.loads(out.strip().splitlines()[-1]))
    assert "PySide6" in loaded and "solver" in loaded  # the imports did happen
    assert not loaded & set(HEAVY), f"imported at the window's start: {loaded & set(HEAVY)}"
