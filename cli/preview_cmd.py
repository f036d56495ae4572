"""`dtofsim preview DIR --index I --out FILE.png`: one panel image of a stored frame."""

from __future__ import annotations

import click

from .options import frame_index, library_error


def _zone(ctx: click.Context, param: click.Parameter, value: str | None) -> tuple[int, int] | None:
    if value is None:
        return None
    try:
        r, c = (int(v) for v in value.split(","))
    except ValueError:
        raise click.BadParameter(f"expected ROW,COL such as 3,4, got {value!r}") from None
    return (r, c)


@click.command(context_settings={"help_option_names": ["-h", "--help"]})
@click.argument("directory", type=click.Path(exists=True, file_okay=False))
@click.option("--index", "-i", type=frame_index(negative=True), default=0, show_default=True, help="frame position in the directory (negative counts from the end).")
@click.option("--out", "out_path", type=click.Path(dir_okay=False), required=True, help="PNG file to write.")
@click.option("--zone", callback=_zone, default=None, help="ROW,COL of the zone whose histogram to show [default: first wrong zone, else the centre].")
def preview(directory: str, index: int, out_path: str, zone: tuple[int, int] | None) -> None:
    """Draw RGB + zone grid + points, GT depth, sparse depth, labels and one zone's histogram."""
    from dtofsim.preview import preview_index
    from dtofsim.shards.schema import SchemaError

    try:
        path = preview_index(directory, index, out_path, zone=zone)
    except (IndexError, ValueError, FileNotFoundError, SchemaError) as exc:
        raise library_error(exc, {"index": "--index", "zone": "--zone"}) from exc
    click.echo(str(path))
