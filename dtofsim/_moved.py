"""Old flat module paths (before the library was grouped into subpackages) keep importing.

`import dtofsim.shard_reader` gives `dtofsim.shards.reader` with a `DeprecationWarning` naming
the new home; `dtofsim.simulate` stays the function, so its old module path fails with a
message naming `dtofsim.sim.simulate` instead of shadowing the function.
"""

from __future__ import annotations

import importlib
import importlib.abc
import importlib.machinery
import sys
import warnings
from types import ModuleType

MOVED: dict[str, str] = {
    "dtofsim.geometry": "dtofsim.sim.geometry",
    "dtofsim.physics": "dtofsim.sim.physics",
    "dtofsim.histogram": "dtofsim.sim.histogram",
    "dtofsim.peaks": "dtofsim.sim.peaks",
    "dtofsim.state": "dtofsim.sim.state",
    "dtofsim.components": "dtofsim.sim.components",
    "dtofsim.baselines": "dtofsim.sim.baselines",
    "dtofsim.shard_schema": "dtofsim.shards.schema",
    "dtofsim.shard_writer": "dtofsim.shards.writer",
    "dtofsim.shard_reader": "dtofsim.shards.reader",
    "dtofsim.shard_update": "dtofsim.shards.update",
    "dtofsim.manifest": "dtofsim.shards.manifest",
    "dtofsim.detect_terms": "dtofsim.detect.terms",
    "dtofsim.detect_kernel": "dtofsim.detect.kernel",
    "dtofsim.detect_shards": "dtofsim.detect.shards",
    "dtofsim.ablate": "dtofsim.ablation.runner",
    "dtofsim.ablate_config": "dtofsim.ablation.config",
    "dtofsim.ablate_report": "dtofsim.ablation.report",
    "dtofsim.ablate_shards": "dtofsim.ablation.shards",
    "dtofsim.sources": "dtofsim.generate.sources",
}
# Names that are now public functions of `dtofsim`: importing them as modules would replace the
# function on the package, so they fail with directions instead.
REFUSED: dict[str, str] = {"dtofsim.simulate": "dtofsim.sim.simulate"}


def new_home(fullname: str) -> str | None:
    """The module that replaced `fullname` (a moved module or a submodule of a moved package)."""
    for old, new in MOVED.items():
        if fullname == old or fullname.startswith(old + "."):
            return new + fullname[len(old):]
    return None


class _AliasLoader(importlib.abc.Loader):
    def __init__(self, old: str, new: str) -> None:
        self.old, self.new = old, new

    def create_module(self, spec: importlib.machinery.ModuleSpec) -> ModuleType:
        warnings.warn(f"{self.old} moved to {self.new}; import it from there", DeprecationWarning,
                      stacklevel=3)
        return importlib.import_module(self.new)

    def exec_module(self, module: ModuleType) -> None:
        """The new module is already executed."""


class _MovedFinder(importlib.abc.MetaPathFinder):
    def find_spec(self, fullname: str, path: object = None,
                  target: ModuleType | None = None) -> importlib.machinery.ModuleSpec | None:
        if fullname in REFUSED:
            raise ModuleNotFoundError(
                f"{fullname} moved to {REFUSED[fullname]} (dtofsim.simulate is the function)",
                name=fullname)
        new = new_home(fullname)
        if new is None:
            return None
        return importlib.machinery.ModuleSpec(fullname, _AliasLoader(fullname, new))


def install() -> None:
    """Put the finder on `sys.meta_path` once."""
    if not any(isinstance(f, _MovedFinder) for f in sys.meta_path):
        sys.meta_path.insert(0, _MovedFinder())  # before PathFinder, which would load a second copy
