"""Histogram peak-return physics per zone (DEPTHOR++ §III-B "each zone returns the peak of its iFoV").

`sample_zones` traces every sub-ray of every zone against the ground-truth depth at once;
`histogram_returns` turns the sub-ray returns into photon histograms, counts them and detects
peaks; `measure_from_transients` does the same from rendered (multipath) transients. Both paths
end in `returns_to_state`, so GT-based and transient simulations share pulse, ambient, Poisson and
peak detection exactly.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from .. import labels as L
from ..frame import Frame
from ..materials import MATERIALS
from ..profile import Firmware, SensorProfile
from .arrays import nan_to
from .conditions import Conditions, apply_noise
from .firmware import apply_validity
from .geometry import ZoneRays, lookup_depth, normal_components
from .histogram import (
    ambient_per_bin,
    clean_histogram,
    oversample,
    record_counts,
    splat_returns,
    to_fine_grid,
)
from .noise import active as noise_active
from .noise import centroid_range_m, random_sigma_m, range_shift_m, shift_returns
from .peaks import detect_peaks, detect_strongest
from .state import ZoneState

__all__ = ["ZoneSamples", "histogram_returns", "ideal_returns", "measure_from_transients", "previous_returns", "rgb_reflectance",
           "sample_zones", "zone_gain"]


@dataclass(frozen=True)
class ZoneSamples:
    """Ground truth seen by each sub-ray: (Z, S) arrays; range NaN where the ray sees no GT."""

    range_m: np.ndarray
    weight: np.ndarray
    reflectance: np.ndarray
    material: np.ndarray | None


def rgb_reflectance(rgb: np.ndarray) -> np.ndarray:
    """Reflectance proxy from sRGB when a frame has no albedo: linear luminance (Rec. 709).

    A shaded image is not albedo, but its linear luminance orders dark and bright surfaces the
    way the sensor's photon counts do (DVSR uses mean RGB the same way).
    """
    rgb = np.asarray(rgb)
    if rgb.dtype == np.uint8:  # 256 values per channel: a table, the same formula
        return _table_luminance(rgb[..., 0], rgb[..., 1], rgb[..., 2])
    c = rgb.astype(np.float64) / 255.0
    lin = np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)
    return lin @ np.array([0.2126, 0.7152, 0.0722])


def _luminance_tables() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    c = np.arange(256, dtype=np.float64) / 255.0
    lin = np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)
    return lin * 0.2126, lin * 0.7152, lin * 0.0722


_LUMINANCE = _luminance_tables()


def _table_luminance(r: np.ndarray, g: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Linear luminance of uint8 channel values through the tables (`rgb_reflectance`'s formula)."""
    return _LUMINANCE[0][r] + _LUMINANCE[1][g] + _LUMINANCE[2][b]


def zone_gain(profile: SensorProfile) -> np.ndarray:
    """(Z,) optical gain per zone: `zones.zone_gain` where given; else `zones.edge_gain` on the
    border of the grid, its square in the corners, 1 inside (PHYSICS.md §3). Read-only."""
    zs = profile.zones
    return _zone_gain(zs.rows, zs.cols, float(zs.edge_gain), tuple(zs.zone_gain or ()))


@lru_cache(maxsize=32)
def _zone_gain(r: int, c: int, g: float, table: tuple[float, ...]) -> np.ndarray:
    if table:
        out = np.asarray(table, np.float64)
    else:
        row = np.ones(r)
        col = np.ones(c)
        if r > 1:
            row[[0, -1]] = g
        if c > 1:
            col[[0, -1]] = g
        out = np.outer(row, col).reshape(-1)
    out.setflags(write=False)
    return out


def _reflectance_at(rgb: np.ndarray, pixel: np.ndarray) -> np.ndarray:
    """`rgb_reflectance` of the flat `pixel`s of an (H, W, 3) image: for uint8, each channel
    read by its own flat index into the tables (no (N, 3) gather)."""
    if rgb.dtype != np.uint8:
        return rgb_reflectance(rgb.reshape(-1, 3)[pixel])
    flat = rgb.reshape(-1)
    at = pixel * 3
    return _table_luminance(flat[at], flat[at + 1], flat[at + 2])


def sample_zones(frame: Frame, profile: SensorProfile, rays: ZoneRays, rotation: np.ndarray,
                 translation_m: np.ndarray) -> ZoneSamples:
    """Trace all sub-rays (sensor pose `rotation`, `translation_m` in the camera frame) against
    the GT depth; weight each hit by ρ·cosθ/r² / S (relative to a ρ = 1 plane at 1 m)."""
    z, s, _ = rays.samples.shape
    dirs = rays.samples.reshape(-1, 3) @ rotation.T
    hits = lookup_depth(frame.depth, frame.intrinsics, translation_m, dirs)
    pix = hits.pixel
    hit = pix >= 0
    safe = np.maximum(pix, 0)
    if frame.albedo is not None:
        refl = frame.albedo.reshape(-1)[safe].astype(np.float64)
    else:
        refl = _reflectance_at(frame.rgb, safe)
    if frame.normals is not None:
        n = frame.normals.reshape(-1, 3)[safe].astype(np.float64)
        nx, ny, nz = n[:, 0], n[:, 1], n[:, 2]
    else:
        nx, ny, nz = normal_components(frame.depth, frame.intrinsics, safe)
    cos = np.abs(nx * dirs[:, 0] + ny * dirs[:, 1] + nz * dirs[:, 2])
    r = hits.range_m  # NaN where the ray sees no GT
    with np.errstate(invalid="ignore", divide="ignore"):
        w = np.where(hit, refl * cos / np.square(r), 0.0) / s
    w = w.reshape(z, s) * zone_gain(profile)[:, None]
    mat = frame.material.reshape(-1)[safe].reshape(z, s) if frame.material is not None else None
    return ZoneSamples(r.reshape(z, s), w, np.where(hit, refl, np.nan).reshape(z, s), mat)


def _empty_state(samples: ZoneSamples, profile: SensorProfile) -> ZoneState:
    z = samples.range_m.shape[0]
    nan = np.full(z, np.nan)
    return ZoneState(range_m=nan.copy(), valid=np.zeros(z, bool), label=np.zeros(z, np.uint8),
                     sigma_m=nan.copy(), signal=nan.copy(), ambient=np.zeros(z),
                     targets_m=np.full((z, profile.photons.max_targets), np.nan), histogram=None,
                     sample_range_m=samples.range_m, sample_weight=samples.weight,
                     sample_material=samples.material)


def histogram_returns(samples: ZoneSamples, profile: SensorProfile, rng: np.random.Generator,
                      keep_histogram: bool = True, noise_rng: np.random.Generator | None = None,
                      conditions: Conditions | None = None, zone_cos: np.ndarray | None = None) -> ZoneState:
    """Sub-ray returns → (Z, B) expected histogram → Poisson counts → peaks → ZoneState.

    `noise_rng` draws the range noise and firmware re-tests (`dtofsim.sim.noise`,
    `dtofsim.sim.firmware`); its own stream, so switching them never changes the photon counts.
    `conditions` are the sequence's (`dtofsim.sim.conditions`); `zone_cos` (Z,) the cosine of each
    zone's centre ray to the sensor axis (how far a zone's range moves when the sensor does)."""
    return measure_returns(zone_returns(samples, profile), samples, profile, rng, keep_histogram, noise_rng,
                           conditions, zone_cos)


def zone_returns(samples: ZoneSamples, profile: SensorProfile) -> np.ndarray:
    """(Z, B·oversample) relative return energy of each zone's sub-rays on the profile's returns
    grid, with the zones' time offsets (`sim.histogram.splat_returns`)."""
    hs = profile.histogram
    z, s = samples.range_m.shape
    zone = np.repeat(np.arange(z), s)
    return splat_returns(zone, samples.range_m.reshape(-1), samples.weight.reshape(-1), z, hs.bins, hs.bin_m,
                         hs.zone_offsets_m, oversample(profile))


def mean_reflectance(samples: ZoneSamples) -> np.ndarray:
    """(Z,) mean reflectance over each zone's sub-rays that hit something (0.5 where none did):
    what sets the zone's ambient floor (`sim.histogram.ambient_per_bin`)."""
    fin = np.isfinite(samples.reflectance)
    n_fin = fin.sum(axis=1)
    return np.where(n_fin > 0, np.where(fin, samples.reflectance, 0.0).sum(axis=1) / np.maximum(n_fin, 1), 0.5)


def previous_returns(returns: np.ndarray, motion_m: float, zone_cos: np.ndarray | None, bin_m: float) -> np.ndarray:
    """(Z, B) returns (on a grid of `bin_m` bins) of the previous frame, when the sensor stood `motion_m` further back along
    its axis (> 0: it moves towards the scene): each zone's returns were farther by
    motion·cos(zone angle) and weaker by the inverse square of that distance (docs/PHYSICS.md §14)."""
    cos = np.ones(returns.shape[0]) if zone_cos is None else np.asarray(zone_cos, np.float64)
    step = motion_m * cos
    moved = shift_returns(returns, step, bin_m)
    centres = (np.arange(returns.shape[1]) + 0.5) * bin_m
    with np.errstate(divide="ignore", invalid="ignore"):
        then = np.clip(centres[None, :] - step[:, None], 0.0, None) / centres[None, :]
    return moved * then**2


def subframe_returns(returns: np.ndarray, motion_m: float, zone_cos: np.ndarray | None,
                     profile: SensorProfile) -> np.ndarray:
    """(Z, B·oversample) returns of a sensor that reads its zones in sub-frames (`zones.subframes`)
    while it moves `motion_m` per frame along its axis (> 0 towards the scene): a zone measured a
    fraction s of a frame after the frame's middle sees every return nearer by motion·s·cos(zone
    angle). On the ETH flights the centre zones are measured +25, −22, −8 and +5 ms from their
    frame's middle: four sub-frames a quarter frame apart (docs/PHYSICS.md §16.4)."""
    cos = np.ones(returns.shape[0]) if zone_cos is None else np.asarray(zone_cos, np.float64)
    step = -motion_m * cos * profile.zones.subframe_offsets()
    return shift_returns(returns, step, profile.histogram.bin_m / oversample(profile))


def measure_returns(returns: np.ndarray, samples: ZoneSamples, profile: SensorProfile,
                    rng: np.random.Generator, keep_histogram: bool = True,
                    noise_rng: np.random.Generator | None = None, conditions: Conditions | None = None,
                    zone_cos: np.ndarray | None = None) -> ZoneState:
    """Shared tail of both physics paths: `returns` is (Z, B·oversample) relative return energy on
    the profile's returns grid (`sim.histogram.oversample`: sub-bins for a tabulated pulse).

    Range noise (`[noise]`) shifts each zone's time axis before counting, so the peak, the
    reported range and the histogram agree; the firmware's validity rules (`[firmware]`) run
    after peak detection and labelling. The sequence's `conditions` scale the photon budget and
    the ambient, set the noise floor and bias, and move the previous frame's sensor."""
    cond = None if conditions is None or conditions.nominal else conditions
    mean_refl = mean_reflectance(samples)
    nrng = rng if noise_rng is None else noise_rng
    if cond is not None and cond.signal_scale != 1.0:
        returns = returns * cond.signal_scale
    if cond is not None and cond.motion_m != 0.0 and profile.zones.subframes:
        returns = subframe_returns(returns, cond.motion_m, zone_cos, profile)
    noisy = apply_noise(profile, cond)
    extra_sigma = None
    hs = profile.histogram
    fine_m = hs.bin_m / oversample(profile)  # the returns grid's bin
    if noise_active(noisy):
        r_c = centroid_range_m(returns, fine_m) - hs.zone_offsets_m
        shift = np.where(np.isfinite(r_c), range_shift_m(noisy, r_c, mean_refl, nrng), 0.0)
        returns = shift_returns(returns, shift, fine_m)
        extra_sigma = random_sigma_m(noisy.noise, r_c)
    fw = profile.firmware
    if fw.enabled and fw.consecutive and cond is not None and cond.motion_m != 0.0:
        # The previous frame's sensor stood further back: its returns go through the pulse and
        # crosstalk together with this frame's (one pass over both; every step is per frame).
        then = previous_returns(returns, cond.motion_m, zone_cos, fine_m)
        both = clean_histogram(np.concatenate([returns, then]), profile)
        expected, before = both[: returns.shape[0]], both[returns.shape[0] :]
    else:
        expected = before = clean_histogram(returns, profile)
    amb = ambient_per_bin(mean_refl, profile, 1.0 if cond is None else cond.ambient_scale)
    counts = record_counts(expected, amb, profile, rng)
    peaks = detect_peaks(counts, profile)
    st = _empty_state(samples, profile)
    st.ambient = peaks.ambient
    st.targets_m = peaks.range_m
    found = peaks.found
    st.range_m = peaks.range_m[:, 0].copy()
    st.sigma_m = peaks.sigma_m[:, 0].copy()
    if extra_sigma is not None:  # the reported σ: shot noise and the random range noise
        st.sigma_m = np.sqrt(st.sigma_m**2 + extra_sigma**2)
    st.signal = peaks.signal[:, 0].copy()
    st.valid = found.copy()
    st.histogram = counts.astype(np.float32) if keep_histogram else None
    _label_physics(st, profile)
    prev_found = prev_range = None
    if fw.enabled and fw.consecutive:
        prev_found, prev_range = _previous_frame(st.valid, before, amb, profile, nrng)
        if fw.frame_dropout > 0 and nrng.random() < fw.frame_dropout and _in_dropout_range(samples, fw):
            prev_found = np.zeros_like(prev_found)  # the previous frame was dropped
    dropped = bool(fw.enabled and fw.frame_dropout > 0 and nrng.random() < fw.frame_dropout
                   and _in_dropout_range(samples, fw))
    apply_validity(st, profile, prev_found, prev_range, dropped)
    return st


def _in_dropout_range(samples: ZoneSamples, fw: Firmware) -> bool:
    """Whether `firmware.frame_dropout` applies to this frame: any frame, or one whose nearest zone
    (the smallest mean range of a zone's sub-rays that hit) is nearer than `frame_dropout_within_m`.
    Asked only after a dropout draw hits, so frames that keep their returns pay nothing."""
    if fw.frame_dropout_within_m >= 1000.0:
        return True
    fin = np.isfinite(samples.range_m)
    n = fin.sum(axis=1)
    if not n.any():
        return False
    mean = np.where(fin, samples.range_m, 0.0).sum(axis=1)[n > 0] / n[n > 0]
    return bool(mean.min() < fw.frame_dropout_within_m)


def _previous_frame(need: np.ndarray, before: np.ndarray, amb: np.ndarray, profile: SensorProfile,
                    rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """((Z,) bool, (Z,) m): whether the previous frame detected a target in each zone, and where
    (its strongest bin): an independent count of `before`, the expected histogram of the same
    scene seen before the sensor moved by the sequence's motion (this frame's own when it stands
    still). Only the zones in `need` (those with a return the rule could reject) are counted; the
    others read False."""
    z = before.shape[0]
    found = np.zeros(z, bool)
    where = np.full(z, np.nan)
    idx = np.nonzero(need)[0]
    if idx.size == 0:
        return found, where
    f, r = detect_strongest(record_counts(before[idx], amb[idx], profile, rng), profile)
    found[idx] = f
    where[idx] = r
    return found, where


def _label_physics(st: ZoneState, profile: SensorProfile) -> None:
    """Label missing returns by cause and reported returns that match no surface in the iFoV."""
    rl = profile.range
    fin = np.isfinite(st.sample_range_m)
    n_fin = fin.sum(axis=1)
    seen = n_fin > 0
    gt_med = np.where(fin, st.sample_range_m, 0.0).sum(axis=1) / np.maximum(n_fin, 1)  # mean GT range
    lost = ~st.valid
    label = np.where(~seen, L.OUTSIDE_FOV, np.where((gt_med > rl.max_m) | (gt_med < rl.min_m), L.OUT_OF_RANGE, L.LOW_SIGNAL))
    st.label = np.where(lost, label, L.ACCURATE).astype(np.uint8)
    beyond = st.valid & ((st.range_m > rl.max_m) | (st.range_m < rl.min_m))
    st.invalidate(beyond, L.OUT_OF_RANGE)
    st.targets_m = np.where((st.targets_m > rl.max_m) | (st.targets_m < rl.min_m), np.nan, st.targets_m)
    # A reported range far from every surface its sub-rays saw is a wrong value: multipath off
    # a mirror, the background through glass, or a spurious (ambient) / mixed peak.
    tol = np.maximum(3.0 * nan_to(st.sigma_m, 0.0), profile.histogram.bin_m)
    seen_at = st.range_m + profile.histogram.reference_delay_m  # a device's constant zero offset is not a wrong value
    with np.errstate(invalid="ignore"):
        gap = np.where(fin, np.abs(st.sample_range_m - seen_at[:, None]), np.inf).min(axis=1)
    off = st.valid & ~(gap <= tol)
    if not off.any():
        return
    wrong = np.full(st.n_zones, L.MIXED_EDGE, np.uint8)
    wrong = np.where(st.material_fraction(MATERIALS["transparent"]) > 0, L.TRANSPARENT, wrong)
    wrong = np.where(st.material_fraction(MATERIALS["mirror"]) > 0, L.MULTIPATH, wrong)
    st.label = np.where(off, wrong, st.label).astype(np.uint8)


def ideal_returns(samples: ZoneSamples, profile: SensorProfile) -> ZoneState:
    """`ideal` preset: the exact GT range along each zone's centre ray, no noise (samples S = 1)."""
    st = _empty_state(samples, profile)
    r = samples.range_m[:, 0]
    seen = np.isfinite(r)
    rl = profile.range
    inside = seen & (r >= rl.min_m) & (r <= rl.max_m)
    st.range_m = np.where(inside, r, np.nan)
    st.valid = inside
    st.sigma_m = np.where(inside, 0.0, np.nan)
    st.signal = np.where(inside, samples.weight[:, 0] * profile.photons.signal_at_1m, np.nan)
    st.targets_m[:, 0] = st.range_m
    st.label = np.where(~seen, L.OUTSIDE_FOV, np.where(inside, L.ACCURATE, L.OUT_OF_RANGE)).astype(np.uint8)
    return st


def measure_from_transients(transients: np.ndarray, samples: ZoneSamples, profile: SensorProfile,
                            rng: np.random.Generator, keep_histogram: bool = True,
                            noise_rng: np.random.Generator | None = None, conditions: Conditions | None = None,
                            zone_cos: np.ndarray | None = None) -> ZoneState:
    """Transient path: `transients` (rows, cols, bins) relative return energy per sensor bin,
    rendered with multipath (mitransient; `dtofsim.renderers.transient.zone_transients`)."""
    t = np.asarray(transients, np.float64)
    want = (profile.rows, profile.cols, profile.histogram.bins)
    if t.shape != want:
        raise ValueError(f"transients: expected shape {want} (rows, cols, bins), got {t.shape}")
    if not np.isfinite(t).all() or (t < 0).any():
        raise ValueError("transients: values must be finite and non-negative")
    return measure_returns(to_fine_grid(t.reshape(-1, want[2]), profile), samples, profile, rng, keep_histogram, noise_rng,
                           conditions, zone_cos)
