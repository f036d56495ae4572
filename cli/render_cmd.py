"""`dtofsim render`: render a procedural seed or a Mitsuba scene file to a preview PNG + .npz Frame."""

from __future__ import annotations

import json
from pathlib import Path

import click

from .options import FiniteFloat, library_error

FLAGS = {"seed": "--seed", "spp": "--spp", "units_to_m": "--units-to-m", "width": "--width", "height": "--height",
         "resolution": "--width/--height"}
"""The renderers' parameter names (in their error messages) → this command's options."""


def _save_npz(frame, path: Path) -> None:
    import numpy as np

    from dtofsim.atomic import atomic_output

    with atomic_output(path, suffix=".npz") as tmp:
        np.savez_compressed(tmp, rgb=frame.rgb, depth=frame.depth, intrinsics=frame.intrinsics, albedo=frame.albedo,
                            normals=frame.normals, material=frame.material, source=np.array(frame.source),
                            scene=np.array(json.dumps(frame.scene)))


def _save_preview(frame, path: Path) -> None:
    """RGB | depth / normals | material, each titled and with its colour bar or key (`dtofsim.viz`)."""
    from dtofsim.viz import render_panel

    render_panel(frame, path, title=frame.source)


@click.command()
@click.option("--seed", type=click.IntRange(0, 2**32 - 1), default=None,
              help="Render the procedural room of this seed (0 ≤ seed < 2^32, the path tracer's seed).")
@click.option("--scene", "scene_path", type=click.Path(exists=True, dir_okay=False, path_type=Path), default=None,
              help="Render this Mitsuba 3 XML scene file instead.")
@click.option("--width", type=click.IntRange(min=1), default=640, show_default=True, help="Image width, pixels.")
@click.option("--height", type=click.IntRange(min=1), default=480, show_default=True, help="Image height, pixels.")
@click.option("--spp", type=click.IntRange(min=1), default=16, show_default=True, help="Path-tracing samples per pixel.")
@click.option("--units-to-m", type=FiniteFloat(min=0, min_open=True), default=1.0, show_default=True,
              help="Scene units in metres (0.001 for the mitsuba-data Cornell box).")
@click.option("--out", type=click.Path(dir_okay=False, path_type=Path), default=Path("render"), show_default=True,
              help="Output stem: writes STEM.png (RGB | depth / normals | material, each titled, depth and material with a colour bar, normals with a key) and STEM.npz (the Frame).")
def render(seed, scene_path, width, height, spp, units_to_m, out) -> None:
    """Render a procedural seed or a scene file to a preview PNG and an .npz Frame."""
    import logging

    from dtofsim import renderers

    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    if (seed is None) == (scene_path is None):
        raise click.UsageError("give exactly one of --seed or --scene")
    try:
        if seed is not None:
            frame = renderers.procedural_frame(seed=seed, width=width, height=height, spp=spp)
        else:
            frame = renderers.render_scene(scene_path, width=width, height=height, spp=spp, units_to_m=units_to_m)
    except (ValueError, FileNotFoundError) as exc:
        raise library_error(exc, FLAGS) from exc
    _save_npz(frame, out.with_suffix(".npz"))
    _save_preview(frame, out.with_suffix(".png"))
    d = frame.depth[frame.depth > 0]
    depth = f"depth {d.min():.2f}-{d.max():.2f} m" if d.size else "no surface in view"
    click.echo(f"{frame.source}: {width}x{height}, {depth} -> "
               f"{out.with_suffix('.png')}, {out.with_suffix('.npz')}")
