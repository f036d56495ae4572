"""Detection quality at random-anomaly rates 0 / 5 / 15 / 30 % (DEPTHOR++ §III-C vs baselines).

    python bench/detect_quality.py [--frames 8] [--sensor l515-30x40] [--width 320 --height 240]

Data: procedural rooms (`dtofsim.renderers.frames.procedural_frame`, path traced), simulated with
`dtofsim.simulate(frame, profile, seed, preset="physical", components={"ra"})`, the profile's
`realism.ra.noise_fraction` set to the rate (0 % runs no `ra` at all: clean data, where the
only wrong points are the physical model's own, e.g. mixed edge returns). Prior: the synthetic
MDE (`dtofsim.mde.synthetic`, strength 1). Positives: zone_valid & label != 0.

Methods on the same points:
- none: flag nothing;
- otsu: A > Otsu(A), no Spearman gate (the paper's "raw Otsu");
- gated: the paper's detector (`detect_anomalies`);
- sor: statistical outlier removal on the back-projected 3D points, as PCL / Open3D do
  (mean distance to the k = 20 nearest neighbours > mean + 2.0·std over all points; Open3D's
  `remove_statistical_outlier(nb_neighbors=20, std_ratio=2.0)`), with scipy's cKDTree.
Counts are summed over all frames (micro average); FPR = FP / (FP + TN).
"""

from __future__ import annotations

import argparse
import time

import numpy as np
from scipy.spatial import cKDTree

import dtofsim
from dtofsim.detect.method import detect_anomalies
from dtofsim.detect.shards import Counts
from dtofsim.labels import wrong_value_mask
from dtofsim.mde import load, relative_from_inverse, sample_at_uv

RATES = (0.0, 0.05, 0.15, 0.30)
METHODS = ("none", "otsu", "gated", "sor")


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


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--frames", type=int, default=8)
    ap.add_argument("--sensor", default="l515-30x40")
    ap.add_argument("--width", type=int, default=320)
    ap.add_argument("--height", type=int, default=240)
    ap.add_argument("--spp", type=int, default=4)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--strength", type=float, default=1.0, help="synthetic MDE error strength")
    a = ap.parse_args()
    from dtofsim.renderers.frames import procedural_frame

    t0 = time.perf_counter()
    frames = [procedural_frame(a.seed + i, a.width, a.height, spp=a.spp) for i in range(a.frames)]
    print(f"{a.frames} procedural frames {a.width}x{a.height} rendered in {time.perf_counter() - t0:.1f} s")
    prior = load("synthetic", strength=a.strength)
    invs = [prior.predict(f, np.random.default_rng(np.random.SeedSequence([a.seed, i])))[0]
            for i, f in enumerate(frames)]
    base = dtofsim.load_profile(a.sensor)
    print(f"sensor {a.sensor}, prior {prior!r}")
    print(f"{'rate':>5} {'method':<6} {'points':>7} {'wrong':>6} {'precision':>9} {'recall':>7} {'F1':>6} {'FPR':>7}  gate")
    for rate in RATES:
        prof = base.replace(realism__ra__noise_fraction=rate)
        comps = {"ra"} if rate > 0 else set()
        counts = {m: Counts() for m in METHODS}
        gammas = []
        for i, (fr, inv) in enumerate(zip(frames, invs, strict=True)):
            m = dtofsim.simulate(fr, prof, seed=a.seed, sample_id=i, preset="physical", components=comps,
                                 keep_histogram=False)
            pts = m.valid & np.isfinite(m.depth) & (m.depth > 0)
            if pts.sum() < 3:
                continue
            d = m.depth[pts].astype(np.float64)
            uv_px = m.uv[pts].astype(np.float64)
            truth = wrong_value_mask(m.valid, m.label)[pts]
            r = relative_from_inverse(sample_at_uv(inv, uv_px))
            uv = uv_px / np.array([fr.width, fr.height], np.float64)
            res = detect_anomalies(d, r, uv)
            gammas.append(res.spearman)
            preds = {
                "none": np.zeros_like(truth),
                "otsu": res.score > res.t_otsu,
                "gated": res.mask,
                "sor": sor_mask(backproject(d, uv_px, fr.intrinsics)),
            }
            everything = np.ones_like(truth)
            for name, pred in preds.items():
                counts[name].add(pred, truth, everything)
        for name in METHODS:
            c = counts[name]
            gate = f"median γ {np.median(gammas):.3f}" if name == "gated" else ""
            print(f"{rate:>5.0%} {name:<6} {c.tp + c.fp + c.fn + c.tn:>7} {c.tp + c.fn:>6} {c.precision:>9.3f} "
                  f"{c.recall:>7.3f} {c.f1:>6.3f} {c.fpr:>7.4f}  {gate}")


if __name__ == "__main__":
    main()
