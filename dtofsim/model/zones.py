"""The inputs of single-image inference (`dtofsim predict`): an RGB image and its dToF zones.

`load_zones` takes the zones in every form a user has (`dtofsim predict --zones`):
- what `dtofsim simulate --out m.npz` writes (`zone_depth`, `zone_valid`, `zone_uv`, with the
  frame's `rgb` and `intrinsics`, so `--rgb` is optional);
- a shard directory or one shard file, frame `--index` (its RGB comes along too);
- a real sensor log in the formats `dtofsim sensors fit` reads: an ETH Matrix-ToF `state_ToF.csv`
  (or its flight folder; VL53L5CX blocks of a timestamp line and 64 `distance_mm,nb_targets,status`
  lines, frame `--index`, valid = status 5 or 9) and a ZJU-L5 `.h5` frame (`hist_data` mean,
  `mask`, zone rectangles `fr`, `rgb`). A log without pixel positions (ETH) is placed in the RGB
  image through the profile: each zone's reading along its nominal centre ray (radial or
  perpendicular, `range.reports`), moved by the profile's extrinsics and projected with the RGB
  intrinsics (`--intrinsics`, else the profile camera's field of view) - the geometry `simulate`
  uses (DEPTHOR++ §III-B). Zones are row-major, zone 0 at the top left of the RGB view;
- the plain formats below.

Plain zones files (pixel coordinates are in the RGB image given with --rgb; depth is planar
metres in the RGB camera, as `Measurement.depth`):
- .npz with arrays `depth_m` (R, C) float (NaN or <= 0 = no return), `uv_px` (R, C, 2) float
  pixel (x, y), and optionally `valid` (R, C) bool (default: finite and > 0). (R, C) must match
  the sensor profile's zone grid.
- .csv with a header and the columns `row,col,depth_m,u_px,v_px` and optionally `valid`
  (0/1); one line per zone, missing zones may be omitted or have an empty / NaN depth.
Completion itself is `dtofsim.model.predict`, the depth files `dtofsim.model.depth_io`.
"""

from __future__ import annotations

import csv
import zipfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["ZoneInput", "default_intrinsics", "load_zones", "read_eth_tof_frame", "read_rgb", "read_zones",
           "zones_from_ranges"]


def read_rgb(path: str | Path) -> np.ndarray:
    """(H, W, 3) uint8 RGB from an image file (cv2; greyscale is replicated)."""
    import cv2

    img = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if img is None:
        raise ValueError(f"rgb {path}: not a readable image")
    return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)


def _npz(path: Path) -> dict[str, np.ndarray]:
    """Every array of an .npz, read without unpickling; ValueError naming the file otherwise."""
    try:
        with np.load(path, allow_pickle=False) as z:
            if not hasattr(z, "files"):
                raise ValueError("a single .npy array, not an .npz archive")
            return {k: np.asarray(z[k]) for k in z.files}
    except (ValueError, OSError, EOFError, KeyError, zipfile.BadZipFile) as exc:
        raise ValueError(f"zones {path}: not a readable .npz of plain arrays ({exc})") from None


def read_zones(path: str | Path, rows: int, cols: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(depth_m (R,C) float32 NaN none, valid (R,C) bool, uv_px (R,C,2) float32) from .npz / .csv."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"zones {path}: no such file")
    if path.suffix == ".npz":
        z = _npz(path)
        for key in ("depth_m", "uv_px"):
            if key not in z:
                raise ValueError(f"zones {path}: missing array '{key}' (have {sorted(z)})")
        try:
            depth = np.asarray(z["depth_m"], np.float32)
            uv = np.asarray(z["uv_px"], np.float32)
            valid = np.asarray(z["valid"], bool) if "valid" in z else None
        except (ValueError, TypeError) as exc:
            raise ValueError(f"zones {path}: depth_m, uv_px and valid must be numeric arrays ({exc})") from None
        if depth.shape != (rows, cols):
            raise ValueError(f"zones {path}: depth_m has shape {depth.shape}, the sensor has {rows}x{cols} zones")
        if uv.shape != (rows, cols, 2):
            raise ValueError(f"zones {path}: uv_px has shape {uv.shape}, expected {(rows, cols, 2)}")
    elif path.suffix == ".csv":
        depth = np.full((rows, cols), np.nan, np.float32)
        uv = np.zeros((rows, cols, 2), np.float32)
        valid = np.zeros((rows, cols), bool)
        try:
            with open(path, newline="", encoding="utf-8") as f:
                rows_read = list(csv.DictReader(f))
                f.seek(0)
                fieldnames = csv.DictReader(f).fieldnames
        except (UnicodeDecodeError, csv.Error) as exc:
            raise ValueError(f"zones {path}: not a UTF-8 CSV table ({exc})") from None
        need = {"row", "col", "depth_m", "u_px", "v_px"}
        if fieldnames is None or not need <= set(fieldnames):
            raise ValueError(f"zones {path}: header must contain {sorted(need)}, got {fieldnames}")
        for n, rec in enumerate(rows_read, start=2):
            if any(rec.get(k) is None for k in need):
                raise ValueError(f"zones {path}: line {n}: fewer columns than the header")
            try:
                r, c = int(rec["row"]), int(rec["col"])
                d = float(rec["depth_m"]) if rec["depth_m"].strip() else np.nan
                u, v = float(rec["u_px"]), float(rec["v_px"])
            except ValueError as exc:
                raise ValueError(f"zones {path}: line {n}: {exc}") from exc
            if not (0 <= r < rows and 0 <= c < cols):
                raise ValueError(f"zones {path}: line {n}: zone ({r}, {c}) outside the {rows}x{cols} grid")
            depth[r, c], uv[r, c] = d, (u, v)
            try:
                valid[r, c] = bool(int(rec["valid"])) if (rec.get("valid") or "").strip() else True
            except ValueError as exc:
                raise ValueError(f"zones {path}: line {n}: column valid: {exc}") from exc
    else:
        raise ValueError(f"zones {path}: unknown format {path.suffix!r} (use .npz or .csv)")
    ok = np.isfinite(depth) & (depth > 0)
    valid = ok if valid is None else (valid & ok)
    return np.where(valid, depth, np.nan).astype(np.float32), valid, uv


@dataclass(frozen=True)
class ZoneInput:
    """One frame's zones for prediction: depth (R, C) planar m in the RGB camera, NaN = none;
    valid (R, C); uv (R, C, 2) pixel (x, y) in the RGB image; the RGB (H, W, 3) uint8 and its K
    when the source carries them; `source` says what was read."""

    depth: np.ndarray
    valid: np.ndarray
    uv: np.ndarray
    rgb: np.ndarray | None
    intrinsics: np.ndarray | None
    source: str


def default_intrinsics(profile: Any, width: int, height: int) -> np.ndarray:
    """K of an RGB image of `width`×`height` from the profile camera's horizontal field of view
    (square pixels, principal point at the centre), for logs that come without intrinsics."""
    from ..frame import intrinsics_matrix

    fx = 0.5 * width / np.tan(np.deg2rad(profile.camera.hfov_deg) / 2)
    return intrinsics_matrix(fx, fx, (width - 1) / 2, (height - 1) / 2)


def zones_from_ranges(profile: Any, range_m: np.ndarray, valid: np.ndarray,
                      k: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Real readings (R, C) → (planar depth in the RGB camera, valid, uv): the point at the
    reading along each zone's nominal centre ray (`range.reports` says radial or perpendicular),
    through the profile's extrinsics, projected with K. No-return zones are placed at 1 m."""
    from ..sim.geometry import project, rotation_matrix, zone_rays

    centre = zone_rays(profile, samples=1).centre.reshape(-1, 3)  # unit rays, sensor frame
    r = np.asarray(range_m, np.float64).reshape(-1)
    ok = np.asarray(valid, bool).reshape(-1) & np.isfinite(r) & (r > 0)
    radial = r / centre[:, 2] if profile.range.reports == "perpendicular" else r
    rot = rotation_matrix(profile.extrinsics.rotation_deg)
    t = np.asarray(profile.extrinsics.translation_m, np.float64)
    pts = centre * np.where(ok, radial, 1.0)[:, None] @ rot.T + t
    uv, z = project(pts, np.asarray(k, np.float64))
    ok &= z > 0
    shape = (profile.rows, profile.cols)
    return (np.where(ok, z, np.nan).astype(np.float32).reshape(shape), ok.reshape(shape),
            uv.astype(np.float32).reshape(*shape, 2))


def read_eth_tof_frame(path: str | Path, index: int) -> tuple[np.ndarray, np.ndarray]:
    """(distance_m (8, 8), valid (8, 8)) of frame `index` of an ETH Matrix-ToF `state_ToF.csv`,
    read with `dtofsim.fit.logs.read_eth_tof` (`sensors fit` keeps only the readings that have a
    Vicon reference; prediction needs every zone of one frame)."""
    from ..fit.logs import LogError, eth_valid, read_eth_tof

    path = Path(path)
    try:
        _, dist, nb, status = read_eth_tof(path)
    except LogError as exc:
        raise ValueError(f"zones {exc}") from None
    if not 0 <= index < len(dist):
        raise ValueError(f"index {index}: {path} holds {len(dist)} frames")
    return dist[index].reshape(8, 8), eth_valid(nb[index], status[index]).reshape(8, 8)


def _shard_zones(path: Path, index: int) -> tuple[dict[str, Any], str, str]:
    """(record, sensor name, profile TOML) of frame `index` of a shard directory or file."""
    from ..shards.reader import attrs_dict, open_shard, read_frame

    keys = ("rgb", "intrinsics", "zone_depth", "zone_valid", "zone_uv", "frame_index")
    if path.is_dir():
        from ..data import ShardDataset

        ds = ShardDataset(path)
        try:
            ds.locate(index)  # IndexError naming the folder and its length
            rec = ds.record(index)
            return rec, ds.attrs["sensor"], ds.attrs["profile_toml"]
        finally:
            ds.close()
    with open_shard(path) as f:
        attrs = attrs_dict(f)
        n = int(attrs["num_frames"])
        if not 0 <= index < n:
            raise ValueError(f"index {index}: {path} holds {n} frames")
        return read_frame(f, index, keys), attrs["sensor"], attrs["profile_toml"]


def load_zones(path: str | Path, profile: Any, *, index: int = 0, rgb_shape: tuple[int, int] | None = None,
               intrinsics: np.ndarray | None = None) -> ZoneInput:
    """The zones of `path` in any supported form (see the module docstring), on `profile`'s grid.

    `rgb_shape` (H, W) of the RGB image given separately and `intrinsics` (its K) are used to
    place a log without pixel positions; `index` picks the frame of a shard or a log."""
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"zones {path}: no such file or folder")
    rows, cols = profile.rows, profile.cols

    def grid(a: np.ndarray, what: str) -> None:
        if a.shape[:2] != (rows, cols):
            raise ValueError(f"zones {path}: {what} has {a.shape[0]}x{a.shape[1]} zones, the sensor "
                             f"{profile.name} has {rows}x{cols}")

    if path.is_dir() and (path / "state_ToF.csv").is_file():
        path = path / "state_ToF.csv"
    is_h5 = path.suffix in (".h5", ".hdf5")
    if path.is_dir() or (is_h5 and _is_shard(path)):
        rec, sensor, _ = _shard_zones(path, index)
        grid(rec["zone_depth"], f"the shard (sensor {sensor})")
        valid = np.asarray(rec["zone_valid"], bool)
        depth = np.where(valid, rec["zone_depth"], np.nan).astype(np.float32)
        return ZoneInput(depth, valid, np.asarray(rec["zone_uv"], np.float32), np.asarray(rec["rgb"]),
                         np.asarray(rec["intrinsics"], np.float64), f"shard {path} frame {index}")
    if is_h5:  # a ZJU-L5 frame
        import h5py

        try:
            with h5py.File(path, "r") as h:
                hist = np.asarray(h["hist_data"], np.float64).reshape(-1, 2)
                rects = np.asarray(h["fr"], np.float64).reshape(-1, 4)
                mask = np.asarray(h["mask"]).reshape(-1).astype(bool)
                rgb = np.asarray(h["rgb"], np.uint8) if "rgb" in h else None
        except (OSError, KeyError) as exc:
            raise ValueError(f"zones {path}: neither a dtofsim shard nor a ZJU-L5 frame "
                             f"(hist_data, fr, mask): {exc}") from None
        if hist.shape[0] != rows * cols:
            raise ValueError(f"zones {path}: {hist.shape[0]} zones, the sensor {profile.name} has {rows}x{cols}")
        valid = mask & np.isfinite(hist[:, 0]) & (hist[:, 0] > 0)
        # fr = [y0, x0, y1, x1], half-open pixel slices: the centre in pixel-centre coordinates, as the
        # zju-l5 dataset adapter reads it
        uv = np.stack([(rects[:, 1] + rects[:, 3]) / 2, (rects[:, 0] + rects[:, 2]) / 2], -1) - 0.5
        depth = np.where(valid, hist[:, 0], np.nan)  # ZJU-L5 stores planar depth
        return ZoneInput(depth.astype(np.float32).reshape(rows, cols), valid.reshape(rows, cols),
                         uv.astype(np.float32).reshape(rows, cols, 2), rgb, None, f"ZJU-L5 frame {path}")
    if path.suffix == ".npz":
        z = _npz(path)
        if "zone_depth" in z:  # `dtofsim simulate --out`
            for key in ("zone_valid", "zone_uv"):
                if key not in z:
                    raise ValueError(f"zones {path}: missing array '{key}' (have {sorted(z)})")
            try:
                valid = np.asarray(z["zone_valid"], bool)
                grid(valid, "zone_valid")
                grid(z["zone_depth"], "zone_depth")
                grid(z["zone_uv"], "zone_uv")
                depth = np.where(valid, z["zone_depth"], np.nan).astype(np.float32)
                rgb = np.asarray(z["rgb"], np.uint8) if "rgb" in z else None
                k = np.asarray(z["intrinsics"], np.float64) if "intrinsics" in z else None
                uv = np.asarray(z["zone_uv"], np.float32)
            except (TypeError, ValueError) as exc:
                if str(exc).startswith("zones "):  # grid()'s own message
                    raise
                raise ValueError(f"zones {path}: the arrays of a simulate output must be numeric ({exc})") from None
            if rgb is not None and (rgb.ndim != 3 or rgb.shape[2] != 3):
                raise ValueError(f"zones {path}: rgb has shape {rgb.shape}, expected (H, W, 3)")
            return ZoneInput(depth, valid, uv, rgb, k, f"simulate output {path}")
    if path.suffix == ".csv" and _is_eth_tof(path):
        if (rows, cols) != (8, 8):
            raise ValueError(f"zones {path}: an ETH Matrix-ToF log has 8x8 zones, the sensor {profile.name} "
                             f"has {rows}x{cols}")
        if rgb_shape is None:
            raise ValueError(f"zones {path}: a zone log carries no image: pass `rgb_shape`, the (H, W) of its RGB image")
        rng, ok = read_eth_tof_frame(path, index)
        h, w = rgb_shape
        k = default_intrinsics(profile, w, h) if intrinsics is None else np.asarray(intrinsics, np.float64)
        depth, valid, uv = zones_from_ranges(profile, rng, ok, k)
        how = "given intrinsics" if intrinsics is not None else f"the profile camera's {profile.camera.hfov_deg:g}° FoV"
        return ZoneInput(depth, valid, uv, None, k, f"ETH Matrix-ToF log {path} frame {index} (placed with {how})")
    depth, valid, uv = read_zones(path, rows, cols)
    return ZoneInput(depth, valid, uv, None, None, f"zones file {path}")


def _is_shard(path: Path) -> bool:
    import h5py

    try:
        with h5py.File(path, "r") as f:
            return "zone_depth" in f and "job_id" in f.attrs
    except OSError:
        return False


def _is_eth_tof(path: Path) -> bool:
    """A headerless 3-column numeric CSV (ETH Matrix-ToF `state_ToF.csv`), not the plain zones CSV."""
    with open(path, newline="") as f:
        first = f.readline().strip().split(",")
    try:
        [float(x) for x in first]
    except ValueError:
        return False
    return len(first) == 3
