"""Read histogram parameters off a real sensor log, to fill in a new sensor profile.

Used for the README's worked example (a 16×16-zone ams TMF8829 profile from a real JSON log of
ams-OSRAM's tmf8829_json_logfile_viewer; docs/PROFILES.md §3): the bin width follows from the
reported peak distance over the bin offset between the target peak and the optical-crosstalk peak
(which sits at zero distance); the pulse FWHM, ambient floor and peak height are read off the same histograms.
"""

from __future__ import annotations

import gzip
import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .profile import SPEED_OF_LIGHT_M_S

__all__ = ["HistogramStats", "tmf8829_histogram_stats"]


@dataclass(frozen=True)
class HistogramStats:
    """Figures read off a log: medians over confident zones (`zones` of them)."""

    bin_width_ps: float
    bin_m: float
    pulse_fwhm_bins: float
    ambient_per_bin: float
    peak_counts: float
    bins: int
    zones: int


def _refine(h: np.ndarray, b: np.ndarray, base: np.ndarray) -> np.ndarray:
    """Log-parabola vertex around bin b per row (same refinement as `dtofsim.sim.peaks`)."""
    rows = np.arange(h.shape[0])
    y = [np.log(np.maximum(h[rows, np.clip(b + o, 0, h.shape[1] - 1)] - base, 1.0)) for o in (-1, 0, 1)]
    den = y[0] - 2 * y[1] + y[2]
    with np.errstate(invalid="ignore", divide="ignore"):
        delta = np.where(den < 0, 0.5 * (y[0] - y[2]) / den, 0.0)
    return b + np.clip(delta, -0.5, 0.5)


def tmf8829_histogram_stats(path: str | Path, min_snr: float = 50.0, min_distance_mm: float = 600.0) -> HistogramStats:
    """Bin width, pulse width, ambient and peak height from an ams TMF8829 JSON log (.json[.gz])."""
    p = Path(path)
    opener = gzip.open if p.suffix == ".gz" else open
    try:
        with opener(p, "rt") as fh:
            log = json.load(fh)
        frames = log["Result_Set"]
    except (OSError, ValueError, KeyError) as exc:
        raise ValueError(f"{p}: not a TMF8829 JSON log ({exc})") from None
    hists, dist, snr = [], [], []
    for fr in frames:  # JSON records → arrays; all arithmetic below is vectorised
        for hrow, rrow in zip(fr["mp_histo"], fr["results"], strict=True):
            for hz, rz in zip(hrow, rrow, strict=True):
                pk = rz["peaks"]
                hists.append(hz["bin"])
                dist.append(pk[0]["distance"] if pk else np.nan)
                snr.append(pk[0]["snr"] if pk else 0.0)
    n_bins = min(len(h) for h in hists)
    h = np.array([x[:n_bins] for x in hists], np.float64)
    d = np.array(dist, np.float64)
    s = np.array(snr, np.float64)
    valid_bins = int(np.max(np.nonzero(h.mean(axis=0) > 0)[0]) + 1)  # trailing bins are zero padding
    h = h[:, :valid_bins]
    base = np.median(h, axis=1)
    keep = (s >= min_snr) & (d >= min_distance_mm)
    hk, bk, dk = h[keep], base[keep], d[keep]
    xt = _refine(hk, 1 + np.argmax(hk[:, 1:7], axis=1), bk)
    tg_bin = 8 + np.argmax(hk[:, 8:], axis=1)
    tg = _refine(hk, tg_bin, bk)
    mm_per_bin = float(np.median(dk / (tg - xt)))
    net = hk - bk[:, None]
    peak = net[np.arange(len(hk)), tg_bin]
    window = np.clip(tg_bin[:, None] + np.arange(-4, 5)[None, :], 0, hk.shape[1] - 1)
    fwhm = (np.take_along_axis(net, window, axis=1) > peak[:, None] / 2).sum(axis=1)
    bin_m = mm_per_bin / 1000.0
    return HistogramStats(
        bin_width_ps=2.0 * bin_m / SPEED_OF_LIGHT_M_S * 1e12, bin_m=bin_m,
        pulse_fwhm_bins=float(np.median(fwhm)), ambient_per_bin=float(np.median(base)),
        peak_counts=float(np.median(peak)), bins=valid_bins, zones=int(keep.sum()))
