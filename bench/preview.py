"""Seconds per `dtofsim preview` of a shard frame: the current path against older ones, same run.

Baselines (`--old-rev`, repeatable; each revision's `dtofsim/preview.py` is taken from git and
loaded beside the current one):
  * 539bf94, before issue 24: the frame read through `ShardDataset` (torch imported), the figure
    laid out by matplotlib's constrained layout (drawn twice);
  * e0b2cf5, issue 24's first pass: that frame alone read through the manifest, matplotlib with a
    hand-placed layout (drawn once).
The current path draws the same panel with numpy + OpenCV (`dtofsim.draw`), no matplotlib.
None of them re-simulates: all draw what the shard stores.

Figures, rounds interleaved (each variant once per round), medians printed with the load, each
as wall time and as CPU time (user + system; on a shared machine the CPU time is what an idle
core would take, the wall time what this run waited):
  * warm: the call alone in one process (imports done), `preview_index(DIR, i, out)`;
  * cold: a fresh `python` process per preview, imports included (what a user waits for); the
    539bf94 process also imports the simulator, as `import dtofsim` did then;
  * cli: a fresh process running the `dtofsim preview DIR --index I --out F.png` command itself
    (the console script's code: click and the command table included), current code only.
Usage: python bench/preview.py [--dir SHARDS] [--rounds 5] [--sensor l515-30x40] [--old-rev REV ...]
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
    path = tmp / f"preview_{rev}.py"
    path.write_text(src)
    return path


def _load_old(path: Path, rev: str):
    """The old module as `dtofsim._preview_REV` (its relative imports resolve inside dtofsim)."""
    spec = importlib.util.spec_from_file_location(f"dtofsim._preview_{rev}", path)
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod
    spec.loader.exec_module(mod)
    return mod


_COLD_NEW = "from dtofsim.preview import preview_index; preview_index({d!r}, {i}, {o!r})"
_COLD_OLD = ("import importlib.util, sys{pre}; "
             "s = importlib.util.spec_from_file_location('dtofsim._preview_old', {f!r}); "
             "m = importlib.util.module_from_spec(s); sys.modules[s.name] = m; s.loader.exec_module(m); "
             "m.preview_index({d!r}, {i}, {o!r})")
_CLI = "import sys; from dtofsim.cli.main import main; sys.exit(main())"  # what the `dtofsim` script runs


def _child(argv: list[str]) -> tuple[float, float]:
    """(wall, CPU) seconds of one child process."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t = time.perf_counter()
    subprocess.run(argv, check=True, cwd=REPO, stdout=subprocess.DEVNULL)
    wall = time.perf_counter() - t
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    return wall, after.ru_utime + after.ru_stime - before.ru_utime - before.ru_stime


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--dir", default=None, help="a shard folder (default: synthetic frames written first)")
    ap.add_argument("--rounds", type=int, default=5, help="interleaved rounds of each figure")
    ap.add_argument("--sensor", default="l515-30x40", help="profile of the synthetic frames (without --dir)")
    ap.add_argument("--old-rev", action="append", default=None,
                    help="git revision of an old dtofsim/preview.py (repeatable; default 539bf94 and e0b2cf5)")
    args = ap.parse_args()
    revs = args.old_rev or ["539bf94", "e0b2cf5"]

    with tempfile.TemporaryDirectory() as tmp_name:
        tmp = Path(tmp_name)
        shards = args.dir
        if shards is None:
            shards = str(tmp / "shards")
            subprocess.run([sys.executable, "-m", "cli.main", "generate", "--sensor", args.sensor, "--source",
                            "synthetic", "--frames", "4", "--seed", "0", "--resolution", "320x240", "--out", shards,
                            "--quiet"], check=True, cwd=REPO)
        files = {rev: _old_module_file(rev, tmp) for rev in revs}
        from dtofsim.preview import preview_index

        fns = {**{rev: _load_old(f, rev).preview_index for rev, f in files.items()}, "new": preview_index}
        names = list(fns)
        wall: dict[str, dict[str, list[float]]] = {k: {n: [] for n in [*names, "new cli"]} for k in ("warm", "cold")}
        cpu: dict[str, dict[str, list[float]]] = {k: {n: [] for n in [*names, "new cli"]} for k in ("warm", "cold")}
        for fn in fns.values():  # warm-up: imports, fonts
            fn(shards, 0, tmp / "warm.png")
        for r in range(args.rounds):
            i = r % 4
            for name, fn in fns.items():
                t, c = time.perf_counter(), time.process_time()
                fn(shards, i, tmp / f"{name}.png")
                wall["warm"][name].append(time.perf_counter() - t)
                cpu["warm"][name].append(time.process_time() - c)
            for name in [*names, "new cli"]:
                out = str(tmp / f"cold-{name.replace(' ', '-')}.png")
                if name == "new cli":
                    argv = [sys.executable, "-c", _CLI, "preview", shards, "--index", str(i), "--out", out]
                elif name == "new":
                    argv = [sys.executable, "-c", _COLD_NEW.format(d=shards, i=i, o=out)]
                else:
                    pre = ", dtofsim.sim.simulate" if name == "539bf94" else ""
                    argv = [sys.executable, "-c", _COLD_OLD.format(pre=pre, f=str(files[name]), d=shards, i=i, o=out)]
                w, c = _child(argv)
                wall["cold"][name].append(w)
                cpu["cold"][name].append(c)
        load = os.getloadavg()
        print(f"preview of a shard frame ({shards}), {args.rounds} interleaved rounds, median s; "
              f"load average {load[0]:.2f} {load[1]:.2f} {load[2]:.2f} on {os.cpu_count()} CPUs")
        for kind, label in (("warm", "warm (call only)"), ("cold", "cold (fresh process)")):
            for what, times in (("wall", wall[kind]), ("CPU", cpu[kind])):
                new = float(np.median(times["new"]))
                olds = "   ".join(f"{rev} {float(np.median(times[rev])):6.2f} s (new/old {new / float(np.median(times[rev])):4.2f})"
                                   for rev in revs)
                print(f"  {label + ', ' + what:<26s} new {new:6.2f} s   {olds}")
        for what, times in (("wall", wall["cold"]), ("CPU", cpu["cold"])):
            print(f"  {'dtofsim preview (CLI), ' + what:<26s} {float(np.median(times['new cli'])):6.2f} s   "
                  f"(min {min(times['new cli']):.2f}, max {max(times['new cli']):.2f})")


if __name__ == "__main__":
    main()
