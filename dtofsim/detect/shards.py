"""Run the anomaly detector on every frame of a shard directory and score it against labels.

Per frame: points = valid zones with a finite positive depth; d = zone_depth, r = the prior's
inverse depth bilinearly sampled at zone_uv and turned into relative depth ordered like depth
(`dtofsim.mde.relative_from_inverse`), p = zone_uv / (W, H). Frames with fewer than 3 points
flag nothing. Ground truth: wrong = zone_valid & zone_label != 0 (`dtofsim.labels`). Masks are
stored as `zone_anomaly` (N, R, C) bool in each shard. `method` defaults to `DEFAULT_METHOD`
("span", docs/DETECTOR.md §7); it and "robust" (§6) also get each zone's `zone_sigma`;
"depthor++" is the paper's §III-C.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from ..labels import wrong_value_mask
from ..mde.base import MDEPrior, relative_from_inverse, sample_at_uv
from ..shards.lock import directory_lock, refuse_if_locked
from ..shards.update import check_before_rewrite, shard_paths, update_shard
from .method import DEFAULT_METHOD, detect_anomalies

__all__ = ["Counts", "detect_frame", "detect_directory"]


@dataclass
class Counts:
    """Confusion counts over points; precision / recall / F1 / false-positive rate from them."""

    tp: int = 0
    fp: int = 0
    fn: int = 0
    tn: int = 0
    per_shard: dict[str, Any] = field(default_factory=dict, repr=False)

    def add(self, pred: np.ndarray, truth: np.ndarray, considered: np.ndarray) -> None:
        p, t = pred[considered], truth[considered]
        self.tp += int((p & t).sum())
        self.fp += int((p & ~t).sum())
        self.fn += int((~p & t).sum())
        self.tn += int((~p & ~t).sum())

    @property
    def precision(self) -> float:
        return self.tp / (self.tp + self.fp) if self.tp + self.fp else float("nan")

    @property
    def recall(self) -> float:
        return self.tp / (self.tp + self.fn) if self.tp + self.fn else float("nan")

    @property
    def f1(self) -> float:
        d = 2 * self.tp + self.fp + self.fn
        return 2 * self.tp / d if d else float("nan")

    @property
    def fpr(self) -> float:
        return self.fp / (self.fp + self.tn) if self.fp + self.tn else float("nan")


def detect_frame(zone_depth: np.ndarray, zone_valid: np.ndarray, zone_uv: np.ndarray,
                 inv: np.ndarray, *, method: str = DEFAULT_METHOD,
                 zone_sigma: np.ndarray | None = None, **kw: Any) -> np.ndarray:
    """(R, C) bool anomaly mask of one frame given the prior's (H, W) inverse depth.

    zone_sigma: (R, C) range σ in metres (NaN or missing: 0); passed to the detector as `sigma`.
    """
    h, w = inv.shape
    d = np.asarray(zone_depth, np.float64)
    inv_at = sample_at_uv(inv, zone_uv)
    pts = np.asarray(zone_valid, bool) & np.isfinite(d) & (d > 0) & np.isfinite(inv_at)
    mask = np.zeros(d.shape, bool)
    if pts.sum() < 3:
        return mask
    r = relative_from_inverse(inv_at[pts])
    uv = np.asarray(zone_uv, np.float64)[pts] / np.array([w, h], np.float64)
    sigma = None
    if zone_sigma is not None:
        sig = np.asarray(zone_sigma, np.float64)[pts]
        sigma = np.where(np.isfinite(sig) & (sig > 0), sig, 0.0)
    mask[pts] = detect_anomalies(d[pts], r, uv, method=method, sigma=sigma, **kw).mask
    return mask


def detect_directory(directory: str | Path, prior: MDEPrior | None = None, seed: int = 0, *,
                     write: bool = True, store_prior: bool = False, command: str = "",
                     method: str = DEFAULT_METHOD, **detect_kw: Any) -> Counts:
    """Detect on every frame of every shard; `prior=None` uses the stored `mde_inv`.

    Holds the directory's lock for the whole run when writing (a second `detect`, or a
    `generate` still filling the folder, is refused with DirectoryLocked instead of slipping in
    between shards); with `write=False` it takes no lock but still refuses a folder a live process
    is writing."""
    if not write:
        refuse_if_locked(directory)
        return _detect_shards(directory, prior, seed, write=write, store_prior=store_prior, command=command,
                              method=method, **detect_kw)
    with directory_lock(directory, command):
        return _detect_shards(directory, prior, seed, write=write, store_prior=store_prior, command=command,
                              method=method, **detect_kw)


def _detect_shards(directory: str | Path, prior: MDEPrior | None = None, seed: int = 0, *,
                   write: bool = True, store_prior: bool = False, command: str = "",
                   method: str = DEFAULT_METHOD, **detect_kw: Any) -> Counts:
    """`detect_directory`'s work, inside its lock."""
    import hdf5plugin  # noqa: F401

    from ..mde.store import predict_shard

    total = Counts()
    offset = 0
    for path in shard_paths(directory):
        if write:  # refuse a damaged shard before computing on it (update_shard checks again)
            check_before_rewrite(path)
        with h5py.File(path, "r") as f:
            if prior is None:
                if "mde_inv" not in f:
                    raise ValueError(f"{path}: no 'mde_inv' dataset; pass `prior`, an MDE prior to compute one "
                                     "(e.g. synthetic)")
                inv = f["mde_inv"][:]
            else:
                inv = predict_shard(f, prior, seed, offset)
            zd, zv, zl, zuv = (f[k][:] for k in ("zone_depth", "zone_valid", "zone_label", "zone_uv"))
            zs = f["zone_sigma"][:] if "zone_sigma" in f else None
        offset += zd.shape[0]
        masks = np.stack([detect_frame(zd[i], zv[i], zuv[i], inv[i], method=method,
                                       zone_sigma=None if zs is None else zs[i], **detect_kw)
                          for i in range(zd.shape[0])])
        truth = wrong_value_mask(zv, zl)
        considered = zv.astype(bool) & np.isfinite(zd)
        shard = Counts()
        shard.add(masks, truth, considered)
        total.add(masks, truth, considered)
        total.per_shard[path.name] = shard
        if write:
            data: dict[str, np.ndarray] = {"zone_anomaly": masks}
            if method == "depthor++":
                attrs = {"detector": f"DEPTHOR++ §III-C {detect_kw or 'defaults'}"}
            else:
                used = "used" if zs is not None else "absent"
                section = {"robust": "§6", "span": "§7"}.get(method, "")
                attrs = {"detector": f"{method} (docs/DETECTOR.md {section}), zone_sigma {used}"}
            if prior is not None and store_prior:
                data["mde_inv"] = inv
                attrs["mde_prior"] = f"{prior!r} seed={int(seed)}"
            update_shard(path, data, attrs=attrs, command=command)
    return total
