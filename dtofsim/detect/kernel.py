"""Fused CPU kernel for the region term S_i of DEPTHOR++ §III-C (numba, SIMD, no N×N memory).

numpy evaluates w_ij·|v_abs_ij − v_rel_ij| as ~16 passes over tile temporaries; this kernel does
one pass per pair in registers. Three details make it fast:
- `error_model="numpy"`: no zero-division branch inside the loop, so LLVM vectorises it;
- the exponential is an explicit polynomial, since a libm `exp` call cannot be vectorised:
  e^(−a) = (e^(−a/128))^128, the inner factor by a degree-10 polynomial interpolating e^y at the
  Chebyshev nodes of [−0.5, 0] (|y| ≤ 0.5; interpolation error below float64 rounding), then
  seven squarings. Relative error ≤ 5e-14 for a ≤ 64 (tested against `math.exp`); weights below
  e^(−64) ≈ 1.6e-28 are clamped there (absolute error < 2e-28 per pair);
- s_ij = s_ji, so the serial float64 kernel evaluates each unordered pair once: four rows i..i+3
  at a time against every column j ≥ i (those with j ≤ its row are masked to 0), adding each
  pair to its row's sum and, through a scratch row, to its column's. The column loop starts at a
  multiple of 16, so every row's vectorised loop starts aligned: a loop from i + 1 runs ~40 %
  slower per pair than a full row (peeled and unaligned iterations), which ate most of the gain.
The parallel (`threads > 1`) and float32 kernels evaluate full rows, one independent reduction
per row, split across cores with prange.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["available", "region_sums"]

try:  # numba is a dependency; keep the numpy path working if a platform lacks it
    import numba

    _HAVE_NUMBA = True
except ImportError:  # pragma: no cover - exercised only where numba is missing
    _HAVE_NUMBA = False

_LN2 = math.log(2.0)
_INV_LN2 = 1.0 / _LN2
_MAX_A = 64.0  # weights below e^(−64) ≈ 1.6e-28 are taken as e^(−64): an absolute error < 2e-28


def available() -> bool:
    """Whether the fused kernel can run (numba importable)."""
    return _HAVE_NUMBA


if _HAVE_NUMBA:
    _jit = numba.njit(fastmath=True, error_model="numpy", cache=True)

    @_jit
    def _exp_neg(a: float) -> float:
        y = -min(a, _MAX_A) * (1.0 / 128.0)  # |y| ≤ 0.5
        p = 2.1489623463155237e-07
        p = p * y + 2.6867625024636036e-06
        p = p * y + 2.4756298103111157e-05
        p = p * y + 0.00019839406612992203
        p = p * y + 0.0013888839425077668
        p = p * y + 0.00833333248783924
        p = p * y + 0.041666666576420694
        p = p * y + 0.16666666666104085
        p = p * y + 0.49999999999982
        p = p * y + 0.9999999999999978
        p = p * y + 1.0
        p = p * p  # (e^(−a/128))^128 by seven squarings
        p = p * p
        p = p * p
        p = p * p
        p = p * p
        p = p * p
        return p * p

    @_jit
    def _row_sum(i, d, r, x, y, de, re):
        di, ri, xi, yi, dei, rei = d[i], r[i], x[i], y[i], de[i], re[i]
        acc = 0.0
        for j in range(d.size):  # loads only, one reduction: LLVM vectorises this loop
            dx = xi - x[j]
            dy = yi - y[j]
            w = _exp_neg(math.sqrt(dx * dx + dy * dy))
            # |v_abs − v_rel| over one common denominator: one division per pair, not two
            sd = dei + d[j]
            sr = rei + r[j]
            acc += w * abs(abs(di - d[j]) * sr - abs(ri - r[j]) * sd) / (sd * sr)
        return acc

    @_jit
    def _pair(di, ri, xi, yi, dei, rei, dj, rj, xj, yj):
        dx = xi - xj
        dy = yi - yj
        w = _exp_neg(math.sqrt(dx * dx + dy * dy))
        sd = dei + dj
        sr = rei + rj
        return w * abs(abs(di - dj) * sr - abs(ri - rj) * sd) / (sd * sr)

    @_jit
    def _four_rows(i, d, r, x, y, de, re, col):
        """Row sums of rows i..i+3 over the columns j > row; the pairs' sum per column into col[j]
        (written for j from the aligned start, 0 where no pair of these rows falls)."""
        d0, r0, x0, y0, e0, f0 = d[i], r[i], x[i], y[i], de[i], re[i]
        d1, r1, x1, y1, e1, f1 = d[i + 1], r[i + 1], x[i + 1], y[i + 1], de[i + 1], re[i + 1]
        d2, r2, x2, y2, e2, f2 = d[i + 2], r[i + 2], x[i + 2], y[i + 2], de[i + 2], re[i + 2]
        d3, r3, x3, y3, e3, f3 = d[i + 3], r[i + 3], x[i + 3], y[i + 3], de[i + 3], re[i + 3]
        a0 = a1 = a2 = a3 = 0.0
        for j in range((i + 1) & ~15, d.size):  # aligned start; pairs with j <= row are masked
            dj, rj, xj, yj = d[j], r[j], x[j], y[j]
            p0 = _pair(d0, r0, x0, y0, e0, f0, dj, rj, xj, yj) if j > i else 0.0
            p1 = _pair(d1, r1, x1, y1, e1, f1, dj, rj, xj, yj) if j > i + 1 else 0.0
            p2 = _pair(d2, r2, x2, y2, e2, f2, dj, rj, xj, yj) if j > i + 2 else 0.0
            p3 = _pair(d3, r3, x3, y3, e3, f3, dj, rj, xj, yj) if j > i + 3 else 0.0
            a0 += p0
            a1 += p1
            a2 += p2
            a3 += p3
            col[j] = (p0 + p1) + (p2 + p3)
        return a0, a1, a2, a3

    @_jit
    def _one_row(i, d, r, x, y, de, re, col):
        di, ri, xi, yi, dei, rei = d[i], r[i], x[i], y[i], de[i], re[i]
        acc = 0.0
        for j in range((i + 1) & ~15, d.size):
            p = _pair(di, ri, xi, yi, dei, rei, d[j], r[j], x[j], y[j]) if j > i else 0.0
            acc += p
            col[j] = p
        return acc

    @_jit
    def _add_columns(out, col, i):
        for j in range((i + 1) & ~15, out.size):
            out[j] += col[j]

    @_jit
    def _serial(d, r, x, y, de, re):
        """Σ_j s_ij per row over the upper triangle, each pair added to both of its points."""
        n = d.size
        out = np.zeros(n)
        col = np.empty(n)
        i = 0
        while i + 4 <= n:
            a0, a1, a2, a3 = _four_rows(i, d, r, x, y, de, re, col)
            out[i] += a0
            out[i + 1] += a1
            out[i + 2] += a2
            out[i + 3] += a3
            _add_columns(out, col, i)
            i += 4
        while i < n:
            out[i] += _one_row(i, d, r, x, y, de, re, col)
            _add_columns(out, col, i)
            i += 1
        return out

    @numba.njit(fastmath=True, error_model="numpy", cache=True, parallel=True)
    def _parallel(d, r, x, y, de, re):
        n = d.size
        out = np.zeros(n)
        for i in numba.prange(n):
            out[i] = _row_sum(i, d, r, x, y, de, re)
        return out

    # float32 twins of the functions above. They are written out rather than generated from one
    # template: numba keeps float32 arithmetic in float32 only with float32 literals, and kernels
    # built in a factory (closures) are not reused from numba's on-disk cache, which would cost
    # every process a ~1 s compile on first use.
    @_jit
    def _exp_neg32(a):
        y = np.float32(-min(a, np.float32(_MAX_A))) * np.float32(1.0 / 64.0)
        p = np.float32(2.4801587e-05)
        p = p * y + np.float32(0.0001984127)
        p = p * y + np.float32(0.0013888889)
        p = p * y + np.float32(0.008333333)
        p = p * y + np.float32(0.041666668)
        p = p * y + np.float32(0.16666667)
        p = p * y + np.float32(0.5)
        p = p * y + np.float32(1.0)
        p = p * y + np.float32(1.0)
        p = p * p
        p = p * p
        p = p * p
        p = p * p
        p = p * p
        return p * p

    @_jit
    def _row_sum32(i, d, r, x, y, de, re):
        di, ri, xi, yi, dei, rei = d[i], r[i], x[i], y[i], de[i], re[i]
        acc = np.float32(0.0)
        for j in range(d.size):
            dx = xi - x[j]
            dy = yi - y[j]
            w = _exp_neg32(math.sqrt(dx * dx + dy * dy))
            sd = dei + d[j]
            sr = rei + r[j]
            acc += w * abs(abs(di - d[j]) * sr - abs(ri - r[j]) * sd) / (sd * sr)
        return acc

    @numba.njit(fastmath=True, error_model="numpy", cache=True, parallel=True)
    def _rows32(d, r, x, y, de, re):
        out = np.empty(d.size, np.float64)
        for i in numba.prange(d.size):
            out[i] = _row_sum32(i, d, r, x, y, de, re)
        return out

    @_jit
    def _serial32(d, r, x, y, de, re):
        out = np.empty(d.size, np.float64)
        for i in range(d.size):
            out[i] = _row_sum32(i, d, r, x, y, de, re)
        return out


def region_sums(d: np.ndarray, r: np.ndarray, p: np.ndarray, alpha: float, eps: float, threads: int = 1,
                dtype: str = "float64") -> np.ndarray:
    """Σ_j w_ij |v_abs_ij − v_rel_ij| for every i (not yet divided by N), returned as float64.

    dtype "float64" (exact to ~1e-14 relative) or "float32" (16 SIMD lanes instead of 8, about
    2.5× faster; S within ~2e-6 relative of the float64 result).
    """
    if not _HAVE_NUMBA:
        raise RuntimeError("the fused detector kernel needs numba (pip install numba)")
    dt = {"float64": np.float64, "float32": np.float32}.get(str(dtype))
    if dt is None:
        raise ValueError(f"dtype: expected 'float64' or 'float32', got {dtype!r}")
    d64 = np.asarray(d, np.float64)
    r64 = np.asarray(r, np.float64)
    args = tuple(np.ascontiguousarray(a, dt) for a in (d64, r64, p[:, 0] * alpha, p[:, 1] * alpha, d64 + eps, r64 + eps))
    serial, parallel = (_serial, _parallel) if dt is np.float64 else (_serial32, _rows32)
    if threads > 1:
        prev = numba.get_num_threads()
        # numba.config sets its options through globals() at import, so its inline types lack them.
        numba.set_num_threads(min(threads, numba.config.NUMBA_NUM_THREADS))  # type: ignore[attr-defined]
        try:
            return parallel(*args)
        finally:
            numba.set_num_threads(prev)
    return serial(*args)
