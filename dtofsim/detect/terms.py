"""The two score terms of DEPTHOR++'s anomaly detector (paper §III-C), computed without N×N memory.

Global ranking term (exact, O(N log N)):
    Σ_j sgn(d_i − d_j) = #{j: d_j < d_i} − #{j: d_j > d_i} = lo − (N − hi), lo and hi the counts of
    smaller and smaller-or-equal values; the average-tie rank is (lo + hi + 1)/2, so the sum is
    2·rank − 1 − N, from one compiled ranking (`base.average_ranks`). Ties give sgn(0) = 0 exactly
    as the formula defines it, and the point itself counts 0.

Region similarity term (exact, O(N²) time, O(N + tile) memory):
    S_i = (1/N) Σ_j w_ij |v_abs_ij − v_rel_ij|, w_ij = exp(−α‖p_i − p_j‖₂),
    v_ij = |d_i − d_j| / (d_i + d_j + ε).
    s_ij is symmetric, so only the upper triangle is evaluated, in row strips × column tiles that
    fit in cache; each tile adds its row sums to S_i and its column sums to S_j.

Truncated kernel (optional, `tol > 0`): points are sorted by x and pairs with
|x_i − x_j| > r_max = ln(1/tol)/α are skipped; those have w_ij < tol, and since
0 ≤ v < 1 for positive inputs, |v_abs − v_rel| < 1, so every S_i moves by less than tol
(|S_trunc,i − S_i| ≤ tol · #dropped_i / N < tol). With α = 15 on [0, 1]² the kernel reaches
far (tol = 1e-3 keeps pairs within 0.46), so the saving is modest; it grows with α.
"""

from __future__ import annotations

import math
from concurrent.futures import ThreadPoolExecutor

import numpy as np

from .base import average_ranks

__all__ = ["global_rank_term", "global_rank_term_from_ranks", "region_term", "truncation_radius"]

# Tile sizes: a 32 × 1024 float64 tile is 256 KiB, so the four temporaries stay in a 1 MiB L2.
_CPU_ROWS = 32
_CPU_COLS = 1024
_GPU_ROWS = 1024
_GPU_COLS = 16384


def global_rank_term(values: np.ndarray) -> np.ndarray:
    """(1/N) Σ_j sgn(x_i − x_j) for every i, exactly, from the average-tie ranks (DEPTHOR++ Eq.
    G_abs / G_rel; `global_rank_term_from_ranks`)."""
    return global_rank_term_from_ranks(average_ranks(np.asarray(values, np.float64)))


def global_rank_term_from_ranks(ranks: np.ndarray) -> np.ndarray:
    """`global_rank_term` from average-tie ranks (`dtofsim.detect.base.average_ranks`), exactly:
    a value with lo smaller and hi smaller-or-equal values has rank (lo + hi + 1)/2, and
    Σ_j sgn(x_i − x_j) = lo − (N − hi) = 2·rank − 1 − N, a whole number in float64."""
    n = ranks.shape[0]
    return (2.0 * ranks - (1.0 + n)) / n


def truncation_radius(alpha: float, tol: float) -> float:
    """Distance in normalised image units beyond which w = exp(−α r) < tol; inf when tol ≤ 0."""
    if tol <= 0:
        return math.inf
    if tol >= 1:
        return 0.0
    return math.log(1.0 / tol) / alpha


def region_term(
    depth: np.ndarray,
    rel_depth: np.ndarray,
    uv: np.ndarray,
    *,
    alpha: float = 15.0,
    eps: float = 1e-6,
    tol: float = 0.0,
    backend: str = "auto",
    device: str | None = None,
    dtype: str = "float64",
    threads: int = 1,
) -> np.ndarray:
    """S_i of DEPTHOR++ §III-C for all i: (N,) float64. See the module docstring for exactness.

    backend "auto" (the fused numba kernel of `dtofsim.detect.kernel` for exact float64 on the
    CPU, else numpy), "numba", "numpy" (CPU, `threads` strips in parallel) or "torch" (`device`,
    default CUDA when available, else CPU). dtype "float64" (default, matches the N×N formula to ~1e-15) or
    "float32" (about 2× faster on CPU, relative error ~1e-6).
    """
    d = np.asarray(depth, np.float64)
    r = np.asarray(rel_depth, np.float64)
    p = np.asarray(uv, np.float64)
    n = d.shape[0]
    rmax = truncation_radius(alpha, tol)
    order = np.argsort(p[:, 0], kind="stable") if math.isfinite(rmax) else None
    if order is not None:
        d, r, p = d[order], r[order], p[order]
    from . import (
        kernel as detect_kernel,  # here, not at import: numba costs ~0.3 s of every CLI start
    )

    if backend == "auto":
        backend = "numba" if (detect_kernel.available() and not math.isfinite(rmax)) else "numpy"
    if backend == "numba":
        if math.isfinite(rmax):
            raise ValueError("backend 'numba' computes the exact kernel; use backend 'numpy' or 'torch' with tol > 0")
        s = detect_kernel.region_sums(d, r, p, alpha, eps, threads=max(1, int(threads)), dtype=dtype)
    elif backend == "numpy":
        s = _region_numpy(d, r, p, alpha, eps, rmax, np.dtype(dtype), max(1, int(threads)))
    elif backend == "torch":
        s = _region_torch(d, r, p, alpha, eps, rmax, dtype, device)
    else:
        raise ValueError(f"backend: expected 'auto', 'numba', 'numpy' or 'torch', got {backend!r}")
    s /= n
    if order is not None:
        out = np.empty_like(s)
        out[order] = s
        return out
    return s


def _strip_bounds(x_sorted: np.ndarray | None, n: int, rows: int, rmax: float) -> list[tuple[int, int, int]]:
    """(row start, row end, column end) per strip; columns run from row start (upper triangle)."""
    out = []
    for s in range(0, n, rows):
        e = min(s + rows, n)
        hi = n
        if x_sorted is not None and math.isfinite(rmax):
            hi = max(e, int(np.searchsorted(x_sorted, x_sorted[e - 1] + rmax, side="right")))
        out.append((s, e, hi))
    return out


def _region_numpy(d, r, p, alpha, eps, rmax, dt, threads) -> np.ndarray:
    n = d.shape[0]
    # Scaling the coordinates by α folds the kernel's multiply into the distance.
    x = (p[:, 0] * alpha).astype(dt)
    y = (p[:, 1] * alpha).astype(dt)
    dd, rr = d.astype(dt), r.astype(dt)
    de, re = (d + eps).astype(dt), (r + eps).astype(dt)
    strips = _strip_bounds(p[:, 0] if math.isfinite(rmax) else None, n, _CPU_ROWS, rmax)

    def run(part: list[tuple[int, int, int]]) -> np.ndarray:
        acc = np.zeros(n, np.float64)
        for s, e, hi in part:
            for c in range(s, hi, _CPU_COLS):
                ce = min(c + _CPU_COLS, hi)
                w = np.subtract.outer(x[s:e], x[c:ce])
                w *= w
                t = np.subtract.outer(y[s:e], y[c:ce])
                t *= t
                w += t
                np.sqrt(w, out=w)
                np.negative(w, out=w)
                np.exp(w, out=w)
                a = np.subtract.outer(dd[s:e], dd[c:ce])
                np.abs(a, out=a)
                np.add.outer(de[s:e], dd[c:ce], out=t)
                a /= t
                b = np.subtract.outer(rr[s:e], rr[c:ce])
                np.abs(b, out=b)
                np.add.outer(re[s:e], rr[c:ce], out=t)
                b /= t
                a -= b
                np.abs(a, out=a)
                a *= w
                acc[s:e] += a.sum(axis=1, dtype=np.float64)
                lo = max(c, e)  # columns past the strip's own square get the transposed half
                if ce > lo:
                    acc[lo:ce] += a[:, lo - c :].sum(axis=0, dtype=np.float64)
        return acc

    if threads == 1 or len(strips) < 2:
        return run(strips)
    # Interleave strips so each thread gets long and short ones (the triangle is uneven).
    parts = [strips[i::threads] for i in range(threads)]
    with ThreadPoolExecutor(threads) as pool:
        return np.sum(list(pool.map(run, parts)), axis=0)


def _region_torch(d, r, p, alpha, eps, rmax, dtype, device) -> np.ndarray:
    import torch

    if device is None:
        device = "cuda" if torch.cuda.is_available() else "cpu"
    dev = torch.device(device)
    if dev.type == "cuda" and not torch.cuda.is_available():
        dev = torch.device("cpu")
    tdt = {"float64": torch.float64, "float32": torch.float32}.get(str(dtype))
    if tdt is None:
        raise ValueError(f"dtype: expected 'float64' or 'float32', got {dtype!r}")
    rows, cols = (_GPU_ROWS, _GPU_COLS) if dev.type == "cuda" else (_CPU_ROWS, _CPU_COLS)
    n = d.shape[0]

    def t(a: np.ndarray):
        return torch.as_tensor(np.ascontiguousarray(a), dtype=tdt, device=dev)

    x, y = t(p[:, 0] * alpha), t(p[:, 1] * alpha)
    dd, rr, de, re = t(d), t(r), t(d + eps), t(r + eps)
    acc = torch.zeros(n, dtype=torch.float64, device=dev)
    strips = _strip_bounds(p[:, 0] if math.isfinite(rmax) else None, n, rows, rmax)
    with torch.no_grad():
        for s, e, hi in strips:
            for c in range(s, hi, cols):
                ce = min(c + cols, hi)
                w = (x[s:e, None] - x[None, c:ce]).square_()
                w.add_((y[s:e, None] - y[None, c:ce]).square_()).sqrt_().neg_().exp_()
                a = (dd[s:e, None] - dd[None, c:ce]).abs_().div_(de[s:e, None] + dd[None, c:ce])
                b = (rr[s:e, None] - rr[None, c:ce]).abs_().div_(re[s:e, None] + rr[None, c:ce])
                a.sub_(b).abs_().mul_(w)
                acc[s:e] += a.sum(dim=1, dtype=torch.float64)
                lo = max(c, e)
                if ce > lo:
                    acc[lo:ce] += a[:, lo - c :].sum(dim=0, dtype=torch.float64)
    return acc.cpu().numpy()
