"""The robust σ every fit statistic uses (a leaf: the readers, the scene and the fits import it)."""

from __future__ import annotations

import numpy as np

__all__ = ["MAD_TO_SIGMA", "less_group_median", "robust_sigma"]

MAD_TO_SIGMA = 1.4826
"""σ of a normal distribution per median absolute deviation."""


def robust_sigma(x: np.ndarray) -> float:
    """1.4826·MAD: the σ of the bulk, insensitive to the few outliers a sensor log always has."""
    x = np.asarray(x, np.float64)
    x = x[np.isfinite(x)]
    if x.size < 2:
        return float("nan")
    return float(MAD_TO_SIGMA * np.median(np.abs(x - np.median(x))))


def less_group_median(values: np.ndarray, groups: np.ndarray) -> np.ndarray:
    """`values` less the median of their group (`groups`: any integer labels): what varies within
    a group, e.g. frame means less their capture's range bin, so a bias that differs between
    captures or moves with range is not taken for spread."""
    values = np.asarray(values, np.float64)
    _, inv = np.unique(np.asarray(groups), return_inverse=True)
    order = np.argsort(inv, kind="stable")
    starts = np.r_[0, np.flatnonzero(np.diff(inv[order])) + 1]
    medians = np.array([np.median(part) for part in np.split(values[order], starts[1:])]) if values.size else np.zeros(0)
    return values - medians[inv]
