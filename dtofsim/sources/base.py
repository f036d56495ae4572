"""Frame sources: one `--source` string → a deterministic, indexable source of `Frame`s.

Every kind of source registers in `SOURCES`, wherever its code lives, and `open_source` finds it
there; nothing else names the kinds:

- `procedural`: frame i is `dtofsim.renderers.procedural_frame(seed=source_seed(root, i), ...)`
  (`dtofsim.renderers.sources`);
- `scene:PATH`: the Mitsuba scene file at PATH (`dtofsim.renderers.render_scene`) in `units_to_m`
  metres per unit. `views="fixed"`: every frame is the scene's own camera (frames differ only in
  their simulated dToF draws; rendered once per process); `"jitter"`/`"random"`: frame i is seen
  from a pose drawn from its source seed (`dtofsim.renderers.views`), path-traced with that seed
  (`dtofsim.renderers.sources`);
- `synthetic`: random box rooms with boxes in them, ray-cast analytically with numpy (no
  renderer; milliseconds per frame). For tests, benchmarks and pipelines without Mitsuba
  (`dtofsim.sources.synthetic`);
- anything else: a dataset entry of `datasets.toml` (`dtofsim.datasets.open(name, datasets_file)`),
  frame i = item i; `--resolution` resizes (intrinsics follow) (`dtofsim.sources.dataset`).

Frame i depends only on (source, root seed, i, resolution), never on which worker renders it.
The source's seed stream is SeedSequence([root, i, 1]); the simulator's is ([root, i])
(`dtofsim.seeds`).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from ..frame import Frame
from ..registry import Registry

__all__ = ["DATASET", "DEFAULT_RESOLUTION", "SOURCES", "FrameSource", "SourceKind", "SourceOptions", "open_source",
           "resize_frame", "source_kind"]

DEFAULT_RESOLUTION = (640, 480)  # (W, H), the paper's 480×640 frames
DATASET = "dataset"
"""The kind that takes every `--source` no other kind claims: a datasets.toml entry's name."""


class FrameSource(Protocol):
    """What `generate` needs from a source."""

    @property
    def spec(self) -> str:
        """Canonical `--source` text (what the manifest stores)."""
        ...

    @property
    def length(self) -> int | None:
        """Number of frames, None when unbounded."""
        ...

    def frame(self, index: int) -> tuple[Frame, int]:
        """Frame `index` and the seed the source used for it (0 when none)."""
        ...


@dataclass(frozen=True)
class SourceOptions:
    """What `open_source` passes every kind; each uses what applies to it."""

    root_seed: int
    resolution: tuple[int, int] | None = None  # (W, H); None: the kind's default or native size
    datasets_file: str | None = None
    spp: int | None = None
    views: str = "fixed"
    units_to_m: float = 1.0


@dataclass(frozen=True)
class SourceKind:
    """One kind of source: `open(argument, options)` builds it.

    `takes_path`: written `NAME:PATH` (the argument is PATH), else a bare `NAME` (no argument);
    `renders`: a Mitsuba render (render threads, transient physics apply); `seeded`: frames are
    drawn from the frame's source seed alone (two jobs share frames only where they share seeds);
    `scene_options`: `views` and `units_to_m` apply.
    """

    open: Callable[[str, SourceOptions], FrameSource]
    takes_path: bool = False
    renders: bool = False
    seeded: bool = False
    scene_options: bool = False


SOURCES: Registry[SourceKind] = Registry("frame source", package="dtofsim.sources",
                                         modules=("dtofsim.renderers.sources",))
"""Kind name → `SourceKind`; the modules that register them load on first lookup."""


def source_kind(spec: str) -> tuple[str, SourceKind, str]:
    """(kind name, kind, argument) of a `--source` string: `NAME:ARG` for a kind that takes a
    path, a bare `NAME` for one that does not, anything else a dataset name."""
    name, sep, arg = spec.partition(":")
    if name in SOURCES and name != DATASET and SOURCES[name].takes_path == bool(sep):
        return name, SOURCES[name], arg
    return DATASET, SOURCES[DATASET], spec


def open_source(
    spec: str,
    *,
    root_seed: int,
    resolution: tuple[int, int] | None = None,
    datasets_file: str | None = None,
    spp: int | None = None,
    views: str = "fixed",
    units_to_m: float = 1.0,
) -> FrameSource:
    """Resolve a `--source` string (see the module docstring). `views` and `units_to_m` apply to
    `scene:PATH` sources only."""
    if not spec:
        raise ValueError("source: empty; expected procedural, synthetic, scene:PATH or a dataset name")
    if datasets_file is not None:  # a file given is read and checked, whether this source needs it or not
        from ..datasets.registry import load_entries

        load_entries(datasets_file)
    res: tuple[int, int] | None = None
    if resolution is not None:
        width, height = resolution
        res = (width, height)
    _, kind, arg = source_kind(spec)
    if not kind.scene_options and (views != "fixed" or units_to_m != 1.0):
        opt = "views" if views != "fixed" else "units_to_m"
        raise ValueError(f"{opt} applies to scene:PATH sources only, not source={spec!r}")
    return kind.open(arg, SourceOptions(root_seed, res, datasets_file, spp, views, units_to_m))


def resize_frame(frame: Frame, resolution: tuple[int, int]) -> Frame:
    """Resample a Frame to (W, H): area for colour and albedo, nearest for depth, normals and
    material (averaging depth across an edge would invent surfaces); K follows the pixel grid."""
    import cv2

    w, h = int(resolution[0]), int(resolution[1])
    sx, sy = w / frame.width, h / frame.height
    k = frame.intrinsics.copy()
    k[0, 0] *= sx
    k[1, 1] *= sy
    k[0, 2] = (k[0, 2] + 0.5) * sx - 0.5
    k[1, 2] = (k[1, 2] + 0.5) * sy - 0.5

    def area(a: np.ndarray) -> np.ndarray:
        return cv2.resize(a, (w, h), interpolation=cv2.INTER_AREA)

    def near(a: np.ndarray) -> np.ndarray:
        return cv2.resize(a, (w, h), interpolation=cv2.INTER_NEAREST)

    return Frame(
        rgb=area(frame.rgb),
        depth=near(frame.depth),
        intrinsics=k,
        albedo=None if frame.albedo is None else np.clip(area(frame.albedo), 0.0, 1.0),
        normals=None if frame.normals is None else near(frame.normals),
        material=None if frame.material is None else near(frame.material),
        source=frame.source,
        scene=frame.scene,
    )
