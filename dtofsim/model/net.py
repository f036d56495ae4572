"""The completion network (DEPTHOR++ §III-D): encoders -> decoder -> depth head -> CSPN++ refinement.

Inputs (planar metres): rgb (B,3,H,W) in [0,1]; sparse (B,1,H,W), 0 = no point; optional
mde_inv (B,1,H,W) relative inverse depth from the MDE (Depth Anything V2 convention: larger =
nearer, any affine scale); optional mde_features (B,C,h,w). The no-prior variant
(`use_prior=False`) needs neither. H and W need not be multiples of 32.

Heads (`ModelConfig.head`):
- "residual" (default): a base depth is computed without parameters - the prior aligned to the
  points by a robust affine fit in inverse depth plus a locally interpolated correction
  (dtofsim.model.align), or the points' normalised-convolution fill without a prior. The depth
  encoder sees the points relative to the base (log depth minus the image's reference, validity,
  robust weight, log residual against the base) and the dense base (log depth, point density,
  global fit); the decoder predicts a log-depth correction at 1/2 resolution (zero at
  initialisation, so an untrained model returns the base), CSPN++ refines that correction at
  1/2 resolution, and depth = base * exp(upsampled correction). The whole map is scale-free up
  to the base: the network never has to produce metres itself.
- "bins": the first implementation - AdaBins bins over [min, max] depth at 1/2 resolution,
  upsampled, refined by CSPN++ at full resolution.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from .align import align_base
from .bins import BinsHead
from .blocks import CBAM, ConvBNAct
from .configs import ModelConfig
from .cspn import CSPNRefine, affinity_channels
from .decoder import Decoder
from .encoders import DepthEncoder, RGBEncoder

__all__ = ["CompletionNet", "prior_channels", "residual_inputs"]


def _minmax(x: torch.Tensor) -> torch.Tensor:
    """Per-image min-max normalisation to [0, 1] of (B,1,H,W)."""
    lo = x.amin((1, 2, 3), keepdim=True)
    hi = x.amax((1, 2, 3), keepdim=True)
    return (x - lo) / (hi - lo).clamp_min(1e-6)


def prior_channels(mde_inv: torch.Tensor) -> torch.Tensor:
    """{D_inv, D_rel = 1/D_inv}, each min-max normalised per image -> (B,2,H,W).

    D_inv is clamped to >= 1e-3 of its per-image maximum before inverting, so the far end
    (inverse depth near 0) cannot blow D_rel up.
    """
    inv = torch.nan_to_num(mde_inv.float(), nan=0.0)
    floor = 1e-3 * inv.amax((1, 2, 3), keepdim=True).clamp_min(1e-6)
    rel = 1.0 / torch.maximum(inv, floor)
    return torch.cat([_minmax(inv), _minmax(rel)], 1)


def residual_inputs(sparse: torch.Tensor, mde_inv: torch.Tensor | None, cfg: ModelConfig
                    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """(base depth (B,1,H,W), point channels (B,4,H,W), dense channels (B,2|3,H,W)) of the residual head.

    Point channels (0 off the points): ln d - ref, validity, robust weight, ln d - ln base.
    Dense channels: ln base - ref, point density (clipped to [0, 4]), and with a prior
    ln(global fit) - ref; ref is the image's mean ln base, so every channel is scale-free.
    """
    with torch.autocast(sparse.device.type, enabled=False):
        base = align_base(sparse, mde_inv if cfg.use_prior else None, sigma_spacing=cfg.align_sigma_spacing,
                          iters=cfg.align_iters, min_depth_m=cfg.min_depth_m, max_depth_m=cfg.max_depth_m)
        m, ref = base.mask, base.log_ref
        log_d = torch.log(sparse.float().clamp_min(cfg.min_depth_m))
        log_b = torch.log(base.depth_m)
        points = torch.cat([m * (log_d - ref), m, base.weight, m * (log_d - log_b)], 1)
        dense = [log_b - ref, base.confidence.clamp(0.0, 4.0)]
        if cfg.use_prior:
            dense.append(torch.log(base.global_m) - ref)
    return base.depth_m, points, torch.cat(dense, 1)


class CompletionNet(nn.Module):
    """See the module docstring; `forward` returns a dict with "depth" (B,1,H,W) and intermediates."""

    def __init__(self, cfg: ModelConfig):
        super().__init__()
        self.cfg = cfg
        residual = cfg.head == "residual"
        dense_in = 3 if cfg.use_prior else 2
        self.rgb_encoder = RGBEncoder(cfg)
        self.depth_encoder = DepthEncoder(cfg, 4, dense_in) if residual else DepthEncoder(cfg)
        self.decoder = Decoder(cfg)
        fc = self.decoder.out_channels
        self.bins: BinsHead | None = None
        self.residual: nn.Conv2d | None = None
        if residual:
            conv = nn.Conv2d(fc, 1, 3, padding=1)
            nn.init.zeros_(conv.weight)
            if conv.bias is not None:
                nn.init.zeros_(conv.bias)
            self.residual = conv
        else:
            self.bins = BinsHead(fc, self.decoder.bottleneck_channels, cfg.n_bins, cfg.min_depth_m, cfg.max_depth_m)
        ac = cfg.affinity_channels
        if cfg.mde_feature_channels > 0:
            self.mde_proj: nn.Module | None = ConvBNAct(cfg.mde_feature_channels, ac, 1)
        elif residual:
            self.mde_proj = ConvBNAct(dense_in, ac, 3)
        elif cfg.use_prior:
            self.mde_proj = ConvBNAct(2, ac, 3)
        else:
            self.mde_proj = None
        cin = fc + (ac if self.mde_proj is not None else 0)
        n_out = affinity_channels(cfg.cspn_kernels)
        if residual:  # affinities at 1/2 resolution, where the correction is refined
            self.affinity = nn.Sequential(ConvBNAct(cin, ac, 3), CBAM(ac), nn.Conv2d(ac, n_out, 1))
        else:
            self.affinity = nn.Sequential(
                ConvBNAct(cin, ac, 3), CBAM(ac), nn.Conv2d(ac, 4 * n_out, 1), nn.PixelShuffle(2)
            )
        self.cspn = CSPNRefine(cfg.cspn_kernels, cfg.cspn_iters)

    def forward(
        self,
        rgb: torch.Tensor,
        sparse: torch.Tensor,
        mde_inv: torch.Tensor | None = None,
        mde_features: torch.Tensor | None = None,
    ) -> dict[str, torch.Tensor]:
        cfg = self.cfg
        if rgb.ndim != 4 or rgb.shape[1] != 3:
            raise ValueError(f"CompletionNet: rgb must be (B,3,H,W), got {tuple(rgb.shape)}")
        if sparse.shape != (rgb.shape[0], 1, *rgb.shape[-2:]):
            raise ValueError(f"CompletionNet: sparse must be (B,1,H,W) matching rgb, got {tuple(sparse.shape)}")
        if cfg.use_prior and mde_inv is None:
            raise ValueError(
                f"CompletionNet ({cfg.name}): built with use_prior=True but mde_inv is None; "
                "pass the MDE inverse depth or build with use_prior=False"
            )
        if cfg.mde_feature_channels > 0 and mde_features is None:
            raise ValueError(f"CompletionNet ({cfg.name}): config expects mde_features with {cfg.mde_feature_channels} channels")
        sparse = torch.nan_to_num(sparse, nan=0.0).clamp_min(0.0)
        if cfg.head == "residual":
            return self._forward_residual(rgb, sparse, mde_inv, mde_features)
        h, w = rgb.shape[-2:]
        prior = prior_channels(mde_inv) if (cfg.use_prior and mde_inv is not None) else None
        rgb_feats = self.rgb_encoder(rgb)
        dep_feats = self.depth_encoder(sparse, prior)
        f_unet, bottleneck = self.decoder(rgb_feats, dep_feats)
        assert self.bins is not None
        depth_half, centres = self.bins(f_unet, bottleneck)
        hh, hw = f_unet.shape[-2:]
        guide = [f_unet]
        if self.mde_proj is not None:
            src = mde_features if cfg.mde_feature_channels > 0 else prior
            assert src is not None
            guide.append(self.mde_proj(F.interpolate(src, size=(hh, hw), mode="bilinear", align_corners=False)))
        aff = self.affinity(torch.cat(guide, 1))
        aff = F.interpolate(aff, size=(h, w), mode="bilinear", align_corners=False) if aff.shape[-2:] != (h, w) else aff
        d0 = F.interpolate(depth_half, size=(h, w), mode="bilinear", align_corners=False)
        depth = self.cspn(d0, aff).clamp(cfg.min_depth_m, cfg.max_depth_m)
        return {"depth": depth, "depth_init": d0, "depth_half": depth_half, "bin_centres": centres}

    def _forward_residual(self, rgb: torch.Tensor, sparse: torch.Tensor, mde_inv: torch.Tensor | None,
                          mde_features: torch.Tensor | None) -> dict[str, torch.Tensor]:
        cfg = self.cfg
        h, w = rgb.shape[-2:]
        base, points, dense = residual_inputs(sparse, mde_inv, cfg)
        points, dense = points.to(rgb.dtype), dense.to(rgb.dtype)
        f_unet, _ = self.decoder(self.rgb_encoder(rgb), self.depth_encoder(points, dense))
        hh, hw = f_unet.shape[-2:]
        assert self.residual is not None and self.mde_proj is not None
        # the output gain: the zero-initialised conv moves ~lr per weight and step under AdamW, so a
        # small gain keeps the first warm-up steps near the base, a larger one learns faster
        corr_half = cfg.correction_gain * self.residual(f_unet)
        src = mde_features if cfg.mde_feature_channels > 0 else dense
        assert src is not None
        guide = torch.cat([f_unet, self.mde_proj(F.interpolate(src, size=(hh, hw), mode="bilinear",
                                                               align_corners=False))], 1)
        aff = self.affinity(guide)
        with torch.autocast(rgb.device.type, enabled=False):  # the propagation accumulates: float32
            corr = self.cspn(corr_half.float(), aff.float())
            up = F.interpolate(torch.cat([corr, corr_half.float()], 1), size=(h, w), mode="bilinear",
                               align_corners=False)
            depth = (base * torch.exp(up[:, :1])).clamp(cfg.min_depth_m, cfg.max_depth_m)
            init = (base * torch.exp(up[:, 1:])).clamp(cfg.min_depth_m, cfg.max_depth_m)
        return {"depth": depth, "depth_init": init, "depth_base": base, "correction_half": corr}
