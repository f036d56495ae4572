"""Speed and memory of the anomaly detector against the paper's N×N formulation, same run.

`method="robust"` (docs/DETECTOR.md §6) and `method="span"` (§7, the pipelines' default) are
timed beside it against the exact float64 numba configuration of the paper's detector on the same
points: calls interleaved, median *thread CPU time* (time.thread_time), so other load on a shared
machine does not tilt the ratio.

    python bench/detect.py                # N = 1,200 and 5,000 vs naive; N = 100,000 in a subprocess
    python bench/detect.py --large 0      # skip the large run
    python bench/detect.py --child N CFG  # (internal) one large run, prints seconds and peak RSS
    python bench/detect.py --kernel-baseline main   # also: the region kernel against git REF's, interleaved
    python bench/detect.py --large 0 --issue-baseline   # also: issue 22's speed goals as ratios to its day's code

Single-core figures: OMP/MKL/OpenBLAS threads and torch threads are set to 1 before imports.
The naive formulation builds N×N float64 matrices (80 GB at N = 100,000), so it runs only at the
shared sizes, where the speed-up ratio and the largest difference are printed.
"""

from __future__ import annotations

import os

for _v in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS", "NUMEXPR_NUM_THREADS"):
    os.environ[_v] = "1"

import argparse
import json
import resource
import subprocess
import sys
import time

import numpy as np

from dtofsim.detect.method import (
    detect_anomalies,
    gated_threshold,
    otsu_threshold,
    spearman_rank,
    topk_threshold,
)

CONFIGS = {
    "numba-f64": dict(backend="numba", dtype="float64"),
    "numba-f64-2thr": dict(backend="numba", dtype="float64", threads=2),
    "numba-f32": dict(backend="numba", dtype="float32"),
    "numpy-f64": dict(backend="numpy", dtype="float64"),
    "numpy-f32": dict(backend="numpy", dtype="float32"),
    "torch-f64": dict(backend="torch", device="cpu", dtype="float64"),
    "torch-f32": dict(backend="torch", device="cpu", dtype="float32"),
    "numpy-f64-2thr": dict(backend="numpy", dtype="float64", threads=2),
    "numpy-f32-2thr": dict(backend="numpy", dtype="float32", threads=2),
    "torch-f64-2thr": dict(backend="torch", device="cpu", dtype="float64"),
    "torch-f32-2thr": dict(backend="torch", device="cpu", dtype="float32"),
    "robust": dict(method="robust"),
    "span": dict(method="span"),
}


def points(n: int, seed: int = 0):
    rng = np.random.default_rng(np.random.SeedSequence([seed, n]))
    uv = rng.uniform(0, 1, (n, 2))
    d = 1.0 + 2.0 * uv[:, 0] + 0.5 * np.sin(6 * uv[:, 1])
    r = 1.0 / (0.7 / d * (1 + 0.02 * rng.standard_normal(n)) + 0.05)
    bad = rng.random(n) < 0.1
    d[bad] = rng.uniform(0.2, 4.0, bad.sum())
    return d, r, uv


def naive(d, r, uv, delta=0.5, alpha=15.0, eps=1e-6, p=0.04):
    """The paper's N×N formulation (plus the same threshold steps)."""
    n = len(d)
    g = np.tanh(np.abs(np.sign(d[:, None] - d).sum(1) / n - np.sign(r[:, None] - r).sum(1) / n) / delta)
    v_abs = np.abs(d[:, None] - d) / (d[:, None] + d + eps)
    v_rel = np.abs(r[:, None] - r) / (r[:, None] + r + eps)
    w = np.exp(-alpha * np.sqrt(((uv[:, None, :] - uv[None]) ** 2).sum(-1)))
    a = (w * np.abs(v_abs - v_rel)).sum(1) / n + g
    t, _ = gated_threshold(spearman_rank(d, r), otsu_threshold(a), topk_threshold(a, p))
    return a, a > t


def timeit(fn, min_time=1.0, max_reps=200):
    fn()
    times = []
    t_end = time.perf_counter() + min_time
    while len(times) < max_reps and (time.perf_counter() < t_end or len(times) < 3):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return float(np.median(times))


def cpu_pair(fa, fb, reps: int = 60) -> tuple[float, float]:
    """Median thread CPU seconds of fa and fb, called alternately (warm-up call first)."""
    fa()
    fb()
    ta, tb = [], []
    for _ in range(reps):
        for fn, out in ((fa, ta), (fb, tb)):
            t0 = time.thread_time()
            fn()
            out.append(time.thread_time() - t0)
    return float(np.median(ta)), float(np.median(tb))


def peak_rss_bytes() -> int:
    """This process's peak RSS. Linux's VmHWM starts afresh at exec; ru_maxrss keeps the high-water
    mark of the parent at fork (here: the parent's N×N matrices), so it is only the fallback."""
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith("VmHWM:"):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024


def kernel_baseline(ref: str, sizes: list[int]) -> None:
    """The float64 region kernel (`dtofsim.detect.kernel.region_sums`, serial) against the one in
    git `ref`, same points, calls interleaved, median thread CPU time."""
    import importlib.util
    import tempfile
    from pathlib import Path

    from dtofsim.detect import kernel

    src = subprocess.run(["git", "show", f"{ref}:dtofsim/detect/kernel.py"], capture_output=True, text=True,
                         check=True, cwd=Path(__file__).resolve().parents[1]).stdout
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "kernel_baseline.py"
        path.write_text(src)
        spec = importlib.util.spec_from_file_location("kernel_baseline", path)
        assert spec is not None and spec.loader is not None
        old = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(old)
        for n in sizes:
            d, r, uv = points(n)
            args = (d, r, uv, 15.0, 1e-6)
            t_old, t_new = cpu_pair(lambda a=args: old.region_sums(*a), lambda a=args: kernel.region_sums(*a))
            diff = float(np.max(np.abs(kernel.region_sums(*args) - old.region_sums(*args)) / old.region_sums(*args)))
            print(f"{n:>7} region kernel f64  CPU {t_new * 1e3:.2f} ms vs {ref}'s {t_old * 1e3:.2f} ms, interleaved: "
                  f"{t_new / t_old:.2f}x (max relative difference {diff:.1e})", flush=True)


# Run in a fresh interpreter with another tree first on sys.path: median thread CPU ms of REPS calls.
_TREE_TIMER = """
import os, sys, time
for v in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS", "NUMEXPR_NUM_THREADS"):
    os.environ[v] = "1"
tree, cfg, pts, reps = sys.argv[1], sys.argv[2], sys.argv[3], int(sys.argv[4])
sys.path.insert(0, tree)
import numpy as np
from dtofsim.detect.method import detect_anomalies
assert os.path.dirname(os.path.dirname(os.path.dirname(sys.modules["dtofsim.detect.method"].__file__))) == tree
with np.load(pts) as z:
    d, r, uv = z["d"], z["r"], z["uv"]  # read once: an NpzFile reads from the archive on every access
kw = dict(backend="numba", dtype="float64") if cfg == "depthor++" else dict(method=cfg)
for _ in range(5):
    detect_anomalies(d, r, uv, **kw)
ts = []
for _ in range(reps):
    t = time.thread_time()
    detect_anomalies(d, r, uv, **kw)
    ts.append(time.thread_time() - t)
print(float(np.median(ts)) * 1e3)
"""

# The goals of issue 22 §2 at N = 1,200, one core: ≤ 2 ms for the default method and for the
# paper's detector in float64, where the paper's detector then took 5.8 ms on the issue's machine.
ISSUE_22_PAPER_MS = 5.8
ISSUE_22_GOAL_MS = 2.0
ISSUE_22_REF = "d5d88c3^1"  # main before the detector work of issue 22 merged


def issue_baseline(ref: str, n: int, rounds: int = 5, reps: int = 150) -> None:
    """Whole `detect_anomalies` calls of git `ref`'s tree (the paper's detector in float64 numba)
    against today's paper detector and default method, same points, fresh interpreters taking
    turns; the goals judged as ratios to `ref`'s paper detector."""
    import statistics
    import tempfile
    from pathlib import Path

    from dtofsim.detect.method import DEFAULT_METHOD

    root = Path(__file__).resolve().parents[1]
    with tempfile.TemporaryDirectory() as tmp:
        old = Path(tmp) / "ref"
        old.mkdir()
        got = subprocess.run(["git", "archive", ref, "dtofsim"], capture_output=True, cwd=root)
        if got.returncode != 0:
            raise SystemExit(f"bench/detect.py --issue-baseline {ref}: git archive failed in {root}: "
                             f"{got.stderr.decode(errors='replace').strip()}")
        archive = got.stdout
        subprocess.run(["tar", "-x", "-C", str(old)], input=archive, check=True)
        pts = Path(tmp) / "points.npz"
        d, r, uv = points(n)
        np.savez(pts, d=d, r=r, uv=uv)
        runs = [("ref", str(old), "depthor++"), ("today", str(root), "depthor++"), ("today", str(root), DEFAULT_METHOD)]
        ms: dict[int, list[float]] = {k: [] for k in range(len(runs))}
        for _ in range(rounds):
            for k, (_, tree, cfg) in enumerate(runs):
                out = subprocess.run([sys.executable, "-c", _TREE_TIMER, tree, cfg, str(pts), str(reps)],
                                     capture_output=True, text=True, check=True)
                ms[k].append(float(out.stdout.strip().splitlines()[-1]))
    med = {k: statistics.median(v) for k, v in ms.items()}
    goal = ISSUE_22_GOAL_MS / ISSUE_22_PAPER_MS
    print(f"{n:>7} issue 22 speed goals as ratios to {ref}'s paper detector ({med[0]:.2f} ms CPU here; "
          f"{ISSUE_22_PAPER_MS} ms on the issue's machine, goal {ISSUE_22_GOAL_MS} ms = {goal:.3f}x), "
          f"{rounds} rounds of {reps} calls:", flush=True)
    for k, label in ((1, "depthor++ float64"), (2, f"{DEFAULT_METHOD} (default)")):
        ratio = med[k] / med[0]
        verdict = "met" if ratio <= goal else "not met"
        print(f"{n:>7}   {label:<20} CPU {med[k]:.2f} ms: {ratio:.3f}x of {ref}'s -> "
              f"{ratio * ISSUE_22_PAPER_MS:.2f} ms on the issue's machine: {verdict}", flush=True)


def child(n: int, cfg: str) -> None:
    import torch

    torch.set_num_threads(2 if cfg.endswith("2thr") else 1)
    d, r, uv = points(n)
    t0, c0 = time.perf_counter(), time.process_time()
    res = detect_anomalies(d, r, uv, **CONFIGS[cfg])
    dt, cpu = time.perf_counter() - t0, time.process_time() - c0
    rss = peak_rss_bytes()
    print(json.dumps(dict(n=n, cfg=cfg, seconds=dt, cpu_seconds=cpu, peak_rss_bytes=rss,
                          anomalies=int(res.mask.sum()))))


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--sizes", type=int, nargs="*", default=[1200, 5000])
    ap.add_argument("--large", type=int, default=100_000)
    ap.add_argument("--large-configs", nargs="*", default=["numba-f64", "numba-f64-2thr", "numpy-f32-2thr", "robust", "span"])
    ap.add_argument("--child", nargs=2, metavar=("N", "CFG"))
    ap.add_argument("--kernel-baseline", metavar="REF", help="also time the region kernel of git REF")
    ap.add_argument("--issue-baseline", metavar="REF", nargs="?", const=ISSUE_22_REF,
                    help=f"also judge issue 22's speed goals as ratios to git REF's paper detector "
                         f"(default {ISSUE_22_REF}, main when the issue was filed)")
    a = ap.parse_args()
    if a.child:
        child(int(a.child[0]), a.child[1])
        return
    import torch

    torch.set_num_threads(1)
    print("single core (threads = 1) unless the config says 2thr; median wall time")
    print(f"{'N':>7} {'config':<16} {'ms':>10} {'naive ms':>10} {'speed-up':>9} {'max |ΔA|':>10} {'masks equal':>11}")
    for n in a.sizes:
        d, r, uv = points(n)
        ref_a, ref_m = naive(d, r, uv)
        t_naive = timeit(lambda d=d, r=r, uv=uv: naive(d, r, uv), max_reps=20)
        for cfg in ("numba-f64", "numba-f32", "numpy-f64", "numpy-f32", "torch-f64", "torch-f32"):
            kw = CONFIGS[cfg]
            res = detect_anomalies(d, r, uv, **kw)
            t = timeit(lambda kw=kw, d=d, r=r, uv=uv: detect_anomalies(d, r, uv, **kw))
            diff = float(np.abs(res.score - ref_a).max())
            print(f"{n:>7} {cfg:<16} {t * 1e3:>10.2f} {t_naive * 1e3:>10.2f} {t_naive / t:>8.1f}x "
                  f"{diff:>10.2e} {str(bool((res.mask == ref_m).all())):>11}", flush=True)
        for method in ("robust", "span"):
            c64, cm = cpu_pair(lambda d=d, r=r, uv=uv: detect_anomalies(d, r, uv, **CONFIGS["numba-f64"]),
                               lambda d=d, r=r, uv=uv, m=method: detect_anomalies(d, r, uv, method=m))
            print(f"{n:>7} {method:<16} CPU {cm * 1e3:.2f} ms vs numba-f64 CPU {c64 * 1e3:.2f} ms, interleaved: "
                  f"{cm / c64:.2f}x (another method: no |ΔA|)", flush=True)
    if a.kernel_baseline:
        kernel_baseline(a.kernel_baseline, a.sizes)
    if a.issue_baseline:
        issue_baseline(a.issue_baseline, 1200)
    if a.large:
        for cfg in a.large_configs:
            out = subprocess.run([sys.executable, __file__, "--child", str(a.large), cfg],
                                 capture_output=True, text=True, check=True)
            rec = json.loads(out.stdout.strip().splitlines()[-1])
            print(f"{a.large:>7} {cfg:<16} {rec['seconds']:>9.1f} s (CPU {rec['cpu_seconds']:.1f} s)  peak RSS {rec['peak_rss_bytes'] / 2**20:.0f} MiB "
                  f"(whole process incl. numpy/torch imports); naive would need {8 * a.large**2 / 1e9:.0f} GB per N×N matrix", flush=True)


if __name__ == "__main__":
    main()
