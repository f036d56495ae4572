"""Ground truth for detectors without simulator labels (`dtofsim.detect.truth`, docs/DETECTOR.md §8)."""

from __future__ import annotations

import numpy as np
import pytest

import dtofsim
from dtofsim.detect.truth import CAUSES, exposable, misleading, point_truth, wrong_against
from dtofsim.materials import MATERIALS


def test_wrong_is_beyond_3cm_or_5_percent():
    gt = np.array([0.4, 0.4, 2.0, 2.0, 1.0, np.nan])
    d = np.array([0.429, 0.431, 2.099, 2.101, np.nan, 1.0])
    np.testing.assert_array_equal(wrong_against(d, gt), [False, True, False, True, False, False])


def _frame(material: np.ndarray, depth: np.ndarray) -> dtofsim.Frame:
    h, w = depth.shape
    k = np.array([[w / (2 * np.tan(np.radians(35))), 0, (w - 1) / 2], [0, w / (2 * np.tan(np.radians(35))), (h - 1) / 2],
                  [0, 0, 1]])
    return dtofsim.Frame(rgb=np.full((h, w, 3), 128, np.uint8), depth=depth.astype(np.float32), intrinsics=k,
                         albedo=np.full((h, w), 0.5, np.float32), material=material.astype(np.uint8))


def test_point_truth_on_a_wall_with_a_glass_pane_and_a_box():
    """A wall at 3 m, a glass pane patch on it (material only), a box at 1.5 m: a simulated frame
    is right everywhere except at the box's edge; the context names glass and edge."""
    h, w = 240, 320
    depth = np.full((h, w), 3.0)
    depth[150:210, 40:120] = 1.5
    mat = np.full((h, w), MATERIALS["diffuse"])
    mat[40:100, 200:280] = MATERIALS["transparent"]
    frame = _frame(mat, depth)
    prof = dtofsim.load_profile("l515-30x40")
    m = dtofsim.simulate(frame, prof, seed=0, preset="physical", keep_histogram=False)
    pt = point_truth(m, frame, prof)
    assert pt.zone.size == int(m.valid.sum()) and pt.known.all()
    assert pt.wrong.mean() < 0.05  # GT physics reads the right surface nearly everywhere
    ctx = np.asarray(CAUSES)[pt.context]
    uv = m.uv.reshape(-1, 2)[pt.zone]
    in_glass = (uv[:, 0] > 205) & (uv[:, 0] < 275) & (uv[:, 1] > 45) & (uv[:, 1] < 95)
    assert (ctx[in_glass] == "glass").all()
    x, y = np.floor(uv + 0.5).astype(int).T
    window = np.stack([depth[np.clip(y + dy, 0, h - 1), np.clip(x + dx, 0, w - 1)]
                       for dy in (-1, 0, 1) for dx in (-1, 0, 1)], axis=1)
    straddles = (window.min(axis=1) < 2) & (window.max(axis=1) > 2)  # the box's outline in its 3×3 pixels
    assert straddles.sum() >= 5 and (ctx[straddles] == "edge").all()
    far = (x < 190) | (x > 290) | (y < 30) | (y > 110)  # well away from the pane
    assert set(ctx[far & ~straddles]) == {"other"}
    # a reading 20 % farther than the surface at its pixel is wrong
    m.depth.reshape(-1)[pt.zone[0]] *= 1.2
    assert point_truth(m, frame, prof).wrong[0]


def test_exposable_needs_a_prior_that_disagrees():
    rng = np.random.default_rng(0)
    uv = rng.uniform(0, 1, (400, 2))
    gt = 2.0 + uv[:, 0]
    d = gt * (1 + 0.002 * rng.standard_normal(400))
    wrong = np.zeros(400, bool)
    wrong[:20] = True
    d[:20] *= 1.3
    exact = gt
    np.testing.assert_array_equal(exposable(d, exact, uv, wrong), wrong)  # the exact prior shows them all
    fooled = exact.copy()
    fooled[:10] = d[:10]  # a prior that reads the first ten as the sensor does (glass seen as behind it)
    got = exposable(d, fooled * 3.0, uv, wrong)  # any scale
    assert not got[:10].any() and got[10:20].all() and not got[20:].any()
    # a σ as large as the error hides it
    assert not exposable(d, exact, uv, wrong, sigma=np.where(wrong, d, 0.0))[:20].any()


def test_misleading_marks_the_correct_points_where_the_prior_is_wrong():
    rng = np.random.default_rng(4)
    uv = rng.random((400, 2))
    gt = 2.0 + uv[:, 0]
    wrong = np.zeros(400, bool)
    wrong[:20] = True
    prior = gt * (1 + 0.005 * rng.standard_normal(400))  # within the 5 % tolerance
    prior[:40] *= 1.4  # wrong on ten correct points (20-39; a mirror read as what it shows) and on wrong ones
    prior[40:50] *= 1.025  # off, but inside the tolerance
    got = misleading(gt, prior * 2.0, uv, wrong)  # any scale
    np.testing.assert_array_equal(np.flatnonzero(got), np.arange(20, 40))
    assert not misleading(gt, gt, uv, wrong).any()  # the exact prior misleads nowhere
    assert not misleading(np.where(np.arange(400) < 30, np.nan, gt), prior, uv, wrong)[:30].any()  # no GT: not judged


@pytest.mark.parametrize("n_good", [0, 1])
def test_exposable_without_correct_points_exposes_nothing(n_good):
    wrong = np.ones(5, bool)
    wrong[:n_good] = False
    assert not exposable(np.ones(5), np.ones(5), np.random.default_rng(1).random((5, 2)), wrong).any()
