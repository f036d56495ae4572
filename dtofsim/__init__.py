"""dtofsim: simulate lightweight direct time-of-flight sensors for RGB-guided depth completion.

The data model is a `Frame` (RGB + planar depth + intrinsics) and a `SensorProfile` (one TOML
per sensor); `simulate` turns them into a `Measurement` (one return per zone, each labelled).
"""

from __future__ import annotations

from importlib.metadata import PackageNotFoundError, version

from .frame import Frame, intrinsics_matrix
from .labels import LABELS
from .materials import MATERIALS
from .measurement import Measurement
from .profile import SensorProfile, list_profiles, load_profile

_LAZY = {"PRESETS": "sim.simulate", "simulate": "sim.simulate"}


def __getattr__(name: str):  # PEP 562: the simulator (scipy.signal, 2-3 s to import) loads on first use
    if name in _LAZY:
        import importlib

        value = getattr(importlib.import_module(f".{_LAZY[name]}", __name__), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


try:
    __version__ = version("dtofsim")
except PackageNotFoundError:  # running from a source tree that is not installed
    __version__ = "0.0.0+local"

__all__ = [
    "LABELS",
    "MATERIALS",
    "PRESETS",
    "Frame",
    "Measurement",
    "SensorProfile",
    "__version__",
    "intrinsics_matrix",
    "list_profiles",
    "load_profile",
    "simulate",
]
