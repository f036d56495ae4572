"""`simulate(frame, profile, seed, preset, components)`: ground truth → one dToF `Measurement`.

Stages (one direction): `od` perturbs the sampled iFoV → physics (histogram peak returns, or the
exact GT for `ideal`) → `sr` and `ra` edit the returns → projection into the RGB camera through
the extrinsics (perturbed by physical `ce`) → `ce` shifts the background. Each stage draws from
its own child of `SeedSequence([seed, sample_id])`, so switching one component on or off never
changes the random draws of another: ablations differ only in what they switch.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass
from functools import lru_cache
from typing import Any

import numpy as np

from .. import labels as L
from ..frame import Frame
from ..measurement import Measurement
from ..profile import SensorProfile, load_profile
from . import components as _components  # noqa: F401  (registers od, sr, ce, ra)
from .components.base import build_component
from .geometry import ZoneRays, project, rotation_matrix, zone_rays
from .physics import histogram_returns, ideal_returns, measure_from_transients, sample_zones
from .state import SimContext, ZoneState

__all__ = ["PRESETS", "Preset", "simulate"]

ALL_COMPONENTS = ("od", "sr", "ce", "ra")
STREAMS = {"physics": 0, "od": 1, "sr": 2, "ce": 3, "ra": 4, "baseline": 5}


@dataclass(frozen=True)
class Preset:
    """A named simulation: `base` is "ideal", "physical" or "baseline:<name>" (a public
    simulator re-implemented in `dtofsim.sim.baselines`); `components` run on top by default."""

    base: str
    components: tuple[str, ...]
    doc: str


PRESETS: dict[str, Preset] = {
    "ideal": Preset("ideal", (), "GT range at each zone centre, no noise, no histogram"),
    "physical": Preset("physical", (), "histogram peak-return physics only"),
    "depthor++": Preset("physical", ALL_COMPONENTS, "physics + od, sr, ce, ra (DEPTHOR++ §III-B)"),
    "deltar": Preset("baseline:deltar", (), "Deltar (ECCV 2022): GT histogram per block, largest-mass run"),
    "deltar-train": Preset("baseline:deltar-train", (), "Deltar training setting: deltar with ~34 % of zones dropped"),
    "mipi": Preset("baseline:mipi", (), "MIPI 2022 RGB+ToF challenge: staggered spots, pincushion, depth noise"),
    "dvsr": Preset("baseline:dvsr", (), "DVSR (CVPR 2023): albedo/d² weighted argmax per 16×16 block"),
    "depthor": Preset("baseline:depthor", (), "DEPTHOR (ICCV 2025): material errors, misalignment, outliers"),
}
"""Preset name → `Preset`."""


class _Streams:
    """One generator per stage, children of `SeedSequence([seed, sample_id])`, made on demand."""

    def __init__(self, seed: int, sample_id: int) -> None:
        for name, value in (("seed", seed), ("sample_id", sample_id)):
            if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < 0:
                raise ValueError(f"{name}: expected a non-negative integer, got {value!r}")
        self._root = np.random.SeedSequence([int(seed), int(sample_id)])
        self._made: dict[str, np.random.Generator] = {}

    def __getitem__(self, stage: str) -> np.random.Generator:
        if stage not in self._made:
            # Equivalent to SeedSequence.spawn(): child i has spawn_key (i,).
            child = np.random.SeedSequence(self._root.entropy, spawn_key=(STREAMS[stage],))
            self._made[stage] = np.random.default_rng(child)
        return self._made[stage]


def _resolve(preset: str, components: Iterable[str] | None) -> tuple[Preset, tuple[str, ...]]:
    if preset not in PRESETS:
        raise ValueError(f"unknown preset {preset!r}; known: {', '.join(PRESETS)}")
    p = PRESETS[preset]
    if components is None:
        return p, p.components
    comps = tuple(components)
    unknown = sorted(set(comps) - set(ALL_COMPONENTS))
    if unknown:
        raise ValueError(f"components: unknown {unknown}; choose from {list(ALL_COMPONENTS)}")
    if p.base.startswith("baseline:") and comps:
        raise ValueError(f"preset {preset!r} is a complete public simulation; components= applies to ideal, physical and depthor++")
    return p, tuple(c for c in ALL_COMPONENTS if c in comps)  # canonical order


def describe(profile: SensorProfile, preset: str, components: Iterable[str] | None = None) -> str:
    """Readable text of exactly what `simulate` will do (stored as shard provenance)."""
    return _plan(profile, preset, None if components is None else frozenset(components))[2]


@lru_cache(maxsize=256)
def _plan(profile: SensorProfile, preset: str, components: frozenset[str] | None) -> tuple[Preset, tuple, str]:
    """(preset, ordered stages, description) for one configuration, built once and reused."""
    p, comps = _resolve(preset, components)
    stages = tuple(sorted((build_component(c, profile) for c in comps), key=lambda c: c.order))
    parts = [f"profile={profile.name} (sha256 {profile.sha256[:12]})", f"preset={preset}", f"base={p.base}"]
    parts.append("components=[" + ", ".join(repr(c) for c in sorted(stages, key=lambda c: ALL_COMPONENTS.index(c.name))) + "]")
    return p, stages, "; ".join(parts)


def simulate(frame: Frame, profile: SensorProfile | str, seed: int = 0, preset: str = "depthor++",
             components: Iterable[str] | None = None, *, sample_id: int = 0,
             keep_histogram: bool = True, physics: str = "gt", scene: Any = None,
             transient_spp: int = 4096) -> Measurement:
    """Simulate one dToF frame.

    Args:
        frame: ground truth (planar depth in metres).
        profile: a `SensorProfile` or a shipped name / TOML path.
        seed, sample_id: the root seed and the sample's index; the generator is
            `SeedSequence([seed, sample_id])` (seed 0 is a seed).
        preset: one of `PRESETS`; `components` (subset of {"od", "sr", "ce", "ra"}) overrides
            which realism components run on top of it.
        keep_histogram: keep the (rows, cols, bins) photon counts in the result.
        physics: "gt" traces sub-rays against the GT depth; "transient" renders per-zone time
            histograms with mitransient from `scene` (Mitsuba scene or XML path), so mirrors and
            glass produce real multipath, then applies the same pulse/ambient/Poisson/peaks.
    """
    if not isinstance(frame, Frame):
        raise TypeError(f"frame: expected a dtofsim.Frame, got {type(frame).__name__}")
    prof = load_profile(profile) if isinstance(profile, str) else profile
    base, stages, text = _plan(prof, preset, None if components is None else frozenset(components))
    rngs = _Streams(seed, sample_id)
    config = text + f"; seed={int(seed)}; sample_id={int(sample_id)}; physics={physics}"
    if base.base.startswith("baseline:"):
        from .baselines import BASELINES

        name = base.base.split(":", 1)[1]
        m = BASELINES[name](frame, prof, rngs["baseline"], keep_histogram=keep_histogram)
        m.config = config
        return m
    if physics not in ("gt", "transient"):
        raise ValueError(f"physics: expected 'gt' or 'transient', got {physics!r}")
    rotation = rotation_matrix(prof.extrinsics.rotation_deg)
    translation = np.asarray(prof.extrinsics.translation_m, np.float64)
    nominal = _nominal_rays(prof, 1 if base.base == "ideal" else None)
    ctx = SimContext(frame, prof, nominal, rotation, translation)
    ray_kwargs: dict[str, Any] = {}
    for c in stages:
        ray_kwargs.update(c.perturb_rays(ctx, rngs[c.name]))
    rays = zone_rays(prof, samples=1 if base.base == "ideal" else None, **ray_kwargs) if ray_kwargs else nominal
    samples = sample_zones(frame, prof, rays, rotation, translation)
    if base.base == "ideal":
        state = ideal_returns(samples, prof)
    elif physics == "transient":
        if scene is None:
            raise ValueError("physics='transient' needs scene= (a Mitsuba scene or an XML path)")
        from ..renderers.transient import zone_transients

        tr = zone_transients(scene, prof, spp=transient_spp, seed=int(seed) * 1_000_003 + int(sample_id),
                             width=frame.width, height=frame.height, intrinsics=frame.intrinsics)
        ctx.physics_multipath = True
        state = measure_from_transients(tr, samples, prof, rngs["physics"], keep_histogram)
    else:
        state = histogram_returns(samples, prof, rngs["physics"], keep_histogram)
    proj_rot, proj_t = rotation, translation
    for c in stages:
        pert = c.perturb_extrinsics(ctx, rngs[c.name])
        if pert is not None:
            proj_rot, proj_t = pert
    for c in stages:
        if c.order < 40:
            c.apply(state, ctx, rngs[c.name])
    _project(state, ctx, proj_rot, proj_t)
    for c in stages:
        if c.order >= 40:
            c.apply(state, ctx, rngs[c.name])
    return _to_measurement(state, prof, frame, config)


@lru_cache(maxsize=32)
def _nominal_rays(profile: SensorProfile, samples: int | None) -> ZoneRays:
    return zone_rays(profile, samples=samples)


def _project(state: ZoneState, ctx: SimContext, rotation: np.ndarray, translation: np.ndarray) -> None:
    """Each zone reports its range along its nominal centre ray; express that point in the RGB
    camera (planar depth) and find its pixel."""
    centre = ctx.rays.centre.reshape(-1, 3)
    pts = (centre * state.range_m[:, None]) @ rotation.T + translation
    # Where there is no return, still place the zone's pixel (at 1 m) so uv is always defined.
    unit = centre @ rotation.T + translation
    pts = np.where(np.isfinite(state.range_m)[:, None], pts, unit)
    uv, z = project(pts, ctx.frame.intrinsics)
    state.uv = uv
    state.depth_m = np.where(state.valid & np.isfinite(state.range_m), z, np.nan)
    bad = state.valid & ~(state.depth_m > 0)
    if bad.any():  # behind the camera: cannot be used
        state.invalidate(bad, L.OUTSIDE_FOV)


def _to_measurement(state: ZoneState, prof: SensorProfile, frame: Frame, config: str) -> Measurement:
    r, c = prof.rows, prof.cols
    f32 = np.float32
    valid = state.valid & np.isfinite(state.range_m)
    assert state.depth_m is not None and state.uv is not None
    hist = None if state.histogram is None else state.histogram.reshape(r, c, -1).astype(f32)
    return Measurement(
        depth=np.where(valid, state.depth_m, np.nan).astype(f32).reshape(r, c),
        range=np.where(valid, state.range_m, np.nan).astype(f32).reshape(r, c),
        valid=valid.reshape(r, c),
        label=state.label.astype(np.uint8).reshape(r, c),
        uv=state.uv.astype(f32).reshape(r, c, 2),
        sigma=np.where(valid, state.sigma_m, np.nan).astype(f32).reshape(r, c),
        signal=np.nan_to_num(state.signal, nan=0.0).astype(f32).reshape(r, c),
        ambient=state.ambient.astype(f32).reshape(r, c),
        targets=state.targets_m.astype(f32).reshape(r, c, -1),
        image_shape=frame.shape,
        histogram=hist,
        config=config,
    )
