"""`method="robust"`: wrong dToF points as robust outliers of the prior, locally and in clusters.

The paper's detector (§III-C, `dtofsim.detect.method`) closes its Spearman gate when the sensor
and the prior agree in rank overall, which is exactly the case of a few clustered wrong points
(glass, a mirror, a dark object). This method asks two questions instead (docs/DETECTOR.md §6):

1. **Fit.** The prior is affine in inverse depth (what affine-invariant MDEs such as Depth
   Anything V2 predict): 1/d ≈ s·(1/r) + b, fitted by IRLS with Tukey's biweight (c = 4.685,
   95 % Gaussian efficiency) on relative errors. e_i = log d_i − log(1/(s/r_i + b)) is each
   point's disagreement with the fitted prior, in log depth.
2. **Isolated points** (noise, a random region's scattered values). With the K = 8 nearest
   points in the image (a zone's 3×3 ring), a point is wrong when its e differs from the
   neighbours' median e by more than C robust σ (z_local, σ = 1.4826·MAD over the frame) *and*
   its depth is more than C robust σ away from every neighbour's depth (z_support). The second
   test keeps clean depth edges, where a blurred prior disagrees but the sensor continues a
   neighbouring surface.
3. **Clusters** (a mirror or glass reads a coherent wrong surface). g = e minus a smooth robust
   background (medians of e over windows of 3×3 cells of an 8×8 grid on the image, bilinearly
   interpolated), z_global = g / (1.4826·MAD(g)). Points with |z_global| > C, joined to
   neighbours of the same sign, form clusters; a cluster of ≥ 3 points is wrong when its
   boundary is a sharp step of e (median jump > C local σ) made by the sensor, not by the prior
   (the prior's own log step across the same boundary is under half of it). Smooth prior errors
   have no sharp boundary; a prior that misplaces a depth edge has its own step there.

C = 4 and the other constants are fixed (no per-dataset tuning, as the paper's δ, α, p, k, u).
Per-point σ (`sigma`, metres, e.g. `Measurement.sigma`) widens each point's scale in quadrature.
Cost: a k-d tree and a handful of sorts, O(N log N) time and O(N) memory.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from .base import DetectionResult, spearman_rank

__all__ = ["ROBUST_PARAMS", "detect_robust", "fit_inverse_affine", "grid_background"]

C = 4.0  # robust z above which a value is an outlier (Hampel/Tukey-style fixed constant)
K = 8  # neighbours: a zone grid's 3×3 ring
TUKEY_C = 4.685  # biweight tuning for 95 % efficiency under Gaussian errors
FIT_ITERS = 8
GRID = 8  # background cells per image side; windows of 3×3 cells (3/8 of the image)
MIN_CLUSTER = 3
PRIOR_SHARE = 0.5  # a cluster's step must be mostly the sensor's
SCALE_FLOOR = 1e-6  # relative depth resolution below any sensor's: keeps exact data finite

ROBUST_PARAMS = dict(method="robust", c=C, k=K, tukey_c=TUKEY_C, fit_iters=FIT_ITERS, grid=GRID,
                     min_cluster=MIN_CLUSTER, prior_share=PRIOR_SHARE)
"""The fixed constants of the robust method (stored in `DetectionResult.params`)."""


def _mad(x: np.ndarray) -> float:
    """1.4826·median|x − median(x)|: σ of Gaussian data, blind to up to half outliers."""
    return 1.4826 * float(np.median(np.abs(x - np.median(x))))


def fit_inverse_affine(depth: np.ndarray, rel_depth: np.ndarray) -> tuple[np.ndarray, float, float]:
    """(e, s, b): robust fit 1/d ≈ s/r + b and e = log d − log(1/(s/r + b)) (log depth residual).

    IRLS from the scale-only start s = median(r/d), b = 0, minimising Σ w·((y − s·q − b)/y)² with
    y = 1/d, q = 1/r and Tukey weights of the log residual. A constant prior has no slope: the
    least-squares solve then returns the minimum-norm fit, whose prediction is still the constant.
    """
    y = 1.0 / depth
    q = 1.0 / rel_depth
    s, b = float(np.median(y / q)), 0.0
    x = np.stack([q, np.ones_like(q)], axis=1)
    floor = 1e-12 * float(np.max(y))
    for _ in range(FIT_ITERS):
        e = np.log(y / np.maximum(s * q + b, floor))
        scale = max(_mad(e), SCALE_FLOOR)
        u = np.minimum(np.abs(e - np.median(e)) / (TUKEY_C * scale), 1.0)
        w = (1.0 - u * u) ** 2
        a = x * (w / y)[:, None]
        s, b = (float(v) for v in np.linalg.lstsq(a.T @ a, a.T @ w, rcond=None)[0])
    return -np.log(y / np.maximum(s * q + b, floor)), s, b


def _group_median(values: np.ndarray, groups: np.ndarray, n_groups: int) -> np.ndarray:
    """(n_groups,) median of `values` per group id (NaN for empty groups), by one lexsort."""
    order = np.lexsort((values, groups))
    v, g = values[order], groups[order]
    count = np.bincount(g, minlength=n_groups)
    start = np.concatenate([[0], np.cumsum(count)[:-1]])
    out = np.full(n_groups, np.nan)
    ok = count > 0
    lo = start[ok] + (count[ok] - 1) // 2
    hi = start[ok] + count[ok] // 2
    out[ok] = 0.5 * (v[lo] + v[hi])
    return out


def grid_background(e: np.ndarray, uv: np.ndarray, grid: int = GRID) -> np.ndarray:
    """Smooth robust background of e: per-cell medians over 3×3-cell windows, bilinear between
    cell centres (empty windows take the frame's median). O(N log N), no loop over points."""
    cx = np.clip((uv[:, 0] * grid).astype(np.int64), 0, grid - 1)
    cy = np.clip((uv[:, 1] * grid).astype(np.int64), 0, grid - 1)
    off = np.array([-1, 0, 1])
    wx = (cx[:, None, None] + off[None, None, :]).repeat(3, axis=1)
    wy = (cy[:, None, None] + off[None, :, None]).repeat(3, axis=2)
    inside = (wx >= 0) & (wx < grid) & (wy >= 0) & (wy < grid)
    win = (wy * grid + wx)[inside]
    vals = np.broadcast_to(e[:, None, None], inside.shape)[inside]
    med = _group_median(vals, win, grid * grid)
    med = np.where(np.isfinite(med), med, float(np.median(e))).reshape(grid, grid)
    if grid == 1:
        return np.full_like(e, med[0, 0])
    fx = np.clip(uv[:, 0] * grid - 0.5, 0.0, grid - 1.0)
    fy = np.clip(uv[:, 1] * grid - 0.5, 0.0, grid - 1.0)
    x0 = np.minimum(fx.astype(np.int64), grid - 2)
    y0 = np.minimum(fy.astype(np.int64), grid - 2)
    ax, ay = fx - x0, fy - y0
    top = med[y0, x0] * (1 - ax) + med[y0, x0 + 1] * ax
    bot = med[y0 + 1, x0] * (1 - ax) + med[y0 + 1, x0 + 1] * ax
    return top * (1 - ay) + bot * ay


def _sharp_clusters(e: np.ndarray, log_r: np.ndarray, z: np.ndarray, nb: np.ndarray,
                    local_scale: float) -> np.ndarray:
    """(N,) bool: members of clusters of |z| > C bounded by a sharp step that the sensor makes."""
    n, k = nb.shape
    cand = np.abs(z) > C
    if cand.sum() < MIN_CLUSTER:
        return np.zeros(n, bool)
    ii = np.repeat(np.arange(n), k)
    jj = nb.ravel()
    link = cand[ii] & cand[jj] & (np.sign(z[ii]) == np.sign(z[jj]))
    graph = coo_matrix((np.ones(int(link.sum())), (ii[link], jj[link])), shape=(n, n))
    n_comp, comp = connected_components(graph, directed=False)
    size = np.bincount(comp[cand], minlength=n_comp)
    edge = cand[ii] & ~cand[jj]  # from a member to a neighbour outside every cluster
    owner = comp[ii[edge]]
    step = _group_median(np.abs(e[ii[edge]] - e[jj[edge]]), owner, n_comp)
    prior_step = _group_median(np.abs(log_r[ii[edge]] - log_r[jj[edge]]), owner, n_comp)
    with np.errstate(invalid="ignore"):  # NaN: a cluster without boundary is never accepted
        ok = (size >= MIN_CLUSTER) & (step > C * local_scale) & (prior_step < PRIOR_SHARE * step)
    return cand & ok[comp]


def detect_robust(depth: np.ndarray, rel_depth: np.ndarray, uv: np.ndarray,
                  sigma: np.ndarray | None = None) -> DetectionResult:
    """The robust method on validated inputs (float64 (N,), (N,), (N, 2); N ≥ 3). See the module.

    Result fields: `score` = the evidence the decision uses, max(min(z_local, z_support),
    |z_global| for members of accepted clusters, else 0), so mask = score > threshold = C;
    `region_term` = min(z_local, z_support); `global_term` = |z_global|; `spearman` = γ for
    reference; t_otsu, t_stat and gate_weight are NaN (no Otsu, no gate).
    """
    n = depth.shape[0]
    e, s, b = fit_inverse_affine(depth, rel_depth)
    k = min(K, n - 1)
    _, nb = cKDTree(uv).query(uv, k=k + 1)
    nb = np.asarray(nb, np.int64)[:, 1:]  # drop the point itself (duplicates: any one copy)
    noise2 = np.zeros(n) if sigma is None else (sigma / depth) ** 2
    res = e - np.median(e[nb], axis=1)
    local_scale = max(_mad(res), SCALE_FLOOR)
    z_local = np.abs(res) / np.sqrt(local_scale**2 + noise2)
    log_d = np.log(depth)
    gap = np.min(np.abs(log_d[:, None] - log_d[nb]), axis=1)
    gap_scale = max(1.4826 * float(np.median(gap)), SCALE_FLOOR)
    z_support = gap / np.sqrt(gap_scale**2 + noise2)
    isolated = np.minimum(z_local, z_support)
    g = e - grid_background(e, uv)
    z_global = g / np.sqrt(max(_mad(g), SCALE_FLOOR) ** 2 + noise2)
    cluster = _sharp_clusters(e, np.log(rel_depth), z_global, nb, local_scale)
    score = np.maximum(isolated, np.where(cluster, np.abs(z_global), 0.0))
    params = dict(ROBUST_PARAMS, fit_scale=s, fit_shift=b, local_scale=local_scale,
                  uses_sigma=sigma is not None)
    return DetectionResult(mask=score > C, score=score, global_term=np.abs(z_global),
                           region_term=isolated, spearman=spearman_rank(depth, rel_depth),
                           threshold=C, t_otsu=math.nan, t_stat=math.nan, gate_weight=math.nan,
                           params=params)


def robust_method(depth: np.ndarray, rel_depth: np.ndarray, uv: np.ndarray, sigma: np.ndarray | None,
                  params: Mapping[str, Any]) -> DetectionResult:
    """`detect_robust` as the method "robust" of `dtofsim.detect.base.DETECTORS` (it has no tunable
    parameters: `params` is unused)."""
    return detect_robust(depth, rel_depth, uv, sigma)
