"""Fit a sensor profile's photon budget and range noise to a real zone log (`dtofsim sensors fit`).

Fit the physics, not the file: the log's per-bin statistics (`dtofsim.fit.stats`) are matched by
a handful of physical parameters, each meaningful on any other capture of the same device:

1. `photons.signal_at_1m` (the photon budget) so that simulated planes of the target's
   reflectance at the log's reference ranges are valid as often as the device was: the dropout
   with range then follows from Poisson counting, ambient and the firmware rules of the base.
2. `noise.floor_m` and `noise.growth`: the real robust σ² per bin, less the simulated shot-noise
   σ², less the per-zone and per-frame parts, fitted as floor² + (growth·range)² (non-negative
   least squares).
3. `noise.bias_m` and `noise.gain`: the median residual per bin, less the simulator's own, fitted
   as bias + gain·range; `noise.zone_offset_m` from the spread of per-zone medians and
   `noise.frame_drift_m` from the part of the residual that all zones of a frame share.

Valid-but-wrong returns are counted apart (they calibrate `ra`, not the noise) and reported.
"""

from __future__ import annotations

import dataclasses
import math
import re
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..frame import Frame, intrinsics_matrix
from ..profile import SensorProfile, profile_from_toml_text
from .logs import LogError, ZoneLog
from .provenance import write_provenance
from .stats import BinStats, bin_edges, bin_stats, robust_sigma, wrong_mask, zone_offsets

__all__ = ["FitResult", "fit_profile", "plane_frame", "set_toml_value", "simulate_log"]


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
    recs: dict[str, list[np.ndarray]] = {k: [] for k in ("frame", "zone", "range", "valid", "ref")}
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
    a = {k: np.concatenate(v) if v else np.zeros(0) for k, v in recs.items()}
    n = a["frame"].size
    return ZoneLog(source=f"simulated {profile.name}", rows=profile.rows, cols=profile.cols,
                   frame=a["frame"].astype(np.int64), zone=a["zone"].astype(np.int64), range_m=a["range"],
                   valid=a["valid"].astype(bool), status=np.full(n, -1), reference_m=a["ref"],
                   reflectance=np.full(n, reflectance))


def _sim_ranges(log: ZoneLog, real: list[BinStats], per_bin: int) -> tuple[np.ndarray, np.ndarray]:
    """The reference ranges to simulate: `per_bin` per usable bin, evenly spaced through the
    bin's real frames (each used repeatedly where the bin has fewer; deterministic, and every
    simulated frame has its own seed), and the zone set of the log."""
    frame_ref: dict[int, float] = {}
    for f, r in zip(log.frame, log.reference_m, strict=True):
        frame_ref.setdefault(int(f), float(r))
    fr = np.array(sorted(frame_ref))
    refs = np.array([frame_ref[f] for f in fr])
    out = []
    for b in real:
        if not b.enough:
            continue
        inb = np.sort(refs[(refs >= b.lo_m) & (refs < b.hi_m)])
        if inb.size:
            inb = inb[np.linspace(0, inb.size - 1, per_bin).round().astype(int)]
        out.append(inb)
    zones = np.unique(log.zone)
    return (np.concatenate(out) if out else np.zeros(0)), zones


def _sim_stats(profile: SensorProfile, ranges: np.ndarray, zones: np.ndarray, reflectance: float,
               edges: np.ndarray, seed: int) -> tuple[list[BinStats], ZoneLog]:
    sim = simulate_log(profile, ranges, zones, reflectance, seed=seed)
    return bin_stats(sim, edges, min_frames=1, min_records=1), sim


def _common_mode(log: ZoneLog, wrong_m: float, wrong_rel: float) -> tuple[float, float]:
    """(σ of the per-frame shared residual, σ of the zone-independent residual), pooled over
    frames where ≥ 2 zones are valid: Var(mean) = σ_c² + σ_i²/k, Var(e − mean) = σ_i²(1 − 1/k)."""
    res = log.range_m - log.reference_m
    ok = log.valid & np.isfinite(res) & ~wrong_mask(res, log.reference_m, wrong_m, wrong_rel)
    f = log.frame[ok]
    e = res[ok]
    if f.size == 0:
        return 0.0, float("nan")
    uniq, inv, count = np.unique(f, return_inverse=True, return_counts=True)
    mean = np.bincount(inv, weights=e) / count
    use = count[inv] >= 2
    if use.sum() < 6:
        return 0.0, float("nan")
    k = float(np.median(count[count >= 2]))
    diff = (e - mean[inv])[use]
    s_i = robust_sigma(diff) / math.sqrt(max(1.0 - 1.0 / k, 1e-6))
    s_mean = robust_sigma(mean[count >= 2])
    s_c = math.sqrt(max(s_mean**2 - s_i**2 / k, 0.0))
    return s_c, s_i


@dataclass
class FitResult:
    """What `fit_profile` found: the fitted profile and TOML, real and simulated bin statistics."""

    profile: SensorProfile
    toml_text: str
    real: list[BinStats]
    sim: list[BinStats]
    fitted: dict[str, float]
    source: str
    target_reflectance: float
    lag_ms: float | None
    wrong_fraction: float
    zone_offsets_m: dict[int, float] = field(default_factory=dict)
    note: str = ""

    def as_dict(self) -> dict[str, Any]:
        """JSON-ready summary (the `--json` output)."""
        return {"source": self.source, "profile": self.profile.name, "target_reflectance": self.target_reflectance,
                "lag_ms": self.lag_ms, "wrong_fraction": self.wrong_fraction, "fitted": self.fitted,
                "zone_offsets_m": {str(k): v for k, v in self.zone_offsets_m.items()}, "note": self.note,
                "bins": [{"real": r.as_dict(), "sim": s.as_dict()} for r, s in zip(self.real, self.sim, strict=True)]}


def _fmt(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        return f"{value:.6g}"
    if isinstance(value, str):
        return '"' + value.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(value, list | tuple):
        return "[" + ", ".join(_fmt(v) for v in value) + "]"
    raise TypeError(f"cannot write {value!r} to TOML")


def set_toml_value(text: str, section: str, key: str, value: Any) -> str:
    """Set `key = value` in `[section]` of TOML `text`, keeping every comment and other line:
    replace the key's line if present, else add it under the section header, else append the
    section. (Only plain `key = value` lines are touched; enough for profile scalars.)"""
    lines = text.splitlines()
    header = re.compile(r"^\s*\[([^\[\]]+)\]\s*(#.*)?$")
    start = None
    end = len(lines)
    for i, line in enumerate(lines):
        m = header.match(line)
        if m:
            if start is not None:
                end = i
                break
            if m.group(1).strip() == section:
                start = i
    new = f"{key} = {_fmt(value)}"
    if start is None:
        while lines and not lines[-1].strip():
            lines.pop()
        return "\n".join([*lines, "", f"[{section}]", new]) + "\n"
    keyline = re.compile(rf"^\s*{re.escape(key)}\s*=")
    for i in range(start + 1, end):
        if keyline.match(lines[i]):
            comment = lines[i].split("#", 1)[1] if "#" in lines[i] and not isinstance(value, str) else None
            lines[i] = new + (f"  # {comment.strip()}" if comment else "")
            return "\n".join(lines) + "\n"
    last = start
    for i in range(start + 1, end):
        if lines[i].strip():
            last = i
    lines.insert(last + 1, new)
    return "\n".join(lines) + "\n"


def _golden(f: Any, lo: float, hi: float, iters: int) -> float:
    """Golden-section minimum of a unimodal f on [lo, hi]."""
    g = (math.sqrt(5) - 1) / 2
    a, b = lo, hi
    c, d = b - g * (b - a), a + g * (b - a)
    fc, fd = f(c), f(d)
    for _ in range(iters):
        if fc <= fd:
            b, d, fd = d, c, fc
            c = b - g * (b - a)
            fc = f(c)
        else:
            a, c, fc = c, d, fd
            d = a + g * (b - a)
            fd = f(d)
    return (a + b) / 2


def fit_profile(log: ZoneLog, base: SensorProfile, *, target_reflectance: float = 0.45,
                edges: np.ndarray | None = None, min_frames: int = 5, min_records: int = 20,
                frames_per_bin: int = 24, report_frames_per_bin: int = 96, seed: int = 0,
                fit_zone_offsets: bool = False, wrong_m: float = 0.15, wrong_rel: float = 0.05) -> FitResult:
    """Fit `base`'s photon budget and range noise to `log` (see the module docstring).

    `fit_zone_offsets` writes the spread of per-zone median offsets as `noise.zone_offset_m`
    (fixed per device); otherwise that spread stays part of the random floor. The per-zone
    offsets are reported either way."""
    if (log.rows, log.cols) != (base.rows, base.cols):
        raise LogError(f"{log.source}: the log has {log.rows}×{log.cols} zones, the base profile {base.name!r} "
                       f"{base.rows}×{base.cols}")
    if not 0.0 < target_reflectance <= 1.0:
        raise ValueError(f"target_reflectance: expected a value in (0, 1], got {target_reflectance!r}")
    edges = bin_edges() if edges is None else np.asarray(edges, np.float64)
    kw = {"wrong_m": wrong_m, "wrong_rel": wrong_rel}
    real = bin_stats(log, edges, min_frames=min_frames, min_records=min_records, **kw)
    usable = [b for b in real if b.enough]
    if len(usable) < 2:
        counts = ", ".join(f"{b.lo_m:g}–{b.hi_m:g} m: {b.frames}" for b in real)
        raise LogError(f"{log.source}: too few frames per bin to fit (need ≥ {min_frames} frames and ≥ {min_records} "
                       f"records in at least 2 bins; frames per bin: {counts})")
    ranges, zones = _sim_ranges(log, real, frames_per_bin)
    quiet = dataclasses.replace(base, noise=dataclasses.replace(base.noise, enabled=False))
    w = np.array([b.records for b in usable], np.float64)
    vf_real = np.array([b.valid_fraction for b in usable])
    b0 = base.photons.signal_at_1m

    def with_budget(p: SensorProfile, budget: float) -> SensorProfile:
        return dataclasses.replace(p, photons=dataclasses.replace(p.photons, signal_at_1m=float(budget)))

    def usable_sim(stats: list[BinStats]) -> list[BinStats]:
        by = {(s.lo_m, s.hi_m): s for s in stats}
        return [by[(b.lo_m, b.hi_m)] for b in usable]

    def loss(log_budget: float) -> float:
        st, _ = _sim_stats(with_budget(quiet, 10**log_budget), ranges, zones, target_reflectance, edges, seed)
        vf = np.array([s.valid_fraction for s in usable_sim(st)])
        return float(np.sum(w * (vf - vf_real) ** 2) / w.sum()) + 1e-4 * (log_budget - math.log10(b0)) ** 2

    budget = 10 ** _golden(loss, math.log10(b0) - 1.5, math.log10(b0) + 1.5, 14)
    fitted_quiet = with_budget(quiet, budget)
    sim0, _ = _sim_stats(fitted_quiet, ranges, zones, target_reflectance, edges, seed)
    sim0u = usable_sim(sim0)
    # Bias and gain: what the device adds beyond the simulator's own bias.
    r_b = np.array([b.range_m for b in usable])
    db = np.array([b.bias_m - (s.bias_m if math.isfinite(s.bias_m) else 0.0) for b, s in zip(usable, sim0u, strict=True)])
    okb = np.isfinite(db)
    a_mat = np.stack([np.ones(okb.sum()), r_b[okb]], axis=1) * np.sqrt(w[okb])[:, None]
    bias_m, gain = np.linalg.lstsq(a_mat, db[okb] * np.sqrt(w[okb]), rcond=None)[0]
    offsets = zone_offsets(log, float(bias_m), float(gain), min_records=min_records, **kw)
    zone_sd = 0.0  # by default the per-zone spread stays in the random floor: with few zones a
    # fixed offset per zone depends on which offsets the device seed draws for them
    if fit_zone_offsets and len(offsets) >= 3:
        sampling = np.nanmedian([b.sigma_m for b in usable]) ** 2 / max(min_records, 1)
        zone_sd = math.sqrt(max(float(np.var(list(offsets.values()), ddof=1)) - sampling, 0.0))
    drift, _ = _common_mode(log, wrong_m, wrong_rel)
    # σ² = shot² + floor² + (growth·r)² + drift² + zone²; the first from the simulator.
    from scipy.optimize import nnls

    s_real = np.array([b.sigma_m for b in usable])
    s_shot = np.array([s.sigma_m if math.isfinite(s.sigma_m) else 0.0 for s in sim0u])
    y = s_real**2 - s_shot**2 - drift**2 - zone_sd**2
    oky = np.isfinite(y)
    # One equation per bin (not per record): the bin with most frames must not decide the shape.
    coef, _ = nnls(np.stack([np.ones(oky.sum()), r_b[oky] ** 2], axis=1), np.maximum(y[oky], 0.0))
    floor_m, growth = math.sqrt(coef[0]), math.sqrt(coef[1])
    fitted = {"photons.signal_at_1m": float(budget), "noise.floor_m": floor_m, "noise.growth": growth,
              "noise.frame_drift_m": float(drift), "noise.bias_m": float(bias_m), "noise.gain": float(gain),
              "noise.zone_offset_m": float(zone_sd)}
    n_valid = sum(b.records * b.valid_fraction for b in usable)
    wrong = sum(b.records * b.valid_fraction * (b.wrong_fraction if math.isfinite(b.wrong_fraction) else 0.0) for b in usable)
    wrong_fraction = float(wrong / n_valid) if n_valid else float("nan")
    text = base.toml_text
    for key, value in fitted.items():
        sec, name = key.split(".")
        text = set_toml_value(text, sec, name, round(value, 6 if abs(value) < 1 else 1))
    text = set_toml_value(text, "noise", "enabled", True)
    lag = f", clock lag {log.lag_ms:.0f} ms" if log.lag_ms is not None else ""
    prov = [f"# Fitted by `dtofsim sensors fit` from {log.source} ({log.n_frames} frames, {len(log)} records{lag}),",
            f"# base profile {base.name} (sha256 {base.sha256[:12]}), target reflectance {target_reflectance:g}:",
            "# " + ", ".join(f"{k} = {v:.4g}" for k, v in fitted.items()) + ".",
            f"# Valid-but-wrong returns (not noise; they calibrate realism.ra): {wrong_fraction:.3f} of valid returns."]
    text = write_provenance(text, "sensors fit", prov)  # replaces an earlier fit's block: never stacked
    prof = profile_from_toml_text(text, f"<fit of {base.name}>")
    ranges_r, _ = _sim_ranges(log, real, report_frames_per_bin)
    sim, _ = _sim_stats(prof, ranges_r, zones, target_reflectance, edges, seed + 1)
    return FitResult(profile=prof, toml_text=text, real=real, sim=sim, fitted=fitted, source=log.source,
                     target_reflectance=target_reflectance, lag_ms=log.lag_ms, wrong_fraction=wrong_fraction,
                     zone_offsets_m=offsets, note=log.note)
