"""`dtofsim eval`: metrics of a checkpoint beside the baselines (docs/METRICS.md)."""

from __future__ import annotations

import json

import click

from .options import RegistryChoice, Seed, detector_methods, library_error

FLAGS = {"detect": "--detect", "prior_mode": "--prior", "prior": "--prior"}
"""The library's parameter names (in its error messages) → this command's options."""


@click.command("eval")
@click.option("--checkpoint", "checkpoint", required=True, type=click.Path(exists=True, dir_okay=False),
              help="A best.pt / last.pt written by `dtofsim train`.")
@click.option("--shards", "shards", required=True, type=click.Path(exists=True), help="Folder of evaluation shards.")
@click.option("--detect", is_flag=True, help="Also run the model after removing the points the anomaly detector flags.")
@click.option("--detect-method", "detect_method", type=RegistryChoice(detector_methods), default="span",
              show_default=True, help="Detector for --detect: span (docs/DETECTOR.md §7), robust (§6) or depthor++ (the paper's §III-C).")
@click.option("--prior", type=click.Choice(["none", "shard", "synthetic"]), default="shard", show_default=True,
              help="Where the MDE prior comes from (needed by prior models, --detect and the prior-affine baseline).")
@click.option("--no-baselines", is_flag=True, help="Skip the raw / nearest / linear / prior-affine rows.")
@click.option("--max-items", type=click.IntRange(min=0), default=0, show_default=True, help="Evaluate at most N items (0: all).")
@click.option("--batch-size", type=click.IntRange(min=1), default=2, show_default=True, help="Samples per forward pass.")
@click.option("--seed", type=Seed(), default=0, show_default=True, help="Seed of the synthetic prior.")
@click.option("--device", default="auto", show_default=True,
              help="auto (CUDA when available, else CPU), cpu, cuda or cuda:N.")
@click.option("--precision", type=click.Choice(["auto", "fp32", "bf16", "fp16"]), default="auto", show_default=True,
              help="Autocast precision of the model (auto: bfloat16 on CUDA, float32 on the CPU).")
@click.option("--json", "json_out", type=click.Path(dir_okay=False), default=None, help="Also write the table as JSON here.")
def eval_(checkpoint, shards, detect, detect_method, prior, no_baselines, max_items, batch_size, seed, device,
          precision, json_out) -> None:
    """Print δ1-3, Rel, RMSE, log10, SILog, EWMAE and the MIPI score for the model and the baselines."""
    from dtofsim.model.checkpoint import load_model
    from dtofsim.model.datasets import check_prior, open_shards
    from dtofsim.model.device import resolve_device
    from dtofsim.model.evaluate import evaluate, format_table

    try:
        device = resolve_device(device)
        model, _ = load_model(checkpoint, device)
        ds = open_shards(shards)
        check_prior(ds, prior, "--shards")  # before any frame is evaluated
        results = evaluate(model, ds, prior, detect=detect, detect_method=detect_method,
                           baselines=not no_baselines, seed=seed,
                           batch_size=batch_size, max_items=max_items, device=device, precision=precision)
    except (ValueError, FileNotFoundError, KeyError, RuntimeError) as exc:
        raise library_error(exc, FLAGS) from exc
    click.echo(format_table(results))
    if json_out:
        from dtofsim.atomic import atomic_write_text

        clean = {row: {k: (v if v == v else None) for k, v in m.items()} for row, m in results.items()}
        atomic_write_text(json_out, json.dumps({"checkpoint": str(checkpoint), "shards": str(shards), "results": clean},
                                               indent=2))
