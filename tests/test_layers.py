"""The layers stay apart: solver/ is a pure core (no Qt, no app, no command)."""

import ast
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
FORBIDDEN = ("PySide6", "pyqtgraph", "vtk", "vtkmodules", "shiboken6", "app", "kneemko")


def _imports(path):
    tree = ast.parse(path.read_text(encoding="utf-8"))
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            yield from (a.name.split(".")[0] for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            yield node.module.split(".")[0]


def test_solver_imports_no_qt_no_app_and_no_command():
    bad = {str(p.relative_to(ROOT)): sorted(set(_imports(p)) & set(FORBIDDEN))
           for p in (ROOT / "solver").rglob("*.py")}
    assert {p: m for p, m in bad.items() if m} == {}


SCRIPT = """
import sys
from kneemko.cli import main
try:
    main(["run", "--help"])
except SystemExit:
    pass
print(sorted(m for m in sys.modules if m.split(".")[0] in FORBIDDEN))
"""


def test_a_headless_verb_loads_no_qt():
    # kneemko run / inspect must work where Qt cannot even load.
    proc = subprocess.run([sys.executable, "-c", f"FORBIDDEN = {FORBIDDEN!r}" + SCRIPT],
                          capture_output=True, text=True, timeout=120, cwd=ROOT)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip().splitlines()[-1] == "['kneemko', 'kneemko.cli']"
