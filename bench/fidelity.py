"""Fidelity: does a profile read like the real sensor on captures it was not fitted to? (issue 21)

1. VL53L5CX, leave one flight out over the ETH Matrix-ToF approach flights (every flight folder
   of `--flights`, default all of `Approach/`): for each flight, the setup geometry
   (`dtofsim.fit.scene.calibrate_setup`: panel width and offset, sensor mounting) and the profile
   (`dtofsim.fit.fit_profile`: photon budget, noise, frame dropouts, conditions) are fitted on the
   *other* flights only; the flight left out is then replayed `--repeats` times (each replay one
   sequence with its own draw of the fitted conditions) and compared with the real one per 0.5 m
   bin. Goal: in ≥ 90 % of the flight-bins with ≥ 10 real frames, valid fraction within ±0.15 and
   robust σ within a factor 1.5.
2. The shipped `vl53l5cx` (the joint fit of all flights) replayed on each flight, beside the
   baseline measured in the same run: the same profile with range noise and firmware rules off
   (shot noise only).
3. TMF8829 against its real log (no reference range, a static scene): the frame-to-frame robust
   σ of each zone's distance over the 26 frames against its net peak height in the logged
   histograms, real vs simulated planes of several distances and reflectances (reflectance-free).

    python bench/fidelity.py [--flights DIR ...] [--repeats 8] [--no-cv] [--tmf-log PATH] [--json out.json]
    python bench/fidelity.py --only-cv --held-out A0 --json a0.json   # one fold a process, then:
    python bench/fidelity.py --pool a0.json a1.json a2.json a4.json a6.json
"""

from __future__ import annotations

import argparse
import dataclasses
import gzip
import json
import math
import time
from pathlib import Path

import numpy as np

import dtofsim
from dtofsim.fit.crossval import judge
from dtofsim.fit.fit import fit_profile, predicted_stats
from dtofsim.fit.logs import concat_logs, read_eth_matrix_tof
from dtofsim.fit.replay import plane_frame
from dtofsim.fit.report import comparison_table
from dtofsim.fit.scene import ETH_PANEL, calibrate_setup
from dtofsim.fit.stats import bin_edges, bin_stats, robust_sigma

DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "dtof"
APPROACH = DATA / "vl53l5cx-eth-matrix-tof" / "Approach"
TMF_LOG = DATA / "tmf8829-ams-log" / "tmf8829_log_1770799073.json.gz"
CRITERIA = {"min_frames": 10, "valid_tol": 0.15, "sigma_ratio": 1.5}


def _flights(paths: list[Path] | None) -> list[Path]:
    if paths:
        return [Path(p) for p in paths]
    return sorted(p for p in APPROACH.iterdir() if (p / "state_ToF.csv").is_file()) if APPROACH.is_dir() else []


def _verdicts(real: list, pred: list) -> tuple[list[str], list[dict]]:
    marks, rows = [], []
    for r, p in zip(real, pred, strict=True):
        v = judge(r, p, **CRITERIA)
        marks.append("" if v is None else ("ok" if v["ok"] else "MISSED"))
        if v is not None:
            rows.append(v)
    return marks, rows


def leave_one_flight_out(flights: list[Path], repeats: int, reflectance: float,
                         held_out: list[str] | None = None) -> dict:
    """Part 1: the cross-validated figure. `held_out` (flight folder names) runs only those folds,
    so the five folds can run as separate processes and their JSON be pooled afterwards."""
    edges = bin_edges()
    base = dtofsim.load_profile("vl53l5cx")
    out: dict = {"flights": [str(f) for f in flights], "folds": []}
    ok = judged = 0
    print(f"\n1. leave one flight out ({len(flights)} flights; setup and profile fitted on the others, "
          f"{repeats} replays of the one left out)")
    for k, held in enumerate(flights):
        if held_out and held.name not in held_out:
            continue
        t0 = time.time()
        others = [f for j, f in enumerate(flights) if j != k]
        setup = calibrate_setup([read_eth_matrix_tof(f, target_reflectance=reflectance) for f in others], ETH_PANEL)
        train = concat_logs([read_eth_matrix_tof(f, panel=setup, target_reflectance=reflectance) for f in others])
        res = fit_profile(train, base, target_reflectance=reflectance, report_repeats=1)
        test = read_eth_matrix_tof(held, panel=setup, target_reflectance=reflectance)
        real = bin_stats(test, edges)
        pred = predicted_stats(res.profile, test, edges, repeats=repeats, seed=11, target_reflectance=reflectance,
                               zone_gains=res.scene_gains)[0]
        marks, rows = _verdicts(real, pred)
        ok += sum(r["ok"] for r in rows)
        judged += len(rows)
        print(f"\n{held.name} left out ({time.time() - t0:.0f} s): setup width {setup.width_m:.3f} m, y offset "
              f"{setup.y_offset_m:+.3f} m, mount yaw {setup.mount_yaw_deg:+.2f}°, pitch {setup.mount_pitch_deg:+.2f}°; "
              "fitted on the others: " + ", ".join(f"{key} = {v:.4g}" for key, v in res.fitted.items()))
        if res.conditions:
            print("  conditions: " + ", ".join(f"{key} = {v}" for key, v in res.conditions.items()))
        print(comparison_table(real, pred, marks), end="")
        out["folds"].append({"held_out": str(held), "setup": dataclasses.asdict(setup), "fitted": res.fitted,
                             "conditions": res.conditions, "verdicts": rows,
                             "bins": [{"real": r.as_dict(), "predicted": p.as_dict()} for r, p in zip(real, pred, strict=True)]})
    share = ok / judged if judged else math.nan
    print(f"\nleave-one-flight-out: {ok} of {judged} flight-bins (≥ {CRITERIA['min_frames']} real frames) within "
          f"±{CRITERIA['valid_tol']} valid fraction and σ ×{CRITERIA['sigma_ratio']} ({100 * share:.0f} %); "
          f"goal ≥ 90 %: {'met' if share >= 0.9 else 'NOT met'}")
    out.update({"ok": ok, "judged": judged, "share": share, "goal_met": bool(share >= 0.9)})
    return out


def shipped_on_flights(flights: list[Path], repeats: int, reflectance: float) -> dict:
    """Part 2: the shipped profile on every flight, and the shot-noise-only baseline."""
    edges = bin_edges()
    prof = dtofsim.load_profile("vl53l5cx")
    shot_only = dataclasses.replace(prof, noise=dataclasses.replace(prof.noise, enabled=False),
                                    firmware=dataclasses.replace(prof.firmware, enabled=False),
                                    conditions=type(prof.conditions)())
    out: dict = {}
    print("\n2. the shipped vl53l5cx (the joint fit of these flights: in-sample) and the shot-noise-only baseline")
    for name, p in (("shipped vl53l5cx", prof), ("baseline: shot noise only", shot_only)):
        ok = judged = 0
        rows_all = {}
        for f in flights:
            log = read_eth_matrix_tof(f, target_reflectance=reflectance)
            real = bin_stats(log, edges)
            pred = predicted_stats(p, log, edges, repeats=repeats, seed=21, target_reflectance=reflectance)[0]
            marks, rows = _verdicts(real, pred)
            ok += sum(r["ok"] for r in rows)
            judged += len(rows)
            rows_all[f.name] = rows
            if name.startswith("shipped"):
                print(f"\n{name} on {f.name}: {log.note}")
                print(comparison_table(real, pred, marks), end="")
        print(f"  {name}: {ok} of {judged} flight-bins within the tolerances")
        out[name] = {"ok": ok, "judged": judged, "verdicts": rows_all}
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
    print(f"\n3. TMF8829 vs its log ({len(frames)} frames, {int(keep.sum())} zones at ≥ 1 m found in > 90 % of frames): "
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


def pool_folds(paths: list[Path]) -> dict:
    """The leave-one-flight-out figure of folds run as separate processes (`--json` of each)."""
    ok = judged = 0
    folds = []
    for path in paths:
        for fold in json.loads(path.read_text())["leave_one_flight_out"]["folds"]:
            n_ok, n = sum(r["ok"] for r in fold["verdicts"]), len(fold["verdicts"])
            ok, judged = ok + n_ok, judged + n
            folds.append({"held_out": fold["held_out"], "ok": n_ok, "judged": n})
            print(f"{Path(fold['held_out']).name} left out: {n_ok} of {n} flight-bins")
    share = ok / judged if judged else math.nan
    print(f"leave-one-flight-out, pooled: {ok} of {judged} flight-bins (≥ {CRITERIA['min_frames']} real frames) within "
          f"±{CRITERIA['valid_tol']} valid fraction and σ ×{CRITERIA['sigma_ratio']} ({100 * share:.0f} %); "
          f"goal ≥ 90 %: {'met' if share >= 0.9 else 'NOT met'}")
    return {"folds": folds, "ok": ok, "judged": judged, "share": share, "goal_met": bool(share >= 0.9)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--flights", type=Path, nargs="*", default=None,
                    help="ETH Matrix-ToF flight folders (default: every one under ../shared/…/Approach)")
    ap.add_argument("--reflectance", type=float, default=0.45, help="panel reflectance (ETH wooden panel ≈ 0.45)")
    ap.add_argument("--repeats", type=int, default=8, help="replays of each flight (one sequence each)")
    ap.add_argument("--no-cv", action="store_true", help="skip the leave-one-flight-out part (the slow one)")
    ap.add_argument("--held-out", nargs="*", default=None, metavar="NAME",
                    help="run only these folds of part 1 (flight folder names, e.g. A1 A2), e.g. one process a fold")
    ap.add_argument("--only-cv", action="store_true", help="run part 1 only (skip the shipped replay and TMF8829)")
    ap.add_argument("--tmf-log", type=Path, default=TMF_LOG, help="ams TMF8829 JSON log")
    ap.add_argument("--json", type=Path, default=None, help="also write the figures as JSON")
    ap.add_argument("--pool", type=Path, nargs="+", default=None, metavar="JSON",
                    help="print the pooled leave-one-flight-out figure of folds written by earlier runs' --json, and stop")
    args = ap.parse_args()
    if args.pool:
        pool_folds(args.pool)
        return
    out: dict = {}
    flights = _flights(args.flights)
    if len(flights) >= 2:
        if not args.no_cv:
            out["leave_one_flight_out"] = leave_one_flight_out(flights, args.repeats, args.reflectance,
                                                               args.held_out)
        if not args.only_cv:
            out["shipped"] = shipped_on_flights(flights, args.repeats, args.reflectance)
    else:
        print(f"skipped the VL53L5CX check: fewer than 2 flight folders ({APPROACH})")
    if args.only_cv:
        pass
    elif args.tmf_log.is_file():
        out["tmf8829"] = tmf8829_check(args.tmf_log, seeds=26)
    else:
        print(f"skipped the TMF8829 check: no log {args.tmf_log}")
    if args.json:
        from dtofsim.atomic import atomic_write_text

        atomic_write_text(args.json, json.dumps(out, indent=1, default=float) + "\n")


if __name__ == "__main__":
    main()
