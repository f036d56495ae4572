"""The packaging config ships every package and data file (no build: `.ci/wheel_smoke.py` builds
and installs the wheel in CI). A package folder the config misses would install as an incomplete
wheel while the editable install every other test uses hides it (issue 18 §1)."""

from __future__ import annotations

import fnmatch
import importlib.util
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def packaging():
    spec = importlib.util.spec_from_file_location("dtofsim_setup", REPO / "setup.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)  # setup() itself runs only as __main__
    return module


def _code_folders(root: Path) -> set[Path]:
    """Every folder below `root` (itself included) that holds a Python file."""
    return {p.parent for p in root.rglob("*.py") if "__pycache__" not in p.parts}


def test_every_folder_of_python_files_is_a_package(packaging) -> None:
    found = packaging.discover_packages(str(REPO))
    folders = {(REPO / folder).resolve() for folder in found.values()}
    for folder in packaging.ROOTS.values():
        for code in sorted(_code_folders(REPO / folder)):
            assert code.resolve() in folders, (
                f"{code.relative_to(REPO)}/ holds Python files but is not a package the wheel ships "
                f"(add an __init__.py): it would be missing from `pip install dtofsim`")


def test_everything_installs_inside_dtofsim(packaging) -> None:
    found = packaging.discover_packages(str(REPO))
    assert {"dtofsim", "dtofsim.cli", "dtofsim.renderers", "dtofsim.sensors"} <= set(found)
    assert all(name == "dtofsim" or name.startswith("dtofsim.") for name in found)
    assert set(packaging.ROOTS.values()) == {"dtofsim", "cli", "renderers", "sensors"}  # the design card


def test_subpackages_are_found_with_their_folders(packaging) -> None:
    found = packaging.discover_packages(str(REPO))
    assert found["dtofsim.fit"] == "dtofsim/fit" and found["dtofsim.export"] == "dtofsim/export"
    assert found["dtofsim.sim.components"] == "dtofsim/sim/components"


def test_data_files_are_shipped(packaging) -> None:
    patterns = packaging.PACKAGE_DATA["dtofsim.sensors"]
    for toml in (REPO / "sensors").glob("*.toml"):
        assert any(fnmatch.fnmatch(toml.name, p) for p in patterns), toml
    assert packaging.TOP_LEVEL_DATA == {"datasets.toml": "dtofsim/datasets.toml"}
    assert (REPO / "datasets.toml").is_file()


def test_installed_datasets_file_is_where_the_lookup_goes(packaging, tmp_path, monkeypatch) -> None:
    """Outside a checkout (no setup.py beside the package) the lookup's last candidate is the place
    the build copies datasets.toml to (TOP_LEVEL_DATA), and the checkout's copy is not consulted."""
    from dtofsim import datasets

    monkeypatch.delenv(datasets.ENV_VAR, raising=False)
    monkeypatch.chdir(tmp_path)
    pkg = Path(sys.modules["dtofsim"].__file__).resolve().parent
    hidden = {pkg.parent / "setup.py", pkg / "datasets.toml"}  # as in a site-packages without the file
    real_is_file = Path.is_file
    monkeypatch.setattr(Path, "is_file", lambda self: False if self in hidden else real_is_file(self))
    with pytest.raises(datasets.DatasetError) as err:
        datasets.find_datasets_file()
    installed = pkg.parent / packaging.TOP_LEVEL_DATA["datasets.toml"]
    assert str(err.value).endswith(str(installed))
    assert str(pkg.parent / "datasets.toml") + "," not in str(err.value)
