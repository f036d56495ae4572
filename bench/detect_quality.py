"""Detection quality of every detector method, raw Otsu and SOR, on three kinds of data.

    python bench/detect_quality.py                 # all sets at their default sizes (renders are cached)
    python bench/detect_quality.py --sets physical --rooms 48      # more physical rooms
    python bench/detect_quality.py --sets statistical --frames 8 --sensors l515-30x40   # a quick look
    python bench/detect_quality.py --sets physical --dev           # the rooms the constants were chosen on

Methods (each sees the same points): `depthor++` (the paper's §III-C, exactly), `robust`
(docs/DETECTOR.md §6), `span` (§7), `otsu` (A > Otsu(A) of the paper's score, no Spearman gate,
"raw Otsu") and `sor` (statistical outlier removal on the back-projected 3D points as PCL /
Open3D do: mean distance to the 20 nearest neighbours > mean + 2·std). `robust` and `span` get
each point's σ (`Measurement.sigma`).

**Statistical sets** (issue 12's, the simulator's own anomaly model): procedural rooms
(`renderers.procedural`, path traced at 320×240, 4 spp), `preset="physical"` on the ground-truth
depth plus one setting:
- clean: no realism component (physics only: mixed edge returns are labelled wrong, positives);
- sparse: `sr` only, every random region an error region (`p_absence = 0`), 0–2 regions of
  radius 8–15 % of the grid's short side, plus the material-driven mirror / glass / dark zones
  `sr` derives from the frame. A draw is kept when 2–10 % of the reported points are wrong;
  otherwise the next sample id of the same frame is drawn (sample_id = frame + 1000·k), and a
  frame none of whose draws qualifies gives way to a spare frame;
- ra5 / ra15 / ra30: `ra` only with `realism.ra.noise_fraction` = 5 / 15 / 30 % (the paper's regime).
Labels: the simulator's `wrong` mask. Prior: the synthetic MDE prior.

**Physical sets** (`bench/detect_physical.py`): rendered rooms with glass, mirrors, dark and
glossy objects, every shipped profile on mitransient transients, truth = the ground-truth
surface at each point's pixel, per cause; with the synthetic prior and with the exact prior;
clean twins of the same rooms for the clean-frame false-positive rate. Room seeds 2000 + i are
the reported set; 1000–1015 (`--dev`) are the rooms the method's constants were chosen on.

**Real set** (`bench/detect_real.py`): five Redwood PrimeSense frames against the other views.

Counts are summed over the frames (micro average); FPR = FP / (FP + TN). Times: median thread
CPU time per frame of the first sensor's clean statistical frames, single thread, the methods
called alternately on each frame, so their ratio is the figure to read.
"""

from __future__ import annotations

import os

for _v in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS", "NUMEXPR_NUM_THREADS"):
    os.environ[_v] = "1"

import argparse
import json
import math
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from scipy.spatial import cKDTree

import dtofsim
from dtofsim.detect.method import DEFAULT_METHOD, detect_anomalies
from dtofsim.detect.shards import Counts
from dtofsim.detect.truth import CAUSES, point_truth
from dtofsim.labels import wrong_value_mask
from dtofsim.mde import load, relative_from_inverse, sample_at_uv

DETECTORS = ("depthor++", "robust", "span")
"""The detector methods scored (`dtofsim.detect.METHODS`); the goal lines are for `DEFAULT_METHOD`."""
METHODS = (*DETECTORS, "otsu", "sor")
SETTINGS = ("clean", "sparse", "ra5", "ra15", "ra30")
SPARSE_RANGE = (0.02, 0.10)
SPARSE_TRIES = 50
SPARE_FRAMES = 0.25  # extra frames rendered for the sparse setting, as a share of --frames


def sor_mask(xyz: np.ndarray, k: int = 20, std_ratio: float = 2.0) -> np.ndarray:
    """PCL/Open3D statistical outlier removal: True = removed (outlier)."""
    n = xyz.shape[0]
    kk = min(k, n - 1)
    if kk < 1:
        return np.zeros(n, bool)
    dist, _ = cKDTree(xyz).query(xyz, k=kk + 1)  # first neighbour is the point itself
    mean_d = dist[:, 1:].mean(axis=1)
    return mean_d > mean_d.mean() + std_ratio * mean_d.std()


def backproject(depth: np.ndarray, uv: np.ndarray, k: np.ndarray) -> np.ndarray:
    """Planar depth + pixel coordinates → camera-frame 3D points (m)."""
    x = (uv[:, 0] - k[0, 2]) / k[0, 0] * depth
    y = (uv[:, 1] - k[1, 2]) / k[1, 1] * depth
    return np.stack([x, y, depth], axis=1)


@dataclass
class Points:
    """One simulated frame's reported points, as the detectors receive them."""

    d: np.ndarray
    r: np.ndarray
    uv: np.ndarray
    uv_px: np.ndarray
    sigma: np.ndarray
    truth: np.ndarray
    intrinsics: np.ndarray
    on_glass_or_mirror: np.ndarray | None = None  # (N,) the zone's footprint holds glass or a mirror


def points_of(m: dtofsim.Measurement, frame: dtofsim.Frame, inv: np.ndarray,
              profile: dtofsim.SensorProfile | None = None) -> Points:
    """The detectors' input from one measurement; with `profile`, also which points' footprints
    hold glass or a mirror (`dtofsim.detect.truth` context, as the physical sets split causes)."""
    pts = m.valid & np.isfinite(m.depth) & (m.depth > 0)
    uv_px = m.uv[pts].astype(np.float64)
    sigma = m.sigma[pts].astype(np.float64)
    on = None
    if profile is not None:
        context = point_truth(m, frame, profile).context
        on = np.isin(context, [CAUSES.index("glass"), CAUSES.index("mirror")])
    return Points(d=m.depth[pts].astype(np.float64), r=relative_from_inverse(sample_at_uv(inv, uv_px)),
                  uv=uv_px / np.array([frame.width, frame.height], np.float64), uv_px=uv_px,
                  sigma=np.where(np.isfinite(sigma), sigma, 0.0),
                  truth=wrong_value_mask(m.valid, m.label)[pts], intrinsics=frame.intrinsics,
                  on_glass_or_mirror=on)


def settings(base: dtofsim.SensorProfile) -> dict[str, tuple[dtofsim.SensorProfile, set[str]]]:
    out = {"clean": (base, set()),
           "sparse": (base.replace(realism__sr__p_absence=0.0, realism__sr__max_regions=2,
                                   realism__sr__region_size=(0.08, 0.15)), {"sr"})}
    for rate in (5, 15, 30):
        out[f"ra{rate}"] = (base.replace(realism__ra__noise_fraction=rate / 100), {"ra"})
    return out


def simulate_setting(name, prof, comps, frames, invs, seed, want: int) -> list[Points]:
    out: list[Points] = []
    for i, (fr, inv) in enumerate(zip(frames, invs, strict=True)):
        if len(out) == want:
            break
        for k in range(SPARSE_TRIES if name == "sparse" else 1):
            m = dtofsim.simulate(fr, prof, seed=seed, sample_id=i + 1000 * k, preset="physical",
                                 components=comps, keep_histogram=False)
            p = points_of(m, fr, inv, prof if name == "clean" else None)
            share = p.truth.mean() if p.d.size else 0.0
            if name != "sparse" or SPARSE_RANGE[0] <= share <= SPARSE_RANGE[1]:
                break
        else:
            continue  # no draw of this frame had 2-10 % wrong points
        if p.d.size >= 3:
            out.append(p)
    return out


def predict(p: Any) -> dict[str, np.ndarray]:
    """Every method's mask on one frame's points (`Points` or the physical/real sets' records)."""
    paper = detect_anomalies(p.d, p.r, p.uv)
    out = {"depthor++": paper.mask}
    for method in DETECTORS[1:]:
        out[method] = detect_anomalies(p.d, p.r, p.uv, method=method, sigma=p.sigma).mask
    out["otsu"] = paper.score > paper.t_otsu
    out["sor"] = sor_mask(backproject(p.d, p.uv_px, p.intrinsics))
    return out


def median_cpu_ms(fns: dict[str, object], frames: list[Points], reps: int = 3) -> dict[str, float]:
    """Median thread CPU ms per call of each fn, the fns interleaved on every frame."""
    times: dict[str, list[float]] = {name: [] for name in fns}
    for fn in fns.values():
        fn(frames[0])  # type: ignore[operator]
    for p in frames:
        for _ in range(reps):
            for name, fn in fns.items():
                t0 = time.thread_time()
                fn(p)  # type: ignore[operator]
                times[name].append(time.thread_time() - t0)
    return {name: 1e3 * float(np.median(t)) for name, t in times.items()}


def statistical(a: argparse.Namespace, summary: dict[str, Any]) -> list[Points]:
    """Issue 12's sets; returns the first sensor's clean frames for the timing."""
    from detect_physical import RenderSettings, load_frames

    t0 = time.perf_counter()
    n_render = a.frames + max(2, round(SPARE_FRAMES * a.frames))
    frames = load_frames(range(a.seed, a.seed + n_render), cache=a.cache, workers=a.workers,
                         settings=RenderSettings(width=a.width, height=a.height, spp=a.spp))
    print(f"{n_render} procedural frames {a.width}x{a.height} ({a.frames} per setting, the rest spares "
          f"for the sparse setting), seeds {a.seed}-{a.seed + n_render - 1}, ready in {time.perf_counter() - t0:.1f} s")
    prior = load("synthetic", strength=a.strength)
    invs = [prior.predict(f, np.random.default_rng(np.random.SeedSequence([a.seed, i])))[0]
            for i, f in enumerate(frames)]
    print(f"prior {prior!r}; counts summed over frames; FPR = FP / (FP + TN)")
    timing_frames: list[Points] = []
    for sensor in a.sensors:
        print(f"\nsensor {sensor}")
        print(f"{'setting':<7} {'frames':>6} {'points':>7} {'wrong':>6} {'wrong/frame':>11}  {'method':<9} "
              f"{'precision':>9} {'recall':>7} {'F1':>6} {'FPR':>7}")
        for name, (prof, comps) in settings(dtofsim.load_profile(sensor)).items():
            pts = simulate_setting(name, prof, comps, frames, invs, a.seed, a.frames)
            if sensor == a.sensors[0] and name == "clean":
                timing_frames = pts
            counts = {m: Counts() for m in METHODS}
            off = {m: Counts() for m in METHODS}  # clean frames: points off glass and mirror footprints
            for p in pts:
                for method, pred in predict(p).items():
                    counts[method].add(pred, p.truth, np.ones_like(p.truth))
                    if p.on_glass_or_mirror is not None:
                        off[method].add(pred, p.truth, ~p.on_glass_or_mirror)
            shares = [p.truth.mean() for p in pts]
            n_pts = sum(p.d.size for p in pts)
            n_wrong = sum(int(p.truth.sum()) for p in pts)
            for j, method in enumerate(METHODS):
                c = counts[method]
                summary.setdefault("statistical", {})[f"{sensor}/{name}/{method}"] = dict(
                    precision=c.precision, recall=c.recall, f1=c.f1, fpr=c.fpr, tp=c.tp, fp=c.fp, fn=c.fn, tn=c.tn)
                head = (f"{name:<7} {len(pts):>6} {n_pts:>7} {n_wrong:>6} "
                        f"{min(shares):>5.1%}-{max(shares):<5.1%}" if j == 0 else " " * 41)
                print(f"{head}  {method:<9} {c.precision:>9.3f} {c.recall:>7.3f} {c.f1:>6.3f} {c.fpr:>7.4f}",
                      flush=True)
            if name == "clean" and pts:
                n_on = sum(int(p.on_glass_or_mirror.sum()) for p in pts if p.on_glass_or_mirror is not None)
                for method in METHODS:
                    summary["statistical"][f"{sensor}/clean/{method}"]["fpr_off_glass_mirror"] = off[method].fpr
                print(f"{'':7} clean FPR off glass and mirror footprints ({n_on} of {n_pts} points on them: the "
                      "ground-truth depth path reads such a surface as a diffuse one, the prior reads what it "
                      "shows): " + ", ".join(f"{m} {off[m].fpr:.4f}" for m in METHODS))
    stats = summary["statistical"]
    print(f"\nissue 12's goals for the default method, {DEFAULT_METHOD} (docs/DETECTOR.md §6-7):")
    for sensor in a.sensors:
        def get(setting: str, method: str = DEFAULT_METHOD, sensor: str = sensor) -> dict[str, float]:
            return stats[f"{sensor}/{setting}/{method}"]

        f1 = {rate: (get(f"ra{rate}")["f1"], get(f"ra{rate}", "depthor++")["f1"]) for rate in (5, 15, 30)}
        ok = (get("clean")["fpr"] <= 0.01, get("sparse")["recall"] >= 0.6 and get("sparse")["precision"] >= 0.8,
              all(r >= p for r, p in f1.values()))
        f1_text = ", ".join(f"{rate} % {r:.3f} vs {p:.3f}" for rate, (r, p) in f1.items())
        print(f"  {sensor}: clean FPR {get('clean')['fpr']:.4f} (≤ 0.01: {ok[0]}; off glass and mirror footprints "
              f"{get('clean')['fpr_off_glass_mirror']:.4f}); sparse P "
              f"{get('sparse')['precision']:.3f} R {get('sparse')['recall']:.3f} (R ≥ 0.6 at P ≥ 0.8: {ok[1]}); "
              f"paper-regime F1 vs depthor++ {f1_text} (not below: {ok[2]})")
    return timing_frames


def physical(a: argparse.Namespace, summary: dict[str, Any]) -> None:
    from detect_physical import PRIORS, load_rooms, print_physical, score_physical

    seeds = range(1000, 1016) if a.dev else range(2000, 2000 + a.rooms)
    t0 = time.perf_counter()
    rooms = load_rooms(seeds, a.physical_sensors, cache=a.cache, workers=a.workers)
    print(f"\nphysical sets: {len(seeds)} rooms (seeds {seeds.start}-{seeds.stop - 1}"
          f"{', the tuning rooms' if a.dev else ', held out: never used to choose a constant'}) and their "
          f"clean twins, 320x240, transients per sensor, ready in {time.perf_counter() - t0:.1f} s")
    tallies = score_physical(rooms, a.physical_sensors, METHODS, predict, strength=a.strength, seed=a.seed)
    print_physical(tallies, a.physical_sensors, METHODS)
    out = summary.setdefault("physical", {})
    print(f"\ngoals on the physical sets for {DEFAULT_METHOD}: R over exposable ≥ 0.6 at P ≥ 0.8, clean FPR ≤ 1 %")
    for sensor in a.physical_sensors:
        for prior in PRIORS:
            for method in METHODS:
                t = tallies[sensor, prior, method]
                out[f"{sensor}/{prior}/{method}"] = dict(t.scores(), clean_fpr=t.clean_fpr, clean_fp=t.clean_fp,
                                                         clean_tn=t.clean_tn, per_cause=[t.scores(i) for i in range(t.tp.size)],
                                                         fp_misled=t.fp_misled, misled=t.misled,
                                                         room_intervals=t.room_intervals())
            t = tallies[sensor, prior, DEFAULT_METHOD]
            sc = t.scores()
            met = sc["recall_exposable"] >= 0.6 and sc["precision"] >= 0.8 and t.clean_fpr <= 0.01
            ci = out[f"{sensor}/{prior}/{DEFAULT_METHOD}"]["room_intervals"]
            p_ci = ci.get("precision", (math.nan, math.nan))
            r_ci = ci.get("recall_exposable", (math.nan, math.nan))
            print(f"  {sensor:<14} {prior:<9} P {sc['precision']:.3f} [{p_ci[0]:.3f}, {p_ci[1]:.3f}] "
                  f"Rx {sc['recall_exposable']:.3f} [{r_ci[0]:.3f}, {r_ci[1]:.3f}] "
                  f"clean FPR {100 * t.clean_fpr:.2f} % ({sc['exposable']} exposable wrong points; "
                  f"{t.fp_misled} of {t.fp_total} false positives where the prior is wrong): met {met}")
    print("  (90 % intervals: rooms resampled with replacement)")


def real(a: argparse.Namespace, summary: dict[str, Any]) -> None:
    from detect_real import print_real, score_real

    result = score_real(METHODS, predict, strength=a.strength, seed=a.seed)
    print_real(result, METHODS)
    summary["real"] = result


def main() -> None:
    from dtofsim.detect.method import METHODS as REGISTERED

    missing = set(REGISTERED) - set(DETECTORS)
    if missing:
        raise SystemExit(f"bench/detect_quality.py: methods {sorted(missing)} are registered but not scored here")
    ap = argparse.ArgumentParser()
    ap.add_argument("--sets", nargs="*", default=["statistical", "physical", "real"],
                    choices=["statistical", "physical", "real"])
    ap.add_argument("--frames", type=int, default=40, help="statistical: frames per setting and sensor")
    ap.add_argument("--sensors", nargs="*", default=["l515-30x40", "phone-40x30"], help="statistical sets")
    ap.add_argument("--rooms", type=int, default=24, help="physical: rooms (seeds 2000 + i), each with a clean twin")
    ap.add_argument("--dev", action="store_true", help="physical: the 16 rooms the constants were chosen on")
    ap.add_argument("--physical-sensors", nargs="*", default=None, help="default: every shipped profile")
    ap.add_argument("--width", type=int, default=320)
    ap.add_argument("--height", type=int, default=240)
    ap.add_argument("--spp", type=int, default=4, help="statistical: RGB samples per pixel")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--strength", type=float, default=1.0, help="synthetic MDE error strength")
    ap.add_argument("--cache", type=Path, default=Path("bench_out/detect_physical"), help="render cache")
    ap.add_argument("--workers", type=int, default=2, help="render processes for what the cache lacks")
    ap.add_argument("--json", type=Path, help="also write every figure here")
    a = ap.parse_args()
    if a.physical_sensors is None:
        a.physical_sensors = dtofsim.list_profiles()
    summary: dict[str, Any] = {}
    timing_frames: list[Points] = []
    if "statistical" in a.sets:
        timing_frames = statistical(a, summary)
    if "physical" in a.sets:
        physical(a, summary)
    if "real" in a.sets:
        real(a, summary)
    if timing_frames:
        n_mean = np.mean([p.d.size for p in timing_frames])
        fns = {"depthor++": lambda p: detect_anomalies(p.d, p.r, p.uv)}
        for method in DETECTORS[1:]:
            fns[method] = lambda p, m=method: detect_anomalies(p.d, p.r, p.uv, method=m, sigma=p.sigma)
        fns["sor"] = lambda p: sor_mask(backproject(p.d, p.uv_px, p.intrinsics))
        t = median_cpu_ms(fns, timing_frames)
        print(f"\nCPU time per frame, {a.sensors[0]} clean frames (mean N = {n_mean:.0f} of 1,200 zones), one "
              "thread, median: " + ", ".join(f"{m} {v:.2f} ms ({v / t['depthor++']:.2f}x depthor++)" for m, v in t.items()))
        summary["cpu_ms"] = t
    if a.json:
        a.json.write_text(json.dumps(summary, indent=1, default=float))


if __name__ == "__main__":
    main()
