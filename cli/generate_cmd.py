"""`dtofsim generate`: build HDF5 training shards from a source and a sensor profile."""

from __future__ import annotations

import shlex
import sys
from pathlib import Path
from typing import Any

import click
from click.core import ParameterSource

from .options import (
    Components,
    FiniteFloat,
    RegistryChoice,
    Resolution,
    Seed,
    compressions,
    engines,
    flag_message,
    library_error,
)

VIEW_MODES = ("fixed", "jitter", "random")

FLAGS = {name: "--" + name.replace("_", "-") for name in (
    "source", "frames", "seed", "shard_size", "resolution", "spp", "physics", "transient_spp", "views", "units_to_m",
    "engine", "workers", "resume")} | {"out_dir": "--out"}
"""The library's parameter names (GenerateSpec, run_generate, in its error messages) → this command's options."""


def _merge_config(ctx: click.Context, path: str) -> dict[str, Any]:
    """The options of the job file at `path`, each converted and checked as its flag would be, with
    the flags given on the command line taking precedence."""
    from dtofsim.generate.jobfile import load_job_file

    params = {p.name: p for p in ctx.command.params if isinstance(p, click.Option) and p.name not in (None, "config")}
    key_of = {name: "out" if name == "out_dir" else name for name in params}
    try:
        data = load_job_file(path, set(key_of.values()))
    except (ValueError, FileNotFoundError) as exc:
        raise click.UsageError(flag_message(exc, {"path": "--config"})) from exc
    given = {name for name in params
             if ctx.get_parameter_source(name) in (ParameterSource.COMMANDLINE, ParameterSource.ENVIRONMENT)}
    if path.endswith(".json") and "out" in data and "out_dir" not in given:
        # a manifest is a file anyone may hand over: its folder must not choose where we write
        raise click.UsageError(f"{path}: resolved_job.out is {str(data['out'])[:200]!r}; an output folder "
                               "taken from a manifest is not used: give --out")
    values = dict(ctx.params)
    for name, param in params.items():
        key = key_of[name]
        if key not in data or ctx.get_parameter_source(name) in (ParameterSource.COMMANDLINE, ParameterSource.ENVIRONMENT):
            continue
        raw = data[key]
        expected = _toml_type_error(param, raw)
        if expected is not None:
            raise click.UsageError(f"{path}: key {key!r} must be {expected}, got {_show(raw)}")
        if key == "resolution" and isinstance(raw, list):
            raw = "x".join(str(v) for v in raw)
        elif key == "components" and isinstance(raw, list):
            raw = ",".join(str(v) for v in raw) or "none"
        try:
            values[name] = param.process_value(ctx, raw)
        except click.BadParameter as exc:
            raise click.UsageError(f"{path}: key {key!r}: {exc.message}") from exc
    return values


def _show(raw: Any) -> str:
    """A job-file value as TOML would spell it, with its type (`"2"` is a string, `2.5` a float)."""
    kind = {bool: "a boolean", int: "an integer", float: "a number", str: "a string", list: "a list"}.get(type(raw))
    text = repr(raw) if not isinstance(raw, bool) else str(raw).lower()
    return f"{text[:200]} ({kind or type(raw).__name__})"


def _toml_type_error(param: click.Parameter, raw: Any) -> str | None:
    """What a job-file value must be when `raw` has the wrong TOML type for `param`, else None.

    A job file holds typed values: `frames = "2"`, `frames = 2.5`, `spp = true` or `workers = [1]`
    are refused, not converted the way a command-line string is (issue 19 §2)."""
    t = param.type
    if raw is None:  # JSON null in a manifest's resolved_job: the option was not set
        return None
    if getattr(param, "is_flag", False):
        return None if isinstance(raw, bool) else "true or false"
    if isinstance(t, Resolution):
        ok = (isinstance(raw, str) or (isinstance(raw, list) and len(raw) == 2 and
                                       all(isinstance(v, int) and not isinstance(v, bool) for v in raw)))
        return None if ok else 'a "WxH" string or a list [W, H] of two integers'
    if isinstance(t, Components):
        ok = isinstance(raw, list) and all(isinstance(v, str) for v in raw)
        return None if ok else 'a list of component names such as ["od", "sr"] ([] for physics only)'
    if isinstance(t, click.types.IntParamType):
        return None if isinstance(raw, int) and not isinstance(raw, bool) else "an integer"
    if isinstance(t, click.types.FloatParamType):
        return None if isinstance(raw, int | float) and not isinstance(raw, bool) else "a number"
    return None if isinstance(raw, str) else "a string"


def _command_line(ctx: click.Context) -> str:
    """The command as typed (from argv), or rebuilt from the parsed options when called in-process."""
    if "generate" in sys.argv[1:]:
        return shlex.join(["dtofsim", *sys.argv[sys.argv.index("generate", 1):]])
    parts = ["dtofsim", "generate"]
    for key, value in sorted(ctx.params.items()):
        if value is None or value is False:
            continue
        opt = "--" + ("out" if key == "out_dir" else key.replace("_", "-"))
        if value is True:
            parts.append(opt)
        elif isinstance(value, tuple) and key == "resolution":
            parts += [opt, f"{value[0]}x{value[1]}"]
        elif isinstance(value, tuple):
            parts += [opt, ",".join(value) or "none"]
        else:
            parts += [opt, str(value)]
    return shlex.join(parts)


@click.command(context_settings={"help_option_names": ["-h", "--help"]})
@click.option("--config", "config", type=click.Path(dir_okay=False), default=None,
              help="job file (TOML) holding any of these options as keys (shard_size = 8, ...), or a shard "
                   "directory's manifest.json to rerun its stored job; flags given here override it.")
@click.option("--sensor", default=None, help="sensor profile: a shipped name (dtofsim sensors list) or a TOML path. [required]")
@click.option("--source", default=None,
              help="procedural | synthetic | scene:PATH | a dataset name of datasets.toml. [required]")
@click.option("--frames", type=click.IntRange(min=1), default=None, help="number of frames to generate. [required]")
@click.option("--seed", type=Seed(), default=None, help="root seed; frame i uses SeedSequence([seed, i]). [required]")
@click.option("--out", "out_dir", type=click.Path(file_okay=False), default=None,
              help="output directory (shards + manifest.json), or an object store's URL such as s3://BUCKET/PREFIX "
                   "(needs dtofsim[s3]; README \"Clusters and object stores\"). [required]")
@click.option("--resolution", type=Resolution(), default=None,
              help="WxH of the frames [default: 640x480 for rendered sources, native for datasets].")
@click.option("--shard-size", type=click.IntRange(min=1), default=32, show_default=True, help="frames per shard file.")
@click.option("--workers", type=click.IntRange(min=1), default=1, show_default=True,
              help="parallel processes (local) or CPUs of a local Ray.")
@click.option("--engine", type=RegistryChoice(engines), default="local", show_default=True,
              help="local process pool, or one Ray task per shard.")
@click.option("--address", default=None, help="Ray cluster address (with --engine ray); default starts a local Ray.")
@click.option("--preset", default=None, help="simulation preset (dtofsim simulate --help lists them) [default: depthor++].")
@click.option("--components", type=Components(), default=None,
              help="realism components on top of physics, e.g. od,sr,ce,ra ('none' for physics only); excludes --preset.")
@click.option("--datasets-file", type=click.Path(exists=True, dir_okay=False), default=None,
              help="datasets TOML for dataset sources.")
@click.option("--resume", is_flag=True, help="finish an interrupted job in --out: keep verified shards, redo the rest.")
@click.option("--compression", type=RegistryChoice(compressions),
              default="blosc-lz4", show_default=True, help="HDF5 filter for image-sized datasets.")
@click.option("--no-histogram", is_flag=True, help="do not store per-zone histograms (zone_hist).")
@click.option("--spp", type=click.IntRange(min=1), default=None,
              help="samples per pixel for rendered sources [default: the renderer's].")
@click.option("--views", type=click.Choice(VIEW_MODES), default="fixed", show_default=True,
              help="camera of scene:PATH frames: fixed = the scene's own camera; jitter = near it; random = anywhere "
                   "inside the scene's bounds, looking at geometry, clear of surfaces; seeded per frame.")
@click.option("--units-to-m", type=FiniteFloat(min=0, min_open=True), default=1.0, show_default=True,
              help="scene:PATH units in metres (0.001 for the mitsuba-data Cornell box, in millimetres).")
@click.option("--quiet", "-q", is_flag=True, help="no progress output.")
def generate(config, sensor, source, frames, seed, out_dir, resolution, shard_size, workers, engine, address, preset,
             components, datasets_file, resume, compression, no_histogram, spp, views, units_to_m, quiet) -> None:
    """Simulate a sensor over a source and write HDF5 shards (docs/SHARDS.md); all options may come
    from a job file (--config, README "Job files")."""
    from dtofsim.generate.job import GenerateSpec, ResumeError, run_generate, summary
    from dtofsim.generate.jobfile import canonical_command, resolved_job
    from dtofsim.shards.store import is_url

    ctx = click.get_current_context()
    resolved_from_file = config is not None
    values = dict(ctx.params)
    if config is not None:
        values = _merge_config(ctx, config)
        (sensor, source, frames, seed, out_dir, resolution, shard_size, workers, engine, address, preset, components,
         datasets_file, resume, compression, no_histogram, spp, views, units_to_m, quiet) = (
            values[k] for k in ("sensor", "source", "frames", "seed", "out_dir", "resolution", "shard_size", "workers",
                                "engine", "address", "preset", "components", "datasets_file", "resume", "compression",
                                "no_histogram", "spp", "views", "units_to_m", "quiet"))
    for name, value in (("sensor", sensor), ("source", source), ("frames", frames), ("seed", seed), ("out", out_dir)):
        if value is None:
            where = f" or as `{name}` in {config}" if config else " (or in a job file given with --config)"
            raise click.UsageError(f"missing option --{name}: give it on the command line{where}")

    if config is not None and ctx.get_parameter_source("out_dir") not in (
            ParameterSource.COMMANDLINE, ParameterSource.ENVIRONMENT):
        # the folder comes from the job file (relative to the file's own folder): say so before writing
        shown = out_dir if is_url(out_dir) else Path(out_dir).resolve()
        click.echo(f"dtofsim generate: writing to {shown} (`out` in {config})", err=True)
    if preset is not None and components is not None:
        raise click.UsageError("--preset and --components are exclusive: --components selects the realism "
                               "components on top of the physical model of the default preset")
    if address is not None and engine != "ray":
        raise click.UsageError("--address needs --engine ray")
    try:
        spec = GenerateSpec(
            sensor=sensor, source=source, frames=frames, seed=seed, shard_size=shard_size, resolution=resolution,
            preset="depthor++" if preset is None else preset, components=components, datasets_file=datasets_file,
            compression=compression, keep_histogram=not no_histogram, spp=spp, views=views, units_to_m=units_to_m,
        )
        job = resolved_job(values)
        # a job-file run records its canonical command, so rerunning the stored job writes the same bytes
        command = canonical_command(job) if resolved_from_file else _command_line(ctx)
        man = run_generate(spec, out_dir, workers=workers, engine=engine, address=address, resume=resume,
                           command=command, progress=not quiet, resolved_job=job)
    except (ValueError, OSError, ResumeError, NotImplementedError) as exc:  # OSError: disk full, unwritable --out
        raise library_error(exc, FLAGS) from exc
    click.echo(summary(man))
