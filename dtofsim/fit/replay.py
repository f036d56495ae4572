"""Replay a capture in the simulator: the same frames, zones and reference, simulated.

`simulate_capture(profile, log)` simulates every frame of a real `ZoneLog` as the sensor saw it:
the frame's scene (`ZoneLog.scene`, e.g. the ETH panel on its floor, with the sensor's pose and
the reference's timing error) or, for logs without one, a fronto-parallel plane at the frame's
reference range. The result is a `ZoneLog` with the real log's records (frame, zone, reference)
and simulated ranges, validity and ST-style status codes, so both go through the same
statistics (`dtofsim.fit.stats`). Frames of one replay are one sequence: they share one draw of
the profile's `[conditions]`, and each sees the previous frame's scene through the sensor's own
motion (`firmware.consecutive`, docs/PHYSICS.md §14, §16).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from .. import labels as L
from ..frame import Frame, intrinsics_matrix
from ..profile import Extrinsics, SensorProfile
from ..sim.conditions import Conditions, draw_conditions
from .logs import ZoneLog

__all__ = ["REPLAY_STREAM", "plane_frame", "replay_span", "simulate_capture", "simulate_log", "st_status"]

REPLAY_STREAM = 8
"""Spawn key of the replay's own draws (the reference's timing error), a child of
`SeedSequence([seed, repeat, frame])`: never one of the simulator's streams."""


def plane_frame(planar_m: float, reflectance: float, profile: SensorProfile, width: int = 96) -> Frame:
    """A fronto-parallel Lambertian plane at planar depth `planar_m` filling the RGB camera."""
    cam = profile.camera
    height = max(8, int(round(width * cam.height / cam.width)))
    fx = 0.5 * width / math.tan(math.radians(cam.hfov_deg) / 2)
    k = intrinsics_matrix(fx, fx, (width - 1) / 2, (height - 1) / 2)
    grey = int(round(255 * min(max(reflectance, 0.0), 1.0)))
    normals = np.zeros((height, width, 3), np.float32)
    normals[..., 2] = -1.0
    return Frame(rgb=np.full((height, width, 3), grey, np.uint8), depth=np.full((height, width), planar_m, np.float32),
                 intrinsics=k, albedo=np.full((height, width), reflectance, np.float32), normals=normals,
                 source=f"plane {planar_m:.3f} m ρ={reflectance:g}")


def _zone_cos(profile: SensorProfile) -> np.ndarray:
    from ..sim.geometry import zone_rays

    return np.abs(zone_rays(profile, samples=1).centre.reshape(-1, 3)[:, 2])


def st_status(label: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """ST VL53L5CX target status codes for simulated zones: 5 valid, 10 rejected for no target in
    the previous frame, 3 rejected for σ, 255 no target (UM2884)."""
    code = np.full(np.shape(label), 255, np.int64)
    code = np.where(label == L.INCONSISTENT, 10, code)  # DROPPED_FRAME stays 255
    code = np.where(label == L.SIGMA_TOO_HIGH, 3, code)
    return np.where(valid, 5, code)


def simulate_log(profile: SensorProfile, ranges_m: np.ndarray, zones: np.ndarray, reflectance: float,
                 seed: int = 0) -> ZoneLog:
    """Simulate one `physical` frame of a plane at each planar distance in `ranges_m` and keep
    the records of `zones`: a `ZoneLog` in the same form as a real one (reference in the device's
    convention: the plane's perpendicular distance, or its radial distance per zone)."""
    from ..sim.simulate import simulate

    zones = np.asarray(zones, np.int64)
    cos = _zone_cos(profile)
    # The sensor sits at extrinsics.translation_m in the camera frame: its perpendicular distance
    # to the plane is the planar depth less the sensor's forward offset.
    dz = float(profile.extrinsics.translation_m[2])
    recs: dict[str, list[np.ndarray]] = {k: [] for k in ("frame", "zone", "range", "valid", "ref", "status")}
    for i, d in enumerate(np.asarray(ranges_m, np.float64)):
        m = simulate(plane_frame(float(d) + dz, reflectance, profile), profile, seed=seed, preset="physical",
                     sample_id=i, keep_histogram=False)
        rng_flat = m.range.reshape(-1).astype(np.float64)
        perp = float(d)
        ref = np.full(zones.size, perp) if profile.range.reports == "perpendicular" else perp / cos[zones]
        recs["frame"].append(np.full(zones.size, i))
        recs["zone"].append(zones)
        recs["range"].append(rng_flat[zones])
        recs["valid"].append(m.valid.reshape(-1)[zones])
        recs["ref"].append(ref)
        recs["status"].append(st_status(m.label.reshape(-1)[zones], m.valid.reshape(-1)[zones]))
    a = {k: np.concatenate(v) if v else np.zeros(0) for k, v in recs.items()}
    n = a["frame"].size
    return ZoneLog(source=f"simulated {profile.name}", rows=profile.rows, cols=profile.cols,
                   frame=a["frame"].astype(np.int64), zone=a["zone"].astype(np.int64), range_m=a["range"],
                   valid=a["valid"].astype(bool), status=a["status"].astype(np.int64), reference_m=a["ref"],
                   reflectance=np.full(n, reflectance))


def _plane_distance(log: ZoneLog, rows: np.ndarray, cos: np.ndarray, reports: str) -> float:
    """A frame's plane distance (perpendicular) from its records' references."""
    ref = log.reference_m[rows]
    if reports != "perpendicular":
        ref = ref * cos[log.zone[rows]]
    return float(np.median(ref))


def replay_span(log: ZoneLog) -> int:
    """Frame numbers one replay of `log` takes: replay k's frame f is k·span + f."""
    if log.scene is not None:
        return len(log.scene)
    return int(log.frame.max()) + 1 if log.frame.size else 1


def simulate_capture(profile: SensorProfile, log: ZoneLog, *, seed: int = 0, repeats: int = 1,
                     conditions: Conditions | str | None = "draw", target_reflectance: float = 0.45) -> ZoneLog:
    """Every frame of `log` simulated `repeats` times (the `physical` preset), as a `ZoneLog`
    with the same records: frame f of repeat k is frame k·F + f, F = frames of `log`'s numbering.

    Each repeat is one sequence: `conditions="draw"` draws it from the profile's `[conditions]`
    (`SeedSequence([seed + k, 0])`: repeat k is sequence 0 of root seed seed + k), a `Conditions`
    fixes it, None is nominal. With a scene, every frame sees the previous one through the sensor's
    own motion (its velocity over one frame period) and stands where it was at a random moment
    within the reference's timing uncertainty; the simulated sensor is the scene's camera
    (extrinsics zero). Without one, a plane of `target_reflectance` at the frame's reference.
    """
    from ..sim.simulate import simulate

    scene = log.scene
    if scene is not None and scene.panel_reflectance != target_reflectance:
        scene = dataclasses.replace(scene, panel_reflectance=float(target_reflectance))
    prof = profile if scene is None else dataclasses.replace(profile, extrinsics=Extrinsics())
    order = np.argsort(log.frame, kind="stable")
    frames, starts = np.unique(log.frame[order], return_index=True)
    ends = np.r_[starts[1:], order.size]
    span = replay_span(log)
    cos = _zone_cos(profile)
    dz = float(profile.extrinsics.translation_m[2])
    n = log.frame.size
    out = {k: np.empty(repeats * n) for k in ("range",)}
    valid = np.zeros(repeats * n, bool)
    status = np.zeros(repeats * n, np.int64)
    for k in range(repeats):
        if isinstance(conditions, Conditions):
            base = conditions
        elif conditions == "draw":
            base = draw_conditions(profile, seed + k, 0)
        else:
            base = Conditions()
        for f, a, b in zip(frames, starts, ends, strict=True):
            rows = order[a:b]
            if scene is not None:
                rng = np.random.default_rng(np.random.SeedSequence([int(seed), k, int(f)], spawn_key=(REPLAY_STREAM,)))
                frame = scene.frame(int(f), rng)
                cond = dataclasses.replace(base, motion_m=scene.motion_m(int(f)))  # its own motion, not a draw
            else:
                frame = plane_frame(_plane_distance(log, rows, cos, profile.range.reports) + dz, target_reflectance, profile)
                cond = base
            m = simulate(frame, prof, seed=seed, preset="physical", sample_id=k * span + int(f), keep_histogram=False,
                         conditions=cond)
            z = log.zone[rows]
            idx = k * n + rows
            out["range"][idx] = m.range.reshape(-1)[z]
            valid[idx] = m.valid.reshape(-1)[z]
            status[idx] = st_status(m.label.reshape(-1)[z], valid[idx])
    rep = np.repeat(np.arange(repeats), n)
    cap = None if log.capture is None else np.tile(log.capture, repeats)
    return ZoneLog(source=f"simulated {profile.name} ({log.source})", rows=log.rows, cols=log.cols,
                   frame=np.tile(log.frame, repeats) + rep * span, zone=np.tile(log.zone, repeats),
                   range_m=out["range"], valid=valid, status=status, reference_m=np.tile(log.reference_m, repeats),
                   reflectance=np.full(repeats * n, float(target_reflectance)), capture=cap, names=log.names)
