"""dtofsim: simulate lightweight direct time-of-flight sensors for RGB-guided depth completion.

The data model is a `Frame` (RGB + planar depth + intrinsics) and a `SensorProfile` (one TOML
per sensor); `simulate` turns them into a `Measurement` (one return per zone, each labelled).
"""

from __future__ import annotations

from importlib.metadata import PackageNotFoundError, version
from typing import TYPE_CHECKING, Any

from .frame import Frame, intrinsics_matrix
from .labels import LABELS
from .materials import MATERIALS
from .measurement import Measurement
from .profile import SensorProfile, list_profiles, load_profile

if TYPE_CHECKING:  # imported lazily below
    from .sim.simulate import PRESETS, simulate

def __getattr__(name: str) -> Any:
    """PEP 562: `simulate` and `PRESETS` load on first use; the simulator imports scipy.signal
    (2-3 s), which commands that only read shards (`preview`, `shards info`) do not need."""
    if name in ("PRESETS", "simulate"):
        from .sim.simulate import PRESETS as presets
        from .sim.simulate import simulate as simulate_fn

        globals().update(PRESETS=presets, simulate=simulate_fn)
        return globals()[name]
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
