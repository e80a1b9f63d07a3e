"""The shape of the code: no import cycles, small modules, packages that stay apart.

The import graph is read from the source with :mod:`ast` (nothing is imported):
every ``import`` statement counts, including those inside functions (a lazy import
hides a cycle from Python, not from the reader). Edges:

- ``import a.b.c`` depends on ``a.b.c``;
- ``from a.b import name`` depends on ``a.b.name`` when that is a module of the
  project, else on ``a.b`` (its ``__init__``); relative imports are resolved
  against the importing module's package.

No edge is left out, not even those of a submodule to its own package's
``__init__``: ``from . import sibling`` resolves to the sibling module, so only a
submodule importing a *name* defined in (or re-exported by) its package's
``__init__`` makes the cycle ``a → a.b → a``, and that one is real (importing
``a.b`` first runs ``a/__init__``, which imports ``a.b`` half-initialised).

Run ``python tests/test_architecture.py`` to print every cycle and oversized module.
"""

from __future__ import annotations

import ast
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
PACKAGES = ("sma_casadi", "identification", "mpc")
MAX_LINES = 900


def project_modules() -> dict[str, Path]:
    """Every module of the three packages: dotted name → file."""
    modules = {}
    for package in PACKAGES:
        for path in sorted((ROOT / package).rglob("*.py")):
            parts = list(path.relative_to(ROOT).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts = parts[:-1]
            modules[".".join(parts)] = path
    return modules


def _package_of(name: str, path: Path) -> str:
    return name if path.name == "__init__.py" else name.rpartition(".")[0]


def imports(name: str, path: Path, modules: dict[str, Path]):
    """``(target, line, top_level)`` for every project import in one module."""
    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    top = {id(node) for node in tree.body}
    package = _package_of(name, path)
    found = []

    def add(target: str, node):
        if target.split(".")[0] in PACKAGES and target != name:
            found.append((target, node.lineno, id(node) in top))

    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for alias in node.names:
                target = alias.name
                while target and target not in modules:
                    target = target.rpartition(".")[0]
                if target:
                    add(target, node)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[:len(base) - (node.level - 1)]
                origin = ".".join(base + ([node.module] if node.module else []))
            else:
                origin = node.module or ""
            if origin.split(".")[0] not in PACKAGES:
                continue
            for alias in node.names:
                candidate = f"{origin}.{alias.name}"
                if candidate in modules:
                    add(candidate, node)
                elif origin in modules:
                    add(origin, node)
    return found


def import_graph(modules: dict[str, Path] | None = None) -> dict[str, dict[str, tuple]]:
    """``{module: {imported module: (line, top_level)}}`` over the project."""
    modules = modules or project_modules()
    graph: dict[str, dict[str, tuple]] = {}
    for name, path in modules.items():
        edges = graph.setdefault(name, {})
        for target, line, top_level in imports(name, path, modules):
            if target not in edges or (top_level and not edges[target][1]):
                edges[target] = (line, top_level)
    return graph


def strongly_connected(graph) -> list[list[str]]:
    """Tarjan's strongly connected components with more than one module."""
    index, low, stack, on_stack, out = {}, {}, [], set(), []
    counter = [0]

    def visit(v):
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on_stack.add(v)
        for w in graph.get(v, {}):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                component.append(w)
                if w == v:
                    break
            if len(component) > 1:
                out.append(sorted(component))

    sys.setrecursionlimit(max(sys.getrecursionlimit(), 10000))
    for v in sorted(graph):
        if v not in index:
            visit(v)
    return out


def one_cycle(graph, component: list[str]) -> list[str]:
    """A shortest cycle through the first module of a component (breadth first)."""
    members = set(component)
    start = component[0]
    paths = {start: [start]}
    queue = [start]
    while queue:
        v = queue.pop(0)
        for w in sorted(graph.get(v, {})):
            if w == start:
                return paths[v] + [start]
            if w in members and w not in paths:
                paths[w] = paths[v] + [w]
                queue.append(w)
    return component


def describe_cycle(graph, cycle: list[str]) -> str:
    """``a (line 12, in a function) → b (line 3) → a``."""
    steps = [cycle[0]]
    for a, b in zip(cycle, cycle[1:], strict=False):
        line, top_level = graph[a][b]
        where = "" if top_level else ", in a function"
        steps.append(f"{b}   [{a}:{line}{where}]")
    return "\n    → ".join(steps)


def cycles() -> list[str]:
    """One description per strongly connected component of the import graph."""
    graph = import_graph()
    return [f"{{{', '.join(c)}}}, e.g.\n    {describe_cycle(graph, one_cycle(graph, c))}"
            for c in strongly_connected(graph)]


def oversized() -> list[str]:
    """Modules longer than :data:`MAX_LINES`."""
    out = []
    for name, path in project_modules().items():
        lines = len(path.read_text(encoding="utf-8").splitlines())
        if lines > MAX_LINES:
            out.append(f"{name}: {lines} lines (> {MAX_LINES})")
    return out


def layering_violations() -> list[str]:
    """Imports across packages that the layout forbids.

    ``sma_casadi`` (the model) imports neither ``identification`` nor ``mpc`` at
    module level, except in its ``cli`` package, whose subcommands import them
    lazily; ``identification`` and ``mpc`` never import each other.
    """
    graph = import_graph()
    out = []
    for module, edges in sorted(graph.items()):
        top = module.split(".")[0]
        for target, (line, top_level) in sorted(edges.items()):
            other = target.split(".")[0]
            if top == "sma_casadi" and other in ("identification", "mpc"):
                in_cli = module == "sma_casadi.cli" or module.startswith("sma_casadi.cli.")
                if top_level and not in_cli:
                    out.append(f"{module}:{line} imports {target} at module level")
            elif {top, other} == {"identification", "mpc"}:
                out.append(f"{module}:{line} imports {target}")
    return out


def test_graph_reader_resolves_imports(tmp_path, monkeypatch):
    """The reader itself: relative, ``from package import module`` and lazy imports."""
    monkeypatch.setattr(sys.modules[__name__], "ROOT", tmp_path)
    pkg = tmp_path / "mpc"
    (pkg / "sub").mkdir(parents=True)
    (pkg / "__init__.py").write_text("from .a import thing\n")
    (pkg / "a.py").write_text("def f():\n    from .sub import b\n")
    (pkg / "sub" / "__init__.py").write_text("")
    (pkg / "sub" / "b.py").write_text("from mpc import a\nfrom ..a import f\n")
    graph = import_graph(project_modules())
    assert graph["mpc"] == {"mpc.a": (1, True)}
    assert graph["mpc.a"] == {"mpc.sub.b": (2, False)}
    assert graph["mpc.sub.b"] == {"mpc.a": (1, True)}
    assert strongly_connected(graph) == [["mpc.a", "mpc.sub.b"]]


def test_no_import_cycles():
    found = cycles()
    assert not found, f"{len(found)} import cycle(s):\n  " + "\n  ".join(found)


def test_no_module_over_900_lines():
    found = oversized()
    assert not found, "\n".join(found)


def test_packages_stay_apart():
    found = layering_violations()
    assert not found, "\n".join(found)


if __name__ == "__main__":
    problems = cycles() + oversized() + layering_violations()
    for problem in problems:
        print(problem)
    print(f"{len(problems)} problem(s)")
    sys.exit(1 if problems else 0)
