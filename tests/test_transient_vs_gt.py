"""The two physics paths of `simulate`: GT sub-rays vs mitransient zone histograms.

They share pulse, ambient, Poisson and peak detection, so on a diffuse scene they must agree;
on a mirror the transient path sees the reflected (multipath) distance and labels it, where the
GT path can only see the mirror's surface.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import dtofsim
from dtofsim import labels as L
from dtofsim.renderers import llvm_usable, render_scene, zone_transients
from scenekit import TILTED_MIRROR, diffuse_plane, scene_xml

pytestmark = pytest.mark.skipif(not llvm_usable(), reason="transient rendering needs llvm_ad_rgb (no usable LLVM)")

W, H = 96, 72


def _both(tmp_path: Path, shapes: str) -> tuple[dtofsim.Frame, dtofsim.Measurement, dtofsim.Measurement]:
    path = tmp_path / "scene.xml"
    path.write_text(scene_xml(shapes, W, H, fov_deg=70))
    frame = render_scene(path, W, H, spp=4)
    # The paths are compared, not the sensor: a brighter budget than the vl53l5cx fitted to a real
    # flight (so the ≈3.7 m multipath echo is detected), without its range noise and firmware rules.
    profile = dtofsim.load_profile("vl53l5cx").replace(photons__signal_at_1m=6000.0, noise__enabled=False,
                                                       firmware__enabled=False)
    gt = dtofsim.simulate(frame, profile, seed=0, preset="physical")
    transients = zone_transients(path, profile, spp=2048, seed=0, width=frame.width, height=frame.height,
                                 intrinsics=frame.intrinsics)
    tr = dtofsim.simulate(frame, profile, seed=0, preset="physical", physics="transient", transients=transients)
    return frame, gt, tr


def test_diffuse_scene_both_paths_agree(tmp_path: Path) -> None:
    _, gt, tr = _both(tmp_path, diffuse_plane(1.8, 0.6))
    both = gt.valid & tr.valid
    assert both.sum() >= 0.9 * gt.valid.sum() > 0
    np.testing.assert_allclose(tr.depth[both], gt.depth[both], atol=0.04)
    assert (tr.label[both] == L.ACCURATE).all()
    # photon budgets agree too: same normalisation (ρ = 1 plane at 1 m ↔ signal_at_1m)
    ratio = np.median(tr.signal[both] / gt.signal[both])
    assert 0.7 < ratio < 1.4


def test_mirror_scene_paths_differ_where_they_should(tmp_path: Path) -> None:
    """A mirror at ≈1 m, tilted 20°, fills the view; a wall stands 1.5 m behind the sensor."""
    _, gt, tr = _both(tmp_path, TILTED_MIRROR + diffuse_plane(-1.5, 0.8))
    # the GT path can only see the mirror's surface
    assert gt.valid.all() and (gt.range < 1.4).all() and (gt.label == L.ACCURATE).all()
    # the transient path sees the wall through the mirror: ≈ 1 m out + ≈ 2.7 m back
    both = gt.valid & tr.valid
    differ = both & (np.abs(tr.range - gt.range) > 1.0)
    assert differ.sum() >= 5
    assert (tr.range[differ] > 3.0).all()
    assert (tr.label[differ] == L.MULTIPATH).all()
    # where the two agree (the specular glint straight back from the mirror), no anomaly
    same = both & ~differ
    assert (tr.label[same] == L.ACCURATE).all()
    # off the mirror's reflection cone the transient path loses the return (no light comes back)
    assert (~tr.valid).sum() > 0.3 * tr.valid.size
    assert set(np.unique(tr.label[~tr.valid])) <= {L.LOW_SIGNAL, L.OUT_OF_RANGE}
