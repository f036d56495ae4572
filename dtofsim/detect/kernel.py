"""Fused CPU kernel for the region term S_i of DEPTHOR++ §III-C (numba, SIMD, no N×N memory).

numpy evaluates w_ij·|v_abs_ij − v_rel_ij| as ~16 passes over tile temporaries; this kernel does
one pass per pair in registers. Two details make LLVM vectorise it:
- `error_model="numpy"`: no zero-division branch inside the loop;
- the exponential is an explicit polynomial, since a libm `exp` call cannot be vectorised:
  e^(−a) = (e^(−a/64))^64, the inner factor by Horner to degree 17 (|a/64| ≤ 1, truncation
  < 1e-16), then six squarings. Relative error ≤ 2e-14 for a ≤ 64 (tested against `math.exp`);
  weights below e^(−64) ≈ 1.6e-28 are clamped there (absolute error < 2e-28 per pair).

Each row's sum is one vectorised reduction over all j. The symmetry s_ij = s_ji is not used:
scattering the column half back defeats the vectoriser (gathers/scatters), which costs more than
the 2× it saves. Rows are independent, so `threads > 1` splits them across cores (prange).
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
        y = -min(a, _MAX_A) * (1.0 / 64.0)  # |y| ≤ 1
        p = 2.8114572543455206e-15
        p = p * y + 4.779477332387385e-14
        p = p * y + 7.647163731819816e-13
        p = p * y + 1.1470745597729725e-11
        p = p * y + 1.6059043836821613e-10
        p = p * y + 2.08767569878681e-09
        p = p * y + 2.505210838544172e-08
        p = p * y + 2.755731922398589e-07
        p = p * y + 2.7557319223985893e-06
        p = p * y + 2.48015873015873e-05
        p = p * y + 0.0001984126984126984
        p = p * y + 0.001388888888888889
        p = p * y + 0.008333333333333333
        p = p * y + 0.041666666666666664
        p = p * y + 0.16666666666666666
        p = p * y + 0.5
        p = p * y + 1.0
        p = p * y + 1.0
        p = p * p  # (e^(−a/64))^64 by six squarings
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
    def _serial(d, r, x, y, de, re):
        out = np.empty(d.size)
        for i in range(d.size):
            out[i] = _row_sum(i, d, r, x, y, de, re)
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
