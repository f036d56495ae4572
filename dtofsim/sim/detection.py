"""How often a zone reports a flat target: the simulator's detection test, predicted without sampling.

Datasheets state a sensor's range as "detected to D₀ on a card of reflectance ρ₀ in stated light,
in 90 % of the frames". To turn such figures into a profile (docs/PROFILES.md §2) and to check a
profile against them, this module predicts the share of frames in which a zone of a profile
reports a fronto-parallel Lambertian card, with the same physics as `simulate(..., "physical")`:

1. the card's expected histogram per zone from the simulator's own geometry, weighting, time
   offsets, pulse and crosstalk (`sample_zones`, `zone_returns`, `clean_histogram`), its ambient
   floor (`ambient_per_bin`: ambient·ρ/0.5 + dark) and what the SPADs record of both
   (`detected_mean`: dead time, pile-up; docs/PHYSICS.md §3–6);
2. the detection test of docs/PHYSICS.md §7 on Poisson counts of it, in a normal approximation:
   the matched-filtered bins near the peak and the floor estimate are Gaussian with the Poisson
   means and variances; the zone is detected when the largest filtered bin's net counts exceed
   `required_counts(T, A)` (and `min_signal`) at the estimated floor A;
3. the firmware (σ limit, two-frame rule: p², docs/PHYSICS.md §14) and the range window
   (a reported range beyond `range.max_m` is dropped), with the `[noise]` range errors.

`simulated_detection_rate` measures the same by simulating frames; tests/test_detection.py keeps
the two within a few percentage points across profiles, light levels and firmware rules.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from scipy.ndimage import correlate1d, gaussian_filter1d
from scipy.stats import norm

from ..frame import Frame, intrinsics_matrix
from .geometry import zone_rays
from .histogram import ambient_per_bin, clean_histogram, detected_mean
from .noise import active as noise_active
from .noise import random_sigma_m, zone_calibration
from .peaks import pulse_lag_m
from .physics import mean_reflectance, sample_zones, zone_returns

if TYPE_CHECKING:
    from ..profile import Histogram, SensorProfile

__all__ = ["DetectionPrediction", "facing_card_frame", "floor_window_bins", "inner_zones", "predict_detection",
           "required_counts", "sensor_alone", "simulated_detection_rate"]

_PEAK_BINS = 2
"""Filtered bins either side of the expected peak whose maximum the detection test sees."""


def floor_window_bins(histogram: Histogram) -> float:
    """W = 4σ_e, the floor window of the detection test in bins (docs/PHYSICS.md §7):
    σ_e = √2·max(σ_p/Δr, ½), the width of a pulse after the matched filter."""
    return 4.0 * math.sqrt(2.0) * max(histogram.pulse_sigma_m / histogram.bin_m, 0.5)


def required_counts(threshold_snr: float, floor_per_bin: float | np.ndarray, window_bins: float,
                    min_signal: float = 0.0) -> float | np.ndarray:
    """N_req: the net peak counts at which the detection test passes, docs/PHYSICS.md §7.

    The test is N/√(N + A·W) > T (and N > `min_signal`); solving N² = T²(N + A·W) for N gives
    N_req = (T² + √(T⁴ + 4T²·A·W)) / 2 for a floor of A counts per bin. Exact for the test; how
    often the *expected* counts clear it depends on their shot noise (`predict_detection`)."""
    t2 = float(threshold_snr) ** 2
    a = np.maximum(np.asarray(floor_per_bin, np.float64), 0.0)
    n = 0.5 * (t2 + np.sqrt(t2 * t2 + 4.0 * t2 * a * window_bins))
    out = np.maximum(n, float(min_signal))
    return float(out) if out.ndim == 0 else out


def inner_zones(profile: SensorProfile) -> np.ndarray:
    """Row-major indices of the zones at the grid's centre (2×2 for an even grid, the middle row or
    column for an odd one): the "inner" zones of ST's range tables, what §2.5 of PROFILES.md counts."""
    def mid(n: int) -> list[int]:
        return [n // 2 - 1, n // 2] if n % 2 == 0 else [n // 2]

    return np.array([r * profile.cols + c for r in mid(profile.rows) for c in mid(profile.cols)], np.int64)


def sensor_alone(profile: SensorProfile, ambient_per_bin: float | None) -> SensorProfile:
    """`profile` seen from the sensor alone (zero extrinsics: datasheet distances are from the
    sensor) with `photons.ambient_per_bin` replaced when given (the light of a datasheet figure)."""
    prof = dataclasses.replace(profile, extrinsics=dataclasses.replace(profile.extrinsics, translation_m=(0.0, 0.0, 0.0),
                                                                      rotation_deg=(0.0, 0.0, 0.0)))
    if ambient_per_bin is not None:
        prof = dataclasses.replace(prof, photons=dataclasses.replace(prof.photons, ambient_per_bin=float(ambient_per_bin)))
    return prof


def facing_card_frame(distance_m: float, reflectance: float, profile: SensorProfile, width: int = 96) -> Frame:
    """A Lambertian card of `reflectance` at perpendicular distance `distance_m`, facing a camera
    wide enough to see the whole sensor FoV (so no zone reads `outside FoV`)."""
    half = math.radians(min(max(profile.fov_deg) / 2.0 + 6.0, 84.0))
    f = (width / 2.0) / math.tan(half)
    k = intrinsics_matrix(f, f, (width - 1) / 2, (width - 1) / 2)
    normals = np.zeros((width, width, 3), np.float32)
    normals[..., 2] = -1.0
    grey = int(round(255 * min(max(reflectance, 0.0), 1.0)))
    return Frame(rgb=np.full((width, width, 3), grey, np.uint8), depth=np.full((width, width), distance_m, np.float32),
                 intrinsics=k, albedo=np.full((width, width), reflectance, np.float32), normals=normals,
                 source=f"card {distance_m:g} m ρ={reflectance:g}")


@dataclass(frozen=True)
class DetectionPrediction:
    """What `predict_detection` expects for one card: arrays over `zones` (row-major indices) and their mean.

    rate: share of frames the zones report the card (valid); detect: the single-frame detection
    test alone; expected_counts: the card's expected net counts N per zone; required: N_req at the
    zone's floor; floor_per_bin: that floor A (ambient·ρ/0.5 + dark); range_mean_m, range_sd_m:
    the reported radial range where detected (NaN where the card is never detected)."""

    distance_m: float
    reflectance: float
    zones: np.ndarray
    rate_per_zone: np.ndarray
    detect_per_zone: np.ndarray
    expected_counts: np.ndarray
    required: np.ndarray
    floor_per_bin: np.ndarray
    range_mean_m: np.ndarray
    range_sd_m: np.ndarray

    @property
    def rate(self) -> float:
        """Mean valid rate over `zones`."""
        return float(np.mean(self.rate_per_zone))


@dataclass(frozen=True)
class _Test:
    """The constants of the simulator's detection test for one profile (docs/PHYSICS.md §7)."""

    kernel: np.ndarray  # the matched filter's weights (gaussian_filter1d, truncate 3)
    gain: float  # net counts per filtered count above the floor: √(2π)·σ_e
    window: float  # W = 4σ_e bins
    half: int  # the floor estimate leaves out ±⌈W⌉ bins around the peak

    @classmethod
    def of(cls, hs: Histogram) -> _Test:
        sigma_f = max(hs.pulse_sigma_m / hs.bin_m, 0.5)
        radius = int(3.0 * sigma_f + 0.5)
        delta = np.zeros(2 * radius + 1)
        delta[radius] = 1.0
        kernel = gaussian_filter1d(delta, sigma_f, mode="constant", truncate=3.0)
        window = floor_window_bins(hs)
        return cls(kernel, math.sqrt(2.0 * math.pi) * window / 4.0, window, int(math.ceil(window)))

    def rows(self, idx: np.ndarray, bins: int) -> np.ndarray:
        """(len(idx), bins) weights of the filtered bins `idx` on the raw bins (edges repeat:
        mode "nearest"), so Cov(f_i, f_l) = Σ_m K[i,m]·K[l,m]·λ_m for Poisson counts λ."""
        radius = self.kernel.size // 2
        out = np.zeros((idx.size, bins))
        for r, i in enumerate(idx):
            np.add.at(out[r], np.clip(np.arange(i - radius, i + radius + 1), 0, bins - 1), self.kernel)
        return out


def _expected(profile: SensorProfile, distance_m: float, reflectance: float,
              zones: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(signal (Z', B) expected incident counts, floor (Z',) counts/bin, centroid range (Z',)) of
    `zones` for the card, through the simulator's own geometry, weighting, time offsets, pulse and
    crosstalk (what `physics.histogram_returns` does before counting)."""
    frame = facing_card_frame(distance_m, reflectance, profile)
    samples = sample_zones(frame, profile, zone_rays(profile), np.eye(3), np.zeros(3))
    expected = clean_histogram(zone_returns(samples, profile), profile).astype(np.float64)[zones]
    refl = mean_reflectance(samples)
    w = np.nan_to_num(samples.weight, nan=0.0)
    with np.errstate(invalid="ignore", divide="ignore"):
        centroid = (w * np.nan_to_num(samples.range_m, nan=0.0)).sum(axis=1) / w.sum(axis=1)
    return expected, np.asarray(ambient_per_bin(refl, profile), np.float64)[zones], centroid[zones]


def _max_exceeds(mean: np.ndarray, cov: np.ndarray, threshold: float, skew: float = 0.0) -> float:
    """P(max of a near-Gaussian vector > threshold), the maximum approximated as Gaussian by
    folding in one variable at a time (Clark 1961, "The greatest of a finite set of random
    variables"), with the Edgeworth correction for a skewness `skew` (Poisson counts are skewed
    right: the median lies below the mean)."""
    m, v, c = float(mean[0]), float(cov[0, 0]), cov[0].astype(np.float64)
    for i in range(1, mean.size):
        vi = float(cov[i, i])
        a2 = v + vi - 2.0 * float(c[i])
        if a2 <= 1e-12 * (v + vi):  # the same variable up to a shift: keep the larger
            if mean[i] > m:
                m, v, c = float(mean[i]), vi, cov[i].astype(np.float64)
            continue
        a = math.sqrt(a2)
        alpha = (m - float(mean[i])) / a
        p, q, phi = float(norm.cdf(alpha)), float(norm.cdf(-alpha)), float(norm.pdf(alpha))
        e1 = m * p + float(mean[i]) * q + a * phi
        e2 = (m * m + v) * p + (float(mean[i]) ** 2 + vi) * q + (m + float(mean[i])) * a * phi
        c = c * p + cov[i] * q
        m, v = e1, max(e2 - e1 * e1, 1e-18)
    z = (threshold - m) / math.sqrt(v)
    return float(np.clip(norm.sf(z) + skew / 6.0 * (z * z - 1.0) * norm.pdf(z), 0.0, 1.0))


def _refined_range_m(f: np.ndarray, floor: float, top: int, bin_m: float) -> float:
    """The bin coordinate (in metres) the peak refinement of docs/PHYSICS.md §7 reads off filtered
    bins `f`: the log-parabola vertex through the three bins around `top` (neighbours clipped at
    the ends); the reported range is this less the histogram's zero (`_zero_m`)."""
    b = f.size
    lm, l0, lp = (math.log(max(float(f[min(max(i, 0), b - 1)]) - floor, 1e-9)) for i in (top - 1, top, top + 1))
    den = lm - 2.0 * l0 + lp
    delta = 0.5 * (lm - lp) / den if den < 0 else 0.0
    return (top + min(max(delta, -0.5), 0.5) + 0.5) * bin_m


def _zero_m(hs: Histogram) -> float:
    """What the detector subtracts from the peak's bin coordinate to report a range: the time
    offset, a tabulated pulse's mean lag and the device's reference delay (`sim.peaks`)."""
    return hs.offset_m + pulse_lag_m(hs) + hs.reference_delay_m


def _sigma_counts(profile: SensorProfile, floor: float, extra_sigma_m: float, window: float) -> float:
    """Net counts below which the reported σ exceeds `firmware.max_sigma_m` (ST status 3):
    σ_p²(N + 2·A·W)/N² + extra² ≤ max², solved for N (∞ when even N → ∞ fails)."""
    fw = profile.firmware
    if not fw.enabled:
        return 0.0
    room = fw.max_sigma_m**2 - extra_sigma_m**2
    if room <= 0:
        return math.inf
    sp2 = profile.histogram.pulse_sigma_m**2
    return (sp2 + math.sqrt(sp2 * sp2 + 8.0 * room * sp2 * floor * window)) / (2.0 * room)


@dataclass(frozen=True)
class _Zone:
    """One zone's detection statistics for the card (Gaussian approximation of Poisson counts)."""

    net: float  # expected net counts read at the peak
    required: float  # N_req(T, Ā) with min_signal
    p_test: float  # P(the detection test passes)
    p_now: float  # P(it passes and the σ limit holds)
    p_in: float  # P(the reported range lies in [range.min_m, range.max_m])
    range_mean_m: float = math.nan  # expected reported radial range
    range_sd_m: float = math.nan  # its spread (shot noise through the refinement ⊕ [noise])


def _zone(lam: np.ndarray, centroid_m: float, zone: int, reflectance: float, prof: SensorProfile,
          test: _Test) -> _Zone:
    """Detection and range-window probabilities of one zone with expected recorded counts `lam` (B,)
    (after dead time and pile-up; counted as Poisson, a slight overestimate of the variance under
    pile-up, where each laser cycle records at most one photon)."""
    hs, ph, rl = prof.histogram, prof.photons, prof.range
    b = lam.size
    mean_f = correlate1d(lam, test.kernel, mode="nearest")
    top = int(np.argmax(mean_f))
    outside = np.ones(b, bool)
    outside[max(top - test.half, 0): top + test.half + 1] = False
    n_out = int(outside.sum())
    a_mean = float(lam[outside].sum()) / n_out if n_out else float(lam.mean())
    a_var = float(lam[outside].sum()) / n_out**2 if n_out else float(lam.sum()) / b**2
    net = (float(mean_f[top]) - a_mean) * test.gain
    n_req = float(required_counts(ph.threshold_snr, a_mean, test.window, ph.min_signal))
    extra = float(random_sigma_m(prof.noise, np.array([centroid_m]))[0]) if noise_active(prof) else 0.0
    n_sigma = _sigma_counts(prof, a_mean, extra, test.window)
    arrival = centroid_m + float(np.broadcast_to(hs.zone_offsets_m, (prof.rows * prof.cols,))[zone])
    if net <= 0 or arrival >= b * hs.bin_m or not math.isfinite(n_sigma):
        return _Zone(net, n_req, 0.0, 0.0, 0.0)
    t2 = ph.threshold_snr**2
    slope = t2 * test.window / math.sqrt(t2 * t2 + 4.0 * t2 * a_mean * test.window) if n_req > ph.min_signal else 0.0
    idx = np.arange(max(top - _PEAK_BINS, 0), min(top + _PEAK_BINS, b - 1) + 1)
    rows = test.rows(idx, b)
    cov_f = (rows * lam[None, :]) @ rows.T
    top_i = int(np.searchsorted(idx, top))
    skew_top = float((rows[top_i] ** 3 * lam).sum())  # third cumulant of the peak's filtered count

    def p_pass(n_thr: float, s: float) -> float:
        # gain·(f_i − A) > N_thr(A) ≈ N_thr(Ā) + s·(A − Ā), for the largest f_i near the peak;
        # the floor's bins lie outside the peak window, so f and A are independent.
        c = 1.0 + s / test.gain
        cov_y = cov_f + c * c * a_var
        return _max_exceeds(mean_f[idx] - c * a_mean, cov_y, (n_thr - s * a_mean) / test.gain,
                            skew=skew_top / float(cov_y[top_i, top_i]) ** 1.5)

    p_test = p_pass(n_req, slope)
    p_now = p_pass(n_sigma, 0.0) if n_sigma > n_req else p_test
    # The reported radial range: the refinement's vertex on the expected histogram, its spread by
    # the delta method through the three bins it reads, plus the [noise] range errors.
    j = np.searchsorted(idx, [top - 1, top, top + 1]).clip(0, idx.size - 1)  # clipped neighbours repeat
    f3 = mean_f[idx[j]]
    grad = np.zeros(3)
    for k in range(3):
        step = np.zeros(3)
        step[k] = 1e-3 * max(float(f3[k]) - a_mean, 1e-6)
        grad[k] = (_refined_range_m(f3 + step, a_mean, 1, hs.bin_m) - _refined_range_m(f3 - step, a_mean, 1, hs.bin_m)) / (2 * step[k])
    spread = float(grad @ cov_f[np.ix_(j, j)] @ grad) + a_var * float(grad.sum()) ** 2  # ∂r/∂A = −Σ ∂r/∂f
    shift = 0.0
    if noise_active(prof):
        n = prof.noise
        offset, zgain = zone_calibration(prof)
        rho = min(max(reflectance, 0.01), 1.0)
        shift = n.bias_m + (n.gain + zgain[zone]) * centroid_m + offset[zone] + n.walk_m * math.log2(0.5 / rho)
        spread += extra**2
    sd = math.sqrt(max(spread, 1e-18))

    def p_window(r_m: float) -> float:
        return float(norm.cdf((rl.max_m - r_m) / sd) - norm.cdf((rl.min_m - r_m) / sd))

    r_mean = _refined_range_m(mean_f, a_mean, top, hs.bin_m) - _zero_m(hs) + shift
    p_in = p_window(r_mean)
    if top >= b - 2:
        # At the histogram's end the refinement's neighbour is clipped: when the last bin is the
        # largest, the vertex reads b·Δr (δ = ½), beyond every range window short of the span.
        last = np.searchsorted(idx, [b - 2, b - 1])
        cv = cov_f[np.ix_(last, last)]
        p_last = float(norm.sf((mean_f[b - 2] - mean_f[b - 1]) / math.sqrt(max(cv[0, 0] + cv[1, 1] - 2 * cv[0, 1], 1e-18))))
        p_in = (1.0 - p_last) * p_in + p_last * p_window(b * hs.bin_m - _zero_m(hs) + shift)
    return _Zone(net, n_req, p_test, p_now, p_in, r_mean, sd)


def predict_detection(profile: SensorProfile, distance_m: float, reflectance: float, *,
                      ambient_per_bin: float | None = None, zones: np.ndarray | None = None) -> DetectionPrediction:
    """Predicted share of `physical` frames in which each zone reports a card of `reflectance`
    facing the sensor at perpendicular `distance_m` (module docstring); `ambient_per_bin`
    replaces the profile's (the light of a datasheet figure: 0 for the dark). `zones` (row-major
    indices) default to `inner_zones`; `rate` averages them."""
    if not (math.isfinite(distance_m) and distance_m > 0):
        raise ValueError(f"distance_m: expected a positive distance, got {distance_m!r}")
    if not 0.0 < reflectance <= 1.0:
        raise ValueError(f"reflectance: expected a value in (0, 1], got {reflectance!r}")
    prof = sensor_alone(profile, ambient_per_bin)
    zones = inner_zones(prof) if zones is None else np.asarray(zones, np.int64)
    sig, floor, centroid = _expected(prof, float(distance_m), float(reflectance), zones)
    lam = detected_mean(sig, floor, prof)  # what the SPADs record: dead time and pile-up
    test = _Test.of(prof.histogram)
    two_frames = prof.firmware.enabled and prof.firmware.consecutive
    per = [_zone(lam[i], float(centroid[i]), int(zones[i]), float(reflectance), prof, test)
           for i in range(zones.size)]
    rate = np.array([z.p_now * z.p_in * (z.p_test if two_frames else 1.0) for z in per])
    return DetectionPrediction(distance_m=float(distance_m), reflectance=float(reflectance), zones=zones,
                               rate_per_zone=rate, detect_per_zone=np.array([z.p_test for z in per]),
                               expected_counts=np.array([z.net for z in per]),
                               required=np.array([z.required for z in per]), floor_per_bin=floor,
                               range_mean_m=np.array([z.range_mean_m for z in per]),
                               range_sd_m=np.array([z.range_sd_m for z in per]))


def simulated_detection_rate(profile: SensorProfile, distance_m: float, reflectance: float, *, frames: int = 100,
                             ambient_per_bin: float | None = None, zones: np.ndarray | None = None,
                             seed: int = 0) -> float:
    """Share of `frames` simulated `physical` frames in which `zones` (default `inner_zones`)
    report the card, valid: the check of `predict_detection` by sampling (docs/PROFILES.md §2.5).
    The sensor stands still in the profile's nominal condition (`Conditions()`), as the
    prediction and a datasheet's figures assume: `[conditions]` spreads are not drawn."""
    from .conditions import Conditions
    from .simulate import simulate

    prof = sensor_alone(profile, ambient_per_bin)
    zones = inner_zones(prof) if zones is None else np.asarray(zones, np.int64)
    frame = facing_card_frame(float(distance_m), float(reflectance), prof)
    still = Conditions()  # a card measured by a sensor standing still, in the profile's nominal condition
    valid = [simulate(frame, prof, seed=seed, preset="physical", sample_id=i, keep_histogram=False,
                      conditions=still).valid.reshape(-1)[zones]
             for i in range(frames)]
    return float(np.mean(valid))
