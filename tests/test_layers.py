"""The one-way layering: fcbridge never imports sim; the pure math never imports I/O modules."""

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
IO_MODULES = {"socket", "logging", "subprocess", "pymavlink", "jsbsim", "fcbridge.link", "sim"}


def _imports(path: Path):
    tree = ast.parse(path.read_text(encoding="utf-8"))
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            yield from (a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module:
            yield node.module


def test_fcbridge_never_imports_sim():
    for path in (ROOT / "fcbridge").rglob("*.py"):
        for name in _imports(path):
            assert name != "sim" and not name.startswith("sim."), f"{path} imports {name}"


def test_pure_math_has_no_io():
    for folder in ("control", "estimate"):
        for path in (ROOT / "fcbridge" / folder).rglob("*.py"):
            for name in _imports(path):
                assert not any(name == m or name.startswith(m + ".") for m in IO_MODULES), f"{path} imports {name}"
