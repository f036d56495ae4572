"""The ablation table: results.csv (one row per run), results.json (everything), results.md (the
paper's layout, mean ± std over seeds) and results.png (bar plot).

Which rows differ from the reference (the first variant, "Standard") is judged on *paired*
differences: for every seed s and test frame f, d[s, f] = metric(row) − metric(reference), both
trained with seed s and scored on frame f. The mean of d gets the 95 % interval of the crossed
seed × frame random-effects model (`dtofsim.ablation.stats.crossed_interval`, whose coverage a
test checks by simulation), and a p-value; the RMSE p-values of all rows are Holm-adjusted, and a
row whose adjusted p < 0.05 is marked † in results.md and filled red in the plot (it
"separates").

Every row is also compared with the model's own untrained base, the `aligned-prior` baseline
(`versus_base`: d[s, f] = RMSE(row, s, f) − RMSE(base, f), the same interval, Holm across rows),
and the best trained row with the best non-learned baseline, the base included.

The header states the training simulations and the test simulation side by side, and warns
loudly when a variant trains on the test simulation itself or on another sensor profile: both
change what a row measures, and both are easy to miss.
"""

from __future__ import annotations

import csv
import io
import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from ..atomic import atomic_output, atomic_write_text
from .config import AblationConfig
from .stats import crossed_interval, holm

__all__ = ["BASE_ROW", "MIN_SEEDS", "PAIRED_KEYS", "PAPER_ZJU_L5", "TABLE_COLUMNS", "best_versus_baselines",
           "header_lines", "losing_to_baselines", "paired_differences", "summarise", "versus_base", "write_report"]

METRIC_KEYS = ("d1", "d2", "d3", "rel", "rmse", "log10", "silog", "ewmae")
TABLE_COLUMNS = (("d1", "δ1 ↑"), ("d2", "δ2 ↑"), ("rel", "Rel ↓"), ("rmse", "RMSE ↓"), ("log10", "log10 ↓"),
                 ("ewmae", "EWMAE ↓"))
HIGHER_BETTER = {"d1", "d2", "d3"}
PAIRED_KEYS = (("rmse", "Δ RMSE (m)"), ("d1", "Δ δ1"), ("rel", "Δ Rel"), ("ewmae", "Δ EWMAE"))
ALPHA = 0.05
MIN_SEEDS = 4
"""Below this many seeds the intervals undercover when seeds differ (docs/METRICS.md §6): said in the report."""
BASE_ROW = "aligned-prior"
"""The baseline that is the model's own untrained base (dtofsim.model.evaluate)."""

PAPER_ZJU_L5: dict[str, dict[str, float]] = {
    "Standard": {"d1": 0.933, "d2": 0.972, "rel": 0.075, "rmse": 0.350, "log10": 0.034},
    "w/o RA": {"d1": 0.923, "d2": 0.966, "rel": 0.076, "rmse": 0.362, "log10": 0.037},
    "w/o OD": {"d1": 0.912, "d2": 0.965, "rel": 0.091, "rmse": 0.381, "log10": 0.043},
    "w/o SR": {"d1": 0.773, "d2": 0.847, "rel": 0.175, "rmse": 0.566, "log10": 0.138},
    "w/o RA+OD": {"d1": 0.905, "d2": 0.965, "rel": 0.102, "rmse": 0.395, "log10": 0.045},
    "w/o OD+SR": {"d1": 0.780, "d2": 0.855, "rel": 0.191, "rmse": 0.641, "log10": 0.168},
}
"""DEPTHOR++ ablation table on the real ZJU-L5 test set (docs/PHYSICS.md §8.5), for comparison."""


def summarise(runs: list[dict[str, Any]], variants: list[str]) -> dict[str, dict[str, Any]]:
    """{variant: {metric: {"mean", "std", "n", "values"}}}; std is the sample std (ddof 1) over
    seeds, None with a single seed."""
    out: dict[str, dict[str, Any]] = {}
    for name in variants:
        rs = [r for r in runs if r["variant"] == name]
        row: dict[str, Any] = {"seeds": [r["seed"] for r in rs]}
        for key in METRIC_KEYS:
            vals = [r["metrics"].get(key) for r in rs]
            vals = [v for v in vals if v is not None]
            arr = np.asarray(vals, np.float64)
            row[key] = {
                "mean": float(arr.mean()) if len(arr) else None,
                "std": float(arr.std(ddof=1)) if len(arr) > 1 else None,
                "n": len(arr),
                "values": vals,
            }
        out[name] = row
    return out


def _interval_rows(d: np.ndarray) -> dict[str, Any]:
    iv = crossed_interval(d)
    return {"mean": iv.mean, "lo": iv.lo, "hi": iv.hi, "p": iv.p, "df": iv.df, "frames": iv.frames,
            "excludes_zero": bool(iv.lo is not None and iv.hi is not None and (iv.lo > 0 or iv.hi < 0))}


def _holm_rmse(rows: list[dict[str, Any]]) -> None:
    """Add "p_holm" (Holm over the RMSE rows) and "separates" (p_holm < ALPHA) in place."""
    rm = [r for r in rows if r["metric"] == "rmse"]
    for r, adj in zip(rm, holm([r["p"] for r in rm]), strict=True):
        r["p_holm"] = adj
        r["separates"] = bool(adj is not None and adj < ALPHA)


def paired_differences(per_frame: dict[str, dict[int, dict[str, Any]]], variants: list[str],
                       reference: str) -> list[dict[str, Any]]:
    """Every variant's metrics minus the reference's, paired by seed and test frame: mean, 95 %
    interval and p-value of the crossed seed × frame model (`crossed_interval`); on RMSE also the
    Holm-adjusted p over the rows ("p_holm") and whether it separates. Frames where either value
    is missing are left out."""
    ref = per_frame.get(reference, {})
    out: list[dict[str, Any]] = []
    for name in variants:
        if name == reference or name not in per_frame:
            continue
        seeds = sorted(set(per_frame[name]) & set(ref))
        for key, _ in PAIRED_KEYS:
            rows = []
            for s in seeds:
                a = np.asarray(per_frame[name][s].get(key, []), dtype=np.float64)
                b = np.asarray(ref[s].get(key, []), dtype=np.float64)
                if a.shape != b.shape or a.size == 0:
                    raise ValueError(f"paired differences: {name!r} and {reference!r} seed {s} scored "
                                     f"{a.size} and {b.size} test frames; they must share one test set")
                rows.append(a - b)
            if not rows:
                continue
            d = np.stack(rows)
            d = d[:, np.isfinite(d).all(axis=0)]
            if d.shape[1] == 0:
                continue
            out.append({"variant": name, "metric": key, "seeds": seeds, **_interval_rows(d)})
    _holm_rmse(out)
    return out


def versus_base(per_frame: dict[str, dict[int, dict[str, Any]]], variants: list[str],
                base_per_frame: dict[str, list[Any]] | None, key: str = "rmse") -> list[dict[str, Any]]:
    """Each variant against the untrained base (the `aligned-prior` baseline, the same on every
    seed): d[s, f] = metric(row, s, f) − metric(base, f), its interval, Holm over the rows, and the
    relative change mean(d) / mean(base) (the issue's "beats its base by ≥ 10 %" is −0.10)."""
    if not base_per_frame or key not in base_per_frame:
        return []
    base = np.asarray([np.nan if v is None else v for v in base_per_frame[key]], np.float64)
    out: list[dict[str, Any]] = []
    for name in variants:
        seeds = sorted(per_frame.get(name, {}))
        if not seeds:
            continue
        rows = []
        for s in seeds:
            a = np.asarray([np.nan if v is None else v for v in per_frame[name][s].get(key, [])], np.float64)
            if a.shape != base.shape:
                raise ValueError(f"versus the base: {name!r} seed {s} scored {a.size} test frames, the base "
                                 f"{base.size}; they must share one test set")
            rows.append(a - base)
        d = np.stack(rows)
        ok = np.isfinite(d).all(axis=0)
        d = d[:, ok]
        if d.shape[1] == 0:
            continue
        ref = float(base[ok].mean())
        row = {"variant": name, "metric": key, "seeds": seeds, **_interval_rows(d), "base_mean": ref,
               "relative": float(d.mean() / ref) if ref else None,
               "relative_lo": None, "relative_hi": None}
        iv = crossed_interval(d)
        if iv.lo is not None and iv.hi is not None and ref:
            row["relative_lo"], row["relative_hi"] = iv.lo / ref, iv.hi / ref
        out.append(row)
    _holm_rmse(out)
    return out


def best_versus_baselines(summary: dict[str, dict[str, Any]], baselines: dict[str, Any],
                          key: str = "rmse") -> dict[str, Any] | None:
    """The best trained row (mean over seeds) against the best dense non-learned baseline on
    `key`, the untrained base included: {"variant", "value", "baseline", "baseline_value",
    "relative"} (relative < 0: the model is better), None without both."""
    sign = -1.0 if key in HIGHER_BETTER else 1.0
    means = {n: row[key]["mean"] for n, row in summary.items() if row[key]["mean"] is not None}
    dense = {n: float(m[key]) for n, m in baselines.items()
             if n != "raw" and m.get(key) is not None and np.isfinite(m[key])}
    if not means or not dense:
        return None
    best = min(means, key=lambda n: sign * means[n])
    bb = min(dense, key=lambda n: sign * dense[n])
    return {"variant": best, "value": float(means[best]), "baseline": bb, "baseline_value": dense[bb],
            "relative": float(means[best] / dense[bb] - 1.0) if dense[bb] else None, "metric": key}


def _marked(paired: list[dict[str, Any]], key: str = "rmse") -> set[str]:
    """The rows that separate on RMSE (Holm-adjusted p < ALPHA)."""
    return {p["variant"] for p in paired if p["metric"] == key and p.get("separates")}


def _selection(cfg: AblationConfig) -> str:
    if cfg.select == "last":
        return "scored with each run's last checkpoint (no model selection)"
    return "checkpoint chosen on each variant's own validation split"


def _iv(p: dict[str, Any], digits: int = 4) -> str:
    if p["lo"] is None:
        return f"{p['mean']:+.{digits}f} (no interval)"
    return f"{p['mean']:+.{digits}f} [{p['lo']:+.{digits}f}, {p['hi']:+.{digits}f}]"


def _hw(res: tuple[int, int] | None) -> str:
    return "native size" if res is None else f"{res[1]}×{res[0]}"


def header_lines(cfg: AblationConfig) -> tuple[list[str], list[str]]:
    """(header lines, warning lines): the training and test simulations side by side."""
    t = cfg.test
    sims = "; ".join(f"{v.name} = {v.sim_label()}" for v in cfg.variants)
    train = (f"train: {sims} | on {cfg.train_source} {_hw(cfg.train_resolution)}, {cfg.train_frames} frames "
             f"(+{cfg.val_frames} val, same simulation), seed {cfg.train_seed}, sensor {cfg.sensor}"
             + ("; zones re-simulated online from shared GT" if cfg.train_simulate == "online" else ""))
    test_frames = f"{t.frames} frames" if t.frames is not None else "all frames"
    seed = "" if t.recorded else f" seed {t.seed}"
    test = f"test: {t.sim_label()}{seed} on {t.source} {_hw(t.resolution)}, {test_frames}, sensor {t.sensor}"
    header = [f"{train}", f"{test}",
              f"model: {cfg.model} (prior {cfg.prior}), {cfg.steps} steps × batch {cfg.batch_size}, max lr {cfg.lr:g}, SILog λ "
              f"{cfg.silog_lambda:g}, augmentation {'on' if cfg.augment else 'off'}; "
              f"seeds {list(cfg.seeds)}; " + _selection(cfg)]
    warnings: list[str] = []
    for v in cfg.variants:
        if not t.recorded and t.physics == "gt" and v.preset == t.preset \
                and v.resolved_components() == _test_components(t):
            warnings.append(f"WARNING: variant {v.name!r} trains on the test simulation itself "
                            f"({v.sim_label()}): its row is in-distribution, the others measure transfer to it")
    if not t.recorded and t.physics == "transient":
        warnings.append("note: the test zones come from rendered transients (mirrors and glass bounce the "
                        "laser, multipath): a simulation no variant trains on")
    if t.sensor != cfg.sensor:
        warnings.append(f"WARNING: sensor profiles differ: training {cfg.sensor!r}, test {t.sensor!r}")
    if not t.recorded and t.source != cfg.train_source:
        warnings.append(f"note: training frames from {cfg.train_source!r}, test frames from {t.source!r}")
    if t.source == cfg.train_source and t.source.startswith("scene:"):
        warnings.append("WARNING: train and test render the same scene file: the ground truth is shared")
    if t.resolution != cfg.train_resolution:
        warnings.append(f"WARNING: image sizes differ: training {_hw(cfg.train_resolution)}, test {_hw(t.resolution)}")
    if len(cfg.seeds) < 2:
        warnings.append("note: a single seed: no spread, so no separation claim can be made")
    elif len(cfg.seeds) < MIN_SEEDS:
        warnings.append(f"note: {len(cfg.seeds)} seeds: with fewer than {MIN_SEEDS} the intervals cover a true "
                        "difference less often than 95 % when seeds differ (docs/METRICS.md §6)")
    return header, warnings


def _test_components(t: Any) -> tuple[str, ...]:
    from ..sim.presets import resolve

    return resolve(t.preset, t.components)[1]


def _cell(stat: dict[str, Any]) -> str:
    if stat["mean"] is None:
        return "–"
    if stat["std"] is None:
        return f"{stat['mean']:.3f}"
    return f"{stat['mean']:.3f} ± {stat['std']:.3f}"


def separation(summary: dict[str, dict[str, Any]], reference: str, key: str = "rmse") -> list[dict[str, Any]]:
    """Each variant against `reference`: the difference of means and whether it exceeds the
    combined seed spread (std_a + std_b); None where a spread is unknown (one seed)."""
    ref = summary.get(reference)
    out: list[dict[str, Any]] = []
    if ref is None or ref[key]["mean"] is None:
        return out
    for name, row in summary.items():
        if name == reference or row[key]["mean"] is None:
            continue
        diff = row[key]["mean"] - ref[key]["mean"]
        sa, sb = row[key]["std"], ref[key]["std"]
        spread = None if sa is None or sb is None else sa + sb
        out.append({"variant": name, "metric": key, "diff": diff, "spread": spread,
                    "separated": None if spread is None else bool(abs(diff) > spread)})
    return out


def losing_to_baselines(summary: dict[str, dict[str, Any]], baselines: dict[str, Any],
                        key: str = "rmse") -> list[dict[str, Any]]:
    """The dense non-learned baselines that beat *every* trained row on `key` (mean over seeds):
    then the table measures under-trained models, not the simulations. "raw" is scored at the
    points only, so it is no dense prediction and is left out."""
    means = {n: row[key]["mean"] for n, row in summary.items() if row[key]["mean"] is not None}
    if not means:
        return []
    sign = -1.0 if key in HIGHER_BETTER else 1.0  # lower is better after the sign
    best = min(means, key=lambda n: sign * means[n])
    out = []
    for name, m in baselines.items():
        v = m.get(key)
        if name == "raw" or v is None or not np.isfinite(v):
            continue
        if sign * float(v) < sign * means[best]:
            out.append({"baseline": name, "metric": key, "value": float(v), "best_variant": best,
                        "best_value": float(means[best])})
    return out


def _losing_line(losing: list[dict[str, Any]]) -> str:
    b = min(losing, key=lambda d: d["value"])
    names = ", ".join(f"{d['baseline']} {d['value']:.3f}" for d in losing)
    return (f"WARNING: every trained model loses to a non-learned baseline on RMSE ({names}; the best model, "
            f"{b['best_variant']}, has {b['best_value']:.3f} m): the rows measure under-trained models more than "
            "the simulations they were trained on")


def markdown(cfg: AblationConfig, summary: dict[str, dict[str, Any]], baselines: dict[str, Any],
             header: list[str], warnings: list[str], timing: dict[str, Any],
             paired: list[dict[str, Any]] | None = None, vs_base: list[dict[str, Any]] | None = None) -> str:
    lines = [f"# Ablation: {cfg.name}", ""]
    if cfg.description:
        lines += [cfg.description, ""]
    lines += [f"    {h}" for h in header] + [""]
    lines += [f"**{w}**" if w.startswith("WARNING") else f"_{w}_" for w in warnings]
    if warnings:
        lines.append("")
    cols = " | ".join(label for _, label in TABLE_COLUMNS)
    lines += [f"| Variant | Training simulation | {cols} |", "|---|---|" + "---|" * len(TABLE_COLUMNS)]
    paired = paired or []
    marked = _marked(paired)
    for v in cfg.variants:
        row = summary[v.name]
        cells = " | ".join(_cell(row[k]) for k, _ in TABLE_COLUMNS)
        lines.append(f"| {v.name}{' †' if v.name in marked else ''} | {v.sim_label()} | {cells} |")
    n = max((summary[v.name]["d1"]["n"] for v in cfg.variants), default=0)
    scored = "last checkpoint" if cfg.select == "last" else "best-validation checkpoint"
    lines += ["", f"Mean ± sample std over {n} seed(s); metrics per image, then averaged over the test images "
              f"(docs/METRICS.md §1). Test set scored with each run's {scored}."]
    ref = cfg.variants[0].name
    if paired:
        by = {(p["variant"], p["metric"]): p for p in paired}
        n_f = max(p["frames"] for p in paired)
        n_s = max(len(p["seeds"]) for p in paired)
        lines += ["", f"Paired differences from {ref!r}: each row's metric minus {ref}'s on the same test frame "
                  f"with the same training seed ({n_s} seed(s) × {n_f} frames), mean and 95 % interval of the "
                  "crossed seed × frame random-effects model (docs/METRICS.md §6). * = the interval excludes 0; "
                  f"p (Holm) = the RMSE p-value adjusted over the {len(cfg.variants) - 1} rows; † in the table above = "
                  f"RMSE separates (Holm-adjusted p < {ALPHA:g}).", "",
                  "| Variant | " + " | ".join(label for _, label in PAIRED_KEYS) + " | p (Holm) |",
                  "|---|" + "---|" * (len(PAIRED_KEYS) + 1)]
        for v in cfg.variants[1:]:
            pcells: list[str] = []
            for key, _ in PAIRED_KEYS:
                p = by.get((v.name, key))
                pcells.append("–" if p is None else _iv(p) + ("*" if p["excludes_zero"] else ""))
            pr = by.get((v.name, "rmse"))
            pcells.append("–" if pr is None or pr.get("p_holm") is None else f"{pr['p_holm']:.3g}")
            lines.append(f"| {v.name} | " + " | ".join(pcells) + " |")
        sep = sorted(_marked(paired), key=[v.name for v in cfg.variants].index)
        lines += ["", "RMSE separates from " + ref + " (Holm): " + (", ".join(sep) if sep else "no row") + "."]
    else:
        lines += ["", f"No paired differences from {ref!r} (no per-frame test metrics of it and another row)."]
    if baselines:
        lines += ["", "Non-learned baselines on the same test set:", "",
                  f"| Method | {cols} |", "|---|" + "---|" * len(TABLE_COLUMNS)]
        for name, m in baselines.items():
            cells = " | ".join("–" if m.get(k) is None else f"{m[k]:.3f}" for k, _ in TABLE_COLUMNS)
            lines.append(f"| {name} | {cells} |")
        losing = losing_to_baselines(summary, baselines)
        best = best_versus_baselines(summary, baselines)
        if best is not None and not losing:
            lines += ["", f"The best trained row ({best['variant']}, RMSE {best['value']:.3f} m) beats every dense "
                      f"non-learned baseline; the best of them, {best['baseline']} ({best['baseline_value']:.3f} m), "
                      f"by {-100 * best['relative']:.1f} %."]
        elif losing and _losing_line(losing) not in warnings:  # write_report puts it among the warnings at the top
            lines += ["", f"**{_losing_line(losing)}.**"]
    if vs_base:
        n_s = max(len(p["seeds"]) for p in vs_base)
        lines += ["", f"Against the untrained base ({BASE_ROW}: the model's own parameter-free core, what an "
                  "untrained residual model returns): each row's RMSE minus the base's on the same test frame "
                  f"({n_s} seed(s)), 95 % interval (crossed model), relative change of the mean RMSE, Holm over "
                  "the rows. Negative = training helped.", "",
                  "| Variant | Δ RMSE (m) | relative | p (Holm) |", "|---|---|---|---|"]
        for p in vs_base:
            rel = "–" if p["relative"] is None else f"{100 * p['relative']:+.1f} %"
            if p["relative_lo"] is not None:
                rel += f" [{100 * p['relative_lo']:+.1f}, {100 * p['relative_hi']:+.1f}]"
            ph = "–" if p.get("p_holm") is None else f"{p['p_holm']:.3g}"
            lines.append(f"| {p['variant']}{' †' if p.get('separates') else ''} | {_iv(p)} | {rel} | {ph} |")
    paper = [v.name for v in cfg.variants if v.name in PAPER_ZJU_L5]
    if paper:
        lines += ["", "For comparison only, the paper's table (DEPTHOR++ ablation, real ZJU-L5 test set, "
                  "docs/PHYSICS.md §8.5; not produced by this run):", "",
                  f"| Variant | {cols} |", "|---|" + "---|" * len(TABLE_COLUMNS)]
        for name in paper:
            m = PAPER_ZJU_L5[name]
            lines.append(f"| {name} | " + " | ".join(f"{m[k]:.3f}" if k in m else "–" for k, _ in TABLE_COLUMNS) + " |")
    if timing:
        lines += ["", "Timing: " + ", ".join(f"{k} {v}" for k, v in timing.items())]
    return "\n".join(lines) + "\n"


def _csv(cfg: AblationConfig, runs: list[dict[str, Any]]) -> str:
    buf = io.StringIO()
    sims = {v.name: v for v in cfg.variants}
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(["variant", "preset", "components", "seed", *METRIC_KEYS, "checkpoint_step", "best_val_rmse",
                "train_s", "eval_s"])
    for r in runs:
        v = sims[r["variant"]]
        m = r["metrics"]
        w.writerow([v.name, v.preset, ",".join(v.resolved_components()) or "none", r["seed"],
                    *("" if m.get(k) is None else f"{m[k]:.6g}" for k in METRIC_KEYS), r.get("checkpoint_step"),
                    "" if r.get("best_val_rmse") is None else f"{r['best_val_rmse']:.6g}", r.get("train_s"),
                    r.get("eval_s")])
    return buf.getvalue()


def plot(cfg: AblationConfig, summary: dict[str, dict[str, Any]], path: Path, title: str,
         paired: list[dict[str, Any]] | None = None, baselines: dict[str, Any] | None = None,
         vs_base: list[dict[str, Any]] | None = None) -> None:
    """Bars (mean, error bar = std over seeds) for δ1, Rel, RMSE and EWMAE, one bar per variant,
    the paired Δ RMSE against the reference with its 95 % interval, and (with `vs_base`) each row's
    relative RMSE change against the untrained base with its interval; rows that separate (Holm)
    are red (and starred). The dense non-learned `baselines` (nearest, linear, the prior fits, the
    base) are dashed lines on the metric panels."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    keys = (("d1", "δ1 ↑"), ("rel", "Rel ↓"), ("rmse", "RMSE (m) ↓"), ("ewmae", "EWMAE ↓"))
    names = [v.name for v in cfg.variants]
    marked = _marked(paired or [])
    dense = {b: m for b, m in (baselines or {}).items() if b != "raw"}  # raw is scored at the points only
    panels = len(keys) + 1 + (1 if vs_base else 0)
    fig, axes = plt.subplots(1, panels, figsize=(3.2 * panels + 1, 3.6), constrained_layout=True)
    x = np.arange(len(names))
    for ax, (k, label) in zip(axes, keys, strict=False):
        means = [summary[n][k]["mean"] if summary[n][k]["mean"] is not None else math.nan for n in names]
        stds = [summary[n][k]["std"] or 0.0 for n in names]
        colours = ["tab:red" if (k == "rmse" and n in marked) else "tab:blue" for n in names]
        ax.bar(x, means, yerr=stds, color=colours, alpha=0.7, capsize=3)
        for i, n in enumerate(names):  # each seed as a dot: the spread behind the error bar
            vals = summary[n][k]["values"]
            ax.plot([i] * len(vals), vals, "o", color="black", markersize=2.5)
        ax.set_xticks(x, names, rotation=60, ha="right", fontsize=8)
        ax.set_title(label, fontsize=10)
        for j, (b, bm) in enumerate(dense.items()):  # non-learned baselines: the bar a model must clear
            if bm.get(k) is not None and np.isfinite(bm[k]):
                ax.axhline(float(bm[k]), color=f"C{j + 2}", ls="--", lw=1.2, label=b)
        if k == keys[0][0] and dense:  # one legend for every panel, outside the bars
            fig.legend(*ax.get_legend_handles_labels(), loc="outside right upper", fontsize=7,
                       title="non-learned\nbaselines", title_fontsize=7, frameon=False)
        finite = [m for m in means if np.isfinite(m)] + [float(bm[k]) for bm in dense.values()
                                                        if bm.get(k) is not None and np.isfinite(bm[k])]
        if finite and k in HIGHER_BETTER:
            lo = min(finite) - 2 * max(stds + [0.0])
            ax.set_ylim(max(0.0, lo - 0.05), min(1.0, max(finite) + 0.05))
    def diff_panel(ax: Any, rows: dict[str, dict[str, Any]], scale: float, title: str,
                   mean: str = "mean", lo: str = "lo", hi: str = "hi") -> None:
        for i, n in enumerate(names):
            p = rows.get(n)
            if p is None or p[mean] is None:
                continue
            m = scale * p[mean]
            ax.bar(i, m, color="tab:red" if p.get("separates") else "tab:gray", alpha=0.7)
            if p[lo] is not None:
                ax.errorbar(i, m, yerr=[[m - scale * p[lo]], [scale * p[hi] - m]], color="black", capsize=3)
                if p.get("separates"):
                    ax.annotate("*", (i, scale * p[hi]), ha="center", va="bottom", fontsize=12)
        ax.axhline(0.0, color="black", linewidth=0.8)
        ax.set_xticks(x, names, rotation=60, ha="right", fontsize=8)
        ax.set_title(title, fontsize=10)

    diff_panel(axes[len(keys)], {p["variant"]: p for p in (paired or []) if p["metric"] == "rmse"}, 1.0,
               f"Δ RMSE vs {names[0]} (m), 95 % CI")
    if vs_base:
        diff_panel(axes[-1], {p["variant"]: p for p in vs_base}, 100.0, f"RMSE vs {BASE_ROW} (%), 95 % CI",
                   "relative", "relative_lo", "relative_hi")
    fig.suptitle(title, fontsize=9)
    try:
        with atomic_output(path, suffix=".png") as tmp:
            fig.savefig(tmp, dpi=110)
    finally:
        plt.close(fig)


def write_report(cfg: AblationConfig, out: Path, runs: list[dict[str, Any]], baselines: dict[str, Any], *,
                 test_rec: dict[str, Any], timing: dict[str, Any],
                 per_frame: dict[str, dict[int, dict[str, Any]]] | None = None,
                 baseline_per_frame: dict[str, dict[str, list[Any]]] | None = None) -> tuple[dict[str, Path], list[str]]:
    """Write results.{csv,json,md,png} into `out`; returns (paths, warning lines).

    per_frame: {variant: {seed: {metric: [value per test frame]}}} for the paired differences;
    baseline_per_frame: {baseline: {metric: [value per test frame]}} (the comparison with the
    untrained base, `versus_base`)."""
    names = [v.name for v in cfg.variants]
    summary = summarise(runs, names)
    paired = paired_differences(per_frame or {}, names, names[0])
    vs_base = versus_base(per_frame or {}, names, (baseline_per_frame or {}).get(BASE_ROW))
    header, warnings = header_lines(cfg)
    losing = losing_to_baselines(summary, baselines)
    if losing:
        warnings = [*warnings, _losing_line(losing)]
    files = {k: out / f"results.{k}" for k in ("csv", "json", "md", "png")}
    atomic_write_text(files["csv"], _csv(cfg, runs))
    doc = {
        "ablation": cfg.name, "config_file": str(cfg.path), "header": header, "warnings": warnings,
        "variants": [{"name": v.name, "preset": v.preset, "components": list(v.resolved_components()),
                      "simulation": v.sim_label()} for v in cfg.variants],
        "test": {"simulation": cfg.test.sim_label(), "source": cfg.test.source, "seed": cfg.test.seed,
                 "job_id": test_rec["job_id"]},
        "summary": summary, "separation_rmse": separation(summary, names[0], "rmse"), "runs": runs,
        "paired": {"reference": names[0], "level": 0.95, "method": "crossed seed x frame random effects, "
                   "Satterthwaite t; Holm over the rows on RMSE (docs/METRICS.md §6)", "alpha": ALPHA, "rows": paired},
        "versus_base": {"base": BASE_ROW, "rows": vs_base},
        "best_versus_baselines": best_versus_baselines(summary, baselines), "selection": cfg.select,
        "baselines": baselines, "loses_to_baselines": losing, "timing": timing,
    }
    atomic_write_text(files["json"], json.dumps(doc, indent=2) + "\n")
    atomic_write_text(files["md"], markdown(cfg, summary, baselines, header, warnings, timing, paired, vs_base))
    plot(cfg, summary, files["png"], header[1], paired, baselines, vs_base)
    return files, warnings
