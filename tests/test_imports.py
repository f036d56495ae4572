"""The import graph of dtofsim, read from the source (ast): every `import` and `from … import`,
at module level, inside functions and under `TYPE_CHECKING` alike (issue 18 §2).

- no import cycle between dtofsim modules;
- the records (`frame`, `profile`, `measurement`, `labels`, `materials`) import only each other
  and the two helpers below them (`fields`, `registry`): nothing from `sim/` or above; the
  simulator's components register their `[realism]` tables into the profile, not the reverse;
- the only import by name (importlib, `__import__`, pkgutil) is plug-in discovery in
  `dtofsim/registry.py`, so every other arrow is visible in an import statement.
"""

from __future__ import annotations

import ast
import importlib.util
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]

RECORDS = {"dtofsim.frame", "dtofsim.profile", "dtofsim.measurement", "dtofsim.labels", "dtofsim.materials"}
BELOW_RECORDS = {"dtofsim.fields", "dtofsim.registry", "dtofsim.tomlfile"}
DISCOVERY = "dtofsim.registry"
STATIC_IMPORTLIB = {"importlib.metadata", "importlib.resources"}  # reading metadata and data files


def _roots() -> dict[str, str]:
    spec = importlib.util.spec_from_file_location("dtofsim_setup", REPO / "setup.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module.ROOTS


def _modules() -> dict[str, Path]:
    """Installed module name → source file, for every module below the package roots."""
    found: dict[str, Path] = {}
    roots = _roots()
    for pkg, folder in roots.items():
        for path in sorted((REPO / folder).rglob("*.py")):
            parts = path.relative_to(REPO / folder).with_suffix("").parts
            if "__pycache__" in parts:
                continue
            if parts[-1] == "__init__":
                parts = parts[:-1]
            found[".".join([pkg, *parts])] = path
    return found


MODULES = _modules()


def _absolute(module: str, is_package: bool, node: ast.ImportFrom) -> str:
    if not node.level:
        return node.module or ""
    base = module.split(".") if is_package else module.split(".")[:-1]
    base = base[: len(base) - (node.level - 1)]
    return ".".join(base + ([node.module] if node.module else []))


def _known(name: str) -> str | None:
    """The dtofsim module an imported name belongs to (a module, or the package holding it)."""
    while name and name not in MODULES:
        name = name.rpartition(".")[0]
    return name or None


def imports_of(module: str) -> set[str]:
    """dtofsim modules that `module` imports anywhere in its source."""
    path = MODULES[module]
    tree = ast.parse(path.read_text(encoding="utf-8"), str(path))
    out: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = _absolute(module, path.name == "__init__.py", node)
            names = [f"{base}.{a.name}" if f"{base}.{a.name}" in MODULES else base for a in node.names]
        else:
            continue
        out |= {m for m in map(_known, names) if m is not None and m != module}
    return out


GRAPH = {m: imports_of(m) for m in MODULES}


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components with more than one module (Tarjan, iterative)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found: list[list[str]] = []
    counter = 0
    for start in graph:
        if start in index:
            continue
        work = [(start, iter(sorted(graph[start])))]
        index[start] = low[start] = counter
        counter += 1
        stack.append(start)
        on_stack.add(start)
        while work:
            node, children = work[-1]
            child = next(children, None)
            if child is not None:
                if child not in index:
                    index[child] = low[child] = counter
                    counter += 1
                    stack.append(child)
                    on_stack.add(child)
                    work.append((child, iter(sorted(graph[child]))))
                elif child in on_stack:
                    low[node] = min(low[node], index[child])
                continue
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
                if len(comp) > 1:
                    found.append(sorted(comp))
    return found


def test_the_graph_is_read() -> None:
    assert len(MODULES) > 100 and "dtofsim.cli.main" in MODULES and "dtofsim.renderers.aovs" in MODULES
    assert "dtofsim.sim.geometry" in GRAPH["dtofsim.sim.state"]  # a plain relative import
    assert "dtofsim.renderers" in GRAPH["dtofsim.generate.shard"]  # a function-local import
    assert "dtofsim.sim.state" in GRAPH["dtofsim.sim.components.od"]  # one under TYPE_CHECKING


def test_cycle_detection_finds_a_circle() -> None:
    assert _cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]
    assert _cycles({"a": {"b"}, "b": set()}) == []


def test_no_import_cycles() -> None:
    cycles = _cycles(GRAPH)
    assert not cycles, "import cycles between dtofsim modules: " + "; ".join(" ↔ ".join(c) for c in cycles)


@pytest.mark.parametrize("record", sorted(RECORDS))
def test_records_import_nothing_above_them(record: str) -> None:
    up = GRAPH[record] - RECORDS - BELOW_RECORDS
    assert not up, f"{record} (a record) imports {sorted(up)}; records import only {sorted(RECORDS | BELOW_RECORDS)}"


def _dynamic_imports(path: Path) -> list[str]:
    tree = ast.parse(path.read_text(encoding="utf-8"), str(path))
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found += [a.name for a in node.names if a.name.split(".")[0] in ("importlib", "pkgutil")
                      and a.name not in STATIC_IMPORTLIB]
        elif isinstance(node, ast.ImportFrom) and not node.level and node.module:
            top = node.module.split(".")[0]
            if top == "pkgutil" or (top == "importlib" and node.module not in STATIC_IMPORTLIB
                                    and not all(f"importlib.{a.name}" in STATIC_IMPORTLIB for a in node.names)):
                found.append(node.module)
            if node.module == "dtofsim.registry" and any(a.name == "import_target" for a in node.names):
                found.append("dtofsim.registry.import_target")
        elif isinstance(node, ast.Call) and isinstance(node.func, ast.Name) and node.func.id == "__import__":
            found.append("__import__")
    return found


def test_the_only_import_by_name_is_plug_in_discovery() -> None:
    offenders = {m: _dynamic_imports(p) for m, p in MODULES.items() if m != DISCOVERY}
    offenders = {m: names for m, names in offenders.items() if names}
    assert not offenders, f"imports by name outside {DISCOVERY}: {offenders}"
    assert _dynamic_imports(MODULES[DISCOVERY]), "the registry's plug-in discovery is where imports by name live"


def test_old_flat_module_paths_are_gone() -> None:
    """0.1 removed the import hook that mapped the flat modules of before the regrouping
    (`dtofsim.shard_reader`, …) to their homes (CHANGELOG.md); the public names stay."""
    import dtofsim
    from dtofsim.detect import detect_anomalies
    from dtofsim.detect.method import detect_anomalies as direct

    assert detect_anomalies is direct and callable(dtofsim.simulate)
    assert importlib.util.find_spec("dtofsim.shard_reader") is None
    with pytest.raises(ModuleNotFoundError):
        import dtofsim.simulate  # the function, not a module
    assert callable(dtofsim.simulate)
