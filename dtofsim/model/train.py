"""Training loop for the completion network (DEPTHOR++ §III-D training recipe).

AdamW (weight decay 0.1), gradient-norm clipping at 0.1, OneCycle schedule with max lr 3e-4,
start lr = max/25 (`div_factor` 25) and final lr = start/100 (`final_div_factor` 100, the AdaBins /
torch convention), SILog loss on pixels inside the sensor's range. The paper trains batch 12 for
~230k iterations; the defaults here are the same except batch and steps, which the CLI sets.

Determinism: the weights are initialised after `torch.manual_seed(seed)`; the sample order of
epoch e is a permutation drawn from `SeedSequence([seed, e])`, so a resumed run sees exactly the
batches the uninterrupted run would have seen. Model selection (best.pt) uses the validation
split only.

Speed (bench/train_small.py): the synthetic prior is computed by the dataset wrapper (in the
DataLoader workers when `num_workers` > 0, overlapping the step, and cached), batches are
prefetched, the model may run channels-last, and on CUDA under bfloat16 autocast
(dtofsim.model.device); `device="auto"` picks CUDA when present.

Run folder: last.pt (every `ckpt_every` steps and at the end), best.pt (lowest validation RMSE),
metrics.jsonl (one JSON object per line: {"step", "split": "train"|"val", ...}), config.json.
"""

from __future__ import annotations

import json
import math
import sys
from collections.abc import Iterator
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch.utils.data import DataLoader, Dataset, Sampler

from .. import metrics as M
from ..atomic import append_line, atomic_write_text
from .checkpoint import load_checkpoint, save_checkpoint
from .configs import get_config
from .device import PRECISIONS, autocast, autocast_dtype, resolve_device
from .loss import range_mask, silog_loss
from .net import CompletionNet
from .prior import PRIOR_MODES, Indexed, batch_prior

__all__ = ["EpochSampler", "TrainConfig", "Trainer", "train", "validate"]


@dataclass
class TrainConfig:
    """Every training setting; stored in checkpoints and config.json.

    Attributes:
        model: model config name (tiny, small, large).
        steps: optimisation steps in total (the OneCycle length).
        batch_size: samples per step (paper 12).
        max_lr: OneCycle peak learning rate (paper 3e-4).
        weight_decay: AdamW weight decay (paper 0.1).
        grad_clip: gradient-norm clip (paper 0.1).
        div_factor, final_div_factor: OneCycle start = max/div, end = start/final_div.
        seed: root seed (0 is a seed).
        prior: none | shard | synthetic (see dtofsim.model.prior).
        val_every: validate every N steps (and at the end); 0 = only at the end.
        ckpt_every: write last.pt every N steps (and at the end).
        val_max_items: validate on at most this many items (0 = all), first ones in order.
        num_workers: DataLoader workers (each computes its items' synthetic prior).
        device: auto | cpu | cuda | cuda:N (auto: CUDA when available).
        precision: auto | fp32 | bf16 | fp16 autocast (auto: bf16 on CUDA, fp32 on the CPU).
        channels_last: run the convolutions in channels-last memory format.
    """

    model: str = "tiny"
    steps: int = 1000
    batch_size: int = 4
    max_lr: float = 3e-4
    weight_decay: float = 0.1
    grad_clip: float = 0.1
    div_factor: float = 25.0
    final_div_factor: float = 100.0
    seed: int = 0
    prior: str = "synthetic"
    val_every: int = 500
    ckpt_every: int = 500
    val_max_items: int = 0
    num_workers: int = 0
    device: str = "cpu"
    precision: str = "auto"
    channels_last: bool = False

    def __post_init__(self) -> None:
        if self.steps < 1:
            raise ValueError(f"TrainConfig.steps: must be >= 1, got {self.steps}")
        if self.batch_size < 1:
            raise ValueError(f"TrainConfig.batch_size: must be >= 1, got {self.batch_size}")
        if self.prior not in PRIOR_MODES:
            raise ValueError(f"TrainConfig.prior: {self.prior!r}, choose one of {PRIOR_MODES}")
        if self.precision not in PRECISIONS:
            raise ValueError(f"TrainConfig.precision: {self.precision!r}, choose one of {PRECISIONS}")
        if self.num_workers < 0:
            raise ValueError(f"TrainConfig.num_workers: must be >= 0, got {self.num_workers}")


class EpochSampler(Sampler[list[int]]):
    """Batches of indices; epoch e is `permutation(n)` under SeedSequence([seed, e]).

    `start_step` skips the batches already consumed, so a resumed run continues the same
    sequence. Epochs drop their last partial batch when n >= batch_size.
    """

    def __init__(self, n: int, batch_size: int, seed: int, total_steps: int, start_step: int = 0):
        if n < 1:
            raise ValueError("EpochSampler: the training dataset is empty")
        self.n, self.batch, self.seed = n, batch_size, seed
        self.total, self.start = total_steps, start_step
        self.per_epoch = max(n // batch_size, 1)

    def batch_at(self, step: int) -> list[int]:
        """Indices of global step `step` (0-based)."""
        epoch, k = divmod(step, self.per_epoch)
        perm = np.random.default_rng(np.random.SeedSequence([self.seed, epoch])).permutation(self.n)
        if self.n < self.batch:
            perm = np.resize(perm, self.batch)
        return perm[k * self.batch : (k + 1) * self.batch].tolist()

    def __iter__(self) -> Iterator[list[int]]:
        for step in range(self.start, self.total):
            yield self.batch_at(step)

    def __len__(self) -> int:
        return self.total - self.start


class _LineStream:
    """File-like for tqdm when stderr is not a TTY: each refresh becomes one plain line."""

    def __init__(self, stream: Any):
        self.stream = stream

    def write(self, s: str) -> None:
        s = s.replace("\r", "").replace("\x1b[A", "").strip()
        if s:
            self.stream.write(s + "\n")

    def flush(self) -> None:
        self.stream.flush()


def progress(total: int, initial: int, desc: str) -> Any:
    """A tqdm bar; outside a TTY it prints a plain line every ~30 s (logs stay readable)."""
    from tqdm import tqdm

    tty = sys.stderr.isatty()
    return tqdm(
        total=total, initial=initial, desc=desc, ascii=not tty, dynamic_ncols=tty,
        file=sys.stderr if tty else _LineStream(sys.stderr), mininterval=0.5 if tty else 30.0,
    )


_MODEL_KEYS = ("rgb", "sparse", "depth", "max_range_m")


def _inputs(batch: dict[str, Any], prior_mode: str, seed: int, device: torch.device,
            channels_last: bool = False) -> tuple:
    prior = batch_prior(batch, prior_mode, seed)
    nb = device.type == "cuda"
    b = {k: batch[k].to(device, non_blocking=nb) for k in _MODEL_KEYS if k in batch}
    if prior is not None:
        prior = prior.to(device, non_blocking=nb)
    rgb = b["rgb"].float()
    if channels_last:
        rgb = rgb.contiguous(memory_format=torch.channels_last)
    return rgb, b["sparse"].float(), prior, b["depth"].float(), b.get("max_range_m")


@torch.no_grad()
def validate(model: CompletionNet, dataset: Dataset, prior_mode: str, seed: int = 0, batch_size: int = 4,
             max_items: int = 0, device: str | torch.device = "cpu", precision: str = "auto") -> dict[str, float]:
    """Metrics (dtofsim.metrics, per image then averaged) and mean SILog loss on `dataset`."""
    device = resolve_device(device)
    ds = dataset if isinstance(dataset, Indexed) else Indexed(dataset)  # sized, unlike a bare torch Dataset
    n = len(ds) if max_items <= 0 else min(max_items, len(ds))
    loader = DataLoader(torch.utils.data.Subset(ds, range(n)), batch_size=batch_size, shuffle=False)
    was_training = model.training
    model.eval()
    per_image: list[dict[str, float]] = []
    losses = []
    for batch in loader:
        rgb, sparse, prior, gt, max_range = _inputs(batch, prior_mode, seed, device)
        with autocast(device, precision):
            pred = model(rgb, sparse, prior)["depth"].float()
        mask = range_mask(gt, max_range)
        if mask.any():
            losses.append(float(silog_loss(pred, gt, mask)))
        p, g = pred[:, 0].cpu().numpy(), gt[:, 0].cpu().numpy()
        per_image += [M.compute_image(p[i], g[i]) for i in range(p.shape[0])]
    model.train(was_training)
    out = M.average(per_image)
    out["loss"] = float(np.mean(losses)) if losses else float("nan")
    return out


class Trainer:
    """Owns model, optimiser, schedule and run folder; `run()` trains to `cfg.steps`."""

    def __init__(self, cfg: TrainConfig, train_set: Dataset, val_set: Dataset | None, out_dir: str | Path,
                 resume: bool = False, model_overrides: dict[str, Any] | None = None):
        from .datasets import check_prior

        check_prior(train_set, cfg.prior, "train_set")  # before the model is built or config.json written
        if val_set is not None:
            check_prior(val_set, cfg.prior, "val_set")
        self.cfg = cfg
        self.train_set = Indexed(train_set, cfg.prior, cfg.seed)
        self.val_set = None if val_set is None else Indexed(val_set, cfg.prior, cfg.seed)
        self.out = Path(out_dir)
        self.out.mkdir(parents=True, exist_ok=True)
        self.device = resolve_device(cfg.device)
        dtype = autocast_dtype(self.device, cfg.precision)
        self.scaler = torch.amp.GradScaler(self.device.type, enabled=dtype == torch.float16)
        overrides = dict(model_overrides or {})
        overrides.setdefault("use_prior", cfg.prior != "none")
        torch.manual_seed(cfg.seed)
        self.model_cfg = get_config(cfg.model, **overrides)
        self.model = CompletionNet(self.model_cfg).to(self.device)
        if cfg.channels_last:
            # torch's stub for Module.to lists no memory_format overload; the documented call takes it
            self.model = self.model.to(memory_format=torch.channels_last)  # type: ignore[call-overload]
        self.opt = torch.optim.AdamW(self.model.parameters(), lr=cfg.max_lr, weight_decay=cfg.weight_decay)
        self.sched = torch.optim.lr_scheduler.OneCycleLR(
            self.opt, max_lr=cfg.max_lr, total_steps=cfg.steps, div_factor=cfg.div_factor,
            final_div_factor=cfg.final_div_factor,
        )
        self.step = 0
        self.best = math.inf
        if resume:
            self._resume()
        atomic_write_text(self.out / "config.json", json.dumps({"train": asdict(cfg), "model": self.model_cfg.to_dict()}, indent=2))

    def _resume(self) -> None:
        path = self.out / "last.pt"
        if not path.is_file():
            raise FileNotFoundError(f"resume=True: {path} does not exist (nothing to resume)")
        state = load_checkpoint(path)
        saved = state.get("train_config", {})
        for key in ("model", "steps", "batch_size", "seed", "prior", "max_lr"):
            if key in saved and saved[key] != getattr(self.cfg, key):
                raise ValueError(f"resume=True: {path}: train setting {key}={saved[key]!r} in the checkpoint, "
                                 f"{getattr(self.cfg, key)!r} now; resume with the same settings")
        try:
            self.model.load_state_dict(state["model"])
            self.opt.load_state_dict(state["optimizer"])
            self.sched.load_state_dict(state["scheduler"])
            if state.get("scaler"):
                self.scaler.load_state_dict(state["scaler"])
            self.step = int(state["step"])
        except (RuntimeError, KeyError, TypeError, ValueError) as exc:
            first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
            raise ValueError(f"resume=True: {path}: does not fit this run's model and optimiser ({first})") from exc
        self.best = float(state.get("best_val_rmse", math.inf))

    def _state(self) -> dict[str, Any]:
        return {
            "model_config": self.model_cfg.to_dict(), "model": self.model.state_dict(),
            "optimizer": self.opt.state_dict(), "scheduler": self.sched.state_dict(),
            "step": self.step, "best_val_rmse": self.best, "train_config": asdict(self.cfg),
            "scaler": self.scaler.state_dict(),
        }

    def _log(self, record: dict[str, Any]) -> None:
        append_line(self.out / "metrics.jsonl", json.dumps(record))

    def _validate(self) -> dict[str, float] | None:
        if self.val_set is None:
            return None
        m = validate(self.model, self.val_set, self.cfg.prior, self.cfg.seed, self.cfg.batch_size,
                     self.cfg.val_max_items, self.device, self.cfg.precision)
        self._log({"step": self.step, "split": "val", **m})
        if math.isfinite(m["rmse"]) and m["rmse"] < self.best:
            self.best = m["rmse"]
            save_checkpoint(self.out / "best.pt", self._state())
        return m

    def train_step(self, batch: dict[str, Any]) -> float | None:
        """One optimisation step; returns the loss (None when no pixel was in range)."""
        rgb, sparse, prior, gt, max_range = _inputs(batch, self.cfg.prior, self.cfg.seed, self.device,
                                                    self.cfg.channels_last)
        mask = range_mask(gt, max_range)
        if not mask.any():
            self.sched.step()
            return None
        with autocast(self.device, self.cfg.precision):
            pred = self.model(rgb, sparse, prior)["depth"]
        loss = silog_loss(pred.float(), gt, mask)
        self.opt.zero_grad(set_to_none=True)
        self.scaler.scale(loss).backward()
        self.scaler.unscale_(self.opt)
        torch.nn.utils.clip_grad_norm_(self.model.parameters(), self.cfg.grad_clip)
        self.scaler.step(self.opt)
        self.scaler.update()
        self.sched.step()
        return float(loss.detach())

    def run(self, log_every: int = 10) -> dict[str, Any]:
        """Train from the current step to cfg.steps; returns final losses and validation metrics."""
        cfg = self.cfg
        sampler = EpochSampler(len(self.train_set), cfg.batch_size, cfg.seed, cfg.steps, self.step)
        workers = cfg.num_workers
        loader = DataLoader(self.train_set, batch_sampler=sampler, num_workers=workers,
                            pin_memory=self.device.type == "cuda", persistent_workers=workers > 0,
                            prefetch_factor=4 if workers > 0 else None)
        self.model.train()
        losses: list[float] = []
        val = None
        bar = progress(cfg.steps, self.step, f"train {self.model_cfg.name}")
        try:
            for batch in loader:
                loss = self.train_step(batch)
                self.step += 1
                if loss is not None:
                    losses.append(loss)
                bar.update(1)
                if loss is not None:
                    bar.set_postfix(loss=f"{loss:.3f}", lr=f"{self.sched.get_last_lr()[0]:.2e}", refresh=False)
                if self.step % log_every == 0 or self.step == cfg.steps:
                    recent = losses[-log_every:]
                    self._log({"step": self.step, "split": "train", "loss": float(np.mean(recent)) if recent else None,
                               "lr": self.sched.get_last_lr()[0]})
                if cfg.val_every and self.step % cfg.val_every == 0 and self.step < cfg.steps:
                    val = self._validate()
                    if val is not None:
                        bar.write(f"step {self.step}: val rmse {val['rmse']:.4f} d1 {val['d1']:.4f} rel {val['rel']:.4f}")
                    self.model.train()
                if cfg.ckpt_every and self.step % cfg.ckpt_every == 0 and self.step < cfg.steps:
                    save_checkpoint(self.out / "last.pt", self._state())
        finally:
            bar.close()
        val = self._validate()
        save_checkpoint(self.out / "last.pt", self._state())
        if self.val_set is None:  # no validation split: best.pt is simply the final weights
            save_checkpoint(self.out / "best.pt", self._state())
        return {"step": self.step, "losses": losses, "val": val, "best_val_rmse": self.best}


def train(cfg: TrainConfig, train_set: Dataset, val_set: Dataset | None, out_dir: str | Path,
          resume: bool = False, **model_overrides: Any) -> dict[str, Any]:
    """Convenience wrapper: build a Trainer and run it."""
    return Trainer(cfg, train_set, val_set, out_dir, resume, model_overrides).run()
