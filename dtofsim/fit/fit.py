"""Fit a sensor profile to real captures, jointly (`dtofsim sensors fit CAPTURE...`).

Fit the physics, not the files: the captures' per-bin statistics (`dtofsim.fit.stats`, per
capture and 0.5 m bin of reference range: a *cell*) are matched by a handful of physical
parameters, each meaningful on any other capture of the same device. Every capture is replayed in
the simulator frame by frame as its sensor saw it (`dtofsim.fit.replay`: the ETH panel on its
floor with the drone's pose, or a plane at the reference), so what the scene did (a panel that
no longer fills the zones, a tilted drone, the reference's timing error) is not fitted as sensor:

1. `photons.signal_at_1m` (the photon budget, for targets of `target_reflectance`) so that the
   replays are valid as often as the device was, over all cells with enough frames;
   then, with several zones selected, each zone's own budget: their ratios are per-zone gains,
   of the target as each zone sees it (`zone_gains="scene"`: a non-uniform target, such as the
   ETH panel, a light board between dark posts; used in the replays, not written) or of the
   device (`"profile"`: written as `zones.zone_gain`);
2. `noise.bias_m` and `noise.gain`: the median residual per cell less the replay's own (the
   geometry's), fitted as bias + gain·range;
3. `noise.frame_drift_m`: the per-frame shared residual beyond the replay's (which holds the
   reference's timing error); `noise.zone_offset_m` from the spread of per-zone medians;
4. `noise.floor_m` and `noise.growth`: the real zone-independent σ² per cell (a frame's zones
   against their frame's mean) less the replay's (shot noise, tilt, the zones' sub-frame moments)
   and the zone part, as floor² + (growth·range)² (non-negative least squares, one equation per
   cell); what a frame shares (the reference's timing, drift) cancels within it;
5. `[conditions]`: each capture alone gives its own budget, floor and bias; their spread between
   captures, less the spread that the captures' finite frames alone would give, is the width of
   the distributions drawn once per sequence (docs/PROFILES.md §1.11); the range of the captures'
   own motion per frame is `conditions.motion_m`.

Valid-but-wrong returns are counted apart (they calibrate `ra`, not the noise) and reported, as
are the frames the device dropped whole where the replay surely sees the target
(`frame_dropout_rate`: in the ETH flights only within 0.75 m of the panel, so written with the range
they occur in, `firmware.frame_dropout_within_m`).
ST's status 10 is analysed against the flights' motion per frame (`status10_table`).
Leave-one-capture-out validation is `dtofsim.fit.crossval`.
"""

from __future__ import annotations

import dataclasses
import math
import re
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..profile import SensorProfile, profile_from_toml_text
from .logs import LogError, ZoneLog
from .provenance import write_provenance
from .readout import ReadoutOffsets, readout_offsets
from .replay import plane_frame, replay_span, simulate_capture
from .robust import less_group_median
from .stats import BinStats, bin_edges, bin_stats, robust_sigma, wrong_mask, zone_offsets

__all__ = ["CaptureFit", "FitResult", "fit_profile", "frame_dropout_rate", "plane_frame", "predicted_stats",
           "set_toml_value", "status10_table"]


# ------------------------------------------------------------------------------------------
# statistics per capture
# ------------------------------------------------------------------------------------------


def _per_capture(log: ZoneLog, edges: np.ndarray, **kw: Any) -> list[list[BinStats]]:
    """bin_stats of each capture (index = capture)."""
    cap = log.captures
    return [bin_stats(log.subset(cap == c), edges, **kw) for c in range(len(log.capture_names))]


def predicted_stats(profile: SensorProfile, log: ZoneLog, edges: np.ndarray, *, repeats: int = 8, seed: int = 0,
                    target_reflectance: float = 0.45, conditions: Any = "draw", zone_gains: tuple[float, ...] = (),
                    **kw: Any) -> list[list[BinStats]]:
    """What `profile` predicts for each capture of `log`: the capture replayed `repeats` times,
    each replay one sequence with its own draw of the conditions; per bin the mean over replays of
    the valid fraction, wrong share, σ and bias (each replay is one realisation, as the capture
    is: σ is taken within a replay, never across replays with different biases). `zone_gains`: the
    target's per-zone gains of a fit (`FitResult.scene_gains`), applied to these replays only."""
    if zone_gains:
        profile = _with(profile, zones__zone_gain=tuple(zone_gains))
    sim = simulate_capture(profile, log, seed=seed, repeats=repeats, conditions=conditions,
                           target_reflectance=target_reflectance)
    rep = sim.frame // replay_span(log)
    per_rep = [_per_capture(sim.subset(rep == k), edges, min_frames=1, min_records=1, **kw) for k in range(repeats)]
    out = []
    for c in range(len(log.capture_names)):
        rows = []
        for b in range(len(edges) - 1):
            reps = [per_rep[k][c][b] for k in range(repeats)]
            rows.append(_mean_stats(reps))
        out.append(rows)
    return out


def _mean_stats(reps: list[BinStats]) -> BinStats:
    def mean(name: str) -> float:
        v = np.array([getattr(r, name) for r in reps], np.float64)
        v = v[np.isfinite(v)]
        return float(v.mean()) if v.size else float("nan")

    first = reps[0]
    return dataclasses.replace(first, frames=int(sum(r.frames for r in reps)), records=int(sum(r.records for r in reps)),
                               valid_fraction=mean("valid_fraction"), wrong_fraction=mean("wrong_fraction"),
                               sigma_m=mean("sigma_m"), bias_m=mean("bias_m"), status10_fraction=mean("status10_fraction"),
                               enough=True)


def _frame_deviations(log: ZoneLog, wrong_m: float, wrong_rel: float) -> tuple[np.ndarray, ...] | None:
    """The valid, not-wrong residuals of `log` by frame: (e, inv, count, first, mean): residual per
    record, its frame's index, records per frame, a record of each frame, each frame's mean
    residual; None where fewer than 6 records."""
    res = log.range_m - log.reference_m
    ok = log.valid & np.isfinite(res) & ~wrong_mask(res, log.reference_m, wrong_m, wrong_rel)
    e = res[ok]
    if e.size < 6:
        return None
    _, first, inv, count = np.unique(log.frame[ok], return_index=True, return_inverse=True, return_counts=True)
    return e, inv, count, np.flatnonzero(ok)[first], np.bincount(inv, weights=e) / count


def _common_mode(log: ZoneLog, wrong_m: float, wrong_rel: float, bin_m: float = 0.5) -> tuple[float, float]:
    """(σ of the per-frame shared residual, σ of the zone-independent residual), pooled over
    frames where ≥ 2 zones are valid: Var(mean) = σ_c² + σ_i²/k, Var(e − mean) = σ_i²(1 − 1/k).

    Frame means are taken less the median of their capture's `bin_m` bin of reference range: a
    bias that differs between captures or moves with range is the bias's and the conditions'
    (bias + gain·range, `conditions.bias_sigma_m`), not a frame-to-frame drift."""
    got = _frame_deviations(log, wrong_m, wrong_rel)
    if got is None:
        return 0.0, float("nan")
    e, inv, count, first, mean = got
    use = count[inv] >= 2
    if use.sum() < 6:
        return 0.0, float("nan")
    k = float(np.median(count[count >= 2]))
    s_i = robust_sigma((e - mean[inv])[use]) / math.sqrt(max(1.0 - 1.0 / k, 1e-6))
    two = count >= 2
    cell = log.captures[first] * 10_000 + np.floor(log.reference_m[first] / bin_m).astype(np.int64)
    s_mean = robust_sigma(less_group_median(mean[two], cell[two]))
    s_c = math.sqrt(max(s_mean**2 - s_i**2 / k, 0.0))
    return s_c, s_i


# ------------------------------------------------------------------------------------------
# results
# ------------------------------------------------------------------------------------------


@dataclass
class CaptureFit:
    """One capture under the joint fit: its real and predicted bins, and its own fitted values
    (budget, floor, bias: what the `[conditions]` widths are estimated from)."""

    name: str
    real: list[BinStats]
    sim: list[BinStats]
    own: dict[str, float] = field(default_factory=dict)

    def as_dict(self) -> dict[str, Any]:
        return {"name": self.name, "own": self.own,
                "bins": [{"real": r.as_dict(), "sim": s.as_dict()} for r, s in zip(self.real, self.sim, strict=True)]}


@dataclass
class FitResult:
    """What `fit_profile` found: the fitted profile and TOML, real and simulated bin statistics
    pooled over all captures and per capture, the fitted values and the conditions' widths."""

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
    captures: list[CaptureFit] = field(default_factory=list)
    conditions: dict[str, Any] = field(default_factory=dict)
    status10: list[dict[str, Any]] = field(default_factory=list)
    scene_gains: tuple[float, ...] = ()  # the target's per-zone gains (rows·cols), replays only
    dropped_frames: float = 0.0  # share of frames dropped whole where the replay surely sees the target
    readout: ReadoutOffsets | None = None  # the zones' fitted measurement moments (sub-frames)
    frame_dropout: FrameDropout | None = None  # the frames dropped whole, and where

    def as_dict(self) -> dict[str, Any]:
        """JSON-ready summary (the `--json` output)."""
        return {"source": self.source, "profile": self.profile.name, "target_reflectance": self.target_reflectance,
                "lag_ms": self.lag_ms, "wrong_fraction": self.wrong_fraction, "fitted": self.fitted,
                "conditions": self.conditions, "status10": self.status10, "scene_gains": list(self.scene_gains),
                "dropped_frames": self.dropped_frames,
                "readout": None if self.readout is None else dataclasses.asdict(self.readout),
                "zone_offsets_m": {str(k): v for k, v in self.zone_offsets_m.items()}, "note": self.note,
                "bins": [{"real": r.as_dict(), "sim": s.as_dict()} for r, s in zip(self.real, self.sim, strict=True)],
                "captures": [c.as_dict() for c in self.captures]}


# ------------------------------------------------------------------------------------------
# TOML editing
# ------------------------------------------------------------------------------------------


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
    section. (Only plain one-line `key = value` lines are touched; enough for profile values.)"""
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


def _golden(f: Callable[[float], float], lo: float, hi: float, iters: int) -> float:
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


# ------------------------------------------------------------------------------------------
# the fit
# ------------------------------------------------------------------------------------------


def _with(p: SensorProfile, **values: Any) -> SensorProfile:
    """`p` with dotted fields replaced (`photons.signal_at_1m=…`)."""
    sections: dict[str, dict[str, Any]] = {}
    for key, value in values.items():
        sec, name = key.split("__")
        sections.setdefault(sec, {})[name] = value
    return dataclasses.replace(p, **{sec: dataclasses.replace(getattr(p, sec), **v) for sec, v in sections.items()})


@dataclass
class _Cells:
    """The usable (capture, bin) cells of a log: real statistics and weights."""

    keys: list[tuple[int, int]]  # (capture, bin)
    real: list[BinStats]

    @property
    def weights(self) -> np.ndarray:
        return np.array([r.records for r in self.real], np.float64)

    @property
    def range_m(self) -> np.ndarray:
        return np.array([r.range_m for r in self.real])

    def pick(self, per_capture: list[list[BinStats]]) -> list[BinStats]:
        return [per_capture[c][b] for c, b in self.keys]

    def of_capture(self, c: int) -> np.ndarray:
        return np.array([k[0] == c for k in self.keys])


def _cells(per_capture: list[list[BinStats]]) -> _Cells:
    keys = [(c, b) for c, rows in enumerate(per_capture) for b, r in enumerate(rows) if r.enough]
    return _Cells(keys, [per_capture[c][b] for c, b in keys])


def _repeats_for(cells: _Cells, frames_per_bin: int) -> int:
    """Replays needed for every usable cell to get about `frames_per_bin` simulated frames."""
    fewest = min((r.frames for r in cells.real), default=1)
    return int(min(8, max(1, math.ceil(frames_per_bin / max(fewest, 1)))))


def _fit_budget(log: ZoneLog, quiet: SensorProfile, cells: _Cells, edges: np.ndarray, reflectance: float,
                repeats: int, seed: int, iters: int, kw: dict[str, Any], decades: float = 1.0) -> float:
    """The photon budget whose replays match the cells' valid fractions (weighted least squares
    in log budget, golden section over ±`decades` around the base's)."""
    w = cells.weights
    vf_real = np.array([r.valid_fraction for r in cells.real])
    b0 = quiet.photons.signal_at_1m

    def loss(log_budget: float) -> float:
        p = _with(quiet, photons__signal_at_1m=float(10**log_budget))
        sim = simulate_capture(p, log, seed=seed, repeats=repeats, conditions=None, target_reflectance=reflectance)
        st = cells.pick(_per_capture(sim, edges, min_frames=1, min_records=1, **kw))
        vf = np.array([s.valid_fraction for s in st])
        return float(np.sum(w * (vf - vf_real) ** 2) / w.sum()) + 1e-4 * (log_budget - math.log10(b0)) ** 2

    return float(10 ** _golden(loss, math.log10(b0) - decades, math.log10(b0) + decades, iters))


@dataclass(frozen=True)
class FrameDropout:
    """Frames the device dropped whole (`frame_dropout_rate`): the share among the frames where
    the replay surely sees the target, the nearest 0.05 m above the farthest such frame
    (`within_m`, inf: none dropped) and the share among the sure frames nearer than it."""

    share: float
    within_m: float
    share_within: float
    frames: int  # dropped frames

    @property
    def writes(self) -> bool:
        """Enough dropped frames (≥ 3) to write `firmware.frame_dropout` and its range."""
        return self.frames >= 3 and self.share_within > 0.0


def frame_dropout_rate(log: ZoneLog, profile: SensorProfile, reflectance: float, seed: int, repeats: int = 2,
                       margin: float = 3.0) -> FrameDropout:
    """The frames the device dropped whole: among the frames whose every selected zone the
    replay (without dropouts, at `margin` times less photon budget than `profile`'s, so that an
    uncertain budget does not matter) finds in every repeat, those in which the device reported
    none (status 255 everywhere, where the log has status codes). There the signal is far above the
    threshold, so a frame without any return is a dropped frame, not a weak one. In the ETH
    flights they occur only within 0.75 m of the panel (PHYSICS.md §16.3), so the share is also
    given within the range where they occur (`firmware.frame_dropout_within_m`)."""
    p = _with(profile, firmware__frame_dropout=0.0, photons__signal_at_1m=profile.photons.signal_at_1m / margin)
    sim = simulate_capture(p, log, seed=seed + 53, repeats=repeats, conditions=None, target_reflectance=reflectance)
    n = log.frame.size
    frames, idx = np.unique(log.frame, return_inverse=True)
    sure = np.bincount(idx, weights=(~sim.valid.reshape(repeats, n).all(axis=0)).astype(float), minlength=frames.size) == 0
    lost = ~log.valid & ((log.status == 255) | (log.status < 0))
    all_lost = np.bincount(idx, weights=(~lost).astype(float), minlength=frames.size) == 0
    ref = np.bincount(idx, weights=log.reference_m, minlength=frames.size) / np.bincount(idx, minlength=frames.size)
    dropped = sure & all_lost
    if not dropped.any():  # none dropped, or no frame where the replay surely sees the target
        return FrameDropout(0.0, math.inf, 0.0, 0)
    within = math.floor(float(ref[dropped].max()) / 0.05 + 1.0) * 0.05  # the next 0.05 m above the farthest
    near = sure & (ref < within)
    return FrameDropout(float(dropped[sure].mean()), round(within, 2), float(dropped[near].mean()), int(dropped.sum()))


def _zone_jitter(log: ZoneLog, wrong_m: float, wrong_rel: float) -> float:
    """σ of a zone's residual against its frame's mean: the pooled within-frame variance
    Σ(e − ē)² / Σ(n − 1) over frames with ≥ 2 valid zones (records beyond 5 robust σ of the
    deviations left out). Not a robust σ (MAD): the zones' sub-frame moments make the deviations a
    few discrete levels per frame, whose MAD falls between them and does not add to the noise's."""
    got = _frame_deviations(log, wrong_m, wrong_rel)
    if got is None:
        return float("nan")
    e, inv, count, _, mean = got
    use = count[inv] >= 2
    dev, inv = (e - mean[inv])[use], inv[use]
    if dev.size < 6:
        return float("nan")
    keep = np.abs(dev) <= 5.0 * max(robust_sigma(dev), 1e-6)
    n = np.bincount(inv[keep], minlength=count.size)
    dof = float(np.sum(np.maximum(n - 1, 0)))
    return math.sqrt(float(np.sum(dev[keep] ** 2)) / dof) if dof > 0 else float("nan")


def _noise_terms(cells: _Cells, log: ZoneLog, sim_log: ZoneLog, edges: np.ndarray, zone_sd: float,
                 kw: dict[str, Any]) -> np.ndarray:
    """Per cell: the real zone-independent σ² (a frame's zones against their frame's mean,
    `_zone_jitter`) less the quiet replay's and zone²: what floor and growth explain. Within a
    frame, what the frame shares (the reference's timing, drift) cancels, so the per-zone jitter is
    not confused with it: on the ETH flights that jitter grows with range (≈ 4 mm at 0.75 m, 15 mm at
    2 m) whatever the speed, once the sub-frames' moments are in the replay (docs/PHYSICS.md §16.4)."""
    out = np.full(len(cells.keys), np.nan)
    real_cap, sim_cap = log.captures, sim_log.captures
    for i, (c, b) in enumerate(cells.keys):
        lo, hi = edges[b], edges[b + 1]
        s_real = _zone_jitter(log.subset((real_cap == c) & (log.reference_m >= lo) & (log.reference_m < hi)),
                              kw["wrong_m"], kw["wrong_rel"])
        s_sim = _zone_jitter(sim_log.subset((sim_cap == c) & (sim_log.reference_m >= lo) & (sim_log.reference_m < hi)),
                             kw["wrong_m"], kw["wrong_rel"])
        if math.isfinite(s_real):
            out[i] = s_real**2 - (s_sim if math.isfinite(s_sim) else 0.0) ** 2 - zone_sd**2
    return out


def _fit_zone_gains(log: ZoneLog, quiet: SensorProfile, edges: np.ndarray, reflectance: float, repeats: int, seed: int,
                    kw: dict[str, Any], min_frames: int, decades: float = 0.8, points: int = 11) -> dict[int, float]:
    """Each selected zone's own photon budget: replays of the whole capture at `points` budgets
    over ±`decades` around `quiet`'s, each zone's cells (capture × bin, ≥ `min_frames` real
    frames) matched on their own, the minimum refined by a parabola in log budget. Their ratios are
    the device's per-zone optical gains (`zones.zone_gain`); {} with fewer than two zones."""
    zones = np.unique(log.zone)
    if zones.size < 2:
        return {}
    per_zone = [_per_capture(log.subset(log.zone == z), edges, min_frames=min_frames, min_records=min_frames, **kw)
                for z in zones]
    cells = [_cells(pc) for pc in per_zone]
    if any(len(c.keys) < 2 for c in cells):
        return {}
    grid = math.log10(quiet.photons.signal_at_1m) + np.linspace(-decades, decades, points)
    loss = np.zeros((points, zones.size))
    for k, lb in enumerate(grid):
        sim = simulate_capture(_with(quiet, photons__signal_at_1m=float(10**lb)), log, seed=seed, repeats=repeats,
                               conditions=None, target_reflectance=reflectance)
        for j, z in enumerate(zones):
            st = cells[j].pick(_per_capture(sim.subset(sim.zone == z), edges, min_frames=1, min_records=1, **kw))
            vf = np.array([c.valid_fraction for c in st])
            real = np.array([c.valid_fraction for c in cells[j].real])
            loss[k, j] = float(np.sum(cells[j].weights * (vf - real) ** 2) / cells[j].weights.sum())
    out = {}
    for j, z in enumerate(zones):
        k = int(np.argmin(loss[:, j]))
        lb = grid[k]
        if 0 < k < points - 1:  # parabola through the minimum and its neighbours
            y0, y1, y2 = loss[k - 1, j], loss[k, j], loss[k + 1, j]
            den = y0 - 2 * y1 + y2
            if den > 0:
                lb = grid[k] + 0.5 * (y0 - y2) / den * (grid[1] - grid[0])
        out[int(z)] = float(10**lb)
    return out


@dataclass
class _Core:
    """What `_fit_core` found: the fitted values, the device's per-zone gains (rows·cols, or
    empty), the quiet replay's cell statistics, per-zone offsets, and the quiet fitted profile."""

    fitted: dict[str, float]
    gains: tuple[float, ...]
    sim0: list[BinStats]
    offsets: dict[int, float]
    quiet: SensorProfile
    noise_y: np.ndarray  # per cell, what floor and growth explain (`_noise_terms`)


def _fit_core(log: ZoneLog, base: SensorProfile, cells: _Cells, edges: np.ndarray, reflectance: float, *,
              frames_per_bin: int, seed: int, kw: dict[str, Any], fit_zone_offsets: bool, min_records: int,
              min_frames: int = 5, fit_zone_gains: bool = True, iters: int = 12) -> _Core:
    """Budget, zone gains, bias, gain, drift, floor, growth (and zone offsets) of `log` as one
    device in one condition."""
    from scipy.optimize import nnls

    # Without noise and without the base's whole-frame dropout: that is measured apart
    # (`frame_dropout_rate`), so the fit does not depend on what the base says of it.
    quiet = dataclasses.replace(base, noise=dataclasses.replace(base.noise, enabled=False),
                                firmware=dataclasses.replace(base.firmware, frame_dropout=0.0))
    repeats = _repeats_for(cells, frames_per_bin)
    budget = _fit_budget(log, quiet, cells, edges, reflectance, repeats, seed, iters, kw)
    gains: tuple[float, ...] = tuple(base.zones.zone_gain)
    if fit_zone_gains:
        own = _fit_zone_gains(log, _with(quiet, photons__signal_at_1m=budget), edges, reflectance, repeats, seed, kw,
                              min_frames)
        if own:
            mean = math.exp(float(np.mean(np.log(list(own.values())))))
            from ..sim.physics import zone_gain

            table = zone_gain(base).copy()  # the base's own gains (edge_gain or zone_gain), rescaled where fitted
            for z, b in own.items():
                table[z] *= b / mean
            gains, budget = tuple(round(float(g), 4) for g in table), mean
    fitted_quiet = _with(quiet, photons__signal_at_1m=budget, zones__zone_gain=gains)
    sim_log = simulate_capture(fitted_quiet, log, seed=seed + 101, repeats=repeats, conditions=None,
                               target_reflectance=reflectance)
    sim0 = cells.pick(_per_capture(sim_log, edges, min_frames=1, min_records=1, **kw))
    w = cells.weights
    r_b = cells.range_m
    # Bias and gain: what the device adds beyond the replay's own (geometry) bias.
    db = np.array([b.bias_m - (s.bias_m if math.isfinite(s.bias_m) else 0.0) for b, s in zip(cells.real, sim0, strict=True)])
    okb = np.isfinite(db)
    if okb.sum() >= 2:
        a_mat = np.stack([np.ones(okb.sum()), r_b[okb]], axis=1) * np.sqrt(w[okb])[:, None]
        bias_m, gain = (float(v) for v in np.linalg.lstsq(a_mat, db[okb] * np.sqrt(w[okb]), rcond=None)[0])
    else:
        bias_m, gain = float(np.nanmean(db)) if okb.any() else 0.0, 0.0
    offsets = zone_offsets(log, bias_m, gain, min_records=min_records, **kw)
    zone_sd = 0.0  # by default the per-zone spread stays in the random floor: with few zones a
    # fixed offset per zone depends on which offsets the device seed draws for them
    if fit_zone_offsets and len(offsets) >= 3:
        sampling = np.nanmedian([b.sigma_m for b in cells.real]) ** 2 / max(min_records, 1)
        zone_sd = math.sqrt(max(float(np.var(list(offsets.values()), ddof=1)) - sampling, 0.0))
    # Frame drift: the shared part of a frame's residuals beyond the replay's own (the
    # reference's timing error is shared by a frame's zones and is in the replay).
    c_real, _ = _common_mode(log, kw["wrong_m"], kw["wrong_rel"])
    c_sim, _ = _common_mode(sim_log, kw["wrong_m"], kw["wrong_rel"])
    drift = math.sqrt(max(c_real**2 - c_sim**2, 0.0))
    y = _noise_terms(cells, log, sim_log, edges, zone_sd, kw)
    oky = np.isfinite(y)
    floor_m = growth = 0.0
    if oky.sum() >= 1:
        # One equation per cell (not per record): the cell with most frames must not decide the shape.
        coef, _ = nnls(np.stack([np.ones(oky.sum()), r_b[oky] ** 2], axis=1), np.maximum(y[oky], 0.0))
        floor_m, growth = math.sqrt(coef[0]), math.sqrt(coef[1])
    fitted = {"photons.signal_at_1m": budget, "noise.floor_m": floor_m, "noise.growth": growth,
              "noise.frame_drift_m": drift, "noise.bias_m": bias_m, "noise.gain": gain, "noise.zone_offset_m": zone_sd}
    return _Core(fitted, gains, sim0, offsets, fitted_quiet, y)


MAD_SIGMA_VAR = 1.36
"""Asymptotic variance of the 1.4826·MAD σ estimate of normal data, in units of σ²/n."""


def _vf_slope(log: ZoneLog, quiet: SensorProfile, cells: _Cells, edges: np.ndarray, reflectance: float,
              budget: float, repeats: int, seed: int, kw: dict[str, Any], step: float = 0.1) -> np.ndarray:
    """(cells,) d valid fraction / d log10 budget around `budget` (a central difference of replays)."""
    vf = []
    for lb in (math.log10(budget) - step, math.log10(budget) + step):
        sim = simulate_capture(_with(quiet, photons__signal_at_1m=float(10**lb)), log, seed=seed, repeats=repeats,
                               conditions=None, target_reflectance=reflectance)
        vf.append(np.array([st.valid_fraction for st in cells.pick(_per_capture(sim, edges, min_frames=1, min_records=1, **kw))]))
    return (vf[1] - vf[0]) / (2 * step)


def _own_values(log: ZoneLog, quiet: SensorProfile, cells: _Cells, sim0: list[BinStats], joint: dict[str, float],
                edges: np.ndarray, reflectance: float, *, frames_per_bin: int, seed: int,
                kw: dict[str, Any], y: np.ndarray) -> list[dict[str, float]]:
    """Each capture's own budget, floor and bias, with the joint fit's shape (zone gains, gain,
    growth, drift: `quiet`, the joint fit without noise) held, and the sampling variance
    of each (`var_*`: what the capture's finite frames alone would spread them by): the samples the
    `[conditions]` widths are estimated from."""
    r_b = cells.range_m
    db = np.array([b.bias_m - (s.bias_m if math.isfinite(s.bias_m) else 0.0) for b, s in zip(cells.real, sim0, strict=True)])
    out: list[dict[str, float]] = []
    for c in range(len(log.capture_names)):
        sel = cells.of_capture(c)
        if sel.sum() < 2:
            out.append({})
            continue
        sub = log.subset(log.captures == c)
        real = [r for r, s in zip(cells.real, sel, strict=True) if s]
        sub_cells = _Cells([(0, b) for (_, b), s in zip(cells.keys, sel, strict=True) if s], real)
        sub = dataclasses.replace(sub, capture=None, names=(log.capture_names[c],))
        repeats = _repeats_for(sub_cells, frames_per_bin)
        budget = _fit_budget(sub, quiet, sub_cells, edges, reflectance, repeats, seed, 8, kw, decades=0.5)  # around the joint budget
        w = sub_cells.weights
        n_frames = np.array([r.frames for r in real], np.float64)
        n_valid = np.maximum(np.array([r.records * r.valid_fraction for r in real]), 1.0)
        sig = np.array([r.sigma_m for r in real])
        ok = np.isfinite(db[sel])
        wb = np.where(ok, w, 0.0)
        bias = float(np.sum(wb * np.nan_to_num(db[sel] - joint["noise.gain"] * r_b[sel])) / max(wb.sum(), 1e-12))
        var_bias = float(np.sum(wb**2 * (np.pi / 2) * np.nan_to_num(sig) ** 2 / n_valid) / max(wb.sum(), 1e-12) ** 2)
        yy = y[sel] - (joint["noise.growth"] * r_b[sel]) ** 2
        okf = np.isfinite(yy)
        wf = np.where(okf, w, 0.0)
        floor2 = float(np.sum(wf * np.nan_to_num(yy)) / max(wf.sum(), 1e-12))
        floor = math.sqrt(max(floor2, 0.0))
        var_y = 4 * np.nan_to_num(sig) ** 4 * MAD_SIGMA_VAR / n_valid  # var(σ̂²) = (2σ)²·var(σ̂)
        var_floor = float(np.sum(wf**2 * var_y) / max(wf.sum(), 1e-12) ** 2) / max(4 * floor2, (0.002) ** 2)
        # log budget: the weighted least squares of valid fractions, linearised around the optimum
        vf = np.array([r.valid_fraction for r in real])
        slope = _vf_slope(sub, quiet, sub_cells, edges, reflectance, budget, repeats, seed, kw)
        var_vf = vf * (1 - vf) / n_frames + 1.0 / (4 * n_frames**2)  # frames, not records: a frame's zones move together
        den = float(np.sum(w * slope))
        var_log10 = float(np.sum(w**2 * var_vf)) / den**2 if abs(den) > 1e-9 else float("inf")
        out.append({"photons.signal_at_1m": budget, "noise.floor_m": floor, "noise.bias_m": bias,
                    "var_ln_signal": var_log10 * math.log(10) ** 2, "var_floor_m": var_floor, "var_bias_m": var_bias})
    return out


def _between(values: list[float], sampling: list[float]) -> float:
    """σ between captures of `values` whose own sampling variances are `sampling`: the
    DerSimonian–Laird random-effects estimate (weights 1/variance, so a capture whose data barely
    constrain its value barely counts), 0 when the captures differ no more than their own noise."""
    x = np.asarray(values, np.float64)
    v = np.asarray(sampling, np.float64)
    ok = np.isfinite(x) & np.isfinite(v) & (v > 0)
    if ok.sum() < 2:
        return 0.0
    x, w = x[ok], 1.0 / v[ok]
    mean = float(np.sum(w * x) / w.sum())
    q = float(np.sum(w * (x - mean) ** 2))
    denom = float(w.sum() - np.sum(w**2) / w.sum())
    return math.sqrt(max((q - (x.size - 1)) / denom, 0.0)) if denom > 0 else 0.0


def _conditions_from(own: list[dict[str, float]], joint: dict[str, float], log: ZoneLog) -> dict[str, Any]:
    """`[conditions]` widths from the captures' own values (the spread between captures beyond
    their own sampling noise, `_between`; bounds at ±3σ) and the captures' motion per frame
    (5th–95th percentile)."""
    got = [o for o in own if o]
    cond: dict[str, Any] = {}
    if len(got) >= 2:
        s_sig = _between([math.log(o["photons.signal_at_1m"]) for o in got], [o["var_ln_signal"] for o in got])
        s_floor = _between([o["noise.floor_m"] for o in got], [o["var_floor_m"] for o in got])
        s_bias = _between([o["noise.bias_m"] for o in got], [o["var_bias_m"] for o in got])
        floor = joint["noise.floor_m"]
        cond.update({"signal_log_sigma": round(s_sig, 4), "signal_range": (round(math.exp(-3 * s_sig), 4), round(math.exp(3 * s_sig), 4)),
                     "floor_sigma_m": round(s_floor, 5),
                     "floor_range_m": (round(max(floor - 3 * s_floor, 0.0), 5), round(floor + 3 * s_floor, 5)),
                     "bias_sigma_m": round(s_bias, 5), "bias_range_m": (round(-3 * s_bias, 5), round(3 * s_bias, 5))})
    if log.scene is not None:
        motion = np.array([log.scene.motion_m(int(f)) for f in np.unique(log.frame)])
        if motion.size:
            cond["motion_m"] = (round(float(np.percentile(motion, 5)), 4), round(float(np.percentile(motion, 95)), 4))
    return cond


def status10_table(log: ZoneLog, steps_m: tuple[float, ...] = (0.0, 0.01, 0.03, 0.05, 0.08, 1.0)) -> list[dict[str, Any]]:
    """ST status 10 (a target, but none at the previous range) against the sensor's motion per
    frame: for records with a target (status 5, 9 or 10), the share flagged 10 when the zone's
    previous frame had a target (per bin of |motion| per frame) and when it had none (status 255).
    Empty without the previous statuses or the motion (a scene)."""
    if log.prev_status is None or log.scene is None:
        return []
    target = np.isin(log.status, (5, 9, 10))
    ten = log.status == 10
    motion = np.abs(np.array([log.scene.motion_m(int(f)) for f in log.frame]))
    prev_target = (log.prev_status >= 0) & (log.prev_status != 255)
    rows = []
    for lo, hi in zip(steps_m[:-1], steps_m[1:], strict=True):
        m = target & prev_target & (motion >= lo) & (motion < hi)
        rows.append({"previous": "target", "motion_m": [lo, hi], "records": int(m.sum()),
                     "status10_fraction": float(ten[m].mean()) if m.any() else float("nan"),
                     "largest_motion_m": float(motion[m].max()) if m.any() else float("nan")})
    m = target & (log.prev_status == 255)
    rows.append({"previous": "no target", "motion_m": [0.0, steps_m[-1]], "records": int(m.sum()),
                 "status10_fraction": float(ten[m].mean()) if m.any() else float("nan")})
    return rows


def fit_profile(log: ZoneLog, base: SensorProfile, *, target_reflectance: float = 0.45,
                edges: np.ndarray | None = None, min_frames: int = 5, min_records: int = 20,
                frames_per_bin: int = 12, report_repeats: int = 8, seed: int = 0,
                fit_zone_offsets: bool = False, fit_conditions: bool = True, zone_gains: str = "scene",
                wrong_m: float = 0.15, wrong_rel: float = 0.05) -> FitResult:
    """Fit `base`'s photon budget, range noise and conditions to the captures of `log` jointly
    (see the module docstring); `log` may hold one capture or several (`ZoneLog.capture`).

    `fit_zone_offsets` writes the spread of per-zone median offsets as `noise.zone_offset_m`
    (fixed per device); otherwise that spread stays part of the random floor. The per-zone
    offsets are reported either way. `zone_gains` ("scene", "profile" or "off", see the module
    docstring) decides where the selected zones' gains go. With one capture (or `fit_conditions=False`) the profile's
    `[conditions]` are left as they are. The result's per-capture and pooled tables are the fitted
    profile's predictions (`predicted_stats`, `report_repeats` replays per capture)."""
    if (log.rows, log.cols) != (base.rows, base.cols):
        raise LogError(f"{log.source}: the log has {log.rows}×{log.cols} zones, the base profile {base.name!r} "
                       f"{base.rows}×{base.cols}")
    if not 0.0 < target_reflectance <= 1.0:
        raise ValueError(f"target_reflectance: expected a value in (0, 1], got {target_reflectance!r}")
    if zone_gains not in ("scene", "profile", "off"):
        raise ValueError(f"zone_gains: expected 'scene', 'profile' or 'off', got {zone_gains!r}")
    edges = bin_edges() if edges is None else np.asarray(edges, np.float64)
    kw = {"wrong_m": wrong_m, "wrong_rel": wrong_rel}
    per_cap = _per_capture(log, edges, min_frames=min_frames, min_records=min_records, **kw)
    cells = _cells(per_cap)
    if len(cells.keys) < 2:
        counts = "; ".join(f"{name}: " + ", ".join(f"{b.lo_m:g}–{b.hi_m:g} m: {b.frames}" for b in rows)
                           for name, rows in zip(log.capture_names, per_cap, strict=True))
        raise LogError(f"{log.source}: too few frames per bin to fit (need ≥ {min_frames} frames and ≥ {min_records} "
                       f"records in at least 2 bins; frames per bin: {counts})")
    readout = readout_offsets(log, base.cols, log.scene.frame_period_s) if log.scene is not None else None
    subframes = readout.tile if readout is not None and readout.tile else tuple(base.zones.subframes)
    work = base if subframes == tuple(base.zones.subframes) else _with(base, zones__subframes=subframes)
    core = _fit_core(log, work, cells, edges, target_reflectance, frames_per_bin=frames_per_bin, seed=seed, kw=kw,
                     fit_zone_offsets=fit_zone_offsets, min_records=min_records, min_frames=min_frames,
                     fit_zone_gains=zone_gains != "off")
    fitted, sim0, offsets = core.fitted, core.sim0, core.offsets
    n_caps = len(log.capture_names)
    own: list[dict[str, float]] = [{} for _ in range(n_caps)]
    conditions: dict[str, Any] = {}
    if fit_conditions and n_caps > 1:
        own = _own_values(log, core.quiet, cells, sim0, fitted, edges, target_reflectance, frames_per_bin=frames_per_bin,
                          seed=seed, kw=kw, y=core.noise_y)
        conditions = _conditions_from(own, fitted, log)
    status10 = status10_table(log)
    usable = [b for b in cells.real]
    n_valid = sum(b.records * b.valid_fraction for b in usable)
    wrong = sum(b.records * b.valid_fraction * (b.wrong_fraction if math.isfinite(b.wrong_fraction) else 0.0) for b in usable)
    wrong_fraction = float(wrong / n_valid) if n_valid else float("nan")
    device_gains = core.gains if zone_gains == "profile" else tuple(base.zones.zone_gain)
    scene_gains = core.gains if zone_gains == "scene" and core.gains != tuple(base.zones.zone_gain) else ()
    dropped = frame_dropout_rate(log, core.quiet, target_reflectance, seed)
    text = _fitted_toml(base, log, fitted, conditions, target_reflectance, wrong_fraction, status10, device_gains,
                        scene_gains, dropped, readout)
    prof = profile_from_toml_text(text, f"<fit of {base.name}>")
    pred = predicted_stats(prof, log, edges, repeats=report_repeats, seed=seed + 1, target_reflectance=target_reflectance,
                           zone_gains=scene_gains, **kw)
    pooled_real = bin_stats(log, edges, min_frames=min_frames, min_records=min_records, **kw)
    pooled_sim = [_pool([pred[c][b] for c in range(n_caps)], [per_cap[c][b] for c in range(n_caps)])
                  for b in range(len(edges) - 1)]
    caps = [CaptureFit(name, per_cap[c], pred[c], own[c]) for c, name in enumerate(log.capture_names)]
    return FitResult(profile=prof, toml_text=text, real=pooled_real, sim=pooled_sim, fitted=fitted, source=log.source,
                     target_reflectance=target_reflectance, lag_ms=log.lag_ms, wrong_fraction=wrong_fraction,
                     zone_offsets_m=offsets, note=log.note, captures=caps, conditions=conditions, status10=status10,
                     scene_gains=scene_gains, dropped_frames=dropped.share, frame_dropout=dropped, readout=readout)


def _pool(sims: list[BinStats], reals: list[BinStats]) -> BinStats:
    """A bin's prediction pooled over captures, each weighted by its real records."""
    w = np.array([r.records for r in reals], np.float64)

    def avg(name: str) -> float:
        v = np.array([getattr(s, name) for s in sims], np.float64)
        ok = np.isfinite(v) & (w > 0)
        return float(np.sum(v[ok] * w[ok]) / w[ok].sum()) if ok.any() else float("nan")

    first = sims[0]
    return dataclasses.replace(first, frames=int(sum(s.frames for s in sims)), records=int(sum(s.records for s in sims)),
                               valid_fraction=avg("valid_fraction"), wrong_fraction=avg("wrong_fraction"),
                               sigma_m=avg("sigma_m"), bias_m=avg("bias_m"), status10_fraction=avg("status10_fraction"))


def _shifted_floor_range(base: SensorProfile, floor_m: float) -> list[float]:
    """`base`'s `conditions.floor_range_m` moved with its noise floor to `floor_m` (a fit that
    keeps the base's conditions keeps their width about the new floor, not bounds that may
    exclude it)."""
    lo, hi = base.conditions.floor_range_m
    shift = floor_m - base.noise.floor_m
    return [round(max(lo + shift, 0.0), 6), round(max(hi + shift, 0.0), 6)]


def _fitted_toml(base: SensorProfile, log: ZoneLog, fitted: dict[str, float], conditions: dict[str, Any],
                 reflectance: float, wrong_fraction: float, status10: list[dict[str, Any]],
                 gains: tuple[float, ...] = (), scene_gains: tuple[float, ...] = (), dropped: FrameDropout | None = None,
                 readout: ReadoutOffsets | None = None) -> str:
    """The base profile's TOML with the fitted values set and a provenance comment on top (a
    base that was itself fitted loses its old provenance block)."""
    text = base.toml_text
    for key, value in fitted.items():
        sec, name = key.split(".")
        text = set_toml_value(text, sec, name, round(value, 6 if abs(value) < 1 else 1))
    text = set_toml_value(text, "noise", "enabled", True)
    if gains != tuple(base.zones.zone_gain):
        text = set_toml_value(text, "zones", "zone_gain", list(gains))
    if dropped is not None and dropped.writes:
        text = set_toml_value(text, "firmware", "frame_dropout", round(dropped.share_within, 4))
        text = set_toml_value(text, "firmware", "frame_dropout_within_m", dropped.within_m)
    if readout is not None and readout.tile and readout.tile != tuple(base.zones.subframes):
        text = set_toml_value(text, "zones", "subframes", list(readout.tile))
    names = [Path(n).name or n for n in log.capture_names]
    if not conditions:  # the base's widths kept: its floor's bounds move with the floor (a point range too)
        text = set_toml_value(text, "conditions", "floor_range_m", _shifted_floor_range(base, fitted["noise.floor_m"]))
    if conditions:
        for key, value in conditions.items():
            text = set_toml_value(text, "conditions", key, value)
        text = set_toml_value(text, "conditions", "source", f"sensors fit of {len(names)} captures: {', '.join(names)}")
    lag = f", clock lag {log.lag_ms:.0f} ms" if log.lag_ms is not None else ""
    what = f"{log.capture_names[0]}" if len(names) == 1 else f"{len(names)} captures ({', '.join(names)}) jointly"
    prov = [f"# Fitted by `dtofsim sensors fit` from {what} ({log.n_frames} frames, {len(log)} records{lag}),",
            f"# base profile {base.name} (sha256 {base.sha256[:12]}), target reflectance {reflectance:g}"
            + (", each frame replayed as its sensor saw it (dtofsim.fit.replay):" if log.scene is not None else ":"),
            "# " + ", ".join(f"{k} = {v:.4g}" for k, v in fitted.items()) + "."]
    zs = sorted(set(int(z) for z in log.zone))
    if gains != tuple(base.zones.zone_gain) and gains:
        prov.append("# Per-zone gains of the device (zones.zone_gain): " + ", ".join(f"{z}: {gains[z]:.3g}" for z in zs) + ".")
    if scene_gains:
        prov.append("# Per-zone gains of the target as the captured zones see it (used in the replays, not written): "
                    + ", ".join(f"{z}: {scene_gains[z]:.3g}" for z in zs) + ".")
    if readout is not None:
        prov.append("# The " + readout.describe() + ".")
    if dropped is not None and dropped.frames:
        prov.append(f"# Frames dropped whole where the replay surely sees the target: {dropped.share:.3f} ({dropped.frames} "
                    f"frames, all nearer than {dropped.within_m:g} m: {dropped.share_within:.3f} of the frames there"
                    + ("; written as firmware.frame_dropout within that range)." if dropped.writes else "; too few to write)."))
    if conditions:
        prov.append("# Conditions between captures (drawn once per sequence): "
                    + ", ".join(f"{k} = {_fmt(v)}" for k, v in conditions.items()) + ".")
    after = [r for r in status10 if r["previous"] == "target" and r["records"]]
    if after:
        n10 = sum(round(r["status10_fraction"] * r["records"]) for r in after)
        prov.append(f"# ST status 10 after a frame with a target: {n10} of {sum(r['records'] for r in after)} records "
                    f"(motion up to {max(r['largest_motion_m'] for r in after):.3g} m/frame); after one without: "
                    + ", ".join(f"{r['status10_fraction']:.2f} of {r['records']}" for r in status10 if r["previous"] == "no target") + ".")
    prov.append(f"# Valid-but-wrong returns (not noise; they calibrate realism.ra): {wrong_fraction:.3f} of valid returns.")
    return write_provenance(text, "sensors fit", prov)  # replaces an earlier fit's block: never stacked
