"""Training augmentation that keeps RGB, prior, zones, GT and the sensor geometry consistent.

`Augment(item, rng)` transforms one training item (the `dtofsim.data.ShardDataset` keys plus the
synthetic prior of `dtofsim.model.prior.Indexed`) with three standard augmentations:

- horizontal flip (probability `flip`): every pixel map (rgb, depth, mde_inv, synthetic_prior,
  material) is mirrored left-right; the zone grid is mirrored too (its columns reversed, so column
  0 stays the leftmost zone in the image) and every zone's pixel position moves to x' = W − 1 − x
  (pixel centres at integer coordinates); the principal point moves the same way,
  cx' = W − 1 − cx. Depth values do not change: a mirror keeps distances, so the flipped item is
  exactly what a mirrored rig (its dToF sensor on the other side of the camera, hence mirrored
  parallax) measures in the mirrored room;
- crop and zoom (probability `crop`): a box of U(`crop_min`, 1) × the image size (aspect kept) at a
  random place is resized back to H × W (a longer focal length): bilinear for rgb and the prior,
  centre-consistent nearest (`nearest-exact`) for depth and material; zone positions and K follow
  the same pixel map, u' = (u − x0 + 0.5) · W / w − 0.5, f' = f · W / w; zones that leave the
  image are no longer valid and are labelled outside the field of view;
- colour jitter (always): brightness, contrast and saturation each × U(1 − `jitter`, 1 + `jitter`),
  RGB clipped to [0, 1]. The prior was computed from the unjittered image (a camera's exposure does
  not change what the MDE sees much), so only the network's RGB input changes.

The sparse map is rebuilt from the transformed zones with `dtofsim.measurement.sparse_map`, so it is
exactly the splat of the zones the item carries. Every random number is drawn whether or not it
is used, so the draws of one item do not depend on which augmentations are on.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F

from ..labels import OUTSIDE_FOV
from ..measurement import sparse_map

__all__ = ["AUGMENT_STREAM", "Augment"]

AUGMENT_STREAM = 3
"""Last entry of the augmentation's seed: SeedSequence([seed, epoch, sample_id, AUGMENT_STREAM])."""

_LINEAR = ("rgb", "mde_inv", "synthetic_prior")
_NEAREST = ("depth", "material")


@dataclass(frozen=True)
class Augment:
    """Augmentation settings (see the module docstring); call it as `augment(item, rng)`."""

    flip: float = 0.5
    crop: float = 0.5
    crop_min: float = 0.75
    jitter: float = 0.2

    def __post_init__(self) -> None:
        for name in ("flip", "crop"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ValueError(f"Augment.{name}: a probability in [0, 1], got {getattr(self, name)}")
        if not 0.0 < self.crop_min <= 1.0:
            raise ValueError(f"Augment.crop_min: in (0, 1], got {self.crop_min}")
        if not 0.0 <= self.jitter < 1.0:
            raise ValueError(f"Augment.jitter: in [0, 1), got {self.jitter}")

    def to_dict(self) -> dict[str, float]:
        return asdict(self)

    def __call__(self, item: dict[str, Any], rng: np.random.Generator) -> dict[str, Any]:
        u = rng.uniform(0.0, 1.0, 4)  # flip?, crop?, box x, box y
        scale = float(rng.uniform(self.crop_min, 1.0))
        jit = rng.uniform(1.0 - self.jitter, 1.0 + self.jitter, 3)
        out = dict(item)
        h, w = out["rgb"].shape[-2:]
        geometric = False
        if u[0] < self.flip:
            flip_item(out, w)
            geometric = True
        if u[1] < self.crop and scale < 1.0:
            ch, cw = max(2, round(h * scale)), max(2, round(w * scale))
            y0, x0 = int(u[3] * (h - ch + 1)) if ch < h else 0, int(u[2] * (w - cw + 1)) if cw < w else 0
            crop_item(out, x0, y0, cw, ch)
            geometric = True
        if self.jitter > 0:
            out["rgb"] = jitter_rgb(out["rgb"], *(float(j) for j in jit))
        if geometric and "zone_depth" in out:
            out["sparse"] = torch.from_numpy(sparse_map(out["zone_depth"].numpy(), out["zone_valid"].numpy(),
                                                        out["zone_uv"].numpy(), (h, w)))[None]
        return out


def flip_item(item: dict[str, Any], w: int) -> None:
    """Mirror an item left-right in place (pixel maps, zone grid and positions, K)."""
    for key in (*_LINEAR, *_NEAREST, "sparse"):
        if key in item:
            item[key] = torch.flip(item[key], dims=[-1])
    for key in ("zone_depth", "zone_valid", "zone_label", "zone_uv"):
        if key in item:
            item[key] = torch.flip(item[key], dims=[1])
    if "zone_uv" in item:
        uv = item["zone_uv"].clone()
        uv[..., 0] = (w - 1) - uv[..., 0]
        item["zone_uv"] = uv
    if "intrinsics" in item:
        k = item["intrinsics"].clone()
        k[0, 2] = (w - 1) - k[0, 2]
        item["intrinsics"] = k


def crop_item(item: dict[str, Any], x0: int, y0: int, cw: int, ch: int) -> None:
    """Crop the box (x0, y0, cw, ch) and resize it back to the item's H × W, in place."""
    h, w = item["rgb"].shape[-2:]
    sx, sy = w / cw, h / ch
    for key in (*_LINEAR, *_NEAREST):
        if key not in item:
            continue
        x = item[key][..., y0:y0 + ch, x0:x0 + cw]
        dtype = x.dtype
        mode = "bilinear" if key in _LINEAR else "nearest-exact"
        kw = {"align_corners": False} if mode == "bilinear" else {}
        item[key] = F.interpolate(x[None].float(), size=(h, w), mode=mode, **kw)[0].to(dtype)
    if "zone_uv" in item:
        uv = item["zone_uv"].clone()
        uv[..., 0] = (uv[..., 0] - x0 + 0.5) * sx - 0.5
        uv[..., 1] = (uv[..., 1] - y0 + 0.5) * sy - 0.5
        item["zone_uv"] = uv
        gone = ~((uv[..., 0] > -0.5) & (uv[..., 0] < w - 0.5) & (uv[..., 1] > -0.5) & (uv[..., 1] < h - 0.5))
        if "zone_valid" in item:
            item["zone_valid"] = item["zone_valid"] & ~gone
        if "zone_label" in item:
            item["zone_label"] = torch.where(gone, torch.full_like(item["zone_label"], OUTSIDE_FOV), item["zone_label"])
        if "zone_depth" in item:
            item["zone_depth"] = torch.where(gone, torch.full_like(item["zone_depth"], float("nan")), item["zone_depth"])
    if "intrinsics" in item:
        k = item["intrinsics"].clone()
        k[0, 0], k[1, 1] = k[0, 0] * sx, k[1, 1] * sy
        k[0, 2] = (k[0, 2] - x0 + 0.5) * sx - 0.5
        k[1, 2] = (k[1, 2] - y0 + 0.5) * sy - 0.5
        item["intrinsics"] = k


def jitter_rgb(rgb: torch.Tensor, brightness: float, contrast: float, saturation: float) -> torch.Tensor:
    """(3, H, W) in [0, 1]: × brightness, contrast about the mean, saturation about the grey, clipped."""
    x = rgb * brightness
    mean = x.mean()
    x = (x - mean) * contrast + mean
    grey = 0.299 * x[0] + 0.587 * x[1] + 0.114 * x[2]
    x = grey[None] + (x - grey[None]) * saturation
    return x.clamp(0.0, 1.0)
