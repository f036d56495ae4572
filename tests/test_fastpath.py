"""The simulator's fast kernels give exactly what their plain forms give (issue 21's speed work).

Each fast path here replaced a plainer numpy or scipy form; the plain form is written out below
as the reference, and the two must agree bit for bit on random inputs (tests/test_golden.py pins
the whole simulator the same way)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.ndimage import gaussian_filter1d

from dtofsim.sim.arrays import nan_to
from dtofsim.sim.geometry import normal_components, normals_from_depth
from dtofsim.sim.histogram import gaussian_rows
from dtofsim.sim.noise import shift_returns
from dtofsim.sim.peaks import _filtered


def _shift_reference(returns: np.ndarray, shift_m: np.ndarray, bin_m: float) -> np.ndarray:
    """Zone by zone: out[j] = (1 − f)·in[j − k] + f·in[j − k − 1], zero outside the histogram."""
    z, b = returns.shape
    out = np.zeros((z, b))
    for i in range(z):
        s = shift_m[i] / bin_m
        k = int(np.floor(s))
        f = s - k
        for j in range(b):
            a = returns[i, j - k] if 0 <= j - k < b else 0.0
            a1 = returns[i, j - k - 1] if 0 <= j - k - 1 < b else 0.0
            out[i, j] = (1.0 - f) * a + f * a1
    return out


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_shift_returns_matches_the_zone_by_zone_form(seed: int) -> None:
    rng = np.random.default_rng(seed)
    z, b = int(rng.integers(1, 40)), int(rng.integers(2, 70))
    returns = rng.random((z, b)) * (rng.random((z, b)) > 0.5)
    bin_m = 0.0375
    shift = rng.normal(0.0, 0.05, z)
    shift[: z // 4] = rng.uniform(-2.5, 2.5, z // 4) * b * bin_m  # past either end too
    np.testing.assert_array_equal(shift_returns(returns, shift, bin_m), _shift_reference(returns, shift, bin_m))


@pytest.mark.parametrize("mode", ["constant", "nearest"])
def test_gaussian_rows_is_scipys_gaussian_filter1d(mode: str) -> None:
    rng = np.random.default_rng(5)
    for _ in range(60):
        z, b = int(rng.integers(1, 200)), int(rng.integers(1, 160))
        sigma, truncate = float(rng.uniform(0.3, 6.0)), float(rng.choice([3.0, 4.0]))
        for a in ((rng.poisson(rng.uniform(0.1, 80), (z, b)) * rng.uniform(0.5, 3)).astype(np.float32),
                  rng.random((z, b))):  # float32 (OpenCV) and float64 (scipy) paths
            want = gaussian_filter1d(a, sigma, axis=-1, mode=mode, truncate=truncate)
            got = gaussian_rows(a, sigma, mode, truncate)
            assert got.dtype == want.dtype
            np.testing.assert_array_equal(got, want)


def test_ambient_floor_is_the_mean_outside_the_peak_window() -> None:
    import dtofsim

    prof = dtofsim.load_profile("vl53l5cx")
    rng = np.random.default_rng(3)
    b = prof.histogram.bins
    lam = np.full((50, b), 4.0)
    lam[np.arange(50), rng.integers(0, b, 50)] += 300.0  # peaks anywhere, edges included
    counts = rng.poisson(lam).astype(np.float32)
    _, filt, top, floor, _, window = _filtered(counts, prof)
    half = int(np.ceil(window))
    for i in range(50):
        lo, hi = max(top[i] - half, 0), min(top[i] + half, b - 1)
        outside = np.r_[counts[i, :lo], counts[i, hi + 1 :]]
        want = outside.mean(dtype=np.float64) if outside.size else counts[i].mean(dtype=np.float64)
        assert floor[i] == pytest.approx(want, rel=1e-12)


def test_normal_components_match_the_central_difference_formula() -> None:
    rng = np.random.default_rng(7)
    h, w = 30, 41
    depth = (1.0 + rng.random((h, w))).astype(np.float32)
    k = np.array([[50.0, 0, 20.0], [0, 52.0, 14.5], [0, 0, 1]])
    pix = rng.integers(0, h * w, 500)
    pix[:4] = [0, w - 1, (h - 1) * w, h * w - 1]  # corners
    ys, xs = np.divmod(pix, w)
    left, right = np.where(xs > 0, pix - 1, pix), np.where(xs < w - 1, pix + 1, pix)
    up, down = np.where(ys > 0, pix - w, pix), np.where(ys < h - 1, pix + w, pix)
    flat = depth.reshape(-1)
    zu = (flat[right] - flat[left]) / np.maximum(right - left, 1)
    zv = (flat[down] - flat[up]) / np.maximum((down - up) // w, 1)
    n = np.stack([k[0, 0] * zu, k[1, 1] * zv, -(flat[pix] + (xs - k[0, 2]) * zu + (ys - k[1, 2]) * zv)], axis=1)
    want = n / np.sqrt((n * n).sum(axis=1))[:, None]
    np.testing.assert_array_equal(np.stack(normal_components(depth, k, pix), axis=1), want)
    np.testing.assert_array_equal(normals_from_depth(depth, k, pix), want)


def test_nan_to_replaces_nan_only() -> None:
    a = np.array([1.0, np.nan, np.inf, -np.inf, -2.0], np.float32)
    out = nan_to(a, 0.5)
    assert out.dtype == np.float32
    np.testing.assert_array_equal(out, np.array([1.0, 0.5, np.inf, -np.inf, -2.0], np.float32))


def test_sample_streams_are_numpys_stage_generators() -> None:
    import random

    from dtofsim.seeds import SEED_LIMIT, SIM_STAGES, stage_rng
    from dtofsim.seedstreams import SampleStreams

    pick = random.Random(11)
    pairs = [(0, 0), (0, 1), (1, 0), (SEED_LIMIT - 1, SEED_LIMIT - 1), (2**32, 2**32 - 1)]
    pairs += [(pick.randrange(SEED_LIMIT), pick.randrange(SEED_LIMIT)) for _ in range(60)]
    pairs += [(pick.randrange(50), pick.randrange(5000)) for _ in range(60)]
    for seed, sample_id in pairs:
        streams = SampleStreams(seed, sample_id)
        for stage in SIM_STAGES:
            want = stage_rng(np.random.SeedSequence([seed, sample_id]), stage)
            got = streams[stage]
            assert got.bit_generator.state == want.bit_generator.state, (seed, sample_id, stage)
            np.testing.assert_array_equal(got.random(4), want.random(4))
    assert streams["physics"] is streams["physics"]  # one generator per stage and sample
    with pytest.raises(ValueError, match="seed"):
        SampleStreams(-1, 0)


def test_compiled_ranks_are_the_sort_and_search_ranks() -> None:
    from dtofsim.detect.ranks import average_ranks

    def plain(x: np.ndarray) -> np.ndarray:
        srt = np.sort(x)
        return (np.searchsorted(srt, x, side="left") + np.searchsorted(srt, x, side="right") + 1) / 2.0

    rng = np.random.default_rng(9)
    cases = [np.array([]), np.array([3.0]), np.full(7, 2.0), np.array([1.0, np.nan, 2.0, np.nan, 1.0, -0.0, 0.0]),
             np.array([np.inf, -np.inf, 1.0, np.inf]), rng.random(1200)]
    for _ in range(100):
        n = int(rng.integers(0, 200))
        x = np.round(rng.normal(size=n) * rng.integers(1, 20))  # many ties
        x[rng.random(n) < 0.05] = np.nan
        cases.append(x)
    for x in cases:
        np.testing.assert_array_equal(average_ranks(x), plain(x))
