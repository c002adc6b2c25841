"""The shape docs/architecture.md promises: no import cycle of any length among the modules of
`harvestbench`, `report/` never imports `experiments/`, no module imports another's private
(`_name`) names, and no source file or function grows past its limit.

The import graph is read from the source with `ast`, one node per module (a package is its
`__init__.py`). Its edges are the imports that run:

* `import pkg.a.b` and `from pkg.a import b` where `b` is a submodule (a file or a package)
  are edges to `pkg.a.b`; `from pkg.a import name` where `name` is not a submodule is an edge
  to `pkg.a`. Relative imports are resolved against the importing module's package.
* Imports inside functions count: a late import back into the package closes a cycle as surely
  as a top-level one, only later. Imports of modules outside the package (a heavy third-party
  dependency imported late) are no edges.
* Imports under `if TYPE_CHECKING:` are not edges: the type checker reads them, nothing runs them.
* Importing `pkg.a.b` first runs `pkg/__init__.py` and `pkg/a/__init__.py`, so an import of a
  module is also an edge to each package above it, except the packages above the importer
  itself (those are always imported, and being imported, before the importer runs). Imports by
  name through `importlib.import_module("...")` are not read.

Each strongly connected component of more than one module (or a module importing itself) is a
cycle; the test reports every one with its modules and one import loop through them.
"""

from __future__ import annotations

import ast
import textwrap
from collections import deque
from pathlib import Path

SRC = Path(__file__).resolve().parents[1] / "src" / "harvestbench"
MAX_FILE_LINES, MAX_FUNCTION_LINES = 500, 80


def _is_type_checking(test: ast.expr) -> bool:
    return (isinstance(test, ast.Name) and test.id == "TYPE_CHECKING") or (
        isinstance(test, ast.Attribute) and test.attr == "TYPE_CHECKING"
    )


def _runtime_imports(tree: ast.AST) -> list[ast.Import | ast.ImportFrom]:
    """Every import statement, at any depth, but those under `if TYPE_CHECKING:`."""
    out: list[ast.Import | ast.ImportFrom] = []
    todo = [tree]
    while todo:
        node = todo.pop()
        if isinstance(node, ast.If) and _is_type_checking(node.test):
            todo.extend(node.orelse)
            continue
        if isinstance(node, ast.Import | ast.ImportFrom):
            out.append(node)
        todo.extend(ast.iter_child_nodes(node))
    return out


def _module_files(root: Path, package: str) -> dict[str, tuple[Path, bool]]:
    """Module name -> (file, whether it is a package's `__init__.py`)."""
    out: dict[str, tuple[Path, bool]] = {}
    for path in sorted(root.rglob("*.py")):
        parts = list(path.relative_to(root).with_suffix("").parts)
        is_init = parts[-1] == "__init__"
        out[".".join([package, *(parts[:-1] if is_init else parts)])] = (path, is_init)
    return out


def _ancestors(name: str) -> list[str]:
    parts = name.split(".")
    return [".".join(parts[:i]) for i in range(1, len(parts))]


def _targets(node: ast.Import | ast.ImportFrom, here: str, is_init: bool, known: set[str]) -> set[str]:
    """The modules of the package that one import statement in module `here` names."""
    if isinstance(node, ast.Import):
        return {a.name for a in node.names}
    base = node.module or ""
    if node.level:
        anchor = here.split(".") if is_init else here.split(".")[:-1]
        anchor = anchor[: len(anchor) - (node.level - 1)]
        base = ".".join([*anchor, *([node.module] if node.module else [])])
    subs = {f"{base}.{a.name}" for a in node.names if f"{base}.{a.name}" in known}
    return subs | ({base} if len(subs) < len(node.names) else set())


def import_graph(root: Path, package: str) -> dict[str, set[str]]:
    """Module -> the modules of `package` (rooted at `root`) that importing it runs."""
    files = _module_files(root, package)
    known = set(files)
    graph: dict[str, set[str]] = {}
    for here, (path, is_init) in files.items():
        deps: set[str] = set()
        own = {here, *_ancestors(here)}
        for node in _runtime_imports(ast.parse(path.read_text(encoding="utf-8"))):
            for target in _targets(node, here, is_init, known):
                while target and target not in known:  # `import pkg.a.name` -> pkg.a
                    target = target.rpartition(".")[0]
                if target:
                    deps.add(target)
                    deps |= {p for p in _ancestors(target) if p in known and p not in own}
        graph[here] = deps
    return graph


def _components(graph: dict[str, set[str]]) -> list[list[str]]:
    """Tarjan's strongly connected components (iterative, so deep graphs do not recurse)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    out: list[list[str]] = []
    for start in sorted(graph):
        if start in index:
            continue
        work = [(start, iter(sorted(graph[start])))]
        index[start] = low[start] = len(index)
        stack.append(start)
        on_stack.add(start)
        while work:
            node, children = work[-1]
            child = next((c for c in children if c in graph), None)
            if child is None:
                work.pop()
                if work:
                    low[work[-1][0]] = min(low[work[-1][0]], low[node])
                if low[node] == index[node]:
                    comp = []
                    while True:
                        top = stack.pop()
                        on_stack.discard(top)
                        comp.append(top)
                        if top == node:
                            break
                    out.append(sorted(comp))
            elif child not in index:
                index[child] = low[child] = len(index)
                stack.append(child)
                on_stack.add(child)
                work.append((child, iter(sorted(graph[child]))))
            elif child in on_stack:
                low[node] = min(low[node], index[child])
    return out


def _loop(graph: dict[str, set[str]], comp: list[str]) -> list[str]:
    """A shortest import loop from the component's first module back to itself."""
    inside, start = set(comp), comp[0]
    came: dict[str, str] = {}
    todo = deque([start])
    while todo:
        node = todo.popleft()
        for child in sorted(graph[node] & inside):
            if child == start:
                path = [node]
                while path[-1] != start:
                    path.append(came[path[-1]])
                return [*reversed(path), start]
            if child not in came:
                came[child] = node
                todo.append(child)
    raise AssertionError(f"{comp} is no cycle")


def import_cycles(graph: dict[str, set[str]]) -> list[tuple[list[str], list[str]]]:
    """Every cycle: (the modules of its strongly connected component, one loop through them)."""
    comps = [c for c in _components(graph) if len(c) > 1 or c[0] in graph[c[0]]]
    return [(c, _loop(graph, c)) for c in sorted(comps)]


def _write(root: Path, files: dict[str, str]) -> None:
    for rel, text in files.items():
        (root / rel).parent.mkdir(parents=True, exist_ok=True)
        (root / rel).write_text(textwrap.dedent(text), encoding="utf-8")


def test_the_graph_finds_a_cycle_of_three_through_a_package_import_and_a_late_import(tmp_path: Path) -> None:
    root = tmp_path / "pkg"
    _write(
        root,
        {
            "__init__.py": '"""A thin package."""\n',
            "a.py": "import json\n\nimport pkg.b\n",  # top level
            "b.py": "from pkg import c\n",  # `from package import module`
            "c.py": """
                from typing import TYPE_CHECKING

                if TYPE_CHECKING:
                    from pkg.d import D  # type-only: no edge

                def late():
                    import numpy  # a heavy third-party import, late: no edge
                    from pkg import a  # a late import back into the package: an edge
                    return numpy, a
                """,
            "d.py": "from pkg.c import late\n\nD = late\n",  # c -> d is type-only, so no cycle
            "sub/__init__.py": "from .e import E\n",  # relative
            "sub/e.py": "from ..d import D as E\n",
        },
    )
    graph = import_graph(root, "pkg")
    assert graph["pkg.a"] == {"pkg.b"}
    assert graph["pkg.b"] == {"pkg.c"}
    assert graph["pkg.c"] == {"pkg.a"}
    assert graph["pkg.sub"] == {"pkg.sub.e"}
    assert graph["pkg.sub.e"] == {"pkg.d"}
    assert import_cycles(graph) == [(["pkg.a", "pkg.b", "pkg.c"], ["pkg.a", "pkg.b", "pkg.c", "pkg.a"])]


def test_an_import_of_a_submodule_runs_its_packages_init(tmp_path: Path) -> None:
    root = tmp_path / "pkg"
    _write(
        root,
        {
            "__init__.py": "",
            "x/__init__.py": "from pkg.x.inner import VALUE\n",
            "x/inner.py": "from pkg.y.leaf import VALUE\n",  # also runs pkg/y/__init__.py
            "y/__init__.py": "from pkg.y.head import HEAD\n",
            "y/head.py": "from pkg.x import VALUE as HEAD\n",  # back into x's __init__
            "y/leaf.py": "VALUE = 1\n",
        },
    )
    graph = import_graph(root, "pkg")
    assert graph["pkg.x"] == {"pkg.x.inner"}  # its own package's __init__ is no edge
    assert graph["pkg.x.inner"] == {"pkg.y.leaf", "pkg.y"}
    ((comp, loop),) = import_cycles(graph)
    assert comp == ["pkg.x", "pkg.x.inner", "pkg.y", "pkg.y.head"]
    assert loop == ["pkg.x", "pkg.x.inner", "pkg.y", "pkg.y.head", "pkg.x"]


def test_no_import_cycle_and_report_never_imports_experiments() -> None:
    graph = import_graph(SRC, "harvestbench")
    cycles = import_cycles(graph)
    assert not cycles, "\n".join(" -> ".join(loop) + f"  (component: {', '.join(comp)})" for comp, loop in cycles)
    report = {d for name, deps in graph.items() if name.startswith("harvestbench.report") for d in deps}
    assert not {d for d in report if d.startswith("harvestbench.experiments")}


def private_imports(root: Path, package: str) -> list[str]:
    """Every `from <package module> import _name` (a private name of another module), as
    "importer: module._name"; imports under TYPE_CHECKING count too (they still couple the two)."""
    out = []
    for path in sorted(root.rglob("*.py")):
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if isinstance(node, ast.ImportFrom) and node.module and node.module.split(".")[0] == package:
                out += [f"{path.relative_to(root)}: {node.module}.{a.name}" for a in node.names
                        if a.name.startswith("_") and not a.name.startswith("__")]  # fmt: skip
    return out


def test_the_private_name_check_finds_one(tmp_path: Path) -> None:
    _write(tmp_path / "pkg", {"__init__.py": "", "a.py": "def _helper():\n    pass\n",
                              "b.py": "def f():\n    from pkg.a import _helper\n    return _helper\n"})  # fmt: skip
    assert private_imports(tmp_path / "pkg", "pkg") == ["b.py: pkg.a._helper"]


def test_no_module_imports_a_private_name_of_another() -> None:
    assert not private_imports(SRC, "harvestbench"), private_imports(SRC, "harvestbench")


def test_no_file_or_function_is_too_long() -> None:
    long_files, long_functions = [], []
    for path in sorted(SRC.rglob("*.py")):
        text = path.read_text(encoding="utf-8")
        if len(text.splitlines()) > MAX_FILE_LINES:
            long_files.append((str(path.relative_to(SRC)), len(text.splitlines())))
        for node in ast.walk(ast.parse(text)):
            if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
                n = (node.end_lineno or node.lineno) - node.lineno + 1
                if n > MAX_FUNCTION_LINES:
                    long_functions.append((str(path.relative_to(SRC)), node.name, n))
    assert not long_files, long_files
    assert not long_functions, long_functions
