"""Seconds per `dtofsim preview` of a shard frame: the current path against the old one, same run.

The old path (before issue 24) read the frame through `ShardDataset` (torch imported) and laid
the figure out with matplotlib's constrained layout (the figure drawn twice); the current one reads
that frame alone from the manifest and the shard and places the panels by hand (drawn once).
Neither re-simulates: both draw what the shard stores. The old module is taken from git
(`--old-rev`, default the commit before the change) and loaded beside the current one.

Two figures, rounds interleaved (old, new, old, new, ...), medians printed with the load, each as
wall time and as CPU time (user + system; on a shared machine the CPU time is what an idle core
would take, the wall time what this run waited):
  * warm: the call alone in one process (imports done), `preview_index(DIR, i, out)`;
  * cold: a fresh `python` process per preview, imports included (what a user waits for);
    the old cold process also imports the simulator, as `import dtofsim` did then.
Usage: python bench/preview.py [--dir SHARDS] [--rounds 5] [--sensor l515-30x40] [--old-rev 539bf94]
Without --dir it writes 4 synthetic frames of --sensor to a temporary folder first.
"""

from __future__ import annotations

import argparse
import importlib.util
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]


def _old_module_file(rev: str, tmp: Path) -> Path:
    src = subprocess.run(["git", "-C", str(REPO), "show", f"{rev}:dtofsim/preview.py"], check=True,
                         capture_output=True, text=True).stdout
    path = tmp / "preview_old.py"
    path.write_text(src)
    return path


def _load_old(path: Path):
    """The old module as `dtofsim._preview_old` (its relative imports resolve inside dtofsim)."""
    spec = importlib.util.spec_from_file_location("dtofsim._preview_old", path)
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod
    spec.loader.exec_module(mod)
    return mod


_COLD_NEW = "from dtofsim.preview import preview_index; preview_index({d!r}, {i}, {o!r})"
_COLD_OLD = ("import importlib.util, sys, dtofsim.sim.simulate; "
             "s = importlib.util.spec_from_file_location('dtofsim._preview_old', {f!r}); "
             "m = importlib.util.module_from_spec(s); sys.modules[s.name] = m; s.loader.exec_module(m); "
             "m.preview_index({d!r}, {i}, {o!r})")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--dir", default=None, help="a shard folder (default: synthetic frames written first)")
    ap.add_argument("--rounds", type=int, default=5, help="interleaved rounds of each figure")
    ap.add_argument("--sensor", default="l515-30x40", help="profile of the synthetic frames (without --dir)")
    ap.add_argument("--old-rev", default="539bf94", help="git revision of the old dtofsim/preview.py")
    args = ap.parse_args()

    with tempfile.TemporaryDirectory() as tmp_name:
        tmp = Path(tmp_name)
        shards = args.dir
        if shards is None:
            shards = str(tmp / "shards")
            subprocess.run([sys.executable, "-m", "cli.main", "generate", "--sensor", args.sensor, "--source",
                            "synthetic", "--frames", "4", "--seed", "0", "--resolution", "320x240", "--out", shards,
                            "--quiet"], check=True, cwd=REPO)
        old_file = _old_module_file(args.old_rev, tmp)
        old = _load_old(old_file)
        from dtofsim.preview import preview_index

        warm: dict[str, list[float]] = {"old": [], "new": []}
        cold: dict[str, list[float]] = {"old": [], "new": []}
        warm_cpu: dict[str, list[float]] = {"old": [], "new": []}
        cold_cpu: dict[str, list[float]] = {"old": [], "new": []}
        fns = {"old": old.preview_index, "new": preview_index}
        for fn in fns.values():  # warm-up: imports, fonts
            fn(shards, 0, tmp / "warm.png")
        for r in range(args.rounds):
            for name in ("old", "new"):
                t, c = time.perf_counter(), time.process_time()
                fns[name](shards, r % 4, tmp / f"{name}.png")
                warm[name].append(time.perf_counter() - t)
                warm_cpu[name].append(time.process_time() - c)
            for name, code in (("old", _COLD_OLD), ("new", _COLD_NEW)):
                line = code.format(f=str(old_file), d=shards, i=r % 4, o=str(tmp / f"cold-{name}.png"))
                before = resource.getrusage(resource.RUSAGE_CHILDREN)
                t = time.perf_counter()
                subprocess.run([sys.executable, "-c", line], check=True, cwd=REPO)
                cold[name].append(time.perf_counter() - t)
                after = resource.getrusage(resource.RUSAGE_CHILDREN)
                cold_cpu[name].append(after.ru_utime + after.ru_stime - before.ru_utime - before.ru_stime)
        load = os.getloadavg()
        print(f"preview of a shard frame ({shards}), {args.rounds} interleaved rounds, median s; "
              f"load average {load[0]:.2f} {load[1]:.2f} {load[2]:.2f} on {os.cpu_count()} CPUs")
        for label, times in (("warm (call only), wall", warm), ("warm (call only), CPU", warm_cpu),
                             ("cold (fresh process), wall", cold), ("cold (fresh process), CPU", cold_cpu)):
            o, n = float(np.median(times["old"])), float(np.median(times["new"]))
            print(f"  {label:<28s} old {o:6.2f} s   new {n:6.2f} s   new/old {n / o:5.2f}")


if __name__ == "__main__":
    main()
