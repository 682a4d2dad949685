"""The sweep's parent process starts without the solver stack: what `python -m sim.sweep` imports at module level
never reaches cvxpy or scipy (only its workers design, and import them when they do)."""

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
HEAVY = ("cvxpy", "scipy", "clarabel")


def _file(module: str) -> Path | None:
    base = ROOT / module.replace(".", "/")
    for path in (base.with_suffix(".py"), base / "__init__.py"):
        if path.is_file():
            return path
    return None


def _module_level_imports(path: Path, package: str):
    """Modules imported by the statements that run at import (not in functions, not under TYPE_CHECKING)."""
    tree = ast.parse(path.read_text(encoding="utf-8"))
    todo = list(tree.body)
    while todo:
        node = todo.pop()
        if isinstance(node, ast.If) and "TYPE_CHECKING" in ast.unparse(node.test):
            todo.extend(node.orelse)
        elif isinstance(node, (ast.If, ast.Try)):
            todo.extend(node.body + node.orelse + getattr(node, "finalbody", []))
            todo.extend(h for handler in getattr(node, "handlers", []) for h in handler.body)
        elif isinstance(node, ast.Import):
            yield from (a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            module = node.module or ""
            if node.level:  # relative: resolve against the importing package
                module = ".".join(package.split(".")[: len(package.split(".")) - node.level + 1] + [module]).strip(".")
            yield module
            yield from (f"{module}.{a.name}" for a in node.names)  # `from pkg import submodule`


def _reached(start: str) -> set[str]:
    seen: set[str] = set()
    todo = [start]
    while todo:
        name = todo.pop()
        parts = name.split(".")
        for i in range(1, len(parts) + 1):  # importing a.b.c runs a and a.b first
            mod = ".".join(parts[:i])
            if mod in seen:
                continue
            path = _file(mod) if parts[0] in ("fcbridge", "sim") else None
            if parts[0] in ("fcbridge", "sim") and path is None:
                continue  # a name imported from a module, not a module
            seen.add(mod)
            if path is not None:
                package = mod if path.name == "__init__.py" else mod.rpartition(".")[0]
                todo.extend(_module_level_imports(path, package))
    return seen


def test_the_sweep_parent_imports_neither_cvxpy_nor_scipy():
    reached = _reached("sim.sweep.__main__")
    assert {"sim.sweep.run", "sim.closed_loop", "fcbridge.gains", "fcbridge.controller"} <= reached
    heavy = sorted(m for m in reached if m.split(".")[0] in HEAVY)
    assert not heavy, f"the sweep's parent would import {heavy}"


def test_the_walk_sees_a_module_level_solver_import():
    # the region SDP imports cvxpy at module level: the walk must see it (so the test above can fail)
    assert "cvxpy" in _reached("fcbridge.control.region.sdp")
