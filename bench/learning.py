"""Does training carry its weight? Trained models against their own untrained base, on sources
they did not train on.

    python bench/learning.py --checkpoints 'ablate-quick/runs/standard/seed-*/last.pt'
    python bench/learning.py --train small --seeds 0,1 --steps 600        # train here first

Every row is the model minus its untrained base (`aligned-prior`: the robust fit of the prior
plus the local correction, what the untrained residual model returns; docs/METRICS.md §5) on the
same frame, RMSE per image, averaged; the interval is the crossed seed × frame one of the
ablation (docs/METRICS.md §6), over the checkpoints given (one per training seed). Test sets
(generated once under `--work`, none of them the quick ablation's own test set):

- synthetic: 48 numpy box rooms (root seed 3000), a source no quick-ablation model trains on;
- redwood-sample: the 5 real Redwood RGB-D frames of ../shared/data (skipped without it);
- procedural-transient: 32 Mitsuba rooms of another seed (2000) with transient multipath zones,
  the quick ablation's test simulation on other rooms;

each at 128×96 with the quick ablation's sensor (phone-40x30), simulated twice: with the
Standard training simulation (depthor++ od, sr, ce, ra: the statistical mirror/glass errors a
real sensor makes) and with the test simulation (od, ce, ra; for the rendered set, with its
transient multipath instead of sr). The prior is the synthetic one, seeded with the test seed.

`--train MODEL` first trains `--seeds` models for `--steps` on the quick ablation's training
setting (procedural rooms of root seed 0, online re-simulation with the Standard simulation,
augmentation, last checkpoint), so `small` can be measured the same way as `tiny`.
"""

from __future__ import annotations

import argparse
import glob
import time
from pathlib import Path

import numpy as np
import torch

from dtofsim.ablation.stats import crossed_interval

SENSOR = "phone-40x30"
RES = (128, 96)
STANDARD = ("od", "sr", "ce", "ra")
TEST = ("od", "ce", "ra")


def test_sets(work: Path) -> dict[str, Path]:
    """Generate (once) the test sets of the module docstring; {name: shard folder}."""
    from dtofsim.generate.job import GenerateSpec, run_generate

    specs: dict[str, GenerateSpec] = {}
    for sim, comps in (("standard sim", STANDARD), ("test sim", TEST)):
        specs[f"synthetic, {sim}"] = GenerateSpec(sensor=SENSOR, source="synthetic", frames=48, seed=3000,
                                                  resolution=RES, components=comps, keep_histogram=False)
        specs[f"redwood-sample, {sim}"] = GenerateSpec(sensor=SENSOR, source="redwood-sample", frames=5, seed=3000,
                                                       resolution=RES, components=comps, keep_histogram=False)
    specs["procedural-transient, test sim"] = GenerateSpec(
        sensor=SENSOR, source="procedural", frames=32, seed=2000, resolution=RES, components=TEST,
        keep_histogram=False, spp=16, physics="transient", transient_spp=1024)
    out = {}
    for name, spec in specs.items():
        d = work / name.replace(", ", "-").replace(" ", "_")
        try:
            t = time.perf_counter()
            run_generate(spec, d, workers=1, resume=True, command="bench/learning.py", progress=False)
            print(f"test set {name}: {d} ({time.perf_counter() - t:.0f} s)", flush=True)
            out[name] = d
        except (FileNotFoundError, OSError, KeyError, ValueError) as exc:
            print(f"test set {name}: skipped ({exc})", flush=True)
    return out


def train_models(model: str, seeds: list[int], steps: int, work: Path) -> list[Path]:
    """Checkpoints of `model` trained as the quick ablation's Standard row trains (module docstring)."""
    from dtofsim.data import ShardDataset
    from dtofsim.generate.job import GenerateSpec, run_generate
    from dtofsim.model.train import TrainConfig, Trainer

    gt = work / "train-procedural"
    run_generate(GenerateSpec(sensor=SENSOR, source="procedural", frames=192, seed=0, resolution=RES, preset="ideal",
                              keep_histogram=False, spp=16), gt, workers=1, resume=True, command="bench/learning.py",
                 progress=False)
    ds = ShardDataset(gt, resimulate=True, preset="depthor++", components=STANDARD)
    out = []
    for seed in seeds:
        run = work / f"run-{model}-seed{seed}-{steps}"
        if not (run / "last.pt").is_file():
            t = time.perf_counter()
            cfg = TrainConfig(model=model, steps=steps, batch_size=4, max_lr=1e-3, seed=seed, prior="synthetic",
                              val_every=0, ckpt_every=0, silog_lambda=0.0)
            Trainer(cfg, ds, None, run).run()
            print(f"trained {model} seed {seed}: {steps} steps in {time.perf_counter() - t:.0f} s", flush=True)
        out.append(run / "last.pt")
    return out


def per_frame(ckpt: Path, shards: Path) -> tuple[np.ndarray, np.ndarray]:
    """(model RMSE per frame, base RMSE per frame) of one checkpoint on one test set."""
    from dtofsim.data import ShardDataset
    from dtofsim.model.checkpoint import load_model
    from dtofsim.model.evaluate import evaluate

    model, _ = load_model(ckpt)
    rows: dict[str, list[dict[str, float]]] = {}
    evaluate(model, ShardDataset(shards), "synthetic", seed=1000, batch_size=8, per_image=rows)
    return (np.array([r["rmse"] for r in rows["model"]]), np.array([r["rmse"] for r in rows["aligned-prior"]]))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--checkpoints", default=None, help="glob of checkpoints, one per training seed")
    ap.add_argument("--train", default=None, help="train this model config here first (tiny, small)")
    ap.add_argument("--seeds", default="0,1,2,3")
    ap.add_argument("--steps", type=int, default=600)
    ap.add_argument("--work", type=Path, default=Path("bench_out/learning"))
    ap.add_argument("--threads", type=int, default=1)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    args.work.mkdir(parents=True, exist_ok=True)
    if args.train:
        ckpts = train_models(args.train, [int(s) for s in args.seeds.split(",")], args.steps, args.work)
    elif args.checkpoints:
        ckpts = [Path(p) for p in sorted(glob.glob(args.checkpoints))]
    else:
        raise SystemExit("bench/learning.py: give --checkpoints GLOB or --train MODEL")
    if not ckpts:
        raise SystemExit(f"bench/learning.py: no checkpoint matches {args.checkpoints!r}")
    sets = test_sets(args.work)
    print(f"\n{len(ckpts)} checkpoint(s): {', '.join(str(c) for c in ckpts)}")
    print("model minus its untrained base (aligned-prior), RMSE per image averaged; 95 % interval over seeds × frames:")
    print(f"  {'test set':34s} {'frames':>6s} {'base':>7s} {'model':>7s} {'Δ RMSE (m)':>28s} {'relative':>24s}")
    for name, d in sets.items():
        pairs = [per_frame(c, d) for c in ckpts]
        model = np.stack([p[0] for p in pairs])
        base = pairs[0][1]
        diff = model - base[None]
        iv = crossed_interval(diff)
        ref = float(base.mean())
        rel = f"{100 * iv.mean / ref:+.1f} %"
        if iv.lo is not None:
            rel += f" [{100 * iv.lo / ref:+.1f}, {100 * iv.hi / ref:+.1f}]"
        span = "" if iv.lo is None else f" [{iv.lo:+.4f}, {iv.hi:+.4f}]"
        print(f"  {name:34s} {diff.shape[1]:6d} {ref:7.4f} {float(model.mean()):7.4f} {iv.mean:+.4f}{span:>21s} "
              f"{rel:>24s}", flush=True)


if __name__ == "__main__":
    main()
