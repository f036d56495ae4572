"""Ablation configuration (`dtofsim ablate CONFIG`): a strict TOML schema → `AblationConfig`.

An ablation answers "which part of the dToF simulation matters, for my sensor?" the way the
DEPTHOR++ ablation table does (paper §IV, docs/PHYSICS.md §8.5): every variant trains the same
model on the same ground-truth frames simulated differently, and all are scored on one test set.

Sections (every key is checked; an unknown key is an error naming the file and the key):

    [ablation]  name, sensor (profile name or TOML path), description, datasets_file
    [train]     source (procedural | synthetic | scene:PATH | dataset name), frames, val_frames,
                resolution ("WxH" or [W, H]), seed, shard_size, spp,
                simulate = "stored" (one shard set per variant, zones simulated at generation) |
                           "online" (one ground-truth shard set shared by all variants; each
                           variant re-simulates its zones from the stored GT when an item is
                           read: ~1/8 the disk for the paper's 8 variants, costs CPU per item)
    [test]      kind = "generated" | "dataset"
                generated: source, frames, resolution (default: train.resolution), seed, preset,
                           components, shard_size, spp, physics = "gt" | "transient",
                           transient_spp (physics "transient": zones from per-zone transients
                           rendered with mirrors and glass bouncing light, a simulation no
                           variant trains on; needs source procedural or scene:PATH)
                dataset:   dataset (a datasets.toml name), measurements = "simulate" | "recorded",
                           frames (optional cap), resolution, seed, preset, components, sensor
    [model]     config (tiny | small | large), prior (none | synthetic | shard)
    [budget]    steps, batch_size, lr, val_every, ckpt_every, eval_batch_size
    [run]       workers (runs at once), threads (torch threads per run), loader_workers
                (DataLoader processes per run), device, shard_cache, baselines
    seeds       list of training seeds (weights and sample order)
    [[variants]] name, preset, components (omitted: the preset's own), note

Train/test separation: the training frames of every variant come from `train.source` with root
seed `train.seed`; the test frames from the test source with `test.seed`. The same seeded source
with the same root seed would give the same frames, so that is refused here (and the frame seeds
are compared again after generation).
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from ..sim.presets import PRESETS, all_components, resolve
from ..sources import source_kind

__all__ = ["AblationConfig", "ConfigError", "TestSet", "Variant", "load_config", "parse_config"]



class ConfigError(ValueError):
    """A bad ablation config; the message names the file, the key and the value."""


@dataclass(frozen=True)
class Variant:
    """One row of the table: a training simulation (preset + enabled components)."""

    name: str
    preset: str
    components: tuple[str, ...] | None  # None: the preset's own components
    note: str = ""

    @property
    def slug(self) -> str:
        return slugify(self.name)

    def resolved_components(self) -> tuple[str, ...]:
        return resolve(self.preset, self.components)[1]

    def sim_label(self) -> str:
        """Short text of the simulation, e.g. "depthor++ [od,sr,ce]" or "deltar"."""
        return sim_label(self.preset, self.components)


@dataclass(frozen=True)
class TestSet:
    """The one test set every variant is scored on."""

    kind: str  # "generated" | "dataset"
    source: str  # the generate --source (a dataset name for kind "dataset")
    frames: int | None
    resolution: tuple[int, int] | None
    seed: int
    preset: str  # "recorded" for real measurements
    components: tuple[str, ...] | None
    sensor: str
    shard_size: int
    spp: int | None = None
    physics: str = "gt"  # "transient": zones from rendered transients (multipath), see module doc
    transient_spp: int = 1024

    @property
    def recorded(self) -> bool:
        return self.preset == "recorded"

    def sim_label(self) -> str:
        if self.recorded:
            return "recorded real-sensor zones"
        label = sim_label(self.preset, self.components)
        return label + (f", transient physics ({self.transient_spp} spp)" if self.physics == "transient" else "")


@dataclass(frozen=True)
class AblationConfig:
    """A validated ablation (see the module docstring for the keys)."""

    path: Path
    name: str
    description: str
    sensor: str
    datasets_file: str | None
    train_source: str
    train_frames: int
    val_frames: int
    train_resolution: tuple[int, int] | None
    train_seed: int
    train_shard_size: int
    train_spp: int | None
    test: TestSet
    model: str
    prior: str
    steps: int
    batch_size: int
    lr: float
    val_every: int
    ckpt_every: int
    eval_batch_size: int
    seeds: tuple[int, ...]
    variants: tuple[Variant, ...]
    train_simulate: str = "stored"
    workers: int = 1
    threads: int = 1
    loader_workers: int = 0
    device: str = "cpu"
    shard_cache: str | None = None
    baselines: bool = True
    raw: dict[str, Any] = field(default_factory=dict, compare=False, repr=False)


def slugify(name: str) -> str:
    """Folder-safe form of a variant name ("w/o RA+OD" → "w-o-ra-od")."""
    return re.sub(r"[^a-z0-9]+", "-", name.lower()).strip("-") or "variant"


def sim_label(preset: str, components: tuple[str, ...] | None) -> str:
    if preset in PRESETS and PRESETS[preset].is_baseline:
        return preset
    comps = resolve(preset, components)[1] if preset in PRESETS else tuple(components or ())
    return f"{preset} [{','.join(comps) or 'physics only'}]"


# ---------------------------------------------------------------------------------------------
# strict reading
# ---------------------------------------------------------------------------------------------


class _Section:
    """Typed getters over one TOML table that remember which keys were read."""

    def __init__(self, path: Path, name: str, table: Any) -> None:
        if not isinstance(table, dict):
            raise ConfigError(f"{path}: [{name}] must be a table, got {type(table).__name__}")
        self.path, self.name, self.table = path, name, table
        self.known: set[str] = set()

    def _where(self, key: str) -> str:
        return f"{self.path}: {self.name}.{key}"

    def get(self, key: str, types: tuple[type, ...], default: Any = ..., *, what: str = "") -> Any:
        self.known.add(key)
        if key not in self.table:
            if default is ...:
                raise ConfigError(f"{self._where(key)}: required key missing")
            return default
        value = self.table[key]
        if isinstance(value, bool) and bool not in types:
            raise ConfigError(f"{self._where(key)}: expected {what or _names(types)}, got {value!r}")
        if not isinstance(value, types):
            raise ConfigError(f"{self._where(key)}: expected {what or _names(types)}, got {value!r}")
        return value

    def integer(self, key: str, default: Any = ..., minimum: int = 0) -> Any:
        value = self.get(key, (int,), default)
        if value is not None and value is not default and value < minimum:
            raise ConfigError(f"{self._where(key)}: expected an integer >= {minimum}, got {value!r}")
        return value

    def choice(self, key: str, choices: tuple[str, ...], default: Any = ...) -> Any:
        value = self.get(key, (str,), default)
        if value is not default and value not in choices:
            raise ConfigError(f"{self._where(key)}: {value!r} is not one of {', '.join(choices)}")
        return value

    def resolution(self, key: str) -> tuple[int, int] | None:
        value = self.get(key, (str, list), None, what="'WxH' or [W, H]")
        if value is None:
            return None
        try:
            w, h = (int(v) for v in value.lower().split("x")) if isinstance(value, str) else value
            if isinstance(w, bool) or isinstance(h, bool) or int(w) != w or int(h) != h or w < 8 or h < 8:
                raise ValueError
        except (ValueError, TypeError):
            raise ConfigError(f"{self._where(key)}: expected 'WxH' or [W, H] with sizes >= 8, got {value!r}") from None
        return (int(w), int(h))

    def components(self, key: str) -> tuple[str, ...] | None:
        value = self.get(key, (list,), None, what="a list of component names")
        if value is None:
            return None
        bad = [c for c in value if c not in all_components()]
        if bad:
            raise ConfigError(f"{self._where(key)}: unknown component(s) {bad}; choose from {list(all_components())}")
        if len(set(value)) != len(value):
            raise ConfigError(f"{self._where(key)}: repeated component in {value!r}")
        return tuple(c for c in all_components() if c in value)

    def finish(self) -> None:
        unknown = sorted(set(self.table) - self.known)
        if unknown:
            raise ConfigError(f"{self.path}: [{self.name}] unknown key {unknown[0]!r} "
                              f"(known keys: {', '.join(sorted(self.known))})")


def _names(types: tuple[type, ...]) -> str:
    names = {int: "an integer", float: "a number", str: "a string", list: "a list", bool: "true/false", dict: "a table"}
    return " or ".join(names.get(t, t.__name__) for t in types)


def _preset(path: Path, where: str, preset: str, components: tuple[str, ...] | None, allow: tuple[str, ...] = ()) -> None:
    if preset in allow:
        if components:
            raise ConfigError(f"{path}: {where}.components: not allowed with preset {preset!r}")
        return
    if preset not in PRESETS:
        raise ConfigError(f"{path}: {where}.preset: unknown preset {preset!r}; known: {', '.join([*PRESETS, *allow])}")
    if PRESETS[preset].is_baseline and components is not None and components != ():
        raise ConfigError(f"{path}: {where}.components: preset {preset!r} is a complete public simulation; "
                          f"components apply only to ideal, physical and depthor++ (got {list(components)})")


def load_config(path: str | Path) -> AblationConfig:
    """Read and validate an ablation TOML file."""
    from ..tomlfile import read_toml

    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"{path}: no such ablation config")
    return parse_config(read_toml(path, "an ablation config", ConfigError), path)


def parse_config(data: dict[str, Any], path: str | Path = "<config>") -> AblationConfig:
    """Validate a parsed TOML document (see the module docstring)."""
    path = Path(path)
    top_known = {"ablation", "train", "test", "model", "budget", "run", "seeds", "variants"}
    unknown = sorted(set(data) - top_known)
    if unknown:
        raise ConfigError(f"{path}: unknown key {unknown[0]!r} at top level (known: {', '.join(sorted(top_known))})")
    for required in ("ablation", "train", "test", "variants", "seeds"):
        if required not in data:
            raise ConfigError(f"{path}: required section [{required}] missing")

    ab = _Section(path, "ablation", data["ablation"])
    name = ab.get("name", (str,))
    description = ab.get("description", (str,), "")
    sensor = ab.get("sensor", (str,))
    datasets_file = ab.get("datasets_file", (str,), None)
    ab.finish()
    if datasets_file is not None and not Path(datasets_file).is_absolute():
        datasets_file = str((path.parent / datasets_file).resolve())
    _check_sensor(path, "ablation.sensor", sensor)

    tr = _Section(path, "train", data["train"])
    train_source = _source(path, "train.source", tr.get("source", (str,)))
    train_frames = tr.integer("frames", minimum=1)
    val_frames = tr.integer("val_frames", 0)
    train_res = tr.resolution("resolution")
    train_seed = tr.integer("seed", 0)
    train_shard = tr.integer("shard_size", 32, minimum=1)
    train_spp = tr.integer("spp", None, minimum=1)
    train_sim = tr.choice("simulate", ("stored", "online"), "stored")
    tr.finish()

    test = _test(path, data["test"], sensor)
    if test.resolution is None and test.kind == "generated":  # same image size as training by default
        test = replace(test, resolution=train_res)
    if test.kind == "generated" and test.source == train_source and test.seed == train_seed \
            and source_kind(test.source)[1].seeded:
        raise ConfigError(f"{path}: test.seed = {test.seed} equals train.seed with the same source "
                          f"{train_source!r}: the test frames would be the training frames; choose another test.seed")

    md = _Section(path, "model", data.get("model", {}))
    from ..model.configs import CONFIGS

    model = md.choice("config", tuple(CONFIGS), "tiny")
    prior = md.choice("prior", ("none", "synthetic", "shard"), "synthetic")
    md.finish()

    bd = _Section(path, "budget", data.get("budget", {}))
    steps = bd.integer("steps", minimum=1)
    batch_size = bd.integer("batch_size", 4, minimum=1)
    lr = bd.get("lr", (float, int), 3e-4)
    if not lr > 0:
        raise ConfigError(f"{path}: budget.lr: expected a positive number, got {lr!r}")
    val_every = bd.integer("val_every", 0)
    ckpt_every = bd.integer("ckpt_every", 0)
    eval_batch = bd.integer("eval_batch_size", 4, minimum=1)
    bd.finish()
    if val_frames == 0 and val_every:
        raise ConfigError(f"{path}: budget.val_every = {val_every} but train.val_frames = 0 (nothing to validate on)")

    rn = _Section(path, "run", data.get("run", {}))
    workers = rn.integer("workers", 1, minimum=1)
    threads = rn.integer("threads", 1, minimum=1)
    loader_workers = rn.integer("loader_workers", 0)
    device = rn.get("device", (str,), "cpu")
    shard_cache = rn.get("shard_cache", (str,), None)
    baselines = rn.get("baselines", (bool,), True)
    rn.finish()
    if shard_cache is not None and not Path(shard_cache).expanduser().is_absolute():
        shard_cache = str((path.parent / Path(shard_cache).expanduser()).resolve())

    seeds = data["seeds"]
    if not isinstance(seeds, list) or not seeds or any(isinstance(s, bool) or not isinstance(s, int) or s < 0 for s in seeds):
        raise ConfigError(f"{path}: seeds: expected a non-empty list of non-negative integers, got {seeds!r}")
    if len(set(seeds)) != len(seeds):
        raise ConfigError(f"{path}: seeds: repeated seed in {seeds!r}")

    variants = _variants(path, data["variants"])
    return AblationConfig(
        path=path, name=name, description=description, sensor=sensor, datasets_file=datasets_file,
        train_source=train_source, train_frames=train_frames, val_frames=val_frames, train_resolution=train_res,
        train_seed=train_seed, train_shard_size=train_shard, train_spp=train_spp, test=test, model=model,
        prior=prior, steps=steps, batch_size=batch_size, lr=float(lr), val_every=val_every, ckpt_every=ckpt_every,
        eval_batch_size=eval_batch, seeds=tuple(seeds), variants=variants, train_simulate=train_sim,
        workers=workers, threads=threads, loader_workers=loader_workers,
        device=device, shard_cache=shard_cache, baselines=baselines, raw=data,
    )


def _check_sensor(path: Path, where: str, sensor: str) -> None:
    from ..profile import load_profile

    try:
        load_profile(sensor)
    except (ValueError, FileNotFoundError, KeyError) as exc:
        raise ConfigError(f"{path}: {where}: cannot load sensor profile {sensor!r} ({exc})") from exc


def _source(path: Path, where: str, source: str) -> str:
    if not source:
        raise ConfigError(f"{path}: {where}: empty")
    if source.startswith("scene:"):
        scene = Path(source[len("scene:"):]).expanduser()
        if not scene.is_absolute():
            scene = (path.parent / scene).resolve()
        return f"scene:{scene}"
    return source


def _test(path: Path, table: Any, sensor: str) -> TestSet:
    ts = _Section(path, "test", table)
    kind = ts.choice("kind", ("generated", "dataset"))
    if kind == "generated":
        source = _source(path, "test.source", ts.get("source", (str,)))
        frames = ts.integer("frames", minimum=1)
        measurements = "simulate"
    else:
        source = ts.get("dataset", (str,))
        frames = ts.integer("frames", None, minimum=1)
        measurements = ts.choice("measurements", ("simulate", "recorded"), "simulate")
    resolution = ts.resolution("resolution")
    seed = ts.integer("seed", 1000)
    shard_size = ts.integer("shard_size", 32, minimum=1)
    spp = ts.integer("spp", None, minimum=1)
    test_sensor = ts.get("sensor", (str,), sensor)
    physics = ts.choice("physics", ("gt", "transient"), "gt") if kind == "generated" else "gt"
    transient_spp = ts.integer("transient_spp", 1024, minimum=1)
    if physics == "transient" and not source_kind(source)[1].renders:
        raise ConfigError(f"{path}: test.physics = 'transient' renders the scene, so test.source must be "
                          f"procedural or scene:PATH, got {source!r}")
    if measurements == "recorded":
        preset = "recorded"
        if "preset" in ts.table or "components" in ts.table:
            raise ConfigError(f"{path}: test.preset/components: not allowed with measurements = 'recorded' "
                              "(the dataset's real zones are used, nothing is simulated)")
        components = None
    else:
        preset = ts.get("preset", (str,), "depthor++")
        components = ts.components("components")
        _preset(path, "test", preset, components)
    ts.finish()
    if test_sensor != sensor:
        _check_sensor(path, "test.sensor", test_sensor)
    return TestSet(kind=kind, source=source, frames=frames, resolution=resolution, seed=seed, preset=preset,
                   components=components, sensor=test_sensor, shard_size=shard_size, spp=spp, physics=physics,
                   transient_spp=transient_spp)


def _variants(path: Path, table: Any) -> tuple[Variant, ...]:
    if not isinstance(table, list) or not table:
        raise ConfigError(f"{path}: [[variants]]: expected at least one [[variants]] table")
    out: list[Variant] = []
    for i, entry in enumerate(table):
        vs = _Section(path, f"variants[{i}]", entry)
        name = vs.get("name", (str,))
        preset = vs.get("preset", (str,), "depthor++")
        components = vs.components("components")
        note = vs.get("note", (str,), "")
        vs.finish()
        if not name.strip():
            raise ConfigError(f"{path}: variants[{i}].name: empty")
        _preset(path, f"variants[{i}] ({name!r})", preset, components)
        out.append(Variant(name=name, preset=preset, components=components, note=note))
    names = [v.name for v in out]
    slugs = [v.slug for v in out]
    for i, (n, s) in enumerate(zip(names, slugs, strict=True)):
        if names.index(n) != i:
            raise ConfigError(f"{path}: variants[{i}].name: {n!r} is used twice")
        if slugs.index(s) != i:
            raise ConfigError(f"{path}: variants[{i}].name: {n!r} has the same folder name {s!r} as "
                              f"{names[slugs.index(s)]!r}; rename one")
    return tuple(out)
