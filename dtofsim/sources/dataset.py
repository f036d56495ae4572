"""Dataset sources: a `datasets.toml` entry's frames (`dtofsim.datasets`), the `--source` kind
that takes every name no other kind claims; frame i = item i, resized to `--resolution` if given."""

from __future__ import annotations

from dataclasses import dataclass

from ..frame import Frame
from .base import DATASET, SOURCES, SourceKind, resize_frame

__all__ = ["DatasetSource"]


@dataclass
class DatasetSource:
    name: str
    datasets_file: str | None
    resolution: tuple[int, int] | None

    def __post_init__(self) -> None:
        from .. import datasets

        self._seq = datasets.open(self.name, self.datasets_file)
        self.length = len(self._seq)

    @property
    def spec(self) -> str:
        return self.name

    def frame(self, index: int) -> tuple[Frame, int]:
        if not 0 <= index < self.length:
            raise IndexError(f"dataset {self.name!r} has {self.length} frames, asked for frame {index}")
        frame = self._seq[index]
        if self.resolution is not None and (frame.width, frame.height) != tuple(self.resolution):
            frame = resize_frame(frame, self.resolution)
        return frame, 0


SOURCES.add(DATASET, SourceKind(lambda name, o: DatasetSource(name, o.datasets_file, o.resolution)))
