"""`dtofsim export DIR --format zju-l5 --out OUT`: shards → the layout existing models train on."""

from __future__ import annotations

import shlex
import sys
from pathlib import Path

import click

from .options import library_error


@click.command(context_settings={"help_option_names": ["-h", "--help"]})
@click.argument("directory", type=click.Path(exists=True, file_okay=False))
@click.option("--format", "fmt", type=click.Choice(["zju-l5"]), required=True,
              help="target layout: zju-l5 = one HDF5 per frame (rgb, depth, hist_data, fr, mask) + data.json, "
                   "as DELTAR, DEPTHOR and CFPNet read it; needs an 8×8 sensor.")
@click.option("--out", "out_dir", type=click.Path(file_okay=False), required=True,
              help="output folder (new, or without a data.json).")
@click.option("--split", default="train=0.9", show_default=True,
              help="name=fraction list in frame order, e.g. train=0.8,val=0.1,test=0.1; the rest goes to test.")
@click.option("--quiet", "-q", is_flag=True, help="no progress output.")
def export(directory: str, fmt: str, out_dir: str, split: str, quiet: bool) -> None:
    """Export the finished frames of shard DIRECTORY to another dataset layout."""
    from dtofsim.export.zju_l5 import datasets_toml, export_zju_l5
    from dtofsim.progress import Progress
    from dtofsim.shards.manifest import Manifest
    from dtofsim.shards.schema import SchemaError

    command = shlex.join(["dtofsim", *sys.argv[1:]]) if "export" in sys.argv[1:] else ""
    try:
        total = Manifest.load(Path(directory)).frames_done
        bar = Progress(total, enabled=not quiet, desc="export")
        try:
            report = export_zju_l5(directory, out_dir, split=split, command=command, on_frame=bar.update)
        finally:
            bar.close()
    except (ValueError, FileNotFoundError, SchemaError) as exc:
        raise library_error(exc, {"split": "--split", "out_dir": "--out"}) from exc
    splits = ", ".join(f"{k} {v}" for k, v in report.splits.items())
    click.echo(f"wrote {report.frames} frames ({splits}) to {out_dir} [{fmt}]")
    if report.resized_from:
        w, h = report.resized_from[0]
        click.echo(f"  {len(report.resized_from)} frame(s) resized from {w}x{h} to 640x480 (boxes scaled with them)")
    note = report.intrinsics_note()
    if note:
        click.echo(f"warning: {note}", err=True)
    click.echo("read it back with this datasets.toml entry:\n" + datasets_toml(report))
