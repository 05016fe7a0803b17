"""Import graph of a package and its cycles (used by ``test_layout.py``; also a command).

``python test/import_graph.py biomech_ekf [--top-level]`` prints the cycles (strongly connected
components of more than one module), counting imports inside functions too unless
``--top-level``; imports under ``if TYPE_CHECKING:`` are not counted (they never run).

An edge ``a -> b`` means module ``a`` imports module ``b``. ``from pkg import name`` depends on
the submodule ``pkg.name`` when there is one, else on ``pkg`` itself (``name`` is defined in
``pkg/__init__.py``): Python always runs a package's ``__init__`` before any of its submodules,
so a submodule that takes a sibling through the package (``from biomech_ekf.msgs import
typestore``) does not depend on what the package's ``__init__`` defines and makes no cycle with
an ``__init__`` that re-exports it; one that takes a name the ``__init__`` defines or re-exports
(``from biomech_ekf.msgs import route``) does.
"""

from __future__ import annotations

import ast
import sys
from pathlib import Path

_FUNCTIONS = (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda)


def module_files(package_dir: str | Path) -> dict[str, Path]:
    """Dotted module name -> file, for every ``.py`` file below ``package_dir`` (a package)."""
    root = Path(package_dir).resolve()
    modules = {}
    for path in sorted(root.rglob("*.py")):
        parts = path.relative_to(root.parent).with_suffix("").parts
        if parts[-1] == "__init__":
            parts = parts[:-1]
        modules[".".join(parts)] = path
    return modules


def _is_type_checking(node: ast.AST) -> bool:
    return isinstance(node, ast.If) and "TYPE_CHECKING" in ast.unparse(node.test)


def _imports(tree: ast.Module, top_level_only: bool) -> list[ast.Import | ast.ImportFrom]:
    """The import statements that can run: not under ``if TYPE_CHECKING``; with
    ``top_level_only`` not inside a function either (class bodies and module-level
    ``if``/``try``/``with`` run on import and count)."""
    found: list[ast.Import | ast.ImportFrom] = []

    def visit(node: ast.AST) -> None:
        for child in ast.iter_child_nodes(node):
            if _is_type_checking(child):
                for other in child.orelse:  # the else branch runs
                    visit_node(other)
                continue
            visit_node(child)

    def visit_node(node: ast.AST) -> None:
        if isinstance(node, (ast.Import, ast.ImportFrom)):
            found.append(node)
        elif top_level_only and isinstance(node, _FUNCTIONS):
            return
        else:
            visit(node)

    visit(tree)
    return found


def dependencies(name: str, path: Path, modules: dict[str, Path], top_level_only: bool = False) -> set[str]:
    """The modules of ``modules`` that module ``name`` (file ``path``) imports."""
    is_package = path.name == "__init__.py"
    out: set[str] = set()
    for node in _imports(ast.parse(path.read_text(encoding="utf-8")), top_level_only):
        if isinstance(node, ast.Import):
            out.update(alias.name for alias in node.names)
            continue
        if node.level:
            package = name.split(".") if is_package else name.split(".")[:-1]
            package = package[: len(package) - (node.level - 1)]
            base = ".".join(package + ([node.module] if node.module else []))
        else:
            base = node.module or ""
        for alias in node.names:
            submodule = f"{base}.{alias.name}"
            out.add(submodule if submodule in modules else base)
    return {d for d in out if d in modules and d != name}


def import_graph(package_dir: str | Path, top_level_only: bool = False) -> dict[str, set[str]]:
    """Module -> the package's modules it imports."""
    modules = module_files(package_dir)
    return {name: dependencies(name, path, modules, top_level_only) for name, path in modules.items()}


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components of more than one module (Tarjan, iterative), sorted."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found: list[list[str]] = []
    counter = 0
    for start in sorted(graph):
        if start in index:
            continue
        work = [(start, iter(sorted(graph[start])))]
        index[start] = low[start] = counter
        counter += 1
        stack.append(start)
        on_stack.add(start)
        while work:
            node, children = work[-1]
            for child in children:
                if child not in index:
                    index[child] = low[child] = counter
                    counter += 1
                    stack.append(child)
                    on_stack.add(child)
                    work.append((child, iter(sorted(graph[child]))))
                    break
                if child in on_stack:
                    low[node] = min(low[node], index[child])
            else:
                work.pop()
                if work:
                    low[work[-1][0]] = min(low[work[-1][0]], low[node])
                if low[node] == index[node]:
                    component = []
                    while True:
                        member = stack.pop()
                        on_stack.discard(member)
                        component.append(member)
                        if member == node:
                            break
                    if len(component) > 1:
                        found.append(sorted(component))
    return sorted(found)


def main(argv: list[str]) -> int:
    top_level_only = "--top-level" in argv
    args = [a for a in argv if a != "--top-level"]
    if len(args) != 1:
        print("usage: import_graph.py PACKAGE_DIR [--top-level]", file=sys.stderr)
        return 2
    found = cycles(import_graph(args[0], top_level_only))
    print(f"{'top-level only' if top_level_only else 'incl. function-local'} cycles: {found}")
    return 1 if found else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
