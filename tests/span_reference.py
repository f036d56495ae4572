"""A plain numpy/scipy version of `dtofsim.detect.span` (the same steps, written for reading), used
by the tests to check the numba kernel: same neighbours (scipy's k-d tree), same fit, same
medians, same clusters."""

from __future__ import annotations

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from dtofsim.detect.robust import _group_median, _mad, fit_inverse_affine

C, K, GRID, RING, SHARE, MIN_CLUSTER, FLOOR = 4.0, 8, 8, 2.0, 0.5, 3, 1e-6


def background(e_in, uv_in, uv_all, grid=GRID):
    cx = np.clip((uv_in[:, 0] * grid).astype(np.int64), 0, grid - 1)
    cy = np.clip((uv_in[:, 1] * grid).astype(np.int64), 0, grid - 1)
    off = np.array([-1, 0, 1])
    wx = (cx[:, None, None] + off[None, None, :]).repeat(3, axis=1)
    wy = (cy[:, None, None] + off[None, :, None]).repeat(3, axis=2)
    inside = (wx >= 0) & (wx < grid) & (wy >= 0) & (wy < grid)
    med = _group_median(np.broadcast_to(e_in[:, None, None], inside.shape)[inside], (wy * grid + wx)[inside],
                        grid * grid)
    med = np.where(np.isfinite(med), med, float(np.median(e_in))).reshape(grid, grid)
    fx = np.clip(uv_all[:, 0] * grid - 0.5, 0.0, grid - 1.0)
    fy = np.clip(uv_all[:, 1] * grid - 0.5, 0.0, grid - 1.0)
    x0, y0 = np.minimum(fx.astype(np.int64), grid - 2), np.minimum(fy.astype(np.int64), grid - 2)
    ax, ay = fx - x0, fy - y0
    top = med[y0, x0] * (1 - ax) + med[y0, x0 + 1] * ax
    bot = med[y0 + 1, x0] * (1 - ax) + med[y0 + 1, x0 + 1] * ax
    return top * (1 - ay) + bot * ay


def span_reference(depth, rel_depth, uv, sigma=None):
    """(mask, score, |z|) of the span method."""
    n = depth.shape[0]
    e, s, b = fit_inverse_affine(depth, rel_depth)
    y, q = 1.0 / depth, 1.0 / rel_depth
    s0 = float(np.median(y / q))
    e0 = -np.log(y / (s0 * q))
    if not s > 0 or _mad(e0) < _mad(e):
        e = e0
    k = min(K, n - 1)
    nb = np.asarray(cKDTree(uv).query(uv, k=k + 1)[1], np.int64)[:, 1:]
    noise2 = np.zeros(n) if sigma is None else (sigma / depth) ** 2
    log_d = np.log(depth)
    res = e - np.median(e[nb], axis=1)
    z_local = np.abs(res) / np.sqrt(max(_mad(res), FLOOR) ** 2 + noise2)
    gap = np.min(np.abs(log_d[:, None] - log_d[nb]), axis=1)
    z_support = gap / np.sqrt(max(1.4826 * float(np.median(gap)), FLOOR) ** 2 + noise2)
    isolated = np.minimum(z_local, z_support)
    inl = np.abs(e - np.median(e)) <= C * max(_mad(e), FLOOR)
    g = e - background(e[inl], uv[inl], uv)
    den = np.sqrt(max(_mad(g), FLOOR) ** 2 + noise2)
    z = g / den
    log_p = log_d - g
    ring = np.concatenate([np.arange(n)[:, None], nb], axis=1)
    pj, dk = log_p[ring], log_d[ring]
    a = np.maximum(pj.min(1) - log_d, 0) + np.maximum(log_d - pj.max(1), 0)
    bb = np.maximum(dk.min(1) - log_p, 0) + np.maximum(log_p - dk.max(1), 0)
    cand = np.abs(z) > C
    seed = cand & (np.maximum(a, bb) / den > C)
    ii, jj = np.repeat(np.arange(n), k), nb.ravel()
    link = cand[ii] & cand[jj] & (np.sign(z[ii]) == np.sign(z[jj]))
    n_comp, comp = connected_components(coo_matrix((np.ones(int(link.sum())), (ii[link], jj[link])), shape=(n, n)),
                                        directed=False)
    ok = (np.bincount(comp[seed], minlength=n_comp) > 0) & (np.bincount(comp[cand], minlength=n_comp) >= MIN_CLUSTER)
    edge = cand[ii] & ~cand[jj]
    quiet = _group_median(np.abs(z[jj[edge]]), comp[ii[edge]], n_comp)
    ok &= ~(quiet >= RING)
    step_g = _group_median(np.abs(g[ii[edge]] - g[jj[edge]]), comp[ii[edge]], n_comp)
    step_d = _group_median(np.abs(log_d[ii[edge]] - log_d[jj[edge]]), comp[ii[edge]], n_comp)
    ok &= ~(step_g < SHARE * step_d)
    member = cand & ok[comp]
    near = np.zeros(n, bool)
    near[jj[member[ii]]] = True
    member = member | (near & cand)
    score = np.maximum(isolated, np.where(member, np.abs(z), 0.0))
    return score > C, score, np.abs(z)
