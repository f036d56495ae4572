"""`simulate(frame, profile, seed, preset, components)`: ground truth → one dToF `Measurement`.

Stages (one direction): `od` perturbs the sampled iFoV → physics (histogram peak returns, or the
exact GT for `ideal`) → `sr` and `ra` edit the returns → projection into the RGB camera through
the extrinsics (perturbed by physical `ce`) → `ce` shifts the background. Each stage draws from
its own child of `SeedSequence([seed, sample_id])`, so switching one component on or off never
changes the random draws of another: ablations differ only in what they switch.
"""

from __future__ import annotations

from collections.abc import Iterable
from functools import lru_cache
from typing import Any

import numpy as np

from .. import labels as L
from ..frame import Frame
from ..measurement import Measurement
from ..profile import SensorProfile, load_profile
from ..seedstreams import SampleStreams
from .arrays import nan_to
from .baselines import BASELINES
from .components.base import Stage, build_component
from .conditions import Conditions, draw_conditions
from .firmware import describe_firmware, to_reported
from .geometry import ZoneRays, project, rotation_matrix, zone_rays
from .histogram import describe_histogram
from .noise import describe_noise
from .physics import histogram_returns, ideal_returns, measure_from_transients, sample_zones
from .presets import PRESETS, Preset, resolve
from .state import SimContext, ZoneState

__all__ = ["PRESETS", "Preset", "describe", "resolve", "simulate"]


def describe(profile: SensorProfile, preset: str, components: Iterable[str] | None = None) -> str:
    """Readable text of exactly what `simulate` will do (stored as shard provenance)."""
    return _plan(profile, preset, None if components is None else frozenset(components))[2]


@lru_cache(maxsize=256)
def _plan(profile: SensorProfile, preset: str, components: frozenset[str] | None) -> tuple[Preset, tuple, str]:
    """(preset, ordered stages, description) for one configuration, built once and reused."""
    p, comps = resolve(preset, components)
    built = [build_component(c, profile) for c in comps]  # the paper's order, for the text
    stages = tuple(sorted(built, key=lambda c: (c.stage, c.order)))  # the order they run in
    parts = [f"profile={profile.name} (sha256 {profile.sha256[:12]})", f"preset={preset}", f"base={p.base}"]
    parts.append("components=[" + ", ".join(repr(c) for c in built) + "]")
    if not p.is_baseline:  # the physics' realism terms (profile sections [noise], [firmware])
        parts.append(f"terms=[{describe_noise(profile)}, {describe_firmware(profile)}]")
        if describe_histogram(profile):  # histogram-sensor terms ([histogram], [photons]) where used
            parts.append(describe_histogram(profile))
    return p, stages, "; ".join(parts)


def simulate(frame: Frame, profile: SensorProfile | str, seed: int = 0, preset: str = "depthor++",
             components: Iterable[str] | None = None, *, sample_id: int = 0,
             keep_histogram: bool = True, physics: str = "gt",
             transients: np.ndarray | None = None, conditions: Conditions | None = None) -> Measurement:
    """Simulate one dToF frame.

    Args:
        frame: ground truth (planar depth in metres).
        profile: a `SensorProfile` or a shipped name / TOML path.
        seed, sample_id: the root seed and the sample's index; the generator is
            `SeedSequence([seed, sample_id])` (seed 0 is a seed).
        preset: one of `PRESETS`; `components` (subset of {"od", "sr", "ce", "ra"}) overrides
            which realism components run on top of it.
        keep_histogram: keep the (rows, cols, bins) photon counts in the result.
        physics: "gt" traces sub-rays against the GT depth; "transient" takes `transients`,
            per-zone time histograms rendered with multipath (mirrors and glass bounce light for
            real), and applies the same pulse/ambient/Poisson/peaks to them.
        transients: (rows, cols, bins) relative return energy per sensor bin, for
            physics="transient"; render them with `dtofsim.renderers.zone_transients(scene,
            profile, ...)` (the simulator itself never renders).
        conditions: the sequence's conditions (photon budget and ambient multipliers, noise
            floor, bias, motion since the previous frame); by default drawn from the profile's
            `[conditions]` for the sequence `sample_id // conditions.sequence_length`
            (`dtofsim.sim.conditions`). The physics presets use them; `ideal` and the baseline
            presets do not.
    """
    if not isinstance(frame, Frame):
        raise TypeError(f"frame: expected a dtofsim.Frame, got {type(frame).__name__}")
    prof = load_profile(profile) if isinstance(profile, str) else profile
    base, stages, text = _plan(prof, preset, None if components is None else frozenset(components))
    rngs = SampleStreams(seed, sample_id)
    config = text + f"; seed={int(seed)}; sample_id={int(sample_id)}; physics={physics}"
    if base.is_baseline:
        name = base.base.split(":", 1)[1]
        m = BASELINES[name](frame, prof, rngs["baseline"], keep_histogram=keep_histogram)
        m.config = config
        return m
    if physics not in ("gt", "transient"):
        raise ValueError(f"physics: expected 'gt' or 'transient', got {physics!r}")
    if (physics == "transient") != (transients is not None):
        raise ValueError("physics='transient' needs transients= (rows, cols, bins) zone histograms, "
                         "e.g. from dtofsim.renderers.zone_transients; physics='gt' takes none")
    rx, ry, rz = prof.extrinsics.rotation_deg
    rotation = _rotation((float(rx), float(ry), float(rz)))
    translation = np.asarray(prof.extrinsics.translation_m, np.float64)
    nominal = _nominal_rays(prof, 1 if base.base == "ideal" else None)
    ctx = SimContext(frame, prof, nominal, rotation, translation)
    ray_kwargs: dict[str, Any] = {}
    for c in stages:
        ray_kwargs.update(c.perturb_rays(ctx, rngs[c.name]))
    rays = zone_rays(prof, samples=1 if base.base == "ideal" else None, **ray_kwargs) if ray_kwargs else nominal
    samples = sample_zones(frame, prof, rays, rotation, translation)
    cond = None
    if base.base == "ideal":
        state = ideal_returns(samples, prof)
    else:
        cond = conditions if conditions is not None else draw_conditions(prof, seed, sample_id)
        zone_cos = _zone_cos(prof, nominal)
        if transients is not None:
            ctx.physics_multipath = True
            state = measure_from_transients(transients, samples, prof, rngs["physics"], keep_histogram, rngs["noise"],
                                            cond, zone_cos)
        else:
            state = histogram_returns(samples, prof, rngs["physics"], keep_histogram, rngs["noise"], cond, zone_cos)
    proj_rot, proj_t = rotation, translation
    for c in stages:
        pert = c.perturb_extrinsics(ctx, rngs[c.name])
        if pert is not None:
            proj_rot, proj_t = pert
    for c in stages:
        if c.stage is Stage.RETURNS:
            c.apply(state, ctx, rngs[c.name])
    _project(state, ctx, proj_rot, proj_t)
    for c in stages:
        if c.stage is Stage.PROJECTED:
            c.apply(state, ctx, rngs[c.name])
    to_reported(state, ctx)
    m = _to_measurement(state, prof, frame, config)
    m.conditions = None if cond is None else cond.resolved(prof)
    return m


@lru_cache(maxsize=32)
def _rotation(rotation_deg: tuple[float, float, float]) -> np.ndarray:
    """The profile's sensor rotation (the same every frame), made once."""
    r = rotation_matrix(rotation_deg)
    r.setflags(write=False)
    return r


@lru_cache(maxsize=32)
def _nominal_rays(profile: SensorProfile, samples: int | None) -> ZoneRays:
    return zone_rays(profile, samples=samples)


def _zone_cos(profile: SensorProfile, rays: ZoneRays) -> np.ndarray:
    """(Z,) cosine of each nominal zone centre ray to the sensor axis."""
    return np.abs(rays.centre.reshape(-1, 3)[:, 2])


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
    # What a zone stores is what the sensor reports: the primary target is the reported range,
    # a missing zone has no target at all.
    targets = np.where(valid[:, None], state.targets_m, np.nan)
    targets[:, 0] = np.where(valid, state.range_m, np.nan)
    hist = None if state.histogram is None else state.histogram.reshape(r, c, -1).astype(f32)
    return Measurement(
        depth=np.where(valid, state.depth_m, np.nan).astype(f32).reshape(r, c),
        range=np.where(valid, state.range_m, np.nan).astype(f32).reshape(r, c),
        valid=valid.reshape(r, c),
        label=state.label.astype(np.uint8).reshape(r, c),
        uv=state.uv.astype(f32).reshape(r, c, 2),
        sigma=np.where(valid, state.sigma_m, np.nan).astype(f32).reshape(r, c),
        signal=nan_to(state.signal, 0.0).astype(f32).reshape(r, c),
        ambient=state.ambient.astype(f32).reshape(r, c),
        targets=targets.astype(f32).reshape(r, c, -1),
        image_shape=frame.shape,
        histogram=hist,
        config=config,
    )
