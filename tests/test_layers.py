"""The one-way layering: fcbridge never imports sim; the pure math never imports I/O modules; no import cycles, no re-exports."""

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


# --- the import graph: no cycles (imports inside functions included), no re-export shims ---------------------

# The config package's face: its public API, longer than FACE_LINES because it names every section's type.
RE_EXPORT_ALLOWED = {"fcbridge.config"}

FACE_LINES = 40


def _module_table(root: Path, tops=("fcbridge", "sim")) -> dict[str, Path]:
    table = {}
    for top in tops:
        for path in (root / top).rglob("*.py"):
            parts = list(path.relative_to(root).with_suffix("").parts)
            table[".".join(parts[:-1] if parts[-1] == "__init__" else parts)] = path
    return table


def _defined_names(path: Path) -> set[str]:
    """Names a module binds at its top level other than by importing them (if/try blocks included)."""
    names: set[str] = set()

    def walk(body):
        for n in body:
            if isinstance(n, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
                names.add(n.name)
            elif isinstance(n, (ast.Assign, ast.AnnAssign, ast.AugAssign)):
                for t in n.targets if isinstance(n, ast.Assign) else [n.target]:
                    names.update(x.id for x in ast.walk(t) if isinstance(x, ast.Name))
            elif isinstance(n, (ast.If, ast.Try, ast.With)):
                walk(n.body)
                walk(getattr(n, "orelse", []))
                walk(getattr(n, "finalbody", []))
                for h in getattr(n, "handlers", []):
                    walk(h.body)

    walk(ast.parse(path.read_text(encoding="utf-8")).body)
    return names


def _external_names(path: Path, table: dict[str, Path]) -> set[str]:
    """Names a module binds at its top level by importing them from outside fcbridge/ and sim/."""
    names: set[str] = set()
    for n in ast.parse(path.read_text(encoding="utf-8")).body:
        if isinstance(n, ast.Import):
            names.update(a.asname for a in n.names if a.asname and a.name.split(".")[0] not in ("fcbridge", "sim"))
        elif (
            isinstance(n, ast.ImportFrom) and not n.level and (n.module or "").split(".")[0] not in ("fcbridge", "sim")
        ):
            names.update(a.asname or a.name for a in n.names)
    return names


def _import_graph(root: Path):
    """(edges, re-exports): module → the project modules it imports anywhere in its text; and every
    (importer, source, name) where the importer takes a name from a module that does not define it."""
    table = _module_table(root)
    defined = {m: _defined_names(p) for m, p in table.items()}
    # a name a module takes from outside the project (pymavlink's dialect as `mavlink`) has one project path
    for m, p in table.items():
        defined[m] |= _external_names(p, table)
    edges: dict[str, set[str]] = {m: set() for m in table}
    shims = []
    for mod, path in table.items():
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if isinstance(node, ast.Import):
                for a in node.names:
                    name = a.name
                    while name and name not in table:
                        name = name.rpartition(".")[0]
                    if name:
                        edges[mod].add(name)
            elif isinstance(node, ast.ImportFrom):
                src = node.module or ""
                if node.level:
                    base = mod.split(".") if path.name == "__init__.py" else mod.split(".")[:-1]
                    src = ".".join(base[: len(base) - node.level + 1] + ([node.module] if node.module else []))
                if src not in table:
                    continue
                for a in node.names:
                    if f"{src}.{a.name}" in table:
                        edges[mod].add(f"{src}.{a.name}")
                        continue
                    edges[mod].add(src)
                    if a.name != "*" and a.name not in defined[src]:
                        shims.append((mod, src, a.name))
        edges[mod].discard(mod)
    return edges, shims


def _cycles(edges: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan, iterative)."""
    index, low, on, stack, out, counter = {}, {}, set(), [], [], [0]
    for start in edges:
        if start in index:
            continue
        work = [(start, iter(sorted(edges[start])))]
        index[start] = low[start] = counter[0]
        counter[0] += 1
        stack.append(start)
        on.add(start)
        while work:
            v, it = work[-1]
            w = next(it, None)
            if w is not None:
                if w not in index:
                    index[w] = low[w] = counter[0]
                    counter[0] += 1
                    stack.append(w)
                    on.add(w)
                    work.append((w, iter(sorted(edges[w]))))
                elif w in on:
                    low[v] = min(low[v], index[w])
                continue
            work.pop()
            if work:
                low[work[-1][0]] = min(low[work[-1][0]], low[v])
            if low[v] == index[v]:
                comp = []
                while True:
                    w = stack.pop()
                    on.discard(w)
                    comp.append(w)
                    if w == v:
                        break
                if len(comp) > 1:
                    out.append(sorted(comp))
    return out


def _is_face(path: Path) -> bool:
    return path.name == "__init__.py" and path.read_text(encoding="utf-8").count("\n") < FACE_LINES


def test_no_import_cycle_lazy_imports_included():
    edges, _ = _import_graph(ROOT)
    bad = _cycles(edges)
    assert not bad, f"import cycles: {bad}"


def test_a_name_is_imported_from_the_module_that_defines_it():
    table = _module_table(ROOT)
    _, shims = _import_graph(ROOT)
    bad = [s for s in shims if not _is_face(table[s[1]]) and s[1] not in RE_EXPORT_ALLOWED]
    assert not bad, f"(importer, re-exporting module, name): {bad}"


def test_the_graph_checks_find_a_lazy_cycle_and_a_shim(tmp_path):
    pkg = tmp_path / "fcbridge"
    (pkg / "sub").mkdir(parents=True)
    (pkg / "__init__.py").write_text("")
    (pkg / "sub" / "__init__.py").write_text("")
    (pkg / "a.py").write_text("from fcbridge.b import helper\n\nVALUE = 1\n")
    (pkg / "b.py").write_text("def helper():\n    from fcbridge.a import VALUE\n\n    return VALUE\n")
    (pkg / "c.py").write_text("from fcbridge.a import helper\n")
    (tmp_path / "sim").mkdir()
    edges, shims = _import_graph(tmp_path)
    assert _cycles(edges) == [["fcbridge.a", "fcbridge.b"]]
    assert shims == [("fcbridge.c", "fcbridge.a", "helper")]
