"""The sweep drives training, never the other way: training imports nothing of the sweep."""

import ast
from pathlib import Path

import mtlpose.training
from tests.helpers.processes import fresh_modules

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
        "import importlib, pkgutil, mtlpose.training as t\n"
        "for m in pkgutil.iter_modules(t.__path__): importlib.import_module(f'mtlpose.training.{m.name}')"
    )
    assert fresh_modules(code, "m.startswith('mtlpose.sweep')") == []
