"""Fidelity: does a shipped profile read like the real sensor? (issue 11)

1. VL53L5CX against a real flight (ETH Matrix-ToF `Approach/A0`, or any flight folder given):
   per 0.5 m bin of reference range from 0.5 to 4 m, the valid fraction and robust σ of the
   centre 2×2 zones, real vs simulated (planes of `--reflectance` at the same ranges), for the
   shipped profile and, as the baseline measured in the same run, the same profile with its
   range noise and firmware rules switched off (shot noise only). Goal: valid fraction within
   ±0.10 and σ within a factor 1.5 in every bin with enough real frames.
2. TMF8829 against its real log (no reference range, a static scene): the frame-to-frame robust
   σ of each zone's distance over the 26 frames against its net peak height in the logged
   histograms, real vs simulated planes of several distances and reflectances (reflectance-free).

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
from dtofsim.fit.fit import _sim_ranges, plane_frame, simulate_log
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


def _peak_height(hist: np.ndarray, first_bin: int) -> np.ndarray:
    """Net height of the strongest peak from `first_bin` on: max − median of the bins (..., B)."""
    return hist[..., first_bin:].max(axis=-1) - np.median(hist, axis=-1)


def tmf8829_check(path: Path, seeds: int, profile: dtofsim.SensorProfile | None = None, count_scale: float = 1.0) -> dict:
    """Frame-to-frame robust σ of each zone's distance against its net peak height (counts per
    bin above the floor), real vs simulated: reflectance-free, since the log has no reference.
    `profile` replaces the shipped tmf8829-16x16; `count_scale` is how many photons one logged
    count stands for (the log's histograms are right-shifted by `bin_shift`), so simulated
    heights are divided by it to compare in logged counts (bench/histograms.py)."""
    with gzip.open(path, "rt") as fh:
        log = json.load(fh)
    frames = log["Result_Set"]
    prof = dtofsim.load_profile("tmf8829-16x16") if profile is None else profile
    nb = prof.histogram.bins
    hist = np.array([[[zone["bin"][:nb] for zone in row] for row in fr["mp_histo"]] for fr in frames], np.float64)
    dist = np.full(hist.shape[:3], np.nan)
    for i, fr in enumerate(frames):  # JSON records → one array; the statistics below are vectorised
        for r, row in enumerate(fr["results"]):
            for c, zone in enumerate(row):
                if zone["peaks"]:
                    dist[i, r, c] = zone["peaks"][0]["distance"] / 1000.0
    med = np.nanmedian(dist, axis=0).reshape(-1)
    found = np.isfinite(dist).mean(axis=0).reshape(-1)
    height = np.median(_peak_height(hist, 8), axis=0).reshape(-1)  # bins < 8: the crosstalk peak at 0 m
    flat = dist.reshape(len(frames), -1)
    sig_real = np.array([robust_sigma(flat[:, z]) for z in range(flat.shape[1])])
    keep = (med >= 1.0) & (found > 0.9) & np.isfinite(sig_real)
    # Simulated planes spanning the same peak heights; the centre 8×8 zones, `seeds` frames each.
    zones = np.array([r * 16 + c for r in range(4, 12) for c in range(4, 12)])
    s_h, s_sig = [], []
    for d in (1.2, 1.8, 2.5):
        for rho in (0.08, 0.15, 0.3, 0.6, 1.0):
            ms = [dtofsim.simulate(plane_frame(d, rho, prof), prof, seed=3, preset="physical", sample_id=k)
                  for k in range(seeds)]
            rng = np.stack([m.range.reshape(-1)[zones] for m in ms])
            hh = np.stack([m.histogram.reshape(-1, nb)[zones] for m in ms])
            s_h.append(np.median(_peak_height(hh, int(0.8 / prof.histogram.bin_m)), axis=0) / count_scale)
            s_sig.append(np.array([robust_sigma(rng[:, k]) for k in range(zones.size)]))
    sim_h, sim_sig = np.concatenate(s_h), np.concatenate(s_sig)
    rows = []
    print(f"\nTMF8829 vs its log ({len(frames)} frames, {int(keep.sum())} zones at ≥ 1 m found in > 90 % of frames): "
          "frame-to-frame robust σ by net peak height (log distances are whole mm)")
    print("  peak counts/bin   zones real   σ real mm   σ sim mm   ratio")
    for lo, hi in ((100, 300), (300, 600), (600, 1200), (1200, 5000)):
        sel, ss = keep & (height >= lo) & (height < hi), (sim_h >= lo) & (sim_h < hi) & np.isfinite(sim_sig)
        if sel.sum() < 3 or ss.sum() < 3:
            continue
        s_real, s_sim = float(np.median(sig_real[sel])), float(np.median(sim_sig[ss]))
        rows.append({"peak_counts": [lo, hi], "zones": int(sel.sum()), "sigma_real_m": s_real, "sigma_sim_m": s_sim,
                     "ratio": s_sim / s_real})
        print(f"  {lo:5d}–{hi:<5d}        {sel.sum():5d}   {s_real * 1000:9.1f}   {s_sim * 1000:8.1f}   {s_sim / s_real:.2f}")
    return {"log": str(path), "bins": rows, "zones_with_peak": float(found.mean())}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--flight", type=Path, default=FLIGHT, help="ETH Matrix-ToF flight folder")
    ap.add_argument("--reflectance", type=float, default=0.45, help="panel reflectance (ETH wooden panel ≈ 0.45)")
    ap.add_argument("--frames-per-bin", type=int, default=96, help="simulated frames per range bin")
    ap.add_argument("--tmf-log", type=Path, default=TMF_LOG, help="ams TMF8829 JSON log")
    ap.add_argument("--json", type=Path, default=None, help="also write the figures as JSON")
    args = ap.parse_args()
    out = {}
    if args.flight.is_dir():
        out["vl53l5cx"] = vl53l5cx_check(args.flight, args.reflectance, args.frames_per_bin)
    else:
        print(f"skipped the VL53L5CX check: no flight folder {args.flight}")
    if args.tmf_log.is_file():
        out["tmf8829"] = tmf8829_check(args.tmf_log, seeds=26)
    else:
        print(f"skipped the TMF8829 check: no log {args.tmf_log}")
    if args.json:
        from dtofsim.atomic import atomic_write_text

        atomic_write_text(args.json, json.dumps(out, indent=1) + "\n")


if __name__ == "__main__":
    main()
