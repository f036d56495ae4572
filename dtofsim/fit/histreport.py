"""Real against simulated per-zone histograms: the `--report` figure of a histogram fit and the
per-zone goal table (docs/PROFILES.md §4)."""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np

from .histfit import WINDOW, histogram_scores
from .report import save_figure

__all__ = ["goal_rows", "goal_table", "write_histogram_figure"]

PEAK_BINS, CORR_MIN, HEIGHT_TOL = 1, 0.95, 0.20
"""The goals (issue 23 §2): simulated peak within 1 bin of the real one, peak-normalised
histograms correlating ≥ 0.95 within ±10 bins of the peak, peak height within 20 %."""


def goal_rows(real: np.ndarray, sim: np.ndarray, window: int = WINDOW) -> list[dict[str, float]]:
    """Per zone: records, worst |peak offset|, lowest correlation, height-ratio range and the share
    of records meeting all three goals."""
    sc = histogram_scores(real, sim, window)
    rows = []
    for z in range(real.shape[1]):
        off = np.abs(sc["peak_offset_bins"][:, z])
        corr = sc["corr"][:, z]
        ratio = sc["height_ratio"][:, z]
        ok = (off <= PEAK_BINS) & (corr >= CORR_MIN) & (np.abs(ratio - 1.0) <= HEIGHT_TOL)
        rows.append({"zone": z, "records": int(off.size), "max_peak_offset_bins": float(off.max()),
                     "min_corr": float(np.nanmin(corr)), "min_height_ratio": float(ratio.min()),
                     "max_height_ratio": float(ratio.max()), "met_fraction": float(ok.mean())})
    return rows


def goal_table(rows: list[dict[str, float]], cols: int) -> str:
    """Plain-text table of `goal_rows` (zone as row, column)."""
    out = io.StringIO()
    out.write("zone (r,c)  records  max |Δpeak| bins  min corr  height sim/real  all three met\n")
    for r in rows:
        z = int(r["zone"])
        out.write(f"{z} ({z // cols},{z % cols})    {r['records']:7d}  {r['max_peak_offset_bins']:16.0f}  {r['min_corr']:8.3f}  "
                  f"{r['min_height_ratio']:6.3f}–{r['max_height_ratio']:<6.3f}   {r['met_fraction'] * 100:6.1f} %\n")
    return out.getvalue()


def write_histogram_figure(distance_m: np.ndarray, real: np.ndarray, sim: np.ndarray, path: str | Path, cols: int,
                           zones: tuple[int, ...] | None = None, picks: int = 5, title: str = "",
                           window: int = 30) -> None:
    """PNG: for `picks` distances spread over the capture (rows) and `zones` (default: the centre,
    an edge and a corner zone; columns), real and simulated counts on a log scale near the peak,
    with the residual (simulated − real, in units of the real peak) beneath each panel."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    n, z_all, b = real.shape
    rows_grid = z_all // cols
    centre = (rows_grid // 2) * cols + cols // 2
    if zones is None:
        zones = tuple(dict.fromkeys((centre, centre - cols if centre >= cols else 0, 0)))
    order = np.argsort(distance_m)
    pick = order[np.linspace(0, n - 1, min(picks, n)).round().astype(int)]
    fig, axes = plt.subplots(2 * len(pick), len(zones), figsize=(4.2 * len(zones), 2.6 * len(pick)),
                             gridspec_kw={"height_ratios": [3, 1] * len(pick)}, squeeze=False)
    for i, rec in enumerate(pick):
        for j, z in enumerate(zones):
            ax, res = axes[2 * i, j], axes[2 * i + 1, j]
            r, s = real[rec, z].astype(np.float64), sim[rec, z].astype(np.float64)
            pk = int(np.argmax(r))
            lo, hi = max(pk - window // 3, 0), min(pk + window, b)
            x = np.arange(lo, hi)
            ax.semilogy(x, np.maximum(r[lo:hi], 0.5), "k.-", lw=1, ms=3, label="real")
            ax.semilogy(x, np.maximum(s[lo:hi], 0.5), "-", color="tab:orange", lw=1.2, label="simulated")
            ax.set_title(f"{distance_m[rec]:.3f} m, zone {z} ({z // cols},{z % cols})", fontsize=9)
            ax.tick_params(labelsize=7)
            ax.grid(alpha=0.3)
            res.fill_between(x, (s[lo:hi] - r[lo:hi]) / max(r.max(), 1.0), step="mid", color="tab:blue", lw=0)
            res.axhline(0, color="k", lw=0.5)
            res.set_ylim(-0.3, 0.3)
            res.tick_params(labelsize=7)
            if j == 0:
                ax.set_ylabel("counts", fontsize=8)
                res.set_ylabel("Δ / peak", fontsize=8)
            if i == len(pick) - 1:
                res.set_xlabel("bin", fontsize=8)
    axes[0, 0].legend(fontsize=7, loc="upper right")
    save_figure(fig, path, title, dpi=90)
