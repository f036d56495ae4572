"""The robust detector (`method="robust"`, docs/DETECTOR.md §6) and the method switch."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from sharedkit import needs_shared as needs_shared_data

from dtofsim.detect import DEFAULT_METHOD, METHODS, detect_anomalies
from dtofsim.detect.robust import fit_inverse_affine, grid_background
from dtofsim.detect.shards import detect_frame


def zone_scene(seed: int, rows: int = 30, cols: int = 40):
    """A 30×40 zone grid: a slanted wall with a box in front (a depth edge the prior also has),
    and a prior that is affine in inverse depth with a smooth ±10 % warp and 1 % noise."""
    rng = np.random.default_rng(np.random.SeedSequence([seed, rows * cols]))
    y, x = np.mgrid[0:rows, 0:cols]
    uv = np.stack([(x.ravel() + 0.5) / cols, (y.ravel() + 0.5) / rows], axis=1)
    d = 3.0 + 1.5 * uv[:, 0] + 0.5 * uv[:, 1]
    box = (np.abs(uv[:, 0] - 0.3) < 0.12) & (np.abs(uv[:, 1] - 0.6) < 0.15)
    d[box] = 1.6 + 0.2 * uv[box, 1]
    ph = rng.uniform(0, 2 * np.pi, 4)
    warp = 0.1 * (np.sin(2 * np.pi * uv[:, 0] + ph[0]) * np.cos(2 * np.pi * uv[:, 1] + ph[1])
                  + 0.5 * np.sin(3 * np.pi * uv[:, 1] + ph[2]))
    inv = (0.7 / d + 0.05) * np.exp(warp) * (1 + 0.01 * rng.standard_normal(d.size))
    return d, 1.0 / inv, uv, rng


def counts(mask, truth):
    tp = int((mask & truth).sum())
    return tp / max(int(mask.sum()), 1), tp / max(int(truth.sum()), 1), float((mask & ~truth).mean())


def test_default_of_the_function_is_still_the_paper():
    d, r, uv, _ = zone_scene(0)
    a = detect_anomalies(d, r, uv)
    b = detect_anomalies(d, r, uv, method="depthor++")
    np.testing.assert_array_equal(a.score, b.score)
    np.testing.assert_array_equal(a.mask, b.mask)
    assert a.params == b.params and "method" not in a.params
    assert METHODS == ("depthor++", "robust", "span") and DEFAULT_METHOD == "span"


def test_clean_frame_flags_almost_nothing():
    for seed in range(5):
        d, r, uv, _ = zone_scene(seed)
        res = detect_anomalies(d, r, uv, method="robust")
        assert res.mask.mean() <= 0.005, (seed, res.mask.sum())
        np.testing.assert_array_equal(res.mask, res.score > res.threshold)


def test_random_noise_points_are_found():
    d, r, uv, rng = zone_scene(1)
    bad = rng.random(d.size) < 0.10
    d[bad] = rng.uniform(0.3, 8.0, bad.sum())
    res = detect_anomalies(d, r, uv, method="robust")
    precision, recall, _ = counts(res.mask, bad)
    assert precision > 0.9 and recall > 0.8


def test_coherent_region_is_found_and_kept_apart():
    """A mirror-like patch (+0.8 m, coherent) on the wall: 2 % of the points."""
    d, r, uv, _ = zone_scene(2)
    patch = (np.abs(uv[:, 0] - 0.75) < 0.08) & (np.abs(uv[:, 1] - 0.3) < 0.1)
    d[patch] += 0.8
    res = detect_anomalies(d, r, uv, method="robust")
    precision, recall, fpr = counts(res.mask, patch)
    assert 0.015 < patch.mean() < 0.05
    assert recall > 0.8 and precision > 0.8 and fpr < 0.005
    paper = detect_anomalies(d, r, uv)  # no gate closes here, but Otsu takes far too much
    assert counts(paper.mask, patch)[0] < 0.5 * precision


def test_scale_and_affine_prior_invariance():
    d, r, uv, rng = zone_scene(3)
    bad = rng.random(d.size) < 0.05
    d[bad] = rng.uniform(0.3, 8.0, bad.sum())
    ref = detect_anomalies(d, r, uv, method="robust").mask
    # metres vs millimetres, and a prior with another unknown scale and shift in inverse depth
    assert (detect_anomalies(d * 1000, r, uv, method="robust").mask != ref).sum() <= 1
    r2 = 1.0 / (3.0 / r + 0.02)
    assert (detect_anomalies(d, r2, uv, method="robust").mask != ref).sum() <= 1


def test_sigma_widens_the_scale():
    d, r, uv, _ = zone_scene(4)
    d[600] *= 1.3
    assert detect_anomalies(d, r, uv, method="robust").mask[600]
    sigma = np.zeros_like(d)
    sigma[600] = 2.0  # a very uncertain return (metres): its 30 % error is within its own noise
    res = detect_anomalies(d, r, uv, method="robust", sigma=sigma)
    assert not res.mask[600] and res.params["uses_sigma"]


def test_deterministic():
    d, r, uv, _ = zone_scene(5)
    a = detect_anomalies(d, r, uv, method="robust")
    b = detect_anomalies(d.copy(), r.copy(), uv.copy(), method="robust")
    np.testing.assert_array_equal(a.score, b.score)


def test_documented_degenerate_results():
    rng = np.random.default_rng(0)
    uv = rng.uniform(0, 1, (50, 2))
    # all depths equal: nothing disagrees with its neighbours, nothing is flagged
    assert not detect_anomalies(np.full(50, 2.0), 1 + rng.random(50), uv, method="robust").mask.any()
    # a constant prior: the fit is a constant; an isolated wrong depth is still found
    d = np.full(50, 2.0) + 0.001 * rng.standard_normal(50)
    d[7] = 5.0
    res = detect_anomalies(d, np.full(50, 3.0), uv, method="robust")
    assert res.mask[7] and res.mask.sum() <= 2 and math.isnan(res.spearman)  # γ undefined
    # N = 3 runs (k shrinks to N − 1)
    assert detect_anomalies(np.array([1.0, 2, 3]), np.array([1.0, 2, 3]), uv[:3], method="robust").mask.shape == (3,)


@pytest.mark.parametrize(
    ("args", "kw", "match"),
    [
        ((np.ones(2), np.ones(2), np.zeros((2, 2))), {}, "at least 3"),
        ((np.ones(4), np.ones(3), np.zeros((4, 2))), {}, "rel_depth has 3"),
        ((np.ones(3), np.array([1.0, np.nan, 2.0]), np.zeros((3, 2))), {}, "rel_depth has 1 NaN"),
        ((np.ones(3), np.ones(3), np.zeros((4, 2))), {}, "uv must have shape"),
        ((np.ones(3), np.ones(3), np.zeros((3, 2))), {"sigma": np.ones(2)}, "sigma has 2"),
        ((np.ones(3), np.ones(3), np.zeros((3, 2))), {"sigma": -np.ones(3)}, "sigma must be >= 0"),
        ((np.ones(3), np.ones(3), np.zeros((3, 2))), {"sigma": np.full(3, np.nan)}, "sigma has 3 NaN"),
    ],
)
def test_bad_input(args, kw, match):
    with pytest.raises(ValueError, match=match):
        detect_anomalies(*args, method="robust", **kw)


def test_unknown_method():
    with pytest.raises(ValueError, match="method must be one of 'depthor\\+\\+', 'robust', 'span', got 'ransac'"):
        detect_anomalies(np.ones(3), np.ones(3), np.zeros((3, 2)), method="ransac")


def test_fit_recovers_an_exact_affine_prior_despite_outliers():
    rng = np.random.default_rng(1)
    d = rng.uniform(1, 5, 400)
    r = 1.0 / (2.0 / d - 0.1)  # 1/d = 0.5·(1/r) + 0.05
    d_bad = d.copy()
    d_bad[:60] = rng.uniform(1, 5, 60)
    e, s, b = fit_inverse_affine(d_bad, r)
    assert s == pytest.approx(0.5, rel=1e-6) and b == pytest.approx(0.05, abs=1e-7)
    assert np.abs(e[60:]).max() < 1e-9


def test_grid_background_follows_a_smooth_field_and_ignores_a_patch():
    rng = np.random.default_rng(2)
    uv = rng.uniform(0, 1, (4000, 2))
    field = 0.1 * uv[:, 0] - 0.05 * uv[:, 1]
    e = field.copy()
    patch = np.hypot(uv[:, 0] - 0.5, uv[:, 1] - 0.5) < 0.08
    e[patch] += 1.0
    bg = grid_background(e, uv)
    assert np.abs(bg - field)[~patch].max() < 0.02 and np.abs(bg - field)[patch].max() < 0.05


def test_shard_frame_defaults_to_the_default_method():
    d, r, uv, rng = zone_scene(6)
    bad = rng.random(d.size) < 0.05
    d[bad] = rng.uniform(0.3, 8.0, bad.sum())
    h, w = 300, 400  # zone centres land on integer pixels, where bilinear sampling is exact
    zone_uv = (uv * np.array([w, h])).reshape(30, 40, 2)
    inv = np.ones((h, w))
    inv[zone_uv[..., 1].round().astype(int), zone_uv[..., 0].round().astype(int)] = (1.0 / r).reshape(30, 40)
    zone_d = d.reshape(30, 40)
    valid = np.ones((30, 40), bool)
    got = detect_frame(zone_d, valid, zone_uv, inv)
    want = detect_anomalies(d, 1.0 / (1.0 / r), uv, method=DEFAULT_METHOD).mask
    np.testing.assert_array_equal(got.ravel(), want)
    paper = detect_frame(zone_d, valid, zone_uv, inv, method="depthor++")
    assert not np.array_equal(paper, got)


def test_cli_defaults_are_the_library_default():
    from dtofsim.cli.detect_cmd import detect
    from dtofsim.cli.eval_cmd import eval_

    for cmd in (detect, eval_):
        opt = next(p for p in cmd.params if p.name == "detect_method")
        assert opt.default == DEFAULT_METHOD and set(opt.type.choices) == set(METHODS)


def test_model_evaluation_defaults_to_the_default_method():
    import inspect

    from dtofsim.model.evaluate import detect_mask_sparse, evaluate

    assert inspect.signature(evaluate).parameters["detect_method"].default == DEFAULT_METHOD
    d, r, uv, rng = zone_scene(7)
    bad = np.zeros(d.size, bool)
    bad[rng.choice(d.size, 30, replace=False)] = True
    d[bad] = rng.uniform(0.3, 8.0, bad.sum())
    h, w = 300, 400  # one point per zone, at integer pixels (detect_mask_sparse reads the map's pixels)
    xs, ys = (uv[:, 0] * w).astype(int), (uv[:, 1] * h).astype(int)
    sparse = np.zeros((h, w))
    sparse[ys, xs] = d
    inv = np.ones((h, w))
    inv[ys, xs] = 1.0 / r
    out, k = detect_mask_sparse(sparse, inv)
    removed = (sparse > 0) & (out == 0)
    assert k == removed.sum() and removed[ys[bad], xs[bad]].mean() > 0.8 and k < 1.2 * bad.sum()
    _, k_paper = detect_mask_sparse(sparse, inv, "depthor++")
    assert k_paper != k


SHARED = Path(__file__).resolve().parents[2] / "shared" / "data"


@pytest.mark.shared_data
@needs_shared_data()
def test_real_structured_light_depth_clean_and_with_noise():
    """Real PrimeSense depth (Redwood, 5 frames) as the scene, l515-30x40, the synthetic prior."""
    import dtofsim
    from dtofsim import datasets
    from dtofsim.mde import load, relative_from_inverse, sample_at_uv

    ds = datasets.open("redwood-sample", Path(__file__).resolve().parents[1] / "datasets.toml")
    prior = load("synthetic")
    flagged: dict[str, dict] = {"robust": {}, "depthor++": {}}
    for comps in ((), ("ra",)):
        tp = fp = fn = tn = 0
        paper_fp = 0
        for i in range(len(ds)):
            f = ds[i]
            inv = prior.predict(f, np.random.default_rng(np.random.SeedSequence([0, i])))[0]
            m = dtofsim.simulate(f, "l515-30x40", seed=0, sample_id=i, preset="physical",
                                 components=set(comps), keep_histogram=False)
            pts = m.valid & np.isfinite(m.depth) & (m.depth > 0)
            uv_px = m.uv[pts].astype(np.float64)
            d, truth = m.depth[pts].astype(np.float64), m.wrong[pts]
            r = relative_from_inverse(sample_at_uv(inv, uv_px))
            uv = uv_px / np.array([f.width, f.height])
            mask = detect_anomalies(d, r, uv, method="robust",
                                    sigma=np.nan_to_num(m.sigma[pts].astype(np.float64))).mask
            tp, fp = tp + int((mask & truth).sum()), fp + int((mask & ~truth).sum())
            fn, tn = fn + int((~mask & truth).sum()), tn + int((~mask & ~truth).sum())
            paper_fp += int((detect_anomalies(d, r, uv).mask & ~truth).sum())
        flagged["robust"][comps] = (tp, fp, fn, tn)
        flagged["depthor++"][comps] = paper_fp
    tp, fp, fn, tn = flagged["robust"][()]
    assert fp / (fp + tn) < 0.015 and fp < 0.1 * flagged["depthor++"][()]  # 1.0 % vs 23 % measured
    tp, fp, fn, tn = flagged["robust"][("ra",)]
    assert tp / (tp + fn) > 0.9 and tp / (tp + fp) > 0.8
