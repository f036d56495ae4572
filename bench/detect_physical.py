"""The physical anomaly sets of `bench/detect_quality.py`: rendered rooms, rendered transients.

Wrong points here come from light transport, not from a realism component: procedural rooms
(`renderers.procedural`: glass, mirrors, dark and glossy objects and wall panels) are path traced
into a `Frame`, each shipped sensor's zones into time histograms with mitransient
(`renderers.zone_transients`: mirrors bounce the laser, glass transmits and reflects part of it,
zone footprints straddle depth edges), and `simulate(..., preset="physical", physics="transient")`
turns them into readings. Truth is the ground-truth surface at each point's pixel
(`dtofsim.detect.truth`, docs/DETECTOR.md §7).

Each room also has a *clean twin*: the same description with every glass, mirror, dark and
glossy material replaced by a mid-grey diffuse one, rendered the same way; its correct points
give the clean-frame false-positive rate.

Renders are cached under `--cache` (default `bench_out/detect_physical/`, git-ignored), one file
per room and variant and one per (room, variant, sensor), keyed by a hash of everything that
changes their bytes (description, size, samples, seeds, profile), so a rerun only simulates and
detects, and a changed room generator or profile re-renders just what changed. Rendering runs in
`--workers` processes, each on one Dr.Jit thread (byte-repeatable renders).
"""

from __future__ import annotations

import copy
import hashlib
import json
import math
import os
from collections.abc import Iterable
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field
from multiprocessing import get_context
from pathlib import Path
from typing import Any

import numpy as np

import dtofsim

CACHE = Path("bench_out/detect_physical")
CACHE_VERSION = 1  # bump when what a cached file means changes
SPECIAL = ("mirror", "glass", "dark", "glossy")
CLEAN_MATERIAL = {"kind": "diffuse", "rgb": [0.5, 0.5, 0.5]}
TRANSIENT_SAMPLES_PER_PIXEL = 16  # film samples per sub-pixel; the zone's spp follows its supersampling


@dataclass(frozen=True)
class RenderSettings:
    width: int = 320
    height: int = 240
    spp: int = 8  # RGB samples per pixel (the prior sees the image)
    transient_per_pixel: int = TRANSIENT_SAMPLES_PER_PIXEL
    time_oversample: int = 4  # film bins per sensor bin: ±bin/8 timing instead of ±bin/2 (transient.py)


@dataclass
class Room:
    """One rendered room (or its clean twin) and its zone transients per sensor."""

    seed: int
    variant: str  # "physical" or "clean"
    frame: dtofsim.Frame
    transients: dict[str, np.ndarray]


def clean_twin(desc: dict[str, Any]) -> dict[str, Any]:
    """The room with every glass, mirror, dark and glossy material made mid-grey diffuse."""
    out = copy.deepcopy(desc)
    for item in [*out["surfaces"], *out["objects"]]:
        if item["material"]["kind"] in SPECIAL:
            item["material"] = dict(CLEAN_MATERIAL)
    return out


def supersample_for(profile: dtofsim.SensorProfile) -> int:
    """Smallest film supersampling ≥ the renderer's default that gives every zone a sub-pixel
    (narrow spots, e.g. l515-30x40's fill factor 0.1, need more)."""
    from dtofsim.renderers.transient import SUPERSAMPLE, zone_index

    z = profile.zones
    for ss in range(SUPERSAMPLE, 65):
        try:
            zone_index(z.rows, z.cols, float(z.fov_deg[0]), float(z.fov_deg[1]), ss, float(z.fill_factor))
        except ValueError:
            continue
        return ss
    raise ValueError(f"{profile.name}: no supersampling up to 64 covers every zone")


def _key(*parts: Any) -> str:
    blob = json.dumps([CACHE_VERSION, *parts], sort_keys=True, default=str).encode()
    return hashlib.sha256(blob).hexdigest()[:20]


def _atomic_savez(path: Path, **arrays: Any) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    with open(tmp, "wb") as f:
        np.savez_compressed(f, **arrays)
    os.replace(tmp, path)


def _frame_arrays(frame: dtofsim.Frame) -> dict[str, Any]:
    return dict(rgb=frame.rgb, depth=frame.depth, intrinsics=frame.intrinsics, albedo=frame.albedo,
                normals=frame.normals, material=frame.material,
                meta=np.array(json.dumps({"source": frame.source, "scene": frame.scene})))


def _frame_from(z: Any) -> dtofsim.Frame:
    meta = json.loads(str(z["meta"]))
    return dtofsim.Frame(rgb=z["rgb"], depth=z["depth"], intrinsics=z["intrinsics"], albedo=z["albedo"],
                         normals=z["normals"], material=z["material"], source=meta["source"], scene=meta["scene"])


def _description(seed: int, variant: str) -> dict[str, Any]:
    from dtofsim.renderers.procedural import describe_room

    desc = describe_room(seed)
    return clean_twin(desc) if variant == "clean" else desc


def _paths(cache: Path, seed: int, variant: str, sensors: Iterable[str], rs: RenderSettings):
    desc = _description(seed, variant)
    fkey = _key("frame", desc, rs.width, rs.height, rs.spp, seed)
    tr = {}
    for name in sensors:
        prof = dtofsim.load_profile(name)
        tr[name] = cache / f"tr-{_key('transient', fkey, prof.sha256, rs.transient_per_pixel, rs.time_oversample)}.npz"
    return desc, cache / f"frame-{fkey}.npz", tr


def _render_one(job: tuple[Path, int, str, tuple[str, ...], RenderSettings]) -> str:
    """Render whatever of one (room, variant) is not cached yet (runs in a worker process)."""
    cache, seed, variant, sensors, rs = job
    from dtofsim.renderers import set_thread_count, use_variant, zone_transients
    from dtofsim.renderers.frames import frame_from_scene, procedural_camera
    from dtofsim.renderers.procedural import build_scene

    set_thread_count(1)
    desc, fpath, tpaths = _paths(cache, seed, variant, sensors, rs)
    if fpath.exists():
        frame = _frame_from(np.load(fpath, allow_pickle=False))
    else:
        use_variant(None)
        frame = frame_from_scene(build_scene(desc), procedural_camera(desc, rs.width, rs.height), spp=rs.spp,
                                 seed=seed, units_to_m=1.0, source=f"procedural:{seed}:{variant}",
                                 description=desc)
        _atomic_savez(fpath, **_frame_arrays(frame))
    for i, name in enumerate(sensors):
        if tpaths[name].exists():
            continue
        prof = dtofsim.load_profile(name)
        ss = supersample_for(prof)
        render_seed = int(np.random.SeedSequence([seed, i, variant == "clean"]).generate_state(1)[0])
        tr = zone_transients(frame.scene, prof, spp=rs.transient_per_pixel * ss * ss, seed=render_seed,
                             width=frame.width, height=frame.height, intrinsics=frame.intrinsics, supersample=ss,
                             time_oversample=rs.time_oversample)
        _atomic_savez(tpaths[name], transients=tr)
    return f"{variant} room {seed}"


def load_frames(seeds: Iterable[int], *, cache: Path = CACHE, workers: int = 2,
                settings: RenderSettings | None = None, log: Any = print) -> list[dtofsim.Frame]:
    """The procedural rooms' frames alone (no transients), rendered where the cache lacks them."""
    return [room.frame for room in load_rooms(seeds, (), cache=cache, workers=workers, settings=settings,
                                              log=log, variants=("physical",))]


def load_rooms(seeds: Iterable[int], sensors: Iterable[str], *, cache: Path = CACHE, workers: int = 2,
               settings: RenderSettings | None = None, log: Any = print,
               variants: tuple[str, ...] = ("physical", "clean")) -> list[Room]:
    """Every (seed, variant) room with its transients, rendering what the cache lacks."""
    rs = settings or RenderSettings()
    sensors = tuple(sensors)
    seeds = [int(s) for s in seeds]
    jobs = []
    for seed in seeds:
        for variant in variants:
            _, fpath, tpaths = _paths(cache, seed, variant, sensors, rs)
            if not (fpath.exists() and all(p.exists() for p in tpaths.values())):
                jobs.append((cache, int(seed), variant, sensors, rs))
    if jobs:
        log(f"rendering {len(jobs)} rooms/twins into {cache} ({workers} workers; cached for the next run)")
        if workers > 1 and len(jobs) > 1:
            with ProcessPoolExecutor(min(workers, len(jobs)), mp_context=get_context("spawn")) as pool:
                for done in pool.map(_render_one, jobs):
                    log(f"  {done}")
        else:
            for job in jobs:
                log(f"  {_render_one(job)}")
    rooms = []
    for seed in seeds:
        for variant in variants:
            _, fpath, tpaths = _paths(cache, seed, variant, sensors, rs)
            frame = _frame_from(np.load(fpath, allow_pickle=False))
            rooms.append(Room(int(seed), variant, frame,
                              {name: np.load(p, allow_pickle=False)["transients"] for name, p in tpaths.items()}))
    return rooms


def zone_pitch_px(profile: dtofsim.SensorProfile, frame: dtofsim.Frame) -> float:
    """The zone pitch in the RGB image, pixels (horizontal)."""
    return float(frame.intrinsics[0, 0] * math.radians(float(profile.fov_deg[0]) / profile.cols))


# ---------------------------------------------------------------------------------------------
# Scoring the detectors on the rendered rooms

PRIORS = ("synthetic", "exact")
"""The synthetic MDE prior (`dtofsim.mde.load("synthetic")`, through its public API, so the bench
follows whatever that prior becomes) and the exact one (the inverse GT depth)."""


@dataclass
class ScoredPoints:
    """One frame's points as the detectors receive them, with their ground truth (docs/DETECTOR.md
    §8); the physical and the real sets both produce these."""

    d: np.ndarray
    r: np.ndarray
    uv: np.ndarray
    uv_px: np.ndarray
    sigma: np.ndarray
    intrinsics: np.ndarray
    truth: np.ndarray  # wrong against the GT surface at the point's pixel
    context: np.ndarray  # index into the set's causes (truth.CAUSES for the physical set)
    exposable: np.ndarray
    misleading: np.ndarray  # correct points where the prior is wrong (truth.misleading)


def exact_inverse(frame: dtofsim.Frame) -> np.ndarray:
    """The exact prior: 1 / GT depth (unknown pixels take their nearest known one)."""
    from scipy import ndimage

    depth = frame.depth.astype(np.float64)
    known = depth > 0
    if not known.all():
        idx = ndimage.distance_transform_edt(~known, return_distances=False, return_indices=True)
        depth = depth[tuple(idx)]
    return 1.0 / depth


def prior_inverse(prior_name: str, room: Room, prior: Any, seed: int) -> np.ndarray:
    if prior_name == "exact":
        return exact_inverse(room.frame)
    rng = np.random.default_rng(np.random.SeedSequence([seed, room.seed, room.variant == "clean"]))
    return np.asarray(prior.predict(room.frame, rng)[0], np.float64)


def physical_points(room: Room, sensor: str, inv: np.ndarray, seed: int) -> ScoredPoints | None:
    """Simulate `sensor` on the room's transients and attach the ground truth to its points."""
    from dtofsim.detect.truth import exposable, misleading, point_truth
    from dtofsim.mde import relative_from_inverse, sample_at_uv

    prof = dtofsim.load_profile(sensor)
    m = dtofsim.simulate(room.frame, prof, seed=seed, sample_id=room.seed, preset="physical",
                         physics="transient", transients=room.transients[sensor], keep_histogram=False)
    pt = point_truth(m, room.frame, prof)
    keep = pt.known
    if keep.sum() < 3:
        return None
    zone = pt.zone[keep]
    uv_px = m.uv.reshape(-1, 2)[zone].astype(np.float64)
    sigma = np.nan_to_num(m.sigma.reshape(-1)[zone].astype(np.float64), nan=0.0)
    r = relative_from_inverse(sample_at_uv(inv, uv_px))
    uv = uv_px / np.array([room.frame.width, room.frame.height], np.float64)
    d = pt.depth_m[keep]
    truth = pt.wrong[keep]
    return ScoredPoints(d=d, r=r, uv=uv, uv_px=uv_px, sigma=sigma, intrinsics=room.frame.intrinsics, truth=truth,
                      context=pt.context[keep], exposable=exposable(d, r, uv, truth, sigma),
                      misleading=misleading(pt.gt_m[keep], r, uv, truth))


@dataclass
class Tally:
    """Counts of one (sensor, prior, method) over the frames, per context (truth.CAUSES)."""

    tp: np.ndarray
    fp: np.ndarray
    fn: np.ndarray
    tn: np.ndarray
    tp_exp: np.ndarray
    fn_exp: np.ndarray
    clean_fp: int = 0
    clean_tn: int = 0
    fp_misled: int = 0  # false positives on misleading points (rooms and twins)
    misled: int = 0
    rooms: list[tuple[int, int, int, int]] = field(default_factory=list)  # per room: tp, fp, tp_exp, fn_exp

    @classmethod
    def empty(cls, n: int) -> Tally:
        z = np.zeros(n, np.int64)
        return cls(z.copy(), z.copy(), z.copy(), z.copy(), z.copy(), z.copy())

    def add(self, pred: np.ndarray, p: ScoredPoints) -> None:
        n = self.tp.size
        for arr, sel in ((self.tp, pred & p.truth), (self.fp, pred & ~p.truth), (self.fn, ~pred & p.truth),
                         (self.tn, ~pred & ~p.truth), (self.tp_exp, pred & p.exposable),
                         (self.fn_exp, ~pred & p.exposable)):
            arr += np.bincount(p.context[sel], minlength=n)
        self._add_misled(pred, p)
        self.rooms.append((int((pred & p.truth).sum()), int((pred & ~p.truth).sum()), int((pred & p.exposable).sum()),
                           int((~pred & p.exposable).sum())))

    def room_intervals(self, reps: int = 2000, level: float = 0.9) -> dict[str, tuple[float, float]]:
        """Percentile intervals of precision and recall over exposable points, rooms resampled with
        replacement (the room is the unit: its points share one layout and one prior draw)."""
        counts = np.asarray(self.rooms, np.float64).reshape(-1, 4)
        if counts.shape[0] < 2:
            return {}
        rng = np.random.default_rng(np.random.SeedSequence([0, counts.shape[0]]))
        tot = counts[rng.integers(0, counts.shape[0], (reps, counts.shape[0]))].sum(axis=1)
        with np.errstate(invalid="ignore", divide="ignore"):
            prec = tot[:, 0] / (tot[:, 0] + tot[:, 1])
            rec = tot[:, 2] / (tot[:, 2] + tot[:, 3])
        q = ((1 - level) / 2, (1 + level) / 2)
        return {name: tuple(float(x) for x in np.nanquantile(v, q)) if np.isfinite(v).any() else (math.nan, math.nan)
                for name, v in (("precision", prec), ("recall_exposable", rec))}

    def add_clean(self, pred: np.ndarray, p: ScoredPoints) -> None:
        self.clean_fp += int((pred & ~p.truth).sum())
        self.clean_tn += int((~pred & ~p.truth).sum())
        self._add_misled(pred, p)

    def _add_misled(self, pred: np.ndarray, p: ScoredPoints) -> None:
        self.fp_misled += int((pred & p.misleading).sum())
        self.misled += int(p.misleading.sum())

    @property
    def fp_total(self) -> int:
        return int(self.fp.sum()) + self.clean_fp

    def scores(self, sel: slice | int = slice(None)) -> dict[str, float]:
        tp, fp, fn, tn = (int(np.sum(a[sel])) for a in (self.tp, self.fp, self.fn, self.tn))
        tpx, fnx = int(np.sum(self.tp_exp[sel])), int(np.sum(self.fn_exp[sel]))
        nan = float("nan")
        return dict(points=tp + fp + fn + tn, wrong=tp + fn, exposable=tpx + fnx, flagged=tp + fp,
                    precision=tp / (tp + fp) if tp + fp else nan, recall=tp / (tp + fn) if tp + fn else nan,
                    recall_exposable=tpx / (tpx + fnx) if tpx + fnx else nan,
                    fpr=fp / (fp + tn) if fp + tn else nan)

    @property
    def clean_fpr(self) -> float:
        total = self.clean_fp + self.clean_tn
        return self.clean_fp / total if total else float("nan")


def score_physical(rooms: list[Room], sensors: Iterable[str], methods: Iterable[str], predict: Any, *,
                   strength: float = 1.0, seed: int = 0) -> dict[tuple[str, str, str], Tally]:
    """Tallies per (sensor, prior, method); `predict(points) -> {method: mask}`."""
    from dtofsim.detect.truth import CAUSES
    from dtofsim.mde import load

    methods = tuple(methods)
    synthetic = load("synthetic", strength=strength)
    out = {(s, pr, m): Tally.empty(len(CAUSES)) for s in sensors for pr in PRIORS for m in methods}
    for room in rooms:
        for prior_name in PRIORS:
            inv = prior_inverse(prior_name, room, synthetic, seed)
            for sensor in sensors:
                p = physical_points(room, sensor, inv, seed)
                if p is None:
                    continue
                for method, pred in predict(p).items():
                    t = out[sensor, prior_name, method]
                    if room.variant == "clean":
                        t.add_clean(pred, p)
                    else:
                        t.add(pred, p)
    return out


def print_physical(tallies: dict[tuple[str, str, str], Tally], sensors: Iterable[str], methods: Iterable[str],
                   log: Any = print) -> None:
    """Per sensor and prior: the causes' shares, then per method P / R / R over exposable points."""
    from dtofsim.detect.truth import CAUSES

    methods = tuple(methods)
    for sensor in sensors:
        for prior in PRIORS:
            first = tallies[sensor, prior, methods[0]]
            total = first.scores()
            log(f"\n{sensor}, {prior} prior: {total['points']} points in the physical rooms, "
                f"{total['wrong']} wrong ({total['wrong'] / max(total['points'], 1):.1%}), "
                f"{total['exposable']} of them exposable by this prior; clean twins "
                f"{first.clean_fp + first.clean_tn} correct points")
            head = f"  {'cause':<9} {'points':>6} {'wrong':>6} {'expos':>6}"
            log(head + "".join(f" | {m[:9]:>9}  P     R     Rx " for m in methods))
            rows = [(c, i) for i, c in enumerate(CAUSES)] + [("all", slice(None))]
            for cause, sel in rows:
                sc0 = first.scores(sel)
                if not sc0["points"]:
                    continue
                line = f"  {cause:<9} {sc0['points']:>6} {sc0['wrong']:>6} {sc0['exposable']:>6}"
                for m in methods:
                    sc = tallies[sensor, prior, m].scores(sel)
                    line += f" | {sc['flagged']:>5} {_f(sc['precision'])} {_f(sc['recall'])} {_f(sc['recall_exposable'])}"
                log(line)
            log(f"  {'FPR':<9} {'':>20}" + "".join(
                f" | phys {_pct(tallies[sensor, prior, m].scores()['fpr'])} clean {_pct(tallies[sensor, prior, m].clean_fpr)}"
                for m in methods))
            log(f"  {'misled':<9} {first.misled:>20}" + "".join(
                f" | FP there {tallies[sensor, prior, m].fp_misled:>5} of {tallies[sensor, prior, m].fp_total:>5}  "
                for m in methods))


def _f(x: float) -> str:
    return "  -  " if x != x else f"{x:5.3f}"


def _pct(x: float) -> str:
    return "  -  " if x != x else f"{100 * x:4.2f}%"
