#!/usr/bin/env python3
"""The package's structure gate (run by scripts/lint.sh): no import circle, no oversized room.

- **Import circles.**  The graph has an edge A -> B for every ``import B`` / ``from B import
  x`` in module A (``from P import m`` of a submodule ``m`` is an edge to ``P.m`` only), at any
  depth (function-level imports count), for every ``importlib.import_module("B")`` with a
  literal name, and for every module named in a ``lazy_exports(__name__, {...})`` table.
  Imports under ``if TYPE_CHECKING:`` do not count (they never run).  Importing a submodule
  implicitly imports its parent packages; those implicit edges do not count.
- **Sizes.**  No module over ``MAX_MODULE_LINES`` lines; no function body (its docstring left
  out) over ``MAX_FUNCTION_LINES`` lines, unless the line above the ``def`` (or its first
  decorator) is a comment ``# long function: <why>``.

Exits 1 listing every violation; prints the figures it checked either way.
Usage: python3 scripts/check_structure.py [PACKAGE_DIR]   (default: python/thor)
"""

from __future__ import annotations

import ast
import sys
from collections.abc import Iterator
from pathlib import Path

MAX_MODULE_LINES = 500
MAX_FUNCTION_LINES = 80
#: Edges a deprecation alias needs for one release (old path -> new home), each with the
#: release that removes it.  Only these may close a circle.
DEPRECATION_EDGES = {
    ("thor.library.calibration", "thor.calibrate"): "the workflow moved to thor.calibrate; alias goes in 0.4",
}


def module_name(root: Path, path: Path) -> str:
    parts = list(path.relative_to(root.parent).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def _is_type_checking(test: ast.expr) -> bool:
    return (isinstance(test, ast.Name) and test.id == "TYPE_CHECKING") or (
        isinstance(test, ast.Attribute) and test.attr == "TYPE_CHECKING"
    )


def _walk(node: ast.AST) -> Iterator[ast.AST]:
    """Every node below ``node`` except the bodies of ``if TYPE_CHECKING:`` blocks."""
    for child in ast.iter_child_nodes(node):
        if isinstance(child, ast.If) and _is_type_checking(child.test):
            for other in child.orelse:
                yield other
                yield from _walk(other)
            continue
        yield child
        yield from _walk(child)


def imports(tree: ast.Module, name: str, is_package: bool, modules: set[str]) -> set[str]:
    """The modules of ``modules`` that module ``name`` imports (see the module docstring)."""
    found: set[str] = set()
    package = name if is_package else name.rpartition(".")[0]
    for node in _walk(tree):
        if isinstance(node, ast.Import):
            found.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                anchor = package.split(".")
                anchor = anchor[: len(anchor) - (node.level - 1)]
                base = ".".join([*anchor, base] if base else anchor)
            subs = {f"{base}.{alias.name}" for alias in node.names} & modules
            found.update(subs)
            if len(subs) < len(node.names):  # names defined in the module ``base`` itself
                found.add(base)
        elif isinstance(node, ast.Call):
            func = node.func
            callee = func.attr if isinstance(func, ast.Attribute) else func.id if isinstance(func, ast.Name) else ""
            if callee == "import_module" and node.args and isinstance(node.args[0], ast.Constant):
                found.add(str(node.args[0].value))
            elif callee == "lazy_exports" and len(node.args) > 1 and isinstance(node.args[1], ast.Dict):
                found.update(str(v.value) for v in node.args[1].values if isinstance(v, ast.Constant))
    return {m for m in found if m in modules and m != name}


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components with more than one module (Tarjan), each sorted."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    out: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(graph[v]):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    sys.setrecursionlimit(10_000)
    for v in sorted(graph):
        if v not in index:
            visit(v)
    return out


def long_functions(tree: ast.Module, lines: list[str]) -> Iterator[tuple[str, int, int]]:
    """(name, first line, body lines) of every function whose body is too long and unexcused."""
    for node in ast.walk(tree):
        if not isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
            continue
        body = node.body
        if len(body) > 1 and isinstance(body[0], ast.Expr) and isinstance(body[0].value, ast.Constant):
            body = body[1:]  # the docstring is the contract, not the body
        n = (node.end_lineno or node.lineno) - body[0].lineno + 1
        first = min([node.lineno, *(d.lineno for d in node.decorator_list)])
        excused = first >= 2 and lines[first - 2].strip().startswith("# long function:")
        if n > MAX_FUNCTION_LINES and not excused:
            yield node.name, node.lineno, n


def main(argv: list[str]) -> int:
    root = Path(argv[1] if len(argv) > 1 else Path(__file__).resolve().parents[1] / "python" / "thor")
    files = sorted(p for p in root.rglob("*.py") if "__pycache__" not in p.parts)
    modules = {module_name(root, p): p for p in files}
    # compiled extensions (their stubs name them) are leaves of the graph
    known = set(modules) | {module_name(root, p) for p in root.rglob("*.pyi")}
    graph: dict[str, set[str]] = {}
    problems: list[str] = []
    n_functions = 0
    for name, path in modules.items():
        text = path.read_text(encoding="utf-8")
        tree = ast.parse(text, filename=str(path))
        graph[name] = imports(tree, name, path.name == "__init__.py", known)
        lines = text.splitlines()
        if len(lines) > MAX_MODULE_LINES:
            problems.append(f"{path}: {len(lines)} lines (at most {MAX_MODULE_LINES}); split it by what it does")
        n_functions += sum(isinstance(n, (ast.FunctionDef, ast.AsyncFunctionDef)) for n in ast.walk(tree))
        for fn, line, n in long_functions(tree, lines):
            problems.append(
                f"{path}:{line}: function {fn} has a {n}-line body (at most {MAX_FUNCTION_LINES}); split it, "
                "or say why it reads better whole in a '# long function: ...' comment above it"
            )
    exempt = {edge for edge in DEPRECATION_EDGES if edge[1] in graph.get(edge[0], set())}
    for a, b in exempt:
        graph[a].discard(b)
    for comp in cycles({k: v & set(graph) for k, v in graph.items()}):
        problems.append(f"import circle among {', '.join(comp)}: move what they share below all of them")
    n_edges = sum(len(v) for v in graph.values())
    print(
        f"check_structure: {len(modules)} modules, {n_edges} import edges ({len(exempt)} deprecation edges exempt: "
        f"{', '.join(f'{a} -> {b}' for a, b in sorted(exempt)) or 'none'}), {n_functions} functions; "
        f"largest module {max(len(p.read_text().splitlines()) for p in files)} lines"
    )
    for line in problems:
        print(f"check_structure: {line}", file=sys.stderr)
    return 1 if problems else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
