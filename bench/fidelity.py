"""Fidelity: does a shipped profile read like the real sensor? (issue 11)

1. VL53L5CX against a real flight (ETH Matrix-ToF `Approach/A0`, or any flight folder given):
   per 0.5 m bin of reference range from 0.5 to 4 m, the valid fraction and robust σ of the
   centre 2×2 zones, real vs simulated (planes of `--reflectance` at the same ranges), for the
   shipped profile and, as the baseline measured in the same run, the same profile with its
   range noise and firmware rules switched off (shot noise only). Goal: valid fraction within
   ±0.10 and σ within a factor 1.5 in every bin with enough real frames.
2. TMF8829 against its real log (no reference range, a static scene): the frame-to-frame robust
   σ of each zone's distance over the 26 frames, binned by distance, real vs simulated planes.

    python bench/fidelity.py [--flight ../shared/data/dtof/vl53l5cx-eth-matrix-tof/Approach/A0]
                             [--tmf-log ../shared/data/dtof/tmf8829-ams-log/…json.gz] [--json out.json]
"""

from __future__ import annotations

import argparse
import dataclasses
import gzip
import json
import math
from pathlib import Path

import numpy as np

import dtofsim
from dtofsim.fit.fit import _sim_ranges, simulate_log
from dtofsim.fit.logs import read_eth_matrix_tof
from dtofsim.fit.report import comparison_table
from dtofsim.fit.stats import bin_edges, bin_stats, robust_sigma

DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "dtof"
FLIGHT = DATA / "vl53l5cx-eth-matrix-tof" / "Approach" / "A0"
TMF_LOG = DATA / "tmf8829-ams-log" / "tmf8829_log_1770799073.json.gz"


def vl53l5cx_check(flight: Path, reflectance: float, frames_per_bin: int) -> dict:
    log = read_eth_matrix_tof(flight)
    edges = bin_edges(0.5, 4.0, 0.5)
    real = bin_stats(log, edges)
    prof = dtofsim.load_profile("vl53l5cx")
    shot_only = dataclasses.replace(prof, noise=dataclasses.replace(prof.noise, enabled=False),
                                    firmware=dataclasses.replace(prof.firmware, enabled=False))
    ranges, zones = _sim_ranges(log, real, frames_per_bin)
    out: dict = {"flight": str(flight), "lag_ms": log.lag_ms, "note": log.note, "profiles": {}}
    print(f"VL53L5CX vs {flight.name}: {log.note}")
    for name, p in (("shipped vl53l5cx", prof), ("baseline: shot noise only", shot_only)):
        sim = bin_stats(simulate_log(p, ranges, zones, reflectance, seed=1), edges, min_frames=1, min_records=1)
        rows, ok_all = [], True
        for r, s in zip(real, sim, strict=True):
            if not r.enough:
                continue
            dv = s.valid_fraction - r.valid_fraction
            ratio = s.sigma_m / r.sigma_m if r.sigma_m > 0 else math.nan
            ok = abs(dv) <= 0.10 and (1 / 1.5) <= ratio <= 1.5
            ok_all &= ok
            rows.append({"bin": [r.lo_m, r.hi_m], "frames": r.frames, "valid_real": r.valid_fraction,
                         "valid_sim": s.valid_fraction, "sigma_real_m": r.sigma_m, "sigma_sim_m": s.sigma_m,
                         "sigma_ratio": ratio, "ok": ok})
        print(f"\n{name}:")
        print(comparison_table(real, sim), end="")
        for row in rows:
            print(f"  {row['bin'][0]:.1f}–{row['bin'][1]:.1f} m: Δvalid {row['valid_sim'] - row['valid_real']:+.2f}, "
                  f"σ sim/real {row['sigma_ratio']:.2f}  {'ok' if row['ok'] else 'MISSED'}")
        print(f"  goal (valid ±0.10, σ ×1.5 in every bin with ≥ 5 frames): {'met' if ok_all else 'NOT met'}")
        out["profiles"][name] = {"bins": rows, "goal_met": ok_all}
    return out


def tmf8829_check(path: Path, reflectance: float, seeds: int) -> dict:
    with gzip.open(path, "rt") as fh:
        log = json.load(fh)
    frames = log["Result_Set"]
    dist = np.full((len(frames), 16, 16), np.nan)
    for i, fr in enumerate(frames):  # JSON records → one array; the statistics below are vectorised
        for r, row in enumerate(fr["results"]):
            for c, zone in enumerate(row):
                if zone["peaks"]:
                    dist[i, r, c] = zone["peaks"][0]["distance"] / 1000.0
    found = np.isfinite(dist).mean(axis=0).reshape(-1)
    med = np.nanmedian(dist, axis=0).reshape(-1)
    sig_real = np.array([robust_sigma(dist[:, z // 16, z % 16]) for z in range(256)])
    prof = dtofsim.load_profile("tmf8829-16x16")
    edges = np.array([0.15, 0.5, 1.0, 1.5, 2.0, 3.0])
    rows = []
    print(f"\nTMF8829 vs its log ({len(frames)} frames): per-zone frame-to-frame robust σ by distance, "
          f"simulated planes of reflectance {reflectance:g}")
    print("  distance m   zones   σ real mm   σ sim mm   ratio")
    for lo, hi in zip(edges[:-1], edges[1:], strict=True):
        sel = (med >= lo) & (med < hi) & (found > 0.9) & np.isfinite(sig_real)
        if sel.sum() < 3:
            continue
        d = float(np.median(med[sel]))
        zones = np.nonzero(sel)[0][:16]
        sim = simulate_log(prof, np.full(seeds, d), zones, reflectance, seed=2)
        rng = sim.range_m.reshape(seeds, -1)
        sig_sim = float(np.nanmedian([robust_sigma(rng[:, k]) for k in range(rng.shape[1])]))
        s_real = float(np.median(sig_real[sel]))
        rows.append({"bin": [float(lo), float(hi)], "zones": int(sel.sum()), "sigma_real_m": s_real,
                     "sigma_sim_m": sig_sim, "ratio": sig_sim / s_real if s_real > 0 else math.nan})
        print(f"  {lo:.2f}–{hi:.2f}   {sel.sum():5d}   {s_real * 1000:9.1f}   {sig_sim * 1000:8.1f}   {rows[-1]['ratio']:.2f}")
    return {"log": str(path), "bins": rows, "zones_with_peak": float(found.mean())}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--flight", type=Path, default=FLIGHT, help="ETH Matrix-ToF flight folder")
    ap.add_argument("--reflectance", type=float, default=0.45, help="panel reflectance (ETH wooden panel ≈ 0.45)")
    ap.add_argument("--frames-per-bin", type=int, default=96, help="simulated frames per range bin")
    ap.add_argument("--tmf-log", type=Path, default=TMF_LOG, help="ams TMF8829 JSON log")
    ap.add_argument("--tmf-reflectance", type=float, default=0.3, help="reflectance of the simulated TMF8829 planes")
    ap.add_argument("--json", type=Path, default=None, help="also write the figures as JSON")
    args = ap.parse_args()
    out = {}
    if args.flight.is_dir():
        out["vl53l5cx"] = vl53l5cx_check(args.flight, args.reflectance, args.frames_per_bin)
    else:
        print(f"skipped the VL53L5CX check: no flight folder {args.flight}")
    if args.tmf_log.is_file():
        out["tmf8829"] = tmf8829_check(args.tmf_log, args.tmf_reflectance, seeds=26)
    else:
        print(f"skipped the TMF8829 check: no log {args.tmf_log}")
    if args.json:
        from dtofsim.atomic import atomic_write_text

        atomic_write_text(args.json, json.dumps(out, indent=1) + "\n")


if __name__ == "__main__":
    main()
