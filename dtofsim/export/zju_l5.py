"""Export a shard directory to the ZJU-L5 layout (DELTAR, Li et al., ECCV 2022), which DELTAR,
DEPTHOR and CFPNet load for training and testing.

Written (the layout the `zju-l5` adapter, `dtofsim/datasets/zju_l5.py`, reads):

    OUT/data.json                 {"train": [{"filename": "shard-00000/000000.h5"}, ...], "test": [...]}
    OUT/shard-XXXXX/NNNNNN.h5     one file per frame (folder = the source shard, name = frame index):
        rgb        (480, 640, 3) uint8
        depth      (480, 640) float32: ground-truth planar depth, metres, 0 = unknown
        hist_data  (64, 2) float32: [mean, sigma] of each zone's distance distribution, metres
                   (0, 0 where `mask` is False)
        fr         (64, 4) float32: each zone's box [y0, x0, y1, x1] in RGB pixels
        mask       (64,) bool: the zone reports a target
    OUT/export.json               provenance and the intrinsics: `intrinsics` the shared K (null when
                                  frames differ), `frame_intrinsics` every file's K (no model reads it)

Conventions, as DELTAR's public loader and its NYUv2 simulation (`get_hist_parallel`) use them:
  * zone order is row-major from the top-left zone, index = row·8 + col, row 0 at the image top;
  * a box is a half-open pixel slice: the zone covers rows y0 ≤ y < y1 and columns x0 ≤ x < x1
    (DELTAR's simulated boxes are [sy, sx, sy + 56, sx + 56] for `depth[sy:sy + 56, sx:sx + 56]`).
    In dtofsim's pixel-centre convention (pixel i centred at i) the box spans [y0 - ½, y1 - ½], so
    its centre is ((y0 + y1)/2 - ½, (x0 + x1)/2 - ½) = the zone's `zone_uv`. Boxes keep their
    sub-pixel values and may pass the image edge, as real ZJU-L5 boxes do;
  * the box has the size of the zone's iFoV (`fill_factor` of the angular pitch) placed at the
    zone's planar depth (1 m where it has none) through the profile's extrinsics and projected with K,
    and is centred on the zone's `zone_uv` (which includes the `od` misalignment);
  * mean = `zone_depth`, the zone's planar depth in the RGB camera: what DELTAR's NYUv2 training
    histograms hold and what it compares with planar GT; sigma = `zone_sigma`, floored at
    `SIGMA_FLOOR_M` where the zone reports a target (DELTAR draws from Normal(mean, sigma));
  * frames of another size are resized to 640×480 (`resize_frame`: area for colour, nearest for
    depth) and the boxes scaled with them. ZJU-L5 files carry no intrinsics: K (after resizing)
    is written to each file's attributes and, per file, to `export.json`; frames from different
    cameras (procedural rooms vary fx) are exported with a warning, since the models assume one.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from ..atomic import atomic_output, atomic_write_text
from ..frame import Frame
from ..profile import SensorProfile, profile_from_toml_text
from ..shards.manifest import Manifest
from ..shards.reader import attrs_dict, open_shard, read_frame
from ..sim.geometry import project, rotation_matrix

__all__ = ["ExportReport", "export_zju_l5", "parse_split", "zone_boxes"]

ZJU_SIZE = (640, 480)  # (W, H) of every ZJU-L5 frame
ZJU_ZONES = (8, 8)
SIGMA_FLOOR_M = 1e-6
"""Smallest sigma written for a reported zone: DELTAR's Normal(mean, sigma) needs sigma > 0."""
LIBVER = ("v110", "v110")
_KEYS = ("rgb", "depth", "intrinsics", "zone_depth", "zone_valid", "zone_uv", "zone_sigma", "source", "frame_index")


@dataclass
class ExportReport:
    """What an export wrote."""

    out: Path
    frames: int
    splits: dict[str, int]
    resized_from: list[tuple[int, int]] = field(default_factory=list)  # (W, H) of resized frames
    intrinsics: dict[str, float] | None = None  # shared K after resizing; None when frames differ
    frame_intrinsics: dict[str, dict[str, float]] = field(default_factory=dict)  # file → its K (after resizing)

    def intrinsics_note(self) -> str | None:
        """A warning when the frames do not share one camera (ZJU-L5 models assume one K), else None."""
        if self.intrinsics is not None or not self.frame_intrinsics:
            return None
        fx = [k["fx"] for k in self.frame_intrinsics.values()]
        distinct = len({tuple(k.values()) for k in self.frame_intrinsics.values()})
        return (f"the {self.frames} frames have {distinct} different intrinsics (fx {min(fx):.1f}–{max(fx):.1f} px); "
                "models trained on ZJU-L5 assume its one camera: each frame's K is in export.json "
                "(frame_intrinsics) and in its file's attribute intrinsics_fx_fy_cx_cy")


def parse_split(text: str | None) -> dict[str, float]:
    """`train=0.9` or `train=0.8,val=0.1,test=0.1` → {name: fraction}; what is left goes to "test".

    "train" and "test" are always present (the loaders ask for them by name)."""
    text = "train=0.9" if text is None else text  # "" is a bad split, not the default
    out: dict[str, float] = {}
    for part in (p.strip() for p in text.split(",")):
        name, sep, value = part.partition("=")
        name = name.strip()
        try:
            frac = float(value)
        except ValueError:
            frac = float("nan")
        if not sep or not name or not 0.0 <= frac <= 1.0:
            raise ValueError(f"split {text!r}: expected name=fraction with 0 ≤ fraction ≤ 1, e.g. train=0.9, got {part!r}")
        if name in out:
            raise ValueError(f"split {text!r}: split {name!r} given twice")
        out[name] = frac
    total = sum(out.values())
    if total > 1.0 + 1e-9:
        raise ValueError(f"split {text!r}: fractions sum to {total:g}, more than 1")
    if "test" not in out:
        out["test"] = max(0.0, 1.0 - total)
    elif total < 1.0 - 1e-9:
        raise ValueError(f"split {text!r}: fractions sum to {total:g}; they must sum to 1 when 'test' is given")
    out.setdefault("train", 0.0)
    return out


def _split_names(fractions: dict[str, float], n: int) -> list[str]:
    """Contiguous blocks in frame order (neighbouring frames of a sequence stay in one split)."""
    names: list[str] = []
    cum = 0.0
    for name, frac in fractions.items():
        cum += frac
        end = n if cum >= 1.0 - 1e-9 else int(round(cum * n))
        names += [name] * (end - len(names))
    return (names + [next(reversed(fractions))] * n)[:n]


def zone_boxes(profile: SensorProfile, intrinsics: np.ndarray, uv: np.ndarray, depth_m: np.ndarray) -> np.ndarray:
    """(R·C, 4) zone boxes [y0, x0, y1, x1] as half-open pixel slices (see the module docstring).

    uv: (R, C, 2) each zone's pixel (x, y); depth_m: (R, C) planar depth of its return, NaN where
    none (the footprint is placed at 1 m there, as `zone_uv` is)."""
    z = profile.zones
    rows, cols = z.rows, z.cols
    pitch = np.deg2rad(np.asarray(z.fov_deg, np.float64) / np.array([cols, rows]))
    jc, ic = np.meshgrid(np.arange(cols) + 0.5 - cols / 2, np.arange(rows) + 0.5 - rows / 2)
    half = 0.5 * z.fill_factor
    corner = np.array([[-half, -half], [half, -half], [-half, half], [half, half]])
    ax = np.concatenate([jc[..., None], jc[..., None] + corner[:, 0]], -1) * pitch[0]  # (R, C, 5): centre, 4 corners
    ay = np.concatenate([ic[..., None], ic[..., None] + corner[:, 1]], -1) * pitch[1]
    dirs = np.stack([np.tan(ax), np.tan(ay), np.ones_like(ax)], -1)
    dirs /= np.linalg.norm(dirs, axis=-1, keepdims=True)
    d = np.asarray(depth_m, np.float64)
    d = np.where(np.isfinite(d) & (d > 0), d, 1.0)
    rot = rotation_matrix(profile.extrinsics.rotation_deg)
    t = (d[..., None] / dirs[..., 2])[..., None]  # along each ray to the zone's depth
    pts = (dirs * t) @ rot.T + np.asarray(profile.extrinsics.translation_m, np.float64)
    if not (pts[..., 2] > 0).all():
        raise ValueError(f"profile {profile.name!r}: part of a zone's footprint lies behind the RGB camera; "
                         "its boxes cannot be drawn")
    pix, _ = project(pts[:, :, 1:], np.asarray(intrinsics, np.float64))
    size = pix.max(axis=2) - pix.min(axis=2)  # (R, C, 2) extent of the projected footprint, pixels
    centre = np.asarray(uv, np.float64)  # centred on the zone's reported pixel
    lo, hi = centre - size / 2, centre + size / 2
    box = np.stack([lo[..., 1], lo[..., 0], hi[..., 1], hi[..., 0]], -1) + 0.5  # centre → slice convention
    return box.reshape(rows * cols, 4)


def _resize(rec: dict[str, Any]) -> tuple[dict[str, Any], tuple[float, float]]:
    from ..sources import resize_frame

    frame = Frame(rgb=rec["rgb"], depth=rec["depth"], intrinsics=rec["intrinsics"], source=rec.get("source", ""))
    small = resize_frame(frame, ZJU_SIZE)
    h, w = rec["rgb"].shape[:2]
    return {**rec, "rgb": small.rgb, "depth": small.depth, "intrinsics": small.intrinsics}, (ZJU_SIZE[0] / w, ZJU_SIZE[1] / h)


def frame_arrays(rec: dict[str, Any], profile: SensorProfile) -> dict[str, np.ndarray]:
    """One shard frame (a `read_frame` record) as the five ZJU-L5 datasets, at 640×480."""
    h, w = rec["rgb"].shape[:2]
    fr = zone_boxes(profile, rec["intrinsics"], rec["zone_uv"], rec["zone_depth"])
    if (w, h) != ZJU_SIZE:
        rec, (sx, sy) = _resize(rec)
        fr = fr * np.array([sy, sx, sy, sx])  # slice-convention edges scale exactly
    d = np.asarray(rec["zone_depth"], np.float64).reshape(-1)
    valid = np.asarray(rec["zone_valid"], bool).reshape(-1) & np.isfinite(d) & (d > 0)
    sigma = np.nan_to_num(np.asarray(rec["zone_sigma"], np.float64).reshape(-1), nan=0.0)
    hist = np.stack([np.where(valid, d, 0.0), np.where(valid, np.maximum(sigma, SIGMA_FLOOR_M), 0.0)], 1)
    depth = np.asarray(rec["depth"], np.float32)
    return {
        "rgb": np.ascontiguousarray(rec["rgb"], np.uint8),
        "depth": np.where(np.isfinite(depth) & (depth > 0), depth, 0.0).astype(np.float32),
        "hist_data": hist.astype(np.float32),
        "fr": fr.astype(np.float32),
        "mask": valid,
        "intrinsics": np.asarray(rec["intrinsics"], np.float64),
    }


def _write_h5(path: Path, arrays: dict[str, np.ndarray], attrs: dict[str, Any]) -> None:
    """Build the frame's file in memory (HDF5's core driver, as the shard writer does) and write
    the finished image atomically: HDF5 never meets a full disk, which it reports badly."""
    with h5py.File(f"{path.name}.{id(arrays)}", "w", driver="core", backing_store=False, libver=LIBVER,
                   track_order=True) as h:
        for name in ("rgb", "depth", "hist_data", "fr", "mask"):
            big = arrays[name].size > 1024
            h.create_dataset(name, data=arrays[name], track_times=False,
                             **({"compression": "gzip", "compression_opts": 4, "shuffle": True} if big else {}))
        for key, value in attrs.items():
            h.attrs[key] = value
        h.flush()
        image = h.id.get_file_image()
    with atomic_output(path, suffix=".h5", size=len(image)) as tmp:
        tmp.write_bytes(image)


def _k4(k: np.ndarray) -> dict[str, float]:
    return {"fx": float(k[0, 0]), "fy": float(k[1, 1]), "cx": float(k[0, 2]), "cy": float(k[1, 2])}


def export_zju_l5(shard_dir: str | Path, out_dir: str | Path, *, split: str | None = None, command: str = "",
                  on_frame: Callable[[int], None] | None = None) -> ExportReport:
    """Write every finished frame of a shard directory in the ZJU-L5 layout (module docstring)."""
    from .. import __version__

    src, out = Path(shard_dir), Path(out_dir)
    fractions = parse_split(split)
    man = Manifest.load(src)
    if (out / "data.json").exists():
        raise ValueError(f"{out}: already holds an export (data.json); choose another `out_dir`")
    if out.resolve() == src.resolve():
        raise ValueError(f"out_dir {out}: is the shard directory itself; choose another folder")
    names = sorted(man.shards)
    if not names:
        raise ValueError(f"{src}: the manifest lists no finished shard; nothing to export")
    order = _split_names(fractions, man.frames_done)
    lists: dict[str, list[dict[str, str]]] = {name: [] for name in fractions}
    report = ExportReport(out, 0, {})
    ks: set[tuple[float, ...]] = set()
    profile: SensorProfile | None = None
    for name in names:
        path = src / name
        with open_shard(path) as f:
            attrs = attrs_dict(f)
            if profile is None:
                profile = profile_from_toml_text(str(attrs["profile_toml"]), f"{path} (attribute profile_toml)")
                if (profile.rows, profile.cols) != ZJU_ZONES:
                    raise ValueError(f"{src}: sensor {profile.name!r} has {profile.rows}×{profile.cols} zones; "
                                     "the ZJU-L5 layout holds 8×8 zones")
            for i in range(int(attrs["num_frames"])):
                rec = read_frame(f, i, _KEYS)
                h, w = rec["rgb"].shape[:2]
                if (w, h) != ZJU_SIZE:
                    report.resized_from.append((w, h))
                arrays = frame_arrays(rec, profile)
                k = arrays["intrinsics"]
                ks.add(tuple(np.round(k.reshape(-1), 9)))
                rel = f"{Path(name).stem}/{int(rec['frame_index']):06d}.h5"
                report.frame_intrinsics[rel] = _k4(k)
                _write_h5(out / rel, arrays, {
                    "intrinsics_fx_fy_cx_cy": np.array([k[0, 0], k[1, 1], k[0, 2], k[1, 2]]),
                    "source": str(rec.get("source", "")), "frame_index": int(rec["frame_index"]),
                    "sensor": profile.name, "dtofsim_version": __version__,
                })
                lists[order[report.frames]].append({"filename": rel})
                report.frames += 1
                if on_frame is not None:
                    on_frame(1)
    assert profile is not None
    report.splits = {k: len(v) for k, v in lists.items()}
    report.intrinsics = dict(next(iter(report.frame_intrinsics.values()))) if len(ks) == 1 else None
    atomic_write_text(out / "export.json", json.dumps({
        "format": "zju-l5", "from": str(src.resolve()), "job_id": man.job_id, "sensor": profile.name,
        "frames": report.frames, "splits": report.splits, "intrinsics": report.intrinsics,
        "intrinsics_note": "the frames' shared K" if report.intrinsics is not None else report.intrinsics_note(),
        "frame_intrinsics": report.frame_intrinsics,
        "resized_frames": len(report.resized_from), "command": command, "dtofsim_version": __version__,
    }, indent=2) + "\n")
    atomic_write_text(out / "data.json", json.dumps(lists, indent=1) + "\n")  # last: marks a finished export
    return report


def datasets_toml(report: ExportReport, name: str = "export") -> str:
    """A `datasets.toml` entry that reads the export back through the `zju-l5` adapter."""
    lines = [f"[datasets.{name}]", 'adapter = "zju-l5"', f'root = "{report.out.resolve()}"', 'split = "test"']
    if report.intrinsics is not None:
        k = report.intrinsics
        lines.append(f"intrinsics = {{fx = {k['fx']!r}, fy = {k['fy']!r}, cx = {k['cx']!r}, cy = {k['cy']!r}}}")
    return "\n".join(lines) + "\n"
