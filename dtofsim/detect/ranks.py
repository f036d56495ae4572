"""Compiled passes over sorted values: average-tie ranks (what Spearman's γ of every detector
method and the paper's global term need) and the exact Otsu threshold.

numpy's form (sort, then two binary searches per value) costs a sixth of the default method at
N = 1,200; a compiled sort and one walk over the tie groups give the same ranks, exactly (each is
(lo + hi + 1) / 2 of whole numbers), in about a fifth of the time. Loaded on first use, so
importing the detector registry does not import numba.
"""

from __future__ import annotations

import numba
import numpy as np

__all__ = ["average_ranks", "otsu_sorted"]


@numba.njit(cache=True)
def _ranks(x: np.ndarray) -> np.ndarray:
    n = x.size
    order = np.argsort(x)
    out = np.empty(n)
    start = 0
    while start < n:
        v = x[order[start]]
        end = start + 1
        if v == v:  # a run of equal values
            while end < n and x[order[end]] == v:
                end += 1
        else:  # NaN sorts last; the NaNs share one rank, as the searchsorted form gives
            end = n
        rank = (start + end + 1) / 2.0
        for t in range(start, end):
            out[order[t]] = rank
        start = end
    return out


def average_ranks(x: np.ndarray) -> np.ndarray:
    """1-based ranks with ties sharing their mean rank (scipy `rankdata(method="average")`): a
    value with `lo` smaller and `hi` smaller-or-equal values has rank (lo + hi + 1) / 2."""
    return _ranks(np.ascontiguousarray(x, np.float64))


@numba.njit(cache=True)
def _otsu(s: np.ndarray, centre: float) -> float:
    n = s.size
    # distinct values and their counts
    vals = np.empty(n)
    counts = np.empty(n, np.int64)
    m = 0
    start = 0
    while start < n:
        end = start + 1
        while end < n and s[end] == s[start]:
            end += 1
        vals[m] = s[start]
        counts[m] = end - start
        m += 1
        start = end
    if m == 1:
        return vals[0]
    # the arithmetic of the numpy form (tests/test_detect.py), term for term: its cumulative sums run left to right,
    # and its total is the last one's sum plus the last term, i.e. the sum of all terms in order
    total = 0.0
    for k in range(m):
        total += (vals[k] - centre) * counts[k]
    best = -1.0
    best_k = 0
    c0i = 0
    s0 = 0.0
    for k in range(m - 1):
        c0i += counts[k]
        s0 += (vals[k] - centre) * counts[k]
        c0 = float(c0i)
        c1 = n - c0
        mu0 = s0 / c0
        mu1 = (total - s0) / c1
        diff = mu0 - mu1
        between = (c0 / n) * (c1 / n) * (diff * diff)
        if between > best:
            best = between
            best_k = k
    return vals[best_k]


def otsu_sorted(sorted_scores: np.ndarray, centre: float) -> float:
    """The exact Otsu threshold (`dtofsim.detect.method.otsu_threshold`) of finite scores sorted
    ascending, the class sums taken about `centre` (their mean): the largest value of the lower
    class of the split with the largest between-class variance, the first such split on ties."""
    return float(_otsu(np.ascontiguousarray(sorted_scores, np.float64), float(centre)))
