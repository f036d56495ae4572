"""Range noise, firmware validity, the reported-range convention and mixed edges (issue 11 §2)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np

import dtofsim
from dtofsim import labels as L
from dtofsim.fit.replay import plane_frame
from dtofsim.sim.geometry import zone_rays

_SHIPPED = dtofsim.load_profile("vl53l5cx")
# one fixed condition (the noise mechanics, not the spread between sequences, are under test)
BASE = _SHIPPED.replace(noise__enabled=False, firmware__enabled=False, conditions=type(_SHIPPED.conditions)())
CENTRE = (slice(3, 5), slice(3, 5))


def _ranges(prof: dtofsim.SensorProfile, d: float = 1.5, rho: float = 0.6, n: int = 30) -> np.ndarray:
    frame = plane_frame(d, rho, prof, width=128)
    return np.stack([dtofsim.simulate(frame, prof, seed=s, preset="physical").range for s in range(n)])


def test_bias_shifts_range_and_histogram_alike() -> None:
    prof = BASE.replace(noise__enabled=True, noise__bias_m=0.3, noise__floor_m=0.0, noise__growth=0.0,  # the bias alone
                        noise__frame_drift_m=0.0, noise__gain=0.0)
    frame = plane_frame(1.5, 0.6, prof, width=128)
    a = dtofsim.simulate(frame, BASE, seed=0, preset="physical")
    b = dtofsim.simulate(frame, prof, seed=0, preset="physical")
    assert np.nanmedian(b.range - a.range) == np.float32(np.nanmedian(b.range - a.range))
    assert abs(np.nanmedian(b.range[CENTRE] - a.range[CENTRE]) - 0.3) < 0.02
    bin_m = prof.histogram.bin_m
    shift_bins = np.argmax(b.histogram[CENTRE], axis=-1) - np.argmax(a.histogram[CENTRE], axis=-1)
    # the pulse's top spans ≈ 3 of its 6.4 bins (FWHM), so one zone's argmax moves by ±2 bins with the
    # counts alone; the centre zones together move by the bias
    assert abs(shift_bins.mean() - 0.3 / bin_m) <= 1 and np.all(np.abs(shift_bins - 0.3 / bin_m) <= 3)


def test_floor_adds_spread_and_reported_sigma() -> None:
    quiet = _ranges(BASE)[:, 3:5, 3:5].std(axis=0).mean()
    noisy_prof = BASE.replace(noise__enabled=True, noise__floor_m=0.03)
    noisy = _ranges(noisy_prof)[:, 3:5, 3:5].std(axis=0).mean()
    assert abs(noisy - np.hypot(quiet, 0.03)) < 0.35 * 0.03
    m = dtofsim.simulate(plane_frame(1.5, 0.6, noisy_prof, width=128), noisy_prof, seed=0, preset="physical")
    assert np.nanmin(m.sigma) >= 0.03 * 0.9  # the reported σ is along the axis (perpendicular): ×cos
    off = dtofsim.simulate(plane_frame(1.5, 0.6, noisy_prof, width=128), noisy_prof.replace(noise__enabled=False),
                           seed=0, preset="physical")
    assert np.nanmax(off.sigma) < 0.03


def test_zone_offsets_are_fixed_per_device() -> None:
    prof = BASE.replace(noise__enabled=True, noise__zone_offset_m=0.05)
    r = _ranges(prof, n=6)
    quiet = _ranges(BASE, n=6)
    off = np.median(r - quiet, axis=0)  # the same per-zone offsets in every frame
    assert np.std(off[np.isfinite(off)]) > 0.03
    assert np.nanmedian(np.nanstd(r - quiet, axis=0)) < 0.5 * np.std(off[np.isfinite(off)])
    other = _ranges(prof.replace(noise__device_seed=1), n=6)
    assert np.nanmax(np.abs(np.median(other - quiet, axis=0) - off)) > 0.03


def test_firmware_rules_reject_weak_and_noisy_returns() -> None:
    weak = BASE.replace(photons__signal_at_1m=2158.0)  # a plane at 3.6 m near the detection threshold
    far = plane_frame(3.6, 0.45, weak, width=128)

    def valid(p: dtofsim.SensorProfile) -> float:
        return float(np.mean([dtofsim.simulate(far, p, seed=s, preset="physical").valid.mean() for s in range(6)]))

    on = replace(weak, firmware=replace(weak.firmware, enabled=True, consecutive=True))
    assert valid(on) < valid(weak) - 0.05
    m = dtofsim.simulate(far, on, seed=0, preset="physical")
    assert L.INCONSISTENT in set(np.unique(m.label))
    strict = BASE.replace(firmware__enabled=True, firmware__max_sigma_m=0.001)
    m = dtofsim.simulate(plane_frame(2.0, 0.45, BASE, width=128), strict, seed=0, preset="physical")
    assert not m.valid.any() and (m.label == L.SIGMA_TOO_HIGH).any()
    assert m.histogram is not None and m.histogram.max() > 4 * np.median(m.histogram)  # peaks kept


def test_perpendicular_reports_radial_times_cos() -> None:
    radial = BASE.replace(range__reports="radial")
    frame = plane_frame(1.5, 0.6, BASE, width=160)
    a = dtofsim.simulate(frame, radial, seed=0, preset="ideal")
    b = dtofsim.simulate(frame, BASE.replace(range__reports="perpendicular"), seed=0, preset="ideal")
    cos = np.abs(zone_rays(BASE, samples=1).centre[..., 2])
    np.testing.assert_allclose(b.range, a.range * cos, rtol=1e-5)
    np.testing.assert_array_equal(a.depth, b.depth)  # planar depth in the camera is the same
    assert np.nanmax(np.abs(b.range - 1.5)) < 0.01  # a facing plane: its distance in every zone


def test_small_depth_steps_give_mixed_edge_values() -> None:
    """A zone across a 0.2 m step sees both returns inside one pulse: a blended value, labelled."""
    prof = dtofsim.load_profile("vl53l5cx")
    frame = plane_frame(1.0, 0.5, prof, width=320)
    depth = frame.depth.copy()
    depth[:, 172:] = 1.2  # through zone column 4, not on a zone boundary
    frame = replace(frame, depth=depth)
    mixed = sum(int((dtofsim.simulate(frame, prof, seed=s, preset="physical").label == L.MIXED_EDGE).sum())
                for s in range(4))
    assert mixed >= 5


def test_region_errors_are_never_clipped_to_the_range_limits() -> None:
    prof = dtofsim.load_profile("phone-40x30").replace(realism__sr__error_scale=(3.0, 6.0),
                                                       realism__sr__max_regions=6, realism__sr__p_absence=0.0)
    from dtofsim.sources.synthetic import synthetic_frame

    hits = dropped = 0
    for s in range(6):
        m = dtofsim.simulate(synthetic_frame(seed=s, width=160, height=120), prof, seed=s, preset="physical",
                             components=["sr"])
        err = m.valid & (m.label == L.REGION_ERROR)
        hits += int(err.sum())
        assert not np.isclose(m.range[m.valid], prof.range.max_m).any()
        assert (m.range[err] <= prof.range.max_m).all()
        dropped += int(((m.label == L.OUT_OF_RANGE) & ~m.valid).sum())
    assert hits > 0 and dropped > 0
