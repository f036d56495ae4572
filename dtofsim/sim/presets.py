"""Named simulations (`PRESETS`) and the one rule that turns a preset and an optional component
list into what runs (`resolve`), used by `simulate`, generation, ablations and the CLI."""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass

from .components import COMPONENTS

__all__ = ["PRESETS", "Preset", "all_components", "resolve"]


def all_components() -> tuple[str, ...]:
    """Every realism component, in the paper's order (od, sr, ce, ra: the registry's order)."""
    return COMPONENTS.names()


@dataclass(frozen=True)
class Preset:
    """A named simulation: `base` is "ideal", "physical" or "baseline:<name>" (a public
    simulator re-implemented in `dtofsim.sim.baselines`); `components` run on top by default."""

    base: str
    components: tuple[str, ...]
    doc: str

    @property
    def is_baseline(self) -> bool:
        """A complete public simulation, to which no realism component applies."""
        return self.base.startswith("baseline:")


PRESETS: dict[str, Preset] = {
    "ideal": Preset("ideal", (), "GT range at each zone centre, no noise, no histogram"),
    "physical": Preset("physical", (), "histogram peak-return physics only"),
    "depthor++": Preset("physical", all_components(), f"physics + {', '.join(all_components())} (DEPTHOR++ §III-B)"),
    "deltar": Preset("baseline:deltar", (), "Deltar (ECCV 2022): GT histogram per block, largest-mass run"),
    "deltar-train": Preset("baseline:deltar-train", (), "Deltar training setting: 6×6 blocks of 64 px on the crop, ~29 % of zones dropped"),
    "mipi": Preset("baseline:mipi", (), "MIPI 2022 RGB+ToF challenge: staggered spots, pincushion about a random centre, exact GT"),
    "dvsr": Preset("baseline:dvsr", (), "DVSR (CVPR 2023): albedo/d² weighted argmax per 16×16 block"),
    "depthor": Preset("baseline:depthor", (), "DEPTHOR (ICCV 2025): Hypersim pre-processing, material errors, misalignment, outliers"),
}
"""Preset name → `Preset`."""


def resolve(preset: str, components: Iterable[str] | None = None) -> tuple[Preset, tuple[str, ...]]:
    """(the preset, the components that run) for `preset` and an optional override list.

    `components=None` takes the preset's own; a given list replaces it and comes back in the
    paper's order. Errors name the parameter (`preset`, `components`) and the admissible values.
    """
    if preset not in PRESETS:
        raise ValueError(f"unknown preset {preset!r}; known: {', '.join(PRESETS)}")
    p = PRESETS[preset]
    if components is None:
        return p, p.components
    comps = tuple(components)
    known = all_components()
    unknown = sorted(set(comps) - set(known))
    if unknown:
        raise ValueError(f"components: unknown {unknown}; choose from {list(known)}")
    if p.is_baseline and comps:
        raise ValueError(f"preset {preset!r} is a complete public simulation; "
                         "components= applies to ideal, physical and depthor++")
    return p, tuple(c for c in known if c in comps)
