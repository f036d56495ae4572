"""The robust σ every fit statistic uses (a leaf: the readers, the scene and the fits import it)."""

from __future__ import annotations

import numpy as np

__all__ = ["MAD_TO_SIGMA", "robust_sigma"]

MAD_TO_SIGMA = 1.4826
"""σ of a normal distribution per median absolute deviation."""


def robust_sigma(x: np.ndarray) -> float:
    """1.4826·MAD: the σ of the bulk, insensitive to the few outliers a sensor log always has."""
    x = np.asarray(x, np.float64)
    x = x[np.isfinite(x)]
    if x.size < 2:
        return float("nan")
    return float(MAD_TO_SIGMA * np.median(np.abs(x - np.median(x))))
