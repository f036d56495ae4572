"""`GenerateSpec`: everything a generation job's shard content depends on (the manifest's "job").

Shard k holds global frames [k·K, min((k+1)·K, N)) (`dtofsim.shards.manifest.shard_bounds`).
"""

from __future__ import annotations

import os
from dataclasses import asdict, dataclass
from typing import Any

from ..seeds import SEED_LIMIT
from ..shards.manifest import MAX_SHARDS, shard_bounds, shard_count
from ..shards.schema import DEFAULT_COMPRESSION, SCHEMA_VERSION, compression_kwargs
from ..sources import source_kind

__all__ = ["DEFAULT_SHARD_SIZE", "PHYSICS", "SEED_LIMIT", "GenerateSpec"]

DEFAULT_SHARD_SIZE = 32
PHYSICS = ("gt", "transient")
"""How zones are simulated: from the ground-truth depth, or from rendered per-zone transients."""


@dataclass(frozen=True)
class GenerateSpec:
    """Everything shard content depends on (the manifest's "job" is built from it)."""

    sensor: str
    source: str
    frames: int
    seed: int
    shard_size: int = DEFAULT_SHARD_SIZE
    resolution: tuple[int, int] | None = None  # (W, H)
    preset: str = "depthor++"
    components: tuple[str, ...] | None = None
    datasets_file: str | None = None
    compression: str = DEFAULT_COMPRESSION
    keep_histogram: bool = True
    spp: int | None = None
    physics: str = "gt"  # "transient": zones from rendered per-zone transients (procedural / scene sources)
    transient_spp: int = 1024  # samples per zone of the transient render (physics="transient")
    views: str = "fixed"  # scene:PATH cameras: fixed | jitter | random (renderers.camera.sample_view)
    units_to_m: float = 1.0  # scene:PATH units in metres

    def __post_init__(self) -> None:
        for name in ("frames", "shard_size"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f"{name}: expected a positive integer, got {value!r}")
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or not 0 <= self.seed < SEED_LIMIT:
            raise ValueError(f"seed: expected an integer with 0 ≤ seed < 2^63, got {self.seed!r}")
        if self.num_shards > MAX_SHARDS:
            raise ValueError(f"frames {self.frames} with shard_size={self.shard_size} makes {self.num_shards:,} "
                             f"shards; at most {MAX_SHARDS:,} fit one directory (raise `shard_size`)")
        if self.resolution is not None and (len(self.resolution) != 2 or min(self.resolution) < 1):
            raise ValueError(f"resolution: expected WxH with positive sizes, got {self.resolution!r}")
        if self.spp is not None and (isinstance(self.spp, bool) or not isinstance(self.spp, int) or self.spp < 1):
            raise ValueError(f"spp: expected a positive integer, got {self.spp!r}")
        compression_kwargs(self.compression)  # raises on an unknown name
        if self.physics not in PHYSICS:
            raise ValueError(f"physics: expected one of {', '.join(PHYSICS)}, got {self.physics!r}")
        if self.physics == "transient" and not source_kind(self.source)[1].renders:
            raise ValueError(f"physics='transient': renders the scene, so `source` must be procedural or "
                             f"scene:PATH, got {self.source!r}")
        if isinstance(self.transient_spp, bool) or not isinstance(self.transient_spp, int) or self.transient_spp < 1:
            raise ValueError(f"transient_spp: expected a positive integer, got {self.transient_spp!r}")
        if self.views not in ("fixed", "jitter", "random"):
            raise ValueError(f"views: expected fixed, jitter or random, got {self.views!r}")
        if isinstance(self.units_to_m, bool) or not isinstance(self.units_to_m, (int, float)) or not self.units_to_m > 0:
            raise ValueError(f"units_to_m: expected a positive number of metres per scene unit, got {self.units_to_m!r}")

    @property
    def num_shards(self) -> int:
        return shard_count(self.frames, self.shard_size)

    def shard_range(self, index: int) -> tuple[int, int]:
        return shard_bounds(index, self.shard_size, self.frames)

    def job(self, profile: Any) -> dict[str, Any]:
        """The manifest's job record: this spec plus the profile's hash and the versions."""
        from .. import __version__

        d = asdict(self)
        if self.physics == "gt":  # job ids of ground-truth-physics jobs stay what they were
            del d["physics"], d["transient_spp"]
        for key, default in (("views", "fixed"), ("units_to_m", 1.0)):
            if d[key] == default:  # left out at their defaults: jobs from before these options keep their id
                del d[key]
        d["resolution"] = list(self.resolution) if self.resolution else None
        d["components"] = list(self.components) if self.components is not None else None
        if self.datasets_file is not None:
            d["datasets_file"] = os.path.abspath(self.datasets_file)
        d.update(
            sensor_name=profile.name,
            profile_sha256=profile.sha256,
            schema_version=SCHEMA_VERSION,
            dtofsim_version=__version__,
        )
        return d
