"""`dtofsim generate`: source → frames → simulate → shards, resumable and worker-independent.

Shard k holds global frames [k·K, min((k+1)·K, N)). Frame i comes from the source with the
source's seed stream of (root seed, i) and is simulated with `simulate(seed=root, sample_id=i)`,
so a shard's arrays depend only on (root seed, shard index, inputs, options): any `--workers`
or `--engine` writes the same content (the `command` attribute is the only difference).

Engines: "local" runs shards inline (1 worker) or in a spawn-context process pool (Mitsuba and
fork do not mix); "ray" runs one task per shard on a Ray cluster (a local one without
`address`); the output directory must then be on storage every node sees.
"""

from __future__ import annotations

import errno
import json
import multiprocessing as mp
import os
import queue
import shlex
import sys
import time
from collections.abc import Callable
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ..diskspace import translate_enospc
from ..shards.lock import directory_lock
from ..shards.manifest import (
    MANIFEST_NAME,
    MAX_SHARDS,
    TEMP_GLOB,
    Manifest,
    ShardRecord,
    file_sha256,
    job_id,
    shard_bounds,
    shard_count,
    shard_name,
)
from ..shards.reader import format_components
from ..shards.schema import DEFAULT_COMPRESSION, SCHEMA_VERSION, compression_kwargs
from ..shards.writer import ShardWriter, frame_record
from .plausibility import implausible, warn_once, warned, warned_set
from .sources import open_source

__all__ = ["GenerateSpec", "Progress", "ResumeError", "run_generate", "write_shard"]

DEFAULT_SHARD_SIZE = 32
SEED_LIMIT = 2**63
"""Root seeds are 0 ≤ seed < 2^63: they are stored as int64-safe attributes and fed to SeedSequence."""


class ResumeError(ValueError):
    """The output directory holds another job's shards, or shards without `--resume`."""


@dataclass(frozen=True)
class GenerateSpec:
    """Everything shard content depends on (the manifest's "job" is built from it)."""

    sensor: str
    source: str
    frames: int
    seed: int
    shard_size: int = DEFAULT_SHARD_SIZE
    resolution: tuple[int, int] | None = None  # (W, H)
    preset: str = "depthor++"
    components: tuple[str, ...] | None = None
    datasets_file: str | None = None
    compression: str = DEFAULT_COMPRESSION
    keep_histogram: bool = True
    spp: int | None = None
    physics: str = "gt"  # "transient": zones from rendered per-zone transients (procedural / scene sources)
    transient_spp: int = 1024  # samples per zone of the transient render (physics="transient")
    views: str = "fixed"  # scene:PATH cameras: fixed | jitter | random (renderers.camera.sample_view)
    units_to_m: float = 1.0  # scene:PATH units in metres

    def __post_init__(self) -> None:
        for name in ("frames", "shard_size"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f"{name}: expected a positive integer, got {value!r}")
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or not 0 <= self.seed < SEED_LIMIT:
            raise ValueError(f"seed: expected an integer with 0 ≤ seed < 2^63, got {self.seed!r}")
        if self.num_shards > MAX_SHARDS:
            raise ValueError(f"frames {self.frames} with shard_size={self.shard_size} makes {self.num_shards:,} "
                             f"shards; at most {MAX_SHARDS:,} fit one directory (raise `shard_size`)")
        if self.resolution is not None and (len(self.resolution) != 2 or min(self.resolution) < 1):
            raise ValueError(f"resolution: expected WxH with positive sizes, got {self.resolution!r}")
        if self.spp is not None and (isinstance(self.spp, bool) or not isinstance(self.spp, int) or self.spp < 1):
            raise ValueError(f"spp: expected a positive integer, got {self.spp!r}")
        compression_kwargs(self.compression)  # raises on an unknown name
        if self.physics not in PHYSICS:
            raise ValueError(f"physics: expected one of {', '.join(PHYSICS)}, got {self.physics!r}")
        if self.physics == "transient" and not (self.source == "procedural" or self.source.startswith("scene:")):
            raise ValueError(f"physics='transient': renders the scene, so `source` must be procedural or "
                             f"scene:PATH, got {self.source!r}")
        if isinstance(self.transient_spp, bool) or not isinstance(self.transient_spp, int) or self.transient_spp < 1:
            raise ValueError(f"transient_spp: expected a positive integer, got {self.transient_spp!r}")
        if self.views not in ("fixed", "jitter", "random"):
            raise ValueError(f"views: expected fixed, jitter or random, got {self.views!r}")
        if isinstance(self.units_to_m, bool) or not isinstance(self.units_to_m, (int, float)) or not self.units_to_m > 0:
            raise ValueError(f"units_to_m: expected a positive number of metres per scene unit, got {self.units_to_m!r}")

    @property
    def num_shards(self) -> int:
        return shard_count(self.frames, self.shard_size)

    def shard_range(self, index: int) -> tuple[int, int]:
        return shard_bounds(index, self.shard_size, self.frames)

    def job(self, profile: Any) -> dict[str, Any]:
        """The manifest's job record: this spec plus the profile's hash and the versions."""
        from .. import __version__

        d = asdict(self)
        if self.physics == "gt":  # job ids of ground-truth-physics jobs stay what they were
            del d["physics"], d["transient_spp"]
        for key, default in (("views", "fixed"), ("units_to_m", 1.0)):
            if d[key] == default:  # left out at their defaults: jobs from before these options keep their id
                del d[key]
        d["resolution"] = list(self.resolution) if self.resolution else None
        d["components"] = list(self.components) if self.components is not None else None
        if self.datasets_file is not None:
            d["datasets_file"] = os.path.abspath(self.datasets_file)
        d.update(
            sensor_name=profile.name,
            profile_sha256=profile.sha256,
            schema_version=SCHEMA_VERSION,
            dtofsim_version=__version__,
        )
        return d


def _sim_description(profile: Any, spec: GenerateSpec) -> str:
    try:
        from ..sim.simulate import describe

        return describe(profile, spec.preset, spec.components)
    except ImportError:
        return f"profile={profile.name}; preset={spec.preset}; components={spec.components}"


# ---------------------------------------------------------------------------------------------
# one shard (runs in any process)
# ---------------------------------------------------------------------------------------------

_CONTEXT: dict[GenerateSpec, tuple[Any, Any]] = {}
_PROGRESS_QUEUE: Any = None


def _context(spec: GenerateSpec) -> tuple[Any, Any]:
    """(profile, source) for a spec, built once per process."""
    if spec not in _CONTEXT:
        from ..profile import load_profile

        profile = load_profile(spec.sensor)
        source = open_source(spec.source, root_seed=spec.seed, resolution=spec.resolution,
                             datasets_file=spec.datasets_file, spp=spec.spp, views=spec.views,
                             units_to_m=spec.units_to_m)
        _CONTEXT.clear()
        _CONTEXT[spec] = (profile, source)
    return _CONTEXT[spec]


def shard_attrs(spec: GenerateSpec, profile: Any, index: int, command: str) -> dict[str, Any]:
    """File attributes of shard `index` (see dtofsim.shards.schema.REQUIRED_ATTRS)."""
    from .. import __version__

    first, end = spec.shard_range(index)
    return {
        "dtofsim_version": __version__,
        "job_id": job_id(spec.job(profile)),
        "sensor": profile.name,
        "profile_toml": profile.toml_text,
        "profile_sha256": profile.sha256,
        "preset": spec.preset,
        "components": format_components(spec.components),
        "sim_config": _sim_description(profile, spec),
        "source_spec": spec.source,
        "root_seed": int(spec.seed),
        "shard_index": int(index),
        "first_frame": int(first),
        "num_frames": int(end - first),
        "frames_total": int(spec.frames),
        "max_range_m": float(profile.range.max_m),
        "command": command,
    }


def write_shard(spec: GenerateSpec, out_dir: str | Path, index: int, command: str = "",
                on_frame: Callable[[int], None] | None = None) -> ShardRecord:
    """Render, simulate and write shard `index`; returns its manifest record."""
    from ..sim.baselines.prep import prepare_frame
    from ..sim.simulate import simulate

    profile, source = _context(spec)
    first, end = spec.shard_range(index)
    attrs = shard_attrs(spec, profile, index, command)
    with ShardWriter(Path(out_dir) / shard_name(index), end - first, attrs, spec.compression) as writer:
        for i in range(first, end):
            frame, frame_seed = source.frame(i)
            frame = prepare_frame(spec.preset, frame)  # a baseline's own GT pre-processing, if any
            m = simulate(frame, profile, seed=spec.seed, sample_id=i, preset=spec.preset,
                         components=spec.components, keep_histogram=spec.keep_histogram,
                         **_physics_inputs(spec, profile, frame, i))
            if not warned(attrs["job_id"]):
                why = implausible(frame, m, profile)
                if why is not None:
                    _warn(attrs["job_id"], f"frame {i}: {why} [said once per job]")
            writer.add(frame_record(frame, m, frame_index=i, frame_seed=frame_seed))
            if on_frame is not None:
                on_frame(1)
        return writer.close()


PHYSICS = ("gt", "transient")
TRANSIENT_STREAM = 2
"""Seed stream of the transient render: SeedSequence([root, i, 2]) (the source's is 1)."""


def _physics_inputs(spec: GenerateSpec, profile: Any, frame: Any, index: int) -> dict[str, Any]:
    """simulate()'s physics arguments: none for "gt"; for "transient", the frame's scene rendered
    into per-zone transients (`renderers.zone_transients`), which simulate never renders itself."""
    if spec.physics == "gt":
        return {}
    from .. import renderers

    seed = int(np.random.SeedSequence([int(spec.seed), int(index), TRANSIENT_STREAM]).generate_state(1)[0])
    tr = renderers.zone_transients(frame.scene, profile, spp=spec.transient_spp, seed=seed, width=frame.width,
                                   height=frame.height, intrinsics=frame.intrinsics)
    return {"physics": "transient", "transients": tr}


def _worker_init(progress_queue: Any = None) -> None:
    """Per worker process: one thread for the numeric libraries and the renderer (2 cores here
    would otherwise be oversubscribed, docs/INSTALL.md §2), and the progress channel."""
    global _PROGRESS_QUEUE
    _PROGRESS_QUEUE = progress_queue
    for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "BLOSC_NTHREADS"):
        os.environ[var] = "1"
    os.environ["DTOFSIM_WORKER"] = "1"


def _limit_renderer_threads() -> None:
    try:  # (importing dtofsim.renderers.variant needs the package too: no second route)
        from ..renderers import set_thread_count
    except ImportError:
        return
    set_thread_count(1)


def _report(n: int) -> None:
    if _PROGRESS_QUEUE is not None:
        _PROGRESS_QUEUE.put(n)


def _warn(key: str, message: str) -> None:
    """A pool worker sends its warning to the main process, which says it once per job."""
    if _PROGRESS_QUEUE is not None:
        if not warned(key):
            warned_set(key)
            _PROGRESS_QUEUE.put((key, message))
    else:
        warn_once(key, message)


def _pool_task(spec: GenerateSpec, out_dir: str, index: int, command: str) -> ShardRecord:
    if spec.source == "procedural" or spec.source.startswith("scene:"):
        _limit_renderer_threads()
    return write_shard(spec, out_dir, index, command, on_frame=_report)


# ---------------------------------------------------------------------------------------------
# progress
# ---------------------------------------------------------------------------------------------


class Progress:
    """A tqdm bar on a terminal; plain lines every `interval_s` otherwise (CI logs)."""

    def __init__(self, total: int, initial: int = 0, *, enabled: bool = True, interval_s: float | None = None,
                 stream: Any = None) -> None:
        from tqdm import tqdm

        self.stream = stream or sys.stderr
        self.total, self.n = total, initial
        self.enabled = enabled
        self.tty = enabled and hasattr(self.stream, "isatty") and self.stream.isatty()
        self.interval_s = float(os.environ.get("DTOFSIM_PROGRESS_INTERVAL", 5.0)) if interval_s is None else interval_s
        self._format = tqdm.format_meter
        self._start = self._last = time.monotonic()
        self._start_n = initial
        self._bar = tqdm(total=total, initial=initial, unit="frame", file=self.stream, mininterval=0.5,
                         dynamic_ncols=True, desc="generate") if self.tty else None

    def update(self, n: int = 1) -> None:
        self.n += n
        if self._bar is not None:
            self._bar.update(n)
            return
        now = time.monotonic()
        if self.enabled and (now - self._last >= self.interval_s or self.n >= self.total):
            self._last = now
            self._line(now)

    def _line(self, now: float) -> None:
        elapsed = now - self._start
        rate = (self.n - self._start_n) / elapsed if elapsed > 0 else None
        text = self._format(self.n, self.total, elapsed, prefix="generate", unit="frame", rate=rate, ascii=True, ncols=0)
        print(text, file=self.stream, flush=True)

    def close(self) -> None:
        if self._bar is not None:
            self._bar.close()
        elif self.enabled and self.n < self.total:
            self._line(time.monotonic())


# ---------------------------------------------------------------------------------------------
# the job
# ---------------------------------------------------------------------------------------------


def _prepare(spec: GenerateSpec, out: Path, resume: bool, command: str) -> tuple[Manifest, list[int]]:
    """Load or start the manifest; return the shard indices still to write."""
    from ..profile import load_profile

    profile = load_profile(spec.sensor)
    job = spec.job(profile)
    existing = sorted(p.name for p in out.glob("shard-*.h5"))
    if (out / MANIFEST_NAME).exists():
        if not resume:
            raise ResumeError(f"{out}: already holds a dtofsim job ({MANIFEST_NAME}); pass resume=True to finish it, or choose another `out_dir`")
        man = Manifest.load(out)
        if man.job_id != job_id(job):
            diff = sorted(k for k in set(job) | set(man.job) if job.get(k) != man.job.get(k))
            detail = ", ".join(f"{k}: {man.job.get(k)!r} there, {job.get(k)!r} now" for k in diff)
            raise ResumeError(f"{out}/{MANIFEST_NAME}: written by a different job; cannot resume ({detail})")
    elif existing:
        raise ResumeError(f"{out}: holds shard files ({existing[0]}, ...) but no {MANIFEST_NAME}; choose an empty `out_dir`")
    else:
        man = Manifest(job=job, frames_total=spec.frames, shard_size=spec.shard_size)
    for tmp in out.glob(TEMP_GLOB):  # left by a killed run (we hold the lock); never a finished shard
        tmp.unlink()
    todo = []
    for index in range(spec.num_shards):
        name = shard_name(index)
        rec, path = man.shards.get(name), out / name
        if rec is not None and path.is_file() and path.stat().st_size == rec.bytes and file_sha256(path) == rec.sha256:
            continue
        man.shards.pop(name, None)
        todo.append(index)
    man.commands.append(command)
    with translate_enospc(out / MANIFEST_NAME):
        man.save(out)
    return man, todo


def _check_source_length(spec: GenerateSpec) -> None:
    _, source = _context(spec)
    if source.length is not None and spec.frames > source.length:
        raise ValueError(f"frames {spec.frames}: source {spec.source!r} has only {source.length} frames")


def run_generate(spec: GenerateSpec, out_dir: str | Path, *, workers: int = 1, engine: str = "local",
                 address: str | None = None, resume: bool = False, command: str | None = None,
                 progress: bool = True, resolved_job: dict[str, Any] | None = None) -> Manifest:
    """Write every missing shard of `spec` into `out_dir`; returns the final manifest.

    `resolved_job` (the CLI's every content option, dtofsim.generate.jobfile) is stored in the manifest."""
    if engine not in ("local", "ray"):
        raise ValueError(f"engine: expected 'local' or 'ray', got {engine!r}")
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise ValueError(f"workers: expected a positive integer, got {workers!r}")
    if str(out_dir).strip() == "":
        raise ValueError("out_dir: empty path; name the output directory (out_dir='.' for the current one)")
    out = Path(out_dir)
    command = command if command is not None else shlex.join(sys.argv)
    _check_source_length(spec)
    _check_resources(spec, out, workers, resume)
    _make_dir(out)
    try:
        with directory_lock(out, command):
            return _run_locked(spec, out, workers, engine, address, resume, command, progress, resolved_job)
    except PermissionError as err:
        raise OutputError(f"out_dir {out}: cannot write {err.filename or out} ({err.strerror})") from err
    except OSError as err:
        if err.errno in (errno.EROFS, errno.EACCES):
            raise OutputError(f"out_dir {out}: cannot write {err.filename or out} ({err.strerror})") from err
        raise


class OutputError(ValueError):
    """The output directory cannot be created or written."""


def _make_dir(out: Path) -> None:
    try:
        out.mkdir(parents=True, exist_ok=True)
    except FileExistsError as err:
        raise OutputError(f"out_dir {out}: exists and is not a directory") from err
    except OSError as err:
        raise OutputError(f"out_dir {out}: cannot create the directory ({err.strerror}: {err.filename or out})") from err
    if not os.access(out, os.W_OK | os.X_OK):
        raise OutputError(f"out_dir {out}: the directory is not writable by this user")


def _frame_size(spec: GenerateSpec) -> tuple[int, int]:
    """(W, H) of the job's frames without rendering: the spec's, the source's, else frame 0's."""
    if spec.resolution is not None:
        return int(spec.resolution[0]), int(spec.resolution[1])
    _, source = _context(spec)
    res = getattr(source, "resolution", None)
    if res is not None:
        return int(res[0]), int(res[1])
    frame, _ = source.frame(0)
    return int(frame.width), int(frame.height)


def _check_resources(spec: GenerateSpec, out: Path, workers: int, resume: bool) -> None:
    """Refuse, before anything is written, a job that cannot fit (dtofsim.generate.resources)."""
    from ..profile import load_profile
    from .resources import MAX_COMPRESSION, check_disk, check_memory, frame_stored_bytes

    profile = load_profile(spec.sensor)
    w, h = _frame_size(spec)
    left, per_frame, measured = spec.frames, frame_stored_bytes(profile, w, h, spec.keep_histogram) / MAX_COMPRESSION, False
    if resume and (out / MANIFEST_NAME).is_file():
        try:
            man = Manifest.load(out)
        except ValueError:
            man = None  # _prepare reports it
        if man is not None and man.shards:
            left = max(0, spec.frames - man.frames_done)
            per_frame, measured = sum(r.bytes for r in man.shards.values()) / man.frames_done, True
    check_disk(out, left, per_frame, measured=measured)
    check_memory(profile, w, h, min(spec.shard_size, spec.frames), min(workers, spec.num_shards), spec.keep_histogram)


def _run_locked(spec: GenerateSpec, out: Path, workers: int, engine: str, address: str | None, resume: bool,
                command: str, progress: bool, resolved_job: dict[str, Any] | None = None) -> Manifest:
    man, todo = _prepare(spec, out, resume, command)
    if resolved_job is not None and man.resolved_job != resolved_job:
        man.resolved_job = resolved_job
        with translate_enospc(out / MANIFEST_NAME):
            man.save(out)
    bar = Progress(spec.frames, initial=man.frames_done, enabled=progress)

    def done(rec: ShardRecord) -> None:
        man.shards[rec.name] = rec
        with translate_enospc(out / MANIFEST_NAME):
            man.save(out)

    try:
        if not todo:
            pass
        elif engine == "ray":
            _run_ray(spec, out, todo, command, workers, address, done, bar)
        elif workers == 1 or len(todo) == 1:
            for index in todo:
                done(write_shard(spec, out, index, command, on_frame=bar.update))
        else:
            _run_pool(spec, out, todo, command, workers, done, bar)
    finally:
        bar.close()
    return man


def _run_pool(spec: GenerateSpec, out: Path, todo: list[int], command: str, workers: int,
              done: Callable[[ShardRecord], None], bar: Progress) -> None:
    ctx = mp.get_context("spawn")
    q = ctx.Queue()
    with ProcessPoolExecutor(max_workers=min(workers, len(todo)), mp_context=ctx,
                             initializer=_worker_init, initargs=(q,)) as pool:
        pending = {pool.submit(_pool_task, spec, str(out), i, command) for i in todo}
        try:
            while pending:
                finished, pending = wait(pending, timeout=0.25, return_when=FIRST_COMPLETED)
                _drain(q, bar)
                for fut in finished:
                    done(fut.result())
        except BaseException:
            for fut in pending:
                fut.cancel()
            raise
        _drain(q, bar)


def _drain(q: Any, bar: Progress) -> None:
    while True:
        try:
            item = q.get_nowait()
        except queue.Empty:
            return
        if isinstance(item, tuple):  # (job id, warning) from a worker
            warn_once(*item)
        else:
            bar.update(item)


def _ray_task(spec: GenerateSpec, out_dir: str, index: int, command: str) -> ShardRecord:
    _worker_init(None)
    if spec.source == "procedural" or spec.source.startswith("scene:"):
        _limit_renderer_threads()
    return write_shard(spec, out_dir, index, command)


def _run_ray(spec: GenerateSpec, out: Path, todo: list[int], command: str, workers: int,
             address: str | None, done: Callable[[ShardRecord], None], bar: Progress) -> None:
    import ray

    started = False
    if not ray.is_initialized():
        if address:
            ray.init(address=address, include_dashboard=False, log_to_driver=True)
        else:
            ray.init(num_cpus=workers, include_dashboard=False, log_to_driver=True)
        started = True
    try:
        task = ray.remote(num_cpus=1, max_retries=2)(_ray_task)
        refs = {task.remote(spec, str(out.resolve()), i, command): i for i in todo}
        pending = list(refs)
        while pending:
            ready, pending = ray.wait(pending, num_returns=1, timeout=1.0)
            for ref in ready:
                rec = ray.get(ref)
                done(rec)
                bar.update(rec.frames)
    finally:
        if started:
            ray.shutdown()


def summary(man: Manifest) -> str:
    """One line for the end of a run."""
    size = sum(r.bytes for r in man.shards.values())
    return json.dumps({"frames": man.frames_done, "shards": len(man.shards), "bytes": size, "complete": man.complete})
