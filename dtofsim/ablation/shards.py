"""Shard folders of an ablation: the per-variant training sets and the one test set.

Folders are named by the generation job's hash (`dtofsim.shards.manifest.job_id`, which covers the
sensor profile's sha256, the source, frame counts, simulation and dtofsim version), so any
ablation with the same settings reuses them. A test set can also be a dataset's recorded
real-sensor zones (e.g. ZJU-L5, the DEPTHOR++ ablation's test set), written without simulation.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from ..generate.job import GenerateSpec, run_generate
from ..shards.manifest import MANIFEST_NAME, Manifest, job_id, shard_name
from ..sources import source_kind
from .config import AblationConfig, ConfigError, Variant

__all__ = ["AblationError", "check_no_overlap", "ensure_shards", "recorded_job", "shard_root", "spec_id", "test_spec", "train_spec",
           "write_recorded"]


class AblationError(ValueError):
    """The output folder cannot be used as asked (foreign ablation, changed config, overlap)."""


def train_spec(cfg: AblationConfig, variant: Variant) -> GenerateSpec:
    """The training (+ validation) shards of a variant: `frames + val_frames` frames; the last
    `val_frames` are the validation split, simulated exactly like the training part."""
    online = cfg.train_simulate == "online"  # GT only: the stored zones (ideal) are never read
    return GenerateSpec(
        sensor=cfg.sensor, source=cfg.train_source, frames=cfg.train_frames + cfg.val_frames, seed=cfg.train_seed,
        shard_size=cfg.train_shard_size, resolution=cfg.train_resolution,
        preset="ideal" if online else variant.preset, components=None if online else variant.components,
        datasets_file=cfg.datasets_file, keep_histogram=False, spp=cfg.train_spp,
    )


def test_spec(cfg: AblationConfig) -> GenerateSpec | None:
    """The simulated test set (None for recorded real-sensor measurements)."""
    t = cfg.test
    if t.recorded:
        return None
    frames = t.frames if t.frames is not None else _dataset_length(t.source, cfg.datasets_file)
    return GenerateSpec(
        sensor=t.sensor, source=t.source, frames=frames, seed=t.seed, shard_size=t.shard_size,
        resolution=t.resolution, preset=t.preset, components=t.components, datasets_file=cfg.datasets_file,
        keep_histogram=False, spp=t.spp, physics=t.physics, transient_spp=t.transient_spp,
    )


def _dataset_length(name: str, datasets_file: str | None) -> int:
    from .. import datasets

    return len(datasets.open(name, datasets_file))


def spec_id(spec: GenerateSpec) -> str:
    from ..profile import load_profile

    return job_id(spec.job(load_profile(spec.sensor)))


def recorded_job(cfg: AblationConfig) -> dict[str, Any]:
    from .. import __version__
    from ..profile import load_profile

    t = cfg.test
    prof = load_profile(t.sensor)
    n = t.frames if t.frames is not None else _dataset_length(t.source, cfg.datasets_file)
    return {"kind": "recorded", "dataset": t.source, "frames": n, "resolution": list(t.resolution or ()) or None,
            "sensor": t.sensor, "profile_sha256": prof.sha256, "shard_size": t.shard_size,
            "datasets_file": cfg.datasets_file, "dtofsim_version": __version__}


def shard_root(cfg: AblationConfig, out: Path) -> Path:
    return Path(cfg.shard_cache).expanduser() if cfg.shard_cache else out / "shards"


def _complete(directory: Path, expected_id: str) -> bool:
    if not (directory / MANIFEST_NAME).is_file():
        return False
    man = Manifest.load(directory)
    return man.job_id == expected_id and man.complete


def ensure_shards(spec: GenerateSpec, directory: Path, *, workers: int, engine: str, progress: bool,
                  log: Any) -> Manifest:
    """Generate `spec` into `directory`, or reuse it when a complete job with the same hash is there."""
    if _complete(directory, spec_id(spec)):
        log(f"reuse {directory} ({spec.preset} {spec.components or ''}, {spec.frames} frames)")
        return Manifest.load(directory)
    log(f"generate {directory.name}: {spec.source} {spec.frames} frames, preset {spec.preset}"
        + (f", components {','.join(spec.components) or 'none'}" if spec.components is not None else ""))
    command = f"dtofsim ablate (generation spec {spec})"
    return run_generate(spec, directory, workers=workers, engine=engine, resume=True, command=command,
                        progress=progress)


def write_recorded(cfg: AblationConfig, directory: Path, log: Any) -> Manifest:
    """Test shards from a dataset's *recorded* real-sensor zones (e.g. ZJU-L5): nothing simulated.

    The shards carry preset "recorded"; `ShardDataset` reads them like any other (re-simulating
    them is refused by the simulator, since "recorded" is not a preset)."""
    from .. import __version__, datasets
    from ..profile import load_profile
    from ..shards.writer import ShardWriter, frame_record
    from ..sources import resize_frame

    job = recorded_job(cfg)
    jid = job_id(job)
    if _complete(directory, jid):
        log(f"reuse {directory} (recorded {cfg.test.source})")
        return Manifest.load(directory)
    t = cfg.test
    seq = datasets.open(t.source, cfg.datasets_file)
    if not getattr(seq, "has_measurements", False):
        raise ConfigError(f"{cfg.path}: test.measurements = 'recorded' but dataset {t.source!r} has no recorded "
                          "dToF measurements; use measurements = 'simulate'")
    prof = load_profile(t.sensor)
    directory.mkdir(parents=True, exist_ok=True)
    man = Manifest.load(directory) if (directory / MANIFEST_NAME).is_file() else None
    if man is None or man.job_id != jid:
        man = Manifest(job=job, frames_total=job["frames"], shard_size=t.shard_size)
    log(f"write {directory.name}: recorded zones of {t.source}, {job['frames']} frames")
    for index in range(man.num_shards):
        if shard_name(index) in man.shards and (directory / shard_name(index)).is_file():
            continue
        first, end = man.shard_range(index)
        attrs = {
            "dtofsim_version": __version__, "job_id": jid, "sensor": prof.name, "profile_toml": prof.toml_text,
            "profile_sha256": prof.sha256, "preset": "recorded", "components": "none",
            "sim_config": f"recorded real-sensor zones of dataset {t.source}", "source_spec": t.source,
            "root_seed": 0, "shard_index": index, "first_frame": first, "num_frames": end - first,
            "frames_total": job["frames"], "max_range_m": float(prof.range.max_m), "command": "dtofsim ablate",
        }
        with ShardWriter(directory / shard_name(index), end - first, attrs) as writer:
            for i in range(first, end):
                frame, meas = seq.pair(i)
                if t.resolution is not None and (frame.width, frame.height) != tuple(t.resolution):
                    frame, meas = _resize_pair(frame, meas, t.resolution, resize_frame)
                writer.add(frame_record(frame, meas, frame_index=i))
            man.shards[shard_name(index)] = writer.close()
        man.save(directory)
    return man


def _resize_pair(frame: Any, meas: Any, resolution: tuple[int, int], resize_frame: Any) -> tuple[Any, Any]:
    """Resize a frame and move its measurement's pixel coordinates with it."""
    import dataclasses

    import numpy as np

    sx, sy = resolution[0] / frame.width, resolution[1] / frame.height
    uv = np.asarray(meas.uv, np.float32).copy()
    uv[..., 0] = (uv[..., 0] + 0.5) * sx - 0.5
    uv[..., 1] = (uv[..., 1] + 0.5) * sy - 0.5
    new = resize_frame(frame, resolution)
    return new, dataclasses.replace(meas, uv=uv, image_shape=new.shape)


def check_no_overlap(train_dir: Path, test_dir: Path, train_source: str, test_source: str) -> None:
    """Refuse train/test sets that share ground-truth frames (seeded sources: the frame seeds;
    datasets: the per-frame source names)."""
    import h5py
    import numpy as np

    def keys(directory: Path, seeded: bool) -> set:
        out: set = set()
        for path in sorted(directory.glob("shard-*.h5")):
            with h5py.File(path, "r") as f:
                if seeded:
                    out.update(int(v) for v in np.asarray(f["frame_seed"][()]).ravel())
                else:
                    out.update(v.decode() if isinstance(v, bytes) else str(v) for v in np.asarray(f["source"][()]).ravel())
        return out

    seeded = source_kind(train_source)[1].seeded and source_kind(test_source)[1].seeded
    if not seeded and (train_source != test_source or source_kind(train_source)[1].takes_path):
        return  # different datasets (or scene files: warned about in the report)
    common = keys(train_dir, seeded) & keys(test_dir, seeded)
    if common:
        what = "frame seeds" if seeded else "frames"
        raise AblationError(f"train shards {train_dir} and test shards {test_dir} share {len(common)} {what} "
                            f"(e.g. {sorted(common)[:3]}): the test set must be held out; change test.seed or the split")
