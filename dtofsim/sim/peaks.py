"""Peak detection on per-zone photon histograms, with sub-bin refinement.

What multizone dToF firmware does (VL53L5CX reports up to 4 targets with distance, sigma and
signal; TMF8829 logs peak distance, signal and SNR): estimate the ambient floor, matched-filter
the histogram with the pulse, take local maxima whose net counts clear an SNR threshold, refine
each by a Gaussian (log-parabola) fit through the three bins around it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache
from typing import TYPE_CHECKING

import numpy as np

from .histogram import gaussian_rows, pulse_histogram

if TYPE_CHECKING:
    from ..profile import Histogram, SensorProfile


__all__ = ["Peaks", "detect_peaks", "detect_strongest", "pulse_lag_m", "single_return_histogram"]


@dataclass(frozen=True)
class Peaks:
    """Up to K returns per zone, primary first (by the profile's `target_order`).

    range_m, signal, sigma_m: (Z, K), NaN where no return; ambient: (Z,) estimated floor per bin.
    """

    range_m: np.ndarray
    signal: np.ndarray
    sigma_m: np.ndarray
    ambient: np.ndarray
    snr: np.ndarray | None = None  # (Z, K) detection SNR of each return, NaN where none

    @property
    def found(self) -> np.ndarray:
        """(Z,) a primary return exists."""
        return np.isfinite(self.range_m[:, 0])


def _vertex(fm: np.ndarray, f0: np.ndarray, fp: np.ndarray, floor: np.ndarray) -> np.ndarray:
    """Sub-bin offset of a peak from the log-parabola through three filtered bins (less the floor)."""
    lfm, lf0, lfp = np.log(np.maximum(np.stack((fm, f0, fp)) - floor, 1e-9))  # one log over the three bins
    den = lfm - 2.0 * lf0 + lfp
    with np.errstate(invalid="ignore", divide="ignore"):
        delta = np.where(den < 0, 0.5 * (lfm - lfp) / den, 0.0)
    delta[np.isnan(delta)] = 0.0  # ±inf are clipped to ±0.5 below
    return np.minimum(np.maximum(delta, -0.5), 0.5)


@lru_cache(maxsize=16)
def pulse_lag_m(hs: Histogram) -> float:
    """Mean lag of the refined peak behind a return's time of flight for the profile's pulse, in
    radial metres: 0 for the symmetric Gaussian; for a tabulated pulse the matched filter and
    log-parabola read a skewed shape late, so this is measured on noiseless single returns at 16
    sub-bin phases (as a device calibrates its range against its reference peak)."""
    if not hs.pulse_shape:
        return 0.0
    b = hs.bins
    true_m = (b / 2 + np.arange(16) / 16.0) * hs.bin_m - hs.offset_m
    clean = pulse_histogram(true_m + hs.offset_m, np.full(16, 1e6), hs)
    sigma_b = hs.pulse_sigma_m / hs.bin_m
    filt = gaussian_rows(clean, max(sigma_b, 0.5), "nearest", 3.0)  # the matched filter of `_filtered`
    top = np.argmax(filt, axis=1)
    rows = np.arange(16)
    zero = np.zeros(16)
    delta = _vertex(filt[rows, np.maximum(top - 1, 0)], filt[rows, top], filt[rows, np.minimum(top + 1, b - 1)], zero)
    read = (top + delta + 0.5) * hs.bin_m - hs.offset_m
    return float(np.mean(read - true_m))


def single_return_histogram(range_m: np.ndarray, signal: np.ndarray, hs: Histogram) -> np.ndarray:
    """(Z, B) expected counts of one return per zone: `signal` (Z,) net counts where a return
    reported at `range_m` (Z,) lies in the histogram of `hs` (the profile's `[histogram]`): the
    inverse of the peak detector's range (time offset, reference delay, pulse lag), so a re-counted
    zone (PHYSICS.md §8) peaks where its reported range says."""
    r = np.asarray(range_m, np.float64) + hs.offset_m + hs.reference_delay_m + pulse_lag_m(hs)
    return pulse_histogram(r, signal, hs)


def _filtered(counts: np.ndarray, profile: SensorProfile) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, float, float]:
    """(counts as float32, matched-filtered counts, strongest bin, ambient floor, gain, window):
    the part of the detection every return needs."""
    hs = profile.histogram
    z, b = counts.shape
    sigma_b = hs.pulse_sigma_m / hs.bin_m
    counts = counts.astype(np.float32, copy=False)
    filt = gaussian_rows(counts, max(sigma_b, 0.5), "nearest", 3.0)
    # A Gaussian peak of N counts and width σ (pulse σ convolved with the matched filter σ)
    # has a filtered height N / (√(2π)·σ·√2); invert that to read net counts.
    eff_sigma = math.sqrt(2.0) * max(sigma_b, 0.5)
    gain = math.sqrt(2.0 * math.pi) * eff_sigma
    window = 4.0 * eff_sigma
    # Ambient floor: mean of the bins outside the strongest peak's window (firmware estimates
    # ambient from bins without return; a trimmed mean costs O(B), no sort). The window is read
    # from the counts padded with zeros on both sides, so no index needs clipping.
    half = int(math.ceil(window))
    top1 = np.argmax(filt, axis=1)
    width = b + 2 * half
    padded = np.zeros((z, width), np.float32)
    padded[:, half : half + b] = counts
    pick = (np.arange(z) * width + top1)[:, None] + np.arange(2 * half + 1)[None, :]
    inside = padded.reshape(-1)[pick].sum(axis=1, dtype=np.float64)
    total = counts.sum(axis=1, dtype=np.float64)
    n_out = b - (np.minimum(top1 + half, b - 1) - np.maximum(top1 - half, 0) + 1)
    floor = np.where(n_out > 0, (total - inside) / np.maximum(n_out, 1), total / b)
    return counts, filt, top1, floor, gain, window


def detect_strongest(counts: np.ndarray, profile: SensorProfile) -> tuple[np.ndarray, np.ndarray]:
    """((Z,) bool, (Z,) m): whether each zone has a return, and the range of its strongest bin.

    Exactly `detect_peaks(counts, profile).found` (the strongest candidate has the highest net
    counts and SNR, so a zone has a return iff it passes), at the cost of the first candidate
    only: what firmware.consecutive needs from the previous frame (PHYSICS.md §8)."""
    hs, ph = profile.histogram, profile.photons
    _, filt, top1, floor, gain, window = _filtered(counts, profile)
    floor32 = floor.astype(np.float32)
    net = (filt[np.arange(filt.shape[0]), top1] - floor32) * gain
    with np.errstate(invalid="ignore", divide="ignore"):
        snr = net / np.sqrt(np.maximum(net + floor32 * window, 1e-12))
    found = (snr > ph.threshold_snr) & (net > ph.min_signal)
    return found, (top1 + 0.5) * hs.bin_m - hs.offset_m - pulse_lag_m(hs) - hs.reference_delay_m


def detect_peaks(counts: np.ndarray, profile: SensorProfile) -> Peaks:
    """Detect up to `photons.max_targets` peaks in each row of a (Z, B) count histogram."""
    hs, ph = profile.histogram, profile.photons
    z, b = counts.shape
    k = ph.max_targets
    counts, filt, top1, floor, gain, window = _filtered(counts, profile)
    eff_sigma = window / 4.0
    flat = filt.reshape(-1)
    base = (np.arange(z) * b)[:, None]  # flat index of each zone's first bin
    floor32 = floor.astype(np.float32)[:, None]
    # Candidates: the strongest bin, then repeatedly the strongest bin at least one pulse width
    # away from those taken (non-maximum suppression by masking a small window: O(Z·K·window),
    # no full-histogram sort); each must be a local maximum clearing the SNR threshold.
    kk = min(k, b)
    sep = max(2.0, 2.355 * eff_sigma)
    sup = int(math.ceil(sep)) - 1
    if kk > 1:
        tops = [top1]
        # the filtered counts inside −inf margins of `sup` bins: a suppression window never needs clipping
        wide = b + 2 * sup
        work = np.full((z, wide), -np.inf, filt.dtype)
        work[:, sup : sup + b] = filt
        inner, work_flat = work[:, sup : sup + b], work.reshape(-1)
        window_at = (np.arange(z) * wide)[:, None] + np.arange(2 * sup + 1)[None, :]
        for _ in range(1, kk):
            work_flat[window_at + tops[-1][:, None]] = -np.inf
            tops.append(np.argmax(inner, axis=1))
        top = np.stack(tops, axis=1)
    else:
        top = top1[:, None]
    f_top = flat[base + top]
    fm = flat[base + np.maximum(top - 1, 0)]
    fp = flat[base + np.minimum(top + 1, b - 1)]
    net_top = (f_top - floor32) * gain
    with np.errstate(invalid="ignore", divide="ignore"):
        snr_top = net_top / np.sqrt(np.maximum(net_top + floor32 * window, 1e-12))
    ok = (snr_top > ph.threshold_snr) & (net_top > ph.min_signal)
    if kk > 1:  # the global maximum is a local one; later candidates must be checked
        f_left = np.where(top > 0, fm, -np.inf)
        f_right = np.where(top < b - 1, fp, -np.inf)
        ok &= (f_top > f_left) & (f_top >= f_right) & np.isfinite(f_top)
    # Gaussian fit through (b−1, b, b+1) of the filtered histogram: log-parabola vertex.
    fl = floor[:, None]
    delta = _vertex(fm, f_top, fp, fl)
    # The bin coordinate of the peak, less the time offset, (a tabulated, skewed pulse) the
    # detector's own mean lag on the clean pulse, which firmware calibrates out, and the delay of
    # the device's own zero (its reference peak) after zero-distance light.
    rng_m = (top + delta + 0.5) * hs.bin_m - hs.offset_m - pulse_lag_m(hs) - hs.reference_delay_m
    sig = (f_top - fl) * gain
    with np.errstate(invalid="ignore", divide="ignore"):
        # σ_r ≈ σ_pulse·√(N + 2·A·window)/N: shot-noise-limited timing of a Gaussian pulse.
        sigma = hs.pulse_sigma_m * np.sqrt(np.maximum(sig, 1e-9) + 2.0 * fl * window) / np.maximum(sig, 1e-9)
    rng_m = np.where(ok, rng_m, np.nan)
    sig = np.where(ok, sig, np.nan)
    sigma = np.where(ok, sigma, np.nan)
    snr = np.where(ok, snr_top, np.nan)
    if kk > 1:  # one candidate needs no ordering
        if ph.target_order == "strongest":
            order = np.argsort(~ok, axis=1, kind="stable")  # keep strength order, suppressed last
        else:
            order = np.argsort(np.where(ok, rng_m, np.inf), axis=1, kind="stable")
        pick = (np.arange(z) * kk)[:, None] + order
        rng_m, sig, sigma, snr = (a.reshape(-1)[pick] for a in (rng_m, sig, sigma, snr))
    if kk < k:
        pad = np.full((z, k - kk), np.nan)
        rng_m, sig, sigma, snr = (np.concatenate([a, pad], axis=1) for a in (rng_m, sig, sigma, snr))
    return Peaks(rng_m, sig, sigma, floor, snr)
