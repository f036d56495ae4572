"""Small elementwise helpers of the simulator's hot path (each called several times a frame)."""

from __future__ import annotations

import numpy as np

__all__ = ["nan_to"]


def nan_to(a: np.ndarray, value: float) -> np.ndarray:
    """`a` with NaN replaced by `value` (±inf kept): `np.nan_to_num(a, nan=value)` without its
    ±inf → ±max-float step, at a quarter of its cost on the simulator's small arrays."""
    return np.where(np.isnan(a), value, a)
