"""Deltar's L5 simulation (Li et al., "DELTAR: Depth Estimation from a Light-weight ToF Sensor
and RGB Image", ECCV 2022, §4 / supplementary; docs/BASELINES.md §1–2), re-implemented from the
paper's description.

Each zone is a square block of RGB pixels (evaluation: 8×8 blocks of 56 px centred in 640×480).
The sensor is modelled as the histogram of the GT depth inside the block (4 cm bins over the
range; 100 bins over 0–4 m for the L5); bin 0 is dropped, a floor of 20 counts is subtracted, and
the contiguous run of non-empty bins with the largest mass is kept. The zone reports that run's
mean and standard deviation (from bin centres); it is valid if any mass is left.

Generalisation to other profiles: the block pitch is min(H / rows, W / cols) px (60 px for 8×8 at
640×480) and the block side is 56/60 of it, centred; the floor scales with the block area
(20 counts per 56² px) so that it stays the same share of a block. Depth is planar (Deltar
histograms the depth map as stored); beyond `range.max_m` a pixel falls outside the histogram.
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
"""Deltar's training augmentation drops about 34 % of the zones (off in the `deltar` preset,
which reproduces the evaluation setting; pass `drop_fraction=DROP_FRACTION_TRAIN` to train)."""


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
        drop_fraction: share of zones blanked at random (Deltar training: 0.34), label RANDOM_BLANK.
        keep_histogram: keep the raw per-zone GT depth histogram (rows, cols, bins) as pixel counts.
    """
    if not 0.0 <= drop_fraction <= 1.0:
        raise ValueError(f"drop_fraction: expected a value in [0, 1], got {drop_fraction!r}")
    if not bin_m > 0:
        raise ValueError(f"bin_m: expected a positive bin width in metres, got {bin_m!r}")
    rows, cols = profile.rows, profile.cols
    block = default_block_px(frame, rows, cols) if block_px is None else int(block_px)
    floor = REF_FLOOR_COUNTS * block * block / REF_BLOCK_PX**2 if floor_counts is None else float(floor_counts)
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
    if drop_fraction > 0:
        drop = valid & (rng.random(nzones) < drop_fraction)
        valid &= ~drop
        label[drop] = L.RANDOM_BLANK
    uv = block_centres(frame.shape, rows, cols, (block, block)).reshape(-1, 2)
    return build_measurement(frame, profile, depth_m=mean, valid=valid, label=label, uv=uv, sigma_m=sigma,
                             histogram=raw if keep_histogram else None)


@register("deltar-train")
def deltar_train(frame: Frame, profile: SensorProfile, rng: np.random.Generator, *,
                 keep_histogram: bool = True) -> Measurement:
    """Deltar's training-time simulation: `deltar` with ~34 % of the zones dropped."""
    return deltar(frame, profile, rng, keep_histogram=keep_histogram, drop_fraction=DROP_FRACTION_TRAIN)
