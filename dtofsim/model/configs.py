"""Named sizes of the completion network (DEPTHOR++ §III-D, Table "model size").

`tiny` is for CPU work on this machine; `small` is the paper's Ours-S scale (<= 6 M learnable
parameters, <= 26 GFLOPs at 480x640, MDE excluded; see bench/train_small.py for the measured
figures); `large` leaves room for Ours-L (12 M / 64 GFLOPs) and is not tuned.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, fields, replace
from typing import Any

__all__ = ["CONFIGS", "HEADS", "ModelConfig", "get_config"]

HEADS = ("residual", "bins")


@dataclass(frozen=True)
class ModelConfig:
    """Every size and switch of the network; the checkpoint stores it as a dict.

    Attributes:
        name: config name (tiny, small, large).
        rgb_channels: RGB-encoder widths at 1/2, 1/4, 1/8, 1/16, 1/32.
        rgb_blocks: residual blocks per RGB-encoder level (after the downsampling block).
        depth_channels: depth-encoder widths at the same five scales.
        decoder_channels: decoder widths at 1/16, 1/8, 1/4, 1/2.
        n_bins: AdaBins bins per image (paper N = 128).
        max_depth_m: upper end of the bin range (paper 0-10 m); also the output clamp.
        min_depth_m: lower end of the output clamp.
        cspn_iters: propagation steps T (outputs at 0, T/2, T are aggregated). tiny 4, small 8
            (the first implementation had 6 and 12; its checkpoints keep theirs).
        cspn_kernels: propagation kernel sizes (paper 3, 5, 7).
        affinity_channels: width of the affinity branch at 1/2 resolution.
        sparse_kernel: size of the large-kernel dilated conv on the sparse map.
        sparse_dilation: its dilation.
        use_prior: whether the network takes the MDE prior (D_inv, D_rel); False = no-prior variant.
        mde_feature_channels: channels of optional external MDE features (0 = none; then the
            affinity branch sees features computed from D_inv instead).
        head: "residual" (default): the network predicts a log-depth correction of the prior
            aligned to the points (dtofsim.model.align), refined by CSPN at 1/2 resolution;
            "bins": the AdaBins head predicts metric depth, refined by CSPN at full resolution
            (the first implementation; checkpoints without this key load as "bins").
        align_sigma_spacing: the base's normalised-convolution sigma in point spacings.
        align_iters: Huber re-weightings of the base's affine fit.
        correction_gain: scale of the residual head's zero-initialised output conv (its
            log-depth correction); checkpoints without the key load with 0.1, the first value.
    """

    name: str = "tiny"
    rgb_channels: tuple[int, ...] = (16, 24, 32, 48, 64)
    rgb_blocks: tuple[int, ...] = (0, 1, 1, 1, 1)
    depth_channels: tuple[int, ...] = (8, 16, 24, 32, 48)
    decoder_channels: tuple[int, ...] = (48, 32, 24, 16)
    n_bins: int = 32
    max_depth_m: float = 10.0
    min_depth_m: float = 1e-3
    cspn_iters: int = 4
    cspn_kernels: tuple[int, ...] = (3, 5, 7)
    affinity_channels: int = 16
    sparse_kernel: int = 7
    sparse_dilation: int = 3
    use_prior: bool = True
    mde_feature_channels: int = 0
    head: str = "residual"
    align_sigma_spacing: float = 2.0
    align_iters: int = 3
    correction_gain: float = 0.1

    def __post_init__(self) -> None:
        for name in ("rgb_channels", "rgb_blocks", "depth_channels"):
            if len(getattr(self, name)) != 5:
                raise ValueError(f"ModelConfig.{name}: needs 5 entries (1/2 ... 1/32), got {getattr(self, name)}")
        if len(self.decoder_channels) != 4:
            raise ValueError(f"ModelConfig.decoder_channels: needs 4 entries, got {self.decoder_channels}")
        if self.cspn_iters < 2 or self.cspn_iters % 2:
            raise ValueError(f"ModelConfig.cspn_iters: must be even and >= 2 (T/2 is an output), got {self.cspn_iters}")
        if any(k % 2 == 0 or k < 3 for k in self.cspn_kernels):
            raise ValueError(f"ModelConfig.cspn_kernels: odd sizes >= 3 expected, got {self.cspn_kernels}")
        if self.head not in HEADS:
            raise ValueError(f"ModelConfig.head: {self.head!r}, choose one of {HEADS}")
        if self.align_sigma_spacing <= 0 or self.align_iters < 0:
            raise ValueError(f"ModelConfig: align_sigma_spacing > 0 and align_iters >= 0 expected, got "
                             f"{self.align_sigma_spacing}, {self.align_iters}")
        if not self.correction_gain > 0:
            raise ValueError(f"ModelConfig.correction_gain: must be > 0, got {self.correction_gain}")
        if not 0 < self.min_depth_m < self.max_depth_m:
            raise ValueError(f"ModelConfig: need 0 < min_depth_m < max_depth_m, got {self.min_depth_m}, {self.max_depth_m}")

    def to_dict(self) -> dict[str, Any]:
        """Plain dict (for checkpoints and logs)."""
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> ModelConfig:
        """Inverse of `to_dict`; unknown keys are an error naming them. A dict without "head" is
        from a checkpoint of the first implementation and loads as the bins head."""
        known = {f.name for f in fields(cls)}
        unknown = set(d) - known
        if unknown:
            raise ValueError(f"ModelConfig: unknown keys {sorted(unknown)}")
        kw: dict[str, Any] = {k: tuple(v) if isinstance(v, list) else v for k, v in d.items()}
        kw.setdefault("head", "bins")
        kw.setdefault("correction_gain", 0.1)
        return cls(**kw)


CONFIGS: dict[str, ModelConfig] = {
    "tiny": ModelConfig(name="tiny"),
    "small": ModelConfig(
        name="small",
        rgb_channels=(32, 64, 96, 128, 192),
        rgb_blocks=(1, 2, 2, 2, 1),
        depth_channels=(16, 32, 48, 64, 96),
        decoder_channels=(160, 112, 64, 48),
        n_bins=128,
        cspn_iters=8,
        affinity_channels=32,
    ),
    "large": ModelConfig(
        name="large",
        rgb_channels=(48, 96, 160, 256, 384),
        rgb_blocks=(1, 2, 3, 3, 2),
        depth_channels=(24, 48, 64, 96, 128),
        decoder_channels=(256, 160, 96, 64),
        n_bins=128,
        cspn_iters=12,
        affinity_channels=48,
    ),
}


def get_config(config: str | ModelConfig | dict[str, Any], **overrides: Any) -> ModelConfig:
    """A ModelConfig from a name, a dict (checkpoint) or a config, with field overrides."""
    if isinstance(config, ModelConfig):
        cfg = config
    elif isinstance(config, dict):
        cfg = ModelConfig.from_dict(config)
    elif config in CONFIGS:
        cfg = CONFIGS[config]
    else:
        raise ValueError(f"model config: unknown name {config!r}; choose one of {sorted(CONFIGS)}")
    return replace(cfg, **overrides) if overrides else cfg
