"""`dtofsim ablate CONFIG --out DIR`: the simulation-component ablation (DEPTHOR++ table)."""

from __future__ import annotations

import click

from .options import RegistryChoice, engines, library_error


@click.command("ablate", context_settings={"help_option_names": ["-h", "--help"]})
@click.argument("config", type=click.Path(exists=True, dir_okay=False))
@click.option("--out", "out", required=True, type=click.Path(file_okay=False),
              help="Output folder: shards/, runs/<variant>/seed-<s>/, results.{csv,json,md,png}.")
@click.option("--resume", is_flag=True, help="Finish an interrupted ablation in --out; finished runs (DONE) are skipped.")
@click.option("--engine", type=RegistryChoice(engines), default="local", show_default=True,
              help="local: inline or a process pool; ray: one Ray task per shard and per run.")
@click.option("--workers", type=click.IntRange(min=1), default=None,
              help="Parallel generation / training processes [default: the config's run.workers].")
@click.option("--quiet", "-q", is_flag=True, help="No generation progress bars.")
def ablate(config, out, resume, engine, workers, quiet) -> None:
    """Generate per-variant training shards and one test set, train and evaluate every
    (variant, seed), and write the ablation table (see ablations/quick.toml)."""
    from dtofsim.ablation.config import ConfigError, load_config
    from dtofsim.ablation.runner import run_ablation
    from dtofsim.generate.job import ResumeError

    try:
        cfg = load_config(config)
        result = run_ablation(cfg, out, resume=resume, engine=engine, workers=workers, progress=not quiet)
    except (ConfigError, ResumeError, ValueError, FileNotFoundError, KeyError) as exc:
        raise library_error(exc, {"resume": "--resume", "out": "--out", "engine": "--engine"}) from exc
    click.echo(result.files["md"].read_text())
    click.echo(f"trained {len(result.trained)} run(s), skipped {len(result.skipped)} finished; "
               f"results in {result.out}")
