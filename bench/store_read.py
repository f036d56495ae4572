"""Read cost of `ShardDataset` on an object store against the same shards in a local folder.

An S3-compatible server (moto, in a thread of this process, on 127.0.0.1) holds the shards of one
job; the same job is written to a local folder. Each round reads every frame once in a seeded
random order (`ds[i]`, what a DataLoader worker does) from

- `local`:     the folder;
- `streamed`:  `ShardDataset(url)`: ranged GETs through fsspec file objects (read-ahead block of
               `--block-mib`), a new dataset each round (cold handles);
- `cached`:    `ShardDataset(url, cache_dir=…)`, the cache emptied before the round: each shard is
               downloaded once, its SHA-256 checked, then read locally;
- `warm`:      the same cache kept from an earlier round (later epochs).

Rounds are interleaved; the figures are medians over rounds, as ratios to `local` in the same run,
with the number of GET requests per frame (the loopback server has no network latency: on a real
store each request also costs its round trip, so multiply by yours).

    python bench/store_read.py [--frames 32] [--shard-size 8] [--resolution 320x240] [--rounds 3]
"""

from __future__ import annotations

import os

for _v in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS", "BLOSC_NTHREADS"):
    os.environ[_v] = "1"

import argparse
import logging
import shutil
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np


class _Requests(logging.Handler):
    """Counts the server's GET lines (werkzeug logs one per request)."""

    def __init__(self) -> None:
        super().__init__()
        self.gets = 0

    def emit(self, record: logging.LogRecord) -> None:
        if "GET /" in record.getMessage():  # 206 lines come wrapped in ANSI colours
            self.gets += 1


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--frames", type=int, default=32)
    ap.add_argument("--shard-size", type=int, default=8)
    ap.add_argument("--resolution", default="320x240")
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--block-mib", type=float, default=2.0, help="read-ahead block of the streamed reads")
    args = ap.parse_args()

    try:
        import boto3
        import s3fs
        from moto.server import ThreadedMotoServer
    except ImportError as err:
        sys.exit(f"needs the test extra (moto[server], boto3, s3fs): {err}")
    import torch

    import dtofsim.shards.store as store_mod
    from dtofsim.data import ShardDataset
    from dtofsim.generate.job import GenerateSpec, run_generate

    torch.set_num_threads(1)
    counter = _Requests()
    wz = logging.getLogger("werkzeug")
    wz.setLevel(logging.INFO)
    wz.propagate = False
    wz.handlers = [counter]
    server = ThreadedMotoServer(ip_address="127.0.0.1", port=0, verbose=False)
    server.start()
    tmp = Path(tempfile.mkdtemp(prefix="dtofsim-bench-store-"))
    try:
        host, port = server.get_host_and_port()
        os.environ.update(AWS_ACCESS_KEY_ID="bench", AWS_SECRET_ACCESS_KEY="bench", AWS_DEFAULT_REGION="us-east-1",
                          AWS_ENDPOINT_URL=f"http://{host}:{port}")
        s3fs.S3FileSystem.clear_instance_cache()
        boto3.client("s3", endpoint_url=os.environ["AWS_ENDPOINT_URL"]).create_bucket(Bucket="bench")
        w, h = (int(v) for v in args.resolution.split("x"))
        spec = GenerateSpec(sensor="vl53l5cx", source="synthetic", frames=args.frames, seed=0, resolution=(w, h),
                            shard_size=args.shard_size)
        url = "s3://bench/job"
        man = run_generate(spec, tmp / "local", progress=False, command="bench")
        run_generate(spec, url, progress=False, command="bench")
        size = sum(r.bytes for r in man.shards.values())
        print(f"{args.frames} frames {w}x{h} in {man.num_shards} shards, {size / 1e6:.1f} MB; "
              f"load {os.getloadavg()[0]:.1f}")

        block = int(args.block_mib * 2**20)
        original_open = store_mod.RemoteStore.open

        def streamed_open(self, name, block_size=block):
            return original_open(self, name, block_size)

        store_mod.RemoteStore.open = streamed_open  # type: ignore[method-assign]
        order = np.random.default_rng(0).permutation(args.frames)
        cache = tmp / "cache"

        def read(ds: ShardDataset) -> tuple[float, int]:
            counter.gets = 0
            t = time.perf_counter()
            for i in order:
                ds[int(i)]
            elapsed = time.perf_counter() - t
            ds.close()
            return elapsed, counter.gets

        times: dict[str, list[float]] = {k: [] for k in ("local", "streamed", "cached", "warm")}
        gets: dict[str, list[int]] = {k: [] for k in times}
        for _ in range(args.rounds):
            for mode in times:
                if mode == "cached":
                    shutil.rmtree(cache, ignore_errors=True)
                ds = ShardDataset(tmp / "local") if mode == "local" else \
                    ShardDataset(url, cache_dir=cache if mode in ("cached", "warm") else None)
                dt, n = read(ds)
                times[mode].append(dt)
                gets[mode].append(n)
        base = statistics.median(times["local"])
        print(f"{'mode':<10} {'ms/frame':>9} {'× local':>8} {'GETs/frame':>11}")
        for mode in times:
            med = statistics.median(times[mode])
            print(f"{mode:<10} {1e3 * med / args.frames:9.2f} {med / base:8.2f} "
                  f"{statistics.median(gets[mode]) / args.frames:11.2f}")
        print(f"(streamed read-ahead block {args.block_mib:g} MiB; medians of {args.rounds} interleaved rounds)")
    finally:
        server.stop()
        shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
