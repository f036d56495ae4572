"""Realism components of DEPTHOR++ §III-B, one per module, registered by name."""

from . import ce, od, ra, sr  # noqa: F401  (registration side effect)
from .base import COMPONENTS, Component, build_component, register

__all__ = ["COMPONENTS", "Component", "build_component", "register"]
