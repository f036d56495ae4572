"""When a moving sensor measures each zone: sub-frame read-out and the reference's timing, from
captures with a scene (docs/PHYSICS.md §16.4).

Two timing errors move a flying sensor's residuals with its speed, and they act differently:

- *Sub-frames*: a sensor that reads its grid in turn (the VL53L5CX's 8×8 frame runs at a quarter
  of its 4×4 rate, 15 Hz against 60 Hz) measures neighbouring zones at different moments, so a
  zone's residual *relative to its frame's mean* moves with the sensor's velocity along its axis:
  slope −Δt_z (a zone read Δt later sees a range shorter by v·Δt). `readout_offsets` fits that
  slope per zone and ranks the zones of each k×k tile into sub-frames (`zones.subframes`).
- *Reference timing*: the reference is taken at a moment the frame did not measure (the ETH logs
  stamp every stream with the ~66 ms ToF tick), which moves the *frame's mean* residual by v·δ;
  `reference_timing_sd_ms` fits the σ of δ from how the frame-mean residual's variance grows with
  v². The replay draws that error (`PanelScene.timing_s`), it is not the sensor's.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .robust import less_group_median, robust_sigma

__all__ = ["ReadoutOffsets", "readout_offsets", "reference_timing_sd_ms"]


def _full_frames(log, lo_m: float, hi_m: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(F,) axial velocity (m/s, > 0 towards the target), (F, Z) residuals (m), the (Z,) zones and
    the (F,) reference ranges of the frames of `log` where every selected zone is valid, reference
    in [lo_m, hi_m)."""
    zones = np.unique(log.zone)
    order = np.lexsort((log.zone, log.frame))
    frames, counts = np.unique(log.frame[order], return_counts=True)
    full = counts == zones.size
    starts = np.r_[0, np.cumsum(counts)[:-1]][full]
    rows = order[starts[:, None] + np.arange(zones.size)[None, :]]
    ok = log.valid[rows].all(axis=1) & np.isfinite(log.range_m[rows]).all(axis=1)  # a valid flag without a range: left out
    ref = log.reference_m[rows[:, 0]]
    ok &= (ref >= lo_m) & (ref < hi_m)
    rows, f = rows[ok], frames[full][ok]
    sc = log.scene
    axis = sc.rotation[f][:, :, 2]
    v = np.einsum("ij,ij->i", sc.velocity_m_s[f], axis)
    return v, log.range_m[rows] - log.reference_m[rows], zones, ref[ok]


def _frame_means(logs: list, lo_m: float, hi_m: float, bin_m: float = 0.5) -> tuple[np.ndarray, np.ndarray]:
    """(F,) axial speed and frame-mean residual of the frames with every selected zone valid, over
    the captures of `logs` that have a scene, each frame less the median of its capture's `bin_m`
    bin of reference range (a bias that differs between captures or moves with range is not a
    frame-to-frame spread)."""
    v_all, r_all = [], []
    for lg in logs:
        if lg.scene is None:
            continue
        for part in lg.split():
            v, res, _, ref = _full_frames(part, lo_m, hi_m)
            if v.size == 0:
                continue
            v_all.append(np.abs(v))
            r_all.append(less_group_median(res.mean(axis=1), np.floor(ref / bin_m).astype(np.int64)))
    if not v_all:
        return np.zeros(0), np.zeros(0)
    return np.concatenate(v_all), np.concatenate(r_all)


@dataclass(frozen=True)
class ReadoutOffsets:
    """Per-zone measurement moments fitted from the captures (ms after the frame's mean moment).

    zones: the zones fitted; offset_ms, se_ms: their fitted moments and standard errors;
    tile: `zones.subframes` for a k×k tile (k = 2) ranked from the fitted moments, or () where the
    zones do not cover every tile position or the moments do not differ (their spread below
    6 standard errors or a tenth of a frame period);
    model_ms: the moments that tile gives ((j + ½)/K − ½ frame periods); frames: frames used."""

    zones: tuple[int, ...]
    offset_ms: tuple[float, ...]
    se_ms: tuple[float, ...]
    tile: tuple[int, ...]
    model_ms: tuple[float, ...]
    frames: int

    def describe(self) -> str:
        fitted = ", ".join(f"{z}: {o:+.0f}±{s:.0f}" for z, o, s in zip(self.zones, self.offset_ms, self.se_ms, strict=True))
        if not self.tile:
            return f"zone read-out moments (ms, {self.frames} frames): {fitted}; no sub-frame order written"
        model = ", ".join(f"{z}: {m:+.0f}" for z, m in zip(self.zones, self.model_ms, strict=True))
        return (f"zone read-out moments (ms, {self.frames} frames): {fitted}; as sub-frames "
                f"zones.subframes = {list(self.tile)}: {model}")


def readout_offsets(log, cols: int, frame_period_s: float, k: int = 2, lo_m: float = 0.5, hi_m: float = 2.5,
                    min_frames: int = 30) -> ReadoutOffsets | None:
    """Fit each selected zone's measurement moment from how its residual, less its frame's mean,
    follows the sensor's axial velocity (least squares with an intercept per zone: the zone's own
    offset); None without a scene or with fewer than `min_frames` frames in which every selected zone
    is valid at `lo_m`–`hi_m` (nearer, the panel fills every zone; farther, zones drop out)."""
    if log.scene is None:
        return None
    v, res, zones, _ = _full_frames(log, lo_m, hi_m)
    if v.size < min_frames or np.ptp(v) < 0.2:
        return None
    rel = res - res.mean(axis=1, keepdims=True)
    a = np.c_[np.ones_like(v), v]
    coef, *_ = np.linalg.lstsq(a, rel, rcond=None)
    resid = rel - a @ coef
    dof = max(v.size - 2, 1)
    se = np.sqrt((resid**2).sum(axis=0) / dof / np.sum((v - v.mean()) ** 2))
    offset_ms, se_ms = -coef[1] * 1000.0, se * 1000.0
    r, c = np.divmod(zones, cols)
    pos = (r % k) * k + c % k
    tile: tuple[int, ...] = ()
    model = np.zeros(zones.size)
    period_ms = frame_period_s * 1000.0
    if np.unique(pos).size == k * k and np.ptp(offset_ms) > max(6.0 * float(np.max(se_ms)), 0.1 * period_ms):
        mean_at = np.array([offset_ms[pos == p].mean() for p in range(k * k)])
        rank = np.argsort(np.argsort(mean_at))
        tile = tuple(int(j) for j in rank)
        model = ((rank[pos] + 0.5) / (k * k) - 0.5) * period_ms
    return ReadoutOffsets(tuple(int(z) for z in zones), tuple(float(o) for o in offset_ms), tuple(float(s) for s in se_ms),
                          tile, tuple(float(m) for m in model), int(v.size))


def reference_timing_sd_ms(logs: list, lo_m: float = 0.5, hi_m: float = 2.5, min_frames: int = 60) -> float | None:
    """σ (ms) of the reference's timing error: the frame-mean residual r taken as normal with
    variance a + σ_t²·v² (v the axial speed; a what the frame shares at rest: the sensor's drift,
    its zones' jitter over their number), by maximum likelihood over frames, gross outliers
    (beyond 5 robust σ of all) left out; None where fewer than `min_frames`."""
    from scipy.optimize import minimize

    v, r = _frame_means(logs, lo_m, hi_m)
    if v.size:
        keep = np.abs(r) <= 5.0 * max(robust_sigma(r), 1e-9)
        v, r = v[keep], r[keep]
    if v.size < min_frames:
        return None

    def nll(x: np.ndarray) -> float:
        var = np.exp(x[0]) + np.exp(x[1]) * v**2
        return float(np.sum(np.log(var) + r**2 / var))

    start = np.log([max(float(np.var(r)) / 2, 1e-10)] * 2)
    fit = minimize(nll, start, method="Nelder-Mead", options={"xatol": 1e-4, "fatol": 1e-6, "maxiter": 2000})
    return math.sqrt(math.exp(fit.x[1])) * 1000.0
