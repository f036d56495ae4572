"""Benchmark `dtofsim generate`: end to end (render + simulate + write) with 1 and 2 workers,
MB/s written, ShardDataset read frames/s; then simulate and write alone from in-memory frames of
a dataset (or the synthetic source), with the write's time split into HDF5 C work (compression +
disk), hashing and Python.

    python bench/generate.py [--source procedural] [--frames 4] [--resolution 160x120] [--spp 4]
                             [--share-frames 16] [--skip-e2e]
                             [--io-source redwood-sample] [--io-frames 32] [--io-resolution 640x480]

First, `generate` against the renderer's steady-state speed for the same frames (cold kernel
cache; see `render_share`).

Figures are printed with ratios against a baseline measured in the same run (1 worker; the
uncompressed write), since absolute numbers depend on the machine's load.
"""

from __future__ import annotations

import argparse
import dataclasses
import shutil
import tempfile
import time
import warnings
from pathlib import Path

warnings.filterwarnings("ignore", category=RuntimeWarning)


def _res(text: str) -> tuple[int, int]:
    w, h = text.lower().split("x")
    return int(w), int(h)


def end_to_end(args: argparse.Namespace, tmp: Path) -> None:
    from dtofsim.data import ShardDataset
    from dtofsim.generate.job import GenerateSpec, run_generate

    spec = GenerateSpec(sensor=args.sensor, source=args.source, frames=args.frames, seed=0, shard_size=max(1, args.frames // 2),
                        resolution=args.resolution, spp=args.spp if args.source == "procedural" else None)
    rates = {}
    for workers in (1, 2):
        out = tmp / f"e2e-w{workers}"
        t0 = time.perf_counter()
        man = run_generate(spec, out, workers=workers, progress=False, command="bench")
        dt = time.perf_counter() - t0
        size = sum(r.bytes for r in man.shards.values())
        rates[workers] = args.frames / dt
        print(f"end to end, {args.source} {args.resolution[0]}x{args.resolution[1]}, {workers} worker(s): "
              f"{rates[workers]:.2f} frames/s, {size / dt / 1e6:.2f} MB/s written ({size / 1e6:.2f} MB, {dt:.1f} s)")
    print(f"  2 workers / 1 worker: {rates[2] / rates[1]:.2f}x (process start and renderer warm-up included)")
    ds = ShardDataset(tmp / "e2e-w1")
    ds[0]
    t0 = time.perf_counter()
    reps = max(1, 64 // len(ds))
    for _ in range(reps):
        for i in range(len(ds)):
            ds[i]
    dt = time.perf_counter() - t0
    read = reps * len(ds) / dt
    print(f"ShardDataset read: {read:.1f} frames/s ({read / rates[1]:.0f}x the 1-worker generate rate)")


def render_share(args: argparse.Namespace, tmp: Path) -> None:
    """`generate` against the renderer's steady state for the same frames (issue 15 item 4).

    Runs in child processes whose HOME starts empty, so Dr.Jit's on-disk kernel cache and the
    variant-probe cache start cold as on a fresh machine; a second child then makes other rooms
    (root seed 1) with the caches the first left, as a user's next job would. The child times `generate` (1 worker, procedural source) with every
    `procedural_frame` call timed inside it, then renders the same frames again in the same,
    now warm, process: that second pass is the renderer's steady state. The rest of `generate`
    (simulate, write, checksums, manifest) and the renders' set-up and compilation are the gap.
    """
    import os
    import subprocess
    import sys

    home = tmp / "cold-home"
    home.mkdir()
    env = {k: v for k, v in os.environ.items() if not k.startswith(("DTOFSIM_LLVM", "DTOFSIM_CUDA", "XDG_CACHE"))}
    env.update(HOME=str(home), OMP_NUM_THREADS="1")
    for seed, when in ((0, "a fresh machine: empty kernel and probe caches"),
                       (1, "the next job, other rooms: caches as the first job left them")):
        print(f"[{when}]", flush=True)
        cmd = [sys.executable, __file__, "--share-child", "--sensor", args.sensor, "--share-frames",
               str(args.share_frames), "--share-seed", str(seed), "--spp", str(args.spp),
               "--resolution", f"{args.resolution[0]}x{args.resolution[1]}"]
        subprocess.run(cmd, check=True, env=env, cwd=tmp)


def _share_child(args: argparse.Namespace) -> None:
    import tempfile

    import dtofsim.renderers as renderers
    from dtofsim.generate.job import GenerateSpec, run_generate
    from dtofsim.seeds import source_seed

    n, (w, h) = args.share_frames, args.resolution
    real, spent = renderers.procedural_frame, []

    def timed(**kw):  # the generate source calls dtofsim.renderers.procedural_frame
        t0 = time.perf_counter()
        try:
            return real(**kw)
        finally:
            spent.append(time.perf_counter() - t0)

    t0 = time.perf_counter()
    renderers.use_variant()  # the variant probe (a child process), once per process
    t_probe = time.perf_counter() - t0
    import drjit as dr

    dr.set_flag(dr.JitFlag.KernelHistory, True)
    renderers.procedural_frame = timed
    spec = GenerateSpec(sensor=args.sensor, source="procedural", frames=n, seed=args.share_seed, shard_size=n,
                        resolution=(w, h), spp=args.spp)
    with tempfile.TemporaryDirectory() as out:
        t0 = time.perf_counter()
        run_generate(spec, Path(out) / "shards", workers=1, progress=False, command="bench")
        t_gen = time.perf_counter() - t0
    renderers.procedural_frame = real
    t_gen += t_probe
    t_render = sum(spent)
    jit = [k for k in dr.kernel_history() if k["type"] == dr.KernelType.JIT]
    compiled = [k for k in jit if not k["cache_hit"]]
    t_compile = sum(k["codegen_time"] + k["backend_time"] for k in compiled) / 1e3
    dr.set_flag(dr.JitFlag.KernelHistory, False)
    t0 = time.perf_counter()
    for i in range(n):
        real(seed=source_seed(args.share_seed, i), width=w, height=h, spp=args.spp)
    t_steady = time.perf_counter() - t0
    print(f"generate vs steady-state rendering (procedural {w}x{h}, {args.spp} spp, {n} frames, {args.sensor}, "
          f"1 worker, root seed {args.share_seed}): generate {n / t_gen:.2f} frames/s, renderer steady state "
          f"{n / t_steady:.2f} frames/s: end to end = {t_steady / t_gen:.0%} of the renderer (goal >= 80%)")
    print(f"  generate's {t_gen:.2f} s: rendering {t_render:.2f} s (steady state {t_steady:.2f} s, so set-up "
          f"and kernel compilation {max(0.0, t_render - t_steady):.2f} s), everything else (process set-up, "
          f"profile, simulate, write, checksums, manifest) {t_gen - t_render - t_probe:.2f} s, variant probe "
          f"{t_probe:.2f} s")
    print(f"  kernels: {len(jit)} launched, {len(compiled)} compiled ({t_compile:.2f} s of codegen + LLVM), "
          f"the rest reused; tracing and launching the rest of the set-up")


_last_record: list = []


def best(fn, reps: int = 3) -> float:
    """Fastest of `reps` timings: the machine is shared, the minimum is the least disturbed."""
    times = []
    for _ in range(reps):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times)


def split(records: list, n: int, comp: str, t_writer: float, tmp: Path) -> None:
    """Split the writer's time against two baselines timed here: a bare h5py loop writing the
    same arrays with the same filter and chunks (HDF5 + compression + disk), and the sha256 of
    the same bytes (the array checksum; the file checksum reads the file once more)."""
    import hashlib

    import h5py
    import numpy as np

    from dtofsim.shards.schema import compression_kwargs

    arrays = {k: np.stack([r[k] for r in records]) for k, v in records[0].items() if isinstance(v, np.ndarray)}
    path = tmp / "bare.h5"

    def bare() -> None:
        with h5py.File(path, "w") as f:
            for k, a in arrays.items():
                f.create_dataset(k, shape=a.shape, dtype=a.dtype, chunks=(1, *a.shape[1:]), **compression_kwargs(comp))
            for i in range(n):
                for k, a in arrays.items():
                    f[k][i] = a[i]

    def hashes() -> None:
        for a in arrays.values():
            hashlib.sha256(a.tobytes()).hexdigest()
        hashlib.sha256(path.read_bytes()).hexdigest()

    t_bare, t_hash = best(bare), best(hashes)
    rest = max(0.0, t_writer - t_bare - t_hash)
    print(f"  {comp} writer time: {t_bare / t_writer:.0%} bare HDF5 write + compression + disk, "
          f"{t_hash / t_writer:.0%} sha256 checksums, {rest / t_writer:.0%} the rest (Python, fsync, strings); "
          f"writer / bare h5py = {t_writer / t_bare:.2f}x")


def io_only(args: argparse.Namespace, tmp: Path) -> None:
    from dtofsim.data import ShardDataset
    from dtofsim.generate.job import GenerateSpec, shard_attrs
    from dtofsim.profile import load_profile
    from dtofsim.shards.manifest import Manifest
    from dtofsim.shards.writer import ShardWriter, frame_record
    from dtofsim.sim.simulate import simulate
    from dtofsim.sources import open_source

    try:
        src = open_source(args.io_source, root_seed=0, resolution=args.io_resolution)
        name = args.io_source
    except Exception as err:  # dataset not present here: the synthetic source, same shapes
        print(f"({args.io_source} unavailable: {err}; using synthetic)")
        src = open_source("synthetic", root_seed=0, resolution=args.io_resolution)
        name = "synthetic"
    n = args.io_frames if src.length is None else min(args.io_frames, src.length)
    frames = [src.frame(i % (src.length or n))[0] for i in range(n)]
    profile = load_profile(args.sensor)
    t0 = time.perf_counter()
    ms = [simulate(f, profile, seed=0, sample_id=i) for i, f in enumerate(frames)]
    t_sim = time.perf_counter() - t0
    records = [frame_record(f, m, frame_index=i) for i, (f, m) in enumerate(zip(frames, ms, strict=True))]
    spec = GenerateSpec(sensor=args.sensor, source=name, frames=n, seed=0, shard_size=n)
    attrs = shard_attrs(spec, profile, 0, "bench")
    raw = sum(v.nbytes for r in records for v in r.values() if hasattr(v, "nbytes"))
    print(f"simulate alone ({name} {args.io_resolution[0]}x{args.io_resolution[1]}, {args.sensor}): {n / t_sim:.1f} frames/s")

    def write(compression: str) -> tuple[float, int]:
        path = tmp / f"io-{compression}.h5"

        def once() -> None:
            with ShardWriter(path, n, attrs, compression) as w:
                for rec in records:
                    w.add(rec)
                _last_record[:] = [w.close()]

        t = best(once)
        return t, _last_record[0].bytes

    write("blosc-lz4")  # warm-up: filter registration, page cache
    base_t, base_b = write("none")
    print(f"write alone, none: {n / base_t:.1f} frames/s, {raw / base_t / 1e6:.0f} MB/s of arrays, {base_b / 1e6:.1f} MB")
    for comp in ("blosc-lz4", "lzf", "gzip"):
        t, b = write(comp)
        print(f"write alone, {comp}: {n / t:.1f} frames/s, {raw / t / 1e6:.0f} MB/s of arrays, {b / 1e6:.1f} MB "
              f"({b / base_b:.2f}x the size, {base_t / t:.2f}x the speed of none)")
        if comp == "blosc-lz4":
            split(records, n, comp, t, tmp)
    # combined: simulate + write, per frame, and read back
    t_lz4, _ = write("blosc-lz4")
    rec_lz4 = _last_record[0]
    print(f"simulate + write (blosc-lz4): {n / (t_sim + t_lz4):.1f} frames/s; write is {t_lz4 / (t_sim + t_lz4):.0%} of it")
    d = tmp / "io-dir"
    d.mkdir()
    shutil.copy(tmp / "io-blosc-lz4.h5", d / "shard-00000.h5")
    man = Manifest(job=spec.job(profile), frames_total=n, shard_size=n)
    man.shards["shard-00000.h5"] = dataclasses.replace(rec_lz4, name="shard-00000.h5")
    man.save(d)
    ds = ShardDataset(d)
    t0 = time.perf_counter()
    for i in range(len(ds)):
        ds[i]
    print(f"ShardDataset read ({args.io_resolution[0]}x{args.io_resolution[1]}): {n / (time.perf_counter() - t0):.1f} frames/s")
    read_cost(d, tmp, n)


def unchecked_copy(src: Path, dst: Path) -> None:
    """The same shard laid out as schema 1.0 wrote it: no Fletcher-32, per-frame datasets under
    4 KiB contiguous, no attrs_sha256 (the baseline of the read-cost ratio)."""
    import h5py

    from dtofsim.shards.schema import DATASETS, compression_kwargs
    from dtofsim.shards.writer import LIBVER, SMALL_FRAME_BYTES

    with h5py.File(src, "r") as f, h5py.File(dst, "w", libver=LIBVER, track_order=True) as g:
        filters = {k: v for k, v in compression_kwargs(str(f.attrs["compression"])).items() if k != "fletcher32"}
        for key, value in f.attrs.items():
            if key != "attrs_sha256":
                g.attrs[key] = value
        g.attrs["schema_version"] = "1.0"
        for name, ds in f.items():
            if name == "strings_sha256":  # schema 1.2's string checksum: the 1.0 layout has none
                continue
            if ds.dtype.kind == "O":
                g.create_dataset(name, data=ds.asstr()[()], dtype=h5py.string_dtype("utf-8"), track_times=False)
                continue
            data = ds[()]
            if "H" in DATASETS[name].dims or data[0].nbytes >= SMALL_FRAME_BYTES:
                g.create_dataset(name, data=data, chunks=(1, *data.shape[1:]), track_times=False, **filters)
            else:
                g.create_dataset(name, data=data, track_times=False)


def read_cost(checked_dir: Path, tmp: Path, n: int, reps: int = 15) -> None:
    """Issue 14: the content checks on read (Fletcher-32 on every chunk, attrs_sha256 on open,
    from schema 1.2 strings_sha256 on every string read) against the same shard without them;
    passes interleaved, best of `reps` each."""
    import h5py

    from dtofsim.data import ShardDataset
    from dtofsim.shards.manifest import Manifest, file_sha256
    from dtofsim.shards.schema import SCHEMA_VERSION

    plain = tmp / "io-dir-unchecked"
    plain.mkdir()
    unchecked_copy(checked_dir / "shard-00000.h5", plain / "shard-00000.h5")
    man = Manifest.load(checked_dir)
    rec = man.shards["shard-00000.h5"]
    path = plain / "shard-00000.h5"
    man.shards["shard-00000.h5"] = dataclasses.replace(rec, bytes=path.stat().st_size, sha256=file_sha256(path))
    man.save(plain)

    def dataset_pass(d: Path) -> None:
        ds = ShardDataset(d)
        for i in range(len(ds)):
            ds[i]
        ds.close()

    def h5py_pass(d: Path) -> None:
        with h5py.File(d / "shard-00000.h5", "r") as f:
            for i in range(n):
                for key in ("rgb", "depth", "zone_depth", "zone_uv"):
                    f[key][i]

    for label, fn in (("ShardDataset", dataset_pass), ("h5py rgb+depth+zones", h5py_pass)):
        fn(checked_dir), fn(plain)  # warm page cache and imports
        t_checked, t_plain = [], []
        for _ in range(reps):
            t_checked.append(best(lambda f=fn: f(checked_dir), 1))
            t_plain.append(best(lambda f=fn: f(plain), 1))
        a, b = min(t_checked), min(t_plain)
        print(f"read cost of the content checks, {label}: {n / a:.1f} frames/s checked (schema {SCHEMA_VERSION}) vs "
              f"{n / b:.1f} unchecked (1.0 layout): {a / b:.3f}x the time (goal <= 1.10x)")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--sensor", default="vl53l5cx")
    ap.add_argument("--source", default="procedural")
    ap.add_argument("--frames", type=int, default=4)
    ap.add_argument("--resolution", type=_res, default=(160, 120))
    ap.add_argument("--spp", type=int, default=4)
    ap.add_argument("--io-source", default="redwood-sample")
    ap.add_argument("--io-frames", type=int, default=32)
    ap.add_argument("--io-resolution", type=_res, default=(640, 480))
    ap.add_argument("--skip-e2e", action="store_true")
    ap.add_argument("--share-frames", type=int, default=16,
                    help="frames for generate vs the renderer's steady state (0 skips it)")
    ap.add_argument("--share-child", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--share-seed", type=int, default=0, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.share_child:
        _share_child(args)
        return
    with tempfile.TemporaryDirectory(prefix="dtofsim-bench-") as t:
        tmp = Path(t)
        if args.share_frames > 0:
            render_share(args, tmp)
        if not args.skip_e2e:
            end_to_end(args, tmp)
        if args.io_frames > 0:
            io_only(args, tmp)


if __name__ == "__main__":
    main()
