"""Single-image inference: complete one frame's depth from its RGB, its zones and an optional prior.

`dtofsim predict` reads the inputs with `dtofsim.model.zones` (every zone format a user has), splats
the zones into the sparse map the model consumes, completes, and writes the depth with
`dtofsim.model.depth_io`.
"""

from __future__ import annotations

import numpy as np
import torch

from ..measurement import sparse_map
from .net import CompletionNet

__all__ = ["complete", "sparse_from_zones"]


@torch.no_grad()
def complete(model: CompletionNet, rgb: np.ndarray, sparse: np.ndarray, mde_inv: np.ndarray | None = None,
             device: str | torch.device = "cpu") -> np.ndarray:
    """(H, W) float32 completed planar depth from uint8 RGB, a sparse map and an optional prior."""
    from .device import resolve_device

    device = resolve_device(device)
    x = torch.from_numpy(rgb.astype(np.float32) / 255.0).permute(2, 0, 1)[None].to(device)
    s = torch.from_numpy(np.asarray(sparse, np.float32))[None, None].to(device)
    p = None
    if model.cfg.use_prior:
        if mde_inv is None:
            raise ValueError(f"the checkpoint's model ({model.cfg.name}) needs an MDE prior: pass `mde_inv`, its (H, W) "
                             "inverse relative depth, or use a model trained without one (prior='none')")
        if mde_inv.shape != sparse.shape:
            raise ValueError(f"mde_inv: shape {mde_inv.shape} does not match the image {sparse.shape}")
        p = torch.from_numpy(np.asarray(mde_inv, np.float32))[None, None].to(device)
    return model.eval()(x, s, p)["depth"][0, 0].cpu().numpy()


def sparse_from_zones(depth: np.ndarray, valid: np.ndarray, uv: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """The (H, W) sparse map the model consumes (nearest-pixel splat, nearer point wins)."""
    return sparse_map(depth, valid, uv, shape)
