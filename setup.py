"""Which packages the distribution holds (everything else is in pyproject.toml).

The design card's layout keeps `cli/`, `renderers/` and `sensors/` at the top of the repository,
but they install *inside* the `dtofsim` namespace (`dtofsim.cli`, ...), so nothing generic lands
in site-packages. pyproject.toml cannot say that and still find packages by itself (its `find`
names packages after their folders), so this file does: every package below each root is found
with `find_packages`, and a new subpackage ships without editing a list.
`tests/test_packaging.py` checks that every folder of Python files below the roots is found.

The repository's `datasets.toml` (top level, beside the roots) is copied into the built package as
`dtofsim/datasets.toml`, where `dtofsim.datasets.find_datasets_file` looks for the installed copy.
"""

from __future__ import annotations

import os

from setuptools import find_packages, setup
from setuptools.command.build_py import build_py

ROOTS: dict[str, str] = {
    "dtofsim": "dtofsim",
    "dtofsim.cli": "cli",
    "dtofsim.renderers": "renderers",
    "dtofsim.sensors": "sensors",
}
"""Installed package name → its folder in the repository."""

PACKAGE_DATA: dict[str, list[str]] = {"dtofsim.sensors": ["*.toml"]}
"""Data files inside a package folder (the shipped sensor profiles)."""

TOP_LEVEL_DATA: dict[str, str] = {"datasets.toml": "dtofsim/datasets.toml"}
"""Repository file → its path in the built package (files outside every package folder)."""


def discover_packages(root_dir: str = ".") -> dict[str, str]:
    """Installed package name → folder (relative to `root_dir`) of every package below ROOTS."""
    found: dict[str, str] = {}
    for name, folder in ROOTS.items():
        found[name] = folder
        for sub in find_packages(os.path.join(root_dir, folder)):
            found[f"{name}.{sub}"] = os.path.join(folder, *sub.split("."))
    return found


class BuildPyWithTopLevelData(build_py):
    """`build_py` that also copies TOP_LEVEL_DATA into the built package."""

    def run(self) -> None:
        super().run()
        for src, dest in TOP_LEVEL_DATA.items():
            target = os.path.join(self.build_lib, dest)
            self.mkpath(os.path.dirname(target))
            self.copy_file(src, target)


if __name__ == "__main__":
    PACKAGES = discover_packages()
    setup(
        packages=sorted(PACKAGES),
        package_dir=dict(ROOTS),
        package_data=PACKAGE_DATA,
        cmdclass={"build_py": BuildPyWithTopLevelData},
    )
