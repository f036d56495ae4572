"""The real-data check of `bench/detect_quality.py`: raw structured-light depth against the other views.

Redwood (`../shared/data/rgbd/open3d-testdata`, PrimeSense, 5 frames of one sequence with camera
poses in `trajectory.log`) has no ground truth, but it has five views of the same static room.
For each frame t:

- the *sensor* is t's raw depth at a 30×40 grid of pixels (zone centres 16 px apart, as a
  30×40 sampled sensor would read them; holes, depth 0, are missing points);
- the *reference* is, per pixel, the median of the other four frames' raw depth, each
  forward-projected into t with the trajectory's camera-to-world poses (nearest surface per
  pixel), where at least two of them see the pixel;
- a point is wrong when it departs from the reference by more than max(3 cm, 5 %), as on the
  physical sets; its context is "edge" when the reference within ±8 px (half a zone) departs from
  the point's reference by more than that tolerance, "hole" when raw depth within ±8 px of it is
  missing (structured light fails along the borders of its holes), else "other";
- priors: the synthetic MDE prior on a Frame of t's RGB and the reference depth (holes filled from
  the nearest pixel), and the exact prior (the reference itself).

What this measures, honestly: disagreement between views of one camera a few centimetres apart.
Errors the five views share (a systematically wrong surface) are invisible to it, and at depth
edges a pixel of reprojection error in the reference also counts as "wrong"; so it is a small
set (a few dozen wrong points in 5,000) of edge instability and hole borders, and a test of
false positives on real geometry and texture, not of glass or mirrors.
"""

from __future__ import annotations

import warnings
from pathlib import Path
from typing import Any

import numpy as np
from detect_physical import ScoredPoints

import dtofsim

ROOT = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "rgbd" / "open3d-testdata"
CAUSES = ("edge", "hole", "other")
PITCH = 16
GRID = (30, 40)


def _poses(path: Path) -> list[np.ndarray]:
    """Camera-to-world 4×4 poses of a Redwood/Open3D `trajectory.log` (a header line, 4 rows)."""
    lines = [ln for ln in path.read_text().splitlines() if ln.strip()]
    return [np.array([[float(v) for v in lines[i + 1 + r].split()] for r in range(4)])
            for i in range(0, len(lines) - 4, 5)]


def _forward(depth: np.ndarray, k: np.ndarray, src_to_dst: np.ndarray) -> np.ndarray:
    """`depth` of one view seen from another (nearest surface per pixel, 0 where none)."""
    h, w = depth.shape
    v, u = np.nonzero(depth > 0)
    z = depth[v, u]
    pts = np.stack([(u - k[0, 2]) / k[0, 0] * z, (v - k[1, 2]) / k[1, 1] * z, z, np.ones_like(z)])
    q = src_to_dst @ pts
    with np.errstate(divide="ignore", invalid="ignore"):
        uu = np.round(q[0] / q[2] * k[0, 0] + k[0, 2])
        vv = np.round(q[1] / q[2] * k[1, 1] + k[1, 2])
    ok = (q[2] > 0) & (uu >= 0) & (uu < w) & (vv >= 0) & (vv < h)
    zb = np.full(h * w, np.inf)
    np.minimum.at(zb, vv[ok].astype(np.int64) * w + uu[ok].astype(np.int64), q[2][ok])
    return np.where(np.isfinite(zb), zb, 0.0).reshape(h, w)


def load_frames(root: Path = ROOT) -> list[tuple[dtofsim.Frame, np.ndarray]]:
    """(frame with raw depth, reference depth) for each Redwood frame; [] when the data is absent."""
    if not (root / "RGBD" / "trajectory.log").is_file():
        return []
    from dtofsim import datasets

    ds = datasets.open("redwood-sample", Path(__file__).resolve().parents[1] / "datasets.toml")
    frames = [ds[i] for i in range(len(ds))]
    poses = _poses(root / "RGBD" / "trajectory.log")
    out = []
    for t, f in enumerate(frames):
        views = np.stack([_forward(frames[s].depth.astype(np.float64), f.intrinsics, np.linalg.inv(poses[t]) @ poses[s])
                          for s in range(len(frames)) if s != t])
        seen = (views > 0).sum(axis=0)
        with warnings.catch_warnings():  # pixels no other view sees: all-NaN, dropped below
            warnings.simplefilter("ignore", RuntimeWarning)
            med = np.nanmedian(np.where(views > 0, views, np.nan), axis=0)
        out.append((f, np.where(seen >= 2, med, 0.0)))
    return out


def real_points(frame: dtofsim.Frame, ref: np.ndarray, inv: np.ndarray) -> ScoredPoints:
    from scipy import ndimage

    from dtofsim.detect.truth import exposable, misleading, wrong_against
    from dtofsim.mde import relative_from_inverse, sample_at_uv

    rows, cols = GRID
    ys, xs = np.mgrid[0:rows, 0:cols]
    ys, xs = (PITCH // 2 + PITCH * ys).ravel(), (PITCH // 2 + PITCH * xs).ravel()
    raw = frame.depth.astype(np.float64)
    d, rf = raw[ys, xs], ref[ys, xs]
    keep = (d > 0) & (rf > 0)
    ys, xs, d, rf = ys[keep], xs[keep], d[keep], rf[keep]
    truth = wrong_against(d, rf)
    half = PITCH // 2
    size = 2 * half + 1
    lo = ndimage.minimum_filter(np.where(ref > 0, ref, np.inf), size)[ys, xs]
    hi = ndimage.maximum_filter(ref, size)[ys, xs]
    tol = np.maximum(0.03, 0.05 * rf)
    edge = (rf - lo > tol) | (hi - rf > tol)
    hole = ndimage.minimum_filter(raw, size)[ys, xs] <= 0
    context = np.where(edge, 0, np.where(hole, 1, 2))
    uv_px = np.stack([xs, ys], axis=1).astype(np.float64)
    r = relative_from_inverse(sample_at_uv(inv, uv_px))
    uv = uv_px / np.array([frame.width, frame.height], np.float64)
    sigma = np.zeros_like(d)
    return ScoredPoints(d=d, r=r, uv=uv, uv_px=uv_px, sigma=sigma, intrinsics=frame.intrinsics, truth=truth,
                      context=context, exposable=exposable(d, r, uv, truth), misleading=misleading(rf, r, uv, truth))


def reference_frame(frame: dtofsim.Frame, ref: np.ndarray) -> dtofsim.Frame:
    """t's RGB with the reference as its depth (unknown pixels from the nearest known one)."""
    from scipy import ndimage

    known = ref > 0
    idx = ndimage.distance_transform_edt(~known, return_distances=False, return_indices=True)
    return frame.with_(depth=ref[tuple(idx)].astype(np.float32), albedo=None, normals=None, material=None)


def score_real(methods: tuple[str, ...], predict: Any, *, strength: float = 1.0, seed: int = 0,
               log: Any = print) -> dict[str, Any]:
    """Counts per prior and method, per context; {} when the data is absent."""
    from dtofsim.mde import load

    pairs = load_frames()
    if not pairs:
        log(f"real-data check skipped: {ROOT} not found (the project's shared data; absent in a user's clone)")
        return {}
    prior = load("synthetic", strength=strength)
    out: dict[str, Any] = {}
    for prior_name in ("synthetic", "exact"):
        per = {m: np.zeros((len(CAUSES), 6), np.int64) for m in methods}  # tp fp fn tn tp_x fn_x
        for t, (frame, ref) in enumerate(pairs):
            rf = reference_frame(frame, ref)
            if prior_name == "exact":
                inv = 1.0 / rf.depth.astype(np.float64)
            else:
                rng = np.random.default_rng(np.random.SeedSequence([seed, t]))
                inv = np.asarray(prior.predict(rf, rng)[0], np.float64)
            p = real_points(frame, ref, inv)
            for m, pred in predict(p).items():
                for j, sel in enumerate((pred & p.truth, pred & ~p.truth, ~pred & p.truth, ~pred & ~p.truth,
                                         pred & p.exposable, ~pred & p.exposable)):
                    per[m][:, j] += np.bincount(p.context[sel], minlength=len(CAUSES))
        out[prior_name] = {m: v.tolist() for m, v in per.items()}
    return out


def print_real(result: dict[str, Any], methods: tuple[str, ...], log: Any = print) -> None:
    if not result:
        return
    for prior_name, per in result.items():
        first = np.asarray(per[methods[0]])
        n_pts, n_wrong = int(first[:, :4].sum()), int(first[:, [0, 2]].sum())
        log(f"\nredwood-sample (5 real PrimeSense frames, 30×40 points, reference = the other 4 views), "
            f"{prior_name} prior: {n_pts} points, {n_wrong} wrong ({n_wrong / max(n_pts, 1):.1%}), "
            f"{int(first[:, 4:].sum())} exposable")
        log(f"  {'method':<10} {'flagged':>7} {'P':>6} {'R':>6} {'Rx':>6} {'FPR':>7}   wrong by context "
            + " ".join(f"{c}" for c in CAUSES))
        for m in methods:
            c = np.asarray(per[m])
            tp, fp, fn, tn, tpx, fnx = (int(v) for v in c.sum(axis=0))
            log(f"  {m:<10} {tp + fp:>7} {_ratio(tp, tp + fp)} {_ratio(tp, tp + fn)} {_ratio(tpx, tpx + fnx)} "
                f"{100 * fp / max(fp + tn, 1):6.2f}%   " + " ".join(f"{int(c[i, 0])}/{int(c[i, 0] + c[i, 2])}"
                                                             for i in range(len(CAUSES))))


def _ratio(a: int, b: int) -> str:
    return f"{a / b:6.3f}" if b else "     -"
