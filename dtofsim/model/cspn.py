"""CSPN++-style refinement (Cheng et al., "CSPN++", AAAI 2020; DEPTHOR++ §III-D).

For each kernel size k in {3, 5, 7} the initial depth d^0 is propagated T steps,
    d^{t+1}(x) = c(x) d^t(x) + sum_j w_j(x) d^t(x + n_j),   w = a / sum|a|,  c = 1 - sum w,
with per-pixel affinities a (k^2 - 1 per kernel) predicted by the network. The outputs at
t in {0, T/2, T} are mixed by a softmax weight map over time, the kernels by a softmax weight map
over kernel sizes (the "two softmax weight maps"). Sparse points are *not* re-injected between
steps (dToF values are noisy). Vectorised with `unfold` over a replicate-padded map: one tensor
op per step and kernel, no loop over pixels.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

__all__ = ["CSPNRefine", "affinity_channels", "propagate"]


def affinity_channels(kernels: tuple[int, ...]) -> int:
    """Channels the affinity branch must produce: neighbours per kernel + 2 softmax maps."""
    return sum(k * k - 1 for k in kernels) + len(kernels) + 3


def propagate(d0: torch.Tensor, affinity: torch.Tensor, k: int, steps: int) -> list[torch.Tensor]:
    """Run `steps` CSPN steps with kernel k; returns [d^0, d^1, ..., d^steps].

    The k*k weights (neighbours w and centre c) are assembled once, so each step is one unfold,
    one multiply and one sum (no per-step concatenation that drops the centre tap).
    """
    b, _, h, w_ = d0.shape
    w = affinity / (affinity.abs().sum(1, keepdim=True) + 1e-6)
    c = 1.0 - w.sum(1, keepdim=True)
    centre = (k * k) // 2
    full = torch.cat([w[:, :centre], c, w[:, centre:]], 1)
    p = k // 2
    out = [d0]
    d = d0
    for _ in range(steps):
        cols = F.unfold(F.pad(d, (p, p, p, p), mode="replicate"), k).view(b, k * k, h, w_)
        d = (full * cols).sum(1, keepdim=True)
        out.append(d)
    return out


class CSPNRefine(nn.Module):
    """Multi-kernel, multi-step propagation aggregated by softmax weights over kernels and time."""

    def __init__(self, kernels: tuple[int, ...], steps: int):
        super().__init__()
        self.kernels = tuple(kernels)
        self.steps = steps

    def forward(self, d0: torch.Tensor, guide: torch.Tensor) -> torch.Tensor:
        """d0 (B,1,H,W); guide (B, affinity_channels(kernels), H, W) -> refined depth (B,1,H,W)."""
        n = [k * k - 1 for k in self.kernels]
        parts = torch.split(guide, [*n, len(self.kernels), 3], 1)
        aff, kernel_logits, time_logits = parts[: len(n)], parts[-2], parts[-1]
        sigma = torch.softmax(kernel_logits, 1)
        pi = torch.softmax(time_logits, 1)
        half = self.steps // 2
        out = torch.zeros_like(d0)
        for i, (k, a) in enumerate(zip(self.kernels, aff, strict=True)):
            seq = propagate(d0, a, k, self.steps)
            mixed = pi[:, 0:1] * seq[0] + pi[:, 1:2] * seq[half] + pi[:, 2:3] * seq[-1]
            out = out + sigma[:, i : i + 1] * mixed
        return out
