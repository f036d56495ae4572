"""What the sensor of a real capture saw, frame by frame: the scene a fit simulates.

A fit that simulates an infinite plane at each reference range compares the device with a scene
it never saw. In the ETH Matrix-ToF approach flights the target is a wooden panel about 0.6 m
wide standing on the floor, and the sensor is 5° pitched down on a drone that pitches, rolls and
yaws by up to ±15° while it accelerates: beyond ≈2.7 m the panel no longer fills the centre 2×2
zones, a drone 0.3 m to the side of the panel leaves one column of them on the wall behind, and
the lower zones see the floor before the panel. `PanelScene` holds, per ToF frame, the sensor's
pose against the panel and the floor; `PanelScene.frame(i)` renders the depth, reflectance and
normals that frame saw, in the sensor's own pinhole camera, for `dtofsim.simulate`
(docs/PHYSICS.md §16).

World frame (Vicon): x towards the panel, y left, z up, floor at z = 0, metres. Sensor frame:
x right, y down, z forward (PHYSICS.md §2).

The sensor's attitude is the drone's Vicon attitude corrected by per-flight offsets: the Vicon
body frame is redefined between flights (the drone's rest pitch reads 1° in one flight and 8° in
another), so roll and pitch offsets are calibrated from the floor, which the lower zone rows see
at a distance fixed by the sensor's height and tilt (`floor_offsets`). The panel's size and
placement against its Vicon markers (`EthPanel`) were measured once from the five shared flights'
zone images (which zones report the panel's distance; docs/PHYSICS.md §16).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..frame import Frame, intrinsics_matrix
from .readout import reference_timing_sd_ms

__all__ = ["ETH_PANEL", "EthPanel", "PanelScene", "calibrate_setup", "concat_scenes", "euler_zyx", "floor_offsets",
           "sensor_rotation",
           "zone_directions"]

SENSOR_AXES = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
"""Columns: the sensor's x (right), y (down), z (forward) in world coordinates at zero attitude."""


@dataclass(frozen=True)
class EthPanel:
    """The ETH approach flights' setup: the target panel and how the sensor sits on the drone.

    The panel is a rectangle facing −x that stands on the floor: `width_m` wide, its centre
    `y_offset_m` from the Vicon `Surface` body along y, its top edge at the height of the `Surface`
    body (the markers sit on it) and its front face in the `Surface` body's x plane (any offset of
    the face from the markers ends in the fitted bias, `noise.bias_m`). `mount_yaw_deg` (> 0: to
    the right) and `mount_pitch_deg` (> 0: up) turn the sensor against its floor-calibrated attitude
    (the floor fixes roll and pitch of the lower rows; these are what the panel's place in the
    centre zones adds). `floor_reflectance`: the grey mat the panel stands on (assumed; the
    captures hardly constrain it). `reference_timing_sd_ms`: σ of the moment a frame's Vicon
    reference stands for against the moment the sensor measured it (every stream is stamped with
    the ToF tick; `dtofsim.fit.readout.reference_timing_sd_ms`). Measured with `calibrate_setup` on
    A0, A1, A2, A4 and A6 (and any four of them give 0.68–0.73 m, −0.025–0 m, 0.0–1.0° and
    1.4–1.6°, and 8.5–15.3 ms; docs/PHYSICS.md §16).
    """

    width_m: float = 0.71
    y_offset_m: float = -0.01
    mount_yaw_deg: float = 0.4
    mount_pitch_deg: float = 1.5
    floor_reflectance: float = 0.2
    reference_timing_sd_ms: float = 12.7

    @property
    def timing_width_s(self) -> float:
        """The reference timing error as `PanelScene.timing_s` (the width of a uniform draw with
        that σ: σ·√12)."""
        return self.reference_timing_sd_ms * math.sqrt(12.0) / 1000.0

    def mount(self) -> np.ndarray:
        """(3, 3) rotation of the sensor's axes by the mounting offsets, in the sensor frame."""
        return _rot(1, np.radians(self.mount_yaw_deg)) @ _rot(0, np.radians(self.mount_pitch_deg))


ETH_PANEL = EthPanel()


def euler_zyx(quat: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(roll, pitch, yaw) in radians of (..., 4) quaternions (w, x, y, z), R = Rz(yaw)·Ry(pitch)·Rx(roll)."""
    q = np.asarray(quat, np.float64)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    w, x, y, z = np.moveaxis(q, -1, 0)
    roll = np.arctan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = np.arcsin(np.clip(2 * (w * y - z * x), -1.0, 1.0))
    yaw = np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return roll, pitch, yaw


def _rot(axis: int, angle: np.ndarray) -> np.ndarray:
    a = np.asarray(angle, np.float64)
    c, s = np.cos(a), np.sin(a)
    out = np.zeros((*a.shape, 3, 3))
    i, j = [(1, 2), (0, 2), (0, 1)][axis]
    out[..., axis, axis] = 1.0
    out[..., i, i] = c
    out[..., j, j] = c
    sign = -1.0 if axis == 1 else 1.0  # Ry has +sin above the diagonal
    out[..., i, j] = -s * sign
    out[..., j, i] = s * sign
    return out


def sensor_rotation(quat: np.ndarray, roll_off: float = 0.0, pitch_off: float = 0.0, yaw_off: float = 0.0) -> np.ndarray:
    """(..., 3, 3) the sensor's axes as world columns: Rz(yaw − yaw_off)·Ry(pitch − pitch_off)·
    Rx(roll − roll_off)·SENSOR_AXES, angles (radians) from the drone's Vicon quaternions."""
    roll, pitch, yaw = euler_zyx(quat)
    return _rot(2, yaw - yaw_off) @ _rot(1, pitch - pitch_off) @ _rot(0, roll - roll_off) @ SENSOR_AXES


def zone_directions(rows: int = 8, cols: int = 8, fov_deg: tuple[float, float] = (45.0, 45.0)) -> np.ndarray:
    """(rows·cols, 3) unit zone-centre directions in the sensor frame (PHYSICS.md §2)."""
    px, py = np.deg2rad(fov_deg[0] / cols), np.deg2rad(fov_deg[1] / rows)
    ax = np.tile((np.arange(cols) + 0.5 - cols / 2) * px, rows)
    ay = np.repeat((np.arange(rows) + 0.5 - rows / 2) * py, cols)
    d = np.stack([np.tan(ax), np.tan(ay), np.ones_like(ax)], axis=1)
    return d / np.linalg.norm(d, axis=1, keepdims=True)


def floor_offsets(quat: np.ndarray, height_m: np.ndarray, distance_m: np.ndarray, valid: np.ndarray,
                  panel_m: np.ndarray, zones: np.ndarray | None = None) -> tuple[float, float]:
    """(roll_off, pitch_off) in radians that make the floor where the lower zones see it.

    A zone of the bottom two rows (default) whose ray meets the floor at perpendicular distance
    h / (down-component of its direction), h the sensor height, reports that distance; the
    offsets between the drone's Vicon attitude and the sensor's are fitted to all such valid
    readings of frames in flight (robust least squares on the relative error; readings within
    0.3 m of the panel's distance `panel_m` are left out: those zones may see the panel).
    """
    from scipy.optimize import least_squares

    zs = np.arange(48, 64) if zones is None else np.asarray(zones)
    u = zone_directions()[zs]
    keep = (height_m > 0.15)
    obs = distance_m[keep][:, zs]
    ok = valid[keep][:, zs] & (np.abs(obs - panel_m[keep][:, None]) > 0.3) & (obs > 0.2)
    q, h = quat[keep], height_m[keep]

    def floor_distance(x: np.ndarray) -> np.ndarray:
        rot = sensor_rotation(q, x[0], x[1])
        down = -np.einsum("nij,zj->nzi", rot, u)[..., 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            return np.where(down > 0.02, h[:, None] / down, np.nan) * u[None, :, 2]

    use = ok & (floor_distance(np.zeros(2)) < 3.5)  # the readings that see the floor (a fixed set)

    def residual(x: np.ndarray) -> np.ndarray:
        perp = floor_distance(x)[use]
        return np.where(np.isfinite(perp), (obs[use] - np.nan_to_num(perp)) / np.maximum(np.nan_to_num(perp, nan=1.0), 0.3), 1.0)

    if use.sum() < 20:
        return 0.0, 0.0
    fit = least_squares(residual, [0.0, 0.0], loss="soft_l1", f_scale=0.05)
    return float(fit.x[0]), float(fit.x[1])


@dataclass(frozen=True)
class PanelScene:
    """Per-frame scene of a capture: a sensor facing a panel that stands on a floor.

    Attributes (F frames; world frame, see the module docstring):
        rotation: (F, 3, 3) the sensor's axes (x right, y down, z forward) as world columns.
        position_m: (F, 3) the sensor's position.
        velocity_m_s: (F, 3) its velocity.
        panel_x_m, panel_y_m, panel_top_m: (F,) the panel's front plane, centre along y and top.
        panel_width_m: its width.
        panel_reflectance, floor_reflectance: Lambertian reflectances.
        frame_period_s: the ToF frame period (firmware.consecutive's previous frame is one
            period earlier).
        timing_s: timing uncertainty of the reference: a frame is measured at an unknown moment
            within ±timing_s/2 of the time its reference is taken at (every stream is stamped with
            the frame tick; `EthPanel.timing_width_s`), so a simulated frame sees the scene that
            much earlier or later, and the reference is off by velocity·offset, as the real one is.
    """

    rotation: np.ndarray
    position_m: np.ndarray
    velocity_m_s: np.ndarray
    panel_x_m: np.ndarray
    panel_y_m: np.ndarray
    panel_top_m: np.ndarray
    panel_width_m: float
    panel_reflectance: float
    floor_reflectance: float
    frame_period_s: float
    timing_s: float

    def __len__(self) -> int:
        return int(self.position_m.shape[0])

    def motion_m(self, i: int) -> float:
        """The sensor's displacement along its axis over one frame period (> 0 towards the scene)."""
        return float(self.velocity_m_s[i] @ self.rotation[i][:, 2]) * self.frame_period_s

    def coverage(self, i: np.ndarray, zones: np.ndarray, samples: int = 6) -> np.ndarray:
        """(len(i), len(zones)) share of each zone's iFoV that meets the panel before the floor."""
        i = np.asarray(i, np.int64)
        off = ((np.arange(samples) + 0.5) / samples - 0.5) * np.deg2rad(45.0 / 8)
        centres = zone_directions()[np.asarray(zones)]
        ax = np.arctan2(centres[:, 0], centres[:, 2])[:, None, None] + off[None, :, None]
        ay = np.arctan2(centres[:, 1], centres[:, 2])[:, None, None] + off[None, None, :]
        ax, ay = np.broadcast_arrays(ax, ay)
        d = np.stack([np.tan(ax), np.tan(ay), np.ones_like(ax)], -1).reshape(len(zones), -1, 3)
        world = np.einsum("nij,zsj->nzsi", self.rotation[i], d)
        _, panel = self._hit(world, i)
        return panel.mean(axis=-1)

    def _hit(self, world: np.ndarray, i: np.ndarray, offset_m: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Distance along `world` directions (…, 3) from frame i's sensor (moved by `offset_m`) to
        the first surface (inf where none), and whether that surface is the panel; `i` broadcasts
        over the first axis."""
        pos = self.position_m[i] if offset_m is None else self.position_m[i] + offset_m
        shape = (-1,) + (1,) * (world.ndim - 2)
        px = (self.panel_x_m[i] - pos[:, 0]).reshape(shape)
        py = (self.panel_y_m[i]).reshape(shape)
        top = self.panel_top_m[i].reshape(shape)
        x0, y0, z0 = (pos[:, k].reshape(shape) for k in range(3))
        with np.errstate(divide="ignore", invalid="ignore"):
            tp = np.where(world[..., 0] > 1e-9, px / world[..., 0], np.inf)
            hy = y0 + tp * world[..., 1]
            hz = z0 + tp * world[..., 2]
            tf = np.where(world[..., 2] < -1e-9, z0 / -world[..., 2], np.inf)
        on_panel = np.isfinite(tp) & (np.abs(hy - py) <= self.panel_width_m / 2) & (hz >= 0.0) & (hz <= top) & (tp <= tf)
        return np.where(on_panel, tp, tf), on_panel

    def frame(self, i: int, rng: np.random.Generator | None = None, size: int = 96, fov_deg: float = 60.0) -> Frame:
        """The ground truth of frame `i` in the sensor's own pinhole camera (`size`² pixels over
        `fov_deg`, which covers a 45° zone grid): planar depth (0 where the ray meets nothing:
        the wall behind is beyond the sensor's range), reflectance and normals. With `rng`, the
        sensor stands where it was at a random moment within the reference's timing
        uncertainty (see the class docstring)."""
        f = 0.5 * size / math.tan(math.radians(fov_deg) / 2)
        k = intrinsics_matrix(f, f, (size - 1) / 2, (size - 1) / 2)
        uu, vv = np.meshgrid(np.arange(size, dtype=np.float64), np.arange(size, dtype=np.float64))
        cam = np.stack([(uu - k[0, 2]) / f, (vv - k[1, 2]) / f, np.ones_like(uu)], -1).reshape(-1, 3)
        rot = self.rotation[i]
        world = cam @ rot.T  # unit z in the sensor frame: the distance along it is planar depth
        offset = None
        if rng is not None and self.timing_s > 0:
            offset = self.velocity_m_s[i] * (float(rng.uniform(-0.5, 0.5)) * self.timing_s)
        t, panel = self._hit(world[None], np.array([i]), offset)
        t, panel = t[0], panel[0]
        seen = np.isfinite(t) & (t < 50.0)
        depth = np.where(seen, t, 0.0).reshape(size, size).astype(np.float32)
        albedo = np.where(panel, self.panel_reflectance, np.where(seen, self.floor_reflectance, 0.0))
        albedo = albedo.reshape(size, size).astype(np.float32)
        n_world = np.where(panel[:, None], np.array([-1.0, 0.0, 0.0]), np.array([0.0, 0.0, 1.0]))
        normals = (n_world @ rot).reshape(size, size, 3).astype(np.float32)  # world → sensor: Rᵀ·n
        return Frame(rgb=np.zeros((size, size, 3), np.uint8), depth=depth, intrinsics=k, albedo=albedo,
                     normals=normals, source=f"panel scene frame {i}")


def concat_scenes(scenes: list[PanelScene]) -> PanelScene:
    """Several captures' scenes as one, frames in order (panel size and reflectances of the first)."""
    first = scenes[0]
    cat = lambda name: np.concatenate([getattr(s, name) for s in scenes])  # noqa: E731
    return PanelScene(rotation=cat("rotation"), position_m=cat("position_m"), velocity_m_s=cat("velocity_m_s"),
                      panel_x_m=cat("panel_x_m"), panel_y_m=cat("panel_y_m"), panel_top_m=cat("panel_top_m"),
                      panel_width_m=first.panel_width_m, panel_reflectance=first.panel_reflectance,
                      floor_reflectance=first.floor_reflectance, frame_period_s=first.frame_period_s,
                      timing_s=first.timing_s)


def _with_setup(scene: PanelScene, old: EthPanel, new: EthPanel) -> PanelScene:
    """`scene` (built with setup `old`) as it would be with setup `new`."""
    from dataclasses import replace

    return replace(scene, rotation=scene.rotation @ old.mount().T @ new.mount(), panel_width_m=new.width_m,
                   panel_y_m=scene.panel_y_m + (new.y_offset_m - old.y_offset_m), timing_s=new.timing_width_s)


def calibrate_setup(logs: list, start: EthPanel = ETH_PANEL, min_range_m: float = 1.5) -> EthPanel:
    """The panel width, its y offset and the sensor's mounting offsets that best explain which of
    the selected zones report the panel, over captures read with setup `start` (each with a scene).

    Maximum likelihood under a link that needs no simulation: a zone is valid with probability
    σ(k·(ln c − 2 ln r + a_i)), c the share of its iFoV on the panel, r the reference range, k and
    one a_i per capture (its photon budget) fitted alongside; records from `min_range_m` on, where
    a partly covered zone is near the detection threshold, so its validity shows where the panel
    is. The reference's timing σ comes from the frame-mean residuals' growth with speed
    (`dtofsim.fit.readout.reference_timing_sd_ms`). Geometry and timing only: the budget, noise
    and firmware come from `sensors fit`."""
    from dataclasses import replace

    from scipy.optimize import minimize

    data = []
    for lg in logs:
        if lg.scene is None:
            raise ValueError(f"{lg.source}: calibrate_setup needs captures with a scene (Vicon attitude)")
        m = lg.reference_m >= min_range_m
        frames = np.unique(lg.frame[m])
        zones = np.unique(lg.zone[m])
        data.append((lg, m, frames, zones))

    def setup(x: np.ndarray) -> EthPanel:
        return replace(start, width_m=float(x[0]), y_offset_m=float(x[1]), mount_yaw_deg=float(x[2]),
                       mount_pitch_deg=float(x[3]))

    def nll(x: np.ndarray) -> float:
        new = setup(x)
        total = 0.0
        for (lg, m, frames, zones), a in zip(data, x[5:], strict=True):
            cov = _with_setup(lg.scene, start, new).coverage(frames, zones, samples=4)
            c = cov[np.searchsorted(frames, lg.frame[m]), np.searchsorted(zones, lg.zone[m])]
            z = x[4] * (np.log(np.maximum(c, 1e-3)) - 2 * np.log(lg.reference_m[m]) + a)
            p = np.clip(1 / (1 + np.exp(-z)), 1e-6, 1 - 1e-6)
            v = lg.valid[m]
            total -= float(np.sum(np.where(v, np.log(p), np.log(1 - p))))
        return total

    x0 = np.r_[start.width_m, start.y_offset_m, start.mount_yaw_deg, start.mount_pitch_deg, 2.0, np.full(len(data), 2.5)]
    fit = minimize(nll, x0, method="Nelder-Mead", options={"maxiter": 4000, "xatol": 1e-3, "fatol": 1e-2})
    timing = reference_timing_sd_ms(logs)
    found = setup(fit.x)
    return found if timing is None else replace(found, reference_timing_sd_ms=round(timing, 2))
