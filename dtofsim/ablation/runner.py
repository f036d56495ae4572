"""`dtofsim ablate`: reproduce the DEPTHOR++ simulation-component ablation for any sensor.

For an `AblationConfig` (dtofsim.ablation.config): generate or reuse the shared test set and one
training shard set per variant (folders keyed by the generation job's hash, so a second
ablation or a resumed one reuses them), train one model per (variant, seed) with model
selection on a held-out part of that variant's *own* simulation (never the test set), score
every best checkpoint on the same test set, and write results.csv / results.json / results.md /
results.png (dtofsim.ablation.report).

Output folder:
    ablation.json              the resolved config (and the TOML text) of the first run
    shards/{train,test}-<hash>/  shard folders (or under [run] shard_cache)
    runs/<variant>/seed-<s>/   train.log, last.pt, best.pt, metrics.jsonl, test_metrics.json,
                               test_per_frame.json (each test frame's metrics, for the paired
                               differences of the report), run.json (everything the run
                               depended on), DONE (written last)
    baselines.json             non-learned baselines on the test set (nearest, linear, ...)
    results.*                  the table

Resume: a run whose DONE marker carries the same run key (hash of everything it depends on) is
skipped; a run killed mid-training continues from its last.pt (dtofsim.model.train resume).
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import shlex
import sys
import time
from collections.abc import Iterator
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from ..atomic import atomic_write_text
from ..executor import check_engine, run_tasks
from ..shards.lock import DirectoryLocked, directory_lock
from ..shards.manifest import Manifest, job_id
from .config import AblationConfig, ConfigError, Variant, load_config
from .shards import (
    AblationError,
    check_no_overlap,
    ensure_shards,
    recorded_job,
    shard_root,
    spec_id,
    test_spec,
    train_spec,
    write_recorded,
)

__all__ = ["AblationError", "AblationResult", "ConfigError", "RunTask", "check_no_overlap", "load_config",
           "run_ablation", "test_spec", "train_spec"]

DONE_NAME = "DONE"
PER_FRAME_NAME = "test_per_frame.json"
CONFIG_NAME = "ablation.json"


# ---------------------------------------------------------------------------------------------
# runs
# ---------------------------------------------------------------------------------------------


@dataclass
class RunTask:
    """One (variant, seed) training + evaluation; everything a worker process needs."""

    cfg: AblationConfig
    variant: Variant
    seed: int
    run_dir: str
    train_dir: str
    test_dir: str
    key: str
    record: dict[str, Any] = field(default_factory=dict)


def _hash(d: dict[str, Any]) -> str:
    return hashlib.sha256(json.dumps(d, sort_keys=True).encode()).hexdigest()


def run_inputs(cfg: AblationConfig, variant: Variant, seed: int, train_id: str, test_id: str) -> dict[str, Any]:
    """What a run depends on; the generation jobs enter by their hashes (which cover the sensor
    profile's sha256, the source, frame counts, preset, components and the dtofsim version)."""
    return {
        "variant": asdict(variant), "seed": seed, "train_job": train_id, "test_job": test_id,
        "train_frames": cfg.train_frames, "val_frames": cfg.val_frames, "model": cfg.model, "prior": cfg.prior,
        "steps": cfg.steps, "batch_size": cfg.batch_size, "lr": cfg.lr, "val_every": cfg.val_every,
        "eval_batch_size": cfg.eval_batch_size, "train_simulate": cfg.train_simulate,
    }


def read_done(run_dir: Path) -> dict[str, Any] | None:
    path = run_dir / DONE_NAME
    if not path.is_file():
        return None
    try:
        return json.loads(path.read_text())
    except json.JSONDecodeError:
        return None  # a torn marker is no marker (it is written atomically, so this is foreign)


def execute_run(task: RunTask) -> dict[str, Any]:
    """Train one model, evaluate its validation-selected checkpoint on the test set, write
    test_metrics.json and run.json, then the DONE marker. Returns the test metrics record."""
    import torch
    from torch.utils.data import Subset

    from ..data import ShardDataset
    from ..model.checkpoint import load_model
    from ..model.evaluate import evaluate
    from ..model.train import TrainConfig, Trainer

    cfg = task.cfg
    run_dir = Path(task.run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    old_threads = torch.get_num_threads()
    torch.set_num_threads(cfg.threads)  # 2 busy cores: more threads than cores is ~10x slower
    try:
        with open(run_dir / "train.log", "a") as logf, contextlib.redirect_stderr(logf), contextlib.redirect_stdout(logf):
            if cfg.train_simulate == "online":  # zones re-simulated from the stored GT (dtofsim.data)
                full = ShardDataset(task.train_dir, resimulate=True, preset=task.variant.preset,
                                    components=task.variant.components)
            else:
                full = ShardDataset(task.train_dir)
            n_train, n_val = cfg.train_frames, cfg.val_frames
            if len(full) != n_train + n_val:
                raise AblationError(f"{task.train_dir}: {len(full)} frames, expected {n_train + n_val}")
            train_set = Subset(full, range(n_train))
            val_set = Subset(full, range(n_train, n_train + n_val)) if n_val else None
            tcfg = TrainConfig(model=cfg.model, steps=cfg.steps, batch_size=cfg.batch_size, max_lr=cfg.lr,
                               seed=task.seed, prior=cfg.prior, val_every=cfg.val_every, ckpt_every=cfg.ckpt_every,
                               num_workers=cfg.loader_workers, device=cfg.device)
            resume = (run_dir / "last.pt").is_file()
            t0 = time.monotonic()
            trainer = Trainer(tcfg, train_set, val_set, run_dir, resume=resume)
            result: dict[str, Any] = trainer.run() if trainer.step < tcfg.steps else {"step": trainer.step, "val": None}
            train_s = time.monotonic() - t0
            # best.pt = lowest validation RMSE; absent only if validation never gave a finite RMSE
            ckpt = "best.pt" if (run_dir / "best.pt").is_file() else "last.pt"
            model, state = load_model(run_dir / ckpt, cfg.device)
            t1 = time.monotonic()
            test_ds = ShardDataset(task.test_dir)
            per_image: dict[str, list[dict[str, float]]] = {}
            rows = evaluate(model, test_ds, cfg.prior, baselines=False, seed=cfg.test.seed,
                            batch_size=cfg.eval_batch_size, device=cfg.device, per_image=per_image)
            eval_s = time.monotonic() - t1
    finally:
        torch.set_num_threads(old_threads)
    metrics = {k: _finite(v) for k, v in rows["model"].items()}
    rec = {
        "variant": task.variant.name, "seed": task.seed, "metrics": metrics, "test_frames": len(test_ds),
        "checkpoint": ckpt, "checkpoint_step": int(state.get("step", 0)),
        "best_val_rmse": _finite(state.get("best_val_rmse")), "train_s": round(train_s, 1),
        "eval_s": round(eval_s, 1), "resumed_training": resume, "final_step": int(result["step"]),
    }
    frames = per_image.get("model", [])
    per_frame = {"test_frames": len(frames),
                 "metrics": {k: [_finite(f.get(k)) for f in frames] for k in (frames[0] if frames else {})}}
    atomic_write_text(run_dir / PER_FRAME_NAME, json.dumps(per_frame) + "\n")
    atomic_write_text(run_dir / "test_metrics.json", json.dumps(rec, indent=2) + "\n")
    atomic_write_text(run_dir / "run.json", json.dumps({**task.record, "result": rec}, indent=2, default=str) + "\n")
    atomic_write_text(run_dir / DONE_NAME, json.dumps({"key": task.key, "inputs": task.record.get("run_inputs"),
                                                       "finished": time.time()}) + "\n")
    return rec


def _finite(v: Any) -> float | None:
    try:
        f = float(v)
    except (TypeError, ValueError):
        return None
    return f if f == f and abs(f) != float("inf") else None


def _thread_env(threads: int) -> None:
    """Per worker process: the numeric libraries' thread count (`[run] threads`)."""
    for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ[var] = str(threads)


# ---------------------------------------------------------------------------------------------
# the ablation
# ---------------------------------------------------------------------------------------------


@dataclass
class AblationResult:
    """What `run_ablation` did: runs trained now, runs skipped as done, the output files."""

    out: Path
    trained: list[tuple[str, int]]
    skipped: list[tuple[str, int]]
    runs: list[dict[str, Any]]
    files: dict[str, Path]
    warnings: list[str]


def _shard_hashes(directory: Path) -> dict[str, Any]:
    man = Manifest.load(directory)
    return {"dir": str(directory), "job_id": man.job_id, "job": man.job,
            "shards": {n: r.sha256 for n, r in sorted(man.shards.items())}}


def _describe(sensor: str, preset: str, components: tuple[str, ...] | None) -> str:
    if preset == "recorded":
        return "recorded real-sensor measurements (not simulated)"
    from ..profile import load_profile
    from ..sim.simulate import describe

    return describe(load_profile(sensor), preset, components)


def _config_record(cfg: AblationConfig) -> dict[str, Any]:
    d = {k: v for k, v in asdict(cfg).items() if k != "raw"}
    d["path"] = str(cfg.path)
    return d


def _check_out(cfg: AblationConfig, out: Path, resume: bool) -> None:
    marker = out / CONFIG_NAME
    if marker.is_file() and not resume:
        raise AblationError(f"{out}: already holds an ablation ({CONFIG_NAME}); pass resume=True to finish it, "
                            "or choose another `out`")
    if not marker.is_file() and out.is_dir() and any(out.iterdir()) and not resume:
        raise AblationError(f"{out}: not empty and not an ablation folder; choose an empty `out`")
    if marker.is_file():
        old = json.loads(marker.read_text())
        if old.get("config", {}).get("name") != cfg.name:
            raise AblationError(f"{out}/{CONFIG_NAME}: ablation {old.get('config', {}).get('name')!r} there, "
                                f"{cfg.name!r} now; cannot resume a different ablation")


def run_ablation(cfg: AblationConfig | str | Path, out: str | Path, *, resume: bool = False, engine: str = "local",
                 workers: int | None = None, progress: bool = True, log: Any = None) -> AblationResult:
    """Generate, train, evaluate and report one ablation (see the module docstring)."""
    if not isinstance(cfg, AblationConfig):
        cfg = load_config(cfg)
    workers = cfg.workers if workers is None else workers
    check_engine(engine, workers)
    log = log or (lambda msg: print(f"[ablate] {msg}", file=sys.stderr, flush=True))
    out = Path(out)
    _check_out(cfg, out, resume)
    out.mkdir(parents=True, exist_ok=True)
    with _lock(out):
        return _run_locked(cfg, out, resume=resume, engine=engine, workers=workers, progress=progress, log=log)


@contextlib.contextmanager
def _lock(out: Path) -> Iterator[None]:
    """One ablation process per output folder (a second `--resume` would redo running runs): the
    shards' directory lock (`dtofsim.shards.lock`, OUT/.dtofsim.lock), which also takes over the
    lock of a killed run."""
    with contextlib.ExitStack() as stack:
        try:
            stack.enter_context(directory_lock(out, shlex.join(sys.argv), reentrant=False))
        except DirectoryLocked:
            raise AblationError(f"{out}: another `dtofsim ablate` is running on this folder") from None
        yield


def _run_locked(cfg: AblationConfig, out: Path, *, resume: bool, engine: str, workers: int, progress: bool,
                log: Any) -> AblationResult:
    from .report import write_report

    if not (out / CONFIG_NAME).is_file():
        atomic_write_text(out / CONFIG_NAME, json.dumps(
            {"config": _config_record(cfg), "toml": cfg.path.read_text() if cfg.path.is_file() else None,
             "command": shlex.join(sys.argv)}, indent=2, default=str) + "\n")
    shards = shard_root(cfg, out)
    t_start = time.monotonic()

    # --- which runs are finished? Decided from hashes alone, before generating anything.
    tspec = test_spec(cfg)
    test_id = job_id(recorded_job(cfg)) if tspec is None else spec_id(tspec)
    test_dir = shards / f"test-{test_id[:16]}"
    train_ids = {v.name: spec_id(train_spec(cfg, v)) for v in cfg.variants}
    pending: list[tuple[Variant, int, Path, str, dict[str, Any]]] = []
    skipped, done_runs = [], []
    for v in cfg.variants:
        for seed in cfg.seeds:
            run_dir = out / "runs" / v.slug / f"seed-{seed}"
            inputs = run_inputs(cfg, v, seed, train_ids[v.name], test_id)
            key = _hash(inputs)
            done = read_done(run_dir)
            if done is not None:
                if done.get("key") != key:
                    raise AblationError(f"{run_dir}/{DONE_NAME}: finished with another configuration "
                                        f"({_diff(done.get('inputs'), inputs)}); use a new `out`")
                skipped.append((v.name, seed))
                done_runs.append(json.loads((run_dir / "test_metrics.json").read_text()))
            else:
                old = _old_key(run_dir)
                if (run_dir / "last.pt").is_file() and old is not None and old != key:
                    raise AblationError(f"{run_dir}: a partial run of another configuration; use a new `out`")
                pending.append((v, seed, run_dir, key, inputs))

    # --- the test set (every run needs it), then the training sets of variants with pending runs
    if tspec is None:
        write_recorded(cfg, test_dir, log)
    else:
        ensure_shards(tspec, test_dir, workers=workers, engine=engine, progress=progress, log=log)
    train_dirs: dict[str, Path] = {}
    for v in cfg.variants:
        if any(p[0] is v for p in pending):
            d = shards / f"train-{train_ids[v.name][:16]}"
            ensure_shards(train_spec(cfg, v), d, workers=workers, engine=engine, progress=progress, log=log)
            train_dirs[v.name] = d
    if train_dirs:
        check_no_overlap(next(iter(train_dirs.values())), test_dir, cfg.train_source, cfg.test.source)
    gen_s = time.monotonic() - t_start

    # --- runs
    test_rec = _shard_hashes(test_dir)
    test_desc = _describe(cfg.test.sensor, cfg.test.preset, cfg.test.components)
    tasks = []
    for v, seed, run_dir, key, inputs in pending:
        d = train_dirs[v.name]
        train_rec = _shard_hashes(d)
        run_dir.mkdir(parents=True, exist_ok=True)
        atomic_write_text(run_dir / "KEY", key + "\n")
        record = {
            "ablation": cfg.name, "config_file": str(cfg.path), "config": _config_record(cfg),
            "variant": asdict(v), "seed": seed, "run_key": key, "run_inputs": inputs,
            "train_simulation": _describe(cfg.sensor, v.preset, v.components),
            "train_simulation_mode": ("stored: zones simulated at generation" if cfg.train_simulate == "stored"
                                      else "online: zones re-simulated from the stored GT per item, seed "
                                           "dtofsim.data.epoch_seed(train seed, 0), sample_id = frame index"),
            "test_simulation": test_desc,
            "train_split": {"frames": [0, cfg.train_frames], "val_frames": [cfg.train_frames,
                                                                           cfg.train_frames + cfg.val_frames]},
            "train_shards": train_rec, "test_shards": test_rec,
            "versions": _versions(),
        }
        tasks.append(RunTask(cfg, v, seed, str(run_dir), str(d), str(test_dir), key, record))
    if skipped:
        log(f"skip {len(skipped)} finished run(s): " + ", ".join(f"{n}/seed {s}" for n, s in skipped))
    new_runs = _execute(tasks, engine, workers, log)
    trained = [(t.variant.name, t.seed) for t in tasks]

    # --- non-learned baselines on the same test set (context: does the model beat interpolation?)
    baselines = _baselines(cfg, test_dir, test_id, out, log) if cfg.baselines else {}
    runs = done_runs + new_runs
    order = {(v.name, s): i for i, (v, s) in enumerate((v, s) for v in cfg.variants for s in cfg.seeds)}
    runs.sort(key=lambda r: order[(r["variant"], r["seed"])])
    files, warnings = write_report(cfg, out, runs, baselines, test_rec=test_rec, per_frame=_per_frame(cfg, out),
                                   timing={"generation_s": round(gen_s, 1), "total_s": round(time.monotonic() - t_start, 1)})
    for w in warnings:
        log(w)
    return AblationResult(out, trained, skipped, runs, files, warnings)


def _per_frame(cfg: AblationConfig, out: Path) -> dict[str, dict[int, dict[str, Any]]]:
    """{variant: {seed: {metric: [value per test frame]}}} of the finished runs that wrote them."""
    found: dict[str, dict[int, dict[str, Any]]] = {}
    for v in cfg.variants:
        for seed in cfg.seeds:
            path = out / "runs" / v.slug / f"seed-{seed}" / PER_FRAME_NAME
            if path.is_file() and (path.parent / DONE_NAME).is_file():
                found.setdefault(v.name, {})[seed] = json.loads(path.read_text())["metrics"]
    return found


def _diff(old: dict[str, Any] | None, new: dict[str, Any]) -> str:
    if not isinstance(old, dict):
        return "run key differs"
    keys = sorted(k for k in set(old) | set(new) if old.get(k) != new.get(k))
    hint = {"train_job": "training shards' generation job (sensor profile, source, frames, simulation or "
                         "dtofsim version)", "test_job": "test set's generation job (sensor profile, source, "
                                                         "frames, simulation or dtofsim version)"}
    return "changed: " + "; ".join(hint.get(k, f"{k} {old.get(k)!r} -> {new.get(k)!r}") for k in keys)


def _old_key(run_dir: Path) -> str | None:
    p = run_dir / "KEY"
    return p.read_text().strip() if p.is_file() else None


def _versions() -> dict[str, str]:
    import numpy
    import torch

    from .. import __version__

    return {"dtofsim": __version__, "torch": torch.__version__, "numpy": numpy.__version__, "python": sys.version.split()[0]}


def _execute(tasks: list[RunTask], engine: str, workers: int, log: Any) -> list[dict[str, Any]]:
    """Run the tasks with the executor (`dtofsim.executor`: inline with 1 worker, a spawn process
    pool, or Ray tasks); returns their test records in completion order."""
    results: list[dict[str, Any]] = []

    def finished(rec: dict[str, Any]) -> None:
        m = rec["metrics"]
        log(f"done {rec['variant']} / seed {rec['seed']}: test RMSE {m.get('rmse'):.4f}, d1 {m.get('d1'):.4f} "
            f"(train {rec['train_s']:.0f} s, eval {rec['eval_s']:.0f} s)")
        results.append(rec)

    if not tasks:
        return results
    for t in tasks:
        log(f"queue {t.variant.name} / seed {t.seed} -> {t.run_dir}")
    run_tasks(execute_run, tasks, on_result=finished, engine=engine, workers=workers, worker_setup=_thread_env,
              setup_args=(tasks[0].cfg.threads,), retries=1, worker_logs=False)
    return results


def _baselines(cfg: AblationConfig, test_dir: Path, test_id: str, out: Path, log: Any) -> dict[str, Any]:
    path = out / "baselines.json"
    if path.is_file():
        old = json.loads(path.read_text())
        if old.get("test_job") == test_id and old.get("prior") == cfg.prior:
            return old["rows"]
    import torch

    from ..data import ShardDataset
    from ..model.evaluate import evaluate

    log("evaluate non-learned baselines on the test set")
    old_threads = torch.get_num_threads()
    torch.set_num_threads(cfg.threads)
    try:
        rows = evaluate(None, ShardDataset(test_dir), cfg.prior, baselines=True, seed=cfg.test.seed,
                        batch_size=cfg.eval_batch_size)
    finally:
        torch.set_num_threads(old_threads)
    finite = {name: {k: _finite(v) for k, v in m.items()} for name, m in rows.items()}  # JSON: NaN → null
    atomic_write_text(path, json.dumps({"test_job": test_id, "prior": cfg.prior, "rows": finite}, indent=2) + "\n")
    return finite
