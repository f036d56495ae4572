"""`dtofsim datasets list|show`: what `datasets.toml` names, and what one entry yields."""

from __future__ import annotations

import click
import numpy as np

from .options import frame_index

_FILE_OPT = click.option(
    "--datasets-file",
    "datasets_file",
    type=click.Path(dir_okay=False),
    default=None,
    help="datasets TOML to read (default: $DTOFSIM_DATASETS, ./datasets.toml, the repository's, then the installed one).",
)


def _fail(exc: Exception) -> None:
    raise click.ClickException(str(exc)) from exc


@click.group()
def datasets() -> None:
    """Named RGB-D datasets of datasets.toml (ground truth for simulation)."""


@datasets.command("list")
@_FILE_OPT
def list_(datasets_file: str | None) -> None:
    """List the entries: name, adapter, whether the root exists, root."""
    from dtofsim import datasets as ds

    try:
        file = ds.find_datasets_file(datasets_file)
        entries = ds.list_datasets(datasets_file)
    except ds.DatasetError as exc:
        _fail(exc)
    click.echo(f"# {file}")
    if not entries:
        click.echo("(no entries)")
    width = max((len(n) for n in entries), default=4)
    for name, e in entries.items():
        state = "ok" if e.root.is_dir() else "missing"
        click.echo(f"{name:<{width}}  {e.adapter:<9} {state:<8} {e.root}")


@datasets.command("show")
@click.argument("name")
@click.option("--index", "-i", type=frame_index(negative=True), default=0, show_default=True, help="item to load and summarise (negative counts from the end).")
@click.option("--no-load", is_flag=True, help="only print the entry and the item count; read no sample.")
@_FILE_OPT
def show(name: str, index: int, no_load: bool, datasets_file: str | None) -> None:
    """Show entry NAME with its settings, its item count and a summary of one frame."""
    from dtofsim import datasets as ds
    from dtofsim.materials import MATERIAL_NAMES

    try:
        e = ds.entry(name, datasets_file)
        click.echo(f"{name}  (adapter {e.adapter}, from {e.file})")
        click.echo(f"  root: {e.root}{'' if e.root.is_dir() else '  (missing)'}")
        for key, value in sorted(e.options.items()):
            if key not in ("adapter", "root") and value is not None:
                click.echo(f"  {key}: {value}")
        seq = ds.open(name, datasets_file)
        click.echo(f"  items: {len(seq)}; real measurements: {'yes' if seq.has_measurements else 'no'}")
        if no_load or len(seq) == 0:
            return
        f = seq[index]
    except (ds.DatasetError, IndexError) as exc:
        _fail(exc)
    valid = f.depth > 0
    click.echo(f"  item {index}: {f.source}")
    click.echo(f"    size: {f.width}x{f.height}; planar depth: {valid.mean():.1%} known")
    if valid.any():
        d = f.depth[valid]
        click.echo(f"    depth_m: min {d.min():.3f}, median {np.median(d):.3f}, max {d.max():.3f}")
    k = f.intrinsics
    click.echo(f"    intrinsics: fx {k[0, 0]:.2f} fy {k[1, 1]:.2f} cx {k[0, 2]:.2f} cy {k[1, 2]:.2f}")
    extras = [n for n in ("albedo", "normals", "material") if getattr(f, n) is not None]
    click.echo(f"    extras: {', '.join(extras) or 'none'}")
    if f.material is not None:
        codes, counts = np.unique(f.material, return_counts=True)
        share = ", ".join(f"{MATERIAL_NAMES[int(c)]} {n / f.material.size:.1%}" for c, n in zip(codes, counts, strict=True))
        click.echo(f"    materials: {share}")
    if seq.has_measurements:
        m = seq.measurement(index)
        click.echo(f"    measurement: {m.shape[0]}x{m.shape[1]} zones, {int(m.valid.sum())} valid")
