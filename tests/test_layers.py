"""The layout's direction: no import circle between the project's modules (imports at a module's
top level, where a circle breaks an import), and the grid plugin imports nothing of the sweep."""

import ast
from pathlib import Path

from mtlpose.paths import ROOT

SOURCES = {"mtlpose": ROOT / "src" / "mtlpose", "hydra_plugins": ROOT / "src" / "hydra_plugins",
           "mtlpose.render": ROOT / "render"}  # fmt: skip


def _modules() -> dict[str, Path]:
    out = {}
    for package, folder in SOURCES.items():
        for path in folder.rglob("*.py"):
            parts = list(path.relative_to(folder).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts = parts[:-1]
            out[".".join([package, *parts])] = path
    return out


def _top_level_imports(name: str, path: Path, known: set[str]) -> set[str]:
    """The project's modules ``name`` imports at its top level (``from a import b``: ``a.b`` when it
    is a module, else ``a``); imports under ``if TYPE_CHECKING`` or in functions are not counted."""
    found = set()
    package = name if path.name == "__init__.py" else name.rsplit(".", 1)[0]
    for node in ast.parse(path.read_text()).body:
        if isinstance(node, ast.Import):
            targets = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                base = ".".join(
                    package.split(".")[: len(package.split(".")) - node.level + 1] + [base]
                ).strip(".")
            targets = [f"{base}.{a.name}" if f"{base}.{a.name}" in known else base for a in node.names]
        else:
            continue
        found |= {t for t in targets if t in known and t != name}
    return found


def test_no_import_circle_between_the_projects_modules():
    modules = _modules()
    graph = {m: _top_level_imports(m, p, set(modules)) for m, p in modules.items()}
    # a package importing its own submodules is how a package exposes them; a circle is one through
    # other modules (or a submodule importing its package back)
    circles, state = [], {}

    def visit(m, stack):
        state[m] = "open"
        for n in sorted(graph[m]):
            if state.get(n) == "open":
                circle = stack[stack.index(n) :] + [n]
                if not all(b.startswith(a + ".") for a, b in zip(circle, circle[1:], strict=False)):
                    circles.append(" -> ".join(circle))
            elif n not in state:
                visit(n, [*stack, n])
        state[m] = "done"

    for m in sorted(graph):
        if m not in state:
            visit(m, [m])
    assert not circles, "\n".join(circles)


def test_the_grid_plugin_imports_nothing_of_the_sweep():
    modules = _modules()
    for name, path in modules.items():
        if name.startswith("hydra_plugins.mtlpose_grid_sweeper"):
            imported = {
                n.module for n in ast.walk(ast.parse(path.read_text())) if isinstance(n, ast.ImportFrom)
            }
            imported |= {a.name for n in ast.walk(ast.parse(path.read_text())) if isinstance(n, ast.Import)
                         for a in n.names}  # fmt: skip
            assert not {i for i in imported if i and i.startswith("mtlpose.sweep")}, name


def _all_imports(name: str, path: Path, known: set[str]) -> set[str]:
    """The project's modules ``name`` imports anywhere (in functions too), as module names."""
    found = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            found |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module and not node.level:
            found |= {node.module} | {f"{node.module}.{a.name}" for a in node.names}
    return {f for f in found if f in known and f != name}


def test_no_two_modules_import_each_other_even_in_functions():
    """A function-level import hides a circle from the interpreter, not from the reader."""
    modules = _modules()
    graph = {m: _all_imports(m, p, set(modules)) for m, p in modules.items()}
    pairs = sorted(
        f"{a} <-> {b}"
        for a in graph
        for b in graph[a]
        if a < b and a in graph.get(b, ()) and not b.startswith(a + ".") and not a.startswith(b + ".")
    )
    assert not pairs, pairs


def test_the_record_imports_neither_training_nor_the_sweep():
    """One package for a run's record (the store, a config's identity, the cells' runs), which
    training and the sweep both import: it imports neither, even inside functions."""
    modules = _modules()
    for name, path in modules.items():
        if not name.startswith("mtlpose.record"):
            continue
        tree = ast.parse(path.read_text())
        imported = {n.module for n in ast.walk(tree) if isinstance(n, ast.ImportFrom) and n.module}
        imported |= {a.name for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names}
        above = {i for i in imported if i.startswith(("mtlpose.training", "mtlpose.sweep"))}
        assert not above, (name, above)
    assert {"mtlpose.record.store", "mtlpose.record.identity", "mtlpose.record.tracking"} <= set(modules)


def test_no_test_module_imports_another_or_a_conftest():
    """What tests share lives in tests/helpers/ (or a package's own non-test module): a test module
    imported by another would run its tests twice and hide the dependency."""
    tests = ROOT / "tests"
    for path in tests.rglob("*.py"):
        tree = ast.parse(path.read_text())
        names = {n.module for n in ast.walk(tree) if isinstance(n, ast.ImportFrom) and n.module}
        names |= {a.name for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names}
        bad = {
            n
            for n in names
            if n.startswith("tests") and n.rsplit(".", 1)[-1].startswith(("test_", "conftest"))
        }
        assert not bad, (str(path.relative_to(ROOT)), bad)


def test_what_tests_of_several_packages_share_lives_in_helpers():
    """A helper module beside one package's tests (``tests/weighting/toy.py``) serves that package;
    one that tests elsewhere import belongs in tests/helpers/, where the next engineer looks."""
    tests = ROOT / "tests"
    for path in tests.rglob("*.py"):
        tree = ast.parse(path.read_text())
        names = {n.module for n in ast.walk(tree) if isinstance(n, ast.ImportFrom) and n.module}
        names |= {a.name for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names}
        own = ".".join(path.relative_to(ROOT).parts[:2])  # tests.<package> (tests.<file> at the top)
        for name in (n for n in names if n.startswith("tests.") and not n.startswith("tests.helpers")):
            assert name.startswith(own + ".") or name == own, (str(path.relative_to(ROOT)), name)
