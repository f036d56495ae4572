"""Intervals for paired differences over training seeds × test frames, and Holm's correction.

An ablation row differs from the reference by d[s, f] = metric(row, seed s, frame f) −
metric(reference, s, f). Two sources of chance enter its mean: which seeds were trained (a seed
changes the whole model, so all of its frames move together) and which frames were drawn. A
bootstrap that resamples seeds and frames independently treats the S seeds as if they were many
and covers a true difference only 78–90 % of the time when seeds differ (issue 20, measured by
simulation). `crossed_interval` uses the crossed two-way random-effects model instead,

    d[s, f] = μ + a_s + b_f + e_sf,   a ~ (0, σ_s²), b ~ (0, σ_f²), e ~ (0, σ_e²),

whose mean has Var = σ_s²/S + σ_f²/F + σ_e²/(S F). The ANOVA mean squares give
E[MS_seed] = σ_e² + F σ_s² and E[MS_frame] = σ_e² + S σ_f², so (MS_seed + MS_frame) / (S F)
estimates it with a small conservative bias (+σ_e²/(S F); subtracting MS_resid removes it but
undercovers more with few seeds), with Satterthwaite's degrees of freedom and a Student t
quantile. With few seeds and seed-to-seed spread the degrees of freedom fall towards S − 1 and
the interval widens as it must. `tests/test_ablate_stats.py` checks the coverage by simulation
(seed-dominated, frame-dominated, mixed and skewed cases); docs/METRICS.md §6 lists it: 0.94–0.96
with 4–8 seeds, down to 0.93 for equal seed and frame spreads at 4 seeds, lower with 2–3
seeds, which the report warns about. One seed gives no interval: seed variance cannot be
estimated from it.

`holm` adjusts the p-values of the rows compared with one reference (Holm 1979, step-down), so a
row "separates" when its adjusted p < 0.05 however many rows the table has.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np
from scipy import stats

__all__ = ["Interval", "crossed_interval", "crossed_intervals", "holm"]


@dataclass(frozen=True)
class Interval:
    """Mean of paired differences with its interval; lo/hi/p are None when not estimable."""

    mean: float
    lo: float | None
    hi: float | None
    se: float | None
    df: float | None
    p: float | None
    seeds: int
    frames: int

    def to_dict(self) -> dict[str, float | int | None]:
        return asdict(self)


def crossed_intervals(d: np.ndarray, level: float = 0.95) -> dict[str, np.ndarray]:
    """Vectorised `crossed_interval` over leading axes: d (..., S, F) → arrays of mean, lo, hi,
    se, df, p (NaN where not estimable: S < 2)."""
    d = np.asarray(d, np.float64)
    if d.ndim < 2 or d.shape[-1] < 1 or d.shape[-2] < 1:
        raise ValueError(f"crossed_interval: expected (..., seeds, frames), got shape {d.shape}")
    if not np.isfinite(d).all():
        raise ValueError("crossed_interval: differences must be finite (drop frames a row could not score)")
    n_s, n_f = d.shape[-2:]
    m = d.mean(axis=(-2, -1))
    r = d.mean(axis=-1)  # (..., S) seed means
    c = d.mean(axis=-2)  # (..., F) frame means
    nan = np.full(m.shape, np.nan)
    if n_s < 2:
        return {"mean": m, "lo": nan, "hi": nan, "se": nan, "df": nan, "p": nan}
    ms_s = n_f * ((r - m[..., None]) ** 2).sum(-1) / (n_s - 1)
    a = ms_s / (n_s * n_f)
    if n_f < 2:
        var, df = a, np.full(m.shape, n_s - 1.0)
    else:
        b = n_s * ((c - m[..., None]) ** 2).sum(-1) / (n_f - 1) / (n_s * n_f)
        var = a + b
        denom = a**2 / (n_s - 1) + b**2 / (n_f - 1)
        with np.errstate(divide="ignore", invalid="ignore"):
            df = np.where(denom > 0, var**2 / np.where(denom > 0, denom, 1.0), n_s - 1.0)
    se = np.sqrt(np.maximum(var, 0.0))
    q = stats.t.ppf(0.5 + level / 2, df)
    with np.errstate(divide="ignore", invalid="ignore"):
        tstat = np.where(se > 0, np.abs(m) / np.where(se > 0, se, 1.0), np.where(m != 0, np.inf, 0.0))
    p = 2.0 * stats.t.sf(tstat, df)
    return {"mean": m, "lo": m - q * se, "hi": m + q * se, "se": se, "df": df, "p": p}


def crossed_interval(d: np.ndarray, level: float = 0.95) -> Interval:
    """The interval of mean(d) for one (seeds, frames) array of paired differences (module docstring)."""
    d = np.asarray(d, np.float64)
    if d.ndim != 2:
        raise ValueError(f"crossed_interval: expected a (seeds, frames) array, got shape {d.shape}")
    out = {k: float(v) for k, v in crossed_intervals(d, level).items()}

    def opt(k: str) -> float | None:
        return None if not np.isfinite(out[k]) else out[k]

    return Interval(mean=out["mean"], lo=opt("lo"), hi=opt("hi"), se=opt("se"), df=opt("df"), p=opt("p"),
                    seeds=int(d.shape[0]), frames=int(d.shape[1]))


def holm(pvalues: list[float | None]) -> list[float | None]:
    """Holm–Bonferroni step-down adjusted p-values (None stays None and does not count)."""
    idx = [i for i, p in enumerate(pvalues) if p is not None]
    k = len(idx)
    out: list[float | None] = [None] * len(pvalues)
    running = 0.0
    for rank, i in enumerate(sorted(idx, key=lambda j: float(pvalues[j]))):  # type: ignore[arg-type]
        running = max(running, min(1.0, (k - rank) * float(pvalues[i])))  # type: ignore[arg-type]
        out[i] = running
    return out
