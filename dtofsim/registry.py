"""One name → object registry for everything dtofsim lets users pick by name.

Realism components (`dtofsim.sim.components`), public-simulation baselines
(`dtofsim.sim.baselines`) and dataset adapters (`dtofsim.datasets`) each keep one `Registry`:
modules register their entry with a decorator, and a lookup of an unknown name fails with the
known names. A registry may name the package whose modules register into it; they are imported on
first lookup, so importing the registry itself stays cheap.
"""

from __future__ import annotations

import importlib
import pkgutil
from collections.abc import Callable, Iterator
from typing import Generic, TypeVar

__all__ = ["Registry"]

T = TypeVar("T")


class Registry(Generic[T]):
    """Entries in registration order (which is the order `names()` lists them in)."""

    def __init__(self, kind: str, package: str | None = None) -> None:
        self.kind = kind
        self._package = package
        self._entries: dict[str, T] = {}
        self._loaded = package is None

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

    def _load(self) -> None:
        if not self._loaded:
            self._loaded = True
            pkg = importlib.import_module(self._package or "")
            for mod in pkgutil.iter_modules(pkg.__path__):
                importlib.import_module(f"{self._package}.{mod.name}")

    def get(self, name: str) -> T:
        """The entry `name`; an unknown name raises `ValueError` listing the known ones."""
        self._load()
        if name not in self._entries:
            known = ", ".join(self._entries) or "(none)"
            raise ValueError(f"unknown {self.kind} {name!r}; known: {known}")
        return self._entries[name]

    __getitem__ = get

    def names(self) -> tuple[str, ...]:
        """Registered names, in registration order."""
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
        self._load()
        return list(self._entries.items())
