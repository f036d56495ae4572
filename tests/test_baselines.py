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
    # 1–4 m, or nearer for a short-range sensor (a TMF8820 in its short-range mode reaches 1 m)
    depth = (1.0 + 2.5 * (xx / w) + 0.5 * (yy > h // 2)) * min(1.0, p.range.max_m / 4.0)
    # a hole without GT covering zone (0, 0) of any centred grid: the top-left third of the image;
    # on a grid coarser than 8×8 (3×3) zone (0, 0) reaches nearer the middle, so the hole stops a
    # quarter pitch short of the middle instead (the centre zone keeps most of its GT)
    hy, hx = h // 3, w // 3
    if min(p.rows, p.cols) < 8:
        pitch = min(h / p.rows, w / p.cols)
        hy, hx = int(h / 2 - pitch / 4), int(w / 2 - pitch / 4)
    depth[:hy, :hx] = 0.0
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


def test_deltar_drop_samples_with_replacement():
    """Deltar draws int(0.34·n) of the n valid zones with replacement: ≈ 1 − e^−0.34 ≈ 29 % dropped."""
    prof = dtofsim.load_profile("phone-40x30")
    frame = make_frame(prof, 2.0)
    shares = []
    for s in range(6):
        m = deltar(frame, prof, np.random.default_rng(s), drop_fraction=DROP_FRACTION_TRAIN)
        dropped = (m.label == L.RANDOM_BLANK).sum()
        assert 0 < dropped < int(prof.rows * prof.cols * DROP_FRACTION_TRAIN)  # repeats: fewer than drawn
        assert not m.valid[m.label == L.RANDOM_BLANK].any()
        shares.append(dropped / (prof.rows * prof.cols))
    assert np.mean(shares) == pytest.approx(1 - np.exp(-DROP_FRACTION_TRAIN), abs=0.01)
    with pytest.raises(ValueError, match="drop_fraction"):
        deltar(frame, prof, np.random.default_rng(1), drop_fraction=1.5)


def test_deltar_train_6x6_blocks_of_64px_on_the_crop():
    prof = dtofsim.load_profile("vl53l5cx")
    crop = make_frame(prof, 2.01)  # at the training crop's own size the blocks are 64 px
    h, w = 416, 544
    f = w / (2 * np.tan(np.deg2rad(prof.camera.hfov_deg) / 2))
    crop = dtofsim.Frame(np.full((h, w, 3), 128, np.uint8), np.full((h, w), 2.01, np.float32),
                         intrinsics_matrix(f, f, (w - 1) / 2, (h - 1) / 2))
    m = BASELINES["deltar-train"](crop, prof, np.random.default_rng(0))
    inner = np.zeros((8, 8), bool)
    inner[1:7, 1:7] = True
    assert (m.label[~inner] == L.OUTSIDE_FOV).all() and not m.valid[~inner].any()
    assert np.isin(m.label[inner], [L.ACCURATE, L.RANDOM_BLANK]).all()
    assert (m.histogram[inner].sum(axis=-1) == 64 * 64).all()
    np.testing.assert_allclose(np.diff(m.uv[1:7, 1:7, 0], axis=1), 64.0)
    np.testing.assert_allclose(m.uv[1, 1], ((w - 384) / 2 + 31.5, (h - 384) / 2 + 31.5))
    np.testing.assert_allclose(m.depth[m.valid], 2.02, atol=1e-5)
    # the 20-count floor is per 64² px: a block with 19 pixels in a bin keeps nothing of it
    depth = np.full((h, w), 2.01, np.float32)
    depth[16:16 + 384, 80:80 + 384][::64, :19] = 3.0  # 19 px at 3 m in the top row of each block
    m = BASELINES["deltar-train"](dtofsim.Frame(crop.rgb, depth, crop.intrinsics), prof, np.random.default_rng(0))
    np.testing.assert_allclose(m.sigma[m.valid], 0.0, atol=1e-6)


# ---------------------------------------------------------------- mipi


def test_mipi_no_depth_noise_by_default():
    prof = dtofsim.load_profile("phone-40x30")
    h, w = prof.camera.height, prof.camera.width
    depth = (1.0 + np.arange(w)[None, :] / w + np.arange(h)[:, None] / h).astype(np.float32)
    m = dtofsim.simulate(make_frame(prof, depth), prof, seed=2, preset="mipi")
    gt, _ = sample_nearest(depth, m.uv.astype(np.float64))
    assert m.valid.mean() > 0.5
    np.testing.assert_array_equal(m.depth[m.valid], gt[m.valid])  # exact GT samples
    assert np.isnan(m.sigma).all()
    np.testing.assert_array_equal(m.uv, np.round(m.uv))  # whole pixels, as the loader rounds


def test_mipi_optional_depth_noise_grows_with_depth():
    prof = dtofsim.load_profile("phone-40x30")
    errs = {}
    for d in (1.0, 4.0):
        e = []
        for s in range(6):
            m = mipi(make_frame(prof, d), prof, np.random.default_rng(s), depth_noise=0.01)
            e.append(m.depth[m.valid] - d)
            np.testing.assert_allclose(m.sigma[m.valid] / d, m.sigma[m.valid][0] / d, rtol=1e-5)
        errs[d] = np.concatenate(e)
    s1, s4 = errs[1.0].std(), errs[4.0].std()
    assert 0.002 < s1 < 0.03  # 1 % · ρ, ρ ≈ 1
    assert 3.5 < s4 / s1 < 4.5
    with pytest.raises(ValueError, match="depth_noise"):
        mipi(make_frame(prof, 1.0), prof, np.random.default_rng(0), depth_noise=-1.0)


def test_mipi_distortion_radius_in_crop_pixels():
    """r is in pixels of the 256-px crop (min(H, W) / 256 frame px each): at 640×480 the spacing of
    the outermost spots of the middle row grows by ≥ 1 + 3·1e-5·r² (r ≈ 130 crop px) ≈ 1.5×."""
    prof = dtofsim.load_profile("phone-40x30")
    frame = make_frame(prof, 2.0)
    for s in range(6):
        m = mipi(frame, prof, np.random.default_rng(s))
        row = m.uv[prof.rows // 2, :, 0].astype(np.float64)
        gaps = np.diff(row)
        centre_gap = gaps[len(gaps) // 2 - 2: len(gaps) // 2 + 2].mean()
        assert gaps[0] / centre_gap > 1.3 and gaps[-1] / centre_gap > 1.3
    # r_d = r_u + k·r_u³ about `centre`, r in units of `unit_px`
    pts = np.array([[100.0, 50.0], [130.0, 90.0], [100.0 + 3 * 20.0, 50.0 + 4 * 20.0]])
    out = pincushion(pts, np.array([100.0, 50.0]), 4e-5, 20.0)
    np.testing.assert_allclose(out[0], pts[0])
    np.testing.assert_allclose(out[2], [100.0 + 3 * 20.0 * (1 + 4e-5 * 25), 50.0 + 4 * 20.0 * (1 + 4e-5 * 25)])


def test_mipi_offset_moves_the_distortion_centre_not_the_grid(monkeypatch):
    import dtofsim.sim.baselines.mipi as mipi_mod

    prof = dtofsim.load_profile("vl53l5cx")
    frame = make_frame(prof, 2.0)
    h, w = frame.shape
    monkeypatch.setattr(mipi_mod, "K_RANGE", (0.0, 0.0))
    monkeypatch.setattr(mipi_mod, "JITTER_MAX_PX", 0.0)
    for s in range(5):  # no distortion: the staggered grid sits centred, whatever the offset draw
        uv = mipi(frame, prof, np.random.default_rng(s)).uv.reshape(-1, 2)
        box = (uv.min(axis=0) + uv.max(axis=0)) / 2
        np.testing.assert_allclose(box, ((w - 1) / 2, (h - 1) / 2), atol=0.51)
    monkeypatch.setattr(mipi_mod, "K_RANGE", (5e-5, 5e-5))
    centres = []
    for s in range(5):  # with distortion, the undistorted point moves with the drawn centre
        uv = mipi(frame, prof, np.random.default_rng(s)).uv.reshape(-1, 2)
        centres.append((uv.min(axis=0) + uv.max(axis=0)) / 2)
    assert np.ptp(np.array(centres), axis=0).max() > 5.0


def test_mipi_staggered_grid_and_max_depth():
    prof = dtofsim.load_profile("vl53l5cx")
    m = mipi(make_frame(prof, 2.0), prof, np.random.default_rng(5))
    dx = np.diff(m.uv[3:5, 3:5, 0], axis=1)  # near the centre, where the distortion is mild
    stride = np.median(dx)
    assert 40 * 0.98 < stride < 59 * 1.1
    shift = np.median(m.uv[1::2, 3, 0] - m.uv[0::2, 3, 0])
    assert abs(shift - stride / 2) < 3.0
    kept = mipi(make_frame(prof, 2.0), prof, np.random.default_rng(5), keep_rectangle=True)
    assert (kept.label[~kept.valid] == L.OUTSIDE_FOV).all()
    far = mipi(make_frame(prof, 12.0), prof, np.random.default_rng(5))  # the loader zeroes GT > 10 m
    assert not far.valid.any() and (far.label == L.OUT_OF_RANGE).mean() > 0.5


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


def test_dvsr_normalises_by_10m_and_clips():
    prof = dtofsim.load_profile("vl53l5cx")  # range.max_m 4 m: DVSR ignores the sensor's range
    far = dvsr(make_frame(prof, 4.5), prof, np.random.default_rng(0))
    assert far.valid.all()
    np.testing.assert_allclose(far.depth, round(0.45 * 1023) / 1023 * 10.0, rtol=1e-6)
    beyond = dvsr(make_frame(prof, 14.0), prof, np.random.default_rng(0))
    assert beyond.valid.all()  # clipped into the last bin, not dropped
    np.testing.assert_allclose(beyond.depth, 10.0)


def test_dvsr_bins_round_d_times_1023():
    prof = dtofsim.load_profile("vl53l5cx")
    m = dvsr(make_frame(prof, 1.0049), prof, np.random.default_rng(0))
    np.testing.assert_allclose(m.depth, 103 / 1023 * 10.0, rtol=1e-6)  # round(102.8) = 103, not floor


def test_dvsr_eps_in_normalised_units():
    """weight = albedo / (1e-3 + d̂²) with d̂ = d / 10 m: a quarter of a block at 0.1 m (1/1.1e-3)
    loses against three quarters at 0.3 m (1/1.9e-3); with ε in m² the near quarter would win."""
    prof = dtofsim.load_profile("vl53l5cx")
    depth = np.where((np.arange(480) % 4 == 0)[:, None], 0.1, 0.3) * np.ones((1, 640))
    m = dvsr(make_frame(prof, depth), prof, np.random.default_rng(0))
    np.testing.assert_allclose(m.depth, round(0.03 * 1023) / 1023 * 10.0, rtol=1e-6)


def test_dvsr_blocks_at_640x480():
    prof = dtofsim.load_profile("l515-30x40")
    m = dtofsim.simulate(make_frame(prof, 3.0), prof, preset="dvsr")
    np.testing.assert_allclose(m.uv[0, 0], (7.5, 7.5))  # 16×16 px blocks
    np.testing.assert_allclose(m.depth, 3.0, atol=10.0 / 1023)
    # blocks start at the top-left corner (`dtof_hist`), the remainder rows/columns are unused
    h, w = 484, 645
    depth = np.full((h, w), 2.0, np.float32)
    depth[480:] = 5.0
    frame = dtofsim.Frame(np.full((h, w, 3), 128, np.uint8), depth, intrinsics_matrix(500.0, 500.0, 322.0, 241.5))
    m = dvsr(frame, dtofsim.load_profile("vl53l5cx"), np.random.default_rng(0))
    np.testing.assert_allclose(m.uv[0, 0], (39.5, 29.5))
    np.testing.assert_allclose(m.depth, round(0.2 * 1023) / 1023 * 10.0, rtol=1e-6)  # rows ≥ 480 unused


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


def test_hypersim_preprocess_halves_far_scenes_and_clamps():
    from dtofsim.sim.baselines.depthor import hypersim_preprocess

    far = np.where(np.arange(100)[None, :] < 70, 8.0, 2.0) * np.ones((10, 1))  # 70 % beyond 6 m
    out, halved = hypersim_preprocess(far)
    assert halved
    np.testing.assert_allclose(np.unique(out), [1.0, 4.0])
    half = np.where(np.arange(100)[None, :] < 60, 8.0, 2.0) * np.ones((10, 1))  # exactly 60 %: kept
    out, halved = hypersim_preprocess(half)
    assert not halved and out.max() == pytest.approx(8.0)
    raw = np.array([[0.0, 12.0, np.nan, np.inf, 5.0]])
    out, halved = hypersim_preprocess(raw)
    assert not halved
    np.testing.assert_allclose(out, [[1e-3, 10.0, 10.0, 10.0, 5.0]], rtol=1e-6)


def test_depthor_preprocessing_reaches_the_stored_ground_truth(tmp_path):
    from dtofsim.generate.job import GenerateSpec, run_generate
    from dtofsim.shards.reader import read_frame
    from dtofsim.sim.baselines.depthor import hypersim_preprocess
    from dtofsim.sim.baselines.prep import prepare_frame
    from dtofsim.sources.synthetic import synthetic_frame

    f = make_frame("vl53l5cx", 8.0)
    np.testing.assert_allclose(prepare_frame("depthor", f).depth, 4.0)
    assert prepare_frame("deltar", f) is f and prepare_frame("depthor++", f) is f
    spec = GenerateSpec(sensor="phone-40x30", source="synthetic", frames=2, seed=0, shard_size=2,
                        resolution=(64, 48), preset="depthor", keep_histogram=False)
    run_generate(spec, tmp_path, progress=False)
    import h5py

    from dtofsim.seeds import source_seed

    with h5py.File(tmp_path / "shard-00000.h5", "r") as h:
        for i in range(2):
            rec = read_frame(h, i)
            want, _ = hypersim_preprocess(synthetic_frame(source_seed(0, i), 64, 48, index=i).depth)
            np.testing.assert_array_equal(rec["depth"], want)


def test_depthor_window_drop_needs_dark_diffuse():
    prof = dtofsim.load_profile("phone-40x30")
    h, w = prof.camera.height, prof.camera.width
    mat = np.full((h, w), MATERIALS["transparent"], np.uint8)
    shares = {}
    for name, albedo in (("dark", 0.01), ("stand-in", 0.04), ("textured", 0.5)):
        frame = dtofsim.Frame(np.full((h, w, 3), 90, np.uint8), np.full((h, w), 2.0, np.float32),
                              make_frame(prof, 2.0).intrinsics, albedo=np.full((h, w), albedo, np.float32),
                              material=mat)
        m = depthor(frame, prof, np.random.default_rng(0))
        seen = m.label != L.OUTSIDE_FOV
        shares[name] = (m.label[seen] == L.REGION_ABSENCE).mean()
    assert shares["dark"] == pytest.approx(0.95, abs=0.03)
    assert shares["stand-in"] == pytest.approx(0.95, abs=0.03)  # glass: the renderer's 0.04 is no diffuse lobe
    assert shares["textured"] < 0.01  # a window with a diffuse texture is kept


def test_depthor_preprocessing_in_online_resimulation(tmp_path, monkeypatch):
    """ShardDataset(resimulate=True, preset="depthor") trains against the pre-processed depth too."""
    import dataclasses

    import dtofsim.data
    from dtofsim.data import ShardDataset
    from dtofsim.generate.job import GenerateSpec, run_generate
    from dtofsim.shards.reader import to_frame
    from dtofsim.sim.baselines.depthor import hypersim_preprocess

    spec = GenerateSpec(sensor="phone-40x30", source="synthetic", frames=2, seed=0, shard_size=2,
                        resolution=(64, 48), preset="ideal", keep_histogram=False)
    run_generate(spec, tmp_path, progress=False)
    # the stored rooms read five times as deep: most pixels beyond 6 m, so DEPTHOR halves them
    monkeypatch.setattr(dtofsim.data, "to_frame", lambda rec: dataclasses.replace(
        to_frame(rec), depth=(rec["depth"] * 5.0).astype(np.float32)))
    plain = ShardDataset(tmp_path)[1]["depth"][0].numpy()
    far = (plain * 5.0).astype(np.float32)
    want, halved = hypersim_preprocess(far)
    assert halved
    got = ShardDataset(tmp_path, resimulate=True, preset="depthor")[1]["depth"][0].numpy()
    np.testing.assert_array_equal(got, want)
    other = ShardDataset(tmp_path, resimulate=True, preset="depthor++")[1]["depth"][0].numpy()
    np.testing.assert_array_equal(other, far)  # presets without pre-processing keep the frame's depth
