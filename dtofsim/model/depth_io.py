"""Depth maps on disk: `.npy` float32 metres; `.png` uint16 millimetres (0 = none, clipped at
65.535 m); `.exr` one float32 channel "Z" in metres (OpenEXR package). Written through a temporary
file and a rename, so a killed run never leaves half a file."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..atomic import atomic_output

__all__ = ["write_depth"]


def write_depth(path: str | Path, depth_m: np.ndarray) -> Path:
    """Write depth by extension (.npy / .png / .exr) via a temporary file + rename."""
    path = Path(path)
    ext = path.suffix.lower()
    if ext not in (".npy", ".png", ".exr"):
        raise ValueError(f"path {path}: unknown extension {ext!r} (use .npy, .png or .exr)")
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
                raise OSError(f"path {path}: cv2 could not write the PNG")
        else:
            import OpenEXR

            hdr = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}
            OpenEXR.File(hdr, {"Z": d}).write(tmp)
    return path
