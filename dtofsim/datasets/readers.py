"""Image readers for dataset files: colour (JPEG/PNG/EXR/NPY), depth (PNG16, EXR, NPY, PFM),
masks, and camera intrinsics files. Each returns raw values; units are the entry's business.

OpenCV here has no EXR codec, so EXR goes through the OpenEXR package (imported on first use).
Every failure raises an error whose message names the file.
"""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np

from ..frame import intrinsics_matrix

__all__ = [
    "read_albedo",
    "read_depth",
    "read_exr",
    "read_intrinsics_file",
    "read_mask",
    "read_pfm",
    "read_rgb",
    "tonemap_linear",
]

_CV_EXT = {".png", ".jpg", ".jpeg", ".pgm", ".ppm", ".tif", ".tiff", ".bmp"}


def _imread(path: Path) -> np.ndarray:
    import cv2

    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such file")
    img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if img is None:
        raise ValueError(f"{path}: OpenCV cannot decode this file")
    return img


def read_exr(path: Path | str, channel: str | None = None) -> np.ndarray:
    """One channel of an OpenEXR file as float32 (H, W).

    Without `channel`: the only channel, else the first of Z, Y, depth, R present.
    """
    import OpenEXR

    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such file")
    try:
        with OpenEXR.File(str(path), separate_channels=True) as f:
            chans = {name: c.pixels for name, c in f.channels().items()}
    except RuntimeError as exc:
        raise ValueError(f"{path}: not a readable OpenEXR file ({exc})") from exc
    if channel is None:
        if len(chans) == 1:
            channel = next(iter(chans))
        else:
            channel = next((c for c in ("Z", "Y", "depth", "R") if c in chans), None)
            if channel is None:
                raise ValueError(f"{path}: several channels {sorted(chans)}; set exr_channel")
    if channel not in chans:
        raise ValueError(f"{path}: no EXR channel '{channel}', channels are {sorted(chans)}")
    return np.asarray(chans[channel], dtype=np.float32)


def read_pfm(path: Path | str) -> np.ndarray:
    """A Portable Float Map (PF colour / Pf grey): float32 (H, W[, 3]), top row first."""
    path = Path(path)
    with open(path, "rb") as f:
        header = f.readline().strip()
        if header not in (b"PF", b"Pf"):
            raise ValueError(f"{path}: not a PFM file (header {header[:8]!r})")
        dims = f.readline()
        while dims.startswith(b"#"):
            dims = f.readline()
        m = re.fullmatch(rb"\s*(\d+)\s+(\d+)\s*", dims)
        if not m:
            raise ValueError(f"{path}: bad PFM size line {dims[:40]!r}")
        w, h = int(m.group(1)), int(m.group(2))
        try:
            scale = float(f.readline().strip())
        except ValueError as exc:
            raise ValueError(f"{path}: bad PFM scale line") from exc
        ch = 3 if header == b"PF" else 1
        data = np.frombuffer(f.read(), dtype="<f4" if scale < 0 else ">f4")
    if data.size != w * h * ch:
        raise ValueError(f"{path}: PFM holds {data.size} values, header says {w}x{h}x{ch}")
    img = data.reshape(h, w, ch) if ch == 3 else data.reshape(h, w)
    return np.ascontiguousarray(img[::-1]).astype(np.float32)  # PFM rows run bottom to top


def _npy(path: Path) -> np.ndarray:
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such file")
    return np.load(path, allow_pickle=False)


def read_depth(path: Path | str, exr_channel: str | None = None) -> np.ndarray:
    """Raw single-channel depth values (H, W) from PNG16 / PGM / TIFF, EXR, NPY or PFM."""
    path = Path(path)
    ext = path.suffix.lower()
    if ext == ".exr":
        d = read_exr(path, exr_channel)
    elif ext == ".npy":
        d = _npy(path)
    elif ext == ".pfm":
        d = read_pfm(path)
    elif ext in _CV_EXT:
        d = _imread(path)
    else:
        raise ValueError(f"{path}: unsupported depth format '{ext}' (png, pgm, tif, exr, npy, pfm)")
    d = np.asarray(d)
    if d.ndim == 3 and d.shape[2] == 1:
        d = d[:, :, 0]
    if d.ndim != 2:
        raise ValueError(f"{path}: depth must be single-channel, got shape {d.shape}")
    if not (np.issubdtype(d.dtype, np.integer) or np.issubdtype(d.dtype, np.floating)):
        raise ValueError(f"{path}: depth must be numeric, got dtype {d.dtype}")
    return d


def tonemap_linear(rgb: np.ndarray, percentile: float = 90.0, target: float = 0.8) -> np.ndarray:
    """Linear HDR RGB → uint8 sRGB-like image: Hypersim's tonemap (90th-percentile brightness →
    0.8 after gamma 1/2.2), which keeps exposure comparable across frames."""
    x = np.nan_to_num(np.asarray(rgb, np.float64), nan=0.0, posinf=0.0, neginf=0.0)
    brightness = 0.3 * x[..., 0] + 0.59 * x[..., 1] + 0.11 * x[..., 2]
    p = float(np.percentile(brightness, percentile)) if brightness.size else 0.0
    scale = 0.0 if p < 1e-4 else target ** 2.2 / p
    out = np.power(np.maximum(scale * x, 0.0), 1.0 / 2.2)
    return (np.clip(out, 0.0, 1.0) * 255.0 + 0.5).astype(np.uint8)


def _to_rgb8(img: np.ndarray, path: Path) -> np.ndarray:
    if img.ndim == 2:
        img = np.repeat(img[:, :, None], 3, axis=2)
    if img.ndim != 3 or img.shape[2] not in (3, 4):
        raise ValueError(f"{path}: colour image must be (H, W, 3), got shape {img.shape}")
    img = img[:, :, :3]
    if img.dtype == np.uint8:
        return np.ascontiguousarray(img)
    if img.dtype == np.uint16:
        return (img >> 8).astype(np.uint8)
    if np.issubdtype(img.dtype, np.floating):
        return tonemap_linear(img)
    raise ValueError(f"{path}: unsupported colour dtype {img.dtype}")


def read_rgb(path: Path | str) -> np.ndarray:
    """A colour image as uint8 (H, W, 3) RGB: JPEG/PNG (8/16 bit; OpenCV BGR → RGB), EXR
    (linear R, G, B, tonemapped), NPY (H, W, 3)."""
    path = Path(path)
    ext = path.suffix.lower()
    if ext == ".exr":
        img = np.stack([read_exr(path, c) for c in ("R", "G", "B")], axis=2)
    elif ext == ".npy":
        img = _npy(path)
    elif ext in _CV_EXT:
        img = _imread(path)
        if img.ndim == 3:
            img = img[:, :, 2::-1] if img.shape[2] >= 3 else img
    else:
        raise ValueError(f"{path}: unsupported colour format '{ext}'")
    return _to_rgb8(np.asarray(img), path)


def read_mask(path: Path | str) -> np.ndarray:
    """A mask image (grey or colour-coded instances) → (H, W) bool, True where any channel > 0."""
    path = Path(path)
    img = read_depth(path) if path.suffix.lower() in (".npy", ".exr", ".pfm") else _imread(path)
    img = np.asarray(img)
    return np.asarray(img.any(axis=2) if img.ndim == 3 else img > 0)


def read_intrinsics_file(path: Path | str) -> np.ndarray:
    """3×3 K from an Open3D camera JSON (`intrinsic_matrix`, column-major), a JSON with
    fx/fy/cx/cy, a text file with 9 numbers (row-major K) or 4 numbers (fx fy cx cy)."""
    path = Path(path)
    text = path.read_text(encoding="utf-8")
    if path.suffix.lower() == ".json":
        data = json.loads(text)
        if "intrinsic_matrix" in data:
            k = np.asarray(data["intrinsic_matrix"], np.float64)
            if k.size != 9:
                raise ValueError(f"{path}: intrinsic_matrix needs 9 values, got {k.size}")
            return k.reshape(3, 3).T  # Open3D stores K column-major
        try:
            return intrinsics_matrix(*(float(data[k]) for k in ("fx", "fy", "cx", "cy")))
        except KeyError as exc:
            raise ValueError(f"{path}: JSON needs 'intrinsic_matrix' or fx, fy, cx, cy") from exc
    nums = [float(t) for t in re.split(r"[\s,;\[\]]+", text) if t]
    if len(nums) == 9:
        return np.asarray(nums, np.float64).reshape(3, 3)
    if len(nums) == 4:
        return intrinsics_matrix(*nums)
    raise ValueError(f"{path}: expected 9 numbers (K, row-major) or 4 (fx fy cx cy), got {len(nums)}")


def read_albedo(path: Path | str, exr_channel: str | None = None) -> np.ndarray:
    """Diffuse reflectance (H, W) float32 in [0, 1]: the mean of RGB where the file has colour;
    8/16-bit images are divided by their full scale, floats clipped to [0, 1]."""
    path = Path(path)
    ext = path.suffix.lower()
    if ext == ".exr":
        try:
            img = np.stack([read_exr(path, c) for c in ("R", "G", "B")], axis=2)
        except ValueError:
            img = read_exr(path, exr_channel)
    elif ext == ".npy":
        img = _npy(path)
    elif ext == ".pfm":
        img = read_pfm(path)
    else:
        img = _imread(path)
    img = np.asarray(img)
    if img.dtype == np.uint8:
        img = img / 255.0
    elif img.dtype == np.uint16:
        img = img / 65535.0
    img = img.astype(np.float32)
    if img.ndim == 3:
        img = img[:, :, :3].mean(axis=2)
    if img.ndim != 2:
        raise ValueError(f"{path}: albedo must be (H, W) or (H, W, 3), got shape {img.shape}")
    return np.clip(np.nan_to_num(img, nan=0.0, posinf=1.0, neginf=0.0), 0.0, 1.0)
