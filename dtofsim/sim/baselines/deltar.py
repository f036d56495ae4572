"""Deltar's L5 simulation (Li et al., "DELTAR: Depth Estimation from a Light-weight ToF Sensor
and RGB Image", ECCV 2022, §4 / supplementary; docs/BASELINES.md §1–2), re-implemented after the
authors' public code (github.com/zju3dv/deltar: `src/utils/dataloader.py`, `get_hist_parallel`; the
training augmentation in `src/dataloader/nyu.py`, `DataLoadPreprocess.__getitem__`; training
settings from `configs/train_nyu.txt`). Our own code; none of theirs is copied.

Each zone is a square block of RGB pixels (evaluation: 8×8 blocks of 56 px centred in 640×480).
The sensor is modelled as the histogram of the GT depth inside the block (4 cm bins over the
range; 100 bins over 0–4 m for the L5); bin 0 is dropped, a floor of 20 counts is subtracted, and
the contiguous run of non-empty bins with the largest mass is kept. The zone reports that run's
mean and standard deviation (from bin centres); it is valid if any mass is left.

Generalisation to other profiles: the block pitch is min(H / rows, W / cols) px (60 px for 8×8 at
640×480) and the block side is 56/60 of it, centred; the floor scales with the block area
(20 counts per 56² px) so that it stays the same share of a block. Depth is planar (Deltar
histograms the depth map as stored); beyond `range.max_m` a pixel falls outside the histogram.

Training setting (`deltar-train`, `configs/train_nyu.txt`): the network sees random 416×544 crops
with `train_zone_num` = 6, i.e. 6×6 contiguous blocks of 64 px centred in the crop (no random
offset: `train_zone_random_offset` = 0), the floor of 20 counts per 64-px block, and a zone drop
that draws `int(0.34·n)` of the n valid zones *with replacement* (`np.random.choice`), so
1 − e^(−0.34) ≈ 29 % of them are dropped. Here the frame plays the part of the crop: blocks of
64/416 of the frame height at 6 zones per axis; for other grids the zone count per axis is 6/8 of
the profile's (at least 1), the blocks shrinking to fit. Those blocks fill the central zones of
the profile's grid; the ring around them is missing (OUTSIDE_FOV). (The code's per-zone noise,
`noise_prob` 0.3, writes into a copy made by boolean indexing and never reaches the zones; it is
not reproduced.)
"""

from __future__ import annotations

import numpy as np

from ... import labels as L
from ...frame import Frame
from ...measurement import Measurement
from ...profile import SensorProfile
from . import register
from .common import block_centres, build_measurement, pixel_zone_map

__all__ = ["deltar", "deltar_train", "largest_run"]

BIN_M = 0.04
"""Deltar's histogram bin width (4 cm)."""
REF_BLOCK_PX, REF_PITCH_PX, REF_FLOOR_COUNTS = 56, 60, 20.0
DROP_FRACTION_TRAIN = 0.34
"""Deltar's `drop_hist`: int(0.34·n) of the n valid zones are drawn *with replacement* and dropped
(≈29 % of them); off in the `deltar` preset, which reproduces the evaluation setting."""
TRAIN_ZONES, TRAIN_BLOCK_PX, TRAIN_CROP_H_PX, EVAL_ZONES = 6, 64, 416, 8
"""Deltar's training geometry: 6×6 blocks of 64 px on 416-px-high crops (evaluation: 8×8)."""


def largest_run(hist: np.ndarray) -> np.ndarray:
    """(Z, B) bool: the contiguous run of positive bins with the largest mass, per row
    (first run on ties); all False where a row has no mass."""
    z, b = hist.shape
    nz = hist > 0
    start = nz & ~np.concatenate([np.zeros((z, 1), bool), nz[:, :-1]], axis=1)
    run = np.where(nz, np.cumsum(start, axis=1), 0)  # 1, 2, ... per run; 0 on empty bins
    mass = np.bincount((np.arange(z)[:, None] * (b + 1) + run).ravel(), weights=hist.ravel(),
                       minlength=z * (b + 1)).reshape(z, b + 1)
    mass[:, 0] = 0.0
    best = np.argmax(mass, axis=1)
    return nz & (run == best[:, None]) & (best[:, None] > 0)


def default_block_px(frame: Frame, rows: int, cols: int) -> int:
    pitch = min(frame.height / rows, frame.width / cols)
    return max(1, int(round(pitch * REF_BLOCK_PX / REF_PITCH_PX)))


@register("deltar")
def deltar(frame: Frame, profile: SensorProfile, rng: np.random.Generator, *, keep_histogram: bool = True,
           block_px: int | None = None, floor_counts: float | None = None, bin_m: float = BIN_M,
           drop_fraction: float = 0.0) -> Measurement:
    """Deltar-style measurement on the profile's zone grid.

    Args:
        block_px: zone block side in px (default: 56/60 of the zone pitch, see module doc).
        floor_counts: counts subtracted from every bin (default 20 · block_px² / 56²).
        bin_m: histogram bin width (Deltar: 0.04 m); bins cover [0, range.max_m].
        drop_fraction: Deltar's `drop_hist` (training: 0.34): int(drop_fraction · n) of the n valid
            zones are drawn with replacement and dropped, label RANDOM_BLANK.
        keep_histogram: keep the raw per-zone GT depth histogram (rows, cols, bins) as pixel counts.
    """
    rows, cols = profile.rows, profile.cols
    block = default_block_px(frame, rows, cols) if block_px is None else int(block_px)
    floor = REF_FLOOR_COUNTS * block * block / REF_BLOCK_PX**2 if floor_counts is None else float(floor_counts)
    z = _zones(frame, profile, rows, cols, block, floor, bin_m, drop_fraction, rng)
    return build_measurement(frame, profile, depth_m=z["mean"], valid=z["valid"], label=z["label"], uv=z["uv"],
                             sigma_m=z["sigma"], histogram=z["raw"] if keep_histogram else None)


def _zones(frame: Frame, profile: SensorProfile, rows: int, cols: int, block: int, floor: float, bin_m: float,
           drop_fraction: float, rng: np.random.Generator) -> dict[str, np.ndarray]:
    """Per-zone arrays of a centred grid of `rows × cols` square blocks (`get_hist_parallel`)."""
    if not 0.0 <= drop_fraction <= 1.0:
        raise ValueError(f"drop_fraction: expected a value in [0, 1], got {drop_fraction!r}")
    if not bin_m > 0:
        raise ValueError(f"bin_m: expected a positive bin width in metres, got {bin_m!r}")
    nbins = int(np.ceil(profile.range.max_m / bin_m - 1e-9))
    zone = pixel_zone_map(frame.shape, rows, cols, (block, block)).ravel()
    d = frame.depth.ravel().astype(np.float64)
    nzones = rows * cols
    in_block = zone >= 0
    has_gt = np.bincount(zone[in_block], weights=(d[in_block] > 0), minlength=nzones) > 0
    idx = np.floor(d / bin_m).astype(np.int64)
    ok = in_block & (d > 0) & (idx < nbins)
    raw = np.bincount(zone[ok] * nbins + idx[ok], minlength=nzones * nbins).reshape(nzones, nbins).astype(np.float64)
    hist = raw.copy()
    hist[:, 0] = 0.0  # Deltar drops the first bin (missing / < 4 cm)
    in_range = hist.sum(axis=1) > 0
    hist = np.maximum(hist - floor, 0.0)
    keep = largest_run(hist)
    w = np.where(keep, hist, 0.0)
    mass = w.sum(axis=1)
    valid = mass > 0
    centres = (np.arange(nbins) + 0.5) * bin_m
    with np.errstate(invalid="ignore", divide="ignore"):
        mean = (w @ centres) / mass
        var = (w @ centres**2) / mass - mean**2
    sigma = np.sqrt(np.maximum(var, 0.0))
    label = np.zeros(nzones, np.uint8)
    label[~valid] = L.LOW_SIGNAL
    label[~valid & ~in_range] = L.OUT_OF_RANGE
    label[~valid & ~has_gt] = L.OUTSIDE_FOV
    if drop_fraction > 0:  # `np.random.choice(index, int(len(index) * drop_hist))`: with replacement
        index = np.flatnonzero(valid)
        drop = rng.choice(index, int(len(index) * drop_fraction), replace=True) if len(index) else index
        valid[drop] = False
        label[drop] = L.RANDOM_BLANK
    uv = block_centres(frame.shape, rows, cols, (block, block)).reshape(-1, 2)
    return {"mean": mean, "sigma": sigma, "valid": valid, "label": label, "uv": uv, "raw": raw}


def train_grid(frame: Frame, rows: int, cols: int) -> tuple[int, int, int]:
    """(zone rows, zone cols, block px) of Deltar's training geometry on this frame (module doc)."""
    n_r = max(1, int(round(rows * TRAIN_ZONES / EVAL_ZONES)))
    n_c = max(1, int(round(cols * TRAIN_ZONES / EVAL_ZONES)))
    fit = min(frame.height / n_r, frame.width / n_c)
    block = int(round(min(frame.height * TRAIN_BLOCK_PX / TRAIN_CROP_H_PX * TRAIN_ZONES / n_r, fit)))
    return n_r, n_c, max(1, block if block <= fit else int(fit))


@register("deltar-train")
def deltar_train(frame: Frame, profile: SensorProfile, rng: np.random.Generator, *,
                 keep_histogram: bool = True) -> Measurement:
    """Deltar's training-time simulation: 6×6 blocks of 64 px on the (crop-sized) frame, floor 20
    per 64² px, `drop_hist` 0.34 with replacement (module doc)."""
    rows, cols = profile.rows, profile.cols
    n_r, n_c, block = train_grid(frame, rows, cols)
    floor = REF_FLOOR_COUNTS * block * block / TRAIN_BLOCK_PX**2
    z = _zones(frame, profile, n_r, n_c, block, floor, BIN_M, DROP_FRACTION_TRAIN, rng)
    r0, c0 = (rows - n_r) // 2, (cols - n_c) // 2  # the training blocks fill the central zones
    full: dict[str, np.ndarray] = {
        "mean": np.full((rows, cols), np.nan), "sigma": np.full((rows, cols), np.nan),
        "valid": np.zeros((rows, cols), bool), "label": np.full((rows, cols), L.OUTSIDE_FOV, np.uint8),
    }
    for key in full:
        full[key][r0:r0 + n_r, c0:c0 + n_c] = z[key].reshape(n_r, n_c)
    # every zone keeps a pixel: the ring continues the training blocks' lattice (no GT is read there)
    origin = z["uv"][0]
    jj, ii = np.meshgrid(np.arange(cols) - c0, np.arange(rows) - r0)
    uv = np.stack([origin[0] + jj * block, origin[1] + ii * block], axis=-1)
    hist = None
    if keep_histogram:
        hist = np.zeros((rows, cols, z["raw"].shape[-1]))
        hist[r0:r0 + n_r, c0:c0 + n_c] = z["raw"].reshape(n_r, n_c, -1)
    return build_measurement(frame, profile, depth_m=full["mean"], valid=full["valid"], label=full["label"],
                             uv=uv, sigma_m=full["sigma"], histogram=hist)
