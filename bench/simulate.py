"""Simulation speed: frames/s per shipped profile at 640×480, histograms and all components on.

Prints, for each profile, `dtofsim.simulate(..., preset="depthor++", keep_histogram=True)` frames/s
on one core, beside a plain per-zone loop (the same physics written zone by zone, as research code
usually does) measured in the same run, and the ratio. Targets (issue 2): ≥ 200 frames/s for
`l515-30x40`, and ≥ 10× the per-zone loop.

    python bench/simulate.py [--frames 200] [--json out.json]
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")  # one core, as the target says

import argparse
import json
import time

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


def _run(fn, n: int, start: int) -> float:
    t = time.process_time()
    for i in range(start, start + n):
        fn(i)
    return time.process_time() - t


def interleaved_rates(fast, n_fast: int, slow, n_slow: int, repeats: int = 7) -> tuple[float, float]:
    """Best-of-`repeats` frames/s of two functions, timed alternately in CPU time of this process,
    so both see the same machine conditions (like timeit, the best run is the least disturbed)."""
    fast(0)
    slow(0)  # warm-up (caches, imports)
    best_fast = best_slow = float("inf")
    for r in range(repeats):
        best_fast = min(best_fast, _run(fast, n_fast, r * n_fast))
        best_slow = min(best_slow, _run(slow, n_slow, r * n_slow))
    return n_fast / best_fast, n_slow / best_slow


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--frames", type=int, default=40, help="frames per timed run (best of 7, interleaved with the loop)")
    ap.add_argument("--json", default=None)
    args = ap.parse_args()
    frame = test_frame()
    results = []
    print(f"simulate, 640×480, preset depthor++ (od, sr, ce, ra) with histograms, one core, best of 7 interleaved runs of {args.frames} frames")
    print(f"{'profile':16s} {'zones':>6s} {'bins':>5s} {'frames/s':>9s} {'loop f/s':>9s} {'ratio':>6s}")
    for name in dtofsim.list_profiles():
        prof = dtofsim.load_profile(name)
        rng = np.random.default_rng(0)
        fps, loop = interleaved_rates(
            lambda i, p=prof: dtofsim.simulate(frame, p, seed=0, sample_id=i, preset="depthor++", keep_histogram=True),
            args.frames, lambda i, p=prof, g=rng: per_zone_loop(frame, p, g), max(3, args.frames // 10))
        results.append({"profile": name, "zones": prof.rows * prof.cols, "bins": prof.histogram.bins,
                        "frames_per_s": fps, "loop_frames_per_s": loop, "ratio": fps / loop})
        print(f"{name:16s} {prof.rows * prof.cols:6d} {prof.histogram.bins:5d} {fps:9.1f} {loop:9.1f} {fps / loop:6.1f}×")
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(results, fh, indent=2)


if __name__ == "__main__":
    main()
