"""Histograms like the real ones: the TMF8820 histogram fit, cross-validated (issue 23 §2).

1. Fit on every other distance of the real TMF8820 plane sweep, predict the rest, both ways
   (train even / test odd, then train odd / test even): for every held-out record beyond 5 cm and
   every zone, the full simulator's histogram (`dtofsim.simulate`, Poisson/multinomial counts) of a
   plane at that distance against the real one: strongest bin within 1 bin, peak-normalised
   histograms correlating ≥ 0.95 within ±10 bins of the real peak, peak height within 20 %. The
   baseline, measured in the same run on the same folds, is the fitted profile with the new
   physics switched off (Gaussian pulse of the same FWHM, ideal counting: no pile-up, no dead
   time), its photon budget refitted on the training records.
2. The on-device distance (`depths_1`) against `dist_to_plane`, and the simulated reported range
   against the same, per 5 cm bin of held-out records: error median and spread side by side.
3. The TMF8829 log check (frame-to-frame σ by peak height, bench/fidelity.py) re-run with the
   physics the TMF8820 fit found: photon counts, not logged counts (the TMF8829 logs its
   histograms right-shifted by `bin_shift`, the TMF8820 dumps raw counts), first-photon pile-up
   and dead time.

    python bench/histograms.py [--capture ../shared/data/dtof/tmf8820-plane-sweep/distance_data.json]
                               [--tmf-log ../shared/data/dtof/tmf8829-ams-log/…json.gz] [--json out.json]
"""

from __future__ import annotations

import argparse
import dataclasses
import gzip
import importlib.util
import json
import math
import time
from pathlib import Path

import numpy as np

import dtofsim
from dtofsim.fit.histfit import (
    expected_histograms,
    fit_histograms,
    plane_samples,
    simulate_histograms,
)
from dtofsim.fit.histreport import goal_rows, goal_table
from dtofsim.fit.tmf882x import HistogramCapture, read_tmf882x_json

DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "dtof"
CAPTURE = DATA / "tmf8820-plane-sweep" / "distance_data.json"
TMF_LOG = DATA / "tmf8829-ams-log" / "tmf8829_log_1770799073.json.gz"
MIN_D = 0.05


def basic_physics(profile: dtofsim.SensorProfile, train: HistogramCapture, reflectance: float,
                  tilt: tuple[float, float]) -> dtofsim.SensorProfile:
    """The baseline: `profile` with a Gaussian pulse and ideal counting (the simulator's physics
    before issue 23), its photon budget refitted to the training records' centre-zone peaks."""
    hs = dataclasses.replace(profile.histogram, pulse_shape=(), pulse_shape_step_ps=0.0)
    ph = dataclasses.replace(profile.photons, pileup_cycles=0.0, dead_time_counts=0.0)
    prof = dataclasses.replace(profile, histogram=hs, photons=ph)
    keep = train.distance_m > MIN_D
    d = train.distance_m[keep]
    geo = plane_samples(prof, d, reflectance, tilt)
    real = train.hists[keep].astype(np.float64).max(axis=2)
    one = expected_histograms(prof, geo).max(axis=2)  # the peak scales with the budget (no pile-up)
    factor = float(np.exp(np.median(np.log(real / np.maximum(one, 1e-9)))))
    return dataclasses.replace(prof, photons=dataclasses.replace(ph, signal_at_1m=ph.signal_at_1m * factor))


def error_table(d: np.ndarray, device: np.ndarray, sim: np.ndarray, zones: list[int]) -> list[dict]:
    """Per 5 cm bin: median and 10–90 % spread of (reported − dist_to_plane), device and simulated."""
    rows = []
    for lo in np.arange(0.0, 0.40, 0.05):
        sel = (d >= lo) & (d < lo + 0.05)
        if not sel.any():
            continue
        row: dict = {"bin_m": [round(float(lo), 2), round(float(lo + 0.05), 2)], "records": int(sel.sum())}
        for name, arr in (("device", device), ("sim", sim)):
            e = (arr[sel][:, zones] - d[sel, None]).reshape(-1)
            e = e[np.isfinite(e)]
            row[name] = ({"n": int(e.size), "median_mm": float(np.median(e) * 1000),
                          "p10_mm": float(np.percentile(e, 10) * 1000), "p90_mm": float(np.percentile(e, 90) * 1000)}
                         if e.size else {"n": 0})
        rows.append(row)
    return rows


def print_errors(title: str, rows: list[dict]) -> None:
    print(f"\n{title}: reported − dist_to_plane (mm), median [10–90 %], held-out records")
    print("  bin m        records   device                       simulated")
    for r in rows:
        cells = []
        for name in ("device", "sim"):
            c = r[name]
            cells.append(f"{c['median_mm']:+6.1f} [{c['p10_mm']:+6.1f}, {c['p90_mm']:+6.1f}] n={c['n']:<4d}" if c["n"]
                         else "no readings" + " " * 18)
        print(f"  {r['bin_m'][0]:.2f}–{r['bin_m'][1]:.2f}   {r['records']:7d}   {cells[0]}   {cells[1]}")


def _misses(d: np.ndarray, real: np.ndarray, sim: np.ndarray) -> list[dict]:
    """The held-out (record, zone) pairs that miss a goal, nearest first."""
    from dtofsim.fit.histfit import histogram_scores
    from dtofsim.fit.histreport import CORR_MIN, HEIGHT_TOL, PEAK_BINS

    sc = histogram_scores(real, sim)
    bad = ((np.abs(sc["peak_offset_bins"]) > PEAK_BINS) | ~(sc["corr"] >= CORR_MIN)
           | (np.abs(sc["height_ratio"] - 1.0) > HEIGHT_TOL))
    out = [{"distance_m": float(d[i]), "zone": int(z), "peak_offset_bins": int(sc["peak_offset_bins"][i, z]),
            "corr": float(sc["corr"][i, z]), "height_ratio": float(sc["height_ratio"][i, z])}
           for i, z in zip(*np.nonzero(bad), strict=True)]
    return sorted(out, key=lambda m: m["distance_m"])


def cross_validate(cap: HistogramCapture, base: dtofsim.SensorProfile, reflectance: float, seed: int) -> dict:
    idx = np.arange(cap.n_records)
    folds = {"train even / test odd": (idx[::2], idx[1::2]), "train odd / test even": (idx[1::2], idx[::2])}
    out: dict = {"folds": {}}
    pooled: dict[str, list] = {"fitted": [], "baseline": []}
    real_all, d_all, dev_all, sim_rng_all = [], [], [], []
    for name, (tr, te) in folds.items():
        t0 = time.perf_counter()
        fit = fit_histograms(cap.subset(tr), base, target_reflectance=reflectance)
        fit_s = time.perf_counter() - t0
        te = te[cap.distance_m[te] > MIN_D]
        d = cap.distance_m[te]
        real = cap.hists[te].astype(np.float64)
        sim, sim_rng = simulate_histograms(fit.profile, d, reflectance, seed=seed, tilt_deg=fit.tilt_deg)
        base_prof = basic_physics(fit.profile, cap.subset(tr), reflectance, fit.tilt_deg)
        sim0, _ = simulate_histograms(base_prof, d, reflectance, seed=seed, tilt_deg=fit.tilt_deg)
        rows, rows0 = goal_rows(real, sim), goal_rows(real, sim0)
        print(f"\n== {name}: fitted on {tr.size} records in {fit_s:.0f} s (pulse {fit.pulse}; "
              + ", ".join(f"{k} {v:.4f}" for k, v in fit.pulse_loss.items()) + "), "
              f"{te.size} held-out records beyond {MIN_D:g} m")
        print("fitted: " + ", ".join(f"{k} = {v:.4g}" for k, v in fit.fitted.items()))
        print(f"plane tilt (capture geometry) {fit.tilt_deg[0]:+.2f}°, {fit.tilt_deg[1]:+.2f}°; "
              f"saturation {fit.saturation}")
        print("fitted physics:")
        print(goal_table(rows, cap.cols), end="")
        print("baseline (Gaussian pulse, ideal counting, budget refitted):")
        print(goal_table(rows0, cap.cols), end="")
        out["folds"][name] = {"fit_s": fit_s, "pulse": fit.pulse, "pulse_loss": fit.pulse_loss, "fitted": fit.fitted,
                              "tilt_deg": list(fit.tilt_deg), "saturation": fit.saturation, "notes": fit.notes,
                              "goals": rows, "baseline_goals": rows0}
        pooled["fitted"].append(sim)
        pooled["baseline"].append(sim0)
        real_all.append(real)
        d_all.append(d)
        dev_all.append(cap.device_range_m[te])
        sim_rng_all.append(sim_rng)
    real = np.concatenate(real_all)
    d, dev, srng = np.concatenate(d_all), np.concatenate(dev_all), np.concatenate(sim_rng_all)
    print("\n== both folds pooled (every record beyond 5 cm held out once)")
    for key in ("fitted", "baseline"):
        sim = np.concatenate(pooled[key])
        rows = goal_rows(real, sim)
        met = all(r["met_fraction"] == 1.0 for r in rows)
        print(f"{key}: goals {'MET in every zone and record' if met else 'NOT met everywhere'}")
        print(goal_table(rows, cap.cols), end="")
        misses = _misses(d, real, sim)
        if key == "fitted":
            for m in misses:
                print(f"  miss: {m['distance_m']:.4f} m zone {m['zone']}: Δpeak {m['peak_offset_bins']:+d} bins, "
                      f"corr {m['corr']:.3f}, height {m['height_ratio']:.3f}")
        out[f"pooled_{key}"] = {"goals": rows, "all_met": met, "misses": misses}
    cz = cap.centre_zone
    outer = [z for z in range(cap.rows * cap.cols) if z != cz]
    out["errors_centre"] = error_table(d, dev, srng, [cz])
    out["errors_outer"] = error_table(d, dev, srng, outer)
    print_errors("centre zone", out["errors_centre"])
    print_errors("outer zones", out["errors_outer"])
    return out


def tmf8829_recheck(path: Path, fitted: dtofsim.SensorProfile, seeds: int) -> dict:
    """The TMF8829 σ-by-peak-height check (bench/fidelity.py) for the shipped profile and for it
    with the TMF8820 fit's physics: photon counts = logged counts·2^bin_shift, first-photon
    pile-up over the log's laser cycles (iterations·10³, scaled by the TMF8820's fitted C over its
    configured cycles), the TMF8820's dead time."""
    spec = importlib.util.spec_from_file_location("bench_fidelity", Path(__file__).with_name("fidelity.py"))
    assert spec is not None and spec.loader is not None
    fidelity = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(fidelity)
    with gzip.open(path, "rt") as fh:
        cfg = json.load(fh)["configuration"]
    scale = float(2 ** int(cfg.get("bin_shift", 0)))
    cycles = float(cfg.get("iterations", 0)) * 1e3 * (fitted.photons.pileup_cycles / 4.0e6)
    shipped = dtofsim.load_profile("tmf8829-16x16")
    ph = shipped.photons
    physics = dataclasses.replace(shipped, photons=dataclasses.replace(
        ph, signal_at_1m=ph.signal_at_1m * scale, ambient_per_bin=ph.ambient_per_bin * scale,
        dark_per_bin=ph.dark_per_bin * scale, pileup_cycles=cycles, dead_time_counts=fitted.photons.dead_time_counts))
    print("\n== TMF8829 log re-check: shipped profile (logged counts taken as photons)")
    a = fidelity.tmf8829_check(path, seeds)
    print(f"\n== the same with the TMF8820 fit's physics: counts ×{scale:g} (bin_shift {cfg.get('bin_shift')}), "
          f"pile-up over {cycles:.3g} cycles (iterations {cfg.get('iterations')}·10³ × {fitted.photons.pileup_cycles / 4e6:.3f}), "
          f"dead time {fitted.photons.dead_time_counts:.3g} counts")
    b = fidelity.tmf8829_check(path, seeds, profile=physics, count_scale=scale)
    # What still differs: above 600 counts/bin the real spread stays at ≈4 mm while photon counting
    # goes below it, a timing floor beyond shot noise. Its size from the two strongest bins (fitted
    # on the same log: in-sample, a diagnosis, not a validated fit).
    strong = [r for r in b["bins"] if r["peak_counts"][0] >= 600]
    floor = math.sqrt(max(np.median([r["sigma_real_m"] ** 2 - r["sigma_sim_m"] ** 2 for r in strong]), 0.0)) if strong else 0.0
    noisy = dataclasses.replace(physics, noise=dataclasses.replace(physics.noise, enabled=True, floor_m=floor))
    print(f"\n== the same plus a range-noise floor of {floor * 1000:.1f} mm (from the bins ≥ 600 counts/bin of this log: "
          "in-sample)")
    c = fidelity.tmf8829_check(path, seeds, profile=noisy, count_scale=scale)
    return {"shipped": a, "fitted_physics": b, "with_noise_floor": c, "noise_floor_m": floor, "count_scale": scale,
            "pileup_cycles": cycles}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--capture", type=Path, default=CAPTURE, help="TMF8820 plane-sweep JSON (tmf882x-json)")
    ap.add_argument("--base", default="tmf8820", help="profile the fits start from")
    ap.add_argument("--reflectance", type=float, default=0.45, help="assumed plane reflectance (not recorded)")
    ap.add_argument("--seed", type=int, default=1, help="simulation seed of the held-out records")
    ap.add_argument("--tmf-log", type=Path, default=TMF_LOG, help="ams TMF8829 JSON log")
    ap.add_argument("--json", type=Path, default=None, help="also write the figures as JSON")
    args = ap.parse_args()
    out: dict = {}
    fitted = dtofsim.load_profile("tmf8820")
    if args.capture.is_file():
        cap = read_tmf882x_json(args.capture)
        print(f"TMF8820 capture {args.capture}: {cap.n_records} records {cap.distance_m.min():.3f}–"
              f"{cap.distance_m.max():.3f} m; plane reflectance {args.reflectance:g} assumed")
        out["tmf8820"] = cross_validate(cap, dtofsim.load_profile(args.base), args.reflectance, args.seed)
    else:
        print(f"skipped the TMF8820 histogram check: no capture {args.capture}")
    if args.tmf_log.is_file() and math.isfinite(fitted.photons.pileup_cycles):
        out["tmf8829"] = tmf8829_recheck(args.tmf_log, fitted, seeds=26)
    else:
        print(f"skipped the TMF8829 check: no log {args.tmf_log}")
    if args.json:
        from dtofsim.atomic import atomic_write_text

        atomic_write_text(args.json, json.dumps(out, indent=1, default=float) + "\n")


if __name__ == "__main__":
    main()
