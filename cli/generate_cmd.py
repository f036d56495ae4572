"""`dtofsim generate`: build HDF5 training shards from a source and a sensor profile."""

from __future__ import annotations

import shlex
import sys

import click

from .options import parse_components, parse_resolution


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
@click.option("--sensor", required=True, help="sensor profile: a shipped name (dtofsim sensors list) or a TOML path.")
@click.option("--source", required=True,
              help="procedural | synthetic | scene:PATH | a dataset name of datasets.toml.")
@click.option("--frames", type=int, required=True, help="number of frames to generate.")
@click.option("--seed", type=int, required=True, help="root seed; frame i uses SeedSequence([seed, i]).")
@click.option("--out", "out_dir", type=click.Path(file_okay=False), required=True, help="output directory (shards + manifest.json).")
@click.option("--resolution", callback=parse_resolution, default=None,
              help="WxH of the frames [default: 640x480 for rendered sources, native for datasets].")
@click.option("--shard-size", type=int, default=32, show_default=True, help="frames per shard file.")
@click.option("--workers", type=int, default=1, show_default=True, help="parallel processes (local) or CPUs of a local Ray.")
@click.option("--engine", type=click.Choice(["local", "ray"]), default="local", show_default=True,
              help="local process pool, or one Ray task per shard.")
@click.option("--address", default=None, help="Ray cluster address (with --engine ray); default starts a local Ray.")
@click.option("--preset", default=None, help="simulation preset (dtofsim simulate --help lists them) [default: depthor++].")
@click.option("--components", callback=parse_components, default=None,
              help="realism components on top of physics, e.g. od,sr,ce,ra ('none' for physics only); excludes --preset.")
@click.option("--datasets-file", type=click.Path(dir_okay=False), default=None, help="datasets TOML for dataset sources.")
@click.option("--resume", is_flag=True, help="finish an interrupted job in --out: keep verified shards, redo the rest.")
@click.option("--compression", type=click.Choice(["blosc-lz4", "blosc-zstd", "gzip", "lzf", "none"]),
              default="blosc-lz4", show_default=True, help="HDF5 filter for image-sized datasets.")
@click.option("--no-histogram", is_flag=True, help="do not store per-zone histograms (zone_hist).")
@click.option("--spp", type=int, default=None, help="samples per pixel for rendered sources [default: the renderer's].")
@click.option("--quiet", "-q", is_flag=True, help="no progress output.")
def generate(sensor, source, frames, seed, out_dir, resolution, shard_size, workers, engine, address, preset,
             components, datasets_file, resume, compression, no_histogram, spp, quiet) -> None:
    """Simulate a sensor over a source and write HDF5 shards (docs/SHARDS.md)."""
    from dtofsim.generate.job import GenerateSpec, ResumeError, run_generate, summary

    if preset is not None and components is not None:
        raise click.UsageError("--preset and --components are exclusive: --components selects the realism "
                               "components on top of the physical model of the default preset")
    if address is not None and engine != "ray":
        raise click.UsageError("--address needs --engine ray")
    try:
        spec = GenerateSpec(
            sensor=sensor, source=source, frames=frames, seed=seed, shard_size=shard_size, resolution=resolution,
            preset=preset or "depthor++", components=components, datasets_file=datasets_file,
            compression=compression, keep_histogram=not no_histogram, spp=spp,
        )
        command = _command_line(click.get_current_context())
        man = run_generate(spec, out_dir, workers=workers, engine=engine, address=address, resume=resume,
                           command=command, progress=not quiet)
    except (ValueError, OSError, ResumeError, NotImplementedError) as exc:  # OSError: disk full, unwritable --out
        raise click.ClickException(str(exc)) from exc
    click.echo(summary(man))
