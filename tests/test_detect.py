"""The scalable detector equals the paper's N×N formulas (DEPTHOR++ §III-C) and handles edge cases."""

from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.stats
from hypothesis import given, settings
from hypothesis import strategies as st

from dtofsim.detect.base import average_ranks
from dtofsim.detect.method import (
    detect_anomalies,
    gated_threshold,
    otsu_threshold,
    spearman_rank,
    topk_threshold,
)
from dtofsim.detect.terms import global_rank_term, global_rank_term_from_ranks, region_term


def naive_terms(d, r, uv, delta=0.5, alpha=15.0, eps=1e-6):
    """The paper's formulation, literally, with N×N matrices."""
    n = len(d)
    g_abs = np.sign(d[:, None] - d[None, :]).sum(1) / n
    g_rel = np.sign(r[:, None] - r[None, :]).sum(1) / n
    g = np.tanh(np.abs(g_abs - g_rel) / delta)
    v_abs = np.abs(d[:, None] - d[None, :]) / (d[:, None] + d[None, :] + eps)
    v_rel = np.abs(r[:, None] - r[None, :]) / (r[:, None] + r[None, :] + eps)
    w = np.exp(-alpha * np.sqrt(((uv[:, None, :] - uv[None, :, :]) ** 2).sum(-1)))
    s = (w * np.abs(v_abs - v_rel)).sum(1) / n
    return g, s


def naive_otsu(a):
    """Brute force: every split between distinct values, between-class variance by definition."""
    vals = np.unique(a)
    best, best_t = -1.0, vals[0]
    for t in vals[:-1]:
        lo, hi = a[a <= t], a[a > t]
        var = len(lo) * len(hi) / len(a) ** 2 * (lo.mean() - hi.mean()) ** 2
        if var > best + 1e-15:
            best, best_t = var, t
    return float(best_t)


def make_points(n, seed, frac_bad=0.1, ties=False):
    rng = np.random.default_rng(np.random.SeedSequence([seed, n]))
    uv = rng.uniform(0, 1, (n, 2))
    d = 1.0 + 2.0 * uv[:, 0] + 0.5 * np.sin(6 * uv[:, 1])
    if ties:
        d = np.round(d, 1)
    inv = 1.0 / d * (1 + 0.02 * rng.standard_normal(n))
    r = 1.0 / (0.7 * inv + 0.05)  # MDE-like affine error in inverse depth
    bad = rng.random(n) < frac_bad
    d = d.copy()
    d[bad] = rng.uniform(0.2, 4.0, bad.sum())
    return d, r, uv, bad


@pytest.mark.parametrize("n", [3, 7, 64, 65, 300, 2100])
def test_terms_equal_naive(n):
    d, r, uv, _ = make_points(n, 1)
    g, s = naive_terms(d, r, uv)
    res = detect_anomalies(d, r, uv)
    np.testing.assert_allclose(res.global_term, g, rtol=0, atol=1e-15)
    np.testing.assert_allclose(res.region_term, s, rtol=1e-12, atol=1e-16)
    np.testing.assert_allclose(res.score, g + s, rtol=1e-12, atol=1e-15)


def test_global_term_ties_follow_sgn():
    d = np.array([1.0, 1.0, 2.0, 2.0, 2.0, 0.5])
    # sgn(0) = 0: equal values neither add nor subtract, the point itself included.
    expect = np.sign(d[:, None] - d[None, :]).sum(1) / len(d)
    np.testing.assert_array_equal(global_rank_term(d), expect)
    np.testing.assert_array_equal(global_rank_term(np.ones(5)), np.zeros(5))


@settings(max_examples=40, deadline=None)
@given(st.lists(st.integers(0, 6), min_size=3, max_size=40), st.integers(0, 2**16))
def test_terms_with_heavy_ties_property(levels, seed):
    rng = np.random.default_rng(seed)
    n = len(levels)
    d = 0.5 + np.asarray(levels, float)
    r = 0.5 + rng.integers(0, 4, n).astype(float)
    uv = np.round(rng.uniform(0, 1, (n, 2)), 1)  # coincident points too
    g, s = naive_terms(d, r, uv)
    res = detect_anomalies(d, r, uv)
    np.testing.assert_allclose(res.global_term, g, atol=1e-15)
    np.testing.assert_allclose(res.region_term, s, rtol=1e-12, atol=1e-16)


def test_threads_and_float32():
    d, r, uv, _ = make_points(700, 2)
    _, s = naive_terms(d, r, uv)
    np.testing.assert_allclose(region_term(d, r, uv, threads=2), s, rtol=1e-12)
    np.testing.assert_allclose(region_term(d, r, uv, dtype="float32"), s, rtol=2e-5, atol=1e-9)


def test_torch_backend_on_cpu_matches():
    pytest.importorskip("torch")
    d, r, uv, _ = make_points(500, 3)
    ref = detect_anomalies(d, r, uv)
    res = detect_anomalies(d, r, uv, backend="torch", device="cpu")
    np.testing.assert_allclose(res.region_term, ref.region_term, rtol=1e-12)
    np.testing.assert_array_equal(res.mask, ref.mask)
    res32 = detect_anomalies(d, r, uv, backend="torch", device="cpu", dtype="float32")
    np.testing.assert_allclose(res32.region_term, ref.region_term, rtol=2e-5, atol=1e-9)


@pytest.mark.parametrize("tol", [1e-6, 1e-3, 1e-1])
def test_truncated_kernel_error_bound(tol):
    d, r, uv, _ = make_points(900, 4)
    exact = region_term(d, r, uv, alpha=40.0)
    trunc = region_term(d, r, uv, tol=tol, alpha=40.0)
    err = np.abs(trunc - exact)
    assert err.max() < tol
    assert (trunc <= exact + 1e-15).all()  # only non-negative terms are dropped
    if tol >= 1e-3:
        assert err.max() > 0  # the truncation really dropped something


def test_otsu_exact_matches_brute_force():
    rng = np.random.default_rng(5)
    for _ in range(20):
        a = np.concatenate([rng.normal(0, 1, 50), rng.normal(4, 0.5, rng.integers(1, 30))])
        a = np.round(a, 2)
        assert otsu_threshold(a) == naive_otsu(a)


def otsu_numpy(a: np.ndarray) -> float:
    """The numpy form of the exact Otsu (np.unique and cumulative sums), which the compiled pass
    of `otsu_threshold` replaces term for term."""
    vals, counts = np.unique(a, return_counts=True)
    if vals.size == 1:
        return float(vals[0])
    n = a.size
    centre = float(np.mean(a))
    c0 = np.cumsum(counts)[:-1].astype(np.float64)
    s0 = np.cumsum((vals - centre) * counts)[:-1]
    total = s0[-1] + (vals[-1] - centre) * counts[-1]
    c1 = n - c0
    mu0 = s0 / c0
    mu1 = (total - s0) / c1
    between = (c0 / n) * (c1 / n) * (mu0 - mu1) ** 2
    return float(vals[int(np.argmax(between))])


@settings(max_examples=60, deadline=None)
@given(st.integers(1, 400), st.integers(0, 3), st.integers(0, 2**16))
def test_compiled_otsu_is_the_numpy_form_bit_for_bit(n, kind, seed):
    rng = np.random.default_rng(seed)
    a = [rng.random(n), rng.integers(0, 5, n).astype(float), rng.normal(1e6, 1e-3, n),
         np.concatenate([rng.exponential(1.0, n), np.zeros(3), -np.zeros(2)])][kind]
    assert otsu_threshold(a) == otsu_numpy(a)


@settings(max_examples=60, deadline=None)
@given(st.lists(st.integers(0, 6), min_size=1, max_size=60))
def test_global_term_from_ranks_is_the_sign_sum(levels):
    x = 0.5 + np.asarray(levels, float)
    expect = np.sign(x[:, None] - x[None, :]).sum(1) / x.size
    np.testing.assert_array_equal(global_rank_term_from_ranks(average_ranks(x)), expect)
    np.testing.assert_array_equal(global_rank_term(x), expect)


def test_otsu_constant_and_two_values():
    assert otsu_threshold(np.full(10, 0.3)) == 0.3
    assert otsu_threshold(np.array([0.0, 0.0, 1.0])) == 0.0
    with pytest.raises(ValueError, match="NaN"):
        otsu_threshold(np.array([0.0, np.nan]))


def test_spearman_matches_scipy():
    rng = np.random.default_rng(6)
    for ties in (False, True):
        x = rng.normal(size=200)
        y = x + rng.normal(size=200)
        if ties:
            x, y = np.round(x), np.round(y)
        ref = scipy.stats.spearmanr(x, y).statistic
        assert spearman_rank(x, y) == pytest.approx(ref, abs=1e-12)
    assert math.isnan(spearman_rank(np.ones(5), np.arange(5.0)))


def test_topk_threshold():
    a = np.arange(100.0)
    assert topk_threshold(a, 0.04) == 96.0  # 4th largest
    assert topk_threshold(a[:20], 0.04) == 19.0  # floor(0.8) = 0 -> the largest


def test_gate_branches():
    assert gated_threshold(0.96, 1.0, 2.0) == (math.inf, pytest.approx(1 / (1 + math.exp(-40 * 0.06))))
    t, w = gated_threshold(0.9, 1.0, 2.0)
    assert w == pytest.approx(0.5) and t == pytest.approx(1.5)
    assert gated_threshold(0.85, 1.0, 2.0)[0] == 1.0  # 0.85 is the Otsu branch (γ ≤ 0.85)
    assert gated_threshold(0.5, 1.0, 2.0)[0] == 1.0
    assert gated_threshold(math.nan, 1.0, 2.0)[0] == 1.0


def test_detection_flags_injected_anomalies():
    d, r, uv, bad = make_points(1200, 7, frac_bad=0.15)
    res = detect_anomalies(d, r, uv)
    assert res.spearman < 0.85 and res.threshold == res.t_otsu
    tp = (res.mask & bad).sum()
    assert tp / bad.sum() > 0.6 and tp / res.mask.sum() > 0.7
    np.testing.assert_array_equal(res.mask, res.score > res.threshold)


def test_clean_data_gate_flags_nothing():
    d, r, uv, _ = make_points(1200, 8, frac_bad=0.0)
    res = detect_anomalies(d, r, uv)
    assert res.spearman > 0.95 and res.threshold == math.inf and not res.mask.any()


def test_constant_depths_documented_result():
    rng = np.random.default_rng(9)
    uv = rng.uniform(0, 1, (50, 2))
    res = detect_anomalies(np.full(50, 2.0), 1 + rng.random(50), uv)
    assert math.isnan(res.spearman) and res.threshold == res.t_otsu
    res = detect_anomalies(np.full(50, 2.0), np.full(50, 3.0), uv)  # every score equal
    assert not res.mask.any()


@pytest.mark.parametrize(
    ("args", "match"),
    [
        ((np.ones(2), np.ones(2), np.zeros((2, 2))), "at least 3"),
        ((np.ones(4), np.ones(3), np.zeros((4, 2))), "rel_depth has 3"),
        ((np.array([1.0, np.nan, 2.0]), np.ones(3), np.zeros((3, 2))), "NaN"),
        ((np.array([1.0, 0.0, 2.0]), np.ones(3), np.zeros((3, 2))), "depth must be > 0"),
        ((np.ones(3), -np.ones(3), np.zeros((3, 2))), "1/inverse_depth"),
        ((np.ones(3), np.ones(3), np.zeros((3, 3))), "uv must have shape"),
        ((np.ones((3, 1)), np.ones(3), np.zeros((3, 2))), "1-D"),
    ],
)
def test_bad_input(args, match):
    with pytest.raises(ValueError, match=match):
        detect_anomalies(*args)


def test_bad_backend():
    d, r, uv, _ = make_points(10, 0)
    with pytest.raises(ValueError, match="backend"):
        detect_anomalies(d, r, uv, backend="jax")


@pytest.mark.parametrize(("backend", "threads"), [("numba", 1), ("numba", 2), ("numpy", 1), ("numpy", 2)])
def test_cpu_backends_equal_naive(backend, threads):
    from dtofsim.detect import kernel as detect_kernel

    if backend == "numba" and not detect_kernel.available():
        pytest.skip("numba not installed")
    d, r, uv, _ = make_points(777, 5)
    g, s = naive_terms(d, r, uv)
    res = detect_anomalies(d, r, uv, backend=backend, threads=threads)
    np.testing.assert_allclose(res.region_term, s, rtol=1e-12, atol=1e-16)
    r32 = detect_anomalies(d, r, uv, backend=backend, threads=threads, dtype="float32")
    np.testing.assert_allclose(r32.region_term, s, rtol=1e-5, atol=1e-9)
    np.testing.assert_array_equal(r32.mask, res.mask)


def test_fused_exponential_matches_libm():
    from dtofsim.detect import kernel as detect_kernel

    if not detect_kernel.available():
        pytest.skip("numba not installed")
    a = np.linspace(0.0, 64.0, 4001)
    got = np.array([detect_kernel._exp_neg(v) for v in a])
    np.testing.assert_allclose(got, np.exp(-a), rtol=5e-14, atol=0)
