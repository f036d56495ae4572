"""The monocular-depth-prior contract, its registry, and sampling the prior at dToF points.

A prior predicts *inverse* relative depth (larger = nearer), as Depth Anything V2 does
(DEPTHOR++ §III-C/D uses its output D_inv and its features F_mde). One model per file of this
package, registered by name in `PRIORS`; `dtofsim.mde.load(name, **kw)` builds one.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, TypeVar

import numpy as np

from ..registry import Registry

__all__ = ["PRIORS", "MDEPrior", "available", "load", "register", "relative_from_inverse", "sample_at_uv"]

PRIORS: Registry[Callable[..., MDEPrior]] = Registry("MDE prior", package="dtofsim.mde")
"""Prior name → class; the package's modules (which register them) load on first lookup."""
_PriorClass = TypeVar("_PriorClass", bound="type[MDEPrior]")


class MDEPrior:
    """Base class: `predict(frame_or_rgb, rng=None) -> (inv_depth (H, W) float32, features or None)`."""

    name = "base"

    def predict(self, frame_or_rgb: Any, rng: np.random.Generator | None = None):
        raise NotImplementedError

    def __repr__(self) -> str:
        args = ", ".join(f"{k}={v!r}" for k, v in self.config().items())
        return f"{type(self).__name__}({args})"

    def config(self) -> dict[str, Any]:
        """Constructor arguments: the whole configuration (stored as shard provenance)."""
        return {}


def register(name: str) -> Callable[[_PriorClass], _PriorClass]:
    """Class decorator adding a prior to the registry under `name`."""

    def deco(cls: _PriorClass) -> _PriorClass:
        cls.name = name
        PRIORS.add(name, cls)
        return cls

    return deco


def available() -> list[str]:
    """The registered priors' names, sorted."""
    return sorted(PRIORS.names())


def load(name: str, **kwargs: Any) -> MDEPrior:
    """Build the prior registered as `name` (e.g. "synthetic", "depth-anything-v2")."""
    if name not in PRIORS:
        raise ValueError(f"unknown MDE prior {name!r}; available: {', '.join(available())}")
    return PRIORS[name](**kwargs)


def sample_at_uv(image: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """Bilinear samples of an (H, W) map at pixel coordinates uv (..., 2) = (x, y).

    Pixel centres are at integer coordinates, as in `Measurement.uv`; coordinates are clamped to
    the image. NaN where uv is NaN.
    """
    img = np.asarray(image, np.float64)
    h, w = img.shape
    xy = np.asarray(uv, np.float64)
    x = np.clip(xy[..., 0], 0, w - 1)
    y = np.clip(xy[..., 1], 0, h - 1)
    nan = ~(np.isfinite(x) & np.isfinite(y))
    x = np.where(nan, 0, x)
    y = np.where(nan, 0, y)
    x0 = np.minimum(np.floor(x).astype(np.int64), w - 2 if w > 1 else 0)
    y0 = np.minimum(np.floor(y).astype(np.int64), h - 2 if h > 1 else 0)
    x1 = np.minimum(x0 + 1, w - 1)
    y1 = np.minimum(y0 + 1, h - 1)
    fx, fy = x - x0, y - y0
    top = img[y0, x0] * (1 - fx) + img[y0, x1] * fx
    bot = img[y1, x0] * (1 - fx) + img[y1, x1] * fx
    out = top * (1 - fy) + bot * fy
    out[nan] = np.nan
    return out


def relative_from_inverse(inv: np.ndarray, floor: float = 1e-3) -> np.ndarray:
    """Relative depth ordered like depth and > 0 from an MDE's inverse depth: 1 / max(inv, floor·max).

    The one conversion of a prior for the detector (`dtofsim detect`, `eval --detect`). The
    detector's v_rel = |r_i − r_j| / (r_i + r_j + ε) needs positive r, so −inv will not do; the
    floor keeps far pixels (inverse depth ≈ 0 for DA-V2) finite. Why 1e-3 of the maximum: it caps
    the relative depth at 1000× the nearest point's, more than any dToF frame spans (the shipped
    profiles report 2 cm to at most 9 m: 450×), so it never merges two points the sensor can both
    report, while an MDE's near-zero far values cannot dominate v_rel; and it is the floor the
    completion network puts on the same prior (`dtofsim.model.net.prior_channels`). (The model's
    evaluation used 1e-6 of the maximum until this was made the one conversion; on 100 synthetic
    frames with the synthetic prior the smallest min/max inverse depth at the points was 0.0996,
    so neither floor ever applied there and no figure moved.)
    """
    a = np.asarray(inv, np.float64)
    top = np.nanmax(a) if np.isfinite(a).any() else 1.0
    lo = floor * top if top > 0 else floor
    return 1.0 / np.maximum(a, lo)
