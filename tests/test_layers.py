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


def _sim_module_names(path: Path):
    """String constants in a module that name a sim module (`sim.serve`, `sim.plants.registry`, ...)."""
    import re

    tree = ast.parse(path.read_text(encoding="utf-8"))
    for node in ast.walk(tree):
        if isinstance(node, ast.Constant) and isinstance(node.value, str):
            yield from re.findall(r"\bsim(?:\.[a-z_]+)+", node.value)


def test_fcbridge_names_sim_modules_only_in_its_sim_entry_point():
    entry = ROOT / "fcbridge" / "orchestrate" / "sim_entry.py"
    for path in (ROOT / "fcbridge").rglob("*.py"):
        if path != entry:
            names = list(_sim_module_names(path))
            assert not names, f"{path} names {names}: launch sim through fcbridge.orchestrate.sim_entry"
    assert {"sim.serve", "sim.sweep", "sim.run_offline"} <= set(_sim_module_names(entry))


def test_sim_entry_modules_exist_and_the_plant_table_is_sims():
    from fcbridge.orchestrate import sim_entry

    for module in sim_entry.SIM_MODULES:
        path = ROOT / module.replace(".", "/")
        # `python -m NAME` runs NAME.py, or NAME/__main__.py for a package (sim.sweep)
        assert path.with_suffix(".py").is_file() or (path / "__main__.py").is_file(), module
    assert sim_entry.sim_package_dir().resolve() == (ROOT / "sim").resolve()


MODULE_LINES, FUNCTION_LINES = 400, 60


def _product_modules():
    for folder in ("fcbridge", "sim"):
        yield from sorted((ROOT / folder).rglob("*.py"))


def test_a_long_module_says_why_at_its_top():
    # issue #13: no module over ≈ 400 lines without the reason in its docstring ("Module length: …")
    for path in _product_modules():
        text = path.read_text(encoding="utf-8")
        if text.count("\n") > MODULE_LINES:
            doc = ast.get_docstring(ast.parse(text)) or ""
            assert "Module length:" in doc, f"{path.relative_to(ROOT)}: {text.count(chr(10))} lines and no reason"


def test_no_function_is_longer_than_sixty_lines():
    # counted from the `def` line to the last line, docstring included
    long = []
    for path in _product_modules():
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                n = node.end_lineno - node.lineno + 1
                if n > FUNCTION_LINES:
                    long.append(f"{path.relative_to(ROOT)}:{node.lineno} {node.name} ({n} lines)")
    assert not long, long


def test_only_the_command_line_prints():
    # library modules log or return text; fcbridge/cli.py is the one place that writes to stdout
    for path in (ROOT / "fcbridge").rglob("*.py"):
        if path == ROOT / "fcbridge" / "cli.py":
            continue
        calls = [
            n.lineno
            for n in ast.walk(ast.parse(path.read_text(encoding="utf-8")))
            if isinstance(n, ast.Call) and isinstance(n.func, ast.Name) and n.func.id == "print"
        ]
        assert not calls, f"{path.relative_to(ROOT)} prints at lines {calls}"
