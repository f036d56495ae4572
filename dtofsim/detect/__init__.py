"""Finding the wrong dToF points against a monocular depth prior (DEPTHOR++ §III-C; docs/DETECTOR.md).

`base` (the result record, rank statistics, the `DETECTORS` registry of methods) · `method`
(`detect_anomalies`, the paper's method and thresholds) · `robust` (`method="robust"`) · `span`
(`method="span"`, the pipelines' default) · `truth` (scoring against ground truth rather than
labels) · `terms` (global rank and region similarity terms without N×N memory) · `kernel` (the
fused numba kernel of the region term) · `shards` (running the detector over shard folders and
storing `zone_anomaly`).
"""

from typing import Any

from . import method
from .base import DETECTORS
from .method import *  # noqa: F403  (the public names are method.__all__)

__all__ = [*method.__all__, "DETECTORS", "METHODS"]  # noqa: F405  (METHODS: __getattr__ below)


def __getattr__(name: str) -> Any:
    if name == "METHODS":  # the registered detector methods' names ("depthor++", "robust", ...)
        return DETECTORS.names()
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
