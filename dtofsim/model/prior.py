"""Where the MDE prior (inverse relative depth) of a batch comes from: `--prior none|shard|synthetic`.

- none: the no-prior model variant; the batch's `mde_inv`, if any, is ignored.
- shard: use the shard's stored `mde_inv` (written by `dtofsim shards` from a real or synthetic
  MDE); a batch without it is an error naming the key.
- synthetic: derive it from the GT depth with `dtofsim.mde`'s synthetic prior (seeded per sample
  from the item's "index" when the dataset gives one, else its position in the batch), for shards
  written without a prior. MDE is frozen in the paper, so this only replaces its output.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch

__all__ = ["PRIOR_MODES", "Indexed", "batch_prior", "synthetic_prior"]

PRIOR_MODES = ("none", "shard", "synthetic")


def synthetic_prior(depth_m: np.ndarray, seed: int, sample_id: int) -> np.ndarray:
    """(H, W) inverse relative depth from planar GT via `dtofsim.mde.load("synthetic")`.

    Seeded per sample with SeedSequence([seed, sample_id]) so every epoch sees the same prior.
    """
    from dtofsim import mde

    rng = np.random.default_rng(np.random.SeedSequence([seed, sample_id]))
    inv, _ = _synthetic_model(mde).predict(np.asarray(depth_m, np.float64), rng=rng)
    out = np.asarray(inv, np.float32)
    if out.shape != depth_m.shape:
        raise ValueError(f"dtofsim.mde synthetic prior returned shape {out.shape}, expected {depth_m.shape}")
    return out


class Indexed(torch.utils.data.Dataset):
    """Wraps a dataset so every item carries its position as "index" (seeds the synthetic prior).

    With `prior_mode="synthetic"` the item also carries its synthetic prior ("synthetic_prior",
    computed with `seed`, and "synthetic_prior_seed"), so DataLoader workers compute it in
    parallel with the training step instead of the main process computing it per batch; the maps
    are cached per process up to `cache_mb` (the prior of a sample is the same every epoch).
    """

    def __init__(self, dataset: Any, prior_mode: str = "none", seed: int = 0, cache_mb: float = 512.0):
        self.dataset = dataset
        self.prior_mode, self.seed = prior_mode, int(seed)
        self.cache_bytes = int(cache_mb * 2**20)
        self._cache: dict[int, torch.Tensor] = {}
        self._cached = 0

    def __len__(self) -> int:
        return len(self.dataset)

    def __getitem__(self, i: int) -> dict[str, Any]:
        item = dict(self.dataset[i])
        item.setdefault("index", torch.tensor(i))
        if self.prior_mode == "synthetic":
            sid = int(item["index"])
            prior = self._cache.get(sid)
            if prior is None:
                prior = torch.from_numpy(synthetic_prior(item["depth"][0].float().numpy(), self.seed, sid))[None]
                size = prior.numel() * prior.element_size()
                if self._cached + size <= self.cache_bytes:
                    self._cache[sid] = prior
                    self._cached += size
            item["synthetic_prior"] = prior
            item["synthetic_prior_seed"] = torch.tensor(self.seed)
        return item


_SYNTHETIC: list[Any] = []


def _synthetic_model(mde: Any) -> Any:
    if not _SYNTHETIC:
        _SYNTHETIC.append(mde.load("synthetic"))
    return _SYNTHETIC[0]


def batch_prior(batch: dict[str, Any], mode: str, seed: int = 0) -> torch.Tensor | None:
    """(B,1,H,W) float32 prior for the batch under `mode`, or None for mode "none"."""
    if mode not in PRIOR_MODES:
        raise ValueError(f"prior mode {mode!r}: choose one of {PRIOR_MODES}")
    if mode == "none":
        return None
    if mode == "shard":
        if "mde_inv" not in batch:
            raise KeyError(
                "prior mode 'shard': the batch has no 'mde_inv' (the shards were written without an MDE "
                "prior); use the prior mode 'synthetic' or 'none'"
            )
        return batch["mde_inv"].float()
    pre = batch.get("synthetic_prior")
    if pre is not None and bool((batch["synthetic_prior_seed"] == seed).all()):
        return pre.float()  # computed by Indexed with the same function, seed and sample ids
    depth = batch["depth"].float()
    ids = batch.get("index")
    ids = ids.tolist() if isinstance(ids, torch.Tensor) else list(range(depth.shape[0]))
    maps = [synthetic_prior(depth[i, 0].numpy(), seed, int(ids[i])) for i in range(depth.shape[0])]
    return torch.from_numpy(np.stack(maps)[:, None])
