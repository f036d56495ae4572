"""Parameter-free detection of wrong dToF points (DEPTHOR++ §III-C), exact and scalable.

For N points x_i = (d_i sensor depth, r_i MDE relative depth, p_i normalised image coordinates):

    G_i = tanh(|G_abs_i − G_rel_i| / δ),   G_abs_i = (1/N) Σ_j sgn(d_i − d_j)   (G_rel with r)
    S_i = (1/N) Σ_j exp(−α‖p_i − p_j‖) · |v_abs_ij − v_rel_ij|,  v_ij = |d_i − d_j|/(d_i + d_j + ε)
    A_i = S_i + G_i;  γ = Spearman(d, r);  w = sigmoid(k(γ − u))
    t = +∞ if γ > 0.95;  w·t_stat + (1 − w)·t_otsu if 0.85 < γ ≤ 0.95;  t_otsu if γ ≤ 0.85
    anomaly ⇔ A_i > t,   t_stat = ⌊p·N⌋-th largest A,  t_otsu = Otsu(A).

The paper builds N×N matrices; here G is exact by sorting (O(N log N)) and S is exact in
cache-sized tiles with O(N) memory (`dtofsim.detect.terms`), on numpy or torch.

Conventions chosen where the paper is silent (documented, tested):
- Otsu is exact and bin-free: every split between consecutive distinct scores is tried and the
  one maximising the between-class variance wins (first on ties); t_otsu is the largest score of
  the lower class. Constant scores have no split: t_otsu = that score, so nothing exceeds it.
  (Histogram Otsu with 256 bins, as in skimage, differs by at most one bin width.)
- ⌊p·N⌋ = 0 (N < 1/p): t_stat = max(A) (the 1st largest), so the statistical threshold alone
  flags nothing.
- γ is NaN when d or r is constant (no ranking); the gate then has no evidence that the data
  are clean and uses t_otsu.
- r must be positive and ordered like depth (pass 1/inverse-depth, not −inverse-depth: v_rel
  divides by r_i + r_j).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import numpy as np

from .base import DETECTORS, DetectionResult, average_ranks, spearman_from_ranks, spearman_rank
from .terms import global_rank_term_from_ranks, region_term

__all__ = [
    "DEFAULT_METHOD",
    "DetectionResult",
    "detect_anomalies",
    "gated_threshold",
    "otsu_threshold",
    "spearman_rank",
    "topk_threshold",
]


def otsu_threshold(scores: np.ndarray) -> float:
    """Exact Otsu threshold over the distinct values of `scores` (no histogram bins).

    Returns t such that {A > t} is Otsu's upper class; for constant input returns that value.
    One compiled pass over the sorted scores (`dtofsim.detect.ranks.otsu_sorted`); its numpy
    form (np.unique and cumulative sums) is written out in tests/test_detect.py, and the two give
    the same threshold bit for bit.
    """
    from .ranks import otsu_sorted

    a = np.asarray(scores, np.float64).ravel()
    if a.size == 0:
        raise ValueError("otsu_threshold: scores is empty")
    if not np.isfinite(a).all():
        raise ValueError("otsu_threshold: scores contain NaN or infinite values")
    # Work on centred values so the class means do not lose digits to a large offset.
    return otsu_sorted(np.sort(a), float(np.mean(a)))


def topk_threshold(scores: np.ndarray, p: float) -> float:
    """t_stat: the ⌊p·N⌋-th largest score; the largest when ⌊p·N⌋ = 0 (documented convention)."""
    a = np.asarray(scores, np.float64).ravel()
    k = max(1, min(a.size, math.floor(p * a.size)))
    return float(np.partition(a, a.size - k)[a.size - k])


def gated_threshold(
    gamma: float, t_otsu: float, t_stat: float, *, k: float = 40.0, u: float = 0.9,
    gate_low: float = 0.85, gate_high: float = 0.95,
) -> tuple[float, float]:
    """(t, w) of the Spearman gate: +inf above gate_high, blend in (gate_low, gate_high], Otsu below."""
    if math.isnan(gamma):
        return t_otsu, math.nan
    w = 1.0 / (1.0 + math.exp(-k * (gamma - u)))
    if gamma > gate_high:
        return math.inf, w
    if gamma > gate_low:
        return w * t_stat + (1.0 - w) * t_otsu, w
    return t_otsu, w


DEFAULT_METHOD = "span"
"""The method `dtofsim detect`, `eval --detect` and the model pipeline use unless told otherwise
(chosen on `bench/detect_quality.py`'s tuning rooms; docs/DETECTOR.md §7)."""


def _check(name: str, a: np.ndarray, n: int | None, positive: bool, hint: str = "") -> np.ndarray:
    a = np.asarray(a, np.float64)
    if a.ndim != 1:
        raise ValueError(f"detect_anomalies: {name} must be 1-D (N,), got shape {a.shape}")
    if n is not None and a.shape[0] != n:
        raise ValueError(f"detect_anomalies: {name} has {a.shape[0]} values, depth has {n}")
    bad = ~np.isfinite(a)
    if bad.any():
        raise ValueError(f"detect_anomalies: {name} has {int(bad.sum())} NaN/infinite values "
                         f"(first at index {int(np.flatnonzero(bad)[0])}); drop invalid points first")
    if positive and (a <= 0).any():
        i = int(np.flatnonzero(a <= 0)[0])
        raise ValueError(f"detect_anomalies: {name} must be > 0, got {a[i]:.6g} at index {i}{hint}")
    return a


def detect_anomalies(
    depth: np.ndarray,
    rel_depth: np.ndarray,
    uv: np.ndarray,
    *,
    delta: float = 0.5,
    alpha: float = 15.0,
    eps: float = 1e-6,
    p: float = 0.04,
    k: float = 40.0,
    u: float = 0.9,
    gate_low: float = 0.85,
    gate_high: float = 0.95,
    tol: float = 0.0,
    backend: str = "auto",
    device: str | None = None,
    dtype: str = "float64",
    threads: int = 1,
    method: str = "depthor++",
    sigma: np.ndarray | None = None,
) -> DetectionResult:
    """Score N dToF points against an MDE prior and flag the inconsistent ones (DEPTHOR++ §III-C).

    `method="depthor++"` (this function's default, unchanged) is the paper's detector;
    `method="robust"` is `dtofsim.detect.robust` (docs/DETECTOR.md §6); `method="span"` is
    `dtofsim.detect.span` (§7), the default of `dtofsim detect`, `eval --detect` and the model
    pipeline (`DEFAULT_METHOD`).

    Args:
        depth: (N,) sensor depths, > 0 (metres; any positive unit works).
        rel_depth: (N,) MDE relative depths ordered like depth and > 0 (e.g. 1 / inverse depth).
        uv: (N, 2) image coordinates normalised to [0, 1] (x / W, y / H).
        delta, alpha, eps, p, k, u, gate_low, gate_high: the paper's hyperparameters.
        tol: 0 = exact region term; > 0 drops pairs with w < tol (each S_i changes by < tol).
        backend, device, dtype, threads: see `dtofsim.detect.terms.region_term`.
            The paper's hyperparameters and these apply to "depthor++" only.
        method: a registered detector method: "depthor++", "robust" or "span" (`METHODS`,
            `dtofsim.detect.base.DETECTORS`).
        sigma: (N,) per-point range σ in the unit of depth, ≥ 0 (e.g. `Measurement.sigma`);
            used by "robust" and "span" (widens each point's scale), checked and ignored by
            "depthor++".

    Raises:
        ValueError: N < 3, mismatched lengths, NaN/inf, non-positive depths, unknown method,
            negative sigma.
    """
    if method not in DETECTORS:
        names = ", ".join(map(repr, DETECTORS.names()))
        raise ValueError(f"detect_anomalies: method must be one of {names}, got {method!r}")
    d = _check("depth", depth, None, True)
    n = d.shape[0]
    if n < 3:
        raise ValueError(f"detect_anomalies: need at least 3 points, got N = {n}")
    r = _check("rel_depth", rel_depth, n, True,
               " (pass 1/inverse_depth, ordered like depth; -inverse_depth breaks v_rel)")
    q = np.asarray(uv, np.float64)
    if q.shape != (n, 2):
        raise ValueError(f"detect_anomalies: uv must have shape ({n}, 2), got {q.shape}")
    if not np.isfinite(q).all():
        raise ValueError("detect_anomalies: uv has NaN/infinite values")
    sig = None
    if sigma is not None:
        sig = _check("sigma", sigma, n, False)
        if (sig < 0).any():
            i = int(np.flatnonzero(sig < 0)[0])
            raise ValueError(f"detect_anomalies: sigma must be >= 0, got {sig[i]:.6g} at index {i}")
    params = dict(delta=delta, alpha=alpha, eps=eps, p=p, k=k, u=u, gate_low=gate_low,
                  gate_high=gate_high, tol=tol, backend=backend, device=device, dtype=dtype, threads=threads)
    return DETECTORS[method](d, r, q, sig, params)


def detect_depthor(d: np.ndarray, r: np.ndarray, q: np.ndarray, sigma: np.ndarray | None,
                   params: Mapping[str, Any]) -> DetectionResult:
    """The paper's detector (§III-C, the module docstring) on validated inputs; `sigma` is unused
    (registered as "depthor++" in `dtofsim.detect.base.DETECTORS`)."""
    rank_d, rank_r = average_ranks(d), average_ranks(r)  # once, for the global term and γ
    g = np.tanh(np.abs(global_rank_term_from_ranks(rank_d) - global_rank_term_from_ranks(rank_r)) / params["delta"])
    s = region_term(d, r, q, alpha=params["alpha"], eps=params["eps"], tol=params["tol"], backend=params["backend"],
                    device=params["device"], dtype=params["dtype"], threads=params["threads"])
    a = s + g
    t_otsu = otsu_threshold(a)
    t_stat = topk_threshold(a, params["p"])
    gamma = spearman_from_ranks(rank_d, rank_r)
    t, w = gated_threshold(gamma, t_otsu, t_stat, k=params["k"], u=params["u"], gate_low=params["gate_low"],
                           gate_high=params["gate_high"])
    used = {key: params[key] for key in ("delta", "alpha", "eps", "p", "k", "u", "gate_low", "gate_high", "tol",
                                         "backend", "dtype")}
    return DetectionResult(mask=a > t, score=a, global_term=g, region_term=s, spearman=gamma,
                           threshold=t, t_otsu=t_otsu, t_stat=t_stat, gate_weight=w, params=used)


def __getattr__(name: str) -> Any:
    if name == "METHODS":  # the registered method names, in registration order
        return DETECTORS.names()
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
