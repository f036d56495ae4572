"""Depth-completion metrics exactly as the field reports them (docs/METRICS.md).

Every metric is computed **per image, then averaged over images**. Valid pixels are those with
1e-3 < gt < 10 m; the prediction is clipped to [1e-3, 10] m first. Depths are planar metres.

Keys of `compute`:
    d1, d2, d3   fraction of valid pixels with max(gt/p, p/gt) < 1.25**k
    rel          AbsRel, mean |p - gt| / gt
    rmse         sqrt(mean (p - gt)^2), metres
    log10        mean |log10 gt - log10 p|
    silog        100 * sqrt(mean(e^2) - mean(e)^2), e = ln p - ln gt
    ewmae        MIPI edge-weighted MAE (kappa 0.5, normalised by max(gt)), see `ewmae`

MIPI 2022 RGB+ToF challenge score (Sun et al., "MIPI 2022 Challenge on RGB+ToF Depth Completion",
arXiv:2209.07057; terms as in the challenge's released evaluation code):
    score = 1 - (1.8 RMAE + 0.6 EWMAE + 3 RDS + 4.6 RTSD)
    RMAE  relative mean absolute error mean |p - gt| / gt over the GT-valid pixels (on our valid
          mask it equals `rel`);
    RDS   relative depth shift: mean |p(x) - s(x)| / s(x) over the pixels x that carry a sparse
          input point s - how far the output moved away from the sensor's own values; needs the
          sparse input (`compute(..., sparse=S)`);
    RTSD  relative temporal standard deviation: mean over pixels of std_t(p_t) / mean_t(p_t) over
          a *video of a static scene* - temporal flicker. It cannot be computed from single frames;
          `rtsd(preds)` computes it for a static sequence, and `compute` omits the term.
The challenge scored RDS and RTSD on separate static test sets, so `compute(..., sparse=S)`
returns `mipi` = 1 - (1.8 RMAE + 0.6 EWMAE + 3 RDS) (RTSD term omitted, i.e. taken as 0), plus
`rmae` and `rds`. Without `sparse` no MIPI key is returned.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

__all__ = [
    "KEYS",
    "MAX_DEPTH_M",
    "MIN_DEPTH_M",
    "average",
    "compute",
    "compute_image",
    "ewmae",
    "mipi_score",
    "rtsd",
]

MIN_DEPTH_M = 1e-3
MAX_DEPTH_M = 10.0
KEYS = ("d1", "d2", "d3", "rel", "rmse", "log10", "silog", "ewmae")
EWMAE_KAPPA = 0.5


def _as_numpy(x: Any, name: str) -> np.ndarray:
    """numpy float64 copy of a numpy array or torch tensor (any device)."""
    if hasattr(x, "detach"):  # torch.Tensor, without importing torch here
        x = x.detach().cpu().float().numpy()
    a = np.asarray(x, dtype=np.float64)
    if a.ndim == 4 and a.shape[1] == 1:  # (B, 1, H, W)
        a = a[:, 0]
    if a.ndim == 2:
        a = a[None]
    if a.ndim != 3:
        raise ValueError(f"metrics: {name} must be (H, W), (B, H, W) or (B, 1, H, W); got shape {a.shape}")
    return a


def _valid(gt: np.ndarray) -> np.ndarray:
    return np.isfinite(gt) & (gt > MIN_DEPTH_M) & (gt < MAX_DEPTH_M)


def ewmae(pred: np.ndarray, gt: np.ndarray, valid: np.ndarray | None = None, kappa: float = EWMAE_KAPPA) -> float:
    """Edge-weighted MAE of one (H, W) image (MIPI 2022; Perona-Malik conduction weights).

    R = gt / max(gt), P = p / max(gt); g_S, g_E forward differences of R (0 on the last row /
    column); c = exp(-(g / kappa)^2); c_N, c_W are c_S, c_E shifted by one (1 on the first row /
    column); G = 1 - clip((c_N + c_S + c_W + c_E) / 4, 0, 1); EWMAE = sum G |R - P| / sum G.
    With a `valid` mask (our extension for GT with holes): max(gt) is over valid pixels,
    differences that touch an invalid pixel are 0 (no edge) and invalid pixels get G = 0. With
    every pixel valid this is exactly the challenge's formula. Returns NaN when sum G = 0 (a
    perfectly flat GT has no edges to weight).
    """
    gt = np.asarray(gt, np.float64)
    pred = np.asarray(pred, np.float64)
    if valid is None:
        valid = np.ones(gt.shape, bool)
    if not valid.any():
        return float("nan")
    gmax = gt[valid].max()
    r = np.where(valid, gt / gmax, 0.0)
    p = np.where(valid, pred / gmax, 0.0)
    g_s = np.zeros_like(r)
    g_e = np.zeros_like(r)
    g_s[:-1, :] = np.where(valid[:-1, :] & valid[1:, :], np.diff(r, axis=0), 0.0)
    g_e[:, :-1] = np.where(valid[:, :-1] & valid[:, 1:], np.diff(r, axis=1), 0.0)
    c_s = np.exp(-((g_s / kappa) ** 2))
    c_e = np.exp(-((g_e / kappa) ** 2))
    c_n = np.ones_like(r)
    c_w = np.ones_like(r)
    c_n[1:, :] = c_s[:-1, :]
    c_w[:, 1:] = c_e[:, :-1]
    g = 1.0 - np.clip((c_n + c_s + c_w + c_e) / 4.0, 0.0, 1.0)
    g = np.where(valid, g, 0.0)
    total = g.sum()
    if total <= 0:
        return float("nan")
    return float((g * np.abs(r - p)).sum() / total)


def compute_image(pred: np.ndarray, gt: np.ndarray, sparse: np.ndarray | None = None) -> dict[str, float]:
    """Metrics of one (H, W) image (see the module docstring); NaN where nothing is valid."""
    valid = _valid(gt)
    out: dict[str, float] = {}
    if not valid.any():
        out = dict.fromkeys(KEYS, float("nan"))
    else:
        p_full = np.clip(np.nan_to_num(pred, nan=MIN_DEPTH_M), MIN_DEPTH_M, MAX_DEPTH_M)
        p, g = p_full[valid], gt[valid]
        ratio = np.maximum(g / p, p / g)
        e = np.log(p) - np.log(g)
        out["d1"] = float(np.mean(ratio < 1.25))
        out["d2"] = float(np.mean(ratio < 1.25**2))
        out["d3"] = float(np.mean(ratio < 1.25**3))
        out["rel"] = float(np.mean(np.abs(p - g) / g))
        out["rmse"] = float(np.sqrt(np.mean((p - g) ** 2)))
        out["log10"] = float(np.mean(np.abs(np.log10(g) - np.log10(p))))
        out["silog"] = float(100.0 * np.sqrt(max(np.mean(e**2) - np.mean(e) ** 2, 0.0)))
        out["ewmae"] = ewmae(p_full, gt, valid)
    if sparse is not None:
        p_full = np.clip(np.nan_to_num(pred, nan=MIN_DEPTH_M), MIN_DEPTH_M, MAX_DEPTH_M)
        pts = np.isfinite(sparse) & (sparse > 0)
        rds = float(np.mean(np.abs(p_full[pts] - sparse[pts]) / sparse[pts])) if pts.any() else float("nan")
        out["rmae"] = out["rel"]
        out["rds"] = rds
        out["mipi"] = mipi_score(out["rmae"], out["ewmae"], rds)
    return out


def compute(pred: Any, gt: Any, sparse: Any = None) -> dict[str, float]:
    """Metrics per image, averaged over images (NaN images skipped); numpy or torch input.

    `pred`, `gt` (and optional `sparse`, the input sparse map, 0 = no point) are (H, W),
    (B, H, W) or (B, 1, H, W) planar metres. With `sparse` the MIPI terms are added (module doc).
    """
    p = _as_numpy(pred, "pred")
    g = _as_numpy(gt, "gt")
    if p.shape != g.shape:
        raise ValueError(f"metrics: pred shape {p.shape} != gt shape {g.shape}")
    s = None
    if sparse is not None:
        s = _as_numpy(sparse, "sparse")
        if s.shape != g.shape:
            raise ValueError(f"metrics: sparse shape {s.shape} != gt shape {g.shape}")
    per_image = [compute_image(p[i], g[i], None if s is None else s[i]) for i in range(g.shape[0])]
    return average(per_image)


def average(per_image: Sequence[dict[str, float]]) -> dict[str, float]:
    """Mean of per-image metric dicts, key by key, ignoring NaN entries (NaN if all are NaN)."""
    if not per_image:
        return {}
    out: dict[str, float] = {}
    for key in per_image[0]:
        vals = np.array([m[key] for m in per_image], np.float64)
        ok = np.isfinite(vals)
        out[key] = float(vals[ok].mean()) if ok.any() else float("nan")
    return out


def mipi_score(rmae: float, ewmae_value: float, rds: float = 0.0, rtsd_value: float = 0.0) -> float:
    """MIPI 2022 score 1 - (1.8 RMAE + 0.6 EWMAE + 3 RDS + 4.6 RTSD); omitted terms pass 0."""
    return float(1.0 - (1.8 * rmae + 0.6 * ewmae_value + 3.0 * rds + 4.6 * rtsd_value))


def rtsd(preds: Any) -> float:
    """Relative temporal standard deviation of a static-scene sequence (T, H, W): mean std/mean."""
    a = _as_numpy(preds, "preds")
    if a.shape[0] < 2:
        raise ValueError(f"metrics.rtsd: needs at least 2 frames, got {a.shape[0]}")
    a = np.clip(a, MIN_DEPTH_M, MAX_DEPTH_M)
    return float(np.mean(a.std(axis=0) / a.mean(axis=0)))
