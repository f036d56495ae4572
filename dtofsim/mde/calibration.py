"""How wrong a prior is after per-image affine alignment: the zero-shot relative-depth protocol.

Depth Anything V1/V2 (and MiDaS before them) report zero-shot relative depth this way
(docs/MDE.md §3): per image, the prediction (inverse relative depth) is fitted to the ground
truth's inverse depth by least-squares scale and shift over the valid pixels, turned back into
depth (clipped to the dataset's depth cap) and scored with AbsRel = mean |d − d*| / d* and
δ1 = share of pixels with max(d / d*, d* / d) < 1.25. `bench/mde_prior.py` prints these for the
synthetic prior on several sources, beside the figures the papers report on NYUv2.
"""

from __future__ import annotations

import numpy as np

__all__ = ["PAPER_NYU", "aligned_errors"]

PAPER_NYU: dict[str, tuple[float, float]] = {
    "Depth Anything V1 ViT-L": (0.043, 0.981),
    "Depth Anything V2 ViT-S": (0.053, 0.973),
    "Depth Anything V2 ViT-B": (0.049, 0.976),
    "Depth Anything V2 ViT-L": (0.045, 0.979),
    "Depth Anything V2 ViT-G": (0.044, 0.979),
}
"""Zero-shot relative depth on NYUv2, (AbsRel, δ1), as the papers' Table 2 reports them
(Yang et al., CVPR 2024; Yang et al., NeurIPS 2024); docs/MDE.md §3."""


def aligned_errors(inv: np.ndarray, depth_m: np.ndarray, max_depth_m: float = 10.0,
                   min_depth_m: float = 1e-3, score_mask: np.ndarray | None = None) -> dict[str, float]:
    """{"absrel", "d1", "scale", "shift"} of an (H, W) inverse relative depth against planar GT.

    Valid pixels: finite GT in (min_depth_m, max_depth_m]. The fit is s·inv + t ≈ 1/d* in least
    squares over all valid pixels; the aligned depth is 1 / clip(s·inv + t, 1/max_depth_m,
    1/min_depth_m). `score_mask` (H, W) bool limits the scored pixels (not the fit), e.g. to
    leave mirrors and glass out.
    """
    x = np.asarray(inv, np.float64)
    d = np.asarray(depth_m, np.float64)
    if x.shape != d.shape:
        raise ValueError(f"aligned_errors: prior shape {x.shape} differs from depth shape {d.shape}")
    ok = np.isfinite(d) & (d > min_depth_m) & (d <= max_depth_m) & np.isfinite(x)
    if ok.sum() < 2:
        raise ValueError(f"aligned_errors: {int(ok.sum())} valid pixels; need at least 2")
    a = np.stack([x[ok], np.ones(int(ok.sum()))], 1)
    (s, t), *_ = np.linalg.lstsq(a, 1.0 / d[ok], rcond=None)
    keep = ok if score_mask is None else ok & np.asarray(score_mask, bool)
    if not keep.any():
        raise ValueError("aligned_errors: no valid pixel inside score_mask")
    pred = 1.0 / np.clip(s * x[keep] + t, 1.0 / max_depth_m, 1.0 / min_depth_m)
    gt = d[keep]
    ratio = np.maximum(pred / gt, gt / pred)
    return {"absrel": float(np.mean(np.abs(pred - gt) / gt)), "d1": float(np.mean(ratio < 1.25)),
            "scale": float(s), "shift": float(t)}
