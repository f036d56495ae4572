"""One shard of a generation job, written in whatever process runs it: its attributes, its frames
(source → a baseline's frame preparation → simulate), the per-process context and the worker setup.

Frame i comes from the source with the source's seed stream of (root seed, i) and is simulated
with `simulate(seed=root, sample_id=i)` (`dtofsim.seeds`), so a shard's arrays depend only on
(root seed, shard index, inputs, options), never on the process that writes it.
"""

from __future__ import annotations

import os
import socket
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

from ..executor import in_worker, notify, progress
from ..seeds import transient_seed
from ..shards.integrity import verify_file
from ..shards.manifest import ShardRecord, job_id, shard_name
from ..shards.reader import format_components
from ..shards.store import LocalStore, RemoteStore, open_store, staging_dir
from ..shards.writer import ShardWriter, frame_record
from ..sources import open_source
from .plausibility import implausible, warn_once, warned, warned_set
from .spec import GenerateSpec

__all__ = ["shard_attrs", "shard_task", "worker_setup", "write_shard"]


def _sim_description(profile: Any, spec: GenerateSpec) -> str:
    try:
        from ..sim.simulate import describe

        return describe(profile, spec.preset, spec.components)
    except ImportError:
        return f"profile={profile.name}; preset={spec.preset}; components={spec.components}"


_CONTEXT: dict[GenerateSpec, tuple[Any, Any]] = {}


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
    """Render, simulate and write shard `index` into `out_dir` (a folder, or an object store's
    URL: dtofsim.shards.store); returns its manifest record."""
    store = open_store(out_dir)
    if isinstance(store, LocalStore):
        return _write(spec, store.path(shard_name(index)), index, command, on_frame)
    assert isinstance(store, RemoteStore)
    # an object store: write into a staging folder on this worker, check the file, upload it whole
    with tempfile.TemporaryDirectory(prefix="dtofsim-stage-", dir=staging_dir()) as tmp:
        rec = _write(spec, Path(tmp) / shard_name(index), index, command, on_frame)
        problem = verify_file(Path(tmp) / rec.name, rec)
        if problem is not None:
            raise RuntimeError(f"{store.where(rec.name)}: the shard written on {socket.gethostname()} failed its "
                               f"check before upload ({problem}); nothing was uploaded")
        store.upload(Path(tmp) / rec.name, rec.name, rec.sha256)
    return rec


def _write(spec: GenerateSpec, path: Path, index: int, command: str,
           on_frame: Callable[[int], None] | None) -> ShardRecord:
    from ..sim.baselines.prep import prepare_frame
    from ..sim.simulate import simulate

    profile, source = _context(spec)
    first, end = spec.shard_range(index)
    attrs = shard_attrs(spec, profile, index, command)
    with ShardWriter(path, end - first, attrs, spec.compression) as writer:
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


def _physics_inputs(spec: GenerateSpec, profile: Any, frame: Any, index: int) -> dict[str, Any]:
    """simulate()'s physics arguments: none for "gt"; for "transient", the frame's scene rendered
    into per-zone transients (`renderers.zone_transients`), which simulate never renders itself."""
    if spec.physics == "gt":
        return {}
    from .. import renderers

    seed = transient_seed(spec.seed, index)
    tr = renderers.zone_transients(frame.scene, profile, spp=spec.transient_spp, seed=seed, width=frame.width,
                                   height=frame.height, intrinsics=frame.intrinsics)
    return {"physics": "transient", "transients": tr}


def worker_setup(renders: bool) -> None:
    """Per worker process: one thread for the numeric libraries and, for a rendering source, the
    renderer (2 cores here would otherwise be oversubscribed, docs/INSTALL.md §2)."""
    for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "BLOSC_NTHREADS"):
        os.environ[var] = "1"
    os.environ["DTOFSIM_WORKER"] = "1"
    if renders:
        _limit_renderer_threads()


def _limit_renderer_threads() -> None:
    try:  # (importing dtofsim.renderers.variant needs the package too: no second route)
        from ..renderers import set_thread_count
    except ImportError:
        return
    set_thread_count(1)


def _warn(key: str, message: str) -> None:
    """A pool worker passes its warning to the main process, which says it once per job; the main
    process, and a Ray worker (no channel back), say it themselves."""
    if in_worker() and not warned(key) and notify((key, message)):
        warned_set(key)
        return
    warn_once(key, message)


def shard_task(task: tuple[GenerateSpec, str, int, str]) -> ShardRecord:
    """`write_shard(spec, out_dir, index, command)` as one task of `dtofsim.executor.run_tasks`:
    its frames advance the job's progress bar."""
    spec, out_dir, index, command = task
    return write_shard(spec, out_dir, index, command, on_frame=progress)
