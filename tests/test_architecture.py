"""The shape docs/architecture.md promises: no module imports a module that imports it back (at
run time; `if TYPE_CHECKING:` imports are for the type checker only),
`report/` never imports `experiments/`, and no source file or function grows past its limit."""

from __future__ import annotations

import ast
from pathlib import Path

SRC = Path(__file__).resolve().parents[1] / "src" / "harvestbench"
MAX_FILE_LINES, MAX_FUNCTION_LINES = 500, 80


def _runtime_nodes(tree: ast.AST) -> list[ast.AST]:
    """Every node but those under `if TYPE_CHECKING:` (type-only imports run nothing)."""
    out: list[ast.AST] = []
    todo = [tree]
    while todo:
        node = todo.pop()
        if isinstance(node, ast.If) and isinstance(node.test, ast.Name) and node.test.id == "TYPE_CHECKING":
            todo.extend(node.orelse)
            continue
        out.append(node)
        todo.extend(ast.iter_child_nodes(node))
    return out


def _modules() -> dict[str, set[str]]:
    out: dict[str, set[str]] = {}
    for path in SRC.rglob("*.py"):
        parts = list(path.relative_to(SRC).with_suffix("").parts)
        name = ".".join(["harvestbench", *(parts[:-1] if parts[-1] == "__init__" else parts)])
        deps: set[str] = set()
        for node in _runtime_nodes(ast.parse(path.read_text(encoding="utf-8"))):
            if isinstance(node, ast.ImportFrom) and node.module and node.module.startswith("harvestbench"):
                deps.add(node.module)
            elif isinstance(node, ast.Import):
                deps |= {a.name for a in node.names if a.name.startswith("harvestbench")}
        out[name] = deps
    return out


def test_no_module_imports_a_module_that_imports_it_back() -> None:
    mods = _modules()
    mutual = sorted((a, b) for a, deps in mods.items() for b in deps if b in mods and a in mods[b] and a < b)
    assert not mutual, mutual
    report = {d for name, deps in mods.items() if name.startswith("harvestbench.report") for d in deps}
    assert not {d for d in report if d.startswith("harvestbench.experiments")}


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
