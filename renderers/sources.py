"""The Mitsuba frame sources of `dtofsim generate`: `procedural` rooms and `scene:PATH` files,
registered in `dtofsim.sources.SOURCES` (the kinds and their options: `dtofsim.sources.base`).

Frame i of a seeded view is rendered with its source seed (`dtofsim.seeds.source_seed`), so it
does not depend on the worker that renders it.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from dtofsim.frame import Frame
from dtofsim.seeds import source_seed
from dtofsim.sources.base import DEFAULT_RESOLUTION, SOURCES, SourceKind, SourceOptions

from .frames import procedural_frame
from .scene_file import render_scene

__all__ = ["ProceduralSource", "SceneSource"]


@dataclass
class ProceduralSource:
    root_seed: int
    resolution: tuple[int, int]
    spp: int | None = None
    spec: str = "procedural"
    length: int | None = None

    def frame(self, index: int) -> tuple[Frame, int]:
        seed = source_seed(self.root_seed, index)
        w, h = self.resolution
        kwargs: dict[str, Any] = {"seed": seed, "width": w, "height": h}
        if self.spp is not None:
            kwargs["spp"] = self.spp
        return procedural_frame(**kwargs), seed


@dataclass
class SceneSource:
    path: Path
    resolution: tuple[int, int]
    spp: int | None = None
    length: int | None = None
    root_seed: int = 0
    views: str = "fixed"
    units_to_m: float = 1.0

    @property
    def spec(self) -> str:
        return f"scene:{self.path}"

    def frame(self, index: int) -> tuple[Frame, int]:
        if self.views == "fixed":
            return _render_scene_cached(str(self.path), self.resolution, self.spp, self.units_to_m), 0
        seed = source_seed(self.root_seed, index)
        w, h = self.resolution
        kwargs: dict[str, Any] = {} if self.spp is None else {"spp": self.spp}
        frame = render_scene(self.path, w, h, seed=seed, units_to_m=self.units_to_m,
                             views=self.views, view_seed=seed, **kwargs)
        return frame, seed


@functools.lru_cache(maxsize=4)
def _render_scene_cached(path: str, resolution: tuple[int, int], spp: int | None, units_to_m: float = 1.0) -> Frame:
    w, h = resolution
    kwargs: dict[str, Any] = {} if spp is None else {"spp": spp}
    return render_scene(path, w, h, units_to_m=units_to_m, **kwargs)


def _open_procedural(arg: str, o: SourceOptions) -> ProceduralSource:
    return ProceduralSource(o.root_seed, o.resolution or DEFAULT_RESOLUTION, o.spp)


def _open_scene(arg: str, o: SourceOptions) -> SceneSource:
    path = Path(arg).expanduser()
    if not path.is_file():
        raise FileNotFoundError(f"source scene:{arg}: scene file {path} does not exist")
    return SceneSource(path.resolve(), o.resolution or DEFAULT_RESOLUTION, o.spp, root_seed=o.root_seed,
                       views=o.views, units_to_m=o.units_to_m)


SOURCES.add("procedural", SourceKind(_open_procedural, renders=True, seeded=True))
SOURCES.add("scene", SourceKind(_open_scene, takes_path=True, renders=True, scene_options=True))
