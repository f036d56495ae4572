"""What a zone stores is what the sensor reports (issue 11 §1), as properties over presets,
components, sensors and seeds: valid zones' first target is their range, missing zones carry no
target, and every reported target has its peak in the stored histogram."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.ndimage import gaussian_filter1d

import dtofsim
from dtofsim.sim.geometry import zone_rays
from dtofsim.sim.peaks import pulse_lag_m
from dtofsim.sources.synthetic import synthetic_frame

SENSORS = dtofsim.list_profiles()
COMPONENTS = ("od", "sr", "ce", "ra")


@settings(max_examples=30, deadline=None)
@given(sensor=st.sampled_from(SENSORS), preset=st.sampled_from(["ideal", "physical", "depthor++"]),
       comps=st.sets(st.sampled_from(COMPONENTS)), seed=st.integers(0, 2**16))
def test_stored_values_are_the_reported_ones(sensor: str, preset: str, comps: set[str], seed: int) -> None:
    prof = dtofsim.load_profile(sensor)
    frame = synthetic_frame(seed=seed, width=96, height=72)
    m = dtofsim.simulate(frame, prof, seed=seed, preset=preset, components=sorted(comps))
    valid = m.valid
    np.testing.assert_array_equal(m.targets[..., 0][valid], m.range[valid])
    assert np.isnan(m.targets[~valid]).all(), "a missing zone stores a target"
    assert np.isnan(m.sigma[~valid]).all() and (m.signal[~valid] == 0).all()
    rl = prof.range
    cos = np.abs(zone_rays(prof, samples=1).centre[..., 2]) if rl.reports == "perpendicular" else np.ones(valid.shape)
    radial = m.range / cos
    # No wrong value sits exactly on a range limit (they are dropped, not clipped).
    # (a clipped value lands on the limit to float32 rounding; rtol=0, or a fair U(min, max) draw
    # within 4e-5 m of the limit would count as clipped)
    assert not np.isclose(radial[valid], rl.max_m, rtol=0.0, atol=2e-6).any()
    if m.histogram is None:
        return
    hs = prof.histogram
    smooth = gaussian_filter1d(m.histogram.astype(np.float64), max(hs.pulse_sigma_m / hs.bin_m, 0.5), axis=-1)
    b = smooth.shape[-1]
    for r, c, k in zip(*np.nonzero(np.isfinite(m.targets)), strict=True):  # a few dozen returns per frame
        # the peak's bin: the reported radial range plus what the device subtracts (the histogram's time
        # offset, the pulse's lag, its reference delay: `peaks.detect_peaks`); +1: the padding below
        at_m = m.targets[r, c, k] / cos[r, c] + hs.offset_m + pulse_lag_m(hs) + hs.reference_delay_m
        tb = int(np.floor(at_m / hs.bin_m)) + 1
        h = np.concatenate([[-np.inf], smooth[r, c], [-np.inf]])  # an end bin can be a peak
        lo, hi = max(tb - 2, 1), min(tb + 3, b + 1)
        local_max = (h[lo:hi] >= h[lo - 1:hi - 1]) & (h[lo:hi] >= h[lo + 1:hi + 1])
        assert local_max.any(), f"{sensor} {preset} {sorted(comps)} seed {seed}: target {k} of zone ({r}, {c}) " \
                                f"at {m.targets[r, c, k]:.3f} m has no histogram peak within 2 bins"


def test_lost_zones_have_no_peak_and_wrong_zones_carry_theirs() -> None:
    """sr absences keep only ambient; ra noise points have their wrong value's peak."""
    prof = dtofsim.load_profile("tmf8829-16x16").replace(realism__ra__noise_fraction=0.5,
                                                          realism__ra__blank_fraction=0.0)
    frame = synthetic_frame(seed=3, width=128, height=96)
    phys = dtofsim.simulate(frame, prof, seed=3, preset="physical")
    m = dtofsim.simulate(frame, prof, seed=3, preset="physical", components=["ra"])
    noisy = m.label == dtofsim.labels.RANDOM_NOISE
    assert noisy.sum() > 5
    hs = prof.histogram
    peak_bin = np.argmax(gaussian_filter1d(m.histogram[noisy], 1.0, axis=-1), axis=-1)
    want = np.floor(m.range[noisy] / hs.bin_m)
    assert (np.abs(peak_bin - want) <= 2).mean() > 0.9
    # The true peak is gone where the wrong value is far from it.
    true_bin = np.floor(phys.range[noisy] / hs.bin_m)
    far = np.abs(true_bin - want) > 6
    assert (np.abs(peak_bin[far] - true_bin[far]) > 2).all()
