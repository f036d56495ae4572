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
from .sim.simulate import PRESETS, simulate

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
