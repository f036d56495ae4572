"""What every detector method shares: the result record, rank statistics, and the registry of
methods that `detect_anomalies(..., method=NAME)` dispatches to (docs/DETECTOR.md).

A method is a function `(depth, rel_depth, uv, sigma, params) -> DetectionResult` on validated
inputs (float64 (N,), (N,), (N, 2) with N ≥ 3, `sigma` (N,) or None; `params` the paper's
hyperparameters and backend options of `detect_anomalies`, which a method may ignore) in its own
module, registered in `DETECTORS` by name as "module:function": the names are known without
importing any method (the CLI's `--detect-method` choices), and a method's module loads when it
is first used.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..registry import Registry

__all__ = ["DETECTORS", "DetectionResult", "DetectorMethod", "average_ranks", "spearman_from_ranks", "spearman_rank"]


@dataclass(frozen=True, eq=False)
class DetectionResult:
    """Per-point scores and the decision of the detector (fields named as in the paper).

    Attributes:
        mask: (N,) bool, True = anomaly (A_i > threshold).
        score: (N,) float64 A = S + G.
        global_term: (N,) float64 G.  region_term: (N,) float64 S.
        spearman: γ (NaN where d or r is constant).
        threshold: t actually used (+inf where the gate says the data are clean).
        t_otsu, t_stat: the two candidate thresholds.  gate_weight: w = sigmoid(k(γ − u)).
        params: the hyperparameters used.
    """

    mask: np.ndarray
    score: np.ndarray
    global_term: np.ndarray
    region_term: np.ndarray
    spearman: float
    threshold: float
    t_otsu: float
    t_stat: float
    gate_weight: float
    params: dict = field(default_factory=dict, repr=False)

    @property
    def n_anomalies(self) -> int:
        return int(self.mask.sum())


def average_ranks(x: np.ndarray) -> np.ndarray:
    """1-based ranks with ties sharing their mean rank (scipy `rankdata(method="average")`):
    a value with `lo` smaller and `hi` smaller-or-equal values has rank (lo + hi + 1) / 2
    (compiled, `dtofsim.detect.ranks`)."""
    from .ranks import average_ranks as compiled

    return compiled(x)


def spearman_rank(x: np.ndarray, y: np.ndarray) -> float:
    """Spearman's γ: Pearson correlation of average-tie ranks (scipy.stats.spearmanr semantics)."""
    return spearman_from_ranks(average_ranks(np.asarray(x, np.float64)), average_ranks(np.asarray(y, np.float64)))


def spearman_from_ranks(rank_x: np.ndarray, rank_y: np.ndarray) -> float:
    """Spearman's γ from `average_ranks` of both samples (the paper's detector ranks once for its
    global term and γ)."""
    rx = rank_x - rank_x.mean()
    ry = rank_y - rank_y.mean()
    den = math.sqrt(float(rx @ rx) * float(ry @ ry))
    if den == 0.0:
        return math.nan
    return float(np.clip(float(rx @ ry) / den, -1.0, 1.0))


DetectorMethod = Callable[[np.ndarray, np.ndarray, np.ndarray, "np.ndarray | None", Mapping[str, Any]], DetectionResult]

DETECTORS: Registry[DetectorMethod] = Registry("detector method")
"""Method name → function: the paper's `depthor++` (§III-C), `robust` (docs/DETECTOR.md §6) and
`span` (§7, the pipelines' default)."""
DETECTORS.add_lazy("depthor++", "dtofsim.detect.method:detect_depthor")
DETECTORS.add_lazy("robust", "dtofsim.detect.robust:robust_method")
DETECTORS.add_lazy("span", "dtofsim.detect.span:span_method")
