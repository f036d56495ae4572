"""`method="span"`: wrong dToF points, alone or in clusters whose outline blends (docs/DETECTOR.md §7).

The robust method (`dtofsim.detect.robust`) accepts a cluster of disagreement only when its
boundary is one sharp step that the sensor makes. Real glass, mirrors and dark objects do not
draw such a boundary: at their outline a zone mixes the object's return with its surroundings'
(mixed returns, partial transmission), and with a good prior the step at a glass object's outline
is the *prior's* (it sees the object, the sensor sees the wall behind it). This method keeps the
robust method's fit, scale and isolated-point test, and replaces the cluster rule:

1. **Fit** the prior affine in inverse depth (Tukey IRLS, as `robust`), guarded: a fit whose
   slope is not positive, or whose residuals spread more (MAD) than the scale-only fit's, gives way
   to the scale-only fit (large wrong regions can pull the affine fit to a flat, useless prior).
   e = log d − log p̂.
2. **Isolated points**: z_local and z_support > C, exactly as `robust` (§6).
3. **Background**: medians of e over windows of 3×3 cells of an 8×8 grid, bilinear between cell
   centres, taken over the *inliers* |e − median e| ≤ C·MAD(e) only, so a mirror that fills a
   window does not become its background; g = e − background, z = g / √(σ² + (σ_i/d_i)²) with
   σ = MAD(g).
4. **Span evidence**. With p̃ = d·e^(−g) the prior after fit and background, and the ring R_i =
   {i} ∪ its K nearest points: a_i = distance of log d_i from the span [min, max] of log p̃ over
   R_i, b_i = distance of log p̃_i from the span of log d over R_i; evidence = max(a, b) / the same
   scale. A prior edge that is blurred or a zone off leaves both inside the spans (the sensor's
   value is the prior's a zone over, and vice versa), so clean depth edges give no evidence; a
   mirror's far reading leaves a outside, a glass object read as the wall behind leaves b outside.
5. **Clusters**: seeds have evidence > C and |z| > C; candidates |z| > C are joined to
   neighbours of the same sign; a connected set of candidates holding a seed is wrong when its
   outline is quiet, the median |z| of the neighbours just outside it below C/2 (a smooth prior
   error fades out gradually and has no quiet outline). Its outline zones, which mix the object
   and the surroundings, are candidates of the same sign and join it.

All constants are fixed (`SPAN_PARAMS`): C = 4 and K = 8 as `robust`; the background's grid
and the fit's constants as `robust`; the inlier band is the same C; the quiet outline is C/2.
Everything runs in one numba kernel: a cell-grid k-nearest-neighbour search, sorts of small
arrays and a union-find pass, O(N log N) time and O(N) memory.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import numba
import numpy as np

from .base import DetectionResult, spearman_rank

__all__ = ["SPAN_PARAMS", "detect_span", "span_method"]

C = 4.0
K = 8
TUKEY_C = 4.685
FIT_ITERS = 8
GRID = 8
RING = 0.5 * C
SHARE = 0.5
MIN_CLUSTER = 3
MAD_K = 1.4826
SCALE_FLOOR = 1e-6
PER_CELL = 3.0  # points per cell of the k-nearest-neighbour grid: speed only, every value gives the same neighbours


SPAN_PARAMS = dict(method="span", c=C, k=K, tukey_c=TUKEY_C, fit_iters=FIT_ITERS, grid=GRID, band=C, ring=RING,
                   share=SHARE, min_cluster=MIN_CLUSTER)
"""The fixed constants of the span method (stored in `DetectionResult.params`)."""

_jit = numba.njit(cache=True, error_model="numpy")


@_jit
def _select(a: np.ndarray, k: int) -> float:
    """The k-th smallest value of `a` (0-based), partitioning `a` in place (Wirth's selection):
    afterwards a[:k] ≤ a[k] ≤ a[k+1:]. Plain loops: numba compiles them in a fraction of the time
    np.median or np.sort take."""
    lo, hi = 0, a.size - 1
    while lo < hi:
        x = a[k]
        i, j = lo, hi
        while i <= j:
            while a[i] < x:
                i += 1
            while x < a[j]:
                j -= 1
            if i <= j:
                a[i], a[j] = a[j], a[i]
                i += 1
                j -= 1
        if j < k:
            lo = i
        if k < i:
            hi = j
    return a[k]


@_jit
def _median_inplace(a: np.ndarray) -> float:
    """Median of `a` (the mean of the two middle values for an even count), reordering `a`."""
    m = a.size
    hi = _select(a, m // 2)
    if m % 2:
        return hi
    lo = a[0]
    for t in range(1, m // 2):
        lo = max(lo, a[t])
    return 0.5 * (lo + hi)


@_jit
def _median(a: np.ndarray) -> float:
    return _median_inplace(a.copy())


@_jit
def _mad(a: np.ndarray) -> float:
    m = _median(a)
    dev = np.empty(a.size)
    for i in range(a.size):
        dev[i] = abs(a[i] - m)
    return MAD_K * _median_inplace(dev)


@_jit
def _insert(bd: np.ndarray, bi: np.ndarray, cnt: int, k: int, d2: float, p: int) -> int:
    """Insert (d2, p) into the sorted k-best lists (bd, bi) holding `cnt` entries; new count."""
    if cnt == k and (d2 > bd[k - 1] or (d2 == bd[k - 1] and p > bi[k - 1])):
        return cnt
    m = cnt if cnt < k else k - 1
    while m > 0 and (bd[m - 1] > d2 or (bd[m - 1] == d2 and bi[m - 1] > p)):
        bd[m] = bd[m - 1]
        bi[m] = bi[m - 1]
        m -= 1
    bd[m] = d2
    bi[m] = p
    return cnt + 1 if cnt < k else cnt

@_jit
def _knn(x: np.ndarray, y: np.ndarray, k: int) -> np.ndarray:
    """(N, k) indices of each point's k nearest other points (Euclidean; ties by index), from a
    uniform cell grid holding about PER_CELL points per cell, searched in growing square rings until
    no unvisited cell can hold a nearer point."""
    n = x.size
    xmin, xmax, ymin, ymax = x[0], x[0], y[0], y[0]
    for i in range(n):
        xmin, xmax = min(xmin, x[i]), max(xmax, x[i])
        ymin, ymax = min(ymin, y[i]), max(ymax, y[i])
    sx, sy = max(xmax - xmin, 1e-300), max(ymax - ymin, 1e-300)
    cell = math.sqrt(max(sx * sy, 1e-300) * PER_CELL / n)
    gx = 1
    gy = 1
    if xmax > xmin:
        gx = max(1, min(int(sx / cell) + 1, 4096))
    if ymax > ymin:
        gy = max(1, min(int(sy / cell) + 1, 4096))
    wx, wy = sx / gx, sy / gy
    cx = np.empty(n, np.int64)
    cy = np.empty(n, np.int64)
    start = np.zeros(gx * gy + 1, np.int64)
    for i in range(n):
        cx[i] = min(int((x[i] - xmin) / wx), gx - 1)
        cy[i] = min(int((y[i] - ymin) / wy), gy - 1)
        start[cy[i] * gx + cx[i] + 1] += 1
    for c in range(gx * gy):
        start[c + 1] += start[c]
    fill = start[:-1].copy()
    pts = np.empty(n, np.int64)
    for i in range(n):
        c = cy[i] * gx + cx[i]
        pts[fill[c]] = i
        fill[c] += 1
    out = np.empty((n, k), np.int64)
    bd = np.empty(k)
    bi = np.empty(k, np.int64)
    for i in range(n):
        cnt = 0
        ci = cx[i]
        cj = cy[i]
        r = 0
        while True:
            for b in range(max(cj - r, 0), min(cj + r, gy - 1) + 1):
                for a in range(max(ci - r, 0), min(ci + r, gx - 1) + 1):
                    if max(abs(a - ci), abs(b - cj)) != r:
                        continue
                    c = b * gx + a
                    for t in range(start[c], start[c + 1]):
                        p = pts[t]
                        if p != i:
                            dx = x[p] - x[i]
                            dy = y[p] - y[i]
                            cnt = _insert(bd, bi, cnt, k, dx * dx + dy * dy, p)
            reach = 1e300
            if ci - r > 0:
                reach = min(reach, x[i] - (xmin + (ci - r) * wx))
            if ci + r < gx - 1:
                reach = min(reach, xmin + (ci + r + 1) * wx - x[i])
            if cj - r > 0:
                reach = min(reach, y[i] - (ymin + (cj - r) * wy))
            if cj + r < gy - 1:
                reach = min(reach, ymin + (cj + r + 1) * wy - y[i])
            if reach == 1e300 or (cnt == k and bd[k - 1] <= reach * reach):
                break
            r += 1
        for t in range(k):
            out[i, t] = bi[t]
    return out


@_jit
def _fit(depth: np.ndarray, rel: np.ndarray) -> tuple[np.ndarray, float, float]:
    """e = log d − log p̂ of the guarded robust affine fit 1/d ≈ s/r + b (module doc, step 1)."""
    n = depth.size
    y = 1.0 / depth
    q = 1.0 / rel
    s0 = _median(y / q)
    floor = 1e-12 * y.max()
    s, b = s0, 0.0
    e = np.empty(n)
    for _ in range(FIT_ITERS):
        for i in range(n):
            e[i] = math.log(y[i] / max(s * q[i] + b, floor))
        scale = max(_mad(e), SCALE_FLOOR)
        med = _median(e)
        a00 = a01 = a11 = r0 = r1 = 0.0
        for i in range(n):
            u = min(abs(e[i] - med) / (TUKEY_C * scale), 1.0)
            w = (1.0 - u * u) ** 2
            f = w / y[i]
            a00 += f * f * q[i] * q[i]
            a01 += f * f * q[i]
            a11 += f * f
            r0 += f * w * q[i]
            r1 += f * w
        det = a00 * a11 - a01 * a01
        if not det > 1e-12 * (a00 * a11 + 1e-300):  # no slope to fit (a constant prior)
            s, b = s0, 0.0
            break
        s = (r0 * a11 - r1 * a01) / det
        b = (a00 * r1 - a01 * r0) / det
    e0 = np.empty(n)
    for i in range(n):
        e[i] = -math.log(y[i] / max(s * q[i] + b, floor))
        e0[i] = -math.log(y[i] / (s0 * q[i]))
    if not s > 0 or _mad(e0) < _mad(e):
        return e0, s0, 0.0
    return e, s, b


@_jit
def _segment_medians(keys: np.ndarray, vals: np.ndarray, n_keys: int) -> np.ndarray:
    """(n_keys,) median of vals per key (NaN where a key has none)."""
    count = np.zeros(n_keys + 1, np.int64)
    for t in range(keys.size):
        count[keys[t] + 1] += 1
    for c in range(n_keys):
        count[c + 1] += count[c]
    fill = count[:-1].copy()
    buf = np.empty(keys.size)
    for t in range(keys.size):
        buf[fill[keys[t]]] = vals[t]
        fill[keys[t]] += 1
    out = np.full(n_keys, math.nan)
    for c in range(n_keys):
        if count[c + 1] > count[c]:
            out[c] = _median_inplace(buf[count[c]:count[c + 1]])
    return out


@_jit
def _background(e: np.ndarray, u: np.ndarray, v: np.ndarray, use: np.ndarray, grid: int) -> np.ndarray:
    """Window medians (3×3 cells of a grid×grid lattice) of e over the points in `use`, bilinear
    between cell centres and evaluated at every point; empty windows take the median of `use`."""
    n = e.size
    m = int(use.sum())
    keys = np.empty(9 * m, np.int64)
    vals = np.empty(9 * m)
    t = 0
    for i in range(n):
        if not use[i]:
            continue
        cx = min(max(int(u[i] * grid), 0), grid - 1)
        cy = min(max(int(v[i] * grid), 0), grid - 1)
        for wy in range(cy - 1, cy + 2):
            for wx in range(cx - 1, cx + 2):
                if 0 <= wx < grid and 0 <= wy < grid:
                    keys[t] = wy * grid + wx
                    vals[t] = e[i]
                    t += 1
    med = _segment_medians(keys[:t], vals[:t], grid * grid)
    fallback = _median(e[use]) if m else _median(e)
    for c in range(grid * grid):
        if math.isnan(med[c]):
            med[c] = fallback
    out = np.empty(n)
    if grid == 1:
        out[:] = med[0]
        return out
    for i in range(n):
        fx = min(max(u[i] * grid - 0.5, 0.0), grid - 1.0)
        fy = min(max(v[i] * grid - 0.5, 0.0), grid - 1.0)
        x0 = min(int(fx), grid - 2)
        y0 = min(int(fy), grid - 2)
        ax, ay = fx - x0, fy - y0
        top = med[y0 * grid + x0] * (1 - ax) + med[y0 * grid + x0 + 1] * ax
        bot = med[(y0 + 1) * grid + x0] * (1 - ax) + med[(y0 + 1) * grid + x0 + 1] * ax
        out[i] = top * (1 - ay) + bot * ay
    return out


@_jit
def _find(parent: np.ndarray, i: int) -> int:
    while parent[i] != i:
        parent[i] = parent[parent[i]]
        i = parent[i]
    return i


@_jit
def _span_core(depth, rel, u, v, noise2):
    """(score, isolated, z, fit scale, fit shift, σ) of the method on validated inputs."""
    n = depth.size
    k = min(K, n - 1)
    e, s, b = _fit(depth, rel)
    nb = _knn(u, v, k)
    log_d = np.log(depth)
    # 2. isolated points (robust §6)
    res = np.empty(n)
    gap = np.empty(n)
    buf = np.empty(k)
    for i in range(n):
        for t in range(k):  # insertion sort of the k neighbours' e: their median
            x = e[nb[i, t]]
            m = t
            while m > 0 and buf[m - 1] > x:
                buf[m] = buf[m - 1]
                m -= 1
            buf[m] = x
        res[i] = e[i] - 0.5 * (buf[(k - 1) // 2] + buf[k // 2])
        g_min = math.inf
        for t in range(k):
            g_min = min(g_min, abs(log_d[i] - log_d[nb[i, t]]))
        gap[i] = g_min
    local_scale = max(_mad(res), SCALE_FLOOR)
    gap_scale = max(MAD_K * _median(gap), SCALE_FLOOR)
    isolated = np.empty(n)
    for i in range(n):
        z_local = abs(res[i]) / math.sqrt(local_scale**2 + noise2[i])
        z_support = gap[i] / math.sqrt(gap_scale**2 + noise2[i])
        isolated[i] = min(z_local, z_support)
    # 3. background from the inliers
    med, sc = _median(e), max(_mad(e), SCALE_FLOOR)
    use = np.abs(e - med) <= C * sc
    g = e - _background(e, u, v, use, GRID)
    scale = max(_mad(g), SCALE_FLOOR)
    z = np.empty(n)
    den = np.empty(n)
    for i in range(n):
        den[i] = math.sqrt(scale**2 + noise2[i])
        z[i] = g[i] / den[i]
    # 4. span evidence and seeds
    log_p = log_d - g
    seed = np.zeros(n, np.bool_)
    cand = np.zeros(n, np.bool_)
    for i in range(n):
        cand[i] = abs(z[i]) > C
        if not cand[i]:
            continue
        plo = phi = log_p[i]
        dlo = dhi = log_d[i]
        for t in range(k):
            j = nb[i, t]
            plo, phi = min(plo, log_p[j]), max(phi, log_p[j])
            dlo, dhi = min(dlo, log_d[j]), max(dhi, log_d[j])
        a = max(plo - log_d[i], 0.0) + max(log_d[i] - phi, 0.0)
        bb = max(dlo - log_p[i], 0.0) + max(log_p[i] - dhi, 0.0)
        seed[i] = max(a, bb) / den[i] > C
    # 5. clusters: same-sign candidates joined through the neighbour graph
    parent = np.arange(n)
    for i in range(n):
        if not cand[i]:
            continue
        for t in range(k):
            j = nb[i, t]
            if cand[j] and (z[i] > 0) == (z[j] > 0):
                ri, rj = _find(parent, i), _find(parent, j)
                if ri != rj:
                    parent[max(ri, rj)] = min(ri, rj)
    root = np.empty(n, np.int64)
    for i in range(n):
        root[i] = _find(parent, i)
    has_seed = np.zeros(n, np.bool_)
    size = np.zeros(n, np.int64)
    for i in range(n):
        if seed[i]:
            has_seed[root[i]] = True
        if cand[i]:
            size[root[i]] += 1
    for i in range(n):
        has_seed[i] = has_seed[i] and size[i] >= MIN_CLUSTER
    n_edges = 0
    for i in range(n):
        if cand[i] and has_seed[root[i]]:
            for t in range(k):
                if not cand[nb[i, t]]:
                    n_edges += 1
    keys = np.empty(n_edges, np.int64)
    quiet_v = np.empty(n_edges)
    step_g = np.empty(n_edges)
    step_d = np.empty(n_edges)
    t2 = 0
    for i in range(n):
        if cand[i] and has_seed[root[i]]:
            for t in range(k):
                j = nb[i, t]
                if not cand[j]:
                    keys[t2] = root[i]
                    quiet_v[t2] = abs(z[j])
                    step_g[t2] = abs(g[i] - g[j])
                    step_d[t2] = abs(log_d[i] - log_d[j])
                    t2 += 1
    quiet = _segment_medians(keys, quiet_v, n)
    share_g = _segment_medians(keys, step_g, n)
    share_d = _segment_medians(keys, step_d, n)
    member = np.zeros(n, np.bool_)
    for i in range(n):
        ri = root[i]
        # NaN (a cluster with nothing outside it) passes both outline tests
        member[i] = (cand[i] and has_seed[ri] and not quiet[ri] >= RING
                     and not share_g[ri] < SHARE * share_d[ri])
    score = isolated.copy()
    for i in range(n):
        if member[i]:
            score[i] = max(score[i], abs(z[i]))
            for t in range(k):  # the outline: candidates of either sign next to the cluster
                j = nb[i, t]
                if cand[j]:
                    score[j] = max(score[j], abs(z[j]))
    return score, isolated, z, s, b, scale


def detect_span(depth: np.ndarray, rel_depth: np.ndarray, uv: np.ndarray,
                sigma: np.ndarray | None = None) -> DetectionResult:
    """The span method on validated inputs (float64 (N,), (N,), (N, 2); N ≥ 3). See the module.

    Result fields: `score` = max(the isolated-point evidence min(z_local, z_support), |z| of the
    members of accepted clusters), mask = score > threshold = C; `region_term` = the isolated-point
    evidence; `global_term` = |z|; `spearman` = γ for reference; t_otsu, t_stat and gate_weight
    are NaN (no Otsu, no gate).
    """
    d = np.ascontiguousarray(depth, np.float64)
    r = np.ascontiguousarray(rel_depth, np.float64)
    noise2 = np.zeros(d.size) if sigma is None else np.ascontiguousarray((sigma / d) ** 2, np.float64)
    score, isolated, z, s, b, scale = _span_core(d, r, np.ascontiguousarray(uv[:, 0], np.float64),
                                                 np.ascontiguousarray(uv[:, 1], np.float64), noise2)
    params = dict(SPAN_PARAMS, fit_scale=float(s), fit_shift=float(b), scale=float(scale),
                  uses_sigma=sigma is not None)
    return DetectionResult(mask=score > C, score=score, global_term=np.abs(z), region_term=isolated,
                           spearman=spearman_rank(d, r), threshold=C, t_otsu=math.nan, t_stat=math.nan,
                           gate_weight=math.nan, params=params)


def span_method(depth: np.ndarray, rel_depth: np.ndarray, uv: np.ndarray, sigma: np.ndarray | None,
                params: Mapping[str, Any]) -> DetectionResult:
    """`detect_span` as the method "span" of `dtofsim.detect.base.DETECTORS` (it has no tunable
    parameters: `params` is unused)."""
    return detect_span(depth, rel_depth, uv, sigma)
