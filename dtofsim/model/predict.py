"""Single-image inference: read an RGB image and a zones file, complete, write depth.

Zones file formats (pixel coordinates are in the RGB image given with --rgb; depth is planar
metres in the RGB camera, as `Measurement.depth`):
- .npz with arrays `depth_m` (R, C) float (NaN or <= 0 = no return), `uv_px` (R, C, 2) float
  pixel (x, y), and optionally `valid` (R, C) bool (default: finite and > 0). (R, C) must match
  the sensor profile's zone grid.
- .csv with a header and the columns `row,col,depth_m,u_px,v_px` and optionally `valid`
  (0/1); one line per zone, missing zones may be omitted or have an empty / NaN depth.
Outputs by extension: .npy float32 metres; .png uint16 millimetres (0 = none, clipped at
65.535 m); .exr one float32 channel "Z" in metres (OpenEXR package).
"""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np
import torch

from ..atomic import atomic_output
from ..measurement import sparse_map
from .net import CompletionNet

__all__ = ["complete", "read_rgb", "read_zones", "write_depth"]


def read_rgb(path: str | Path) -> np.ndarray:
    """(H, W, 3) uint8 RGB from an image file (cv2; greyscale is replicated)."""
    import cv2

    img = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if img is None:
        raise ValueError(f"--rgb {path}: not a readable image")
    return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)


def read_zones(path: str | Path, rows: int, cols: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(depth_m (R,C) float32 NaN none, valid (R,C) bool, uv_px (R,C,2) float32) from .npz / .csv."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"--zones {path}: no such file")
    if path.suffix == ".npz":
        with np.load(path) as z:
            for key in ("depth_m", "uv_px"):
                if key not in z:
                    raise ValueError(f"--zones {path}: missing array '{key}' (have {sorted(z.files)})")
            depth = np.asarray(z["depth_m"], np.float32)
            uv = np.asarray(z["uv_px"], np.float32)
            valid = np.asarray(z["valid"], bool) if "valid" in z else None
        if depth.shape != (rows, cols):
            raise ValueError(f"--zones {path}: depth_m has shape {depth.shape}, the sensor has {rows}x{cols} zones")
        if uv.shape != (rows, cols, 2):
            raise ValueError(f"--zones {path}: uv_px has shape {uv.shape}, expected {(rows, cols, 2)}")
    elif path.suffix == ".csv":
        depth = np.full((rows, cols), np.nan, np.float32)
        uv = np.zeros((rows, cols, 2), np.float32)
        valid = np.zeros((rows, cols), bool)
        with open(path, newline="") as f:
            reader = csv.DictReader(f)
            need = {"row", "col", "depth_m", "u_px", "v_px"}
            if reader.fieldnames is None or not need <= set(reader.fieldnames):
                raise ValueError(f"--zones {path}: header must contain {sorted(need)}, got {reader.fieldnames}")
            for n, rec in enumerate(reader, start=2):
                try:
                    r, c = int(rec["row"]), int(rec["col"])
                    d = float(rec["depth_m"]) if rec["depth_m"].strip() else np.nan
                    u, v = float(rec["u_px"]), float(rec["v_px"])
                except ValueError as exc:
                    raise ValueError(f"--zones {path}: line {n}: {exc}") from exc
                if not (0 <= r < rows and 0 <= c < cols):
                    raise ValueError(f"--zones {path}: line {n}: zone ({r}, {c}) outside the {rows}x{cols} grid")
                depth[r, c], uv[r, c] = d, (u, v)
                valid[r, c] = bool(int(rec["valid"])) if rec.get("valid", "").strip() else True
    else:
        raise ValueError(f"--zones {path}: unknown format {path.suffix!r} (use .npz or .csv)")
    ok = np.isfinite(depth) & (depth > 0)
    valid = ok if valid is None else (valid & ok)
    return np.where(valid, depth, np.nan).astype(np.float32), valid, uv


@torch.no_grad()
def complete(model: CompletionNet, rgb: np.ndarray, sparse: np.ndarray, mde_inv: np.ndarray | None = None,
             device: str | torch.device = "cpu") -> np.ndarray:
    """(H, W) float32 completed planar depth from uint8 RGB, a sparse map and an optional prior."""
    from .device import resolve_device

    device = resolve_device(device)
    x = torch.from_numpy(rgb.astype(np.float32) / 255.0).permute(2, 0, 1)[None].to(device)
    s = torch.from_numpy(np.asarray(sparse, np.float32))[None, None].to(device)
    p = None
    if model.cfg.use_prior:
        if mde_inv is None:
            raise ValueError(f"the checkpoint's model ({model.cfg.name}) needs an MDE prior: pass --mde-inv FILE.npy")
        if mde_inv.shape != sparse.shape:
            raise ValueError(f"--mde-inv: shape {mde_inv.shape} does not match the image {sparse.shape}")
        p = torch.from_numpy(np.asarray(mde_inv, np.float32))[None, None].to(device)
    return model.eval()(x, s, p)["depth"][0, 0].cpu().numpy()


def write_depth(path: str | Path, depth_m: np.ndarray) -> Path:
    """Write depth by extension (.npy / .png / .exr) via a temporary file + rename."""
    path = Path(path)
    ext = path.suffix.lower()
    if ext not in (".npy", ".png", ".exr"):
        raise ValueError(f"--out {path}: unknown extension {ext!r} (use .npy, .png or .exr)")
    d = np.nan_to_num(np.asarray(depth_m, np.float32), nan=0.0)
    with atomic_output(path) as tmp_path:
        tmp = str(tmp_path)
        if ext == ".npy":
            with open(tmp, "wb") as f:
                np.save(f, d)
        elif ext == ".png":
            import cv2

            mm = np.clip(np.round(d * 1000.0), 0, 65535).astype(np.uint16)
            if not cv2.imwrite(tmp, mm):
                raise OSError(f"--out {path}: cv2 could not write the PNG")
        else:
            import OpenEXR

            hdr = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}
            OpenEXR.File(hdr, {"Z": d}).write(tmp)
    return path


def sparse_from_zones(depth: np.ndarray, valid: np.ndarray, uv: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """The (H, W) sparse map the model consumes (nearest-pixel splat, nearer point wins)."""
    return sparse_map(depth, valid, uv, shape)
