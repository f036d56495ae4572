"""The repository stands alone: its own docs/ are what the code, the README and the profiles cite,
every cited file and section exists, and the reference tables stay in step with the code."""

from __future__ import annotations

import inspect
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DOCS = ROOT / "docs"
SOURCES = ("dtofsim", "cli", "renderers", "bench", "sensors", "ablations", "docs", "tests")
TOP = ("README.md", "pyproject.toml", "datasets.toml", ".ci/run")
OUTSIDE = re.compile(r"REFERENCE\.md|MACHINE\.md|STYLE\.md|shared/design")
# "docs/PHYSICS.md §7", "PHYSICS.md §2–3", "[INSTALL.md](INSTALL.md) §4", "PHYSICS.md §3, §5"
CITATION = re.compile(r"(?:docs/)?\[?([A-Z]+)\.md\]?(?:\([A-Z]+\.md\))?((?: ?§\d+(?:\.\d+)*(?:[–-]\d+)?,?)*)")


def _text_files() -> list[Path]:
    files = [ROOT / name for name in TOP if (ROOT / name).is_file()]
    for top in SOURCES:
        files += [p for p in (ROOT / top).rglob("*") if p.suffix in {".py", ".md", ".toml"}
                  and "__pycache__" not in p.parts and p != Path(__file__).resolve()]
    return sorted(files)


def _sections(doc: Path) -> set[str]:
    return set(re.findall(r"(?m)^#{2,4} (\d+(?:\.\d+)*)\.? ", doc.read_text(encoding="utf-8")))


def _doc(name: str) -> str:
    return (DOCS / name).read_text(encoding="utf-8")


def test_nothing_cites_files_outside_the_repository() -> None:
    hits = [f"{p.relative_to(ROOT)}:{i}: {line.strip()}"
            for p in _text_files()
            for i, line in enumerate(p.read_text(encoding="utf-8").splitlines(), 1)
            if OUTSIDE.search(line)]
    assert not hits, "cite docs/ instead:\n" + "\n".join(hits)


def test_every_cited_doc_and_section_exists() -> None:
    sections = {p.stem: _sections(p) for p in DOCS.glob("*.md")}
    bad = []
    for p in _text_files():
        for m in CITATION.finditer(p.read_text(encoding="utf-8")):
            name, secs = m.group(1), m.group(2)
            if name == "README" or (name not in sections and "docs/" not in m.group(0) and p.parent != DOCS):
                continue  # README.md, or another project's file (no docs/ prefix)
            if name not in sections:
                bad.append(f"{p.relative_to(ROOT)}: docs/{name}.md does not exist")
                continue
            for a, b in re.findall(r"§(\d+(?:\.\d+)*)(?:[–-](\d+))?", secs):
                for s in (a, b) if b else (a,):
                    if s not in sections[name]:
                        bad.append(f"{p.relative_to(ROOT)}: {name}.md has no section {s}")
    assert not bad, "\n".join(bad)


def test_markdown_links_resolve() -> None:
    bad = []
    for p in [ROOT / "README.md", *DOCS.glob("*.md")]:
        for target in re.findall(r"\]\(([^)#\s]+)\)", p.read_text(encoding="utf-8")):
            if "://" not in target and not (p.parent / target).exists():
                bad.append(f"{p.relative_to(ROOT)} → {target}")
    assert not bad, "\n".join(bad)


def test_docs_index_lists_every_doc() -> None:
    index = _doc("README.md")
    missing = [p.name for p in DOCS.glob("*.md") if p.name != "README.md" and f"]({p.name})" not in index]
    assert not missing, f"docs/README.md does not list {missing}"
    assert "`docs/`" in (ROOT / "README.md").read_text(encoding="utf-8"), "README layout table lacks docs/"


def test_profiles_doc_lists_every_profile_field_and_no_other() -> None:
    from dtofsim.profile import field_table

    fields = {row[0] for row in field_table()}
    text = _doc("PROFILES.md").split("\n## 2.")[0]
    documented = set(re.findall(r"(?m)^\| `([\w.]+)` \|", text))
    assert fields - documented == set(), f"undocumented profile fields: {sorted(fields - documented)}"
    assert documented - fields == set(), f"documented fields that do not exist: {sorted(documented - fields)}"


def test_physics_doc_lists_every_label_code() -> None:
    import dtofsim

    table = _doc("PHYSICS.md").split("\n## 12.")[1].split("\n## ")[0]
    codes = {int(c) for c in re.findall(r"(?m)^\| (\d+) \|", table)}
    assert codes == set(dtofsim.LABELS), f"label table differs: doc {sorted(codes)}, code {sorted(dtofsim.LABELS)}"


def test_every_preset_is_documented() -> None:
    import dtofsim

    text = _doc("PHYSICS.md") + _doc("BASELINES.md")
    missing = [name for name in dtofsim.PRESETS if f"`{name}`" not in text]
    assert not missing, f"presets without documentation: {missing}"


def test_metrics_doc_names_every_metric_key() -> None:
    from dtofsim import metrics

    text = _doc("METRICS.md")
    missing = [k for k in (*metrics.KEYS, "rmae", "rds", "mipi") if f"`{k}`" not in text]
    assert not missing, f"METRICS.md does not name {missing}"
    assert f"10⁻³ < gt < {metrics.MAX_DEPTH_M:g} m" in text and metrics.MIN_DEPTH_M == 1e-3


def test_detector_doc_defaults_match_the_code() -> None:
    from dtofsim.detect import detect_anomalies

    params = inspect.signature(detect_anomalies).parameters
    rows = re.findall(r"(?m)^\| `(\w+)`(?:, `(\w+)`)? \| ([\d.e+-]+)(?:, ([\d.e+-]+))? \|",
                      _doc("DETECTOR.md"))
    assert len(rows) >= 6, "DETECTOR.md §5 lost its defaults table"
    for a, b, va, vb in rows:
        for name, value in ((a, va), (b, vb)):
            if name:
                assert params[name].default == pytest.approx(float(value)), name
