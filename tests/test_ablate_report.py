"""Ablation reports (issue 15 item 8): baseline lines in results.png, and results.md saying so
when every trained model loses to a non-learned baseline."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from dtofsim.ablation.config import load_config
from dtofsim.ablation.report import losing_to_baselines, write_report

ROOT = Path(__file__).resolve().parents[1]
KEYS = ("d1", "d2", "d3", "rel", "rmse", "log10", "silog", "ewmae")
# the quick ablation's measured baselines (README): raw points at their pixels, linear, fitted prior
BASELINES = {"raw": {"d1": 0.70, "rel": 0.15, "rmse": 0.607, "ewmae": float("nan")},
             "nearest": {"d1": 0.62, "rel": 0.19, "rmse": 0.690, "ewmae": 0.190},
             "linear": {"d1": 0.64, "rel": 0.18, "rmse": 0.647, "ewmae": 0.180},
             "prior-affine": {"d1": 0.86, "rel": 0.12, "rmse": 0.471, "ewmae": 0.130}}


def _runs(cfg, best_rmse: float) -> list[dict]:
    runs = []
    for i, v in enumerate(cfg.variants):
        for s in cfg.seeds:
            rmse = best_rmse + 0.02 * i + 0.01 * s
            runs.append({"variant": v.name, "seed": s,
                         "metrics": {k: (0.8 - 0.01 * i if k.startswith("d") else rmse if k == "rmse" else 0.15)
                                     for k in KEYS}})
    return runs


def _report(tmp_path: Path, best_rmse: float):
    cfg = load_config(ROOT / "ablations" / "quick.toml")
    figs: list = []
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    real_close = plt.close
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(plt, "close", lambda fig=None: figs.append(fig))
        files, warnings = write_report(cfg, tmp_path, _runs(cfg, best_rmse), BASELINES, test_rec={"job_id": "x"},
                                       timing={})
    return cfg, files, warnings, figs[0], real_close


def test_every_model_losing_to_a_baseline_is_said(tmp_path: Path) -> None:
    cfg, files, warnings, fig, close = _report(tmp_path, best_rmse=0.525)
    close(fig)
    md = files["md"].read_text()
    assert "**WARNING: every trained model loses to a non-learned baseline on RMSE (prior-affine 0.471;" in md
    best = 0.525 + 0.01 * float(np.mean(cfg.seeds))  # the mean over seeds of the first row
    assert f"the best model, {cfg.variants[0].name}, has {best:.3f} m" in md
    assert any(w.startswith("WARNING: every trained model loses") for w in warnings)
    doc = json.loads(files["json"].read_text())
    assert [d["baseline"] for d in doc["loses_to_baselines"]] == ["prior-affine"]
    # raw points (scored only at their pixels) are no dense prediction: never counted
    assert losing_to_baselines({"a": {"rmse": {"mean": 0.65}}}, {"raw": {"rmse": 0.6}}) == []
    assert [d["baseline"] for d in losing_to_baselines({"a": {"rmse": {"mean": 0.7}}}, BASELINES)] == [
        "nearest", "linear", "prior-affine"]


def test_no_warning_when_a_model_beats_the_baselines(tmp_path: Path) -> None:
    _, files, warnings, fig, close = _report(tmp_path, best_rmse=0.40)
    close(fig)
    md = files["md"].read_text()
    assert "loses to a non-learned baseline" not in md and not any("loses" in w for w in warnings)
    cfg = load_config(ROOT / "ablations" / "quick.toml")
    best = 0.40 + 0.01 * np.mean(cfg.seeds)  # Standard, mean over its seeds
    assert (f"The best trained row (Standard, RMSE {best:.3f} m) beats every dense non-learned baseline; the best "
            f"of them, prior-affine (0.471 m), by {100 * (1 - best / 0.471):.1f} %.") in md


def test_results_png_draws_the_baselines(tmp_path: Path) -> None:
    _, files, _, fig, close = _report(tmp_path, best_rmse=0.525)
    try:
        metric_axes = fig.axes[:4]  # δ1, Rel, RMSE, EWMAE; the fifth is the paired Δ RMSE
        rmse_ax = metric_axes[2]
        lines = {ln.get_label(): ln.get_ydata()[0] for ln in rmse_ax.get_lines() if ln.get_linestyle() == "--"}
        assert lines == {"nearest": pytest.approx(0.690), "linear": pytest.approx(0.647),
                         "prior-affine": pytest.approx(0.471)}
        lo, hi = rmse_ax.get_ylim()
        assert lo <= 0.471 <= hi  # the lines are inside the view
        ewmae = [ln for ln in metric_axes[3].get_lines() if ln.get_linestyle() == "--"]
        assert len(ewmae) == 3 and np.isfinite([ln.get_ydata()[0] for ln in ewmae]).all()
        assert [t.get_text() for t in fig.legends[0].get_texts()] == ["nearest", "linear", "prior-affine"]
    finally:
        close(fig)
    assert files["png"].read_bytes()[:4] == b"\x89PNG"
