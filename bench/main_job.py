"""What the README's main job yields: valid zones per frame of 64 procedural rooms through vl53l5cx.

Runs the README's main job (`dtofsim generate --sensor vl53l5cx --source procedural --frames 64
--seed 0 --resolution 320x240 --spp 4`) and prints, per frame, the share of zones with a reported
return (median and mean over frames), with the median ground-truth depth and the median albedo of
the frames, for three set-ups measured in the same run:

- "today": the code as it was at TODAY_REF (before issue 21: procedural materials drawn from one
  broad range, the A0 fit of the VL53L5CX), extracted with `git archive` into a temporary tree and
  run in a subprocess with that tree first on the path (nothing of it is copied into the
  repository);
- "rooms now, profile of today": today's profile (its TOML at TODAY_REF) with the current rooms,
  whose diffuse materials follow real interiors (`renderers/procedural.py`, `REFLECTANCE`);
- "now": the current code and profile.

    python bench/main_job.py [--frames 64] [--no-today] [--keep DIR] [--json out.json]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

import h5py
import hdf5plugin  # noqa: F401  (Blosc filter)
import numpy as np

TODAY_REF = "b24d4ac"  # main before issue 21
REPO = Path(__file__).resolve().parent.parent
JOB = ["generate", "--source", "procedural", "--seed", "0", "--resolution", "320x240", "--spp", "4", "-q"]


def today_tree(tmp: Path) -> Path:
    """dtofsim at TODAY_REF laid out as it installs (cli, renderers and sensors inside the package)."""
    root = tmp / "today"
    root.mkdir()
    for part in ("dtofsim", "cli", "renderers", "sensors"):
        data = subprocess.run(["git", "-C", str(REPO), "archive", TODAY_REF, part], check=True, capture_output=True).stdout
        subprocess.run(["tar", "-x", "-C", str(root)], input=data, check=True)
    for part in ("cli", "renderers", "sensors"):
        (root / part).rename(root / "dtofsim" / part)
    return root


def run_job(out: Path, sensor: str, frames: int, pythonpath: Path | None = None) -> None:
    env = dict(os.environ)
    if pythonpath is not None:
        env["PYTHONPATH"] = str(pythonpath) + os.pathsep + env.get("PYTHONPATH", "")
    cmd = [sys.executable, "-m", "dtofsim.cli.main", *JOB, "--sensor", sensor, "--frames", str(frames), "--out", str(out)]
    subprocess.run(cmd, check=True, env=env, cwd=str(out.parent))


def statistics(directory: Path) -> dict:
    """Per-frame valid share, median GT depth and median albedo of a shard directory (plain h5py)."""
    valid, depth, albedo = [], [], []
    for shard in sorted(directory.glob("shard-*.h5")):
        with h5py.File(shard, "r") as f:
            v = f["zone_valid"][()]
            valid += list(v.reshape(v.shape[0], -1).mean(axis=1))
            d = f["depth"][()]
            depth += [float(np.median(x[x > 0])) for x in d]
            if "albedo" in f:
                albedo += [float(np.median(x)) for x in f["albedo"][()]]
    v = np.array(valid)
    return {"frames": int(v.size), "valid_median": float(np.median(v)), "valid_mean": float(v.mean()),
            "frames_without_return": int((v == 0).sum()), "gt_depth_median_m": float(np.median(depth)),
            "albedo_median": float(np.median(albedo)) if albedo else float("nan")}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--frames", type=int, default=64)
    ap.add_argument("--no-today", action="store_true", help=f"skip the runs with the code or profile of {TODAY_REF}")
    ap.add_argument("--keep", type=Path, default=None, help="write the shard directories here (default: a temp dir)")
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args()
    tmp = tempfile.TemporaryDirectory()
    work = args.keep or Path(tmp.name)
    work.mkdir(parents=True, exist_ok=True)
    runs: dict[str, dict] = {}
    if not args.no_today:
        tree = today_tree(Path(tmp.name))
        old_profile = Path(tmp.name) / "vl53l5cx-today.toml"
        old_profile.write_text(subprocess.run(["git", "-C", str(REPO), "show", f"{TODAY_REF}:sensors/vl53l5cx.toml"],
                                              check=True, capture_output=True, text=True).stdout)
        run_job(work / "today", "vl53l5cx", args.frames, tree)
        runs[f"today ({TODAY_REF})"] = statistics(work / "today")
        run_job(work / "rooms-now", str(old_profile), args.frames)
        runs["rooms now, profile of today"] = statistics(work / "rooms-now")
    run_job(work / "now", "vl53l5cx", args.frames)
    runs["now"] = statistics(work / "now")
    print(f"README main job: {args.frames} procedural rooms through vl53l5cx (320×240, 4 spp, seed 0); valid zones per frame")
    print(f"{'set-up':34s} {'median':>7s} {'mean':>6s} {'frames w/o return':>18s} {'GT depth median m':>18s} {'albedo median':>14s}")
    for name, st in runs.items():
        print(f"{name:34s} {st['valid_median']:7.3f} {st['valid_mean']:6.3f} {st['frames_without_return']:18d} "
              f"{st['gt_depth_median_m']:18.2f} {st['albedo_median']:14.2f}")
    if args.json:
        args.json.write_text(json.dumps(runs, indent=1) + "\n")


if __name__ == "__main__":
    main()
