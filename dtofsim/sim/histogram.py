"""Per-zone time histograms: returns → bins, pulse, crosstalk, ambient, Poisson counting.

The photon model follows single_spad_depth (ECCV 2020) / Lindell et al. (SIGGRAPH 2018): each
return of reflectance ρ at radial distance r and incidence cosθ contributes ρ·cosθ/r² (relative to
a ρ = 1 plane facing the sensor at 1 m, which gives `photons.signal_at_1m`), convolved with a
Gaussian pulse; ambient and dark counts are flat; counting is Poisson. All zones are processed
at once as a (Z, B) array.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
from scipy.ndimage import gaussian_filter1d

if TYPE_CHECKING:
    from ..profile import SensorProfile


__all__ = ["ambient_per_bin", "clean_histogram", "poisson_counts", "splat_returns"]


def splat_returns(zone: np.ndarray, range_m: np.ndarray, energy: np.ndarray, n_zones: int,
                  bins: int, bin_m: float) -> np.ndarray:
    """Accumulate returns into (Z, B) bins with linear interpolation between bin centres.

    Bin b covers [b, b+1)·bin_m, centre (b + ½)·bin_m; splitting a return between the two nearest
    centres keeps its centroid exact, so peak refinement can recover sub-bin ranges. Returns past
    the last bin are beyond the maximum reception time and never counted.
    """
    x = np.nan_to_num(range_m / bin_m - 0.5, nan=-2.0, posinf=-2.0, neginf=-2.0)  # no GT: outside the bins
    b0 = np.floor(x)
    frac = x - b0
    b0 = b0.astype(np.int64)
    out = np.zeros(n_zones * bins, np.float64)
    for b, wgt in ((b0, 1.0 - frac), (b0 + 1, frac)):
        ok = (b >= 0) & (b < bins)
        out += np.bincount(zone[ok] * bins + b[ok], weights=(energy * wgt)[ok], minlength=n_zones * bins)
    return out.reshape(n_zones, bins)


def clean_histogram(returns: np.ndarray, profile: SensorProfile) -> np.ndarray:
    """Expected signal counts per bin: scale to the photon budget, pulse-convolve, add crosstalk."""
    hist_spec = profile.histogram
    sig = (returns * profile.photons.signal_at_1m).astype(np.float32)
    sigma_bins = hist_spec.pulse_sigma_m / hist_spec.bin_m
    sig = gaussian_filter1d(sig, sigma_bins, axis=-1, mode="constant", truncate=4.0)
    if hist_spec.crosstalk > 0:
        grid = sig.reshape(profile.rows, profile.cols, -1)
        leak = np.zeros_like(grid)
        leak[1:] += grid[:-1]
        leak[:-1] += grid[1:]
        leak[:, 1:] += grid[:, :-1]
        leak[:, :-1] += grid[:, 1:]
        grid = grid * (1.0 - hist_spec.crosstalk) + leak * (hist_spec.crosstalk / 4.0)
        sig = grid.reshape(sig.shape)
    return sig


def ambient_per_bin(mean_reflectance: np.ndarray, profile: SensorProfile, scale: float = 1.0) -> np.ndarray:
    """(Z,) ambient + dark counts per bin; ambient scales with the zone's mean reflectance
    (the profile's value is for reflectance 0.5) and with the sequence's ambient multiplier
    `scale` (dark counts do not)."""
    p = profile.photons
    ambient = p.ambient_per_bin if scale == 1.0 else p.ambient_per_bin * scale
    return ambient * (np.asarray(mean_reflectance) / 0.5) + p.dark_per_bin


def poisson_counts(signal: np.ndarray, ambient: np.ndarray, rng: np.random.Generator,
                   gaussian_above: float = np.inf) -> np.ndarray:
    """Poisson photon counts for a (Z, B) expected-signal histogram plus a flat (Z,) ambient.

    Exact and fast. With a dense ambient (≥ 2 counts per bin) one Poisson draw per bin is the
    cheapest. With a sparse one, Poisson(a + s) = Poisson(a) + Poisson(s): the signal draws only
    its non-zero bins, and the flat ambient is N_z ~ Poisson(a·B) counts per zone scattered
    uniformly over the bins (Poisson splitting), which costs O(counts) instead of O(Z·B). Bins
    whose mean exceeds `gaussian_above` use a moment-matched normal (off by default).
    """
    z, b = signal.shape
    amb = np.asarray(ambient, np.float64)
    if amb.mean() >= 2.0:  # dense: one draw per bin is cheapest
        lam = signal + amb[:, None]
        big = lam > gaussian_above
        if not big.any():
            return rng.poisson(lam).astype(np.float32)
        counts = np.empty((z, b), np.float32)
        counts[~big] = rng.poisson(lam[~big])
        counts[big] = np.maximum(0.0, np.rint(lam[big] + np.sqrt(lam[big]) * rng.standard_normal(int(big.sum()))))
        return counts
    counts = np.zeros((z, b), np.float32)
    nz = signal > 0
    s = signal[nz]
    big = s > gaussian_above
    draw = np.empty_like(s)
    draw[~big] = rng.poisson(s[~big])
    draw[big] = np.maximum(0.0, np.rint(s[big] + np.sqrt(s[big]) * rng.standard_normal(int(big.sum()))))
    counts[nz] = draw
    n = rng.poisson(amb * b)
    zone = np.repeat(np.arange(z), n)
    where = rng.integers(0, b, size=zone.size)
    counts += np.bincount(zone * b + where, minlength=z * b).reshape(z, b).astype(np.float32)
    return counts
