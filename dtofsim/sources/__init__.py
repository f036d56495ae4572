"""Frame sources: every kind registers in one registry, `SOURCES`, and `open_source(spec)` finds it
(`base`: the contract, the registry, `open_source`, `resize_frame`) · `synthetic` (numpy box
rooms) · `dataset` (datasets.toml entries) · the Mitsuba kinds `procedural` and `scene:PATH` live
with the renderers (`dtofsim.renderers.sources`).
"""

from .base import (
    DEFAULT_RESOLUTION,
    SOURCES,
    FrameSource,
    SourceKind,
    SourceOptions,
    open_source,
    resize_frame,
    source_kind,
)

__all__ = ["DEFAULT_RESOLUTION", "SOURCES", "FrameSource", "SourceKind", "SourceOptions", "open_source",
           "resize_frame", "source_kind"]
