"""Leave-one-capture-out validation of a fit (`dtofsim sensors fit CAPTURE... --cv`).

For each capture: fit the profile on all the others (`fit_profile`, conditions included), then
predict the one left out (`predicted_stats`: its frames replayed, each replay one sequence with
its own draw of the conditions) and compare bin by bin. This is the figure that says whether a
profile generalises to a capture it has not seen; the in-sample tables of a fit do not.

A bin of a capture is judged when it has at least `min_frames` real frames: its predicted
valid fraction must be within `valid_tol` of the real one and its predicted robust σ within a
factor `sigma_ratio` of the real one (issue 21: ±0.15, ×1.5, bins of ≥ 10 frames).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..profile import SensorProfile
from .fit import FitResult, fit_profile, predicted_stats
from .logs import LogError, ZoneLog, concat_logs
from .stats import BinStats, bin_edges

__all__ = ["CrossValidation", "HeldOut", "cross_validate", "judge"]


@dataclass
class HeldOut:
    """One capture left out: its real bins, the bins predicted by the fit on the others, and that fit."""

    name: str
    real: list[BinStats]
    pred: list[BinStats]
    fit: FitResult

    def as_dict(self) -> dict[str, Any]:
        return {"name": self.name, "fitted_on_others": self.fit.fitted, "conditions": self.fit.conditions,
                "bins": [{"real": r.as_dict(), "predicted": p.as_dict()} for r, p in zip(self.real, self.pred, strict=True)]}


def judge(real: BinStats, pred: BinStats, *, min_frames: int = 10, valid_tol: float = 0.15,
          sigma_ratio: float = 1.5) -> dict[str, Any] | None:
    """The verdict on one bin (None when it has fewer than `min_frames` real frames)."""
    if real.frames < min_frames:
        return None
    dv = pred.valid_fraction - real.valid_fraction
    ok_v = math.isfinite(dv) and abs(dv) <= valid_tol
    ratio = pred.sigma_m / real.sigma_m if math.isfinite(real.sigma_m) and real.sigma_m > 0 else float("nan")
    ok_s = (not math.isfinite(real.sigma_m)) or (math.isfinite(ratio) and 1 / sigma_ratio <= ratio <= sigma_ratio)
    return {"bin": [real.lo_m, real.hi_m], "frames": real.frames, "valid_real": real.valid_fraction,
            "valid_pred": pred.valid_fraction, "sigma_real_m": real.sigma_m, "sigma_pred_m": pred.sigma_m,
            "sigma_ratio": ratio, "valid_ok": ok_v, "sigma_ok": ok_s, "ok": ok_v and ok_s}


@dataclass
class CrossValidation:
    """All held-out captures and the verdicts on their bins."""

    held_out: list[HeldOut]
    criteria: dict[str, Any] = field(default_factory=dict)

    def verdicts(self) -> list[tuple[str, dict[str, Any]]]:
        """(capture, verdict) for every judged bin."""
        out = []
        for h in self.held_out:
            for r, p in zip(h.real, h.pred, strict=True):
                v = judge(r, p, **self.criteria)
                if v is not None:
                    out.append((h.name, v))
        return out

    def score(self) -> tuple[int, int]:
        """(bins within both tolerances, bins judged)."""
        v = self.verdicts()
        return sum(1 for _, x in v if x["ok"]), len(v)

    def as_dict(self) -> dict[str, Any]:
        ok, n = self.score()
        return {"criteria": self.criteria, "ok": ok, "judged": n,
                "verdicts": [{"capture": c, **v} for c, v in self.verdicts()],
                "held_out": [h.as_dict() for h in self.held_out]}


def cross_validate(log: ZoneLog, base: SensorProfile, *, repeats: int = 8, min_frames_judged: int = 10,
                   valid_tol: float = 0.15, sigma_ratio: float = 1.5, edges: np.ndarray | None = None,
                   **fit_kwargs: Any) -> CrossValidation:
    """Leave each capture of `log` out in turn: fit on the others, predict it (see the module
    docstring). `fit_kwargs` go to `fit_profile` (target_reflectance, min_frames, seed, …)."""
    parts = log.split()
    if len(parts) < 2:
        raise LogError(f"{log.source}: leave-one-capture-out needs at least 2 captures, got {len(parts)}")
    edges = bin_edges() if edges is None else np.asarray(edges, np.float64)
    reflectance = float(fit_kwargs.get("target_reflectance", 0.45))
    seed = int(fit_kwargs.get("seed", 0))
    kw = {k: fit_kwargs[k] for k in ("wrong_m", "wrong_rel") if k in fit_kwargs}
    held = []
    for i, part in enumerate(parts):
        others = concat_logs([p for j, p in enumerate(parts) if j != i])
        res = fit_profile(others, base, edges=edges, report_repeats=1, **fit_kwargs)
        real = predicted_real(part, edges, fit_kwargs)
        pred = predicted_stats(res.profile, part, edges, repeats=repeats, seed=seed + 7, target_reflectance=reflectance,
                               zone_gains=res.scene_gains, **kw)[0]
        held.append(HeldOut(part.capture_names[0], real, pred, res))
    return CrossValidation(held, {"min_frames": min_frames_judged, "valid_tol": valid_tol, "sigma_ratio": sigma_ratio})


def predicted_real(part: ZoneLog, edges: np.ndarray, fit_kwargs: dict[str, Any]) -> list[BinStats]:
    """A held-out capture's own bins, with the fit's thresholds."""
    from .stats import bin_stats

    kw = {k: fit_kwargs[k] for k in ("wrong_m", "wrong_rel") if k in fit_kwargs}
    return bin_stats(part, edges, min_frames=int(fit_kwargs.get("min_frames", 5)),
                     min_records=int(fit_kwargs.get("min_records", 20)), **kw)
