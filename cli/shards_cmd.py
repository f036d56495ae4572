"""`dtofsim shards verify|info|convert DIR`: check a shard directory, summarise it, or copy it with another filter."""

from __future__ import annotations

import json

import click

from .options import RegistryChoice, compressions, library_error


class ShardLocation(click.ParamType):
    """A shard directory that exists, or an object store's URL (checked when it is read)."""

    name = "DIR|URL"

    def convert(self, value, param, ctx):
        if "://" in str(value):
            return str(value)
        return click.Path(exists=True, file_okay=False).convert(value, param, ctx)


@click.group(context_settings={"help_option_names": ["-h", "--help"]})
def shards() -> None:
    """Inspect shard directories written by `dtofsim generate`."""


@shards.command()
@click.argument("directory", type=ShardLocation())
@click.option("--quick", is_flag=True, help="check sizes and file checksums only, not the array checksums.")
@click.option("--json", "as_json", is_flag=True, help="print the report as JSON.")
def verify(directory: str, quick: bool, as_json: bool) -> None:
    """Check every shard in DIRECTORY (a folder or an object store's URL) against manifest.json and
    the schema; exit 1 on any problem.

    Names each missing, truncated, corrupt, foreign or unfinished file.
    """
    from dtofsim.shards.integrity import report_dict
    from dtofsim.shards.integrity import verify as run_verify

    try:
        report = run_verify(directory, deep=not quick)
    except ValueError as exc:  # a malformed URL, a missing extra (dtofsim.shards.store.StoreError)
        raise click.ClickException(str(exc)) from exc
    if as_json:
        click.echo(json.dumps(report_dict(report), indent=2))
    else:
        for warning in report.warnings:
            click.echo(f"warning: {warning}", err=True)
        for problem in report.problems:
            click.echo(str(problem))
        if not report.ok:  # the verdict as the one-line error every command ends with (exit 1)
            raise click.ClickException(f"{directory}: {report.checked} shard(s) checked, "
                                       f"{len(report.problems)} problem(s)")
        click.echo(f"{directory}: {report.checked} shard(s) checked, ok")
    if not report.ok:
        raise SystemExit(1)


@shards.command()
@click.argument("directory", type=ShardLocation())
@click.option("--json", "as_json", is_flag=True, help="print the summary as JSON.")
def info(directory: str, as_json: bool) -> None:
    """Summarise DIRECTORY (a folder or an object store's URL): frames, sensor, preset, sizes and
    per-frame shapes.

    Counts the frames of the listed shards that exist, have their recorded size and open as this
    job's shards; exits 1 naming the others (`shards verify` also checks every checksum)."""
    from dtofsim.shards.integrity import info as run_info

    try:
        summary = run_info(directory)
    except (FileNotFoundError, ValueError) as exc:
        raise click.ClickException(str(exc)) from exc
    problems = summary["problems"]
    if as_json:
        click.echo(json.dumps(summary, indent=2))
        if problems:
            raise SystemExit(1)
        return
    mb = summary["bytes"] / 1e6
    click.echo(f"{summary['directory']}: {summary['frames_done']}/{summary['frames_total']} frames in "
               f"{summary['shards_done']}/{summary['shards_total']} shards{'' if summary['complete'] else ' (incomplete)'}")
    click.echo(f"  sensor {summary['sensor']}, source {summary['source']}, preset {summary['preset']}"
               + (f", components {','.join(summary['components']) or 'none'}" if summary["components"] is not None else "")
               + f", seed {summary['seed']}")
    per = summary["bytes_per_frame"]
    click.echo(f"  {mb:.1f} MB ({summary['compression']})" + (f", {per / 1e3:.0f} kB/frame" if per else ""))
    for name, d in summary.get("datasets", {}).items():
        click.echo(f"  {name:<13} {d['dtype']:<8} {tuple(d['shape_per_frame'])}")
    click.echo(f"  checked: {summary['checked']}")
    if problems:
        for problem in problems:
            click.echo(f"  {problem}")
        raise click.ClickException(f"{directory}: {len(problems)} listed shard(s) not counted: "
                                   + "; ".join(problems[:3]) + ("; ..." if len(problems) > 3 else ""))


@shards.command()
@click.argument("directory", type=click.Path(exists=True, file_okay=False))
@click.option("--compression", type=RegistryChoice(compressions), required=True,
              help="HDF5 filter of the copy: gzip opens in HDFView, MATLAB, h5dump and plain h5py without hdf5plugin.")
@click.option("--out", "out_dir", type=click.Path(file_okay=False), required=True,
              help="new directory for the converted shards and their manifest.")
def convert(directory: str, compression: str, out_dir: str) -> None:
    """Copy the shards of DIRECTORY with another compression filter (same arrays, new manifest)."""
    import shlex
    import sys

    from dtofsim.shards.convert import convert_shards
    from dtofsim.shards.schema import SchemaError

    command = shlex.join(["dtofsim", *sys.argv[1:]]) if "convert" in sys.argv[1:] else ""
    try:
        man = convert_shards(directory, out_dir, compression, command=command)
    except (FileNotFoundError, ValueError, SchemaError) as exc:
        raise library_error(exc, {"out_dir": "--out"}) from exc
    size = sum(r.bytes for r in man.shards.values())
    click.echo(f"{out_dir}: {len(man.shards)} shard(s), {man.frames_done} frames, {size / 1e6:.1f} MB ({compression}); "
               f"check with `dtofsim shards verify {out_dir}`")
