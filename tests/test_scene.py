"""Scenes of real captures (`dtofsim.fit.scene`): the ETH panel on its floor rendered in the
sensor's camera, zone coverage, the sensor's motion, and the attitude offsets the floor gives."""

from __future__ import annotations

import numpy as np
import pytest

import dtofsim
from dtofsim.fit.scene import (
    SENSOR_AXES,
    PanelScene,
    _rot,
    euler_zyx,
    floor_offsets,
    sensor_rotation,
    zone_directions,
)

CENTRE = np.array([27, 28, 35, 36])


def _scene(rotation: np.ndarray, position=(0.0, 0.0, 0.5), panel_x=2.0, width=1.0, top=1.0,
           velocity=(0.0, 0.0, 0.0)) -> PanelScene:
    one = lambda v: np.asarray([v], np.float64)  # noqa: E731
    return PanelScene(rotation=rotation[None], position_m=one(position), velocity_m_s=one(velocity),
                      panel_x_m=one(panel_x), panel_y_m=one(0.0), panel_top_m=one(top), panel_width_m=width,
                      panel_reflectance=0.45, floor_reflectance=0.2, frame_period_s=0.066, timing_s=0.066)


def test_level_sensor_sees_the_panel_and_the_floor() -> None:
    sc = _scene(SENSOR_AXES)
    f = sc.frame(0)
    h, w = f.depth.shape
    assert f.depth[h // 2, w // 2] == pytest.approx(2.0, abs=1e-6)  # planar depth of a facing panel
    assert f.albedo[h // 2, w // 2] == pytest.approx(0.45)
    np.testing.assert_allclose(f.normals[h // 2, w // 2], [0.0, 0.0, -1.0], atol=1e-6)
    # the bottom row looks 30° down from 0.5 m: the floor, nearer than the panel
    assert f.albedo[-1, w // 2] == pytest.approx(0.2) and 0 < f.depth[-1, w // 2] < 2.0
    np.testing.assert_allclose(f.normals[-1, w // 2], [0.0, -1.0, 0.0], atol=1e-6)  # floor normal: up = −y
    assert sc.coverage(np.array([0]), CENTRE).min() == pytest.approx(1.0)
    narrow = _scene(SENSOR_AXES, width=0.2)  # 0.2 m at 2 m: ≈ 5.7°, one zone pitch
    cov = narrow.coverage(np.array([0]), CENTRE)[0]
    assert 0.3 < cov.mean() < 0.7
    # the rendered scene through the simulator: the centre zones report the panel
    prof = dtofsim.load_profile("vl53l5cx").replace(extrinsics__translation_m=(0.0, 0.0, 0.0))
    m = dtofsim.simulate(f, prof, seed=0, preset="physical")
    assert np.nanmedian(m.range.reshape(-1)[CENTRE]) == pytest.approx(2.0, abs=0.1)


def test_pitch_moves_the_panel_down_the_grid_and_motion_follows_the_axis() -> None:
    down = SENSOR_AXES @ _rot(0, np.radians(-10.0))  # sensor turned 10° up: the panel drops in the image
    sc = _scene(_rot(1, np.radians(10.0)) @ SENSOR_AXES, velocity=(1.0, 0.0, 0.0))
    f_level, f_tilted = _scene(SENSOR_AXES).frame(0), sc.frame(0)
    # pitched nose-down (world Ry +10°) the sensor sees more floor at the bottom edge
    assert (f_tilted.albedo == np.float32(0.2)).mean() > (f_level.albedo == np.float32(0.2)).mean()
    assert sc.motion_m(0) == pytest.approx(0.066 * np.cos(np.radians(10.0)), rel=1e-6)
    assert _scene(down).coverage(np.array([0]), CENTRE).shape == (1, 4)
    roll, pitch, yaw = euler_zyx(np.array([[1.0, 0.0, 0.0, 0.0]]))
    assert roll == pitch == yaw == 0.0
    np.testing.assert_allclose(sensor_rotation(np.array([1.0, 0.0, 0.0, 0.0])), SENSOR_AXES, atol=1e-12)


def test_floor_offsets_recovers_the_sensor_tilt() -> None:
    """Floor readings of the bottom rows, made with the sensor 5° more nose-down than the
    (synthetic) Vicon attitude says: the fitted pitch offset is that 5°."""
    rng = np.random.default_rng(0)
    n = 60
    true_pitch = np.radians(rng.uniform(-3, 3, n))
    reported = true_pitch - np.radians(5.0)  # the Vicon body is defined 5° off
    quat = np.stack([np.cos(reported / 2), np.zeros(n), np.sin(reported / 2), np.zeros(n)], axis=1)
    height = rng.uniform(0.3, 0.5, n)
    u = zone_directions()
    dist = np.zeros((n, 64))
    for i in range(n):
        rot = sensor_rotation(quat[i:i + 1], 0.0, -np.radians(5.0))[0]
        down = -(rot @ u.T)[2]
        dist[i] = np.where(down > 0.02, height[i] / np.maximum(down, 1e-9) * u[:, 2], 9.0)
    valid = (dist < 4.0) & (dist > 0.2)
    roll_off, pitch_off = floor_offsets(quat, height, dist, valid, np.full(n, 9.0))
    assert np.degrees(pitch_off) == pytest.approx(-5.0, abs=0.2) and abs(np.degrees(roll_off)) < 0.3
