"""The MDE prior aligned to the dToF points, and dense encodings of the points (the residual head's base).

Why: at a CPU budget of a few hundred steps a network that must produce metric depth from scratch
loses to the prior simply fitted to the points (the paper's DAv2-SR baseline, DEPTHOR++ §IV). The
residual head (dtofsim.model.net, `head="residual"`) therefore predicts a correction of a base that
already is that fit, made robust and local:

1. global: scale s and shift t with s * D_inv + t ~ 1/d at the points, in inverse depth where an
   affine-invariant MDE's output lives, solved in closed form (2x2 weighted normal equations per
   image, least squares in inverse depth like the prior-affine baseline). A few Huber
   re-weightings (IRLS) on the relative residual (s D_inv + t) d - 1, threshold 1.5 x its robust
   spread, keep multipath and crosstalk returns from pulling the fit;
2. local: the log ratio r = ln((1/d) / (s D_inv + t)) at the points is spread by normalised
   Gaussian convolution (Knutsson & Westin, "Normalized and differential convolution", CVPR 1993)
   with sigma = `sigma_spacing` x the image's mean point spacing, and shrunk to 0 (the global fit)
   where no point is near: base inverse depth = (s D_inv + t) exp(r_bar).
Without a prior the base is the normalised-convolution fill of ln d itself, shrunk to the image's
mean log depth far from the points. Everything is batched torch on (B,1,H,W) maps, planar metres;
there are no parameters and no gradient flows through the base.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
import torch.nn.functional as F

__all__ = ["FALLBACK_DEPTH_M", "Base", "align_base", "fit_inverse_affine", "normalized_fill", "point_spacing_px"]

FALLBACK_DEPTH_M = 3.0  # depth of an image's median prior pixel when it has no point at all (no scale known)
HUBER_K = 1.5  # Huber threshold in robust standard deviations (1.4826 x median absolute residual)
SHRINK = 0.1  # normalised-convolution shrinkage: density below ~SHRINK falls back to the global value


@dataclass
class Base:
    """What the residual head builds on (all (B,1,H,W) unless noted; depths planar metres).

    Attributes:
        depth_m: the base depth (aligned prior with the local correction, or the point fill).
        global_m: the globally aligned prior (or the image's mean point depth without a prior).
        confidence: point density around each pixel, ~1 on a regular grid of points, ~0 far away.
        weight: robust weight of each point in [0, 1] (0 off the points).
        mask: 1 at the points, else 0.
        log_ref: (B,1,1,1) per-image reference log depth (mean of ln depth_m), for scale-free inputs.
    """

    depth_m: torch.Tensor
    global_m: torch.Tensor
    confidence: torch.Tensor
    weight: torch.Tensor
    mask: torch.Tensor
    log_ref: torch.Tensor


def point_spacing_px(mask: torch.Tensor) -> torch.Tensor:
    """(B,) mean spacing of the points in pixels, sqrt(H W / n) (n >= 1)."""
    h, w = mask.shape[-2:]
    n = mask.flatten(1).sum(1).clamp_min(1.0)
    return torch.sqrt(h * w / n)


def _masked_median(x: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """(B,) median of x over mask per image (0 where the mask is empty)."""
    v = torch.where(mask > 0, x, torch.full_like(x, float("nan"))).flatten(1)
    med = torch.nanmedian(v, 1).values
    return torch.nan_to_num(med, nan=0.0)


def fit_inverse_affine(sparse_m: torch.Tensor, mde_inv: torch.Tensor, iters: int = 3,
                       min_depth_m: float = 1e-3, max_depth_m: float = 10.0) -> tuple[torch.Tensor, torch.Tensor]:
    """Robust per-image s, t with s * mde_inv + t ~ 1/d at the points -> (aligned inverse depth, weights).

    Closed-form weighted least squares in inverse depth, re-weighted `iters` times with Huber
    weights of the relative residual (s x + t) d - 1. Fewer than two usable points or a degenerate system: a scale through
    the origin (median ratio); no point: the prior's median pixel is put at FALLBACK_DEPTH_M.
    Returns the aligned inverse depth clamped to [1/max_depth_m, 1/min_depth_m] and the weights.
    """
    mask = (sparse_m > 0).to(sparse_m.dtype)
    d = sparse_m.clamp_min(min_depth_m)
    x = mde_inv
    y = mask / d
    n = mask.flatten(1).sum(1)
    w = mask
    s = t = torch.zeros_like(n)
    rw = mask
    for it in range(iters + 1):
        ww = w * rw

        def tot(v: torch.Tensor) -> torch.Tensor:
            return v.flatten(1).sum(1)

        sw, sx, sxx = tot(ww), tot(ww * x), tot(ww * x * x)
        sy, sxy = tot(ww * y), tot(ww * x * y)
        det = sw * sxx - sx * sx
        ok = (n >= 2) & (det > 1e-9 * sw * sxx + 1e-30)
        s_ls = (sw * sxy - sx * sy) / torch.where(ok, det, torch.ones_like(det))
        t_ls = (sy - s_ls * sx) / sw.clamp_min(1e-30)
        ratio = _masked_median(y / x.clamp_min(1e-12), mask)
        s = torch.where(ok & (s_ls > 0), s_ls, ratio)
        t = torch.where(ok & (s_ls > 0), t_ls, torch.zeros_like(t_ls))
        if it == iters:
            break
        rel = ((s.view(-1, 1, 1, 1) * x + t.view(-1, 1, 1, 1)) * d - 1.0) * mask
        c = (HUBER_K * 1.4826 * _masked_median(rel.abs(), mask)).clamp_min(1e-3).view(-1, 1, 1, 1)
        rw = mask * torch.clamp(c / rel.abs().clamp_min(1e-12), max=1.0)
    none = n < 1
    if bool(none.any()):
        med = torch.median(x.flatten(1), 1).values.clamp_min(1e-12)
        s = torch.where(none, 1.0 / (FALLBACK_DEPTH_M * med), s)
        t = torch.where(none, torch.zeros_like(t), t)
    inv = s.view(-1, 1, 1, 1) * x + t.view(-1, 1, 1, 1)
    return inv.clamp(1.0 / max_depth_m, 1.0 / min_depth_m), rw


def normalized_fill(values: torch.Tensor, weights: torch.Tensor, sigma_px: torch.Tensor,
                    shrink_to: torch.Tensor | float = 0.0) -> tuple[torch.Tensor, torch.Tensor]:
    """Normalised Gaussian convolution of point values -> (dense fill (B,1,H,W), density (B,1,H,W)).

    fill = lam (G * (w v)) / (G * w) + (1 - lam) shrink_to, with G a Gaussian of per-image std
    `sigma_px` (B,), density = (G * w) s^2 (s the point spacing; ~1 on a regular grid of unit
    weights) and lam = density^4 / (density^4 + SHRINK^4), so the fill is the points' weighted
    mean among them and falls back to `shrink_to` where none is near. The convolution runs on a
    grid pooled by a factor f = floor(sigma / 2) of each image's own sigma (sigma / f >= 2 pooled
    pixels) and is upsampled bilinearly: cost independent of sigma, and an image's fill does not
    depend on the other images of its batch.
    """
    b, _, h, w = values.shape
    mask = (weights > 0).to(values.dtype)
    spacing = point_spacing_px(mask)
    factors = torch.clamp(torch.div(sigma_px, 2, rounding_mode="floor"), min=1).long()
    num_all, den_all = weights * values, weights
    out = torch.empty((b, 2, h, w), dtype=values.dtype, device=values.device)
    for f in torch.unique(factors).tolist():
        sel = (factors == f).nonzero().flatten()
        out[sel] = _gauss_fill(torch.cat([num_all[sel], den_all[sel]], 1), sigma_px[sel], int(f), h, w)
    num_b, den_b = out[:, :1], out[:, 1:].clamp_min(0.0)
    density = den_b * (spacing**2).view(-1, 1, 1, 1)
    lam = density**4 / (density**4 + SHRINK**4)  # ~1 among the points, -> 0 where none is near
    fill = lam * num_b / den_b.clamp_min(1e-30) + (1.0 - lam) * shrink_to
    return fill, density


def _gauss_fill(stack: torch.Tensor, sigma_px: torch.Tensor, f: int, h: int, w: int) -> torch.Tensor:
    """(n, 2, H, W) separable Gaussian blur of (numerator, weight) maps, on a grid pooled by f."""
    n = stack.shape[0]
    if f > 1:
        stack = F.avg_pool2d(stack, f, f, ceil_mode=True)
    sig = (sigma_px / f).clamp_min(0.5)
    hl, wl = stack.shape[-2:]
    radius = int(min(math.ceil(3.0 * float(sig.max())), max(hl, wl)))
    offs = torch.arange(-radius, radius + 1, device=stack.device, dtype=stack.dtype)
    g = torch.exp(-0.5 * (offs[None] / sig[:, None]) ** 2)
    g = (g / g.sum(1, keepdim=True)).repeat_interleave(2, 0)  # (2n, 2R+1): num and den of each image
    x = stack.reshape(1, 2 * n, hl, wl)
    x = F.conv2d(x, g[:, None, :, None], padding=(radius, 0), groups=2 * n)
    x = F.conv2d(x, g[:, None, None, :], padding=(0, radius), groups=2 * n)
    x = x.view(n, 2, hl, wl)
    if f > 1:
        x = F.interpolate(x, size=(h, w), mode="bilinear", align_corners=False)
    return x


@torch.no_grad()
def align_base(sparse_m: torch.Tensor, mde_inv: torch.Tensor | None, *, sigma_spacing: float = 2.0,
               iters: int = 3, min_depth_m: float = 1e-3, max_depth_m: float = 10.0) -> Base:
    """The residual head's base for a batch (see the module docstring); sparse_m 0 = no point."""
    sparse_m = torch.nan_to_num(sparse_m.float(), nan=0.0).clamp_min(0.0)
    mask = (sparse_m > 0).float()
    sigma = sigma_spacing * point_spacing_px(mask)
    log_d = torch.log(sparse_m.clamp_min(min_depth_m)) * mask
    if mde_inv is not None:
        inv = torch.nan_to_num(mde_inv.float(), nan=0.0).clamp_min(0.0)
        g_inv, weight = fit_inverse_affine(sparse_m, inv, iters, min_depth_m, max_depth_m)
        ratio = (-log_d - torch.log(g_inv)) * mask  # ln((1/d) / aligned) at the points
        fill, conf = normalized_fill(ratio.clamp(-1.0, 1.0), weight, sigma)
        base_inv = (g_inv * torch.exp(fill)).clamp(1.0 / max_depth_m, 1.0 / min_depth_m)
        depth, global_m = 1.0 / base_inv, 1.0 / g_inv
    else:
        weight = mask
        n = mask.flatten(1).sum(1).clamp_min(1.0)
        mean_log = torch.where(mask.flatten(1).sum(1) > 0, log_d.flatten(1).sum(1) / n,
                               torch.full_like(n, math.log(FALLBACK_DEPTH_M))).view(-1, 1, 1, 1)
        fill, conf = normalized_fill(log_d, weight, sigma, shrink_to=mean_log)
        depth = torch.exp(fill).clamp(min_depth_m, max_depth_m)
        global_m = torch.exp(mean_log).expand_as(depth)
    log_ref = torch.log(depth).mean((1, 2, 3), keepdim=True)
    return Base(depth_m=depth, global_m=global_m, confidence=conf, weight=weight, mask=mask, log_ref=log_ref)
