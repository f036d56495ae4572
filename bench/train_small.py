"""Training throughput and held-out quality of the completion model at 240x320, beside today's
implementation measured in the same run; size, FLOPs and latency of `tiny` and `small` at 480x640.

    python bench/train_small.py [--work DIR] [--today-steps 60] [--frames 40] [--sensor vl53l5cx]

"Today" is the model package as it was at commit TODAY_REF (issue 13's residual head, before
issue 20: the stored zones of the shards, no augmentation), extracted with `git show` into a
temporary package and imported beside the current one - nothing of it is copied into the repo
(the rest of dtofsim is shared: the temporary package's path falls back to the installed one).
"Now" trains as `dtofsim train` does by default: zones re-simulated from the stored GT with
fresh draws every epoch (`ShardDataset(resimulate=True)`) and flip / crop / colour-jitter
augmentation. Three parts, all on this machine's CPU with `--threads` torch threads:

1. throughput: training samples/s of `tiny` and `small` (batch 4, 240x320, prior synthetic),
   today vs now, measured in alternating rounds (so both see the same machine load), after a
   warm-up step; the ratio now/today is printed per config.
2. same wall time: today's `tiny` trains `--today-steps` steps; the current `tiny` gets the
   number of steps that fits the same wall time at the measured throughput ratio. Both select
   best.pt on the validation split; the table is on the test split, beside the non-learned
   baselines, with the RMSE ratios.
3. size at 480x640 (MDE excluded): parameters, ptflops MACs (conv / linear / norm layers) plus
   the CSPN propagation added analytically (2 FLOPs per tap per step, at the resolution the
   head propagates), CPU forward latency batch 1.

Shards are made with `dtofsim generate --source procedural` (train seed 1, validation seed 2,
test seed 3: three disjoint sets of rooms). The prior is dtofsim.mde's synthetic one.
"""

from __future__ import annotations

import argparse
import importlib
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import torch

TODAY_REF = "b24d4ac"  # the model package before issue 20 (stored zones, no augmentation)
MODEL_FILES = ("__init__", "align", "bins", "blocks", "checkpoint", "configs", "cspn", "datasets", "decoder", "device",
               "encoders", "evaluate", "loss", "net", "predict", "prior", "toydata", "train")
REPO = Path(__file__).resolve().parent.parent


def today_package(tmp: Path) -> Any:
    """Import dtofsim.model as of TODAY_REF as `_today.model`; its `..x` imports fall back to dtofsim's files."""
    import dtofsim

    pkg = tmp / "_today"
    (pkg / "model").mkdir(parents=True)
    (pkg / "__init__.py").write_text(f"__path__.append({str(Path(dtofsim.__file__).parent)!r})\n")
    for name in MODEL_FILES:
        try:
            text = subprocess.run(["git", "-C", str(REPO), "show", f"{TODAY_REF}:dtofsim/model/{name}.py"],
                                  check=True, capture_output=True, text=True).stdout
        except (subprocess.CalledProcessError, FileNotFoundError) as exc:
            raise SystemExit(f"bench/train_small.py: cannot read dtofsim/model/{name}.py at {TODAY_REF} "
                             f"with git (a git checkout is needed for the 'today' baseline): {exc}") from exc
        (pkg / "model" / f"{name}.py").write_text(text)
    sys.path.insert(0, str(tmp))
    return importlib.import_module("_today.model")


def generate(work: Path, sensor: str, frames: dict[str, tuple[int, int]]) -> dict[str, Path]:
    out = {}
    for split, (n, seed) in frames.items():
        d = work / split
        if not (d / "manifest.json").is_file():
            cmd = ["dtofsim", "generate", "--sensor", sensor, "--source", "procedural", "--frames", str(n),
                   "--seed", str(seed), "--resolution", "320x240", "--spp", "4", "--no-histogram", "--out", str(d), "-q"]
            t = time.perf_counter()
            subprocess.run(cmd, check=True)
            print(f"generated {split}: {n} frames in {time.perf_counter() - t:.0f} s", flush=True)
        out[split] = d
    return out


def throughput(impls: dict[str, tuple[Any, dict[str, Any]]], sets: dict[str, Any], model: str, batch: int, rounds: int,
               steps: int, work: Path) -> dict[str, float]:
    """samples/s per implementation: median over alternating rounds of `steps` timed steps each,
    each fed as its `Trainer.run` feeds itself (now: (index, epoch) keys, re-simulation, augmentation)."""
    import inspect

    trainers, iters = {}, {}
    for name, (mod, kw) in impls.items():
        cfg = mod.train.TrainConfig(model=model, steps=10_000, batch_size=batch, max_lr=1e-3, prior="synthetic",
                                    val_every=0, ckpt_every=0, seed=0, **kw)
        tr = mod.train.Trainer(cfg, sets[name], None, work / f"tp-{name}-{model}")
        epochs = "with_epoch" in inspect.signature(mod.train.EpochSampler).parameters
        sampler = mod.train.EpochSampler(len(tr.train_set), batch, 0, 10_000, **({"with_epoch": True} if epochs else {}))
        loader = torch.utils.data.DataLoader(tr.train_set, batch_sampler=sampler, num_workers=cfg.num_workers,
                                             persistent_workers=cfg.num_workers > 0)
        it = iter(loader)
        tr.model.train()
        tr.train_step(next(it))  # warm-up (allocations, worker start)
        trainers[name], iters[name] = tr, it
    rates: dict[str, list[float]] = {name: [] for name in impls}
    for _ in range(rounds):
        for name, tr in trainers.items():
            t = time.perf_counter()
            for _ in range(steps):
                tr.train_step(next(iters[name]))  # includes the data loading (or the wait for it)
            rates[name].append(steps * batch / (time.perf_counter() - t))
    return {name: statistics.median(r) for name, r in rates.items()}


def train_eval(mod: Any, kw: dict[str, Any], dirs: dict[str, Path], steps: int, args: argparse.Namespace,
               out: Path, resimulate: bool) -> tuple[float, dict[str, dict[str, float]], float]:
    from dtofsim.data import ShardDataset

    cfg = mod.train.TrainConfig(model="tiny", steps=steps, batch_size=args.batch_size, max_lr=args.lr,
                                prior="synthetic", val_every=max(steps // 4, 1), ckpt_every=0, seed=0, **kw)
    t = time.perf_counter()
    train = ShardDataset(dirs["train"], resimulate=resimulate)
    run = mod.train.Trainer(cfg, train, ShardDataset(dirs["val"]), out).run()
    wall = time.perf_counter() - t
    model, _ = mod.checkpoint.load_model(out / "best.pt")
    ekw = {"precision": kw["precision"]} if "precision" in kw else {}
    res = mod.evaluate.evaluate(model, ShardDataset(dirs["test"]), "synthetic", seed=0, batch_size=4, **ekw)
    return wall, res, run["best_val_rmse"]


def size_and_latency(mod: Any, name: str, h: int = 480, w: int = 640, reps: int = 3) -> dict[str, float]:
    from ptflops import get_model_complexity_info

    torch.manual_seed(0)
    model = mod.build(name).eval()
    inputs = {"rgb": torch.rand(1, 3, h, w), "sparse": torch.zeros(1, 1, h, w), "mde_inv": torch.rand(1, 1, h, w) + 0.1}
    inputs["sparse"][:, :, ::60, ::80] = 2.0
    macs, _ = get_model_complexity_info(model, (3, h, w), input_constructor=lambda _: inputs, as_strings=False,
                                        print_per_layer_stat=False, verbose=False, backend="pytorch")
    cfg = model.cfg
    scale = 2 if getattr(cfg, "head", "bins") == "residual" else 1  # the residual head propagates at 1/2
    taps = sum(k * k for k in cfg.cspn_kernels)
    cspn = 2.0 * taps * cfg.cspn_iters * (h // scale) * (w // scale)
    with torch.no_grad():
        model(**inputs)  # warm-up
        t = time.perf_counter()
        for _ in range(reps):
            model(**inputs)
        latency = (time.perf_counter() - t) / reps
    params = sum(p.numel() for p in model.parameters() if p.requires_grad)
    return {"params_M": params / 1e6, "gmacs": macs / 1e9, "cspn_gflops": cspn / 1e9, "latency_s": latency}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--work", type=Path, default=Path("bench_out/train_small"))
    ap.add_argument("--today-steps", type=int, default=40, help="steps of today's tiny in part 2 (sets the wall time)")
    ap.add_argument("--batch-size", type=int, default=4)
    ap.add_argument("--lr", type=float, default=1e-3, help="max lr (paper 3e-4 for 230k steps; a short run needs more)")
    ap.add_argument("--frames", type=int, default=40, help="training frames (validation 8, test 12)")
    ap.add_argument("--sensor", default="vl53l5cx")
    ap.add_argument("--threads", type=int, default=1, help="torch threads (1 is fastest beside other jobs)")
    ap.add_argument("--workers", type=int, default=1,
                    help="DataLoader workers of the current implementation (prior + loading overlap the step)")
    ap.add_argument("--precision", default="auto", choices=["auto", "fp32", "bf16"],
                    help="autocast of the current implementation (bf16 pays on CPUs with AMX / AVX512-BF16); "
                         "part 1 then also times it in float32")
    ap.add_argument("--rounds", type=int, default=3, help="alternating throughput rounds")
    ap.add_argument("--round-steps", type=int, default=2, help="timed steps per implementation and round")
    ap.add_argument("--skip-quality", action="store_true", help="skip part 2 (same wall time)")
    ap.add_argument("--skip-size", action="store_true", help="skip part 3 (size at 480x640)")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)

    import dtofsim.model as now
    from dtofsim.data import ShardDataset
    from dtofsim.model.evaluate import best_baseline, format_table

    tmp = Path(tempfile.mkdtemp(prefix="train_small_today_"))
    today = today_package(tmp)
    for mod in (today, now):  # submodules used below
        for sub in ("train", "checkpoint", "evaluate"):
            importlib.import_module(f"{mod.__name__}.{sub}")
    now_kw: dict[str, Any] = {"num_workers": args.workers, "precision": args.precision}
    impls: dict[str, tuple[Any, dict[str, Any]]] = {"today": (today, {}), "now": (now, now_kw)}
    if args.precision not in ("auto", "fp32"):
        impls["now fp32"] = (now, {**now_kw, "precision": "fp32"})
    dirs = generate(args.work, args.sensor, {"train": (args.frames, 1), "val": (8, 2), "test": (12, 3)})
    sets = {"today": ShardDataset(dirs["train"]), "now": ShardDataset(dirs["train"], resimulate=True),
            "now fp32": ShardDataset(dirs["train"], resimulate=True)}

    print(f"\n1. training samples/s at 240x320, batch {args.batch_size}, {args.threads} torch thread(s), "
          f"median of {args.rounds} alternating rounds of {args.round_steps} steps; today = {TODAY_REF} "
          f"(loader in the main process), now = {args.workers} loader worker(s), precision {args.precision}:", flush=True)
    ratios = {}
    for model in ("tiny", "small"):
        r = throughput(impls, sets, model, args.batch_size, args.rounds, args.round_steps, args.work)
        ratios[model] = r["now"] / r["today"]
        cells = "   ".join(f"{name} {v:.2f}" for name, v in r.items())
        extra = f", now fp32 / today {r['now fp32'] / r['today']:.2f}" if "now fp32" in r else ""
        print(f"  {model:6s} {cells}   ratio now/today {ratios[model]:.2f}{extra}", flush=True)

    if not args.skip_quality:
        now_steps = max(1, round(args.today_steps * ratios["tiny"]))
        print(f"\n2. same wall time: today's tiny {args.today_steps} steps, now's tiny {now_steps} steps "
              f"(x{ratios['tiny']:.2f}); best.pt on validation, table on the test split:", flush=True)
        res = {}
        for name, steps in (("today", args.today_steps), ("now", now_steps)):
            mod, kw = impls[name]
            wall, rows, best = train_eval(mod, kw, dirs, steps, args, args.work / f"run-{name}", name != "today")
            res[name] = rows
            print(f"  {name}: {steps} steps in {wall:.0f} s, best val RMSE {best:.4f}", flush=True)
        table = {"model (today)": res["today"]["model"], "model (now)": res["now"]["model"],
                 **{k: v for k, v in res["now"].items() if k != "model"}}
        print(format_table(table))
        name, base = best_baseline(res["now"])
        print(f"RMSE now / today = {res['now']['model']['rmse'] / res['today']['model']['rmse']:.3f}; "
              f"now / best non-learned baseline ({name}, the untrained base included) = "
              f"{res['now']['model']['rmse'] / base:.3f}")

    if not args.skip_size:
        print("\n3. size at 480x640 (MDE excluded), CPU forward latency batch 1:")
        for name in ("tiny", "small"):
            for impl, mod in (("today", today), ("now", now)):
                r = size_and_latency(mod, name)
                print(f"  {name:6s} {impl:5s} params {r['params_M']:.2f} M  ptflops {r['gmacs']:.2f} GMACs "
                      f"+ CSPN {r['cspn_gflops']:.2f} GFLOPs  latency {r['latency_s'] * 1e3:.0f} ms", flush=True)
    sys.stdout.flush()


if __name__ == "__main__":
    main()
