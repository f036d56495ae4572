"""Realism components of DEPTHOR++ §III-B, one file each (parameters + behaviour), registered
by name in `COMPONENTS`. The imports below fix the registry's order: the paper's od, sr, ce, ra."""

from . import od, sr, ce, ra  # noqa: F401, I001  (registration, in the paper's order)
from .base import COMPONENTS, Component, Stage, build_component, register

__all__ = ["COMPONENTS", "Component", "Stage", "build_component", "register"]
