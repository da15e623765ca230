"""The layout rules of DEVELOPERS.md that a reader cannot see at a glance: no import cycle between the
modules of ``companion`` and ``sim_vehicles``, and no Python file over 400 lines in ``companion/`` and
``tests/``.

The import graph is read with ``ast``, so it holds every import: at module level, inside functions (the
lazy imports of the CLI) and under ``if TYPE_CHECKING:`` (an annotation-only back-reference is still a
cycle of the design). ``import a.b.c`` and ``from a.b import c`` point at module ``a.b.c`` when it exists,
else at the nearest enclosing module (``from a.b import name`` -> ``a.b``, the package's ``__init__``).
The implicit import of the parent packages is not an edge: a package ``__init__`` that imports its own
submodules (a registry) is no cycle unless a submodule imports a name from that ``__init__``.
"""

from __future__ import annotations

import ast
from collections.abc import Collection, Iterator
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("companion", "sim_vehicles")
MAX_LINES = 400
SIZE_CHECKED = ("companion", "tests")
#: Files allowed over MAX_LINES for now. Empty this list; never add a file to it to make a change pass.
OVER_LIMIT_ALLOWED: set[str] = set()


def _modules() -> dict[str, Path]:
    out: dict[str, Path] = {}
    for package in PACKAGES:
        for path in sorted((ROOT / package).rglob("*.py")):
            parts = list(path.relative_to(ROOT).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts.pop()
            out[".".join(parts)] = path
    return out


def _imported_names(tree: ast.Module, package: str, modules: Collection[str]) -> Iterator[str]:
    """What each import statement anywhere in ``tree`` loads: ``from a.b import c`` gives ``a.b.c`` when
    that is one of ``modules``, else ``a.b``; relative imports are resolved against ``package``."""
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            yield from (alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                parent = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join([*parent, base] if base else parent)
            for alias in node.names:
                sub = f"{base}.{alias.name}"
                yield sub if sub in modules else base


def import_graph() -> dict[str, set[str]]:
    """Module -> the modules of PACKAGES it imports (the nearest enclosing module of each name)."""
    modules = _modules()
    graph: dict[str, set[str]] = {}
    for name, path in modules.items():
        package = name if path.name == "__init__.py" else name.rpartition(".")[0]
        targets: set[str] = set()
        for imported in _imported_names(ast.parse(path.read_text(), str(path)), package, modules):
            target = imported
            while target and target not in modules:
                target = target.rpartition(".")[0]
            if target and target != name:
                targets.add(target)
        graph[name] = targets
    return graph


def find_cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """One cycle of ``graph`` as a path ``[a, b, ..., a]``, or None (iterative depth-first search)."""
    state: dict[str, int] = {}  # 1: on the current path, 2: done
    for start in sorted(graph):
        if start in state:
            continue
        path = [start]
        stack = [iter(sorted(graph[start]))]
        state[start] = 1
        while stack:
            nxt = next(stack[-1], None)
            if nxt is None:
                state[path.pop()] = 2
                stack.pop()
            elif state.get(nxt) == 1:
                return [*path[path.index(nxt):], nxt]
            elif nxt not in state:
                state[nxt] = 1
                path.append(nxt)
                stack.append(iter(sorted(graph.get(nxt, ()))))
    return None


def test_the_import_graph_has_no_cycle() -> None:
    graph = import_graph()
    assert "companion.service.runtime" in graph["companion.service.service"]  # lazy imports are read
    assert "companion.service.drivers.base" in graph["companion.service.drivers"]  # TYPE_CHECKING ones too
    cycle = find_cycle(graph)
    assert cycle is None, "import cycle: " + " -> ".join(cycle or [])


def test_the_cycle_finder_sees_type_checking_and_function_level_imports() -> None:
    tree = ast.parse(
        "from typing import TYPE_CHECKING\n"
        "if TYPE_CHECKING:\n    from companion.x import A\n"
        "def f():\n    from ..y import g\n    import companion.z.w\n"
    )
    names = set(_imported_names(tree, "companion.pkg", {"companion.y"}))
    assert names == {"typing", "companion.x", "companion.y", "companion.z.w"}
    assert find_cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": set()}) == ["a", "b", "c", "a"]
    assert find_cycle({"a": {"b"}, "b": {"c"}, "c": set()}) is None


def test_no_python_file_is_over_the_line_limit() -> None:
    over = []
    for top in SIZE_CHECKED:
        for path in sorted((ROOT / top).rglob("*.py")):
            rel = path.relative_to(ROOT).as_posix()
            n = len(path.read_text().splitlines())
            if n > MAX_LINES and rel not in OVER_LIMIT_ALLOWED:
                over.append(f"{rel}: {n} lines")
    assert not over, f"over {MAX_LINES} lines (split along a real seam): " + "; ".join(over)
