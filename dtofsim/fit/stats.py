"""Per-range-bin statistics of a zone log against its reference: what `sensors fit` matches.

For each bin of reference range: the share of records the device reported valid, the robust σ
(1.4826·MAD) and the bias (median) of valid residuals, and apart from them the share of valid but
wrong returns (residual beyond `wrong_m` + `wrong_rel`·range: the floor, the wall behind, a
multipath echo). Those are anomalies, not noise (DEPTHOR++ §III-B): they would inflate σ if
mixed in, and they calibrate `ra` instead. Optionally per-zone offsets (calibration residuals).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from .logs import ZoneLog
from .robust import MAD_TO_SIGMA, robust_sigma

__all__ = ["MAD_TO_SIGMA", "BinStats", "bin_edges", "bin_stats", "robust_sigma", "zone_offsets"]

@dataclass(frozen=True)
class BinStats:
    """Statistics of one reference-range bin [lo_m, hi_m)."""

    lo_m: float
    hi_m: float
    range_m: float  # median reference range of the bin's records
    frames: int
    records: int
    valid_fraction: float
    wrong_fraction: float  # share of valid returns that are wrong (not noise)
    sigma_m: float  # robust σ of the valid, not-wrong residuals
    bias_m: float  # median of the valid, not-wrong residuals
    enough: bool  # frames ≥ min_frames and records ≥ min_records
    status10_fraction: float = float("nan")  # share of records with ST status 10 (NaN: no status codes)

    def as_dict(self) -> dict:
        return asdict(self)


def bin_edges(lo_m: float = 0.5, hi_m: float = 4.0, width_m: float = 0.5) -> np.ndarray:
    """Bin edges lo, lo + w, …, hi (the fidelity bins are 0.5 m from 0.5 to 4 m)."""
    return np.round(np.arange(lo_m, hi_m + width_m / 2, width_m), 6)


def wrong_mask(residual_m: np.ndarray, reference_m: np.ndarray, wrong_m: float, wrong_rel: float) -> np.ndarray:
    """Residuals too large to be noise: |e| > wrong_m + wrong_rel·reference."""
    with np.errstate(invalid="ignore"):
        return ~(np.abs(residual_m) <= wrong_m + wrong_rel * reference_m)


def bin_stats(log: ZoneLog, edges: np.ndarray, *, min_frames: int = 5, min_records: int = 20,
              wrong_m: float = 0.15, wrong_rel: float = 0.05) -> list[BinStats]:
    """`BinStats` for each bin of `edges` (vectorised over records; one pass per bin)."""
    res = log.range_m - log.reference_m
    bad = wrong_mask(res, log.reference_m, wrong_m, wrong_rel)
    which = np.digitize(log.reference_m, edges) - 1
    has_status = bool(np.any(log.status >= 0))
    out = []
    for b in range(len(edges) - 1):
        m = which == b
        n = int(m.sum())
        v = m & log.valid & np.isfinite(log.range_m)
        nv = int(v.sum())
        good = v & ~bad
        frames = int(np.unique(log.frame[m]).size)
        out.append(BinStats(
            lo_m=float(edges[b]), hi_m=float(edges[b + 1]),
            range_m=float(np.median(log.reference_m[m])) if n else float(0.5 * (edges[b] + edges[b + 1])),
            frames=frames, records=n,
            valid_fraction=nv / n if n else float("nan"),
            wrong_fraction=float((v & bad).sum()) / nv if nv else float("nan"),
            sigma_m=robust_sigma(res[good]) if good.sum() >= 3 else float("nan"),
            bias_m=float(np.median(res[good])) if good.any() else float("nan"),
            enough=frames >= min_frames and n >= min_records,
            status10_fraction=float((log.status[m] == 10).mean()) if n and has_status else float("nan")))
    return out


def zone_offsets(log: ZoneLog, bias_m: float = 0.0, gain: float = 0.0, min_records: int = 20,
                 wrong_m: float = 0.15, wrong_rel: float = 0.05) -> dict[int, float]:
    """Median residual per zone after removing the global bias + gain·range (zones with enough
    valid records): the device's per-zone calibration residuals."""
    res = log.range_m - log.reference_m - (bias_m + gain * log.reference_m)
    ok = log.valid & np.isfinite(res) & ~wrong_mask(log.range_m - log.reference_m, log.reference_m, wrong_m, wrong_rel)
    out = {}
    for z in np.unique(log.zone[ok]):
        r = res[ok & (log.zone == z)]
        if r.size >= min_records:
            out[int(z)] = float(np.median(r))
    return out
