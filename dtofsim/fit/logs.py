"""Readers for real zone logs that come with a reference range: the input of `dtofsim sensors fit`.

Every reader returns a `ZoneLog`: flat records (one per frame and zone) of what the device
reported and what the reference says it should have reported, in the device's own convention
(radial or perpendicular, see `SensorProfile.range.reports`). Formats:

- ``eth-matrix-tof``: an ETH Matrix-ToF flight folder (`state_ToF.csv` + `state_Vicon.csv`): an
  ST VL53L5CX on a nano-drone flying at a panel tracked by Vicon. The reference is the panel's
  perpendicular distance (Surface.x − Drone.x) at the moment the frame measured, which is the ToF
  stamp minus a lag that the reader estimates itself (the ToF frames are stamped ≈100 ms late).
- ``zju-l5``: ZJU-L5 frames (`.h5` with `hist_data` μ/σ per zone, dense GT `depth`, zone
  rectangles `fr`, `mask`), the dataset DEPTHOR++ evaluates on (§IV); the reference is the median
  GT depth inside each zone's rectangle.
- ``csv``: one row per frame and zone, columns ``frame, zone, range_m, valid, reference_m`` and,
  optionally, ``status`` (device code; without a ``valid`` column, valid = status 5 or 9, ST's
  rule) and ``reflectance``; or an ``.npz`` with arrays of the same names (README, "A new sensor").
"""

from __future__ import annotations

import csv
import dataclasses
import warnings
import zipfile
from collections import defaultdict
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .scene import ETH_PANEL, EthPanel, PanelScene, concat_scenes, floor_offsets, sensor_rotation

__all__ = ["FORMATS", "ST_VALID_STATUS", "LogError", "ZoneLog", "concat_logs", "estimate_lag_ms", "eth_valid",
           "read_csv_log", "read_eth_matrix_tof", "read_eth_tof", "read_log", "read_zju_l5"]

FORMATS = ("eth-matrix-tof", "zju-l5", "csv")
ST_VALID_STATUS = (5, 9)
"""VL53L5CX target status codes that mean a valid range (ST UM2884)."""
ST_VL53L5CX = "ST VL53L5CX"
"""The sensor of the ETH Matrix-ToF flights and of ZJU-L5 (DEPTHOR++ §IV)."""


class LogError(ValueError):
    """A capture cannot be read or has no usable reference: the message names the file."""


@dataclass(frozen=True)
class ZoneLog:
    """Real readings with a reference, one record per (frame, zone); ranges in metres.

    Attributes:
        source: the file or folder read.
        rows, cols: the zone grid of the device.
        frame, zone: (N,) int frame index and row-major zone index of each record.
        range_m: (N,) reported range (NaN where the device reported nothing).
        valid: (N,) bool, the device marked the return valid.
        status: (N,) int device status code (−1 where the format has none).
        reference_m: (N,) reference range in the device's convention.
        reflectance: (N,) target reflectance where known, else NaN.
        lag_ms: estimated clock lag of the ranges behind the reference (None if not estimated).
        note: what the reader selected and why (shown in the fit report).
        capture: (N,) int index of the capture each record comes from (None: all from one);
            `names` the captures' sources in that order.
        scene: what the sensor saw in each frame (`dtofsim.fit.scene.PanelScene`, indexed by
            `frame`), so a fit simulates the capture itself; None: a plane at the reference range.
        prev_status: (N,) the device's status of the same zone in the previous frame (−1 where
            unknown): what firmware.consecutive's analysis needs.
        device: the sensor the format is of ("ST VL53L5CX" for ETH Matrix-ToF and ZJU-L5), "" where
            it does not say (a plain table); `sensors fit` warns when the base profile is another.
    """

    source: str
    rows: int
    cols: int
    frame: np.ndarray
    zone: np.ndarray
    range_m: np.ndarray
    valid: np.ndarray
    status: np.ndarray
    reference_m: np.ndarray
    reflectance: np.ndarray
    lag_ms: float | None = None
    note: str = ""
    capture: np.ndarray | None = None
    names: tuple[str, ...] = ()
    scene: PanelScene | None = None
    prev_status: np.ndarray | None = None
    device: str = ""

    @property
    def n_frames(self) -> int:
        return int(np.unique(self.frame).size)

    @property
    def captures(self) -> np.ndarray:
        """(N,) capture index of every record (zeros for a single capture)."""
        return np.zeros(self.frame.size, np.int64) if self.capture is None else self.capture

    @property
    def capture_names(self) -> tuple[str, ...]:
        """The captures' sources, by capture index."""
        return self.names or (self.source,)

    def subset(self, keep: np.ndarray, source: str | None = None) -> ZoneLog:
        """The records under the boolean mask `keep` (frames, scene and capture indices kept)."""
        k = np.asarray(keep, bool)
        return dataclasses.replace(self, source=self.source if source is None else source, frame=self.frame[k],
                                   zone=self.zone[k], range_m=self.range_m[k], valid=self.valid[k],
                                   status=self.status[k], reference_m=self.reference_m[k],
                                   reflectance=self.reflectance[k],
                                   capture=None if self.capture is None else self.capture[k],
                                   prev_status=None if self.prev_status is None else self.prev_status[k])

    def split(self) -> list[ZoneLog]:
        """One log per capture (each keeps the shared frame numbering and scene)."""
        cap = self.captures
        names = self.capture_names
        return [dataclasses.replace(self.subset(cap == c, names[c]), names=(names[c],), capture=None)
                for c in range(len(names)) if np.any(cap == c)]

    def __len__(self) -> int:
        return int(self.frame.size)


def concat_logs(logs: list[ZoneLog]) -> ZoneLog:
    """Several captures of one device as one log: frame indices kept apart, each record's
    capture index kept (`ZoneLog.capture`), scenes joined where every capture has one."""
    if not logs:
        raise LogError("no capture given")
    if len({(lg.rows, lg.cols) for lg in logs}) > 1:
        raise LogError("captures have different zone grids: " + ", ".join(f"{lg.source} {lg.rows}×{lg.cols}" for lg in logs))
    if len(logs) == 1:
        return logs[0]
    scenes = [lg.scene for lg in logs]
    with_scene = all(sc is not None for sc in scenes)
    offset = 0
    frames: list[np.ndarray] = []
    capture: list[np.ndarray] = []
    names: list[str] = []
    for lg in logs:
        frames.append(lg.frame + offset)
        capture.append(lg.captures + len(names))
        names.extend(lg.capture_names)
        if with_scene and lg.scene is not None:
            offset += len(lg.scene)
        else:
            offset += int(lg.frame.max()) + 1 if lg.frame.size else 0
    cat = lambda name: np.concatenate([getattr(lg, name) for lg in logs])  # noqa: E731
    lags = [lg.lag_ms for lg in logs if lg.lag_ms is not None]
    scene = concat_scenes([sc for sc in scenes if sc is not None]) if with_scene else None
    prev = None
    if all(lg.prev_status is not None for lg in logs):
        prev = np.concatenate([lg.prev_status for lg in logs if lg.prev_status is not None])
    return ZoneLog(source=" + ".join(lg.source for lg in logs), rows=logs[0].rows, cols=logs[0].cols,
                   frame=np.concatenate(frames), zone=cat("zone"), range_m=cat("range_m"), valid=cat("valid"),
                   status=cat("status"), reference_m=cat("reference_m"), reflectance=cat("reflectance"),
                   lag_ms=float(np.median(lags)) if lags else None, note=" | ".join(lg.note for lg in logs),
                   capture=np.concatenate(capture), names=tuple(names), scene=scene, prev_status=prev,
                   device=" + ".join(sorted({lg.device for lg in logs if lg.device})))


# ------------------------------------------------------------------------------------------
# ETH Matrix-ToF flights
# ------------------------------------------------------------------------------------------


def read_eth_tof(path: Path) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(timestamps_ms (F,), distance_m (F, 64), nb_targets (F, 64), status (F, 64)) of an ETH
    Matrix-ToF `state_ToF.csv`: per frame a timestamp line, then 64 `distance_mm,nb_targets,status`
    lines (zones row-major). The one reader of that file (`sensors fit`, `predict --zones`)."""
    try:
        raw = np.loadtxt(path, delimiter=",", dtype=np.float64, ndmin=2)
    except (OSError, ValueError) as exc:
        raise LogError(f"{path}: not a VL53L5CX zone log (blocks of 65 lines 'distance_mm,nb_targets,status'): {exc}") from None
    if raw.shape[1] != 3 or raw.shape[0] == 0 or raw.shape[0] % 65:
        raise LogError(f"{path}: expected blocks of 65 lines of 3 columns (a timestamp line, then 64 zones), "
                       f"got {raw.shape[0]} lines of {raw.shape[1]} columns")
    blocks = raw.reshape(-1, 65, 3)
    return blocks[:, 0, 0], blocks[:, 1:, 0] / 1000.0, blocks[:, 1:, 1], blocks[:, 1:, 2].astype(np.int64)


def _read_vicon(path: Path) -> dict[str, tuple[np.ndarray, np.ndarray, np.ndarray | None]]:
    """Body name → (timestamps_ms (T,), mean position (T, 3), mean unit quaternion (T, 4) w, x, y, z
    or None where the rows have no attitude); rows sharing a stamp are averaged."""
    acc: dict[str, dict[int, list[list[float]]]] = defaultdict(lambda: defaultdict(list))
    try:
        with path.open(newline="") as fh:
            reader = csv.reader(fh)
            header = next(reader, None)
            if header is None:
                raise LogError(f"{path}: empty: expected the header 'name,timeStamp,posx,posy,posz,…' and Vicon rows")
            if [h.strip() for h in header[:5]] != ["name", "timeStamp", "posx", "posy", "posz"]:
                raise LogError(f"{path}: expected the header 'name,timeStamp,posx,posy,posz,…', got {','.join(header)!r}")
            with_quat = [h.strip() for h in header[5:9]] == ["qw", "qx", "qy", "qz"]
            width = 7 if with_quat else 3
            for line, row in enumerate(reader, start=2):
                if not row:
                    continue
                try:
                    acc[row[0]][int(float(row[1]))].append([float(v) for v in row[2:2 + width]])
                except (ValueError, IndexError):
                    raise LogError(f"{path}: line {line}: expected name,timeStamp,posx,posy,posz, got {row!r}") from None
    except (OSError, UnicodeDecodeError, csv.Error) as exc:
        raise LogError(f"{path}: cannot read the Vicon log: {exc}") from None
    out = {}
    for name, by_t in acc.items():
        t = np.array(sorted(by_t), np.float64)
        rows = [by_t[int(k)] for k in t]
        if any(len(r) != len(rows[0][0]) for group in rows for r in group):
            raise LogError(f"{path}: body '{name}': rows of different lengths")
        mean = np.array([np.mean(group, axis=0) for group in rows])
        quat = None
        if mean.shape[1] == 7:
            quat = mean[:, 3:7] / np.maximum(np.linalg.norm(mean[:, 3:7], axis=1, keepdims=True), 1e-12)
        out[name] = (t, mean[:, :3], quat)
    return out


def estimate_lag_ms(tof_ms: np.ndarray, measured_m: np.ndarray, ref_t_ms: np.ndarray, ref_m: np.ndarray,
                    max_lag_ms: float = 300.0, step_ms: float = 5.0) -> tuple[float, float]:
    """The lag L that best aligns `measured_m` (stamped `tof_ms`) with the reference at t − L.

    Grid search over [−max_lag, max_lag] minimising the median absolute deviation of the residual:
    robust to the dropouts and wrong returns that a least-squares alignment would chase.
    Returns (lag_ms, MAD of the residual at that lag in metres).
    """
    ok = np.isfinite(measured_m)
    lags = np.arange(-max_lag_ms, max_lag_ms + step_ms / 2, step_ms)
    best = (0.0, np.inf)
    for lag in lags:
        res = measured_m[ok] - np.interp(tof_ms[ok] - lag, ref_t_ms, ref_m)
        mad = float(np.median(np.abs(res - np.median(res))))
        if mad < best[1]:
            best = (float(lag), mad)
    return best


def eth_valid(nb_targets: np.ndarray, status: np.ndarray) -> np.ndarray:
    """Valid ETH Matrix-ToF readings: a target reported (nb_targets ≥ 1) with a valid ST status
    (5 or 9, UM2884). The flights' firmware reports one target per zone (nb_targets is 0 or 1)."""
    return np.isin(np.asarray(status).astype(np.int64), ST_VALID_STATUS) & (np.asarray(nb_targets) > 0)


def read_eth_matrix_tof(folder: str | Path, lag_ms: float | None = None, zones: tuple[int, ...] = (27, 28, 35, 36),
                        max_offaxis_deg: float = 45.0 / 8.0, fov_deg: float = 45.0, drone: str = "Drone",
                        target: str = "Surface", min_coverage: float = 0.3, panel: EthPanel = ETH_PANEL,
                        target_reflectance: float = 0.45) -> ZoneLog:
    """An ETH Matrix-ToF flight folder → records of `zones` (default the centre 2×2) vs the panel.

    The reference is the panel's perpendicular distance Surface.x − Drone.x (the drone flies along
    x at a panel facing it), interpolated at the ToF stamp minus `lag_ms` (estimated when None).
    With the drone's attitude in the Vicon log (`qw, qx, qy, qz`), the reader also rebuilds what
    the sensor saw in every frame (`ZoneLog.scene`, `dtofsim.fit.scene.PanelScene`: the panel of
    `panel`'s size and `target_reflectance` on the floor, the sensor's pose from the drone's with
    roll and pitch offsets calibrated on the floor), and keeps the frames in flight in which the
    selected zones see at least `min_coverage` of their iFoV on the panel; a fit then simulates
    that scene, partial panel, floor, tilt and all. Without attitude it keeps, as before, frames
    whose panel centre lies within `max_offaxis_deg` of the axis with the floor clear of the zones
    (positions only), and a fit simulates planes. `drone` and `target` name the Vicon bodies.
    """
    root = Path(folder)
    tof_path, vicon_path = root / "state_ToF.csv", root / "state_Vicon.csv"
    if not tof_path.is_file():
        raise LogError(f"{root}: not an ETH Matrix-ToF flight folder (no state_ToF.csv)")
    if not vicon_path.is_file():
        raise LogError(f"{root}: no reference: state_Vicon.csv is missing, so nothing can be fitted")
    t_tof, dist, nb, status = read_eth_tof(tof_path)
    bodies = _read_vicon(vicon_path)
    for body in (drone, target):
        if body not in bodies or bodies[body][0].size < 2:
            raise LogError(f"{vicon_path}: no reference: no '{body}' rows (bodies: {', '.join(sorted(bodies)) or 'none'})")
    t_d, p_d, q_d = bodies[drone]
    t_s, p_s, _ = bodies[target]
    surf = np.stack([np.interp(t_d, t_s, p_s[:, i]) for i in range(3)], axis=1)
    ref = surf[:, 0] - p_d[:, 0]
    overlap = min(t_tof.max(), t_d.max()) - max(t_tof.min(), t_d.min())
    if overlap < 0.5 * (t_tof.max() - t_tof.min()):
        raise LogError(f"{root}: the clocks do not match: ToF stamps {t_tof.min():.0f}–{t_tof.max():.0f} ms, "
                       f"Vicon stamps {t_d.min():.0f}–{t_d.max():.0f} ms overlap for {max(overlap, 0):.0f} ms only")
    z = np.asarray(zones, np.int64)
    valid = eth_valid(nb, status)
    centre = np.where(valid[:, z], dist[:, z], np.nan)
    with warnings.catch_warnings():  # frames where no selected zone is valid give NaN, as meant
        warnings.simplefilter("ignore", RuntimeWarning)
        centre_med = np.nanmedian(centre, axis=1)
    if lag_ms is None:
        lag, mad = estimate_lag_ms(t_tof, centre_med, t_d, ref)
        if not np.isfinite(mad) or mad > 0.1:
            raise LogError(f"{root}: the clocks do not match: no lag within ±300 ms aligns the ToF ranges with the "
                           f"Vicon reference (best {lag:+.0f} ms leaves a MAD of {mad * 1000:.0f} mm)")
        lag_ms = lag
    t_meas = t_tof - lag_ms
    r = np.interp(t_meas, t_d, ref)
    height = np.interp(t_meas, t_d, p_d[:, 2])
    in_time = (t_meas >= t_d.min()) & (t_meas <= t_d.max()) & (r > 0)
    scene = None
    if q_d is not None:
        scene, calib = _eth_scene(t_tof, t_meas, t_d, p_d, q_d, surf, dist, valid, r, panel, target_reflectance)
        cover = scene.coverage(np.arange(t_tof.size), z).mean(axis=1)
        sees = in_time & (height > 0.1) & (cover >= min_coverage)
        how = f"≥ {min_coverage:g} of the zones on the panel, in flight; {calib}"
    else:
        dy = np.interp(t_meas, t_d, surf[:, 1] - p_d[:, 1])
        dz = np.interp(t_meas, t_d, surf[:, 2] - p_d[:, 2])
        pitch = np.deg2rad(fov_deg / 8.0)
        rows_off = np.abs(z // 8 - 3.5).max() + 0.5  # lower edge of the lowest selected zone, in pitches
        sees = ((np.abs(np.degrees(np.arctan2(dy, r))) <= max_offaxis_deg)
                & (np.abs(np.degrees(np.arctan2(dz, r))) <= max_offaxis_deg)
                & (height > r * np.tan(rows_off * pitch)) & in_time)
        how = f"panel within {max_offaxis_deg:.2f}° of the axis, floor clear; no attitude, so no scene"
    f_idx = np.nonzero(sees)[0]
    if f_idx.size == 0:
        raise LogError(f"{root}: no frame in which the selected zones {list(zones)} see the panel")
    n = f_idx.size * z.size
    fr = np.repeat(f_idx, z.size)
    zz = np.tile(z, f_idx.size)
    rng_m = dist[fr, zz]
    note = f"{f_idx.size} of {t_tof.size} frames, zones {list(zones)}, lag {lag_ms:.0f} ms ({how})"
    return ZoneLog(source=str(root), rows=8, cols=8, frame=fr, zone=zz,
                   range_m=np.where(nb[fr, zz] > 0, rng_m, np.nan), valid=valid[fr, zz], status=status[fr, zz],
                   reference_m=np.repeat(r[f_idx], z.size), reflectance=np.full(n, np.nan), lag_ms=float(lag_ms),
                   note=note, scene=scene, prev_status=np.where(fr > 0, status[np.maximum(fr - 1, 0), zz], -1),
                   device=ST_VL53L5CX)


def _eth_scene(t_tof: np.ndarray, t_meas: np.ndarray, t_d: np.ndarray, p_d: np.ndarray, q_d: np.ndarray,
               surf: np.ndarray, dist: np.ndarray, valid: np.ndarray, r: np.ndarray, panel: EthPanel,
               reflectance: float) -> tuple[PanelScene, str]:
    """The flight's `PanelScene` at the moments the ToF frames measured (`t_meas`, ms), and a note
    of the calibration."""
    q = q_d.copy()
    flip = np.cumsum(np.r_[0, (np.einsum("ij,ij->i", q[1:], q[:-1]) < 0).astype(int)]) % 2 == 1
    q[flip] *= -1.0  # one hemisphere, so component-wise interpolation is safe
    at = lambda arr, t: np.stack([np.interp(t, t_d, arr[:, k]) for k in range(arr.shape[1])], axis=1)  # noqa: E731
    pos = at(p_d, t_meas)
    quat = at(q, t_meas)
    half = 33.0
    vel = (at(p_d, t_meas + half) - at(p_d, t_meas - half)) / (2 * half / 1000.0)
    roll_off, pitch_off = floor_offsets(quat, pos[:, 2], dist, valid, r)
    stamps = np.unique(t_tof)
    period = float(np.median(np.diff(stamps))) / 1000.0 if stamps.size > 1 else 1 / 15
    s = at(surf, t_meas)
    scene = PanelScene(rotation=sensor_rotation(quat, roll_off, pitch_off) @ panel.mount(), position_m=pos, velocity_m_s=vel,
                       panel_x_m=s[:, 0], panel_y_m=s[:, 1] + panel.y_offset_m, panel_top_m=s[:, 2],
                       panel_width_m=panel.width_m, panel_reflectance=float(reflectance),
                       floor_reflectance=panel.floor_reflectance, frame_period_s=period, timing_s=panel.timing_width_s)
    calib = f"sensor attitude = Vicon − (roll {np.degrees(roll_off):+.1f}°, pitch {np.degrees(pitch_off):+.1f}°) from the floor"
    return scene, calib


# ------------------------------------------------------------------------------------------
# ZJU-L5 frames and plain tables
# ------------------------------------------------------------------------------------------


def read_zju_l5(paths: list[str | Path] | str | Path) -> ZoneLog:
    """ZJU-L5 `.h5` frames (or a folder of them) → 8×8 records: `hist_data[:, 0]` (mean, m) vs the
    median dense GT `depth` inside each zone rectangle `fr` ([y0, x0, y1, x1], clipped to the image);
    `mask` is the validity. Both are planar depth, as ZJU-L5 stores them."""
    import h5py

    items = [Path(p) for p in ([paths] if isinstance(paths, str | Path) else paths)]
    files: list[Path] = []
    for p in items:
        files.extend(sorted(p.rglob("*.h5")) if p.is_dir() else [p])
    if not files:
        raise LogError(f"{', '.join(map(str, items))}: no ZJU-L5 .h5 frames found")
    recs: dict[str, list[np.ndarray]] = defaultdict(list)
    for i, f in enumerate(files):
        try:
            with h5py.File(f, "r") as h:
                hist = np.asarray(h["hist_data"], np.float64).reshape(-1, 2)
                depth = np.asarray(h["depth"], np.float64)
                rects = np.asarray(h["fr"], np.float64).reshape(-1, 4)
                mask = np.asarray(h["mask"]).reshape(-1).astype(bool)
        except (OSError, KeyError) as exc:
            raise LogError(f"{f}: not a ZJU-L5 frame (needs hist_data, depth, fr, mask): {exc}") from None
        if hist.shape[0] != 64 or rects.shape[0] != 64 or mask.size != 64:
            raise LogError(f"{f}: expected 64 zones in hist_data, fr and mask, got {hist.shape[0]}, {rects.shape[0]}, {mask.size}")
        h_img, w_img = depth.shape
        ref = np.full(64, np.nan)
        for k, (y0, x0, y1, x1) in enumerate(rects):  # 64 rectangles: a per-zone crop, not a per-pixel loop
            ys = slice(int(max(0, np.floor(y0))), int(min(h_img, np.ceil(y1))))
            xs = slice(int(max(0, np.floor(x0))), int(min(w_img, np.ceil(x1))))
            crop = depth[ys, xs]
            crop = crop[np.isfinite(crop) & (crop > 0)]
            if crop.size:
                ref[k] = np.median(crop)
        recs["frame"].append(np.full(64, i))
        recs["zone"].append(np.arange(64))
        recs["range_m"].append(np.where(mask, hist[:, 0], np.nan))
        recs["valid"].append(mask)
        recs["reference_m"].append(ref)
    a = {k: np.concatenate(v) for k, v in recs.items()}
    keep = np.isfinite(a["reference_m"])
    if not keep.any():
        raise LogError(f"{files[0]}: no reference: the GT depth is empty in every zone rectangle")
    n = int(keep.sum())
    return ZoneLog(source=str(items[0]) if len(items) == 1 else f"{len(files)} ZJU-L5 frames", rows=8, cols=8,
                   frame=a["frame"][keep], zone=a["zone"][keep], range_m=a["range_m"][keep], valid=a["valid"][keep],
                   status=np.full(n, -1), reference_m=a["reference_m"][keep], reflectance=np.full(n, np.nan),
                   note=f"{len(files)} frames, reference = median GT depth per zone rectangle", device=ST_VL53L5CX)


def read_csv_log(path: str | Path, rows: int, cols: int) -> ZoneLog:
    """A plain `.csv` (header row) or `.npz` table; see the module docstring for the columns."""
    p = Path(path)
    cols_: dict[str, np.ndarray] = {}
    try:
        if p.suffix == ".npz":
            with np.load(p, allow_pickle=False) as z:
                cols_ = {k: np.asarray(z[k]) for k in z.files}
        else:
            with p.open(newline="", encoding="utf-8") as fh:
                reader = csv.DictReader(fh)
                data = list(reader)
                names = {n.strip(): n for n in (reader.fieldnames or [])}
            for name, raw in names.items():
                try:
                    cols_[name] = np.array([float(row[raw]) if (row[raw] or "").strip() != "" else np.nan
                                            for row in data])
                except ValueError:
                    raise LogError(f"{p}: column '{name}' holds a value that is not a number") from None
    except (OSError, ValueError, EOFError, UnicodeDecodeError, csv.Error, zipfile.BadZipFile) as exc:
        if isinstance(exc, LogError):
            raise
        raise LogError(f"{p}: cannot read as a .csv/.npz table of numbers: {exc}") from None
    try:
        cols_ = {k: np.asarray(v, np.float64) for k, v in cols_.items()}
    except (ValueError, TypeError) as exc:
        raise LogError(f"{p}: every column must hold numbers ({exc})") from None
    if any(v.ndim != 1 for v in cols_.values()):
        raise LogError(f"{p}: every column must be one-dimensional, got shapes "
                       f"{ {k: v.shape for k, v in cols_.items()} }")
    for need in ("frame", "zone", "range_m", "reference_m"):
        if need not in cols_:
            if need == "reference_m":
                raise LogError(f"{p}: no reference: column 'reference_m' is missing (columns: {', '.join(sorted(cols_))})")
            raise LogError(f"{p}: column '{need}' is missing (columns: {', '.join(sorted(cols_))})")
    if "valid" not in cols_ and "status" not in cols_:
        raise LogError(f"{p}: needs a 'valid' (0/1) or a 'status' column")
    n = cols_["frame"].size
    if any(v.size != n for v in cols_.values()):
        raise LogError(f"{p}: columns have different lengths")
    zone = cols_["zone"].astype(np.int64)
    if n == 0 or zone.min() < 0 or zone.max() >= rows * cols:
        raise LogError(f"{p}: column 'zone': expected indices in [0, {rows * cols}) for a {rows}×{cols} sensor")
    status = np.nan_to_num(cols_.get("status", np.full(n, -1.0)), nan=-1).astype(np.int64)
    valid = cols_["valid"].astype(bool) if "valid" in cols_ else np.isin(status, ST_VALID_STATUS)
    ref = cols_["reference_m"].astype(np.float64)
    if not np.isfinite(ref).any():
        raise LogError(f"{p}: no reference: column 'reference_m' holds no finite value")
    keep = np.isfinite(ref)
    refl = cols_.get("reflectance", np.full(n, np.nan)).astype(np.float64)
    return ZoneLog(source=str(p), rows=rows, cols=cols, frame=cols_["frame"].astype(np.int64)[keep], zone=zone[keep],
                   range_m=cols_["range_m"].astype(np.float64)[keep], valid=valid[keep], status=status[keep],
                   reference_m=ref[keep], reflectance=refl[keep], note=f"{int(keep.sum())} records")


def read_log(paths: list[str | Path], fmt: str | None, rows: int, cols: int) -> ZoneLog:
    """Read one or more captures of format `fmt` (guessed from the first path when None)."""
    if not paths:
        raise LogError("no capture given")
    first = Path(paths[0])
    if fmt is None:
        if first.is_dir() and (first / "state_ToF.csv").exists():
            fmt = "eth-matrix-tof"
        elif first.suffix == ".h5" or (first.is_dir() and any(first.rglob("*.h5"))):
            fmt = "zju-l5"
        elif first.suffix in (".csv", ".npz"):
            fmt = "csv"
        else:
            raise LogError(f"{first}: cannot tell the capture format; give `fmt` ({', '.join(FORMATS)})")
    if fmt not in FORMATS:
        raise LogError(f"{first}: unknown capture format {fmt!r}; known: {', '.join(FORMATS)}")
    for p in paths:
        if not Path(p).exists():
            raise LogError(f"{p}: no such file or folder")
    if fmt == "zju-l5":
        return read_zju_l5(list(paths))
    if fmt == "eth-matrix-tof":
        logs = [read_eth_matrix_tof(p) for p in paths]
    else:
        logs = [read_csv_log(p, rows, cols) for p in paths]
    return concat_logs(logs)
