"""`hypersim` adapter: Apple's Hypersim (Roberts et al., ICCV 2021), the DEPTHOR++ training set.

Layout (as downloaded; `root` holds the scene folders):
    <root>/<scene>/images/scene_cam_XX_geometry_hdf5/frame.NNNN.depth_meters.hdf5   (required)
    <root>/<scene>/images/scene_cam_XX_geometry_hdf5/frame.NNNN.semantic.hdf5       (NYU40, -1 unlabelled)
    <root>/<scene>/images/scene_cam_XX_geometry_hdf5/frame.NNNN.normal_cam.hdf5
    <root>/<scene>/images/scene_cam_XX_final_hdf5/frame.NNNN.diffuse_reflectance.hdf5
    <root>/<scene>/images/scene_cam_XX_final_hdf5/frame.NNNN.color.hdf5             (linear HDR)
    <root>/<scene>/images/scene_cam_XX_final_preview/frame.NNNN.tonemap.jpg
Optional files are used when present. `depth_meters` is the Euclidean distance to the camera
centre (radial), NaN where no geometry (→ unknown depth).

Camera: each scene's row of `metadata_camera_parameters.csv` (ml-hypersim `contrib/mikeroberts3000`;
`camera_parameters` key, or `<root>/metadata_camera_parameters.csv`, or the per-scene
`<root>/<scene>/metadata_camera_parameters_<scene>.csv`). Its `M_cam_from_uv` maps image uv in
[-1, 1] to camera rays (x right, y up, z backwards); many scenes use tilt-shift lenses, so the
principal point is off-centre and the image plane may be slightly tilted. `camera_from_uv` turns it
into the exact pinhole K (RQ decomposition) in a camera frame rotated by R from Hypersim's, so
planar depth = distance / |K⁻¹p| holds exactly. For an untilted, unshifted 1024×768 camera with
a 60° horizontal FOV this gives f = 886.81 px, the value DEPTHOR uses.

Keys: `scenes` (glob of scene folders, "ai_*"), `camera_parameters` (csv, relative to root),
`split_file` (`metadata_images_split_scene_v1.csv`; with `split` = train/val/test keeps the public
frames of that partition), `rgb` ("auto": tonemap.jpg, else color.hdf5 tonemapped; "tonemap";
"color"), `missing_rgb` ("error", or "grey": a mid-grey placeholder, said in `Frame.source`; the
shared sample has depth only). Material classes from NYU40 labels: 9 window → transparent,
19 mirror → mirror, other labelled → `default_material`, dark by albedo.
"""

from __future__ import annotations

import csv
from functools import lru_cache
from pathlib import Path

import numpy as np

from ..frame import Frame
from ..materials import MATERIALS
from .base import (
    DatasetError,
    FrameSequence,
    Item,
    check_same_shape,
    make_frame,
    materials_from_semantics,
    raw_to_planar_depth,
    reading,
)
from .entry import Entry, Key
from .folder import parse_material_ids
from .readers import read_rgb, tonemap_linear
from .registry import register

NYU40_MATERIALS = {9: "transparent", 19: "mirror"}  # NYU40: 9 window, 19 mirror
GREY = 128

KEYS = {
    "scenes": Key((str,), "ai_*", help="glob of scene folders under root"),
    "camera_parameters": Key((str,), None, help="metadata_camera_parameters.csv"),
    "split_file": Key((str,), None, help="metadata_images_split_scene_v1.csv"),
    "rgb": Key((str,), "auto", ("auto", "tonemap", "color"), "colour source"),
    "missing_rgb": Key((str,), "error", ("error", "grey"), "what to do without colour"),
}


def camera_from_uv(m_cam_from_uv: np.ndarray, width: int, height: int) -> tuple[np.ndarray, np.ndarray]:
    """Hypersim `M_cam_from_uv` → (K, R): pinhole K in pixels and the rotation R from Hypersim's
    camera axes (x right, y up, z back) to K's frame (x right, y down, z forward).

    Pixel centres: u = -1 + (2i + 1)/W left→right, v = 1 - (2j + 1)/H top→bottom (ml-hypersim's
    ray-casting notebook). Ray(p) = F·M·A⁻¹·p with F = diag(1, -1, -1) and p = A·(u, v, 1);
    RQ of (F·M·A⁻¹)⁻¹ = K·R.
    """
    from scipy.linalg import rq

    m = np.asarray(m_cam_from_uv, np.float64).reshape(3, 3)
    a = np.array([[width / 2, 0, width / 2 - 0.5], [0, -height / 2, height / 2 - 0.5], [0, 0, 1]])
    f = np.diag([1.0, -1.0, -1.0])
    k, r = rq(np.linalg.inv(f @ m @ np.linalg.inv(a)))
    d = np.diag(np.sign(np.diag(k)))  # make the diagonal of K positive: (K D)(D R) = K R
    k, r = k @ d, d @ r
    if np.linalg.det(r) < 0:  # p ~ -(K R) r as well; flips R to a proper rotation
        r = -r
    return k / k[2, 2], r @ f


def _read_h5(path: Path, key: str = "dataset") -> np.ndarray:
    import h5py

    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such file")
    with h5py.File(path, "r") as h:
        if key not in h:
            raise KeyError(f"{path}: no HDF5 dataset '{key}', has {sorted(h)}")
        return np.asarray(h[key][()])


@lru_cache(maxsize=64)
def _camera_rows(path: Path) -> dict[str, dict[str, str]]:
    with open(path, newline="", encoding="utf-8") as f:
        return {row["scene_name"]: row for row in csv.DictReader(f)}


def _camera_csv(entry: Entry, scene: str) -> Path:
    rel = entry.options.get("camera_parameters")
    candidates = (
        [entry.path(rel)]
        if rel
        else [entry.root / "metadata_camera_parameters.csv", entry.root / scene / f"metadata_camera_parameters_{scene}.csv"]
    )
    for c in candidates:
        if c.is_file():
            return c
    raise entry.fail(f"no camera parameters for scene '{scene}': none of {[str(c) for c in candidates]} exists")


def scene_camera(csv_path: Path, scene: str) -> tuple[np.ndarray, np.ndarray, tuple[int, int]]:
    """(K, R, (H, W)) of a Hypersim scene from its camera-parameter csv row."""
    with reading(csv_path, "camera parameters"):
        rows = _camera_rows(csv_path)
        if scene not in rows:
            raise KeyError(f"scene '{scene}' not in {csv_path}")
        row = rows[scene]
        m = np.array([float(row[f"M_cam_from_uv_{i}{j}"]) for i in range(3) for j in range(3)])
        h = int(float(row["settings_output_img_height"]))
        w = int(float(row["settings_output_img_width"]))
    k, r = camera_from_uv(m, w, h)
    return k, r, (h, w)


def _split_items(entry: Entry) -> list[tuple[str, str, int]]:
    path = entry.path(entry.options["split_file"])
    split = entry.options.get("split")
    with entry.context("split_file"), reading(path, "split_file"), open(path, newline="", encoding="utf-8") as f:
        rows = list(csv.DictReader(f))
    out = []
    for r in rows:
        if r.get("included_in_public_release", "True").strip().lower() != "true":
            continue
        if split is not None and r["split_partition_name"] != split:
            continue
        out.append((r["scene_name"], r["camera_name"], int(r["frame_id"])))
    if not out:
        raise entry.fail(f"split '{split}' selects no frame of {path}")
    return out


def _paths(root: Path, scene: str, cam: str, frame: int) -> dict[str, Path]:
    img = root / scene / "images"
    geo, fin = img / f"scene_{cam}_geometry_hdf5", img / f"scene_{cam}_final_hdf5"
    stem = f"frame.{frame:04d}"
    return {
        "depth": geo / f"{stem}.depth_meters.hdf5",
        "semantics": geo / f"{stem}.semantic.hdf5",
        "normals": geo / f"{stem}.normal_cam.hdf5",
        "albedo": fin / f"{stem}.diffuse_reflectance.hdf5",
        "color": fin / f"{stem}.color.hdf5",
        "tonemap": img / f"scene_{cam}_final_preview" / f"{stem}.tonemap.jpg",
    }


@register("hypersim", keys=KEYS, defaults={"depth_meaning": "radial", "bad_depth": "invalid"})
def open_hypersim(entry: Entry) -> FrameSequence:
    entry.require_root()
    if entry.options["depth_meaning"] != "radial":
        raise entry.fail("Hypersim depth_meters is radial (distance to the camera centre); remove depth_meaning")
    if entry.options.get("split_file"):
        keys = _split_items(entry)
    else:
        if entry.options.get("split") is not None:
            raise entry.fail("'split' needs 'split_file' (metadata_images_split_scene_v1.csv)")
        pattern = f"{entry.options['scenes']}/images/scene_cam_*_geometry_hdf5/frame.*.depth_meters.hdf5"
        found = sorted(entry.root.glob(pattern))
        if not found:
            raise entry.fail(f"no Hypersim depth file matches {entry.root}/{pattern}")
        keys = [
            (p.parents[2].name, p.parent.name[len("scene_") : -len("_geometry_hdf5")], int(p.name.split(".")[1]))
            for p in found
        ]
    items = []
    for scene, cam, frame in keys:
        items.append(Item(_paths(entry.root, scene, cam, frame), {"scene": scene, "camera": cam, "frame": frame}))
    mapping = parse_material_ids(entry, NYU40_MATERIALS)
    return FrameSequence(entry, items, lambda item: load_item(entry, item, mapping))


def _rgb(entry: Entry, f: dict[str, Path], shape: tuple[int, int]) -> tuple[np.ndarray, str, Path]:
    """(colour image, note for Frame.source, the file it came from)."""
    mode = entry.options["rgb"]
    if mode in ("auto", "tonemap") and f["tonemap"].is_file():
        with reading(f["tonemap"], "rgb"):
            return read_rgb(f["tonemap"]), "", f["tonemap"]
    if mode in ("auto", "color") and f["color"].is_file():
        with reading(f["color"], "rgb"):
            return tonemap_linear(_read_h5(f["color"]).astype(np.float32)), "", f["color"]
    if entry.options["missing_rgb"] == "grey":
        return np.full((*shape, 3), GREY, np.uint8), "; rgb missing: mid-grey placeholder", f["depth"]
    wanted = {"auto": "tonemap.jpg or color.hdf5", "tonemap": "tonemap.jpg", "color": "color.hdf5"}[mode]
    raise FileNotFoundError(f"no colour image ({wanted}) for {f['depth']}; set missing_rgb = \"grey\" to use a placeholder")


def load_item(entry: Entry, item: Item, mapping: dict[int, int]) -> Frame:
    f, x = item.files, item.extra
    k, r, (h, w) = scene_camera(_camera_csv(entry, x["scene"]), x["scene"])
    with reading(f["depth"], "depth_meters"):
        dist = _read_h5(f["depth"]).astype(np.float32)
    rgb, note, rgb_path = _rgb(entry, f, dist.shape)
    shapes = {"depth": (dist.shape, f["depth"]), "rgb": (rgb.shape, rgb_path)}
    albedo = normals = labels = None
    if f["albedo"].is_file():
        with reading(f["albedo"], "diffuse_reflectance"):
            a = _read_h5(f["albedo"]).astype(np.float32)
            albedo = np.clip(np.nan_to_num(a.mean(axis=2) if a.ndim == 3 else a), 0.0, 1.0)
        shapes["albedo"] = (albedo.shape, f["albedo"])
    if f["normals"].is_file():
        with reading(f["normals"], "normal_cam"):
            n = np.nan_to_num(_read_h5(f["normals"]).astype(np.float32), nan=0.0, posinf=0.0, neginf=0.0)
            normals = (n @ r.T.astype(np.float32)).astype(np.float32)  # Hypersim axes → K's frame
        shapes["normals"] = (normals.shape, f["normals"])
    if f["semantics"].is_file():
        with reading(f["semantics"], "semantic"):
            labels = _read_h5(f["semantics"])
        shapes["semantics"] = (labels.shape, f["semantics"])
    check_same_shape(entry, shapes)
    if dist.shape != (h, w):
        raise DatasetError(f"{f['depth']}: shape {dist.shape} differs from the camera csv's {(h, w)}")
    depth = raw_to_planar_depth(dist, entry, k, f["depth"])
    material = None
    if labels is not None:
        material = materials_from_semantics(
            labels, mapping, MATERIALS[entry.options["default_material"]], albedo, entry.options["dark_albedo"]
        )
    scene = {"dataset": "hypersim", "scene": x["scene"], "camera": x["camera"], "frame": x["frame"]}
    return make_frame(
        entry,
        f"{entry.name}:{f['depth']}{note}",
        rgb=rgb,
        depth=depth,
        intrinsics=k,
        albedo=albedo,
        normals=normals,
        material=material,
        scene=scene,
    )
