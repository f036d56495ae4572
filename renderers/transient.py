"""Per-zone time histograms of a scene with mitransient (the `physics="transient"` path).

What is rendered: the scene without its own lights, lit only by the sensor's laser, a spot light at
the sensor origin whose cone just covers the FoV; a transient film spans the sensor's FoV and
records radiance per bin of optical path length (start 0, width 2·bin_m, `bins` bins), so a direct
return at range r lands in bin floor(r / bin_m), and a mirror's return at the mirrored path length.

Zones: the film has `supersample` square sub-pixels per zone and axis over the horizontal FoV
(rows extended to cover the vertical FoV); each sub-pixel belongs to the zone whose angular cell
(zone centres evenly spaced in angle, as `dtofsim.sim.geometry.zone_rays`) holds its centre, within
`fill_factor` of the pitch. A zone's value is the mean over its sub-pixels (one sample cone per
zone). `spp` counts samples per zone (≈ spp / supersample² per sub-pixel).

Normalisation (analytic, checked by `tests/test_transient.py` against a reference render): a
Lambertian surface of albedo ρ at distance r, lit by a point source of intensity I at incidence θ,
has radiance ρ·I·cosθ/(π r²). Multiplying the film by π / I (and by 1/units_to_m² so that r is in
metres) makes an albedo-1 plane filling a zone, facing the sensor at 1 m, sum to 1.0; other
returns scale as ρ·cosθ/r² (r in metres), the same law as the ground-truth path.

Mirrors and glass: the laser is a delta light, so with a smooth (delta) mirror the main mirror
return, laser → mirror → surface → mirror → sensor, is a caustic that path tracing cannot sample
(it renders as zero), and shadow rays through smooth glass are blocked. The transient scene
therefore makes smooth conductors and dielectrics slightly rough (`SPECULAR_ALPHA` = 0.05, GGX):
next-event estimation at the last mirror/glass vertex then finds those paths, at the cost of a
few centimetres of blur and extra noise (raise `spp`). Thin dielectrics stay smooth (Mitsuba has
no rough variant). Ray-perturbing realism components (`od`) do not move the rendered zones.

Sub-bin timing: the film bins path length with a box, so every return lands at its bin's centre,
up to ±bin_m/2 off (±7.5 cm for a 1 ns bin), where the ground-truth path splits each return
between the two nearest bin centres and peak refinement recovers sub-bin ranges
(`dtofsim.sim.histogram.splat_returns`). `time_oversample = k` renders k film bins per sensor bin
and splits each fine bin between the two sensor bins nearest its centre the same way, so the
timing error falls to ±bin_m/(2k); the film's memory grows k times.
"""

from __future__ import annotations

import logging
import math
from functools import lru_cache
from pathlib import Path
from typing import Any

import numpy as np

from .camera import MI_TO_CV, Camera
from .variant import single_thread

__all__ = ["LASER_ID", "SPECULAR_ALPHA", "SUPERSAMPLE", "load_transient_scene", "zone_index", "zone_transients"]

log = logging.getLogger(__name__)

SUPERSAMPLE = 4
"""Film sub-pixels per zone and axis."""

SPECULAR_ALPHA = 0.05
"""GGX roughness given to smooth mirrors and glass in the transient scene (see module doc)."""

LASER_ID = "dtofsim_laser"


def _rotation_matrix(rotation_deg: Any) -> np.ndarray:
    from dtofsim.sim.geometry import rotation_matrix

    ax, ay, az = (float(a) for a in rotation_deg)
    return rotation_matrix((ax, ay, az))


@lru_cache(maxsize=32)
def zone_index(rows: int, cols: int, fov_h_deg: float, fov_v_deg: float, supersample: int,
               fill_factor: float = 1.0) -> tuple[int, int, np.ndarray]:
    """Film size (width, height) and the (height·width,) zone index of each sub-pixel (-1 = none)."""
    tan_h = math.tan(math.radians(fov_h_deg) / 2)
    tan_v = math.tan(math.radians(fov_v_deg) / 2)
    width = cols * supersample
    pitch_px = 2 * tan_h / width  # film pixel pitch in tan units (square pixels)
    height = int(math.ceil(2 * tan_v / pitch_px - 1e-9))
    x = (np.arange(width) + 0.5 - width / 2) * pitch_px
    y = (np.arange(height) + 0.5 - height / 2) * pitch_px
    ax = np.arctan(x) / math.radians(fov_h_deg / cols) + cols / 2  # in zone units from the left edge
    ay = np.arctan(y) / math.radians(fov_v_deg / rows) + rows / 2
    col, row = np.floor(ax).astype(np.int64), np.floor(ay).astype(np.int64)
    fill = min(float(fill_factor), 1.0)
    ok_x = (col >= 0) & (col < cols) & (np.abs(ax - col - 0.5) <= fill / 2)
    ok_y = (row >= 0) & (row < rows) & (np.abs(ay - row - 0.5) <= fill / 2)
    idx = row[:, None] * cols + col[None, :]
    idx = np.where(ok_y[:, None] & ok_x[None, :], idx, -1).reshape(-1)
    counts = np.bincount(idx[idx >= 0], minlength=rows * cols)
    if counts.min() == 0:
        raise ValueError(f"zone grid {rows}x{cols} over {fov_h_deg}x{fov_v_deg} deg: some zones get no film "
                         f"pixel at supersample={supersample}; raise supersample")
    return width, height, idx


def _laser(cutoff_deg: float) -> dict[str, Any]:
    return {"type": "spot", "intensity": {"type": "rgb", "value": 1.0},
            "cutoff_angle": float(cutoff_deg), "beam_width": float(cutoff_deg) - 1.0}


def load_transient_scene(scene: Any, width: int, height: int, *, cutoff_deg: float,
                         units_to_m: float | None = None,
                         specular_alpha: float | None = SPECULAR_ALPHA) -> tuple[Any, Camera, float]:
    """(Mitsuba scene without its lights plus the laser, the RGB camera, units_to_m).

    `scene`: a `Frame.scene` description (procedural or file) or a path to an XML scene file.
    """
    from .scene_file import load_scene_file

    laser = _laser(cutoff_deg)
    if isinstance(scene, dict) and scene.get("kind") == "procedural":
        from .frames import procedural_camera
        from .procedural import build_scene

        built = build_scene(scene, lights=False, extra={LASER_ID: laser}, specular_alpha=specular_alpha)
        return built, procedural_camera(scene, width, height), 1.0
    if isinstance(scene, dict) and scene.get("kind") == "file":
        path, units, sensor_index = Path(scene["path"]), float(scene.get("units_to_m", 1.0)), int(scene.get("sensor_index", 0))
    elif isinstance(scene, (str, Path)):
        path, units, sensor_index = Path(scene), 1.0, 0
    else:
        raise TypeError("scene: expected a Frame.scene description (dict with kind 'procedural' or 'file') "
                        f"or an XML path, got {type(scene).__name__}")
    if units_to_m is not None:
        units = float(units_to_m)
    from .camera import camera_from_scene

    loaded, _ = load_scene_file(path, drop_emitters=True, extra_xml=_laser_xml(laser), specular_alpha=specular_alpha)
    return loaded, camera_from_scene(loaded, width, height, sensor_index=sensor_index), units


def _laser_xml(laser: dict[str, Any]) -> str:
    return (f'<emitter type="spot" id="{LASER_ID}"><rgb name="intensity" value="1"/>'
            f'<float name="cutoff_angle" value="{laser["cutoff_angle"]}"/>'
            f'<float name="beam_width" value="{laser["beam_width"]}"/></emitter>')


def _llvm() -> Any:
    from .variant import LLVM_VARIANT, llvm_usable, use_variant

    if not llvm_usable():
        raise RuntimeError("physics='transient' needs Mitsuba's llvm_ad_rgb variant (mitransient), "
                           "but no usable LLVM was found (install libllvm19)")
    mi = use_variant(LLVM_VARIANT)
    import mitransient  # noqa: F401  (registers transient_hdr_film / transient_path; needs the variant set)

    return mi


def zone_transients(scene: Any, profile: Any, *, spp: int, seed: int, width: int, height: int,
                    intrinsics: np.ndarray, max_depth: int = 8, supersample: int = SUPERSAMPLE,
                    units_to_m: float | None = None, specular_alpha: float | None = SPECULAR_ALPHA,
                    time_oversample: int = 1) -> np.ndarray:
    """(rows, cols, bins) float64 relative return energy per zone and time bin (see module doc).

    `width`, `height`, `intrinsics` are the Frame's: the RGB camera must match the scene's camera
    at that size (a ValueError otherwise), since the sensor is placed relative to it.
    `time_oversample` film bins per sensor bin (1 = one film bin per sensor bin, as before).
    """
    if spp < 1:
        raise ValueError(f"spp must be >= 1, got {spp}")
    if isinstance(time_oversample, bool) or not isinstance(time_oversample, int | np.integer) or time_oversample < 1:
        raise ValueError(f"time_oversample must be a positive integer, got {time_oversample!r}")
    mi = _llvm()
    rows, cols = int(profile.rows), int(profile.cols)
    fov_h, fov_v = (float(a) for a in profile.fov_deg)
    fill = float(getattr(getattr(profile, "zones", None), "fill_factor", 1.0))
    film_w, film_h, idx = zone_index(rows, cols, fov_h, fov_v, int(supersample), fill)
    corner_deg = math.degrees(math.atan(math.hypot(math.tan(math.radians(fov_h) / 2), math.tan(math.radians(fov_v) / 2))))
    cutoff = min(corner_deg + 2.0, 89.0)

    loaded, camera, units = load_transient_scene(scene, width, height, cutoff_deg=cutoff, units_to_m=units_to_m,
                                                 specular_alpha=specular_alpha)
    k_scene = camera.intrinsics()
    k = np.asarray(intrinsics, dtype=np.float64)
    if k.shape != (3, 3) or not np.allclose(k[:2, :3], k_scene[:2, :3], rtol=2e-3, atol=0.51):
        raise ValueError(f"intrinsics {np.round(k, 3).tolist()} do not match the scene camera at {width}x{height} "
                         f"({np.round(k_scene, 3).tolist()}): is this the scene the Frame was rendered from?")

    # Sensor pose: RGB camera (OpenCV frame) ∘ extrinsics, then back to Mitsuba's local axes.
    ext = profile.extrinsics
    sensor_cv = np.eye(4)
    sensor_cv[:3, :3] = _rotation_matrix(ext.rotation_deg)
    sensor_cv[:3, 3] = np.asarray(ext.translation_m, dtype=np.float64) / units
    to_world = camera.cv_to_world() @ sensor_cv
    to_world[:3, :3] = to_world[:3, :3] @ MI_TO_CV
    T = mi.ScalarTransform4f(to_world.tolist())
    params = mi.traverse(loaded)
    params[f"{LASER_ID}.to_world"] = T
    params.update()

    bins = int(profile.histogram.bins)
    bin_m = float(profile.histogram.bin_m)
    k_time = int(time_oversample)
    per_px = max(1, math.ceil(spp / supersample**2))
    sensor = mi.load_dict({
        "type": "perspective", "fov": fov_h, "fov_axis": "x", "to_world": T,
        "near_clip": 1e-4 / units, "far_clip": 1e4 / units,
        "film": {"type": "transient_hdr_film", "width": film_w, "height": film_h, "temporal_bins": bins * k_time,
                 "start_opl": 0.0, "bin_width_opl": 2.0 * bin_m / k_time / units, "rfilter": {"type": "box"}},
        "sampler": {"type": "independent", "sample_count": per_px},
    })
    integrator = mi.load_dict({"type": "transient_path", "max_depth": int(max_depth)})
    with single_thread():  # fixed accumulation order: same histograms every run (variant.single_thread)
        _, transient = mi.render(loaded, sensor=sensor, integrator=integrator, spp=per_px, seed=int(seed) & 0xFFFFFFFF)
        transient = np.asarray(transient, dtype=np.float64)
    tr = transient.mean(axis=-1).reshape(film_h * film_w, bins * k_time)
    ok = idx >= 0
    out = np.zeros((rows * cols, bins * k_time))
    np.add.at(out, idx[ok], tr[ok])
    counts = np.bincount(idx[ok], minlength=rows * cols).astype(np.float64)
    out *= math.pi / (units * units) / counts[:, None]
    if k_time > 1:
        out = out @ _fine_to_sensor_bins(bins, k_time)
    return out.reshape(rows, cols, bins)


def _fine_to_sensor_bins(bins: int, k: int) -> np.ndarray:
    """(bins·k, bins) weights: fine bin j (centre (j + ½)/k sensor bins) split linearly between the
    two sensor bin centres around it, as `splat_returns` splits a return; energy past the first or
    last centre stays in that bin (it lies inside it)."""
    x = (np.arange(bins * k) + 0.5) / k - 0.5  # fine centres in sensor-bin-centre units
    b0 = np.floor(x).astype(np.int64)
    frac = x - b0
    m = np.zeros((bins * k, bins))
    rows_ = np.arange(bins * k)
    lo, hi = np.clip(b0, 0, bins - 1), np.clip(b0 + 1, 0, bins - 1)
    np.add.at(m, (rows_, lo), 1.0 - frac)
    np.add.at(m, (rows_, hi), frac)
    return m
