"""The span detector (`method="span"`, docs/DETECTOR.md §7): kernel = reference, and what it must keep."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.spatial import cKDTree
from span_reference import span_reference
from test_detect_robust import counts, zone_scene

from dtofsim.detect import DEFAULT_METHOD, detect_anomalies
from dtofsim.detect import span as S


def span(d, r, uv, sigma=None):
    return detect_anomalies(d, r, uv, method="span", sigma=sigma)


def test_is_the_default_and_documents_its_constants():
    assert DEFAULT_METHOD == "span"
    d, r, uv, _ = zone_scene(0)
    res = span(d, r, uv)
    assert res.params["method"] == "span" and res.threshold == S.C == 4.0
    assert {k: res.params[k] for k in S.SPAN_PARAMS} == S.SPAN_PARAMS
    np.testing.assert_array_equal(res.mask, res.score > res.threshold)
    assert math.isnan(res.t_otsu) and math.isnan(res.gate_weight)


@pytest.mark.parametrize("n", [3, 9, 10, 57, 1200, 3001])
def test_neighbours_equal_a_kd_tree(n):
    rng = np.random.default_rng(n)
    uv = rng.uniform(0, 1, (n, 2)) * np.array([1.0, 0.3])  # a wide, flat cloud too
    k = min(8, n - 1)
    got = S._knn(uv[:, 0].copy(), uv[:, 1].copy(), k)
    want = cKDTree(uv).query(uv, k=k + 1)[1][:, 1:]
    np.testing.assert_array_equal(got, want)


def test_neighbours_on_a_line_and_on_one_point():
    x = np.linspace(0, 1, 20)
    got = S._knn(x.copy(), np.zeros(20), 4)
    assert set(got[0]) == {1, 2, 3, 4} and set(got[10]) == {8, 9, 11, 12}
    same = S._knn(np.zeros(5), np.zeros(5), 4)  # all coincident: the other four, by index
    np.testing.assert_array_equal(same, [[1, 2, 3, 4], [0, 2, 3, 4], [0, 1, 3, 4], [0, 1, 2, 4], [0, 1, 2, 3]])


@pytest.mark.parametrize("n", [1, 2, 3, 8, 9, 100, 101])
def test_selection_median_equals_numpy(n):
    rng = np.random.default_rng(n)
    for a in (rng.standard_normal(n), rng.integers(0, 3, n).astype(float)):  # ties too
        assert S._median(a) == np.median(a)
        assert S._mad(a) == pytest.approx(1.4826 * np.median(np.abs(a - np.median(a))), abs=0)


def _scenes():
    for seed in range(6):
        d, r, uv, rng = zone_scene(seed)
        uv = uv + rng.uniform(-0.002, 0.002, uv.shape)  # no ties between neighbour distances
        if seed % 3 == 1:  # random noise
            bad = rng.random(d.size) < 0.08
            d[bad] = rng.uniform(0.3, 8.0, bad.sum())
        if seed % 3 == 2:  # a far patch, and per-point σ
            patch = (np.abs(uv[:, 0] - 0.7) < 0.1) & (np.abs(uv[:, 1] - 0.3) < 0.1)
            d[patch] *= 1.4
        sigma = 0.01 * d if seed % 2 else None
        yield d, r, uv, sigma


def test_kernel_equals_the_numpy_reference():
    for d, r, uv, sigma in _scenes():
        res = span(d, r, uv, sigma)
        mask, score, z = span_reference(d, r, uv, sigma)
        np.testing.assert_array_equal(res.mask, mask)
        np.testing.assert_allclose(res.score, score, rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(res.global_term, z, rtol=1e-9, atol=1e-9)


def test_clean_frames_and_clean_depth_edges_are_left_alone():
    for seed in range(5):
        d, r, uv, _ = zone_scene(seed)  # a box in front of a wall: a depth edge the prior blurs
        assert span(d, r, uv).mask.mean() <= 0.005, seed
    d, r, uv, _ = zone_scene(5)
    # the prior's edge of the box displaced by one zone to the right: a band of disagreement
    # one zone wide, which is the prior's error, not the sensor's
    box = (np.abs(uv[:, 0] - 0.3) < 0.12) & (np.abs(uv[:, 1] - 0.6) < 0.15)
    shifted = (np.abs(uv[:, 0] - 0.3 - 1 / 40) < 0.12) & (np.abs(uv[:, 1] - 0.6) < 0.15)
    r2 = r.copy()
    wall = 3.0 + 1.5 * uv[:, 0] + 0.5 * uv[:, 1]
    r2[box & ~shifted] *= wall[box & ~shifted] / d[box & ~shifted]
    r2[shifted & ~box] *= (1.6 + 0.2 * uv[shifted & ~box, 1]) / d[shifted & ~box]
    assert (box != shifted).sum() >= 10
    assert span(d, r2, uv).mask.sum() <= 2


def test_isolated_points_are_found():
    d, r, uv, rng = zone_scene(1)
    bad = rng.random(d.size) < 0.10
    d[bad] = rng.uniform(0.3, 8.0, bad.sum())
    precision, recall, _ = counts(span(d, r, uv).mask, bad)
    assert precision > 0.9 and recall > 0.8


def _glass(seed: int, blend: bool):
    """A glass object in front of the wall, 4×5 zones; the sensor reads the wall behind it, and
    with `blend` its outline zones read halfway between object and wall (mixed returns). The
    prior sees the object (the exact surface, affine in inverse depth, 1 % noise)."""
    d, r, uv, rng = zone_scene(seed)
    wall = 3.0 + 1.5 * uv[:, 0] + 0.5 * uv[:, 1]
    truth_d = d.copy()
    obj = (np.abs(uv[:, 0] - 0.75) < 0.06) & (np.abs(uv[:, 1] - 0.35) < 0.09)
    truth_d[obj] = 2.2
    inv = (0.7 / truth_d + 0.05) * (1 + 0.01 * rng.standard_normal(d.size))
    read = d.copy()
    read[obj] = wall[obj]
    if blend:
        rim = ~obj & (np.abs(uv[:, 0] - 0.75) < 0.06 + 1 / 40) & (np.abs(uv[:, 1] - 0.35) < 0.09 + 1 / 30)
        read[rim] = 0.5 * (wall[rim] + 2.2)
        obj = obj | rim
    return read, 1.0 / inv, uv, obj


@pytest.mark.parametrize("blend", [False, True])
def test_a_glass_object_read_as_the_wall_behind_it_is_found(blend):
    """The issue's case: the step at the outline is the prior's (it sees the object), the sensor's
    surface is continuous (or blends); robust rejects such a cluster, span finds it."""
    d, r, uv, obj = _glass(3, blend)
    precision, recall, fpr = counts(span(d, r, uv).mask, obj)
    assert recall > 0.8 and precision > 0.9 and fpr < 0.005
    assert counts(detect_anomalies(d, r, uv, method="robust").mask, obj)[1] < 0.6  # 0.00 / 0.52 measured


def test_a_smooth_prior_bump_is_not_a_cluster():
    """A prior error that fades out (a bump of ±25 % over a fifth of the image) has no quiet outline."""
    d, r, uv, _ = zone_scene(4)
    bump = 0.25 * np.exp(-((uv[:, 0] - 0.8) ** 2 + (uv[:, 1] - 0.2) ** 2) / (2 * 0.1**2))
    assert span(d, r * np.exp(bump), uv).mask.mean() < 0.01


def test_scale_and_affine_prior_invariance():
    d, r, uv, rng = zone_scene(3)
    bad = rng.random(d.size) < 0.05
    d[bad] = rng.uniform(0.3, 8.0, bad.sum())
    ref = span(d, r, uv).mask
    assert (span(d * 1000, r, uv).mask != ref).sum() <= 1
    assert (span(d, 1.0 / (3.0 / r + 0.02), uv).mask != ref).sum() <= 1


def test_sigma_widens_the_scale():
    d, r, uv, _ = zone_scene(4)
    d[600] *= 1.3
    assert span(d, r, uv).mask[600]
    sigma = np.zeros_like(d)
    sigma[600] = 2.0
    res = span(d, r, uv, sigma)
    assert not res.mask[600] and res.params["uses_sigma"]


def test_a_large_far_region_is_found():
    """A third of the frame reads a far surface (a large mirror): the inlier-only background and
    the guarded fit keep the rest as the reference (robust finds none of it)."""
    d, r, uv, _ = zone_scene(2)
    mirror = uv[:, 0] < 0.35
    d2 = d.copy()
    d2[mirror] = 7.5 + 0.5 * uv[mirror, 1]
    res = span(d2, r, uv)
    precision, recall, _ = counts(res.mask, mirror)
    assert res.params["fit_scale"] > 0 and precision > 0.95 and recall > 0.9
    assert counts(detect_anomalies(d2, r, uv, method="robust").mask, mirror)[1] < 0.1


def test_deterministic_and_degenerate_inputs():
    d, r, uv, _ = zone_scene(5)
    a, b = span(d, r, uv), span(d.copy(), r.copy(), uv.copy())
    np.testing.assert_array_equal(a.score, b.score)
    rng = np.random.default_rng(0)
    uv = rng.uniform(0, 1, (50, 2))
    # all depths equal: nothing is isolated, and a lone point where only the prior stands out is
    # not a cluster (fewer than 3 points)
    assert not span(np.full(50, 2.0), 1 + rng.random(50), uv).mask.any()
    d = np.full(50, 2.0) + 0.001 * rng.standard_normal(50)
    d[7] = 5.0
    res = span(d, np.full(50, 3.0), uv)  # a constant prior: the fit is a constant
    assert res.mask[7] and res.mask.sum() <= 2 and math.isnan(res.spearman)
    for n in (3, 4, 9):
        assert span(np.arange(1.0, n + 1), np.arange(1.0, n + 1), uv[:n]).mask.shape == (n,)


@pytest.mark.parametrize(
    ("args", "kw", "match"),
    [
        ((np.ones(2), np.ones(2), np.zeros((2, 2))), {}, "at least 3"),
        ((np.ones(3), np.array([1.0, np.nan, 2.0]), np.zeros((3, 2))), {}, "rel_depth has 1 NaN"),
        ((np.ones(3), np.ones(3), np.zeros((3, 2))), {"sigma": -np.ones(3)}, "sigma must be >= 0"),
    ],
)
def test_bad_input(args, kw, match):
    with pytest.raises(ValueError, match=match):
        detect_anomalies(*args, method="span", **kw)
