"""Monocular depth priors (MDE) for the anomaly detector and the completion model (DEPTHOR++).

`load(name, **kw)` builds one: "depth-anything-v2" (transformers, real weights) or "synthetic"
(a seeded stand-in built from ground truth). Every prior has
`predict(frame_or_rgb, rng=None) -> (inverse relative depth (H, W) float32, features or None)`.
"""

from __future__ import annotations

from .base import PRIORS, MDEPrior, available, load, register, relative_from_inverse, sample_at_uv
from .depth_anything import DepthAnythingV2
from .store import add_prior_to_shards, predict_shard
from .synthetic import SyntheticMDE

__all__ = [
    "PRIORS",
    "DepthAnythingV2",
    "MDEPrior",
    "SyntheticMDE",
    "add_prior_to_shards",
    "available",
    "load",
    "predict_shard",
    "register",
    "relative_from_inverse",
    "sample_at_uv",
]
