"""Fit a profile's histogram physics to real per-zone histograms of a plane at known distances.

`dtofsim sensors fit --format tmf882x-json` (docs/PROFILES.md §4). Fit the physics, not the file:
every fitted value is a profile field that means the same on any other capture of the device, and
the forward model is the simulator's own (`dtofsim.sim.histogram`): expected histograms of planes
at the capture's distances, compared bin by bin with the real ones.

1. Time axis: the refined peak bin of the centre zone against the reference distance is a line;
   its slope is the bin width, its intercept the time offset of zero distance. The device's own
   zero is its reference histogram's peak: the delay between the two is `reference_delay_ps`.
2. Pile-up: a TMF882x zone records at most one photon per laser cycle, so a strong return hides
   the ambient behind it: the floor after the peak over the floor before it is exp(−Λ), Λ the
   return's photons per cycle, and the net counts are C·(1 − exp(−Λ)): C = `pileup_cycles`.
3. Pulse shape: the reference histogram (the device's own view of its laser pulse) or the shape
   sampled by the sweep itself (the plane steps in fractions of a bin, so peak-aligned, pile-up
   corrected centre-zone histograms sample the single-return response at sub-bin offsets); the
   one that fits the training records better is kept (`pulse="auto"`).
4. Photon budget, dead time, edge gain and time axis, jointly by least squares on the bins within
   ±`window` of each real peak of every zone and training record: `signal_at_1m` for planes of the
   stated reflectance (the capture's plane reflectance is not recorded: `target_reflectance` is
   an assumption, and the budget and ambient scale as 1/ρ with it), `dead_time_counts` (a zone's
   sensitivity falls as exp(−N/N_d) with its incident counts N: why the budget falls off slower
   than 1/d² and the centre zone saturates), `edge_gain`.
5. Ambient and dark counts from the floor before zero distance (far records for the ambient, the
   darkest zone-record for the dark counts); inter-zone crosstalk from near records where a zone
   is dark beside lit neighbours (an upper bound).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..profile import SPEED_OF_LIGHT_M_S, SensorProfile, profile_from_toml_text
from .logs import LogError
from .tmf882x import HistogramCapture

__all__ = ["PULSES", "HistogramFit", "expected_histograms", "fit_histograms", "histogram_scores", "plane_samples",
           "refined_peaks", "simulate_histograms"]

PULSES = ("auto", "reference", "sweep", "gaussian")
WINDOW = 10
"""Bins either side of a real peak that the fit and the goals compare (issue 23 §2)."""
PROVENANCE_END = "# (end of histogram-fit provenance)"


def _floor(h: np.ndarray) -> np.ndarray:
    """Floor per histogram (..., B): the median of the bins well before its strongest bin."""
    top = np.argmax(h, axis=-1)
    b = h.shape[-1]
    idx = np.arange(b)
    before = idx < np.maximum(top - 3, 1)[..., None]
    masked = np.where(before, h, np.nan)
    with np.errstate(all="ignore"):
        import warnings

        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            out = np.nanmedian(masked, axis=-1)
    return np.nan_to_num(out, nan=0.0)


def _tail_floor(h: np.ndarray, n: int = 20) -> np.ndarray:
    return np.median(h[..., -n:], axis=-1)


def refined_peaks(h: np.ndarray) -> np.ndarray:
    """Peak position (bin index, sub-bin by the log-parabola through the three bins around the
    strongest bin, floor removed) of each histogram (..., B)."""
    h = np.asarray(h, np.float64)
    flat = h.reshape(-1, h.shape[-1])
    fl = _floor(flat)
    top = np.argmax(flat, axis=1)
    rows = np.arange(flat.shape[0])
    b = flat.shape[1]
    y = [np.log(np.maximum(flat[rows, np.clip(top + o, 0, b - 1)] - fl, 1e-3)) for o in (-1, 0, 1)]
    den = y[0] - 2 * y[1] + y[2]
    with np.errstate(invalid="ignore", divide="ignore"):
        delta = np.where(den < 0, 0.5 * (y[0] - y[2]) / den, 0.0)
    return (top + np.clip(np.nan_to_num(delta), -0.5, 0.5)).reshape(h.shape[:-1])


def estimate_cycles(hists: np.ndarray, min_loss: float = 0.1) -> tuple[float, int]:
    """Laser cycles C of first-photon pile-up from the floors either side of strong returns:
    post/pre = exp(−Λ) and net = C·(1 − exp(−Λ)). Returns (C, zone-records used); (0, 0) when no
    record shows pile-up (an ideal counter)."""
    h = hists.reshape(-1, hists.shape[-1]).astype(np.float64)
    pre = _floor(h)
    post = _tail_floor(h)
    net = h.sum(axis=1) - pre * h.shape[1]
    with np.errstate(invalid="ignore", divide="ignore"):
        loss = 1.0 - post / pre
        c = net / loss
    use = (pre >= 20) & (loss > min_loss) & np.isfinite(c) & (c > 0)
    if use.sum() < 3:
        return 0.0, 0
    return float(np.median(c[use])), int(use.sum())


def unpile(h: np.ndarray, cycles: float) -> np.ndarray:
    """Incident counts per bin from recorded ones, inverting first-photon pile-up over `cycles`."""
    if cycles <= 0:
        return np.asarray(h, np.float64)
    h = np.asarray(h, np.float64)
    before = np.cumsum(h, axis=-1) - h
    live = np.maximum(cycles - before, 1.0)
    return -np.log(np.clip(1.0 - h / live, 1e-12, 1.0)) * cycles


def reference_pulse(reference: np.ndarray) -> np.ndarray:
    """The median reference histogram less its floor, trimmed where it falls below 10⁻⁴ of its peak."""
    ref = np.median(np.asarray(reference, np.float64), axis=0)
    p = np.clip(ref - _floor(ref), 0.0, None)
    keep = np.nonzero(p >= 1e-4 * p.max())[0]
    p = p[max(keep[0] - 1, 0): keep[-1] + 1]
    return p / p.max()


def sweep_pulse(hists: np.ndarray, positions: np.ndarray, cycles: float, step: float = 0.125,
                span: tuple[float, float] = (-4.0, 45.0)) -> np.ndarray:
    """Single-return response sampled by a sweep (equivalent-time sampling): each (B,) histogram
    of `hists` (N, B), pile-up corrected and floor removed, normalised to unit sum and placed at
    offsets b − `positions`; the median per `step`-bin cell over `span` bins. Peak = 1."""
    h = unpile(hists, cycles)
    h = np.clip(h - _floor(h)[:, None], 0.0, None)
    h = h / h.sum(axis=1, keepdims=True)
    u = np.arange(h.shape[1])[None, :] - np.asarray(positions, np.float64)[:, None]
    grid = np.arange(span[0], span[1] + step / 2, step)
    cell = np.round((u - span[0]) / step).astype(np.int64)
    ok = (cell >= 0) & (cell < grid.size)
    vals = [h[ok & (cell == k)] for k in range(grid.size)]
    med = np.array([np.median(v) if v.size else np.nan for v in vals])
    med = np.where(np.isfinite(med), med, 0.0)
    med = np.clip(med, 0.0, None)
    keep = np.nonzero(med >= 1e-4 * med.max())[0]
    med = med[max(keep[0] - 1, 0): keep[-1] + 1]
    return med / med.max()


def _fwhm_ps(shape: np.ndarray, step_ps: float) -> float:
    """Full width at half maximum of a tabulated shape (linear interpolation at the crossings)."""
    s = np.asarray(shape, np.float64)
    i = int(np.argmax(s))
    half = s[i] / 2
    lo = i
    while lo > 0 and s[lo - 1] > half:
        lo -= 1
    hi = i
    while hi < s.size - 1 and s[hi + 1] > half:
        hi += 1
    left = lo - 1 + (half - s[lo - 1]) / (s[lo] - s[lo - 1]) if lo > 0 else float(lo)
    right = hi + (s[hi] - half) / (s[hi] - s[hi + 1]) if hi < s.size - 1 else float(hi)
    return float((right - left) * step_ps)


# ------------------------------------------------------------------------------------------
# The forward model: the simulator's own histogram physics on planes
# ------------------------------------------------------------------------------------------


def _plane_normal(tilt_deg: tuple[float, float]) -> np.ndarray:
    """Unit normal (sensor frame, pointing back at the sensor) of a plane tilted by (about x, about y) degrees."""
    from ..sim.geometry import rotation_matrix

    return rotation_matrix((float(tilt_deg[0]), float(tilt_deg[1]), 0.0)) @ np.array([0.0, 0.0, -1.0])


def plane_samples(profile: SensorProfile, distances_m: np.ndarray, reflectance: float,
                  tilt_deg: tuple[float, float] = (0.0, 0.0)) -> Any:
    """The sub-ray returns (`ZoneSamples`, zone gain 1) of a Lambertian plane of `reflectance`
    whose perpendicular distance from the sensor is each of `distances_m` and whose normal is
    tilted by `tilt_deg` (about the sensor's x, y axes), intersected exactly with the profile's
    sub-rays (what `sample_zones` finds on a plane's depth map, without pixel quantisation):
    all N records stacked as N·Z zones."""
    from ..sim.geometry import zone_rays
    from ..sim.physics import ZoneSamples

    dirs = zone_rays(profile).samples  # (Z, S, 3) unit directions, sensor frame
    z, k, _ = dirs.shape
    n = _plane_normal(tilt_deg)
    dist = np.asarray(distances_m, np.float64)
    cos = np.abs(dirs @ n)  # (Z, S)
    r = dist[:, None, None] / np.maximum(cos, 1e-9)[None]  # n·X = −d on the plane, X = r·dir
    w = reflectance * cos[None] / r**2 / k
    refl = np.full(r.shape, float(reflectance))
    return ZoneSamples(r.reshape(-1, k), w.reshape(-1, k), refl.reshape(-1, k), None)


def tilted_plane_frame(distance_m: float, reflectance: float, profile: SensorProfile,
                       tilt_deg: tuple[float, float] = (0.0, 0.0), width: int = 96) -> Any:
    """A Lambertian plane filling the RGB camera whose perpendicular distance from the *sensor*
    (at the profile's extrinsics) is `distance_m`, tilted by `tilt_deg` about the sensor's x, y axes."""
    from ..frame import Frame, intrinsics_matrix
    from ..sim.geometry import rotation_matrix

    cam = profile.camera
    height = max(8, int(round(width * cam.height / cam.width)))
    fx = 0.5 * width / math.tan(math.radians(cam.hfov_deg) / 2)
    kmat = intrinsics_matrix(fx, fx, (width - 1) / 2, (height - 1) / 2)
    rot = rotation_matrix(profile.extrinsics.rotation_deg)
    origin = np.asarray(profile.extrinsics.translation_m, np.float64)
    normal = rot @ _plane_normal(tilt_deg)  # camera frame
    point = origin - float(distance_m) * normal
    u, v = np.meshgrid(np.arange(width), np.arange(height))
    rays = np.stack([(u - kmat[0, 2]) / fx, (v - kmat[1, 2]) / fx, np.ones_like(u, dtype=np.float64)], axis=-1)
    depth = (normal @ point) / (rays @ normal)  # planar depth: the ray's z is 1
    grey = int(round(255 * min(max(reflectance, 0.0), 1.0)))
    return Frame(rgb=np.full((height, width, 3), grey, np.uint8), depth=depth.astype(np.float32), intrinsics=kmat,
                 albedo=np.full((height, width), reflectance, np.float32),
                 normals=np.broadcast_to(normal.astype(np.float32), (height, width, 3)).copy(),
                 source=f"plane {distance_m:.4f} m tilt {tilt_deg[0]:.2f}°, {tilt_deg[1]:.2f}° ρ={reflectance:g}")


def expected_histograms(profile: SensorProfile, samples: Any) -> np.ndarray:
    """(N, Z, B) noise-free recorded counts of N stacked records of `samples` (`plane_samples`)
    through the profile's zone gains, time axis, pulse, crosstalk, ambient, dead time and
    pile-up: the mean `simulate` draws its counts from (no range noise)."""
    from ..sim.histogram import (
        ambient_per_bin,
        clean_histogram,
        detected_mean,
        oversample,
        splat_returns,
    )
    from ..sim.physics import zone_gain

    hs = profile.histogram
    nz, k = samples.range_m.shape
    z = profile.rows * profile.cols
    gain = np.tile(zone_gain(profile), nz // z)
    zone = np.repeat(np.arange(nz), k)
    w = (samples.weight * gain[:, None]).reshape(-1)
    offsets = np.tile(np.broadcast_to(hs.zone_offsets_m, (z,)), nz // z)
    returns = splat_returns(zone, samples.range_m.reshape(-1), w, nz, hs.bins, hs.bin_m, offsets, oversample(profile))
    refl = np.nanmean(samples.reflectance, axis=1)
    mean = detected_mean(clean_histogram(returns, profile), ambient_per_bin(refl, profile), profile)
    return mean.reshape(nz // z, z, hs.bins)


def simulate_histograms(profile: SensorProfile, distances_m: np.ndarray, reflectance: float, seed: int = 0,
                        tilt_deg: tuple[float, float] = (0.0, 0.0)) -> tuple[np.ndarray, np.ndarray]:
    """Full `physical` simulations (`dtofsim.simulate`) of planes at `distances_m` from the
    sensor, tilted by `tilt_deg`: ((N, Z, B) counts, (N, Z) reported ranges, NaN where none);
    record i uses sample_id i."""
    from ..sim.simulate import simulate

    hists, ranges = [], []
    for i, d in enumerate(np.asarray(distances_m, np.float64)):
        frame = tilted_plane_frame(float(d), reflectance, profile, tilt_deg)
        m = simulate(frame, profile, seed=seed, preset="physical", sample_id=i)
        assert m.histogram is not None
        hists.append(m.histogram.reshape(profile.rows * profile.cols, -1))
        ranges.append(np.where(m.valid, m.range, np.nan).reshape(-1))
    return np.stack(hists), np.stack(ranges)


def histogram_scores(real: np.ndarray, sim: np.ndarray, window: int = WINDOW) -> dict[str, np.ndarray]:
    """Per record and zone (N, Z): `peak_offset_bins` (simulated strongest bin − real), `corr`
    (Pearson correlation of the peak-normalised histograms over the bins within ±`window` of the
    real peak) and `height_ratio` (simulated / real strongest-bin counts)."""
    real = np.asarray(real, np.float64)
    sim = np.asarray(sim, np.float64)
    n, z, b = real.shape
    pk = np.argmax(real, axis=2)
    idx = np.clip(pk[..., None] + np.arange(-window, window + 1), 0, b - 1)
    rw = np.take_along_axis(real, idx, axis=2) / real.max(axis=2, keepdims=True)
    sw = np.take_along_axis(sim, idx, axis=2) / np.maximum(sim.max(axis=2, keepdims=True), 1e-12)
    rc = rw - rw.mean(axis=2, keepdims=True)
    sc = sw - sw.mean(axis=2, keepdims=True)
    with np.errstate(invalid="ignore", divide="ignore"):
        corr = (rc * sc).sum(axis=2) / np.sqrt((rc**2).sum(axis=2) * (sc**2).sum(axis=2))
    return {"peak_offset_bins": np.argmax(sim, axis=2) - pk, "corr": corr, "height_ratio": sim.max(axis=2) / real.max(axis=2)}


# ------------------------------------------------------------------------------------------
# The fit
# ------------------------------------------------------------------------------------------


@dataclass
class HistogramFit:
    """What `fit_histograms` found: the profile and TOML, the fitted values, and the diagnostics."""

    profile: SensorProfile
    toml_text: str
    fitted: dict[str, float]
    pulse: str
    pulse_loss: dict[str, float]
    source: str
    target_reflectance: float
    train_distances_m: np.ndarray
    tilt_deg: tuple[float, float] = (0.0, 0.0)
    notes: list[str] = field(default_factory=list)
    saturation: dict[str, float] = field(default_factory=dict)

    def as_dict(self) -> dict[str, Any]:
        """JSON-ready summary (the `--json` output)."""
        return {"source": self.source, "profile": self.profile.name, "target_reflectance": self.target_reflectance,
                "pulse": self.pulse, "pulse_loss": self.pulse_loss, "fitted": self.fitted,
                "train_distances_m": [float(d) for d in self.train_distances_m], "tilt_deg": list(self.tilt_deg),
                "saturation": self.saturation,
                "notes": self.notes}


def _strip_provenance(text: str) -> str:
    """The base profile's text without an earlier histogram-fit provenance block."""
    if PROVENANCE_END not in text:
        return text
    return text.split(PROVENANCE_END, 1)[1].lstrip("\n")


def _with(profile: SensorProfile, **fields: Any) -> SensorProfile:
    """`profile` with `section__field` values replaced (no TOML bookkeeping: fit-internal)."""
    out = profile
    by: dict[str, dict[str, Any]] = {}
    for key, value in fields.items():
        sec, name = key.split("__")
        by.setdefault(sec, {})[name] = value
    for sec, vals in by.items():
        out = dataclasses.replace(out, **{sec: dataclasses.replace(getattr(out, sec), **vals)})
    return out


def _bin_ps(bins_per_m: float) -> float:
    return 2.0 / (bins_per_m * SPEED_OF_LIGHT_M_S) * 1e12


def fit_histograms(capture: HistogramCapture, base: SensorProfile, *, target_reflectance: float = 0.45,
                   pulse: str = "auto", min_distance_m: float = 0.05, window: int = WINDOW,
                   max_nfev: int = 60) -> HistogramFit:
    """Fit `base`'s histogram physics to `capture` (every record is used: pass a subset to hold
    distances out). See the module docstring for the steps; `min_distance_m` excludes the records
    nearer than it from the time-axis and photon fits (the emitter–receiver parallax of the first
    few centimetres is not modelled)."""
    from scipy.optimize import least_squares

    if (capture.rows, capture.cols) != (base.rows, base.cols):
        raise LogError(f"{capture.source}: the capture has {capture.rows}×{capture.cols} zones, the base profile "
                       f"{base.name!r} {base.rows}×{base.cols}")
    if capture.bins != base.histogram.bins:
        raise LogError(f"{capture.source}: the capture has {capture.bins} bins per histogram, the base profile "
                       f"{base.name!r} {base.histogram.bins} (histogram.bins)")
    if pulse not in PULSES:
        raise ValueError(f"pulse: expected one of {', '.join(PULSES)}, got {pulse!r}")
    if not 0.0 < target_reflectance <= 1.0:
        raise ValueError(f"target_reflectance: expected a value in (0, 1], got {target_reflectance!r}")
    use = np.nonzero(capture.distance_m > min_distance_m)[0]
    if use.size < 4:
        raise LogError(f"{capture.source}: only {use.size} records beyond {min_distance_m:g} m; the fit needs at least 4")
    d = capture.distance_m[use]
    real = capture.hists[use].astype(np.float64)
    cz = capture.centre_zone
    notes: list[str] = []

    # 1. Time axis from the centre zone's peaks; the device's zero from the reference histogram.
    peaks = refined_peaks(real[:, cz])
    slope, icpt = np.polyfit(d, peaks, 1)
    ref_peak = float(refined_peaks(np.median(capture.reference, axis=0)[None, :])[0])
    # 2. Pile-up cycles from the floors either side of the returns.
    cycles, n_c = estimate_cycles(real)
    notes.append(f"pile-up: {n_c} zone-records show the floor behind the return lowered, by C = {cycles:.4g} cycles "
                 "(refined in the joint fit)" if n_c else "no pile-up seen: counting taken as ideal")
    # 3. Pulse candidates.
    bin0 = _bin_ps(slope)
    step_sweep = 0.125
    tables: dict[str, tuple[tuple[float, ...], float]] = {
        "reference": (tuple(np.round(reference_pulse(capture.reference), 6)), 0.0),
        "sweep": (tuple(np.round(sweep_pulse(real[:, cz], slope * d + icpt, cycles, step_sweep), 6)), step_sweep * bin0),
    }
    fwhm_sweep = _fwhm_ps(np.array(tables["sweep"][0]), step_sweep * bin0)
    candidates = [pulse] if pulse != "auto" else ["reference", "sweep", "gaussian"]

    # 5 (first). Ambient and dark counts from the floor before zero distance.
    floors = _floor(real.reshape(-1, real.shape[-1])).reshape(real.shape[:2])
    far = d >= np.quantile(d, 0.75)
    floor_far = float(np.median(floors[far]))
    all_floor = _floor(capture.hists.reshape(-1, capture.bins).astype(np.float64))
    dark = float(np.clip(np.min(all_floor), 0.0, None))
    # Inter-zone crosstalk is only seen where a zone is dark beside lit neighbours (near records,
    # where the emitter's parallax leaves zones unlit): their counts bound the leak. A bound below
    # 10⁻³ is written as no leak; a capture without such records keeps the base's value.
    bound = _crosstalk_bound(capture)
    if bound < 1e-3:
        xtalk = 0.0
        notes.append(f"inter-zone crosstalk: none seen (a zone dark beside lit neighbours bounds the leak to ≤ {bound:.1e})")
    else:
        xtalk = base.histogram.crosstalk
        notes.append(f"inter-zone crosstalk: not identifiable from this capture (no zone is dark beside lit neighbours); "
                     f"the base's {xtalk:g} is kept")

    zones = capture.rows * capture.cols
    others = [i for i in range(zones) if i != cz]
    pk = np.argmax(real, axis=2)
    win = np.clip(pk[..., None] + np.arange(-window, window + 1), 0, real.shape[2] - 1)
    real_w = np.take_along_axis(real, win, axis=2)
    scale = real.max(axis=2, keepdims=True)
    budget0 = float(np.median((real[:, cz].sum(axis=1) - floors[:, cz] * real.shape[2])[far] * d[far] ** 2)) / target_reflectance
    net_far = (real.sum(axis=2) - floors * real.shape[2])[far].mean(axis=0)
    gain0 = np.clip(net_far / net_far[cz], 0.05, 5.0)[others]
    flat = _with(base, zones__edge_gain=1.0, zones__zone_gain=(), histogram__reference_delay_ps=0.0)

    n_o = len(others)
    NG = 8  # global parameters, then per-zone gains and delays

    def model(theta: np.ndarray, name: str) -> SensorProfile:
        log_s, log_dead, log_a, c0 = theta[:4]
        gains = np.ones(zones)
        gains[others] = theta[NG:NG + n_o]
        c_fit = 10 ** theta[6] if cycles > 0 else 0.0
        a = slope * math.exp(log_a)
        bin_ps = _bin_ps(a)
        skew = np.zeros(zones)
        skew[others] = theta[NG + n_o:] * bin_ps
        shape, step_ps = tables.get(name, ((), 0.0))
        fwhm = fwhm_sweep * math.exp(theta[7]) if name == "gaussian" else _fwhm_ps(np.array(shape), step_ps or bin_ps)
        amb = max(floor_far - dark, 0.0) / (2.0 * target_reflectance)
        return _with(flat, zones__zone_gain=tuple(float(g) for g in gains),
                     histogram__bin_width_ps=bin_ps, histogram__time_offset_ps=max((c0 + 0.5) * bin_ps, 0.0),
                     histogram__zone_time_offset_ps=tuple(float(v) for v in skew),
                     histogram__pulse_shape=shape, histogram__pulse_shape_step_ps=step_ps,
                     histogram__pulse_fwhm_ps=fwhm, histogram__crosstalk=xtalk,
                     photons__signal_at_1m=10**log_s, photons__dead_time_counts=10**log_dead,
                     photons__pileup_cycles=c_fit, photons__ambient_per_bin=amb, photons__dark_per_bin=dark)

    def residuals(theta: np.ndarray, name: str) -> np.ndarray:
        prof = model(theta, name)
        sim = expected_histograms(prof, plane_samples(prof, d, target_reflectance, (theta[4], theta[5])))
        sim_w = np.take_along_axis(sim, win, axis=2)
        return ((sim_w - real_w) / scale).reshape(-1)

    # θ: log10 budget, log10 dead time, log bin-width scale, zero bin, plane tilt x/y (deg),
    # log10 pile-up cycles (from the floors, refined), log FWHM scale (Gaussian pulse only), zone
    # gains, zone delays (bins).
    log_c = math.log10(cycles) if cycles > 0 else 0.0
    theta0 = np.concatenate([[math.log10(max(budget0, 1.0)), 7.0, 0.0, icpt, 0.0, 0.0, log_c, 0.0], gain0, np.zeros(n_o)])
    # Zero bin and per-zone delays start where the model's own peaks (geometry, pile-up and all)
    # meet the real ones: the median lag of each zone's real peak behind the model's.
    start = model(theta0, "gaussian")
    lag = np.median(refined_peaks(real) - refined_peaks(expected_histograms(start, plane_samples(start, d, target_reflectance))),
                    axis=0)
    theta0[3] += lag[cz]
    theta0[NG + n_o:] = lag[others] - lag[cz]
    lo = np.concatenate([[0.0, 4.0, -0.1, theta0[3] - 3.0, -15.0, -15.0, log_c - 0.5, -1.0], np.full(n_o, 0.01),
                         np.full(n_o, -5.0)])
    hi = np.concatenate([[12.0, 12.0, 0.1, theta0[3] + 3.0, 15.0, 15.0, log_c + 0.5, 1.0], np.full(n_o, 10.0),
                         np.full(n_o, 5.0)])
    xs = np.concatenate([[0.3, 0.3, 0.005, 0.3, 1.0, 1.0, 0.05, 0.05], np.full(n_o, 0.05), np.full(n_o, 0.1)])
    # Zone parameters move only their zone's residuals: a sparse Jacobian needs 8 evaluations, not 22.
    from scipy.sparse import lil_matrix

    per_zone = 2 * window + 1
    zone_of_row = np.tile(np.repeat(np.arange(zones), per_zone), d.size)
    sparsity = lil_matrix((zone_of_row.size, theta0.size), dtype=np.int8)
    sparsity[:, :NG] = 1
    for i, z in enumerate(others):
        rows_z = np.nonzero(zone_of_row == z)[0]
        sparsity[rows_z, NG + i] = 1
        sparsity[rows_z, NG + n_o + i] = 1

    def solve(name: str, start: np.ndarray, nfev: int) -> tuple[np.ndarray, float]:
        sol = least_squares(residuals, np.clip(start, lo, hi), args=(name,), bounds=(lo, hi), x_scale=xs,
                            max_nfev=nfev, jac_sparsity=sparsity)
        return sol.x, float(np.sqrt(np.mean(sol.fun**2)))

    # The Gaussian pulse is cheap: it finds the geometry, gains and budget; each candidate pulse
    # then refines from there, and the best is kept.
    first = solve("gaussian" if pulse == "auto" else pulse, theta0, max_nfev)
    results = {("gaussian" if pulse == "auto" else pulse): first}
    for name in candidates:
        if name not in results:
            results[name] = solve(name, first[0], max_nfev)
    loss = {k: v[1] for k, v in results.items()}
    best = min(loss, key=loss.__getitem__)
    theta = results[best][0]
    tilt = (float(theta[4]), float(theta[5]))
    prof = model(theta, best)
    # The floor of the far records is L·a (dead time lowers ambient too): undo L once.
    sim_far = expected_histograms(prof, plane_samples(prof, d[far], target_reflectance, tilt))
    sim_floor = float(np.median(_floor(sim_far.reshape(-1, sim_far.shape[-1]))))
    if sim_floor > dark:
        prof = _with(prof, photons__ambient_per_bin=prof.photons.ambient_per_bin * (floor_far - dark) / (sim_floor - dark))
    hs = prof.histogram
    zero_bin = hs.time_offset_ps / hs.bin_width_ps  # bin coordinate of zero distance
    ref_delay_peak = (ref_peak + 0.5 - zero_bin) * hs.bin_width_ps
    prof = _with(prof, histogram__reference_delay_ps=ref_delay_peak, range__reports=_reports(capture, use))
    # The device's zero: its reference peak says `ref_delay_peak`; where the capture has the
    # device's own distances, the delay that makes the simulated reported ranges agree with them
    # (median over training records and zones) is kept, and both are reported.
    ref_delay = ref_delay_peak
    dev = capture.device_range_m[use]
    if np.isfinite(dev).sum() >= 10:
        from ..sim.peaks import detect_peaks

        mean = expected_histograms(prof, plane_samples(prof, d, target_reflectance, tilt))
        sim_r = detect_peaks(mean.reshape(-1, mean.shape[-1]), prof).range_m[:, 0].reshape(mean.shape[:2])
        if prof.range.reports == "perpendicular":
            from ..sim.geometry import zone_rays

            sim_r = sim_r * np.abs(zone_rays(prof, samples=1).centre.reshape(-1, 3)[:, 2])
        gap_m = float(np.nanmedian(sim_r - dev))
        if np.isfinite(gap_m):
            ref_delay = ref_delay_peak + gap_m * 2.0 / SPEED_OF_LIGHT_M_S * 1e12
            prof = _with(prof, histogram__reference_delay_ps=ref_delay)
            notes.append(f"device zero: the reference histogram's peak lies {ref_delay_peak:.0f} ps after zero distance; "
                         f"the device's own distances say {ref_delay:.0f} ps (kept)")
    if best != "reference" and "reference" in loss:
        notes.append(f"the reference histogram does not serve as the pulse: training rms residual {loss['reference']:.4f} "
                     f"of the peak vs {loss[best]:.4f} with the {best} pulse")
    notes.append(f"capture geometry (not written to the profile): the plane is tilted {tilt[0]:+.2f}° about x and "
                 f"{tilt[1]:+.2f}° about y against the sensor")
    fitted: dict[str, Any] = {
        "histogram.bin_width_ps": hs.bin_width_ps, "histogram.time_offset_ps": hs.time_offset_ps,
        "histogram.reference_delay_ps": ref_delay, "histogram.pulse_fwhm_ps": hs.pulse_fwhm_ps,
        "histogram.crosstalk": xtalk, "photons.signal_at_1m": prof.photons.signal_at_1m,
        "photons.ambient_per_bin": prof.photons.ambient_per_bin, "photons.dark_per_bin": dark,
        "photons.pileup_cycles": prof.photons.pileup_cycles, "photons.dead_time_counts": prof.photons.dead_time_counts,
    }
    saturation = _saturation(capture, prof, target_reflectance, tilt)
    text = _profile_text(base, prof, fitted, best, capture, d, target_reflectance, saturation, notes)
    out = profile_from_toml_text(text, f"<histogram fit of {base.name}>")
    return HistogramFit(profile=out, toml_text=text, fitted={k: float(v) for k, v in fitted.items()}, pulse=best,
                        pulse_loss=loss, source=capture.source, target_reflectance=target_reflectance,
                        train_distances_m=d, tilt_deg=tilt, notes=notes, saturation=saturation)


def _crosstalk_bound(capture: HistogramCapture) -> float:
    """Upper bound on the 4-neighbour leak x: a zone receives x/4 of each neighbour's signal, so
    x ≤ 4·(its net counts)/(its neighbours' net counts) in every record; the tightest record."""
    r, c = capture.rows, capture.cols
    h = capture.hists.astype(np.float64)
    net = np.clip(h.sum(axis=2) - _floor(h.reshape(-1, h.shape[2])).reshape(h.shape[:2]) * h.shape[2], 0.0, None)
    grid = net.reshape(-1, r, c)
    nb = np.zeros_like(grid)
    nb[:, 1:] += grid[:, :-1]
    nb[:, :-1] += grid[:, 1:]
    nb[:, :, 1:] += grid[:, :, :-1]
    nb[:, :, :-1] += grid[:, :, 1:]
    with np.errstate(invalid="ignore", divide="ignore"):
        ratio = 4.0 * grid / nb
    ratio = ratio[np.isfinite(ratio) & (nb > 1e5)]
    return float(np.clip(ratio.min(), 0.0, 0.5)) if ratio.size else 0.0


def _reports(capture: HistogramCapture, use: np.ndarray) -> str:
    """'radial' when the device's outer zones read a facing plane farther than its centre (by
    more than half the radial excess of their centre rays), else 'perpendicular'."""
    dev = capture.device_range_m[use]
    cz = capture.centre_zone
    outer = [z for z in range(capture.rows * capture.cols) if z != cz]
    with np.errstate(invalid="ignore"):
        excess = np.nanmedian((dev[:, outer] - dev[:, [cz]]) / capture.distance_m[use, None])
    return "radial" if np.isfinite(excess) and excess > 0.005 else "perpendicular"


def _saturation(capture: HistogramCapture, profile: SensorProfile, reflectance: float,
                tilt_deg: tuple[float, float]) -> dict[str, float]:
    """Where the centre zone saturates: the distance of its largest recorded peak, real and in the
    fitted model (nearer, dead time and pile-up lower it), and the nearest distance at which the
    device still reports the centre zone."""
    cz = capture.centre_zone
    d = capture.distance_m
    real_pk = capture.hists[:, cz].max(axis=1)
    grid = np.linspace(max(d.min(), 0.02), d.max(), 80)
    sim = expected_histograms(profile, plane_samples(profile, grid, reflectance, tilt_deg))[:, cz].max(axis=1)
    conf = capture.confidence[:, cz] > 0
    return {"real_peak_max_at_m": float(d[np.argmax(real_pk)]), "model_peak_max_at_m": float(grid[np.argmax(sim)]),
            "device_reports_centre_from_m": float(d[conf].min()) if conf.any() else math.nan}


def _profile_text(base: SensorProfile, prof: SensorProfile, fitted: dict[str, Any], pulse: str,
                  capture: HistogramCapture, d: np.ndarray, rho: float, saturation: dict[str, float],
                  notes: list[str]) -> str:
    from .fit import set_toml_value

    text = _strip_provenance(base.toml_text)
    hs = prof.histogram
    values = {**{k: v for k, v in fitted.items()}, "histogram.pulse_shape": list(hs.pulse_shape),
              "histogram.pulse_shape_step_ps": hs.pulse_shape_step_ps, "range.reports": prof.range.reports,
              "zones.zone_gain": [round(g, 4) for g in prof.zones.zone_gain], "zones.edge_gain": 1.0,
              "histogram.zone_time_offset_ps": [round(v, 2) for v in hs.zone_time_offset_ps]}
    for key, value in values.items():
        sec, name = key.split(".")
        if isinstance(value, float):
            value = float(f"{value:.6g}")
        text = set_toml_value(text, sec, name, value)
    import textwrap

    shown = ", ".join(f"{k} = {v:.4g}" for k, v in fitted.items())
    body = [f"Fitted by `dtofsim sensors fit --format tmf882x-json` from {capture.source}: {d.size} records at "
            f"{d.min():.3f}–{d.max():.3f} m, base profile {base.name} (sha256 {base.sha256[:12]}).",
            f"Plane reflectance {rho:g} ASSUMED (not recorded; signal_at_1m and ambient_per_bin scale as 1/ρ).",
            f"Pulse shape: {pulse} ({len(hs.pulse_shape)} samples); {shown}; zone gains and delays below.",
            f"Centre zone: largest peak at {saturation['real_peak_max_at_m']:.3f} m (model "
            f"{saturation['model_peak_max_at_m']:.3f} m: dead time and pile-up flatten it nearer); the device "
            f"reports it from {saturation['device_reports_centre_from_m']:.3f} m.", *(n[0].upper() + n[1:] + "." for n in notes)]
    prov = [line for para in body for line in textwrap.wrap(para, 100, initial_indent="# ", subsequent_indent="# ")]
    return "\n".join([*prov, PROVENANCE_END]) + "\n" + text
