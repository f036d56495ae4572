"""`dtofsim predict`: complete one RGB image + dToF zones with a trained checkpoint."""

from __future__ import annotations

from typing import TYPE_CHECKING

import click

if TYPE_CHECKING:
    import numpy as np

from .options import library_error

FLAGS = {"zones": "--zones", "rgb": "--rgb", "rgb_shape": "--rgb", "index": "--index", "mde_inv": "--mde-inv",
         "path": "--out"}
"""The library's parameter names (in its error messages) → this command's options."""


def _intrinsics(text: str | None):
    if text is None:
        return None
    import math

    from dtofsim.frame import intrinsics_matrix

    try:
        fx, fy, cx, cy = (float(v) for v in text.split(","))
    except ValueError:
        raise click.BadParameter(f"expected FX,FY,CX,CY in pixels, got {text!r}", param_hint="--intrinsics") from None
    if not all(math.isfinite(v) for v in (fx, fy, cx, cy)) or fx <= 0 or fy <= 0:
        raise click.BadParameter(f"expected finite FX,FY,CX,CY with FX, FY > 0 pixels, got {text!r}",
                                 param_hint="--intrinsics")
    return intrinsics_matrix(fx, fy, cx, cy)


def _mde_inv(path: str, shape: tuple[int, int], model) -> np.ndarray:
    """The `--mde-inv` prior: an (H, W) array of finite inverse depth for a model that uses one."""
    import numpy as np

    if not model.cfg.use_prior:
        raise ValueError(f"mde_inv {path}: the checkpoint's model ({model.cfg.name}) was trained without a prior "
                         "and would ignore it; leave --mde-inv out")
    try:
        arr = np.load(path, allow_pickle=False)
    except (ValueError, OSError, EOFError) as exc:
        raise ValueError(f"mde_inv {path}: not a .npy array ({exc})") from None
    if not isinstance(arr, np.ndarray) or arr.dtype.kind not in "fiu":
        raise ValueError(f"mde_inv {path}: expected a numeric .npy array, got {type(arr).__name__}")
    if arr.shape != shape:
        raise ValueError(f"mde_inv {path}: shape {arr.shape}, expected the image's (H, W) = {shape}")
    arr = arr.astype(np.float32)
    if not np.isfinite(arr).all():
        raise ValueError(f"mde_inv {path}: {int((~np.isfinite(arr)).sum())} NaN/inf values; the prior must be finite")
    return arr


@click.command("predict")
@click.option("--checkpoint", required=True, type=click.Path(exists=True, dir_okay=False), help="Checkpoint from `dtofsim train`.")
@click.option("--rgb", "rgb_path", default=None, type=click.Path(exists=True, dir_okay=False),
              help="RGB image (png/jpg); optional when --zones carries its image (simulate --out .npz, a shard, "
                   "a ZJU-L5 frame).")
@click.option("--zones", "zones_path", required=True, type=click.Path(exists=True),
              help="The zones: `dtofsim simulate --out` .npz; a shard folder or .h5 file (frame --index); a real log "
                   "as `dtofsim sensors fit` reads it (ETH Matrix-ToF state_ToF.csv or its folder, a ZJU-L5 .h5 "
                   "frame); or .npz (depth_m, uv_px[, valid]) / .csv (row,col,depth_m,u_px,v_px[,valid]).")
@click.option("--index", default=0, show_default=True, type=click.IntRange(min=0),
              help="Frame of a shard folder / file or of a zone log.")
@click.option("--sensor", default=None,
              help="Sensor profile name or TOML path (zone grid, range, geometry); default: the shard's own profile.")
@click.option("--intrinsics", default=None, metavar="FX,FY,CX,CY",
              help="RGB intrinsics in pixels, to place a log without pixel positions (ETH); default: the profile "
                   "camera's field of view.")
@click.option("--mde-inv", "mde_inv_path", type=click.Path(exists=True, dir_okay=False), default=None,
              help="(H, W) .npy MDE inverse relative depth, needed by models trained with a prior "
                   "(not by `dtofsim train --prior none` models).")
@click.option("--device", default="cpu", show_default=True, help="torch device.")
@click.option("--out", "out", required=True, type=click.Path(dir_okay=False),
              help="Output depth: .npy (float32 m), .png (uint16 mm) or .exr (float32 m, channel Z); a colourised "
                   "OUT_STEM-colour.png with its colour bar in metres is written beside it.")
@click.option("--colour/--no-colour", "colour", default=True, show_default=True,
              help="Also write the colourised depth image OUT_STEM-colour.png (turbo colours, black = no depth).")
@click.option("--preview", "preview_path", type=click.Path(dir_okay=False), default=None,
              help="Also write a PNG panel: RGB | zones | prediction on one colour scale.")
def predict(checkpoint, rgb_path, zones_path, index, sensor, intrinsics, mde_inv_path, device, out, colour,
            preview_path) -> None:
    """Write the completed planar depth map of one frame."""
    from pathlib import Path

    import numpy as np

    from dtofsim import load_profile
    from dtofsim.model.checkpoint import load_model
    from dtofsim.model.depth_io import write_depth
    from dtofsim.model.predict import complete, sparse_from_zones
    from dtofsim.model.zones import load_zones, read_rgb

    k = _intrinsics(intrinsics)
    try:
        profile = load_profile(sensor) if sensor is not None else _shard_profile(Path(zones_path))
        rgb = read_rgb(rgb_path) if rgb_path else None
        zones = load_zones(zones_path, profile, index=index, rgb_shape=None if rgb is None else rgb.shape[:2],
                           intrinsics=k)
        if rgb is None:
            if zones.rgb is None:
                raise ValueError(f"--zones {zones_path}: carries no RGB image: pass --rgb")
            rgb = zones.rgb
        elif zones.rgb is not None and zones.rgb.shape != rgb.shape:
            raise ValueError(f"--rgb {rgb_path}: {rgb.shape[1]}x{rgb.shape[0]}, but the zones' pixel positions are in "
                             f"a {zones.rgb.shape[1]}x{zones.rgb.shape[0]} image")
        model, _ = load_model(checkpoint, device)
        valid = zones.valid & np.isfinite(zones.depth) & (zones.depth > 0) & (zones.depth <= profile.range.max_m)
        sparse = sparse_from_zones(zones.depth, valid, zones.uv, rgb.shape[:2])
        if not (sparse > 0).any():
            raise ValueError(f"zones {zones_path}: no valid zone lands in the {rgb.shape[1]}x{rgb.shape[0]} image "
                             f"({int(valid.sum())} of {valid.size} zones valid, {profile.name} range ≤ "
                             f"{profile.range.max_m:g} m); there is nothing to complete from")
        mde_inv = _mde_inv(mde_inv_path, rgb.shape[:2], model) if mde_inv_path else None
        pred = complete(model, rgb, sparse, mde_inv, device)
        path = write_depth(out, pred)
        pictures = _pictures(path, pred, rgb, zones, valid, colour, preview_path)
    except (ValueError, FileNotFoundError, KeyError, IndexError, OSError) as exc:
        raise library_error(exc, FLAGS) from exc
    click.echo(f"{zones.source}: {_zone_counts(zones, valid, sparse, profile.range.max_m)}")
    click.echo(f"wrote {path} ({pred.shape[1]}x{pred.shape[0]})" + "".join(f", {p}" for p in pictures))


def _zone_counts(zones, valid, sparse, max_range_m: float) -> str:
    """How many zones reached the model and why the others did not (`dtofsim.viz.zone_counts`)."""
    from dtofsim.viz import zone_counts

    return zone_counts(zones.valid, valid, zones.uv, sparse, max_range_m)


def _pictures(path, pred, rgb, zones, valid, colour: bool, preview_path: str | None) -> list:
    """The colourised depth beside `path` and the optional preview panel; the paths written."""
    from dtofsim.viz import colour_path, prediction_panel, write_depth_colour

    written = []
    if colour:
        written.append(write_depth_colour(colour_path(path), pred))
    if preview_path:
        written.append(prediction_panel(rgb, zones.depth, valid, zones.uv, pred, preview_path,
                                        title=f"{zones.source}: prediction from {int(valid.sum())} zones"))
    return written


def _shard_profile(path):
    """The profile stored with a shard folder or file (for --zones without --sensor)."""
    from dtofsim.profile import profile_from_toml_text
    from dtofsim.shards.manifest import MANIFEST_NAME

    if path.is_dir() and (path / MANIFEST_NAME).is_file():
        files = sorted(path.glob("shard-*.h5"))
    elif path.suffix in (".h5", ".hdf5"):
        files = [path]
    else:
        files = []
    for f in files[:1]:
        from dtofsim.shards.reader import attrs_dict, open_shard

        try:
            with open_shard(f) as h:
                attrs = attrs_dict(h)
        except (OSError, ValueError):
            break
        if "profile_toml" in attrs:
            return profile_from_toml_text(attrs["profile_toml"], f"{f}:profile_toml")
    if path.is_dir() and not (path / MANIFEST_NAME).is_file() and not (path / "state_ToF.csv").is_file():
        raise ValueError(f"--zones {path}: a folder that is neither a shard directory (no {MANIFEST_NAME}) nor an "
                         "ETH Matrix-ToF flight (no state_ToF.csv); give a zones file, a shard folder or a flight")
    raise ValueError(f"--zones {path}: carries no sensor profile (only shards do): pass --sensor NAME or a .toml")
