"""DEPTHOR's dToF simulation (Xiang et al., "DEPTHOR: Depth Enhancement from a Practical
Light-Weight dToF Sensor and RGB Image", ICCV 2025, §3.1 / supplementary; docs/BASELINES.md §5),
re-implemented after the authors' public code (the DEPTHOR repository's Hypersim loader, `dataloader/hypersim.py`:
`DataLoadPreprocess.__getitem__` for the pre-processing and `compute_fake_depth` for the material
errors; `utils/dataloader.py`: `get_sparse_depth_zju` (8x8) and `get_sparse_depth_real` (phone),
`get_rotate_translate` for the misalignment). Our own code; none of theirs is copied.

Hypersim pre-processing (`hypersim_preprocess`, applied to the *frame* by `prepare_frame`, so the
stored ground truth and the simulated zones agree): planar depth; when more than 60 % of the
pixels lie beyond 6 m the whole depth map is halved; then it is clamped to [1e-3, 10] m, missing
(NaN / inf) depth reading 10 m. The metrics ignore GT ≤ 1e-3 m and ≥ 10 m, so the clamp adds no
scored pixels. `dtofsim generate` and online re-simulation apply it for the `depthor` preset;
calling `simulate(..., preset="depthor")` directly on a raw frame does not.

One GT pixel per zone, read through a globally misaligned camera model, then edited by material
errors and random anomalies. Two modes, chosen by the zone count (rows·cols ≤ 256 → "8x8"):

* 8x8 (ZJU-L5-like): a square grid with random margins, ±1 px jitter and ±1.5° grid rotation;
  global misalignment ±1.8° / ±24 px; a random block of 2–6 × 2–6 zones blanked; 5 % outliers
  U(0, 10 m) (DEPTHOR's span, whatever `range.max_m`); 5 % dropped.
* phone (40×30-like): one point per image block; misalignment ±0.9° / ±12 px; cut beyond 8.1 m;
  points deeper than a depth quantile q ~ U(0.2, 0.4) shifted by 0–2 zone pitches; 80 % of dark
  points (HSV V < 40/255) dropped; ~5 % dropped; 3 % gross errors d·U(0.5, 1.5) + U(0, 1).

Material errors (both modes, where `frame.material` exists; `compute_fake_depth`). "Dark
diffuse" is a diffuse reflectance below 10/255 (`diffuse < 10` on the 8-bit gray diffuse image):
`frame.albedo`, where the renderer's stand-in albedo of mirror and glass pixels (no diffuse lobe,
`dtofsim.materials.SPECULAR_ALBEDO`) reads 0; without an albedo buffer, dtofsim's `dark` class
and mirror / glass.
Windows (`transparent`) that are dark diffuse are dropped with p 0.95 (a window with a diffuse
texture is kept); dark-diffuse pixels that look bright (HSV V > 110/255), other than windows and
mirrors, → d·U(0.5, 1.5) + u with p 0.95, one u ~ U(0, 1) per frame (`np.random.rand(1)`).
DEPTHOR also excludes floors, for which dtofsim has no class. Pixel constants are quoted at
640×480 and scale with the image height.

Misalignment and the background shift move where the value is *read* (q); the point is reported
at its nominal pixel p. A point is labelled CALIBRATION_SHIFT when the value read at q differs from
the GT at p by more than max(5 cm, 5 %); every other edit carries its own `dtofsim.labels` code.
"""

from __future__ import annotations

import numpy as np

from ... import labels as L
from ...frame import Frame
from ...materials import MATERIALS, SPECULAR_ALBEDO
from ...measurement import Measurement
from ...profile import SensorProfile
from . import register
from .common import block_centres, build_measurement, hsv_value, ref_scale, sample_nearest
from .prep import register_prep

__all__ = ["MODES", "depthor"]

MODES = ("8x8", "phone")
MAX_ZONES_8X8 = 256
MISALIGN = {"8x8": (1.8, 24.0), "phone": (0.9, 12.0)}  # (rotation deg, shift px at 640×480)
P_MATERIAL = 0.95
BRIGHT_V = 110.0 / 255.0  # `gray > 110` on the 8-bit HSV value
DARK_DIFFUSE = 10.0 / 255.0  # `diffuse < 10` on the 8-bit gray diffuse reflectance
HALVE_BEYOND_M, HALVE_SHARE = 6.0, 0.6
DEPTH_RANGE_M = (1e-3, 10.0)  # the loader's min_depth, max_depth
DARK_V = 40.0 / 255.0
SHIFT_TOL_M, SHIFT_TOL_REL = 0.05, 0.05


def hypersim_preprocess(depth_m: np.ndarray) -> tuple[np.ndarray, bool]:
    """DEPTHOR's Hypersim depth pre-processing of planar depth: (depth, halved) (module doc)."""
    d = np.asarray(depth_m, np.float32)
    halved = bool(np.count_nonzero(d > HALVE_BEYOND_M) > HALVE_SHARE * d.size)  # NaN counts as near
    if halved:
        d = (d / 2).astype(np.float32)
    lo, hi = DEPTH_RANGE_M
    d = np.clip(np.where(np.isfinite(d), d, hi), lo, hi).astype(np.float32)
    return d, halved


@register_prep("depthor")
def prepare_hypersim_frame(frame: Frame) -> Frame:
    """The frame with `hypersim_preprocess`ed depth (RGB and everything else unchanged)."""
    import dataclasses

    depth, _ = hypersim_preprocess(frame.depth)
    return dataclasses.replace(frame, depth=depth)


def diffuse_reflectance(frame: Frame) -> np.ndarray | None:
    """(H, W) diffuse reflectance for DEPTHOR's dark-diffuse test, None without an albedo buffer."""
    if frame.albedo is None:
        return None
    alb = np.asarray(frame.albedo, np.float32)
    if frame.material is None:
        return alb
    out = alb.copy()
    for code, value in SPECULAR_ALBEDO.items():  # mirror / glass: no diffuse lobe
        out[(frame.material == code) & np.isclose(alb, value, atol=1e-6)] = 0.0
    return out


def _rotate(uv: np.ndarray, centre: np.ndarray, deg: float) -> np.ndarray:
    c, s = np.cos(np.deg2rad(deg)), np.sin(np.deg2rad(deg))
    rel = uv - centre
    return centre + np.stack([c * rel[..., 0] - s * rel[..., 1], s * rel[..., 0] + c * rel[..., 1]], axis=-1)


def _grid_8x8(frame: Frame, rows: int, cols: int, rng: np.random.Generator) -> tuple[np.ndarray, float]:
    """Nominal pixels: square grid (step 85–100 % of the fitting pitch, random margins), rotated
    ±1.5° about its centre, ±1 px jitter. Returns (Z, 2) uv and the step in px."""
    h, w = frame.shape
    step = min(h / rows, w / cols) * rng.uniform(0.85, 1.0)
    x0 = rng.uniform(0.0, w - cols * step)
    y0 = rng.uniform(0.0, h - rows * step)
    gx, gy = np.meshgrid(x0 + (np.arange(cols) + 0.5) * step - 0.5, y0 + (np.arange(rows) + 0.5) * step - 0.5)
    uv = np.stack([gx, gy], axis=-1).reshape(-1, 2)
    uv = _rotate(uv, uv.mean(axis=0), rng.uniform(-1.5, 1.5))
    return uv + rng.uniform(-1.0, 1.0, uv.shape) * ref_scale(frame), step


@register("depthor")
def depthor(frame: Frame, profile: SensorProfile, rng: np.random.Generator, *,
            keep_histogram: bool = True, mode: str | None = None) -> Measurement:
    """DEPTHOR-style measurement on the profile's zone grid; no histogram.

    Args:
        mode: "8x8" or "phone"; default by zone count (rows·cols ≤ 256 → "8x8").
    """
    rows, cols = profile.rows, profile.cols
    n = rows * cols
    mode = mode if mode is not None else ("8x8" if n <= MAX_ZONES_8X8 else "phone")
    if mode not in MODES:
        raise ValueError(f"mode: expected one of {list(MODES)}, got {mode!r}")
    h, w = frame.shape
    scale = ref_scale(frame)
    centre = np.array([(w - 1) / 2, (h - 1) / 2])
    if mode == "8x8":
        p, step = _grid_8x8(frame, rows, cols, rng)
        pitch = np.array([step, step])
    else:
        block = (h // rows, w // cols)
        p = block_centres(frame.shape, rows, cols, block).reshape(-1, 2).astype(np.float64)
        pitch = np.array([block[1], block[0]], np.float64)
    rot_max, shift_max = MISALIGN[mode]
    q = _rotate(p, centre, rng.uniform(-rot_max, rot_max)) + rng.uniform(-1.0, 1.0, 2) * shift_max * scale
    d, inside = sample_nearest(frame.depth, q)
    if mode == "phone":  # background shift (DEPTHOR phone mode): far points read 0–2 pitches away
        quantile = rng.uniform(0.2, 0.4)
        amount, angle = rng.uniform(0.0, 2.0), rng.uniform(0.0, 2 * np.pi)
        ok = inside & (d > 0)
        if ok.any():
            far = ok & (d > np.quantile(d[ok], quantile))
            q = np.where(far[:, None], q + amount * pitch * np.array([np.cos(angle), np.sin(angle)]), q)
            d, inside = sample_nearest(frame.depth, q)
    d = d.astype(np.float64)
    gt_p, _ = sample_nearest(frame.depth, p)
    valid = inside & (d > 0)
    label = np.where(valid, L.ACCURATE, L.OUTSIDE_FOV).astype(np.uint8)
    off = np.abs(d - gt_p) > np.maximum(SHIFT_TOL_M, SHIFT_TOL_REL * gt_p)
    label[valid & off] = L.CALIBRATION_SHIFT

    def drop(mask: np.ndarray, code: int) -> None:
        hit = mask & valid
        valid[hit] = False
        label[hit] = code

    def corrupt(mask: np.ndarray, value: np.ndarray, code: int) -> None:
        hit = mask & valid
        d[hit] = value[hit]
        label[hit] = code

    def gross() -> np.ndarray:
        return d * rng.uniform(0.5, 1.5, n) + rng.uniform(0.0, 1.0, n)

    if mode == "phone":
        drop(d > 8.1, L.OUT_OF_RANGE)
    v_q, _ = sample_nearest(hsv_value(frame.rgb), q)
    if frame.material is not None:
        mat, _ = sample_nearest(frame.material, q)
        diffuse = diffuse_reflectance(frame)
        if diffuse is None:  # no albedo buffer: dark class, or mirror / glass (no diffuse lobe)
            dark = np.isin(mat, [MATERIALS["dark"], MATERIALS["mirror"], MATERIALS["transparent"]])
        else:
            dark = sample_nearest(diffuse, q)[0] < DARK_DIFFUSE
        window = mat == MATERIALS["transparent"]
        drop(window & dark & (rng.random(n) < P_MATERIAL), L.REGION_ABSENCE)
        shiny = dark & (v_q > BRIGHT_V) & ~window & (mat != MATERIALS["mirror"])
        value = d * rng.uniform(0.5, 1.5, n) + rng.uniform(0.0, 1.0)  # one offset per frame
        corrupt(shiny & (rng.random(n) < P_MATERIAL), value, L.REGION_ERROR)
    if mode == "8x8":
        bh, bw = rng.integers(2, 7, 2)
        # The block is 2–6 of 8 zones; on a grid smaller than 8 (a 3×3 TMF8820) it keeps that share
        # (at least 1 zone) instead of blanking the whole grid. Same draws, so 8×8 and up are unchanged.
        if rows < 8:
            bh = max(1, int(round(bh * rows / 8)))
        if cols < 8:
            bw = max(1, int(round(bw * cols / 8)))
        i0 = rng.integers(0, max(rows - bh, 0) + 1)
        j0 = rng.integers(0, max(cols - bw, 0) + 1)
        ii, jj = np.divmod(np.arange(n), cols)
        drop((ii >= i0) & (ii < i0 + bh) & (jj >= j0) & (jj < j0 + bw), L.REGION_ABSENCE)
        u = rng.random(n)
        corrupt(u < 0.05, np.maximum(rng.uniform(0.0, 10.0, n), 1e-3), L.RANDOM_NOISE)
        drop((u >= 0.05) & (u < 0.10), L.RANDOM_BLANK)
    else:
        drop((v_q < DARK_V) & (rng.random(n) < 0.8), L.REGION_ABSENCE)
        u = rng.random(n)
        drop(u < 0.05, L.RANDOM_BLANK)
        corrupt((u >= 0.05) & (u < 0.08), gross(), L.RANDOM_NOISE)
    return build_measurement(frame, profile, depth_m=d, valid=valid, label=label, uv=p)
