"""`synthetic`: a seeded stand-in for a monocular depth estimator that errs like a real one.

For simulation studies without network weights. It returns *inverse relative* depth (larger =
nearer, unknown scale and shift) computed from a frame's ground truth, with the errors a real
affine-invariant MDE (Depth Anything V1/V2, the prior of DEPTHOR++ §III-C/D) makes, each scaled
by `strength` (0 = exact inverse depth up to the unknown affine). What each term models, and
why, is in docs/MDE.md §2; the calibration target and the measured figures are in docs/MDE.md §3
(`python bench/mde_prior.py` prints them).

| term | parameter (at strength 1) | model |
|---|---|---|
| mirrors and glass read as what they show | `mirror_read` 0.8, `glass_read` 0.7 (probability per region) | a mirror region (material 3) is read as the virtual scene behind it (its depth + a mirrored copy of the frame's own depth, median 0.6–1.2× the frame's), a glass region (material 4) as the surface behind it (the nearest depth outside the region, never nearer than the glass) |
| scale drifting with depth range | `drift` 0.08 | inv · exp(g·(ln inv − median ln inv)), g ~ drift·N(0, 1) per image: a power law that no global affine removes |
| depth edges displaced | `edge_shift_frac` 0.006 of max(H, W) | inverse depth resampled at x + u(x), u a smooth random field (8×8 grid), bilinear |
| depth edges blurred | `blur_frac` 0.004 of max(H, W) | Gaussian blur of inverse depth (the DPT decoder's patch-scale smear) |
| texture copied into depth | `texture` 0.04 | inv · exp(texture · B), B the band-pass (difference of Gaussians at 0.2 % and 1 % of max(H, W)) of log luminance |
| planar surfaces bent | `warp` 0.05 | inv · exp(warp · F), F a unit-std field from a 4×4 plus a half-weight 8×8 Gaussian grid, cubic-upsampled |
| noise | `noise` 0.004 | inv · (1 + noise · N(0, 1)) per pixel |
| unknown affine | scale exp(U(−1, 1)), shift U(0, `shift_frac`)·median(inv), `shift_frac` 0.1 | inv · a + b: removed by any per-image alignment |

The frame's `material` mask drives the mirror and glass term and its `rgb` the texture term;
given a bare (H, W) depth array, or a frame without them, those terms are skipped. Unknown GT
depth (0) is filled from the nearest known pixel. Every random number is drawn whatever the
strength, so strengths share one error pattern. No features (returns None).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np
from scipy import ndimage

from ..materials import MATERIALS
from .base import MDEPrior, register

__all__ = ["GroundTruthView", "SyntheticMDE"]

_MIRROR = MATERIALS["mirror"]
_GLASS = MATERIALS["transparent"]


@dataclass(frozen=True)
class GroundTruthView:
    """What the synthetic prior reads of a sample without building a `Frame` (training items).

    depth: (H, W) planar metres, 0 = unknown; rgb: optional (H, W, 3), uint8 or float in [0, 1];
    material: optional (H, W) material codes (`dtofsim.MATERIALS`).
    """

    depth: Any
    rgb: Any = None
    material: Any = None


@register("synthetic")
class SyntheticMDE(MDEPrior):
    """Inverse depth from GT with seeded MDE-like errors; see the module docstring."""

    def __init__(self, strength: float = 1.0, warp: float = 0.04, blur_frac: float = 0.004,
                 noise: float = 0.004, shift_frac: float = 0.1, grid: int = 4, drift: float = 0.15,
                 edge_shift_frac: float = 0.006, texture: float = 0.06, mirror_read: float = 0.8,
                 glass_read: float = 0.7) -> None:
        if strength < 0:
            raise ValueError(f"SyntheticMDE.strength must be >= 0, got {strength}")
        for name, p in (("mirror_read", mirror_read), ("glass_read", glass_read)):
            if not 0.0 <= p <= 1.0:
                raise ValueError(f"SyntheticMDE.{name} is a probability in [0, 1], got {p}")
        for name, v in (("warp", warp), ("blur_frac", blur_frac), ("noise", noise), ("shift_frac", shift_frac),
                        ("drift", drift), ("edge_shift_frac", edge_shift_frac), ("texture", texture)):
            if v < 0:
                raise ValueError(f"SyntheticMDE.{name} must be >= 0, got {v}")
        if grid < 2:
            raise ValueError(f"SyntheticMDE.grid must be >= 2, got {grid}")
        self.strength = float(strength)
        self.warp = float(warp)
        self.blur_frac = float(blur_frac)
        self.noise = float(noise)
        self.shift_frac = float(shift_frac)
        self.grid = int(grid)
        self.drift = float(drift)
        self.edge_shift_frac = float(edge_shift_frac)
        self.texture = float(texture)
        self.mirror_read = float(mirror_read)
        self.glass_read = float(glass_read)

    def config(self) -> dict[str, Any]:
        return dict(strength=self.strength, warp=self.warp, blur_frac=self.blur_frac, noise=self.noise,
                    shift_frac=self.shift_frac, grid=self.grid, drift=self.drift, edge_shift_frac=self.edge_shift_frac,
                    texture=self.texture, mirror_read=self.mirror_read, glass_read=self.glass_read)

    def predict(self, frame_or_depth: Any, rng: np.random.Generator | None = None):
        """(inv_depth (H, W) float32 > 0, None) for a Frame (or anything with `depth` and optional
        `rgb` (H, W, 3) and `material` (H, W)) or an (H, W) planar depth array (m).

        rng: the sample's generator; None uses `default_rng(0)` (deterministic).
        """
        depth = np.asarray(getattr(frame_or_depth, "depth", frame_or_depth), np.float64)
        if depth.ndim != 2:
            raise ValueError(f"SyntheticMDE.predict: depth must be (H, W), got shape {depth.shape}")
        rgb = getattr(frame_or_depth, "rgb", None)
        material = getattr(frame_or_depth, "material", None)
        if rgb is not None and np.asarray(rgb).shape[:2] != depth.shape:
            raise ValueError(f"SyntheticMDE.predict: rgb shape {np.asarray(rgb).shape} does not match depth {depth.shape}")
        if material is not None and np.asarray(material).shape != depth.shape:
            raise ValueError(f"SyntheticMDE.predict: material shape {np.asarray(material).shape} does not match "
                             f"depth {depth.shape}")
        known = np.isfinite(depth) & (depth > 0)
        if not known.any():
            raise ValueError("SyntheticMDE.predict: the frame has no known depth (all 0/NaN)")
        rng = np.random.default_rng(0) if rng is None else rng
        if not known.all():  # nearest known pixel
            idx = ndimage.distance_transform_edt(~known, return_distances=False, return_indices=True)
            depth = depth[tuple(idx)]
        h, w = depth.shape
        size = max(h, w)
        s = self.strength
        # every random number is drawn whatever the strength (one error pattern for all strengths);
        # the region draws come last, so frames with and without materials share the others
        scale = float(np.exp(rng.uniform(-1.0, 1.0)))
        shift_u = float(rng.uniform(0.0, 1.0))
        drift_g = float(rng.standard_normal())
        warp_f = _smooth_field(rng, h, w, self.grid) + 0.5 * _smooth_field(rng, h, w, 2 * self.grid)
        warp_f = _unit(warp_f)
        disp_u = _unit(_smooth_field(rng, h, w, 8))
        disp_v = _unit(_smooth_field(rng, h, w, 8))
        noise = rng.standard_normal((h, w))
        seen = depth
        if material is not None:
            seen = _reflective_reads(depth, np.asarray(material), rng,
                                     self.mirror_read if s > 0 else 0.0, self.glass_read if s > 0 else 0.0)
        inv = 1.0 / seen
        if s > 0:
            log_inv = np.log(inv)
            inv = inv * np.exp(s * self.drift * drift_g * (log_inv - np.median(log_inv)))
            amp = s * self.edge_shift_frac * size
            if amp > 0:
                yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
                inv = cv2.remap(inv.astype(np.float32), xx + np.float32(amp) * disp_u.astype(np.float32),
                                yy + np.float32(amp) * disp_v.astype(np.float32), cv2.INTER_LINEAR,
                                borderMode=cv2.BORDER_REPLICATE).astype(np.float64)
            sigma = s * self.blur_frac * size
            if sigma > 0:
                inv = _blur(inv, sigma)
            if rgb is not None and self.texture > 0:
                inv = inv * np.exp(s * self.texture * _texture_band(np.asarray(rgb), size))
            inv = inv * np.exp(self.warp * s * warp_f)
            inv = inv * np.clip(1.0 + self.noise * s * noise, 0.5, 1.5)
        off = s * self.shift_frac * shift_u * float(np.median(inv))
        out = scale * inv + scale * off
        return out.astype(np.float32), None


def _unit(f: np.ndarray) -> np.ndarray:
    sd = f.std()
    return (f - f.mean()) / sd if sd > 0 else f * 0


def _blur(x: np.ndarray, sigma: float) -> np.ndarray:
    """Gaussian blur with replicated borders, in float32 (OpenCV: several times scipy's speed)."""
    out = cv2.GaussianBlur(x.astype(np.float32), (0, 0), sigmaX=float(sigma), borderType=cv2.BORDER_REPLICATE)
    return out.astype(np.float64)


def _smooth_field(rng: np.random.Generator, h: int, w: int, grid: int) -> np.ndarray:
    """A smooth random (H, W) field: a grid × grid standard normal, cubic-upsampled.

    The cubic spline is evaluated on a grid of at most 16 px per cell and resized bilinearly to
    (H, W): the field is smooth over a whole cell, so the difference is far below its amplitude."""
    g = rng.standard_normal((grid, grid))
    ch, cw = min(h, 16 * grid), min(w, 16 * grid)
    f = ndimage.zoom(g, (ch / grid, cw / grid), order=3, mode="nearest")[:ch, :cw]
    if f.shape != (ch, cw):  # zoom rounding: pad by edge values
        f = np.pad(f, ((0, ch - f.shape[0]), (0, cw - f.shape[1])), mode="edge")
    if (ch, cw) != (h, w):
        f = cv2.resize(f, (w, h), interpolation=cv2.INTER_LINEAR)
    return f


def _texture_band(rgb: np.ndarray, size: int) -> np.ndarray:
    """Band-pass of log luminance (difference of Gaussians at 0.2 % and 1 % of the image size):
    the image texture that a monocular network copies into depth, without pixel noise."""
    x = rgb.astype(np.float64)
    if rgb.dtype == np.uint8:
        x = x / 255.0
    lum = 0.299 * x[..., 0] + 0.587 * x[..., 1] + 0.114 * x[..., 2]
    log_l = np.log(0.02 + np.clip(lum, 0.0, None))
    fine = _blur(log_l, max(0.5, 0.002 * size))
    coarse = _blur(log_l, max(1.5, 0.01 * size))
    return np.clip(fine - coarse, -1.0, 1.0)


def _reflective_reads(depth: np.ndarray, material: np.ndarray, rng: np.random.Generator,
                      p_mirror: float, p_glass: float) -> np.ndarray:
    """Depth as a monocular network reads it on mirrors and glass (docs/MDE.md §2.1).

    Each connected mirror region is, with probability p_mirror, read as the virtual scene it
    reflects: its own depth plus a left-right mirrored copy of the frame's depth, scaled so its
    median is U(0.6, 1.2)× the frame's median; each glass region, with probability p_glass, as the
    surface behind it: the depth of the nearest pixel outside the region, never nearer than the
    glass itself. One uniform per region and one per mirror region (drawn for every region,
    whatever p), so the draw count depends on the frame only.
    """
    out = depth
    for code, p in ((_MIRROR, p_mirror), (_GLASS, p_glass)):
        mask = material == code
        if not mask.any():
            continue
        labels, n = ndimage.label(mask)
        u = rng.uniform(0.0, 1.0, n)
        reach = rng.uniform(0.6, 1.2, n)
        read = np.concatenate([[False], u < p])[labels] & mask
        if not read.any():
            continue
        if out is depth:
            out = depth.copy()
        if code == _MIRROR:
            flipped = depth[:, ::-1]
            k = reach * float(np.median(depth)) / max(float(np.median(flipped)), 1e-6)
            out[read] = depth[read] + (np.concatenate([[0.0], k])[labels] * flipped)[read]
        else:
            idx = ndimage.distance_transform_edt(mask, return_distances=False, return_indices=True)
            behind = depth[tuple(idx)]
            out[read] = np.maximum(behind[read], depth[read])
    return out
