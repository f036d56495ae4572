"""Attach a monocular-depth prior to existing shards as the `mde_inv` dataset (N, H, W) float32."""

from __future__ import annotations

from pathlib import Path

import h5py
import numpy as np

from ..frame import Frame
from ..shards.update import check_before_rewrite, shard_paths, update_shard
from .base import MDEPrior

__all__ = ["add_prior_to_shards", "predict_shard"]


def _frame_ids(f: h5py.File, offset: int) -> np.ndarray:
    n = f["rgb"].shape[0]
    if "frame_index" in f:
        return np.asarray(f["frame_index"][:], np.int64)
    return np.arange(offset, offset + n, dtype=np.int64)


def predict_shard(f: h5py.File, prior: MDEPrior, seed: int, offset: int = 0) -> np.ndarray:
    """(N, H, W) float32 prior for every frame of an open shard.

    Each frame gets `default_rng(SeedSequence([seed, frame_index]))`, so the result does not
    depend on how frames are split into shards.
    """
    n, h, w = f["rgb"].shape[:3]
    out = np.empty((n, h, w), np.float32)
    ids = _frame_ids(f, offset)
    has_mat = "material" in f
    for i in range(n):  # one frame at a time: a prior is an image-level model
        frame = Frame(rgb=f["rgb"][i], depth=f["depth"][i], intrinsics=f["intrinsics"][i],
                      material=f["material"][i] if has_mat else None)
        rng = np.random.default_rng(np.random.SeedSequence([int(seed), int(ids[i])]))
        inv, _ = prior.predict(frame, rng=rng)
        if inv.shape != (h, w):
            raise ValueError(f"{prior!r} returned shape {inv.shape} for a {h}×{w} frame; shards store "
                             "mde_inv at full resolution (turn half_resolution off)")
        out[i] = inv
    return out


def add_prior_to_shards(directory: str | Path, prior: MDEPrior, seed: int = 0, command: str = "") -> list[Path]:
    """Compute `prior` for every frame and write `mde_inv` into each shard (temp copy + rename).

    The shard attribute `mde_prior` records the prior's repr and the seed. Returns the shards.
    """
    import hdf5plugin  # noqa: F401

    paths = shard_paths(directory)
    offset = 0
    for path in paths:
        check_before_rewrite(path)  # refuse a damaged shard before computing on it (issue 14)
        with h5py.File(path, "r") as f:
            inv = predict_shard(f, prior, seed, offset)
        offset += inv.shape[0]
        update_shard(path, {"mde_inv": inv}, attrs={"mde_prior": f"{prior!r} seed={int(seed)}"},
                     command=command)
    return paths
