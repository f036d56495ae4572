"""Per-zone time histograms: returns → bins, pulse, crosstalk, ambient, counting.

The photon model follows single_spad_depth (ECCV 2020) / Lindell et al. (SIGGRAPH 2018): each
return of reflectance ρ at radial distance r and incidence cosθ contributes ρ·cosθ/r² (relative to
a ρ = 1 plane facing the sensor at 1 m, which gives `photons.signal_at_1m`), convolved with the
pulse (a Gaussian, or a measured single-return histogram `histogram.pulse_shape`); ambient and
dark counts are flat; counting is Poisson, or, for sensors that record one photon per laser cycle,
first-photon pile-up after SPAD dead-time loss (docs/PHYSICS.md §5–6). All zones are processed at
once as a (Z, B) array; a tabulated pulse works on a finer grid of `oversample` sub-bins per bin.
"""

from __future__ import annotations

import math
from functools import lru_cache
from typing import TYPE_CHECKING

import numpy as np
from scipy.ndimage import correlate1d, gaussian_filter1d
from scipy.signal import oaconvolve

from .arrays import nan_to

if TYPE_CHECKING:
    from ..profile import Histogram, SensorProfile


__all__ = ["OVERSAMPLE", "ambient_per_bin", "clean_histogram", "describe_histogram", "detected_mean", "gaussian_rows",
           "oversample",
           "poisson_counts",
           "pulse_histogram", "pulse_kernel", "record_counts", "splat_returns", "to_fine_grid"]

OVERSAMPLE = 9
"""Sub-bins per bin with a tabulated pulse: its steep edges need sub-bin placement (a linear split
between bin centres would lower a half-bin-shifted TMF8820 peak by ≈17 %); odd, so every bin
centre is a sub-bin centre."""


def oversample(profile: SensorProfile) -> int:
    """Sub-bins per bin of the returns grid: 1 for a Gaussian pulse, `OVERSAMPLE` for a tabulated one."""
    return OVERSAMPLE if profile.histogram.pulse_shape else 1


def splat_returns(zone: np.ndarray, range_m: np.ndarray, energy: np.ndarray, n_zones: int,
                  bins: int, bin_m: float, offset_m: float | np.ndarray = 0.0, oversample: int = 1) -> np.ndarray:
    """Accumulate returns into (Z, B·oversample) bins with linear interpolation between bin centres.

    Bin b covers [b, b+1)·bin_m of time-of-flight distance from the histogram's start, centre
    (b + ½)·bin_m; a return at range r arrives `offset_m` later (the time offset; a scalar, or
    one value per zone, `Histogram.zone_offsets_m`). Splitting a
    return between the two nearest centres keeps its centroid exact, so peak refinement can
    recover sub-bin ranges. Returns past the last bin are beyond the maximum reception time and
    never counted. `oversample` > 1 splats onto sub-bins of bin_m/oversample (tabulated pulses).
    """
    bins = bins * oversample
    bin_m = bin_m / oversample
    if np.ndim(offset_m):
        offset_m = np.asarray(offset_m, np.float64)[zone]
    x = (range_m + offset_m) / bin_m - 0.5
    x = np.where(np.isfinite(x), x, -2.0)  # no GT: outside the bins
    b0 = np.floor(x)
    frac = x - b0
    b0 = b0.astype(np.int64)
    out = np.zeros(n_zones * bins, np.float64)
    for b, wgt in ((b0, 1.0 - frac), (b0 + 1, frac)):
        ok = (b >= 0) & (b < bins)
        out += np.bincount(zone[ok] * bins + b[ok], weights=(energy * wgt)[ok], minlength=n_zones * bins)
    return out.reshape(n_zones, bins)


_ONE = np.ones(1)
"""The identity kernel across rows (`gaussian_rows` filters along each row only)."""


@lru_cache(maxsize=64)
def _gaussian_weights(sigma: float, truncate: float) -> np.ndarray:
    """The kernel `gaussian_filter1d(·, sigma, truncate=truncate)` correlates with: its response
    to a unit impulse (each weight times 1, plus zeros: the same numbers, bit for bit)."""
    radius = int(truncate * float(sigma) + 0.5)
    impulse = np.zeros(2 * radius + 1)
    impulse[radius] = 1.0
    w = gaussian_filter1d(impulse, sigma, mode="constant", truncate=truncate)
    w.setflags(write=False)
    return w


def gaussian_rows(a: np.ndarray, sigma: float, mode: str, truncate: float) -> np.ndarray:
    """`scipy.ndimage.gaussian_filter1d(a, sigma, axis=-1, mode=mode, truncate=truncate)` of a
    (Z, B) histogram, `mode` "constant" (zeros outside) or "nearest" (edge bins repeated).

    The kernel is made once per (sigma, truncate). A float32 histogram is filtered by OpenCV's
    separable filter in float64 and rounded to float32, as ndimage does it (ndimage also sums in
    float64): the sums differ from ndimage's only in the last bits of a float64, below what a
    float32 keeps (no difference in 4.6 million random bins; tests/test_fastpath.py checks it), at
    half its cost on the simulator's short rows."""
    w = _gaussian_weights(float(sigma), float(truncate))
    if a.dtype == np.float32 and a.ndim == 2 and a.size:
        import cv2

        border = cv2.BORDER_CONSTANT if mode == "constant" else cv2.BORDER_REPLICATE if mode == "nearest" else None
        if border is not None:
            out = cv2.sepFilter2D(a.astype(np.float64), -1, w, _ONE, borderType=border)
            return out.astype(np.float32).reshape(a.shape)
    return correlate1d(a, w, axis=-1, mode=mode)


def to_fine_grid(returns: np.ndarray, profile: SensorProfile) -> np.ndarray:
    """(Z, B) returns binned at the sensor's bins from zero distance (a rendered transient) → the
    returns grid of `profile`: spread evenly over each bin's sub-bins and moved by the time offset."""
    u = oversample(profile)
    hs = profile.histogram
    out = np.repeat(np.asarray(returns, np.float64), u, axis=1) / u if u > 1 else np.asarray(returns, np.float64)
    if hs.time_offset_ps or hs.zone_time_offset_ps:
        from .noise import shift_returns

        out = shift_returns(out, np.broadcast_to(hs.zone_offsets_m, (out.shape[0],)), hs.bin_m / u)
    return out


@lru_cache(maxsize=16)
def pulse_kernel(hs: Histogram, u: int) -> tuple[np.ndarray, int]:
    """The tabulated pulse as a kernel on sub-bins of 1/u bin: (K, j0), K[i] the counts a bin
    records from a unit return arriving (i + j0)/u bins before the bin's centre; ΣK/u = 1.

    The table's time zero is its maximum (log-parabola vertex through the three samples around
    it), so a return's peak lies at its time of flight, as with the Gaussian pulse."""
    shape = np.clip(np.asarray(hs.pulse_shape, np.float64), 0.0, None)
    step = (hs.pulse_shape_step_ps or hs.bin_width_ps) / hs.bin_width_ps  # bins per sample
    i = int(np.argmax(shape))
    peak = float(i)
    if 0 < i < shape.size - 1 and min(shape[i - 1], shape[i + 1]) > 0:
        lm, l0, lp = np.log(shape[i - 1 : i + 2])
        den = lm - 2.0 * l0 + lp
        if den < 0:
            peak = i + float(np.clip(0.5 * (lm - lp) / den, -0.5, 0.5))
    tau = (np.arange(shape.size) - peak) * step  # bins after the return's arrival
    j0 = int(math.floor(tau[0] * u))
    j1 = int(math.ceil(tau[-1] * u))
    k = np.interp(np.arange(j0, j1 + 1) / u, tau, shape, left=0.0, right=0.0)
    k = k / (k.sum() / u)
    k.setflags(write=False)
    return k, j0


def _tabulated(sig: np.ndarray, hs: Histogram, u: int) -> np.ndarray:
    """(Z, B·u) sub-bin returns ⊛ the tabulated pulse, read at each bin's centre → (Z, B)."""
    k, j0 = pulse_kernel(hs, u)
    full = oaconvolve(sig.astype(np.float64), k[None, :], mode="full", axes=1)
    start = (u - 1) // 2 - j0  # full[n] = Σ sig[m]·K((n − m + j0)/u); bin b's centre is sub-bin b·u + (u−1)/2
    need = start + (hs.bins - 1) * u + 1
    if full.shape[1] < need:
        full = np.pad(full, ((0, 0), (0, need - full.shape[1])))
    return np.maximum(full[:, start:need:u], 0.0).astype(np.float32)


def clean_histogram(returns: np.ndarray, profile: SensorProfile) -> np.ndarray:
    """Expected signal counts per bin: scale to the photon budget, pulse-convolve, add crosstalk.

    `returns` is on the profile's returns grid (`oversample` sub-bins per bin); the result has
    the sensor's bins."""
    hist_spec = profile.histogram
    sig = (returns * profile.photons.signal_at_1m).astype(np.float32)
    if hist_spec.pulse_shape:
        sig = _tabulated(sig, hist_spec, oversample(profile))
    else:
        sigma_bins = hist_spec.pulse_sigma_m / hist_spec.bin_m
        sig = gaussian_rows(sig, sigma_bins, "constant", 4.0)
    if hist_spec.crosstalk > 0:
        # (…, rows, cols, B): several frames' zones stacked row after row are leaked frame by frame
        grid = sig.reshape(-1, profile.rows, profile.cols, sig.shape[-1])
        leak = np.zeros_like(grid)
        leak[:, 1:] += grid[:, :-1]
        leak[:, :-1] += grid[:, 1:]
        leak[:, :, 1:] += grid[:, :, :-1]
        leak[:, :, :-1] += grid[:, :, 1:]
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


def detected_mean(signal: np.ndarray, ambient: np.ndarray, profile: SensorProfile) -> np.ndarray:
    """(Z, B) expected recorded counts from incident `signal` (Z, B) and flat `ambient` (Z,), after
    SPAD dead time and first-photon pile-up (docs/PHYSICS.md §6).

    Dead time (paralyzable): a zone whose expected incident counts per frame are N keeps a share
    exp(−N/`dead_time_counts`) of its light. Pile-up: over C = `pileup_cycles` laser cycles each
    records at most its first photon, so bin b records C·exp(−Λ_<b)·(1 − exp(−λ_b)), λ_b the
    incident photons per cycle in bin b and Λ_<b those in earlier bins (Coates 1968)."""
    ph = profile.photons
    lam = np.asarray(signal, np.float64) + np.asarray(ambient, np.float64)[:, None]
    if ph.dead_time_counts > 0:
        lam = lam * np.exp(-lam.sum(axis=1, keepdims=True) / ph.dead_time_counts)
    if ph.pileup_cycles > 0:
        c = ph.pileup_cycles
        q = lam / c
        before = np.cumsum(q, axis=1) - q
        lam = c * np.exp(-before) * -np.expm1(-q)
    return lam


def record_counts(signal: np.ndarray, ambient: np.ndarray, profile: SensorProfile,
                  rng: np.random.Generator) -> np.ndarray:
    """(Z, B) recorded photon counts: Poisson (`poisson_counts`) for an ideal counter; with
    pile-up, a multinomial over the C laser cycles (a cycle records in one bin or none, exactly);
    with dead time only, Poisson of the reduced mean."""
    ph = profile.photons
    if not (ph.pileup_cycles > 0 or ph.dead_time_counts > 0):
        return poisson_counts(signal, ambient, rng, ph.gaussian_above)
    mean = detected_mean(signal, ambient, profile)
    if not ph.pileup_cycles > 0:
        return rng.poisson(mean).astype(np.float32)
    c = int(round(ph.pileup_cycles))
    p = np.clip(mean / ph.pileup_cycles, 0.0, 1.0)
    p_none = np.clip(1.0 - p.sum(axis=1, keepdims=True), 0.0, 1.0)
    pvals = np.concatenate([p, p_none], axis=1)
    pvals /= pvals.sum(axis=1, keepdims=True)
    return rng.multinomial(c, pvals)[:, :-1].astype(np.float32)


def pulse_histogram(position_m: np.ndarray, signal: np.ndarray, hs: Histogram) -> np.ndarray:
    """(Z, B) expected counts of one return per zone: `signal` (Z,) net counts arriving at
    `position_m` (Z,) of time-of-flight distance from the histogram's start, through the pulse."""
    b = hs.bins
    centres = (np.arange(b) + 0.5) * hs.bin_m
    r = nan_to(np.asarray(position_m, np.float64), -1e9)[:, None]
    sig = np.maximum(nan_to(np.asarray(signal, np.float64), 0.0), 0.0)[:, None]
    if hs.pulse_shape:
        u = OVERSAMPLE
        k, j0 = pulse_kernel(hs, u)
        tau = (centres[None, :] - r) / hs.bin_m  # bins from the return's arrival to each bin's centre
        return sig * np.interp(tau, (np.arange(k.size) + j0) / u, k, left=0.0, right=0.0)
    sd = max(hs.pulse_sigma_m, 0.5 * hs.bin_m)
    pulse = np.exp(-0.5 * ((centres[None, :] - r) / sd) ** 2) * (hs.bin_m / (math.sqrt(2 * math.pi) * sd))
    return sig * pulse


def describe_histogram(profile: SensorProfile) -> str:
    """Readable text of the histogram-sensor terms in use (for `describe()`, shard provenance);
    empty when none is (a Gaussian pulse from zero, ideal counting, the edge-gain rule)."""
    hs, ph, zs = profile.histogram, profile.photons, profile.zones
    parts = []
    if hs.pulse_shape:
        parts.append(f"pulse_shape={len(hs.pulse_shape)} samples/{hs.pulse_shape_step_ps or hs.bin_width_ps:g} ps")
    if hs.time_offset_ps:
        parts.append(f"time_offset_ps={hs.time_offset_ps:g}")
    if hs.zone_time_offset_ps:
        parts.append("zone_time_offset_ps=[" + ", ".join(f"{v:g}" for v in hs.zone_time_offset_ps) + "]")
    if hs.reference_delay_ps:
        parts.append(f"reference_delay_ps={hs.reference_delay_ps:g}")
    if zs.zone_gain:
        parts.append("zone_gain=[" + ", ".join(f"{v:g}" for v in zs.zone_gain) + "]")
    if ph.pileup_cycles:
        parts.append(f"pileup_cycles={ph.pileup_cycles:g}")
    if ph.dead_time_counts:
        parts.append(f"dead_time_counts={ph.dead_time_counts:g}")
    return f"histogram({', '.join(parts)})" if parts else ""
