"""Baseline simulations (Deltar, MIPI, DVSR, DEPTHOR; docs/BASELINES.md): plumbing and physics."""

from __future__ import annotations

import numpy as np
import pytest

import dtofsim
from dtofsim import labels as L
from dtofsim.frame import intrinsics_matrix
from dtofsim.materials import MATERIALS
from dtofsim.sim.baselines import BASELINES
from dtofsim.sim.baselines.common import sample_nearest
from dtofsim.sim.baselines.deltar import DROP_FRACTION_TRAIN, deltar, largest_run
from dtofsim.sim.baselines.depthor import depthor
from dtofsim.sim.baselines.dvsr import dvsr
from dtofsim.sim.baselines.mipi import mipi, pincushion

PRESETS = ("deltar", "mipi", "dvsr", "depthor")
PROFILES = dtofsim.list_profiles()


def make_frame(profile, depth_m, rgb=128, material=None, hfov_deg=None):
    """Frame at the profile's camera resolution; `depth_m` scalar or (H, W)."""
    p = dtofsim.load_profile(profile) if isinstance(profile, str) else profile
    w, h = p.camera.width, p.camera.height
    f = w / (2 * np.tan(np.deg2rad(hfov_deg or p.camera.hfov_deg) / 2))
    depth = np.broadcast_to(np.asarray(depth_m, np.float32), (h, w)).copy()
    rgb = np.broadcast_to(np.asarray(rgb, np.uint8)[..., None] if np.ndim(rgb) == 2 else np.asarray(rgb, np.uint8),
                          (h, w, 3)).copy()
    return dtofsim.Frame(rgb, depth, intrinsics_matrix(f, f, (w - 1) / 2, (h - 1) / 2), material=material)


def textured_frame(profile, seed=0):
    p = dtofsim.load_profile(profile)
    rng = np.random.default_rng(seed)
    h, w = p.camera.height, p.camera.width
    yy, xx = np.mgrid[0:h, 0:w]
    depth = 1.0 + 2.5 * (xx / w) + 0.5 * (yy > h // 2)
    depth[: h // 3, : w // 3] = 0.0  # a hole without GT, covering zone (0, 0) of any centred grid
    return make_frame(p, depth, rgb=rng.integers(0, 256, (h, w, 3), dtype=np.uint8))


def test_all_registered():
    assert set(PRESETS) <= set(BASELINES)


@pytest.mark.parametrize("profile", PROFILES)
@pytest.mark.parametrize("preset", PRESETS)
def test_measurement_contract(profile, preset):
    prof = dtofsim.load_profile(profile)
    frame = textured_frame(profile)
    m = dtofsim.simulate(frame, prof, seed=0, preset=preset)
    r, c = prof.rows, prof.cols
    assert m.shape == (r, c) and m.image_shape == frame.shape
    for name in ("depth", "range", "sigma", "signal", "ambient"):
        arr = getattr(m, name)
        assert arr.shape == (r, c) and arr.dtype == np.float32, name
    assert m.valid.dtype == bool and m.label.dtype == np.uint8
    assert m.uv.shape == (r, c, 2) and m.uv.dtype == np.float32
    assert m.targets.shape == (r, c, prof.photons.max_targets)
    np.testing.assert_array_equal(m.targets[..., 0], m.range)
    assert np.isnan(m.targets[..., 1:]).all()
    assert m.valid.any()
    v = m.valid
    assert np.isfinite(m.depth[v]).all() and (m.depth[v] > 0).all()
    assert np.isnan(m.depth[~v]).all() and np.isnan(m.range[~v]).all()
    assert (m.range[v] >= m.depth[v] * (1 - 1e-6)).all()  # radial ≥ planar
    assert set(np.unique(m.label[~v])) <= L.MISSING_CODES
    assert set(np.unique(m.label[v])) <= {L.ACCURATE} | L.WRONG_CODES
    assert "preset=" + preset in m.config
    if preset in ("deltar", "dvsr"):
        assert m.histogram is not None and m.histogram.shape[:2] == (r, c)
        assert m.histogram.dtype == np.float32
        assert dtofsim.simulate(frame, prof, seed=0, preset=preset, keep_histogram=False).histogram is None
    else:
        assert m.histogram is None
    if preset in ("deltar", "dvsr"):  # block methods: the corner hole has no GT
        assert m.label[0, 0] == L.OUTSIDE_FOV and not m.valid[0, 0]


@pytest.mark.parametrize("preset", PRESETS)
def test_deterministic(preset):
    frame = textured_frame("vl53l5cx")
    a = dtofsim.simulate(frame, "vl53l5cx", seed=3, preset=preset)
    b = dtofsim.simulate(frame, "vl53l5cx", seed=3, preset=preset)
    for name in ("depth", "valid", "label", "uv", "sigma"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
    if preset in ("mipi", "depthor"):
        c = dtofsim.simulate(frame, "vl53l5cx", seed=4, preset=preset)
        assert not np.array_equal(a.uv, c.uv)


# ---------------------------------------------------------------- deltar


def test_deltar_plane():
    m = dtofsim.simulate(make_frame("vl53l5cx", 2.01), "vl53l5cx", preset="deltar")
    assert m.valid.all() and (m.label == 0).all()
    np.testing.assert_allclose(m.depth, 2.02, atol=1e-5)  # centre of the 2.00–2.04 m bin
    assert (m.sigma < 0.03).all()
    assert m.histogram.shape == (8, 8, 100)
    assert (m.histogram.sum(axis=-1) == 56 * 56).all()  # 56-px blocks at 640×480
    np.testing.assert_allclose(m.uv[0, 0], (320 - 4 * 56 + 27.5, 240 - 4 * 56 + 27.5))


def test_deltar_largest_run_and_floor():
    hist = np.array([[0, 5, 6, 0, 1, 20, 0], [0, 0, 0, 0, 0, 0, 0], [3, 3, 0, 3, 3, 0, 0]], float)
    np.testing.assert_array_equal(largest_run(hist), [[0, 0, 0, 0, 1, 1, 0], [0] * 7, [1, 1, 0, 0, 0, 0, 0]])
    # two surfaces in every block: 2/3 of the pixels at 1 m and 1/3 at 3 m → the near run wins,
    # its mean and sigma ignore the far surface
    prof = dtofsim.load_profile("vl53l5cx")
    h, w = 480, 640
    depth = np.where((np.arange(h) % 3 == 0)[:, None], 3.0, np.linspace(0.98, 1.02, w)[None, :])
    m = dtofsim.simulate(make_frame(prof, depth), prof, preset="deltar")
    assert m.valid.all()
    np.testing.assert_allclose(m.depth, 1.0, atol=0.03)
    assert (m.sigma < 0.03).all()
    # a block whose pixels all lie in bin 0 or beyond 4 m is out of range; too few pixels in a
    # bin (below the 20-count floor) is a missing return
    depth = np.full((h, w), 5.0)
    depth[:240, :320] = 0.02
    depth[:240, 320:] = 1.0
    depth[:240:4, 320:] = 2.0  # …so each top-right block has two runs, both above the floor
    m = dtofsim.simulate(make_frame(prof, depth), prof, preset="deltar")
    assert (m.label[:4, :4] == L.OUT_OF_RANGE).all() and (m.label[4:] == L.OUT_OF_RANGE).all()
    np.testing.assert_allclose(m.depth[:4, 4:], 1.02, atol=1e-5)
    few = deltar(make_frame(prof, depth), prof, np.random.default_rng(0), floor_counts=56 * 56)
    assert not few.valid.any() and (few.label[:4, 4:] == L.LOW_SIGNAL).all()
    assert (few.label[:4, :4] == L.OUT_OF_RANGE).all()


def test_deltar_train_drop():
    prof = dtofsim.load_profile("phone-40x30")
    frame = make_frame(prof, 2.0)
    m = deltar(frame, prof, np.random.default_rng(1), drop_fraction=DROP_FRACTION_TRAIN)
    share = (m.label == L.RANDOM_BLANK).mean()
    assert abs(share - 0.34) < 0.05
    assert not m.valid[m.label == L.RANDOM_BLANK].any()
    train = BASELINES["deltar-train"](frame, prof, np.random.default_rng(1))
    np.testing.assert_array_equal(train.label, m.label)
    with pytest.raises(ValueError, match="drop_fraction"):
        deltar(frame, prof, np.random.default_rng(1), drop_fraction=1.5)


# ---------------------------------------------------------------- mipi


def test_mipi_noise_grows_with_depth():
    prof = dtofsim.load_profile("phone-40x30")
    errs = {}
    for d in (1.0, 4.0):
        e = []
        for s in range(8):
            m = dtofsim.simulate(make_frame(prof, d), prof, seed=s, preset="mipi")
            assert m.valid.mean() > 0.9 and (m.label[m.valid] == 0).all()  # pincushion may push corners out
            e.append(m.depth[m.valid] - d)
            np.testing.assert_allclose(m.sigma[m.valid] / d, m.sigma[m.valid][0] / d, rtol=1e-5)
        errs[d] = np.concatenate(e)
    s1, s4 = errs[1.0].std(), errs[4.0].std()
    assert 0.002 < s1 < 0.03  # 1 % · ρ, ρ ≈ 1
    assert 3.5 < s4 / s1 < 4.5
    assert abs(errs[4.0].mean()) < 3 * s4 / np.sqrt(errs[4.0].size)


def test_mipi_staggered_grid():
    prof = dtofsim.load_profile("vl53l5cx")
    m = mipi(make_frame(prof, 2.0), prof, np.random.default_rng(5))
    dx = np.diff(m.uv[..., 0], axis=1)
    stride = np.median(dx)
    assert 40 * 0.98 < stride < 59 * 1.05
    shift = np.median(m.uv[1::2, 0, 0] - m.uv[0::2, 0, 0])
    assert abs(shift - stride / 2) < 2.0
    # r_d = r_u + k·r_u³ about the principal point, r in units of `unit_px`
    pts = np.array([[100.0, 50.0], [130.0, 90.0], [100.0 + 3 * 20.0, 50.0 + 4 * 20.0]])
    out = pincushion(pts, np.array([100.0, 50.0]), 4e-5, 20.0)
    np.testing.assert_allclose(out[0], pts[0])
    np.testing.assert_allclose(out[2], [100.0 + 3 * 20.0 * (1 + 4e-5 * 25), 50.0 + 4 * 20.0 * (1 + 4e-5 * 25)])
    assert np.linalg.norm(out[1] - pts[0]) > np.linalg.norm(pts[1] - pts[0])
    kept = mipi(make_frame(prof, 2.0), prof, np.random.default_rng(5), keep_rectangle=True)
    assert (kept.label[~kept.valid] == L.OUTSIDE_FOV).all()


# ---------------------------------------------------------------- dvsr


def test_dvsr_weight_picks_surface():
    prof = dtofsim.load_profile("vl53l5cx")  # 60×80 px blocks at 640×480; column 3 spans x 240–319
    depth = np.where(np.arange(640)[None, :] < 300, 1.0, 2.0) * np.ones((480, 1))
    bright = dvsr(make_frame(prof, depth, rgb=200), prof, np.random.default_rng(0))
    assert abs(bright.depth[0, 3] - 1.0) < 0.004  # 60 px · 1/1 beats 20 px · 1/4
    assert bright.histogram.shape == (8, 8, 1024)
    # 20 px at 1 m against 60 px at 2 m: 1/d² makes the nearer, smaller surface win (20 > 15)
    depth = np.where(np.arange(640)[None, :] < 260, 1.0, 2.0) * np.ones((480, 1))
    small_near = dvsr(make_frame(prof, depth, rgb=200), prof, np.random.default_rng(0))
    assert abs(small_near.depth[0, 3] - 1.0) < 0.004
    rgb = np.where(np.arange(640)[None, :] < 300, 10, 255) * np.ones((480, 1))
    dark_near = dvsr(make_frame(prof, depth, rgb=rgb.astype(np.uint8)), prof, np.random.default_rng(0))
    assert abs(dark_near.depth[0, 3] - 2.0) < 0.004  # 60 px · (10/255)/1 < 20 px · 1/4
    black = dvsr(make_frame(prof, 1.0, rgb=0), prof, np.random.default_rng(0))
    assert not black.valid.any() and (black.label == L.LOW_SIGNAL).all()
    far = dvsr(make_frame(prof, 4.5), prof, np.random.default_rng(0))
    assert (far.label == L.OUT_OF_RANGE).all()


def test_dvsr_blocks_at_640x480():
    prof = dtofsim.load_profile("l515-30x40")
    m = dtofsim.simulate(make_frame(prof, 3.0), prof, preset="dvsr")
    np.testing.assert_allclose(m.uv[0, 0], (7.5, 7.5))  # 16×16 px blocks
    np.testing.assert_allclose(m.depth, 3.0, atol=9.0 / 1024)


# ---------------------------------------------------------------- depthor


def test_depthor_noise_fractions():
    prof = dtofsim.load_profile("phone-40x30")
    frame = make_frame(prof, 3.0)  # a fronto-parallel plane: misalignment changes no value
    counts = {mode: np.zeros(3) for mode in ("8x8", "phone")}  # noise, blank, eligible
    for s in range(5):
        for mode in counts:
            m = depthor(frame, prof, np.random.default_rng(s), mode=mode)
            assert not (m.label == L.CALIBRATION_SHIFT).any()
            eligible = np.isin(m.label, [L.ACCURATE, L.RANDOM_NOISE, L.RANDOM_BLANK])  # valid before the random stage
            counts[mode] += [(m.label == L.RANDOM_NOISE).sum(), (m.label == L.RANDOM_BLANK).sum(), eligible.sum()]
    noise, blank, n = counts["8x8"]
    assert n > 5000
    assert noise / n == pytest.approx(0.05, abs=0.01) and blank / n == pytest.approx(0.05, abs=0.01)
    noise, blank, n = counts["phone"]
    assert noise / n == pytest.approx(0.03, abs=0.008) and blank / n == pytest.approx(0.05, abs=0.01)


@pytest.mark.parametrize("seed", range(6))
def test_depthor_blank_block_8x8(seed):
    prof = dtofsim.load_profile("vl53l5cx")
    m = dtofsim.simulate(make_frame(prof, 2.0), prof, seed=seed, preset="depthor")
    ii, jj = np.nonzero(m.label == L.REGION_ABSENCE)
    assert ii.size
    box = m.label[ii.min():ii.max() + 1, jj.min():jj.max() + 1]
    # the block is one rectangle of 2–6 × 2–6 zones (misaligned zones may already lie outside the image)
    assert np.isin(box, [L.REGION_ABSENCE, L.OUTSIDE_FOV]).all()
    assert box.shape[0] <= 6 and box.shape[1] <= 6
    assert (m.label == L.REGION_ABSENCE).sum() >= 2
    assert not m.valid[ii, jj].any()


@pytest.mark.parametrize("mode", ["8x8", "phone"])
def test_depthor_labels_explain_errors(mode):
    """Label 0 ⇒ the value is the GT at the reported pixel; every changed value is labelled."""
    prof = dtofsim.load_profile("phone-40x30")
    h, w = prof.camera.height, prof.camera.width
    depth = np.where(np.arange(w)[None, :] < w // 2, 1.5, 6.0) * np.ones((h, 1))
    frame = make_frame(prof, depth)
    shifted = 0
    for s in range(4):
        m = depthor(frame, prof, np.random.default_rng(s), mode=mode)
        gt, _ = sample_nearest(frame.depth, m.uv.astype(np.float64))
        ok = m.valid & (m.label == 0)
        np.testing.assert_allclose(m.depth[ok], gt[ok], rtol=0.051, atol=0.051)
        shifted += (m.label == L.CALIBRATION_SHIFT).sum()
        sh = m.label == L.CALIBRATION_SHIFT
        assert (np.abs(m.depth[sh] - gt[sh]) > 0.05).all()
    assert shifted > 0


def test_depthor_phone_cut_dark_and_materials():
    prof = dtofsim.load_profile("phone-40x30")
    h, w = prof.camera.height, prof.camera.width
    far = depthor(make_frame(prof, 9.0), prof, np.random.default_rng(0))
    assert not far.valid.any() and (far.label == L.OUT_OF_RANGE).mean() > 0.9
    dark = depthor(make_frame(prof, 2.0, rgb=20), prof, np.random.default_rng(0))
    seen = dark.label != L.OUTSIDE_FOV
    assert (dark.label[seen] == L.REGION_ABSENCE).mean() == pytest.approx(0.8, abs=0.04)
    mat = np.full((h, w), MATERIALS["diffuse"], np.uint8)
    mat[:, : w // 2] = MATERIALS["transparent"]
    mat[:, w // 2:] = MATERIALS["dark"]
    m = depthor(make_frame(prof, 2.0, rgb=220, material=mat), prof, np.random.default_rng(0))
    left, right = m.label[:, :18], m.label[:, 22:]  # away from the misaligned boundary
    left, right = left[left != L.OUTSIDE_FOV], right[right != L.OUTSIDE_FOV]
    assert (left == L.REGION_ABSENCE).mean() == pytest.approx(0.95, abs=0.04)
    # 5 % of the errors are then blanked and 3 % turned into random noise
    assert (right == L.REGION_ERROR).mean() == pytest.approx(0.95 * 0.92, abs=0.05)
    err = m.depth[:, 22:][m.label[:, 22:] == L.REGION_ERROR]
    assert err.min() >= 1.0 and err.max() <= 4.0
    with pytest.raises(ValueError, match="mode"):
        depthor(make_frame(prof, 2.0), prof, np.random.default_rng(0), mode="16x16")
