"""The README's layout table matches the tree: every path it lists exists, every package and
every top-level module of dtofsim/ has a row, and each package's row names all its modules."""

from __future__ import annotations

import re
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
PACKAGE_ROOTS = ("dtofsim", "cli", "renderers", "sensors")
TICKED = re.compile(r"`([^`]+)`")


def _rows() -> list[tuple[list[str], str]]:
    """(paths of the path column, text of the what column) of every row of the Layout table."""
    text = (REPO / "README.md").read_text(encoding="utf-8")
    section = text.split("\n## Layout\n", 1)[1].split("\n## ", 1)[0]
    rows = []
    for line in section.splitlines():
        if not line.startswith("| `"):
            continue
        path_cell, what = (c.strip() for c in line.strip().strip("|").split("|", 1))
        ticked = TICKED.findall(path_cell)
        first = ticked[0]
        base = str(Path(first.rstrip("/")).parent)
        paths = [first] + [t if "/" in t.rstrip("/") or t.endswith("/") else f"{base}/{t}".lstrip("./")
                           for t in ticked[1:]]
        rows.append((paths, what))
    return rows


def _packages() -> list[Path]:
    found = []
    for root in PACKAGE_ROOTS:
        found += sorted(p.parent for p in (REPO / root).rglob("__init__.py") if "__pycache__" not in p.parts)
    return found


def _modules(package: Path) -> list[str]:
    return sorted(p.stem for p in package.glob("*.py") if p.stem != "__init__")


ROWS = _rows()
LISTED = {p.rstrip("/") for paths, _ in ROWS for p in paths}


def test_the_table_is_read() -> None:
    assert len(ROWS) > 15 and "dtofsim/profile.py" in LISTED and "dtofsim/sim/components" in LISTED


def test_every_listed_path_exists() -> None:
    missing = sorted(p for p in LISTED if not (REPO / p).exists())
    assert not missing, f"README layout table lists paths that do not exist: {missing}"


def test_every_package_has_a_row() -> None:
    packages = [str(p.relative_to(REPO)) for p in _packages() if p != REPO / "dtofsim"]
    missing = [p for p in packages if p not in LISTED]
    assert not missing, f"packages missing from the README layout table: {missing}"


def test_every_top_level_module_has_a_row() -> None:
    missing = [f"dtofsim/{m}.py" for m in _modules(REPO / "dtofsim") if f"dtofsim/{m}.py" not in LISTED]
    assert not missing, f"modules missing from the README layout table: {missing}"


def test_each_package_row_names_all_its_modules() -> None:
    bad = {}
    for paths, what in ROWS:
        package = REPO / paths[0].rstrip("/")
        if len(paths) != 1 or not (package / "__init__.py").is_file():
            continue
        named = set(TICKED.findall(what))
        missing = [m for m in _modules(package)
                   if m not in named and not (m.endswith("_cmd") and "*_cmd" in named)]
        if missing:
            bad[paths[0]] = missing
    assert not bad, f"README layout rows that do not name every module of their package: {bad}"
