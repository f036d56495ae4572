"""mitransient zone histograms: calibration, range bins and mirror multipath."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import dtofsim
from dtofsim.renderers import llvm_usable, render_scene
from dtofsim.renderers.transient import zone_index, zone_transients
from scenekit import TILTED_MIRROR, diffuse_plane, scene_xml

pytestmark = pytest.mark.skipif(not llvm_usable(), reason="transient rendering needs llvm_ad_rgb (no usable LLVM)")

W, H = 64, 48


def render(tmp_path: Path, shapes: str, profile, spp: int = 1024, name: str = "s.xml") -> np.ndarray:
    path = tmp_path / name
    path.write_text(scene_xml(shapes, W, H))
    f = render_scene(path, W, H, spp=1)
    return zone_transients(path, profile, spp=spp, seed=0, width=W, height=H, intrinsics=f.intrinsics)


@pytest.fixture(scope="module")
def l5():
    return dtofsim.load_profile("vl53l5cx")


def test_zone_index_covers_every_zone() -> None:
    w, h, idx = zone_index(30, 40, 70.0, 55.0, 4)
    assert w == 160 and h == int(np.ceil(160 * np.tan(np.radians(27.5)) / np.tan(np.radians(35.0))))
    counts = np.bincount(idx[idx >= 0], minlength=1200)
    # equal-angle zones: the centre ones cover fewer tan-spaced film pixels than the edge ones
    assert counts.min() >= 9 and counts.max() <= 36


def test_calibration_plane_at_1m(tmp_path: Path, l5) -> None:
    """Albedo-1 plane at 1 m: the centre zones sum to cos³(zone angle) ≈ 1 (the normalisation)."""
    tr = render(tmp_path, diffuse_plane(1.0, 1.0), l5)
    assert tr.shape == (l5.rows, l5.cols, l5.histogram.bins) and tr.dtype == np.float64
    centre = tr[3:5, 3:5].sum(-1)
    np.testing.assert_allclose(centre, 1.0, atol=0.03)
    # the sensor sits 2 cm right of the camera; the plane is still at 1 m: bin floor(1 / bin_m)
    assert set(np.argmax(tr[3:5, 3:5], axis=-1).ravel()) == {int(1.0 / l5.histogram.bin_m)}
    # off-axis zones see the fronto-parallel plane farther away and obliquely: less energy
    assert tr[0, 0].sum() < 0.85 * centre.mean()


def test_range_and_albedo_law(tmp_path: Path, l5) -> None:
    tr = render(tmp_path, diffuse_plane(2.5, 0.4), l5, spp=256)
    b = int(2.5 / l5.histogram.bin_m)
    assert set(np.argmax(tr[3:5, 3:5], axis=-1).ravel()) <= {b, b + 1}
    np.testing.assert_allclose(tr[3:5, 3:5].sum(-1), 0.4 / 2.5**2, rtol=0.05)


def test_mirror_return_lands_farther(tmp_path: Path, l5) -> None:
    """A tilted mirror at 1 m facing a wall behind the sensor: the return comes from the mirrored
    path (1 m + 3.26 m one way ≈ 4.26 m), not from the mirror surface at 1 m."""
    tr = render(tmp_path, TILTED_MIRROR + diffuse_plane(-1.5, 0.8), l5, spp=2048)
    centre = tr[3:5, 3:5].sum(axis=(0, 1))
    bins = np.arange(centre.size) * l5.histogram.bin_m
    assert centre[bins < 1.5].sum() < 0.01 * centre.sum()  # nothing at the mirror itself
    mean_m = (centre * bins).sum() / centre.sum()
    assert 3.8 < mean_m < 4.8
    assert 0.005 < tr[3:5, 3:5].sum(-1).mean() < 0.2  # same order as 0.8·cos40°/4.26² ≈ 0.034


def test_procedural_description_and_bad_inputs(l5) -> None:
    from dtofsim.renderers import procedural_frame

    f = procedural_frame(seed=1, width=W, height=H, spp=1)
    tr = zone_transients(f.scene, l5, spp=64, seed=0, width=W, height=H, intrinsics=f.intrinsics)
    assert tr.shape == (8, 8, l5.histogram.bins) and np.isfinite(tr).all() and tr.sum() > 0
    with pytest.raises(ValueError, match="intrinsics"):
        zone_transients(f.scene, l5, spp=16, seed=0, width=W, height=H, intrinsics=f.intrinsics * 2)
    with pytest.raises(TypeError, match="scene"):
        zone_transients(42, l5, spp=16, seed=0, width=W, height=H, intrinsics=f.intrinsics)


def test_time_oversampling_keeps_sub_bin_ranges(tmp_path: Path, l5) -> None:
    """A plane at 1 m lies 2/3 into a 3.75 cm bin: one film bin per sensor bin puts its return at
    the bin centre (6 mm short); 8 film bins split linearly back keep it within the fine bin."""
    path = tmp_path / "plane.xml"
    path.write_text(scene_xml(diffuse_plane(1.0, 0.8), W, H))
    f = render_scene(path, W, H, spp=1)
    kw = dict(spp=256, seed=0, width=W, height=H, intrinsics=f.intrinsics)
    coarse = zone_transients(path, l5, **kw)
    fine = zone_transients(path, l5, time_oversample=8, **kw)
    assert fine.shape == coarse.shape
    np.testing.assert_allclose(fine.sum(-1), coarse.sum(-1), rtol=1e-5)  # the same energy, re-binned
    centres = (np.arange(l5.histogram.bins) + 0.5) * l5.histogram.bin_m

    def centroid(tr: np.ndarray) -> float:
        e = tr[3:5, 3:5].sum(axis=(0, 1))
        return float((e * centres).sum() / e.sum())

    true_m = 1.0015  # the centre zones' rays, 2.8° off axis on average
    assert abs(centroid(coarse) - true_m) > 0.005 and abs(centroid(fine) - true_m) < 0.003
    with pytest.raises(ValueError, match="time_oversample"):
        zone_transients(path, l5, time_oversample=0, **kw)
