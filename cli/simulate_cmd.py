"""`dtofsim simulate`: one frame from a source through a sensor profile, summarised and saved.

The quickest way to try a new profile: see what each zone returns and why (labels), and write
the Measurement (`.npz`) and a preview panel.
"""

from __future__ import annotations

import click
import numpy as np

from dtofsim.atomic import atomic_output
from dtofsim.labels import LABELS
from dtofsim.sim.simulate import PRESETS

from .options import Components, FiniteFloat, Resolution, Seed, frame_index, library_error


@click.command()
@click.option("--sensor", required=True, help="sensor profile: a shipped name (dtofsim sensors list) or a TOML path.")
@click.option("--source", default="synthetic", show_default=True,
              help="procedural, synthetic, scene:PATH or a dataset name from datasets.toml.")
@click.option("--index", type=frame_index(), default=0, show_default=True, help="frame index within the source.")
@click.option("--seed", type=Seed(), default=0, show_default=True, help="root seed (0 is a seed).")
@click.option("--preset", type=click.Choice(sorted(PRESETS)), default="depthor++", show_default=True,
              help="simulation preset: " + "; ".join(f"{k}: {v.doc}" for k, v in PRESETS.items()))
@click.option("--components", type=Components(), default=None,
              help="comma list of realism components on top of the preset (od,sr,ce,ra); empty string for none.")
@click.option("--resolution", type=Resolution(), default=None, help="WxH of the RGB frame [default: the source's].")
@click.option("--datasets-file", type=click.Path(exists=True, dir_okay=False), default=None,
              help="datasets TOML for dataset sources.")
@click.option("--out", type=click.Path(dir_okay=False), default=None, help="write the Measurement and Frame arrays to this .npz.")
@click.option("--preview", type=click.Path(dir_okay=False), default=None, help="write a preview panel PNG.")
@click.option("--units-to-m", type=FiniteFloat(min=0, min_open=True), default=1.0, show_default=True,
              help="scene:PATH units in metres (0.001 for the mitsuba-data Cornell box, in millimetres).")
@click.option("--views", type=click.Choice(["fixed", "jitter", "random"]), default="fixed", show_default=True,
              help="camera of a scene:PATH frame: the scene's own, near it, or random inside the scene "
                   "(drawn from the frame's seed stream, --seed and --index).")
@click.option("--verbose", "-v", is_flag=True,
              help="also print the full simulation configuration (every component's parameters), one setting a line.")
def simulate(sensor: str, source: str, index: int, seed: int, preset: str, components: tuple[str, ...] | None,
             resolution: tuple[int, int] | None, datasets_file: str | None, out: str | None, preview: str | None,
             units_to_m: float, views: str, verbose: bool) -> None:
    """Simulate one frame and print what the zones returned, by label."""
    import dtofsim
    from dtofsim.generate.plausibility import implausible
    from dtofsim.generate.resources import DEFAULT_SPP, check_frame
    from dtofsim.sources import open_source, source_kind

    flags = {"source": "--source", "views": "--views", "units_to_m": "--units-to-m", "index": "--index",
             "resolution": "--resolution"}
    try:
        profile = dtofsim.load_profile(sensor)
        src = open_source(source, root_seed=seed, resolution=resolution, datasets_file=datasets_file, views=views,
                          units_to_m=units_to_m)
        if src.length is not None and index >= src.length:
            raise ValueError(f"index {index}: source {source!r} has {src.length} frames")
        size = getattr(src, "resolution", None)  # known before rendering: refuse what cannot fit first
        spp = DEFAULT_SPP if source_kind(source)[1].renders else None
        if size is not None:
            check_frame(profile, *size, spp=spp)
        frame, _ = src.frame(index)
        if size is None:
            check_frame(profile, frame.width, frame.height)
        m = dtofsim.simulate(frame, profile, seed=seed, sample_id=index, preset=preset, components=components)
    except (ValueError, FileNotFoundError) as exc:
        raise library_error(exc, flags) from None
    click.echo(f"{frame.source or source} through {profile.name}, preset {preset}"
               + (f" + {','.join(components) or 'no components'}" if components is not None else "")
               + f", seed {seed}, frame {index}" + ("" if verbose else " (--verbose: the full configuration)"))
    if verbose:
        click.echo("\n".join(f"  {line}" for line in config_lines(m.config)))
    why = implausible(frame, m, profile)
    if why is not None:
        click.echo(f"warning: {why}", err=True)
    click.echo(f"{profile.rows}×{profile.cols} zones, {int(m.valid.sum())} valid, {int(m.wrong.sum())} wrong values")
    codes, counts = np.unique(m.label, return_counts=True)
    for code, n in zip(codes, counts, strict=True):
        click.echo(f"  {int(code):3d}  {int(n):6d}  {LABELS[int(code)]}")
    if out:
        arrays = {f"zone_{k}": getattr(m, k) for k in ("depth", "range", "valid", "label", "uv", "sigma", "signal", "targets")}
        if m.histogram is not None:
            arrays["zone_hist"] = m.histogram
        with atomic_output(out, suffix=".npz") as tmp:
            np.savez_compressed(tmp, rgb=frame.rgb, depth=frame.depth, intrinsics=frame.intrinsics, sparse=m.sparse_map(), **arrays)
        click.echo(f"wrote {out}")
    if preview:
        from dtofsim.preview import preview_panel

        preview_panel(frame, m, preview, bin_width_m=profile.histogram.bin_m, profile=profile)  # as shard previews
        click.echo(f"wrote {preview}")


def _split_top(text: str, sep: str) -> list[str]:
    """`text` split at `sep` where it is outside all brackets."""
    parts, depth, start = [], 0, 0
    for i, ch in enumerate(text):
        depth += 1 if ch in "[(" else -1 if ch in "])" else 0
        if depth == 0 and text.startswith(sep, i):
            parts.append(text[start:i])
            start = i + len(sep)
    return [*parts, text[start:]]


def config_lines(config: str) -> list[str]:
    """`Measurement.config` (one `; `-separated line of ~900 characters) split into its settings,
    each component of a `name=[a(...), b(...)]` list on a line of its own."""
    out = []
    for line in _split_top(config, "; "):
        key, eq, rest = line.partition("=[")
        if eq and rest.endswith("]"):
            out.append(f"{key}:")
            out.extend(f"  {part}" for item in _split_top(rest[:-1], "; ") for part in _split_top(item, ", "))
        else:
            out.append(line)
    return out
