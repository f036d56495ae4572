"""Public dToF simulations re-implemented as baselines for ablations (docs/BASELINES.md).

Each module registers one function `(frame, profile, rng, *, keep_histogram) -> Measurement`
under its preset name.
"""

from __future__ import annotations

from collections.abc import Callable

BASELINES: dict[str, Callable[..., object]] = {}
"""Preset name → simulation function."""


def register(name: str) -> Callable[[Callable[..., object]], Callable[..., object]]:
    def deco(fn: Callable[..., object]) -> Callable[..., object]:
        BASELINES[name] = fn
        return fn

    return deco


def _load_all() -> None:
    import importlib
    import pkgutil

    for mod in pkgutil.iter_modules(__path__):
        importlib.import_module(f"{__name__}.{mod.name}")


_load_all()
