"""The histogram physics behaves like a sensor: planes, reflectance, distance, edges, range."""

from __future__ import annotations

import numpy as np
import pytest

import dtofsim
from dtofsim import labels as L
from framekit import camera, plane_frame


def _photons_only(sensor: str) -> dtofsim.SensorProfile:
    """The shipped profile without its fitted range noise ([noise]): these tests pin the photon
    physics (shot noise, dropout, peaks); tests/test_fit.py checks the noise against a real flight."""
    return dtofsim.load_profile(sensor).replace(noise__enabled=False)


def _sim(frame: dtofsim.Frame, sensor: str = "vl53l5cx", seed: int = 0, **kw) -> dtofsim.Measurement:
    return dtofsim.simulate(frame, _photons_only(sensor), seed=seed, preset=kw.pop("preset", "physical"), **kw)


@pytest.mark.parametrize("sensor", ["vl53l5cx", "phone-40x30", "l515-30x40", "tmf8829-16x16"])
@pytest.mark.parametrize("distance_m", [0.6, 1.5, 3.0])
def test_plane_reads_its_distance(sensor: str, distance_m: float) -> None:
    m = _sim(plane_frame(distance_m, albedo=0.7, hfov_deg=80), sensor)
    # vl53l5cx's budget is fitted to a real flight (half its centre zones valid at 3.4 m on a
    # reflectance-0.45 panel): at 3 m its dimmer edge and corner zones drop out often.
    assert m.valid.mean() > (0.6 if sensor == "vl53l5cx" and distance_m >= 3 else 0.9)
    err = np.abs(m.depth[m.valid] - distance_m)
    assert np.median(err) < 0.02
    assert (err < 0.03 + 4 * m.sigma[m.valid]).all()  # within a few cm, or a few sigma when photon-starved
    assert (m.label[m.valid] == L.ACCURATE).all()
    if dtofsim.load_profile(sensor).range.reports == "radial":  # never shorter than the planar depth
        assert (m.range[m.valid] >= m.depth[m.valid] - 0.02).all()
    else:  # perpendicular: a facing plane reads its distance in every zone
        assert (np.abs(m.range[m.valid] - m.depth[m.valid]) < 0.03 + 4 * m.sigma[m.valid]).all()


def test_sigma_grows_with_distance_and_with_darker_targets() -> None:
    near = _sim(plane_frame(1.0, albedo=0.6), seed=1)
    far = _sim(plane_frame(3.0, albedo=0.6), seed=1)
    dark = _sim(plane_frame(1.0, albedo=0.08), seed=1)
    s_near, s_far, s_dark = (np.nanmedian(x.sigma) for x in (near, far, dark))
    assert s_far > 2 * s_near
    assert s_dark > 2 * s_near
    assert np.nanmedian(far.signal) < np.nanmedian(near.signal) / 5


def test_empirical_spread_matches_reported_sigma() -> None:
    frame = plane_frame(2.0, albedo=0.4)
    ranges = np.stack([_sim(frame, seed=s).range for s in range(40)])
    centre = ranges[:, 3:5, 3:5].reshape(40, -1)
    sd = centre.std(axis=0).mean()
    sig = np.nanmedian(_sim(frame).sigma[3:5, 3:5])
    assert 0.4 * sig < sd < 2.5 * sig


def test_dropout_rises_for_dark_and_far_targets() -> None:
    def dropout(d: float, a: float) -> float:
        return float(np.mean([(~_sim(plane_frame(d, albedo=a), seed=s).valid).mean() for s in range(3)]))

    assert dropout(1.0, 0.6) < 0.05
    assert dropout(2.8, 0.03) > dropout(2.8, 0.6) + 0.3
    assert dropout(2.8, 0.2) > dropout(1.0, 0.2)
    m = _sim(plane_frame(2.8, albedo=0.03))
    # weak returns are lost to the threshold, or to the firmware's two-frame rule (ST status 10)
    assert set(np.unique(m.label[~m.valid])) <= {L.LOW_SIGNAL, L.OUT_OF_RANGE, L.INCONSISTENT}


def test_beyond_max_range_is_missing_and_labelled() -> None:
    m = _sim(plane_frame(6.0, albedo=0.9))
    assert not m.valid.any()
    assert (m.label == L.OUT_OF_RANGE).all()


def test_zones_outside_the_image_are_labelled() -> None:
    # a narrow RGB camera (30° hfov) sees only the middle of the 45° sensor FoV
    m = _sim(plane_frame(1.5, hfov_deg=30))
    assert (m.label[:, 0] == L.OUTSIDE_FOV).all() and not m.valid[:, 0].any()
    assert m.valid[3:5, 3:5].all()


def test_depth_edge_returns_the_stronger_surface_and_a_second_target() -> None:
    h, w = 480, 640
    # put the edge through the middle of zone column 4 (where that column projects on a plane)
    far = 2.0
    edge_x = int(round(float(np.median(_sim(plane_frame(far)).uv[:, 4, 0]))))
    depth = np.full((h, w), far, np.float32)
    depth[:, :edge_x] = 1.0  # near surface on the left
    m = _sim(plane_frame(depth, albedo=0.6))
    straddle = [(r, 4) for r in range(2, 6) if np.isfinite(m.targets[r, 4, 1])]
    assert len(straddle) >= 3, "zones across the edge should report two targets"
    for r, c in straddle:
        t = sorted(m.targets[r, c, :2])
        assert abs(t[0] - 1.0) < 0.1 and abs(t[1] - far) < 0.15
        # primary = strongest: the near surface returns (far/1)² more photons per area
        assert m.range[r, c] == pytest.approx(m.targets[r, c, 0])
        assert abs(m.range[r, c] - t[0]) < 1e-6
    # zones away from the edge see a single surface each
    assert abs(np.nanmedian(m.depth[:, 0]) - 1.0) < 0.05
    assert abs(np.nanmedian(m.depth[:, -1]) - far) < 0.05
    assert not np.isfinite(m.targets[:, -1, 1]).any()


def test_ideal_preset_is_the_ground_truth_at_the_projected_pixel() -> None:
    rng = np.random.default_rng(0)
    h, w = 240, 320
    depth = (1.0 + rng.random((h, w))).astype(np.float32)
    frame = dtofsim.Frame(rgb=np.zeros((h, w, 3), np.uint8), depth=depth, intrinsics=camera(w, h, 70))
    prof = dtofsim.load_profile("phone-40x30").replace(extrinsics=dtofsim.profile.Extrinsics())
    m = dtofsim.simulate(frame, prof, preset="ideal", keep_histogram=True)
    assert m.histogram is None
    x = np.round(m.uv[..., 0]).astype(int)
    y = np.round(m.uv[..., 1]).astype(int)
    v = m.valid
    np.testing.assert_allclose(m.depth[v], depth[y[v], x[v]], rtol=1e-5)


def test_histogram_is_kept_with_the_profiles_bins() -> None:
    m = _sim(plane_frame(1.0))
    assert m.histogram is not None and m.histogram.shape == (8, 8, 128)
    assert m.histogram.dtype == np.float32 and (m.histogram >= 0).all()
    assert _sim(plane_frame(1.0), keep_histogram=False).histogram is None


def test_sparse_map_places_points_at_their_pixels() -> None:
    m = _sim(plane_frame(2.0))
    s = m.sparse_map()
    assert s.shape == (480, 640)
    assert (s > 0).sum() == m.valid.sum()
    np.testing.assert_allclose(np.sort(s[s > 0]), np.sort(m.depth[m.valid]))


def test_transient_physics_needs_a_scene() -> None:
    with pytest.raises(ValueError, match="needs transients="):
        _sim(plane_frame(1.0), physics="transient")
    with pytest.raises(ValueError, match="physics"):
        _sim(plane_frame(1.0), physics="magic")
