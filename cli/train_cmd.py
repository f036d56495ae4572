"""`dtofsim train`: train the reference completion model on dtofsim shards (DEPTHOR++ §III-D)."""

from __future__ import annotations

import click

from .options import FiniteFloat, Seed, library_error


@click.command("train")
@click.option("--shards", "shards", required=True, type=click.Path(exists=True), help="Folder of training shards.")
@click.option("--val", "val", type=click.Path(exists=True), default=None,
              help="Folder of validation shards (model selection uses these only; never the test split).")
@click.option("--config", "config", type=click.Choice(["tiny", "small", "large"]), default="tiny", show_default=True,
              help="Model size.")
@click.option("--steps", type=click.IntRange(min=1), default=1000, show_default=True, help="Optimisation steps (OneCycle length).")
@click.option("--batch-size", type=click.IntRange(min=1), default=4, show_default=True, help="Samples per step (paper: 12).")
@click.option("--lr", "max_lr", type=FiniteFloat(min=0, min_open=True), default=3e-4, show_default=True, help="OneCycle maximum learning rate.")
@click.option("--prior", type=click.Choice(["none", "shard", "synthetic"]), default="shard", show_default=True,
              help="MDE prior: none (no-prior model), shard (stored mde_inv; checked first: fresh generate output has none) or synthetic (dtofsim.mde from GT).")
@click.option("--seed", type=Seed(), default=0, show_default=True, help="Root seed (weights and sample order).")
@click.option("--val-every", type=click.IntRange(min=0), default=500, show_default=True, help="Validate every N steps (0: only at the end).")
@click.option("--ckpt-every", type=click.IntRange(min=0), default=500, show_default=True, help="Write last.pt every N steps.")
@click.option("--val-max-items", type=click.IntRange(min=0), default=0, show_default=True, help="Validate on at most N items (0: all).")
@click.option("--workers", type=click.IntRange(min=0), default=0, show_default=True, help="DataLoader worker processes.")
@click.option("--device", default="auto", show_default=True,
              help="auto (CUDA when available, else CPU), cpu, cuda or cuda:N.")
@click.option("--precision", type=click.Choice(["auto", "fp32", "bf16", "fp16"]), default="auto", show_default=True,
              help="Autocast precision (auto: bfloat16 mixed precision on CUDA, float32 on the CPU).")
@click.option("--channels-last", is_flag=True, help="Run the convolutions in channels-last memory format.")
@click.option("--out", "out", required=True, type=click.Path(file_okay=False), help="Run folder (checkpoints, metrics.jsonl).")
@click.option("--resume", is_flag=True, help="Continue from RUN/last.pt with the same settings.")
def train(shards, val, config, steps, batch_size, max_lr, prior, seed, val_every, ckpt_every, val_max_items,
          workers, device, precision, channels_last, out, resume) -> None:
    """Train the completion model; writes RUN/last.pt, RUN/best.pt (best validation RMSE), RUN/metrics.jsonl."""
    from dtofsim.model.datasets import check_prior, open_shards
    from dtofsim.model.train import TrainConfig, Trainer

    try:
        cfg = TrainConfig(model=config, steps=steps, batch_size=batch_size, max_lr=max_lr, seed=seed, prior=prior,
                          val_every=val_every, ckpt_every=ckpt_every, val_max_items=val_max_items,
                          num_workers=workers, device=device, precision=precision, channels_last=channels_last)
        train_set = open_shards(shards, "--shards")
        val_set = open_shards(val, "--val") if val else None
        check_prior(train_set, prior, "--shards")  # say it here with the command's option names
        if val_set is not None:
            check_prior(val_set, prior, "--val")
        trainer = Trainer(cfg, train_set, val_set, out, resume=resume)
        result = trainer.run()
    except (ValueError, FileNotFoundError, KeyError, RuntimeError) as exc:
        raise library_error(exc, {"resume": "--resume", "prior": "--prior"}) from exc
    v = result["val"]
    msg = f"done: {result['step']} steps, run folder {out}"
    if v:
        msg += f"; final val RMSE {v['rmse']:.4f}, best {result['best_val_rmse']:.4f}"
    click.echo(msg)
