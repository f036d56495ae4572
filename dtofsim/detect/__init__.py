"""Finding the wrong dToF points against a monocular depth prior (DEPTHOR++ §III-C; docs/DETECTOR.md).

`method` (`detect_anomalies`, thresholds) · `robust` (`method="robust"`, the pipelines'
default) · `terms` (global rank and region similarity terms
without N×N memory) · `kernel` (the fused numba kernel of the region term) · `shards` (running the
detector over shard folders and storing `zone_anomaly`).
"""

from .method import (
    DEFAULT_METHOD,
    METHODS,
    DetectionResult,
    detect_anomalies,
    gated_threshold,
    otsu_threshold,
    spearman_rank,
    topk_threshold,
)

__all__ = [
    "DEFAULT_METHOD",
    "METHODS",
    "DetectionResult",
    "detect_anomalies",
    "gated_threshold",
    "otsu_threshold",
    "spearman_rank",
    "topk_threshold",
]
