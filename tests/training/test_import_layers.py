"""The sweep drives training, never the other way: training imports nothing of the sweep."""

import ast
import subprocess
import sys
from pathlib import Path

import mtlpose.training

TRAINING = Path(mtlpose.training.__file__).parent


def _imports(path: Path) -> set[str]:
    names = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            names |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module:
            names.add(node.module)
    return names


def test_training_imports_nothing_of_the_sweep():
    for path in sorted(TRAINING.glob("*.py")):  # every import, those inside functions too
        assert not {n for n in _imports(path) if n.startswith("mtlpose.sweep")}, path.name
    code = (
        "import importlib, pkgutil, sys, mtlpose.training as t\n"
        "for m in pkgutil.iter_modules(t.__path__): importlib.import_module(f'mtlpose.training.{m.name}')\n"
        "print(sorted(m for m in sys.modules if m.startswith('mtlpose.sweep')))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.strip() == "[]"
