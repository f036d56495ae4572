"""Detection quality of `depthor++` (paper §III-C), `robust` (docs/DETECTOR.md §6), raw Otsu and SOR.

    python bench/detect_quality.py                       # 40 frames per setting, both sensors
    python bench/detect_quality.py --frames 8 --sensors l515-30x40   # a quick look

Data: procedural rooms (`dtofsim.renderers.frames.procedural_frame`, path traced at 320×240,
4 spp), each simulated with `preset="physical"` and one setting:
- clean: no realism component (physics only: every value the sensor reports is right, up to the
  physical model's own mixed edge returns, which are labelled wrong and count as positives);
- sparse: `sr` only, every random region an error region (`p_absence = 0`), 0–2 regions of
  radius 8–15 % of the grid's short side, plus the material-driven mirror / glass / dark zones
  `sr` derives from the frame. A draw is kept when 2–10 % of the reported points are wrong;
  otherwise the next sample id of the same frame is drawn (sample_id = frame + 1000·k), and a
  frame none of whose draws qualifies (large glass or mirror areas) gives way to a spare frame,
  so this setting has as many frames as the others;
- ra5 / ra15 / ra30: `ra` only with `realism.ra.noise_fraction` = 5 / 15 / 30 % (the paper's
  regime: uniform random depths in the detection range, plus the profile's blanks).
Prior: the synthetic MDE (`dtofsim.mde.load("synthetic")`, strength 1), sampled at each point's
pixel (`sample_at_uv`) and turned into relative depth (`relative_from_inverse`). Labels: the
simulator's `wrong` mask (valid & label != 0). Each method sees the same points:
- depthor++: `detect_anomalies(d, r, uv)` (the paper's detector, exactly);
- robust: `detect_anomalies(d, r, uv, method="robust", sigma=Measurement.sigma)`;
- otsu: A > Otsu(A) of the paper's score, no Spearman gate ("raw Otsu");
- sor: statistical outlier removal on the back-projected 3D points as PCL / Open3D do (mean
  distance to the 20 nearest neighbours > mean + 2·std; Open3D's defaults).
Counts are summed over the frames (micro average); FPR = FP / (FP + TN). Times: median thread
CPU time (time.thread_time, so other load on a shared machine does not count) per frame of the
first sensor's clean frames, single thread (set below before numpy loads), the methods called
alternately on each frame, so their ratio is the figure to read.
"""

from __future__ import annotations

import os

for _v in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS", "NUMEXPR_NUM_THREADS"):
    os.environ[_v] = "1"

import argparse
import time
from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

import dtofsim
from dtofsim.detect.method import detect_anomalies
from dtofsim.detect.shards import Counts
from dtofsim.labels import wrong_value_mask
from dtofsim.mde import load, relative_from_inverse, sample_at_uv

METHODS = ("depthor++", "robust", "otsu", "sor")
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


def points_of(m: dtofsim.Measurement, frame: dtofsim.Frame, inv: np.ndarray) -> Points:
    pts = m.valid & np.isfinite(m.depth) & (m.depth > 0)
    uv_px = m.uv[pts].astype(np.float64)
    sigma = m.sigma[pts].astype(np.float64)
    return Points(d=m.depth[pts].astype(np.float64), r=relative_from_inverse(sample_at_uv(inv, uv_px)),
                  uv=uv_px / np.array([frame.width, frame.height], np.float64), uv_px=uv_px,
                  sigma=np.where(np.isfinite(sigma), sigma, 0.0),
                  truth=wrong_value_mask(m.valid, m.label)[pts], intrinsics=frame.intrinsics)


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
            p = points_of(m, fr, inv)
            share = p.truth.mean() if p.d.size else 0.0
            if name != "sparse" or SPARSE_RANGE[0] <= share <= SPARSE_RANGE[1]:
                break
        else:
            continue  # no draw of this frame had 2-10 % wrong points
        if p.d.size >= 3:
            out.append(p)
    return out


def predict(p: Points) -> dict[str, np.ndarray]:
    paper = detect_anomalies(p.d, p.r, p.uv)
    return {"depthor++": paper.mask,
            "robust": detect_anomalies(p.d, p.r, p.uv, method="robust", sigma=p.sigma).mask,
            "otsu": paper.score > paper.t_otsu,
            "sor": sor_mask(backproject(p.d, p.uv_px, p.intrinsics))}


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


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--frames", type=int, default=40, help="frames per setting and sensor")
    ap.add_argument("--sensors", nargs="*", default=["l515-30x40", "phone-40x30"])
    ap.add_argument("--width", type=int, default=320)
    ap.add_argument("--height", type=int, default=240)
    ap.add_argument("--spp", type=int, default=4)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--strength", type=float, default=1.0, help="synthetic MDE error strength")
    a = ap.parse_args()
    from dtofsim.renderers.frames import procedural_frame

    t0 = time.perf_counter()
    n_render = a.frames + max(2, round(SPARE_FRAMES * a.frames))
    frames = [procedural_frame(a.seed + i, a.width, a.height, spp=a.spp) for i in range(n_render)]
    print(f"{n_render} procedural frames {a.width}x{a.height} ({a.frames} per setting, the rest spares "
          f"for the sparse setting) rendered in {time.perf_counter() - t0:.1f} s")
    prior = load("synthetic", strength=a.strength)
    invs = [prior.predict(f, np.random.default_rng(np.random.SeedSequence([a.seed, i])))[0]
            for i, f in enumerate(frames)]
    print(f"prior {prior!r}; counts summed over frames; FPR = FP / (FP + TN)")
    summary: dict[tuple[str, str, str], Counts] = {}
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
            for p in pts:
                for method, pred in predict(p).items():
                    counts[method].add(pred, p.truth, np.ones_like(p.truth))
            shares = [p.truth.mean() for p in pts]
            n_pts = sum(p.d.size for p in pts)
            n_wrong = sum(int(p.truth.sum()) for p in pts)
            for j, method in enumerate(METHODS):
                c = counts[method]
                summary[sensor, name, method] = c
                head = (f"{name:<7} {len(pts):>6} {n_pts:>7} {n_wrong:>6} "
                        f"{min(shares):>5.1%}-{max(shares):<5.1%}" if j == 0 else " " * 41)
                print(f"{head}  {method:<9} {c.precision:>9.3f} {c.recall:>7.3f} {c.f1:>6.3f} {c.fpr:>7.4f}",
                      flush=True)
    print("\ngoals for robust (docs/DETECTOR.md §6):")
    for sensor in a.sensors:
        clean = summary[sensor, "clean", "robust"]
        sparse = summary[sensor, "sparse", "robust"]
        f1 = {rate: (summary[sensor, f"ra{rate}", "robust"].f1, summary[sensor, f"ra{rate}", "depthor++"].f1)
              for rate in (5, 15, 30)}
        ok = (clean.fpr <= 0.01, sparse.recall >= 0.6 and sparse.precision >= 0.8,
              all(r >= p for r, p in f1.values()))
        f1_text = ", ".join(f"{rate} % {r:.3f} vs {p:.3f}" for rate, (r, p) in f1.items())
        print(f"  {sensor}: clean FPR {clean.fpr:.4f} (≤ 0.01: {ok[0]}); sparse P {sparse.precision:.3f} "
              f"R {sparse.recall:.3f} (R ≥ 0.6 at P ≥ 0.8: {ok[1]}); paper-regime F1 robust vs depthor++ "
              f"{f1_text} (not below: {ok[2]})")
    n_mean = np.mean([p.d.size for p in timing_frames])
    t = median_cpu_ms({
        "depthor++": lambda p: detect_anomalies(p.d, p.r, p.uv),
        "robust": lambda p: detect_anomalies(p.d, p.r, p.uv, method="robust", sigma=p.sigma),
        "sor": lambda p: sor_mask(backproject(p.d, p.uv_px, p.intrinsics)),
    }, timing_frames)
    print(f"\nCPU time per frame, {a.sensors[0]} clean frames (mean N = {n_mean:.0f} of 1,200 zones), one "
          f"thread, median: depthor++ {t['depthor++']:.2f} ms (float64; otsu shares it), robust "
          f"{t['robust']:.2f} ms ({t['robust'] / t['depthor++']:.2f}x depthor++), sor {t['sor']:.2f} ms")


if __name__ == "__main__":
    main()
