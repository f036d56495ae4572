"""`dtofsim detect DIR`: flag wrong dToF points in shards and score them (docs/DETECTOR.md)."""

from __future__ import annotations

import shlex
import sys

import click

from .options import FiniteFloat, RegistryChoice, Seed, detector_methods, library_error, mde_priors


@click.command("detect")
@click.argument("directory", type=click.Path(exists=True, file_okay=False))
@click.option("--prior", type=RegistryChoice(lambda: ("stored", *mde_priors())), default="stored",
              show_default=True, help="MDE prior: the shards' own mde_inv, the synthetic stand-in, or Depth Anything V2.")
@click.option("--mde-model", default="small", show_default=True,
              help="Depth Anything V2: small/base/large, a hub id, or a local directory with config.json + model.safetensors.")
@click.option("--strength", type=FiniteFloat(min=0), default=1.0, show_default=True, help="Synthetic prior: error strength (0 = exact up to scale).")
@click.option("--seed", type=Seed(), default=0, show_default=True, help="Root seed of the synthetic prior (per frame: SeedSequence([seed, frame_index])).")
@click.option("--detect-method", "detect_method", type=RegistryChoice(detector_methods), default="span",
              show_default=True, help="span: isolated points and clusters whose outline may blend (docs/DETECTOR.md §7); "
              "robust: isolated points and sharp-edged clusters (§6); depthor++: the paper's §III-C detector exactly.")
@click.option("--backend", type=click.Choice(["auto", "numba", "numpy", "torch"]), default="auto", show_default=True, help="depthor++: where the region term runs (auto: the fused numba kernel on the CPU).")
@click.option("--device", default=None, help="torch device for --backend torch and the MDE (default: cuda if available).")
@click.option("--tol", type=FiniteFloat(min=0), default=0.0, show_default=True, help="depthor++: drop kernel weights below tol (each region score moves < tol); 0 = exact.")
@click.option("--write/--no-write", default=True, show_default=True, help="Store masks as zone_anomaly in each shard.")
@click.option("--store-prior", is_flag=True, help="Also store a computed prior as mde_inv.")
def detect(directory, prior, mde_model, strength, seed, detect_method, backend, device, tol, write, store_prior):
    """Run the anomaly detector on every frame of the shards in DIRECTORY and print P/R/F1."""
    from dtofsim import mde
    from dtofsim.detect.shards import detect_directory

    if prior == "stored":
        model = None
    elif prior == "synthetic":
        model = mde.load("synthetic", strength=strength)
    else:
        model = mde.load("depth-anything-v2", model=mde_model, device=device)
    command = shlex.join(["dtofsim", *sys.argv[1:]])
    try:
        counts = detect_directory(directory, model, seed, write=write, store_prior=store_prior,
                                  command=command, method=detect_method, backend=backend, device=device,
                                  tol=tol)
    except (ValueError, FileNotFoundError, OSError) as err:
        raise library_error(err, {"prior": "--prior", "model": "--mde-model"}) from err
    click.echo(f"{'shard':<20} {'TP':>6} {'FP':>6} {'FN':>6} {'precision':>9} {'recall':>7} {'F1':>6}")
    for name, c in [*counts.per_shard.items(), ("total", counts)]:
        click.echo(f"{name:<20} {c.tp:>6} {c.fp:>6} {c.fn:>6} {c.precision:>9.3f} {c.recall:>7.3f} {c.f1:>6.3f}")
    if write:
        click.echo(f"masks stored as zone_anomaly in {len(counts.per_shard)} shard(s)")
