"""Evaluation of a trained model beside the classic baselines, in one table (docs/METRICS.md §5).

Rows (all scored with `dtofsim.metrics`, per image then averaged over images):
- model: the network on the sparse input as stored.
- model+detect (with `detect=True`): the same after removing the points that
  `dtofsim.detect.detect_anomalies` flags (`detect_method`, default `DEFAULT_METHOD` = "span",
  docs/DETECTOR.md §7; "depthor++" is the paper's §III-C), to reproduce the paper's with/without-detection
  comparison. The detector gets the point depths, the prior's relative
  depth 1/mde_inv at the same pixels (ordered like depth) and uv normalised by (W, H).
- raw: the sensor points themselves, scored at the sparse pixels only (EWMAE and MIPI need an
  image grid and are left out for this row).
- nearest: nearest-neighbour interpolation of the sparse points (scipy NearestNDInterpolator).
- linear: Delaunay-linear interpolation (scipy griddata), outside the convex hull filled by nearest.
- prior-affine: the paper's DAv2-SR baseline - the prior fitted to the dToF points by least squares
  scale and shift. The fit is done in inverse-depth space (s * mde_inv + t ~ 1 / d at the points),
  where an MDE's affine-invariant output lives, then inverted and clipped to [1e-3, 10] m.
The MIPI terms (rmae, rds, mipi) use the input sparse map; the RTSD term needs a static video
and is not part of per-frame evaluation (see dtofsim.metrics).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
import torch
from scipy.interpolate import LinearNDInterpolator, NearestNDInterpolator
from torch.utils.data import DataLoader, Dataset

from .. import metrics as M
from ..detect.method import DEFAULT_METHOD
from ..mde.base import relative_from_inverse
from .device import autocast, resolve_device
from .net import CompletionNet
from .prior import Indexed, batch_prior

__all__ = ["BASELINES", "detect_mask_sparse", "evaluate", "format_table", "interp_linear",
           "interp_nearest", "prior_affine"]


def _points(sparse: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    ys, xs = np.nonzero(np.isfinite(sparse) & (sparse > 0))
    return np.stack([ys, xs], 1).astype(np.float64), sparse[ys, xs].astype(np.float64)


def interp_nearest(sparse: np.ndarray) -> np.ndarray:
    """(H, W) nearest-neighbour fill of the sparse points; NaN map when there is no point."""
    pts, val = _points(sparse)
    h, w = sparse.shape
    if len(val) == 0:
        return np.full((h, w), np.nan)
    grid = np.stack(list(np.mgrid[0:h, 0:w]), -1).reshape(-1, 2)
    return NearestNDInterpolator(pts, val)(grid).reshape(h, w)


def interp_linear(sparse: np.ndarray) -> np.ndarray:
    """(H, W) linear interpolation inside the points' convex hull, nearest outside it."""
    pts, val = _points(sparse)
    h, w = sparse.shape
    if len(val) < 3:
        return interp_nearest(sparse)
    grid = np.stack(list(np.mgrid[0:h, 0:w]), -1).reshape(-1, 2)
    try:
        lin = LinearNDInterpolator(pts, val)(grid)
    except Exception:  # collinear points (QhullError): no triangulation
        return interp_nearest(sparse)
    near = NearestNDInterpolator(pts, val)(grid)
    return np.where(np.isfinite(lin), lin, near).reshape(h, w)


def prior_affine(sparse: np.ndarray, mde_inv: np.ndarray) -> np.ndarray:
    """DAv2-SR: least-squares s, t with s * mde_inv + t ~ 1 / d at the points -> depth (H, W)."""
    pts, d = _points(sparse)
    if len(d) < 2:
        return np.full(sparse.shape, np.nan)
    ys, xs = pts[:, 0].astype(int), pts[:, 1].astype(int)
    x = mde_inv[ys, xs].astype(np.float64)
    a = np.stack([x, np.ones_like(x)], 1)
    (s, t), *_ = np.linalg.lstsq(a, 1.0 / d, rcond=None)
    inv = s * mde_inv.astype(np.float64) + t
    return 1.0 / np.clip(inv, 1.0 / M.MAX_DEPTH_M, 1.0 / M.MIN_DEPTH_M)


def detect_mask_sparse(sparse: np.ndarray, mde_inv: np.ndarray,
                       method: str = DEFAULT_METHOD) -> tuple[np.ndarray, int]:
    """Sparse map with the detector's anomalies removed, and how many were removed."""
    from dtofsim.detect.method import detect_anomalies

    pts, d = _points(sparse)
    if len(d) < 3:
        return sparse, 0
    ys, xs = pts[:, 0].astype(int), pts[:, 1].astype(int)
    inv = mde_inv[ys, xs].astype(np.float64)
    rel = relative_from_inverse(inv)
    h, w = sparse.shape
    uv = np.stack([(xs + 0.5) / w, (ys + 0.5) / h], 1)
    flagged = detect_anomalies(d, rel, uv, method=method).mask
    out = sparse.copy()
    out[ys[flagged], xs[flagged]] = 0.0
    return out, int(flagged.sum())


BASELINES: dict[str, Callable[..., np.ndarray]] = {
    "nearest": lambda s, inv: interp_nearest(s),
    "linear": lambda s, inv: interp_linear(s),
    "prior-affine": prior_affine,
}


@torch.no_grad()
def evaluate(model: CompletionNet | None, dataset: Dataset, prior_mode: str = "shard", *, detect: bool = False,
             baselines: bool = True, seed: int = 0, batch_size: int = 2, max_items: int = 0,
             device: str | torch.device = "cpu",
             detect_method: str = DEFAULT_METHOD, precision: str = "auto",
             per_image: dict[str, list[dict[str, float]]] | None = None) -> dict[str, dict[str, float]]:
    """{row name: metrics} over the dataset (see the module docstring for the rows).

    per_image: if given, filled with {row name: [metrics of item 0, item 1, ...]} (the per-image
    values the averages are made of; paired comparisons such as `dtofsim ablate` need them).

    device: auto | cpu | cuda[:N]; precision: the model's autocast (dtofsim.model.device).
    """
    device = resolve_device(device)

    def run(rgb: torch.Tensor, sp: torch.Tensor, prior: torch.Tensor | None) -> np.ndarray:
        assert model is not None
        with autocast(device, precision):
            out = model(rgb.to(device), sp.to(device), prior)["depth"]
        return out[:, 0].float().cpu().numpy()
    indexed = Indexed(dataset)  # sized, unlike a bare torch Dataset
    n = len(indexed) if max_items <= 0 else min(max_items, len(indexed))
    loader = DataLoader(torch.utils.data.Subset(indexed, range(n)), batch_size=batch_size, shuffle=False)
    rows: dict[str, list[dict[str, float]]] = {}
    removed = 0
    if model is not None:
        model.eval()
    for batch in loader:
        gt = batch["depth"][:, 0].numpy().astype(np.float64)
        sparse_t = batch["sparse"].float()
        sparse = sparse_t[:, 0].numpy()
        prior = batch_prior(batch, prior_mode, seed) if prior_mode != "none" else None
        if prior is None and "mde_inv" in batch:
            prior_np = batch["mde_inv"][:, 0].numpy()
        else:
            prior_np = None if prior is None else prior[:, 0].numpy()
        if detect and prior_np is None:
            raise ValueError("detect=True: the anomaly detector needs the MDE prior; use prior_mode='shard' or "
                             "prior_mode='synthetic'")
        model_prior = prior.to(device) if (model is not None and model.cfg.use_prior and prior is not None) else None
        if model is not None and model.cfg.use_prior and model_prior is None:
            raise ValueError(f"evaluate: the checkpoint's model ({model.cfg.name}) uses a prior; pass prior_mode='shard' "
                             "or prior_mode='synthetic'")
        if model is not None:
            pred = run(batch["rgb"].float(), sparse_t, model_prior)
            rows.setdefault("model", []).extend(M.compute_image(pred[i], gt[i], sparse[i]) for i in range(len(gt)))
            if detect:
                cleaned = []
                for i in range(len(gt)):
                    s_i, k = detect_mask_sparse(sparse[i], prior_np[i], detect_method)
                    cleaned.append(s_i)
                    removed += k
                clean = torch.from_numpy(np.stack(cleaned)[:, None]).float()
                pred = run(batch["rgb"].float(), clean, model_prior)
                rows.setdefault("model+detect", []).extend(
                    M.compute_image(pred[i], gt[i], sparse[i]) for i in range(len(gt)))
        if baselines:
            for i in range(len(gt)):
                pts = sparse[i] > 0
                raw = M.compute_image(sparse[i], np.where(pts, gt[i], 0.0), sparse[i])
                raw["ewmae"] = raw["mipi"] = float("nan")  # no image grid at isolated points
                rows.setdefault("raw", []).append(raw)
                for name, fn in BASELINES.items():
                    if name == "prior-affine" and prior_np is None:
                        continue
                    p = fn(sparse[i], None if prior_np is None else prior_np[i])
                    rows.setdefault(name, []).append(M.compute_image(p, gt[i], sparse[i]))
    out = {name: M.average(r) for name, r in rows.items()}
    if per_image is not None:
        per_image.update(rows)
    if detect and "model+detect" in out:
        out["model+detect"]["points_removed"] = float(removed)
    return out


COLUMNS = (("d1", "δ1"), ("d2", "δ2"), ("d3", "δ3"), ("rel", "Rel"), ("rmse", "RMSE"), ("log10", "log10"),
           ("silog", "SILog"), ("ewmae", "EWMAE"), ("mipi", "MIPI"))


def format_table(results: dict[str, dict[str, Any]]) -> str:
    """Plain-text table, one row per method, NaN shown as '-'."""
    name_w = max([len("method"), *map(len, results)])
    head = "method".ljust(name_w) + "".join(f"{label:>9}" for _, label in COLUMNS)
    lines = [head, "-" * len(head)]
    for name, m in results.items():
        cells = []
        for key, _ in COLUMNS:
            v = m.get(key, float("nan"))
            cells.append(f"{v:9.4f}" if np.isfinite(v) else f"{'-':>9}")
        lines.append(name.ljust(name_w) + "".join(cells))
    return "\n".join(lines)
