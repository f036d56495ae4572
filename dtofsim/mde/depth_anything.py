"""`depth-anything-v2`: Depth Anything V2 (Yang et al., NeurIPS 2024) through transformers.

DEPTHOR++ uses it frozen (§III-C, §III-D): its inverse relative depth D_inv feeds the detector
and the depth encoder, and its decoder features F_mde feed the refinement's affinity.

Weights: this code never downloads on its own behalf beyond what `from_pretrained` does.
Point `model` at
- a local directory holding `config.json` + `model.safetensors` (for example one made with
  `huggingface-cli download depth-anything/Depth-Anything-V2-Small-hf --local-dir DIR`), or
- a hub id (`depth-anything/Depth-Anything-V2-Small-hf`, `-Base-hf`, `-Large-hf`), or the short
  names "small", "base", "large" for those ids (needs network or a filled HF cache).

Preprocessing follows the official model: RGB/255, resize with bicubic interpolation keeping the
aspect ratio so the shorter side is at least `input_size` (518) and both sides are multiples of
the patch size (14), ImageNet mean/std. The prediction is resized back (bilinear) to the image,
or to half of it with `half_resolution=True` (the completion model works at half resolution).
Features are the neck's fused map that the head consumes (`fusion_hidden_size` channels, 64 for
Small), at 8× the patch grid, i.e. 4/7 of the network input (296×392 for 518×686).
`transformers` is imported only when the model is first used.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from .base import MDEPrior, register

__all__ = ["HUB_IDS", "DepthAnythingV2"]

HUB_IDS = {
    "small": "depth-anything/Depth-Anything-V2-Small-hf",
    "base": "depth-anything/Depth-Anything-V2-Base-hf",
    "large": "depth-anything/Depth-Anything-V2-Large-hf",
}
_MEAN = np.array([0.485, 0.456, 0.406], np.float32)
_STD = np.array([0.229, 0.224, 0.225], np.float32)


@register("depth-anything-v2")
class DepthAnythingV2(MDEPrior):
    """Depth Anything V2 prior; `model` is a variant name, a local directory or a hub id."""

    def __init__(self, model: str = "small", device: str | None = None, input_size: int = 518,
                 half_resolution: bool = False, dtype: str = "float32",
                 local_files_only: bool = False) -> None:
        self.model_id = HUB_IDS.get(str(model), str(model))
        self.device = device
        self.input_size = int(input_size)
        self.half_resolution = bool(half_resolution)
        self.dtype = dtype
        self.local_files_only = bool(local_files_only)
        self._net = None

    def config(self) -> dict[str, Any]:
        return dict(model=self.model_id, input_size=self.input_size,
                    half_resolution=self.half_resolution, dtype=self.dtype)

    def _load(self):
        if self._net is None:
            import torch
            from transformers import DepthAnythingForDepthEstimation

            dev = self.device or ("cuda" if torch.cuda.is_available() else "cpu")
            try:
                net = DepthAnythingForDepthEstimation.from_pretrained(
                    self.model_id, local_files_only=self.local_files_only)
            except OSError as exc:
                raise OSError(
                    f"depth-anything-v2: cannot load weights from {self.model_id!r} ({exc}). "
                    "Pass `model`, a local directory holding config.json and "
                    "model.safetensors (e.g. from `huggingface-cli download "
                    "depth-anything/Depth-Anything-V2-Small-hf --local-dir DIR`).") from exc
            self._torch_dtype = getattr(torch, self.dtype)
            self._net = net.to(dev, dtype=self._torch_dtype).eval()
            self._dev = torch.device(dev)
        return self._net

    def network_size(self, h: int, w: int) -> tuple[int, int]:
        """Input (h, w) for an h×w image: shorter side ≥ input_size, multiples of the patch size."""
        ps = 14 if self._net is None else int(self._net.config.patch_size)
        scale = self.input_size / min(h, w)
        return (max(ps, math.ceil(h * scale / ps) * ps), max(ps, math.ceil(w * scale / ps) * ps))

    def preprocess(self, rgb: np.ndarray):
        """(1, 3, h, w) tensor for the network from an (H, W, 3) uint8 image."""
        import cv2
        import torch

        rgb = np.asarray(rgb)
        if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8:
            raise ValueError(f"depth-anything-v2: rgb must be (H, W, 3) uint8, got {rgb.shape} {rgb.dtype}")
        nh, nw = self.network_size(*rgb.shape[:2])
        x = cv2.resize(rgb.astype(np.float32) / 255.0, (nw, nh), interpolation=cv2.INTER_CUBIC)
        x = (x - _MEAN) / _STD
        return torch.from_numpy(np.ascontiguousarray(x.transpose(2, 0, 1)))[None]

    def predict(self, frame_or_rgb: Any, rng: np.random.Generator | None = None):
        """(inv_depth (H, W) or (H/2, W/2) float32 ≥ 0, features (C, h, w) float32).

        `rng` is unused (the network is deterministic); it keeps the common signature.
        """
        import torch
        import torch.nn.functional as F

        net = self._load()
        rgb = getattr(frame_or_rgb, "rgb", frame_or_rgb)
        h, w = np.asarray(rgb).shape[:2]
        x = self.preprocess(rgb).to(self._dev, dtype=self._torch_dtype)
        ps = int(net.config.patch_size)
        ph, pw = x.shape[2] // ps, x.shape[3] // ps
        with torch.no_grad():
            maps = net.backbone(x).feature_maps
            fused = net.neck(list(maps), ph, pw)
            inv = net.head(fused, ph, pw)  # (1, h', w'): inverse relative depth
            feat = fused[net.config.head_in_index]
            oh, ow = (h // 2, w // 2) if self.half_resolution else (h, w)
            inv = F.interpolate(inv[:, None].float(), (oh, ow), mode="bilinear", align_corners=False)
        return (inv[0, 0].cpu().numpy().astype(np.float32),
                feat[0].float().cpu().numpy().astype(np.float32))
