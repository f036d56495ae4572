"""Real vs simulated, side by side: the table and the figure of a fit (or a fidelity check)."""

from __future__ import annotations

import io
import math
from pathlib import Path
from typing import Any

from .stats import BinStats

__all__ = ["comparison_rows", "comparison_table", "save_figure", "write_figure"]


def _mm(v: float) -> str:
    return "—" if not math.isfinite(v) else f"{v * 1000:.1f}"


def _frac(v: float) -> str:
    return "—" if not math.isfinite(v) else f"{v:.2f}"


def comparison_rows(real: list[BinStats], sim: list[BinStats], verdicts: list[str] | None = None) -> list[tuple[str, ...]]:
    """One row per bin: range, frames, valid real/sim, σ real/sim (mm), bias real/sim (mm), wrong
    share, status-10 share real/sim, and a verdict when given."""
    rows: list[tuple[str, ...]] = []
    for i, (r, s) in enumerate(zip(real, sim, strict=True)):
        row = (f"{r.lo_m:.1f}–{r.hi_m:.1f}", f"{r.frames}" + ("" if r.enough else "*"),
               _frac(r.valid_fraction), _frac(s.valid_fraction), _mm(r.sigma_m), _mm(s.sigma_m),
               _mm(r.bias_m), _mm(s.bias_m), _frac(r.wrong_fraction), _frac(r.status10_fraction),
               _frac(s.status10_fraction))
        rows.append(row + ((verdicts[i],) if verdicts is not None else ()))
    return rows


def comparison_table(real: list[BinStats], sim: list[BinStats], verdicts: list[str] | None = None) -> str:
    """Plain-text table (`*`: too few real frames, not fitted or judged); `verdicts` adds a last
    column (one entry per bin, e.g. "ok" / "MISSED" / "")."""
    header = ("range m", "frames", "valid real", "valid sim", "σ real mm", "σ sim mm", "bias real mm", "bias sim mm",
              "wrong real", "st10 real", "st10 sim") + (("verdict",) if verdicts is not None else ())
    rows = [header, *comparison_rows(real, sim, verdicts)]
    widths = [max(len(row[i]) for row in rows) for i in range(len(header))]
    out = io.StringIO()
    for k, row in enumerate(rows):
        out.write("  ".join(c.rjust(w) for c, w in zip(row, widths, strict=True)).rstrip() + "\n")
        if k == 0:
            out.write("  ".join("-" * w for w in widths) + "\n")
    return out.getvalue()


def write_figure(real: list[BinStats], sim: list[BinStats], path: str | Path, title: str = "") -> None:
    """PNG of valid fraction, robust σ and bias against range, real and simulated on the same axes."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    x_r = [b.range_m for b in real if b.records]
    fig, axes = plt.subplots(1, 3, figsize=(13, 3.8))
    for ax, attr, scale, label in ((axes[0], "valid_fraction", 1.0, "valid fraction"),
                                   (axes[1], "sigma_m", 1000.0, "robust σ (mm)"),
                                   (axes[2], "bias_m", 1000.0, "bias (mm)")):
        ax.plot(x_r, [getattr(b, attr) * scale for b in real if b.records], "o-", color="k", label="real")
        used = [b for b in real if b.records and not b.enough]
        if used:
            ax.plot([b.range_m for b in used], [getattr(b, attr) * scale for b in used], "x", color="0.5",
                    label="real (too few frames)")
        ax.plot([s.range_m for s in sim if s.records], [getattr(s, attr) * scale for s in sim if s.records],
                "s--", color="tab:orange", label="simulated")
        ax.set_xlabel("reference range (m)")
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    axes[0].set_ylim(-0.05, 1.05)
    axes[0].legend(loc="lower left", fontsize=8)
    save_figure(fig, path, title, dpi=100)


def save_figure(fig: Any, path: str | Path, title: str = "", dpi: int = 100) -> None:
    """Title, lay out and write a matplotlib figure as PNG atomically (temp file and rename), then close it."""
    import matplotlib.pyplot as plt

    from ..atomic import atomic_output

    if title:
        fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    with atomic_output(Path(path)) as tmp:
        fig.savefig(tmp, dpi=dpi, format="png")
    plt.close(fig)
