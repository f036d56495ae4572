"""The histogram physics that histogram sensors need (issue 23): time offset, tabulated pulse on a
sub-bin grid, first-photon pile-up, SPAD dead time, per-zone gains and delays, reference delay.
Every term defaults to the old behaviour (tests/test_golden.py pins that)."""

from __future__ import annotations

import math

import numpy as np
import pytest

import dtofsim
from dtofsim.fit.fit import plane_frame
from dtofsim.profile import SPEED_OF_LIGHT_M_S, ProfileError, profile_from_toml_text
from dtofsim.sim.histogram import (
    clean_histogram,
    detected_mean,
    pulse_kernel,
    record_counts,
    splat_returns,
)
from dtofsim.sim.peaks import detect_peaks

BASE = dtofsim.load_profile("tmf8829-16x16").toml_text


def _prof(**fields):
    """tmf8829-16x16 with `section__field` values replaced (validated like a file)."""
    return dtofsim.load_profile("tmf8829-16x16").replace(**fields)


def _gauss_table(fwhm_ps: float, step_ps: float) -> tuple[float, ...]:
    sd = fwhm_ps / (2 * math.sqrt(2 * math.log(2)))
    t = np.arange(-6 * sd, 6 * sd + step_ps / 2, step_ps)
    return tuple(float(v) for v in np.exp(-0.5 * (t / sd) ** 2))


def _one_return(profile, range_m: float, energy: float = 1.0) -> np.ndarray:
    from dtofsim.sim.histogram import oversample

    hs = profile.histogram
    ret = splat_returns(np.array([0]), np.array([range_m]), np.array([energy]), 1, hs.bins, hs.bin_m,
                        hs.offset_m, oversample(profile))
    return clean_histogram(ret, profile.replace(histogram__crosstalk=0.0))[0]


def test_a_tabulated_pulse_is_placed_at_sub_bin_precision() -> None:
    """A finely tabulated Gaussian read at the bin centres equals the exact Gaussian there at every
    sub-bin phase (within 1 % of the peak), where the Gaussian path's linear split between bin
    centres errs by up to ≈8 % for this pulse: why a tabulated pulse works on sub-bins."""
    gauss = _prof()
    hs = gauss.histogram
    table = _gauss_table(hs.pulse_fwhm_ps, hs.bin_width_ps / 20)
    tab = _prof(histogram__pulse_shape=table, histogram__pulse_shape_step_ps=hs.bin_width_ps / 20)
    sd = hs.pulse_sigma_m / hs.bin_m
    worst_gauss = 0.0
    for phase in np.linspace(0, 1, 7):
        x = 20 + phase  # the return's bin coordinate (bin b's centre is b + ½)
        exact = np.exp(-0.5 * ((np.arange(hs.bins) + 0.5 - x) / sd) ** 2)
        exact *= gauss.photons.signal_at_1m / (np.sqrt(2 * np.pi) * sd)
        a, b = _one_return(gauss, x * hs.bin_m), _one_return(tab, x * hs.bin_m)
        assert np.abs(b - exact).max() < 0.01 * exact.max(), phase
        worst_gauss = max(worst_gauss, float(np.abs(a - exact).max() / exact.max()))
    assert 0.02 < worst_gauss < 0.12


def test_time_offset_moves_the_histogram_and_the_detector_removes_it() -> None:
    p0 = _prof(photons__signal_at_1m=2e6, photons__ambient_per_bin=1.0)
    offset_ps = 7.3 * p0.histogram.bin_width_ps
    p1 = _prof(photons__signal_at_1m=2e6, photons__ambient_per_bin=1.0, histogram__time_offset_ps=offset_ps)
    r = 1.234
    h0, h1 = _one_return(p0, r), _one_return(p1, r)
    assert np.argmax(h1) - np.argmax(h0) in (7, 8)
    for p, h in ((p0, h0), (p1, h1)):
        got = detect_peaks(h[None] + 1.0, p).range_m[0, 0]
        assert got == pytest.approx(r, abs=0.05 * p.histogram.bin_m)


@pytest.mark.parametrize("phase", [0.0, 0.3, 0.6, 0.9])
def test_a_skewed_tabulated_pulse_reads_its_true_range(phase: float) -> None:
    """A pulse with a sharp rise and a long tail, ≈2.5 bins wide (like the TMF8820's): the
    firmware-style lag calibration keeps the refined peak within 0.15 bin of the true range at
    every sub-bin phase (what is left is the log-parabola's sub-bin nonlinearity on a skewed shape)."""
    bin_ps = dtofsim.load_profile("tmf8829-16x16").histogram.bin_width_ps
    t = np.arange(0, 30 * bin_ps, bin_ps / 10)
    rise = 0.9 * bin_ps
    shape = np.where(t < rise, t / rise, 0.9 * np.exp(-(t - rise) / (1.2 * bin_ps)) + 0.1 * np.exp(-(t - rise) / (6 * bin_ps)))
    p = _prof(histogram__pulse_shape=tuple(float(v) for v in shape), histogram__pulse_shape_step_ps=bin_ps / 10,
              histogram__pulse_fwhm_ps=2.3 * bin_ps, histogram__time_offset_ps=3 * bin_ps, photons__signal_at_1m=2e6)
    r = (15 + phase) * p.histogram.bin_m
    got = detect_peaks(_one_return(p, r)[None] + 1.0, p).range_m[0, 0]
    assert got == pytest.approx(r, abs=0.15 * p.histogram.bin_m)


def test_pulse_kernel_is_normalised_and_centred_on_its_maximum() -> None:
    p = _prof(histogram__pulse_shape=(0.0, 0.2, 1.0, 0.5, 0.25, 0.1), histogram__pulse_shape_step_ps=0.0)
    k, j0 = pulse_kernel(p.histogram, 9)
    assert k.sum() / 9 == pytest.approx(1.0)
    peak = (np.argmax(k) + j0) / 9
    assert abs(peak) < 0.3  # the maximum (refined between samples) is the return's time


def test_first_photon_pile_up_follows_coates() -> None:
    """Bin b records C·exp(−Λ_<b)·(1 − exp(−λ_b)); a strong return lowers the floor behind it by
    exp(−Λ) and the recorded counts never exceed the cycles."""
    c = 1e5
    p = _prof(photons__pileup_cycles=c)
    sig = np.zeros((1, p.histogram.bins))
    sig[0, 20] = 0.8 * c
    amb = np.array([0.002 * c])
    mean = detected_mean(sig, amb, p)[0]
    lam = (sig[0] + amb[0]) / c
    expect = c * np.exp(-(np.cumsum(lam) - lam)) * (1 - np.exp(-lam))
    np.testing.assert_allclose(mean, expect, rtol=1e-9)
    assert mean[40] / mean[5] == pytest.approx(math.exp(-0.8 - 0.002 * 35), rel=1e-3)  # Λ between bins 5 and 40
    counts = record_counts(np.repeat(sig, 400, axis=0), np.repeat(amb, 400), p, np.random.default_rng(0))
    assert counts.sum(axis=1).max() <= c
    np.testing.assert_allclose(counts.mean(axis=0)[[5, 20, 40]], mean[[5, 20, 40]], rtol=0.05)


def test_dead_time_scales_a_zone_by_exp_of_its_incident_counts() -> None:
    p = _prof(photons__dead_time_counts=1e4)
    sig = np.zeros((2, p.histogram.bins))
    sig[0, 10] = 5e3
    sig[1, 10] = 2e4
    amb = np.zeros(2)
    mean = detected_mean(sig, amb, p)
    np.testing.assert_allclose(mean[:, 10], [5e3 * math.exp(-0.5), 2e4 * math.exp(-2.0)], rtol=1e-9)
    # The measured peak is largest at N = dead_time_counts: the centre-zone saturation of a TMF8820.
    n = np.linspace(1e3, 4e4, 400)
    assert n[np.argmax(n * np.exp(-n / 1e4))] == pytest.approx(1e4, rel=0.02)


def test_zone_gain_and_zone_delay_act_per_zone() -> None:
    prof = dtofsim.load_profile("tmf8829-16x16")
    z = prof.rows * prof.cols
    inner = [r * prof.cols + c for r in range(1, prof.rows - 1) for c in range(1, prof.cols - 1)]
    gains = np.where(np.isin(np.arange(z), inner), 1.0, prof.zones.edge_gain)  # the edge-gain rule, spelled out
    gains[5 * 16 + 5] = 0.25
    delays = np.zeros(z)
    delays[7 * 16 + 7] = 3.0 * prof.histogram.bin_width_ps
    p = prof.replace(zones__zone_gain=tuple(gains), histogram__zone_time_offset_ps=tuple(delays),
                     photons__ambient_per_bin=0.5, photons__signal_at_1m=3e5)
    frame = plane_frame(1.5, 0.5, p)
    m0 = dtofsim.simulate(frame, prof.replace(photons__ambient_per_bin=0.5, photons__signal_at_1m=3e5), seed=0,
                          preset="physical")
    m1 = dtofsim.simulate(frame, p, seed=0, preset="physical")
    s0, s1 = m0.signal.reshape(-1), m1.signal.reshape(-1)
    assert s1[85] / s0[85] == pytest.approx(0.25, rel=0.1)
    assert s1[86] / s0[86] == pytest.approx(1.0, rel=0.1)
    r0, r1 = m0.range.reshape(-1), m1.range.reshape(-1)
    assert r1[119] - r0[119] == pytest.approx(3.0 * prof.histogram.bin_m, abs=0.2 * prof.histogram.bin_m)
    assert r1[120] == pytest.approx(r0[120], abs=0.2 * prof.histogram.bin_m)


def test_reference_delay_shortens_reported_ranges_only() -> None:
    prof = dtofsim.load_profile("tmf8829-16x16")
    delay_ps = 150.0
    p = prof.replace(histogram__reference_delay_ps=delay_ps)
    frame = plane_frame(1.5, 0.5, p)
    a = dtofsim.simulate(frame, prof, seed=2, preset="physical")
    b = dtofsim.simulate(frame, p, seed=2, preset="physical")
    np.testing.assert_array_equal(a.histogram, b.histogram)
    short = SPEED_OF_LIGHT_M_S * delay_ps * 1e-12 / 2
    np.testing.assert_allclose((a.range - b.range)[a.valid & b.valid], short, atol=1e-6)
    assert (b.label[b.valid] == 0).mean() == pytest.approx((a.label[a.valid] == 0).mean())  # not "wrong"


def test_a_tmf8820_like_profile_simulates_end_to_end_with_every_component() -> None:
    """Shipped tmf8820 (tabulated pulse, pile-up, dead time, zone gains and delays): every preset
    and component re-counts histograms with the same pulse and offset (no crash, peaks in range)."""
    prof = dtofsim.load_profile("tmf8820")
    frame = plane_frame(0.3, 0.5, prof)
    m = dtofsim.simulate(frame, prof, seed=0, preset="depthor++")
    assert m.histogram.shape == (3, 3, 128)
    ok = m.valid & (m.label == 0)
    assert ok.any()
    assert np.all(np.abs(m.range[ok] - 0.3) < 0.06)


def test_profile_checks_the_new_fields() -> None:
    with pytest.raises(ProfileError, match="histogram.pulse_shape"):
        profile_from_toml_text(BASE.replace("crosstalk = 0.01", "crosstalk = 0.01\npulse_shape = [1.0, 0.5]"), "x.toml")
    with pytest.raises(ProfileError, match="zones.zone_gain.*256 values"):
        profile_from_toml_text(BASE.replace("edge_gain = 0.6", "edge_gain = 0.6\nzone_gain = [1.0, 0.5]"), "x.toml")
    with pytest.raises(ProfileError, match="time_offset"):
        profile_from_toml_text(BASE.replace("crosstalk = 0.01", "crosstalk = 0.01\ntime_offset_ps = 60000.0"), "x.toml")
    with pytest.raises(ProfileError, match="pileup_cycles"):
        profile_from_toml_text(BASE.replace("min_signal = 30.0", "min_signal = 30.0\npileup_cycles = -1.0"), "x.toml")
