"""Simulation speed: frames/s per shipped profile at 640×480, histograms and all components on.

Prints, for each profile, `dtofsim.simulate(..., preset="depthor++", keep_histogram=True)` frames/s
on one core with the profile's firmware rules as shipped (the VL53L5CX's `consecutive`, ST status
10, included), beside two baselines measured in the same run in alternating rounds:

- "today": the simulator as it was at commit TODAY_REF (before issue 21), extracted with
  `git archive` into a temporary package and imported beside the current one, each with the
  shipped profile of its own commit (nothing of it is copied into the repository);
- a plain per-zone loop (the same physics written zone by zone, as research code usually does).

Targets: vl53l5cx ≥ 350 and l515-30x40 ≥ 200 frames/s (issue 21), where the issue's machine ran
"today" at 262 and 177: as ratios measured in the same run (what this script judges, on any
machine), ≥ 350/262 = 1.34× and ≥ 200/177 = 1.13× today; and ≥ 10× the per-zone loop (issue 2).

    python bench/simulate.py [--frames 40] [--no-today] [--profiles NAME ...] [--json out.json]
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")  # one core, as the target says

import argparse
import importlib
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
from scipy.ndimage import gaussian_filter1d

import dtofsim
from dtofsim.sim.geometry import rotation_matrix, zone_rays
from dtofsim.sim.physics import rgb_reflectance


def test_frame(width: int = 640, height: int = 480, seed: int = 0) -> dtofsim.Frame:
    """A room-like depth map (wall, floor, boxes) with texture: every zone sees some structure."""
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[0:height, 0:width]
    depth = np.full((height, width), 4.0, np.float32)
    floor = yy > 0.65 * height
    depth[floor] = (1.0 + 6.0 * (height - yy[floor]) / height).astype(np.float32)
    for _ in range(6):
        cx, cy, s = rng.uniform(0, width), rng.uniform(0, height), rng.uniform(30, 120)
        box = (abs(xx - cx) < s) & (abs(yy - cy) < s * 0.7)
        depth[box] = rng.uniform(0.8, 3.5)
    rgb = (rng.random((height, width, 3)) * 180 + 40).astype(np.uint8)
    f = width / 2 / np.tan(np.deg2rad(70) / 2)
    return dtofsim.Frame(rgb=rgb, depth=depth, intrinsics=dtofsim.intrinsics_matrix(f, f, (width - 1) / 2, (height - 1) / 2))


def per_zone_loop(frame: dtofsim.Frame, profile: dtofsim.SensorProfile, rng: np.random.Generator) -> np.ndarray:
    """The same physics, one zone at a time (the baseline): trace the zone's sub-rays, histogram,
    pulse, ambient, Poisson, strongest peak with log-parabola refinement."""
    rays = zone_rays(profile)
    rot = rotation_matrix(profile.extrinsics.rotation_deg)
    k = frame.intrinsics
    h, w = frame.shape
    hs, ph = profile.histogram, profile.photons
    sigma_b = hs.pulse_sigma_m / hs.bin_m
    refl_img = rgb_reflectance(frame.rgb)
    out = np.full(profile.rows * profile.cols, np.nan)
    for z in range(profile.rows * profile.cols):
        d = rays.samples[z] @ rot.T
        u = k[0, 0] * d[:, 0] / d[:, 2] + k[0, 2]
        v = k[1, 1] * d[:, 1] / d[:, 2] + k[1, 2]
        x, y = np.round(u).astype(int), np.round(v).astype(int)
        ok = (x >= 0) & (x < w) & (y >= 0) & (y < h)
        zz = frame.depth[y[ok], x[ok]]
        ok2 = zz > 0
        r = zz[ok2] / d[ok][ok2, 2]
        wgt = refl_img[y[ok], x[ok]][ok2] / r**2 / len(d)
        hist, _ = np.histogram(r, bins=hs.bins, range=(0, hs.bins * hs.bin_m), weights=wgt)
        sig = gaussian_filter1d(hist * ph.signal_at_1m, sigma_b, mode="constant")
        counts = rng.poisson(sig + ph.ambient_per_bin + ph.dark_per_bin)
        filt = gaussian_filter1d(counts.astype(float), max(sigma_b, 0.5), mode="nearest")
        b = int(np.argmax(filt))
        floor = np.median(counts)
        net = (filt[b] - floor) * np.sqrt(2 * np.pi) * np.sqrt(2) * max(sigma_b, 0.5)
        if net > ph.min_signal and 0 < b < hs.bins - 1:
            y0, y1, y2 = np.log(np.maximum(filt[b - 1 : b + 2] - floor, 1e-9))
            den = y0 - 2 * y1 + y2
            out[z] = (b + (0.5 * (y0 - y2) / den if den < 0 else 0.0) + 0.5) * hs.bin_m
    return out


TODAY_REF = "b24d4ac"  # main before issue 21 (conditions, motion, the joint VL53L5CX fit)
REPO = Path(__file__).resolve().parent.parent
TARGETS = {"vl53l5cx": 350.0, "l515-30x40": 200.0}
TODAY_ON_ISSUE_MACHINE = {"vl53l5cx": 262.0, "l515-30x40": 177.0}
"""frames/s of TODAY_REF on the machine the targets were set on (issue 21): target / this is the
speed-up over today that the target asks for."""


def today_package(tmp: Path) -> Any:
    """Import dtofsim as of TODAY_REF as the package `_today_dtofsim` (its relative imports stay
    inside it); returns the module."""
    root = tmp / "_today_dtofsim"
    try:
        data = subprocess.run(["git", "-C", str(REPO), "archive", TODAY_REF, "dtofsim"], check=True,
                              capture_output=True).stdout
    except (subprocess.CalledProcessError, FileNotFoundError) as exc:
        raise SystemExit(f"bench/simulate.py: cannot read dtofsim at {TODAY_REF} with git (a git checkout is "
                         f"needed for the 'today' baseline; --no-today skips it): {exc}") from exc
    subprocess.run(["tar", "-x", "-C", str(tmp)], input=data, check=True)
    (tmp / "dtofsim").rename(root)
    sys.path.insert(0, str(tmp))
    return importlib.import_module("_today_dtofsim")


def today_profile(pkg: Any, name: str) -> Any:
    """The shipped profile `name` as it was at TODAY_REF, loaded by that commit's own loader (None
    for a profile shipped since)."""
    shown = subprocess.run(["git", "-C", str(REPO), "show", f"{TODAY_REF}:sensors/{name}.toml"],
                           capture_output=True, text=True)
    if shown.returncode != 0:
        return None
    text = shown.stdout
    return importlib.import_module("_today_dtofsim.profile").profile_from_toml_text(text, f"{TODAY_REF}:sensors/{name}.toml")


def today_frame(pkg: Any, frame: dtofsim.Frame) -> Any:
    return pkg.Frame(rgb=frame.rgb, depth=frame.depth, intrinsics=frame.intrinsics)


def _run(fn, n: int, start: int) -> float:
    t = time.process_time()
    for i in range(start, start + n):
        fn(i)
    return time.process_time() - t


def interleaved_rates(fns: list, counts: list[int], repeats: int = 7) -> list[float]:
    """Best-of-`repeats` frames/s of each function, timed in turn round after round in CPU time of
    this process, so all see the same machine conditions (like timeit, the best run is the least
    disturbed)."""
    for fn in fns:
        fn(0)  # warm-up (caches, imports)
    best = [float("inf")] * len(fns)
    for r in range(repeats):
        for k, (fn, n) in enumerate(zip(fns, counts, strict=True)):
            best[k] = min(best[k], _run(fn, n, r * n))
    return [n / b for n, b in zip(counts, best, strict=True)]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--frames", type=int, default=40, help="frames per timed run (best of 7, interleaved)")
    ap.add_argument("--no-today", action="store_true", help=f"skip the baseline at {TODAY_REF}")
    ap.add_argument("--profiles", nargs="*", default=None, help="shipped profiles to time (default: all)")
    ap.add_argument("--json", default=None)
    args = ap.parse_args()
    frame = test_frame()
    results = []
    tmp = tempfile.TemporaryDirectory()
    today = None if args.no_today else today_package(Path(tmp.name))
    print(f"simulate, 640×480, preset depthor++ (od, sr, ce, ra) with histograms and the shipped firmware rules, one core, "
          f"best of 7 interleaved runs of {args.frames} frames" + ("" if today is None else f"; today = {TODAY_REF}"))
    print(f"{'profile':16s} {'zones':>6s} {'bins':>5s} {'frames/s':>9s} {'today f/s':>9s} {'×today':>7s} "
          f"{'loop f/s':>9s} {'×loop':>6s}  target")
    for name in args.profiles or dtofsim.list_profiles():
        prof = dtofsim.load_profile(name)
        rng = np.random.default_rng(0)
        fns = [lambda i, p=prof: dtofsim.simulate(frame, p, seed=0, sample_id=i, preset="depthor++", keep_histogram=True),
               lambda i, p=prof, g=rng: per_zone_loop(frame, p, g)]
        counts = [args.frames, max(3, args.frames // 10)]
        old_prof = None if today is None else today_profile(today, name)
        if old_prof is not None:
            old_frame = today_frame(today, frame)
            fns.append(lambda i, p=old_prof, f=old_frame: today.simulate(f, p, seed=0, sample_id=i, preset="depthor++",
                                                                         keep_histogram=True))
            counts.append(args.frames)
        rates = interleaved_rates(fns, counts)
        fps, loop = rates[0], rates[1]
        old = rates[2] if old_prof is not None else float("nan")
        target = TARGETS.get(name)
        verdict = ""
        need = None
        if target is not None:
            need = target / TODAY_ON_ISSUE_MACHINE[name]
            verdict = f"≥ {target:g} f/s here: {'met' if fps >= target else 'not met'}"
            if old_prof is not None:
                verdict += f"; ≥ {need:.2f}× today: {'met' if fps / old >= need else 'NOT met'}"
        results.append({"profile": name, "zones": prof.rows * prof.cols, "bins": prof.histogram.bins,
                        "frames_per_s": fps, "today_frames_per_s": old, "ratio_today": fps / old,
                        "loop_frames_per_s": loop, "ratio": fps / loop, "target_frames_per_s": target,
                        "target_ratio_today": need})
        print(f"{name:16s} {prof.rows * prof.cols:6d} {prof.histogram.bins:5d} {fps:9.1f} {old:9.1f} {fps / old:6.2f}× "
              f"{loop:9.1f} {fps / loop:5.1f}×  {verdict}")
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(results, fh, indent=2)


if __name__ == "__main__":
    main()
