"""One name → object registry for everything dtofsim lets users pick by name.

Realism components (`dtofsim.sim.components`, and their `[realism.<name>]` tables in
`dtofsim.profile`), public-simulation baselines and their frame preparation
(`dtofsim.sim.baselines`), dataset adapters (`dtofsim.datasets`), frame sources
(`dtofsim.sources`), detector methods (`dtofsim.detect`), MDE priors (`dtofsim.mde`), shard
compression filters (`dtofsim.shards.schema`), the executor's engines (`dtofsim.executor`) and the
CLI's sub-commands (`dtofsim.cli.main`) each keep one `Registry`: modules register their entry
with a decorator, and a lookup of an unknown name fails with the known names.

Plug-in discovery is the one place dtofsim imports modules by name: a registry may name the
package (all of its modules) and further modules that register into it; they are imported on
the first lookup, so importing the registry itself stays cheap and a lower layer can ask a
registry that a higher layer fills (the profile asks for the components' tables without importing
the simulator). An entry may also be registered lazily as "module:attribute", imported when it is
first looked up (the CLI's commands).
"""

from __future__ import annotations

import importlib
import pkgutil
from collections.abc import Callable, Iterable, Iterator
from typing import Any, Generic, TypeVar

__all__ = ["Registry", "import_target"]

T = TypeVar("T")


class _Lazy:
    """An entry registered as "module:attribute", not imported yet."""

    def __init__(self, target: str) -> None:
        self.target = target


def import_target(target: str) -> Any:
    """The object named by "package.module:attribute"."""
    module, _, attr = target.partition(":")
    return getattr(importlib.import_module(module), attr)


class Registry(Generic[T]):
    """Entries in registration order (which is the order `names()` lists them in).

    `package`: its modules register into this registry and are imported (package first, then its
    modules by name) on the first lookup; `modules`: further modules imported after it.
    """

    def __init__(self, kind: str, package: str | None = None, *, modules: Iterable[str] = ()) -> None:
        self.kind = kind
        self._package = package
        self._modules = tuple(modules)
        self._entries: dict[str, T | _Lazy] = {}
        self._loaded = package is None and not self._modules

    def register(self, name: str) -> Callable[[T], T]:
        """Decorator: make the decorated object available under `name` (names are unique)."""

        def deco(obj: T) -> T:
            self.add(name, obj)
            return obj

        return deco

    def add(self, name: str, obj: T) -> None:
        """Register `obj` under `name`; a second, different object under one name is an error."""
        if name in self._entries and self._entries[name] is not obj:
            raise ValueError(f"{self.kind} {name!r} is registered twice")
        self._entries[name] = obj

    def add_lazy(self, name: str, target: str) -> None:
        """Register "module:attribute" under `name`, imported on its first lookup."""
        if name in self._entries:
            raise ValueError(f"{self.kind} {name!r} is registered twice")
        self._entries[name] = _Lazy(target)

    def _load(self) -> None:
        if not self._loaded:
            self._loaded = True
            if self._package is not None:
                pkg = importlib.import_module(self._package)
                for mod in pkgutil.iter_modules(pkg.__path__):
                    importlib.import_module(f"{self._package}.{mod.name}")
            for module in self._modules:
                importlib.import_module(module)

    def get(self, name: str) -> T:
        """The entry `name`; an unknown name raises `ValueError` listing the known ones."""
        self._load()
        if name not in self._entries:
            known = ", ".join(self._entries) or "(none)"
            raise ValueError(f"unknown {self.kind} {name!r}; known: {known}")
        entry = self._entries[name]
        if isinstance(entry, _Lazy):
            entry = self._entries[name] = import_target(entry.target)
        return entry

    __getitem__ = get

    def names(self) -> tuple[str, ...]:
        """Registered names, in registration order (lazy entries are not imported)."""
        self._load()
        return tuple(self._entries)

    def __contains__(self, name: object) -> bool:
        self._load()
        return name in self._entries

    def __iter__(self) -> Iterator[str]:
        return iter(self.names())

    def __len__(self) -> int:
        return len(self.names())

    def items(self) -> list[tuple[str, T]]:
        """(name, entry) pairs in registration order (lazy entries are imported)."""
        return [(name, self.get(name)) for name in self.names()]
