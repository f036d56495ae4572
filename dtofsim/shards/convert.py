"""Rewrite a shard directory with another HDF5 filter (`dtofsim shards convert`).

The default Blosc filter needs hdf5plugin; HDFView, MATLAB, h5dump and plain h5py read gzip
(and lzf from h5py) without it. Every listed shard is copied dataset by dataset (same shapes,
dtypes, chunking, attribute order) into a new directory with the new filter; the job record is the
source's with `compression` replaced, so the new directory has its own job id, its shards carry
it, and `dtofsim shards verify` checks it like any generated directory. Arrays are bit-identical;
each file is built in memory and published as the shard writer does (free-space check, temp name,
fsync, rename), and the manifest is written after every shard.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from .manifest import MANIFEST_NAME, Manifest, ShardRecord, job_id
from .reader import attrs_dict, content_checksum, open_shard
from .schema import compression_kwargs
from .writer import LIBVER, SMALL_FRAME_BYTES, attrs_digest, publish_image, unique_temp

__all__ = ["convert_shards"]


def _compressed(ds: h5py.Dataset) -> bool:
    """Whether the writer compresses this dataset: a filter other than the checksum and shuffle
    is set, or frames are chunked one per chunk and are image-sized (≥ SMALL_FRAME_BYTES)."""
    if set(ds._filters) - {"fletcher32", "shuffle"}:  # h5py names the filter pipeline here only
        return True
    one_per_chunk = ds.chunks is not None and ds.chunks[0] == 1 and tuple(ds.chunks[1:]) == tuple(ds.shape[1:])
    return one_per_chunk and int(np.prod(ds.shape[1:])) * ds.dtype.itemsize >= SMALL_FRAME_BYTES


def _copy_shard(src: Path, dst: Path, compression: str, new_job_id: str, command: str) -> ShardRecord:
    """Build the copy in memory (HDF5's core driver, as the shard writer does), then publish it:
    free-space check, temp file, fsync, rename (`writer.publish_image`)."""
    filters = compression_kwargs(compression)
    with open_shard(src) as f, h5py.File(str(unique_temp(dst)), "w", driver="core", backing_store=False,
                                         libver=LIBVER, track_order=True) as g:
        checked = "attrs_sha256" in f.attrs
        for key, value in f.attrs.items():
            if key in ("content_sha256", "attrs_sha256"):
                continue
            g.attrs[key] = {"compression": compression, "job_id": new_job_id, "command": command}.get(key, value)
        for name, ds in f.items():
            if not isinstance(ds, h5py.Dataset):
                continue
            kwargs: dict[str, Any] = {}
            if ds.chunks is not None and _compressed(ds):
                kwargs = {"chunks": ds.chunks, **filters}
            elif ds.chunks is not None:  # small per-frame data stays uncompressed, as the writer stores it
                kwargs = {"chunks": ds.chunks, "fletcher32": ds.fletcher32}
            out = g.create_dataset(name, shape=ds.shape, dtype=ds.dtype, track_times=False, **kwargs)
            if ds.chunks is None:
                out[...] = ds[...]
            else:
                for i in range(ds.shape[0]):
                    out[i] = ds[i]
        content = content_checksum(g)
        g.attrs["content_sha256"] = content
        if checked:  # schema ≥ 1.1: the attributes carry their own checksum
            g.attrs["attrs_sha256"] = attrs_digest(attrs_dict(g))
        attrs = attrs_dict(g)
        g.flush()
        image = g.id.get_file_image()
    digest = publish_image(image, dst)
    return ShardRecord(name=dst.name, index=int(attrs["shard_index"]), first_frame=int(attrs["first_frame"]),
                       frames=int(attrs["num_frames"]), bytes=len(image), sha256=digest, content_sha256=content)


def convert_shards(src_dir: str | Path, out_dir: str | Path, compression: str, *, command: str = "",
                   on_shard: Callable[[ShardRecord], None] | None = None) -> Manifest:
    """Copy every finished shard of `src_dir` into `out_dir` with `compression`; returns the new manifest."""
    from .integrity import verify

    src, out = Path(src_dir), Path(out_dir)
    compression_kwargs(compression)  # an unknown name fails before anything is written
    man = Manifest.load(src)
    if out.exists() and out.resolve() == src.resolve():
        raise ValueError(f"out_dir {out}: is the source directory; convert into a new folder")
    if (out / MANIFEST_NAME).exists() or any(out.glob("shard-*.h5")):
        raise ValueError(f"{out}: already holds shards or a {MANIFEST_NAME}; choose an empty `out_dir`")
    report = verify(src, deep=False)
    broken = [p for p in report.problems if p.kind != "unfinished"]
    if broken:
        raise ValueError(f"{src}: not converted, `dtofsim shards verify` finds {len(broken)} problem(s): "
                         + "; ".join(str(p) for p in broken[:3]))
    job = {**man.job, "compression": compression}
    resolved = None if man.resolved_job is None else {**man.resolved_job, "compression": compression}
    new = Manifest(job=job, frames_total=man.frames_total, shard_size=man.shard_size,
                   commands=[*man.commands, command] if command else list(man.commands), resolved_job=resolved)
    out.mkdir(parents=True, exist_ok=True)
    new.save(out)
    for name in sorted(man.shards):
        rec = _copy_shard(src / name, out / name, compression, job_id(job), command)
        new.shards[name] = rec
        new.save(out)
        if on_shard is not None:
            on_shard(rec)
    return new
