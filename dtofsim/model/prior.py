"""Where the MDE prior (inverse relative depth) of a batch comes from: `--prior none|shard|synthetic`.

- none: the no-prior model variant; the batch's `mde_inv`, if any, is ignored.
- shard: use the shard's stored `mde_inv` (written by `dtofsim shards` from a real or synthetic
  MDE); a batch without it is an error naming the key.
- synthetic: derive it from the item's GT depth, RGB and material masks with `dtofsim.mde`'s
  synthetic prior (docs/MDE.md §2; seeded per sample from the item's "index" when the dataset
  gives one, else its position in the batch), for shards written without a prior. MDE is frozen
  in the paper, so this only replaces its output.

Training items come through `Indexed`, which computes the synthetic prior of the untransformed
frame (cached: it is the same every epoch), then applies the augmentation (`dtofsim.model.augment`)
to everything at once, so RGB, prior, zones and GT stay consistent.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch

from ..data import item_at
from .augment import AUGMENT_STREAM

__all__ = ["PRIOR_MODES", "Indexed", "batch_prior", "item_view", "synthetic_prior"]

PRIOR_MODES = ("none", "shard", "synthetic")


def synthetic_prior(depth_m: np.ndarray, seed: int, sample_id: int, rgb: np.ndarray | None = None,
                    material: np.ndarray | None = None) -> np.ndarray:
    """(H, W) inverse relative depth from planar GT via `dtofsim.mde.load("synthetic")`.

    rgb (H, W, 3) and material (H, W), when given, drive its texture and mirror/glass terms
    (docs/MDE.md §2). Seeded per sample with SeedSequence([seed, sample_id]) so every epoch sees
    the same prior.
    """
    from dtofsim import mde
    from dtofsim.mde.synthetic import GroundTruthView

    rng = np.random.default_rng(np.random.SeedSequence([seed, sample_id]))
    view = GroundTruthView(np.asarray(depth_m, np.float64), rgb, material)
    inv, _ = _synthetic_model(mde).predict(view, rng=rng)
    out = np.asarray(inv, np.float32)
    if out.shape != depth_m.shape:
        raise ValueError(f"dtofsim.mde synthetic prior returned shape {out.shape}, expected {depth_m.shape}")
    return out


def item_view(item: dict[str, Any], b: int | None = None) -> tuple[np.ndarray, np.ndarray | None, np.ndarray | None]:
    """(depth (H, W), rgb (H, W, 3) float in [0, 1] or None, material (H, W) or None) of an item,
    or of batch element `b`: what the synthetic prior reads."""
    def get(key: str) -> Any:
        v = item.get(key)
        return None if v is None else (v if b is None else v[b])

    depth, rgb, mat = get("depth"), get("rgb"), get("material")
    return (depth[0].float().numpy(), None if rgb is None else rgb.float().permute(1, 2, 0).numpy(),
            None if mat is None else mat[0].numpy())


class Indexed(torch.utils.data.Dataset):
    """Wraps a dataset so every item carries its position as "index" (seeds the synthetic prior).

    With `prior_mode="synthetic"` the item also carries its synthetic prior ("synthetic_prior",
    computed with `seed`, and "synthetic_prior_seed"), so DataLoader workers compute it in
    parallel with the training step instead of the main process computing it per batch; the maps
    are cached per process up to `cache_mb` (the prior of a sample is the same every epoch).

    A key may be an index or an (index, epoch) pair (what `EpochSampler(with_epoch=True)` yields):
    then the item is the dataset's draw for that epoch (`dtofsim.data.item_at`: fresh zones per
    epoch when the dataset re-simulates) and, with `augment`, transformed by it with the
    generator SeedSequence([seed, epoch, index, AUGMENT_STREAM]).
    """

    def __init__(self, dataset: Any, prior_mode: str = "none", seed: int = 0, cache_mb: float = 512.0,
                 augment: Any = None):
        self.dataset = dataset
        self.prior_mode, self.seed = prior_mode, int(seed)
        self.augment = augment
        self.cache_bytes = int(cache_mb * 2**20)
        self._cache: dict[int, torch.Tensor] = {}
        self._cached = 0

    def __len__(self) -> int:
        return len(self.dataset)

    def __getitem__(self, key: int | tuple[int, int]) -> dict[str, Any]:
        if isinstance(key, tuple):
            i, epoch = int(key[0]), int(key[1])
            item = dict(item_at(self.dataset, i, epoch))
        else:
            i, epoch = int(key), None
            item = dict(self.dataset[i])
        item.setdefault("index", torch.tensor(i))
        if self.prior_mode == "synthetic":
            sid = int(item["index"])
            prior = self._cache.get(sid)
            if prior is None:
                depth, rgb, mat = item_view(item)
                prior = torch.from_numpy(synthetic_prior(depth, self.seed, sid, rgb, mat))[None]
                size = prior.numel() * prior.element_size()
                if self._cached + size <= self.cache_bytes:
                    self._cache[sid] = prior
                    self._cached += size
            item["synthetic_prior"] = prior
            item["synthetic_prior_seed"] = torch.tensor(self.seed)
        if self.augment is not None and epoch is not None:
            rng = np.random.default_rng(np.random.SeedSequence([self.seed, epoch, int(item["index"]), AUGMENT_STREAM]))
            item = self.augment(item, rng)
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
    n = batch["depth"].shape[0]
    ids = batch.get("index")
    ids = ids.tolist() if isinstance(ids, torch.Tensor) else list(range(n))
    maps = []
    for i in range(n):
        depth, rgb, mat = item_view(batch, i)
        maps.append(synthetic_prior(depth, seed, int(ids[i]), rgb, mat))
    return torch.from_numpy(np.stack(maps)[:, None])
