"""RGB and depth encoders (DEPTHOR++ §III-D), both giving features at 1/2 ... 1/32.

The RGB encoder is a plain residual pyramid in the spirit of BPNet's encoder (Tang et al.,
"Bilateral Propagation Network for Depth Completion", CVPR 2024): a strided stem, then one
strided residual block per level plus `rgb_blocks[i]` more.

The depth encoder takes the sparse map S (metric, kept unnormalised, with its validity mask)
through large-kernel dilated convolutions and - when the prior is used - the normalised MDE
inverse depth D_inv and relative depth D_rel through small-kernel strided convolutions; the two
are fused and passed through CBAM at every level.
"""

from __future__ import annotations

import torch
from torch import nn

from .blocks import CBAM, ConvBNAct, LargeKernelDilated, ResBlock
from .configs import ModelConfig

__all__ = ["DepthEncoder", "RGBEncoder"]


class RGBEncoder(nn.Module):
    """(B, 3, H, W) in [0, 1] -> five feature maps at 1/2 ... 1/32."""

    mean: torch.Tensor
    std: torch.Tensor
    # ImageNet statistics: a fixed input normalisation (no learnable parameters).
    MEAN = (0.485, 0.456, 0.406)
    STD = (0.229, 0.224, 0.225)

    def __init__(self, cfg: ModelConfig):
        super().__init__()
        ch, nb = cfg.rgb_channels, cfg.rgb_blocks
        self.register_buffer("mean", torch.tensor(self.MEAN).view(1, 3, 1, 1), persistent=False)
        self.register_buffer("std", torch.tensor(self.STD).view(1, 3, 1, 1), persistent=False)
        levels: list[nn.Module] = [nn.Sequential(ConvBNAct(3, ch[0], 3, 2), *[ResBlock(ch[0], ch[0]) for _ in range(nb[0])])]
        for i in range(1, 5):
            levels.append(nn.Sequential(ResBlock(ch[i - 1], ch[i], 2), *[ResBlock(ch[i], ch[i]) for _ in range(nb[i])]))
        self.levels = nn.ModuleList(levels)

    def forward(self, rgb: torch.Tensor) -> list[torch.Tensor]:
        x = (rgb - self.mean) / self.std
        feats = []
        for level in self.levels:
            x = level(x)
            feats.append(x)
        return feats


class DepthEncoder(nn.Module):
    """{S, mask(S), [D_inv, D_rel]} -> five feature maps at 1/2 ... 1/32 (CBAM after each).

    The residual head passes its own channels instead (net.py): the points relative to the base
    and the dense base encoding (`sparse_in`, `prior_in` set their widths).
    """

    def __init__(self, cfg: ModelConfig, sparse_in: int = 2, prior_in: int | None = None):
        super().__init__()
        ch = cfg.depth_channels
        prior_in = (2 if cfg.use_prior else 0) if prior_in is None else prior_in
        self.use_prior = prior_in > 0
        k, r = cfg.sparse_kernel, cfg.sparse_dilation
        if self.use_prior:
            half = max(ch[0] // 2, 4)
            self.sparse0 = LargeKernelDilated(sparse_in, half, k, r, stride=2)
            self.prior0 = ConvBNAct(prior_in, half, 3, 2)
            self.fuse0 = ConvBNAct(2 * half, ch[0], 1)
        else:
            self.sparse0 = LargeKernelDilated(sparse_in, ch[0], k, r, stride=2)
        self.att0 = CBAM(ch[0])
        self.down = nn.ModuleList(
            nn.Sequential(LargeKernelDilated(ch[i - 1], ch[i], 5, 2, stride=2), CBAM(ch[i])) for i in range(1, 5)
        )

    def forward(self, sparse: torch.Tensor, prior: torch.Tensor | None) -> list[torch.Tensor]:
        """sparse: (B,1,H,W) metric map (its mask is appended) or the residual head's point channels."""
        s = torch.cat([sparse, (sparse > 0).to(sparse.dtype)], 1) if sparse.shape[1] == 1 else sparse
        x = self.sparse0(s)
        if self.use_prior:
            if prior is None:
                raise ValueError("DepthEncoder: this model was built with use_prior=True but got no prior")
            x = self.fuse0(torch.cat([x, self.prior0(prior)], 1))
        x = self.att0(x)
        feats = [x]
        for level in self.down:
            x = level(x)
            feats.append(x)
        return feats
