"""dtofsim.metrics on hand-computed tiny examples (docs/METRICS.md)."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from dtofsim import metrics as M


def test_keys_exact_without_sparse():
    gt = np.full((3, 3), 2.0)
    assert tuple(M.compute(gt * 1.1, gt)) == M.KEYS


def test_uniform_ratio():
    gt = np.full((2, 3), 2.0)
    m = M.compute(gt * 1.1, gt)
    assert m["d1"] == m["d2"] == m["d3"] == 1.0
    assert m["rel"] == pytest.approx(0.1)
    assert m["rmse"] == pytest.approx(0.2)
    assert m["log10"] == pytest.approx(math.log10(1.1))
    assert m["silog"] == pytest.approx(0.0, abs=1e-5)  # a pure scale error is scale-invariant
    assert math.isnan(m["ewmae"])  # flat GT: no edge weight at all


def test_thresholds_rel_rmse_silog_by_hand():
    gt = np.ones((2, 2))
    pred = np.array([[1.0, 1.3], [1.6, 2.5]])
    m = M.compute(pred, gt)
    assert m["d1"] == 0.25  # only 1.0 < 1.25
    assert m["d2"] == 0.5  # 1.25^2 = 1.5625
    assert m["d3"] == 0.75  # 1.25^3 = 1.953
    assert m["rel"] == pytest.approx((0 + 0.3 + 0.6 + 1.5) / 4)
    assert m["rmse"] == pytest.approx(math.sqrt((0.09 + 0.36 + 2.25) / 4))
    e = np.log(pred.ravel())
    assert m["silog"] == pytest.approx(100 * math.sqrt(np.mean(e**2) - np.mean(e) ** 2))
    # the ratio is symmetric: under-prediction by the same factor gives the same δ
    assert M.compute(1 / pred, gt)["d1"] == 0.25


def test_valid_range_and_prediction_clip():
    gt = np.array([[0.0, 12.0, 5.0, 1e-4]])  # only 5.0 is valid
    pred = np.array([[3.0, 3.0, 20.0, 3.0]])  # 20 is clipped to 10
    m = M.compute(pred, gt)
    assert m["rmse"] == pytest.approx(5.0)
    assert m["rel"] == pytest.approx(1.0)
    pred2 = np.array([[3.0, 3.0, -1.0, 3.0]])  # negative clipped to 1e-3
    assert M.compute(pred2, gt)["rmse"] == pytest.approx(5.0 - 1e-3)


def test_per_image_then_mean():
    # image 0: one valid pixel with error 1; image 1: four valid pixels, error 0 on three, 4 on one
    gt = np.zeros((2, 2, 2))
    pred = np.zeros((2, 2, 2))
    gt[0, 0, 0], pred[0, 0, 0] = 2.0, 3.0
    gt[1], pred[1] = 2.0, 2.0
    pred[1, 1, 1] = 6.0
    m = M.compute(pred, gt)
    assert m["rmse"] == pytest.approx((1.0 + math.sqrt(16 / 4)) / 2)
    pooled = math.sqrt((1 + 16) / 5)
    assert m["rmse"] != pytest.approx(pooled)
    assert m["rel"] == pytest.approx((0.5 + 2.0 / 4) / 2)


def test_ewmae_by_hand():
    gt = np.array([[1.0, 2.0]])
    pred = np.array([[1.0, 1.0]])
    # R = [.5, 1], P = [.5, .5]; both pixels get G = (1 - e^-1)/4, so EWMAE = mean |R - P| = 0.25
    assert M.ewmae(pred, gt) == pytest.approx(0.25)
    assert M.compute(pred, gt)["ewmae"] == pytest.approx(0.25)
    # the weight sits on edges: an error far from the edge counts less than one on it
    gt3 = np.array([[1.0, 1.0, 1.0, 3.0]])
    off_edge = gt3.copy()
    off_edge[0, 0] = 1.5
    on_edge = gt3.copy()
    on_edge[0, 2] = 1.5
    assert M.ewmae(off_edge, gt3) == 0.0  # G = 0 at pixel 0 (no gradient around it)
    assert M.ewmae(on_edge, gt3) > 0.0


def test_ewmae_masks_invalid_neighbours():
    gt = np.array([[2.0, 2.0, 0.0, 4.0]])
    pred = gt.copy()
    pred[0, 3] = 3.0
    valid = gt > 0
    # the only gradients touch the hole, so with the mask there is no edge: NaN, not a fake edge
    assert math.isnan(M.ewmae(pred, gt, valid))


def test_mipi_terms_with_sparse():
    gt = np.array([[1.0, 2.0]])
    pred = np.array([[1.0, 1.0]])
    sparse = np.array([[1.25, 0.0]])  # one point; the output moved 0.25 away from it: RDS 0.2
    m = M.compute(pred, gt, sparse=sparse)
    assert m["rds"] == pytest.approx(0.2)
    assert m["rmae"] == pytest.approx(0.25)
    assert m["mipi"] == pytest.approx(1 - (1.8 * 0.25 + 0.6 * 0.25 + 3 * 0.2))


def test_rtsd_static_sequence():
    seq = np.array([[[2.0, 1.0]], [[2.0, 3.0]]])  # T=2, H=1, W=2
    assert M.rtsd(seq) == pytest.approx((0.0 + 1.0 / 2.0) / 2)
    with pytest.raises(ValueError, match="at least 2 frames"):
        M.rtsd(seq[:1])


def test_torch_and_shapes():
    gt = torch.full((2, 1, 3, 4), 2.0)
    m_t = M.compute(gt * 1.2, gt)
    m_n = M.compute((gt * 1.2)[:, 0].numpy(), gt[:, 0].numpy())
    assert m_t["rel"] == pytest.approx(0.2) and m_n["rel"] == pytest.approx(0.2)
    with pytest.raises(ValueError, match="pred shape"):
        M.compute(np.ones((3, 4)), np.ones((3, 5)))
    with pytest.raises(ValueError, match="must be"):
        M.compute(np.ones(5), np.ones(5))
