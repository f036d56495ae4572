"""Dataset registry and adapters (issue 3, "Datasets"): fixtures written in each real format, the
real samples in ../shared/data, bad input, lazy loading and the `dtofsim datasets` CLI."""

from __future__ import annotations

import os
import textwrap
from pathlib import Path

import h5py
import numpy as np
import pytest
from click.testing import CliRunner
from hypothesis import given, settings
from hypothesis import strategies as st
from sharedkit import needs_shared as needs_shared_data

from dtofsim import MATERIALS, Frame, Measurement, datasets
from dtofsim.datasets import DatasetError
from dtofsim.datasets.hypersim import camera_from_uv
from dtofsim.datasets.readers import read_pfm
from dtofsim.labels import LOW_SIGNAL
from fixtures_datasets import (
    hypersim_frame_paths,
    hypersim_uv_rays,
    rand_rgb,
    write_exr,
    write_h5,
    write_hypersim_camera_csv,
    write_json,
    write_nyu_mat,
    write_pfm,
    write_png16,
    write_rgb,
    write_zju_h5,
    zju_zones,
)

REPO = Path(__file__).resolve().parents[1]
SHARED = Path(__file__).resolve().parents[2] / "shared" / "data"
needs_shared = needs_shared_data()


def toml(tmp_path: Path, body: str, name: str = "datasets.toml") -> Path:
    p = tmp_path / name
    p.write_text(textwrap.dedent(body))
    return p


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(np.random.SeedSequence([0, 3]))


def redwood_like(tmp_path: Path, rng: np.random.Generator, n: int = 3, h: int = 12, w: int = 16) -> list[np.ndarray]:
    raws = []
    for i in range(n):
        write_rgb(tmp_path / "d" / "color" / f"{i:05d}.png", rand_rgb(rng, h, w))
        raw = rng.integers(300, 5000, (h, w)).astype(np.uint16)
        raw[0, : i + 1] = 0
        write_png16(tmp_path / "d" / "depth" / f"{i:05d}.png", raw)
        raws.append(raw)
    return raws


FOLDER = """
[datasets.f]
adapter = "folder"
root = "d"
rgb = "color/*.png"
depth = "depth/*.png"
depth_scale = 0.001
invalid_depth = 0
intrinsics = {{ fx = 20.0, fy = 21.0, cx = 7.5, cy = 5.5 }}
{extra}
"""


# ---- folder adapter --------------------------------------------------------------------------

def test_folder_png16_values_indexing_and_slices(tmp_path, rng):
    raws = redwood_like(tmp_path, rng)
    ds = datasets.open("f", toml(tmp_path, FOLDER.format(extra="")))
    assert len(ds) == 3
    f = ds[-1]
    assert isinstance(f, Frame)
    np.testing.assert_allclose(f.depth, raws[2].astype(np.float64) * 0.001, rtol=1e-6)
    assert (f.depth[0, :3] == 0).all() and f.depth[0, 3] > 0
    np.testing.assert_array_equal(f.intrinsics, [[20, 0, 7.5], [0, 21, 5.5], [0, 0, 1]])
    assert "depth/00002.png" in f.source and f.source.startswith("f:")
    sub = ds[1:]
    assert len(sub) == 2 and sub[0].source == ds[1].source
    with pytest.raises(IndexError, match="3 items"):
        ds[3]


def test_folder_is_lazy_and_bad_file_names_entry_and_file(tmp_path, rng):
    redwood_like(tmp_path, rng)
    ds = datasets.open("f", toml(tmp_path, FOLDER.format(extra="")))
    bad = tmp_path / "d" / "depth" / "00001.png"
    bad.write_bytes(b"not a png")  # corrupted after open: only item 1 may notice
    assert ds[0].depth.shape == (12, 16)
    assert ds[2].depth.shape == (12, 16)
    with pytest.raises(DatasetError, match=r"dataset 'f'.*00001\.png"):
        ds[1]


def test_folder_exr_channel_npy_pfm_and_radial(tmp_path, rng):
    h, w = 10, 14
    fx, fy, cx, cy = 12.0, 13.0, 6.5, 4.5
    planar = np.full((h, w), 2.0)
    xx, yy = np.meshgrid((np.arange(w) - cx) / fx, (np.arange(h) - cy) / fy)
    radial = planar * np.sqrt(1 + xx**2 + yy**2)
    other = np.full((h, w), 7.0)
    write_rgb(tmp_path / "d" / "a.png", rand_rgb(rng, h, w))
    write_exr(tmp_path / "d" / "a.exr", {"Z": radial, "Y": other})
    body = """
    [datasets.exr]
    adapter = "folder"
    root = "d"
    rgb = "*.png"
    depth = "*.exr"
    depth_scale = 1.0
    depth_meaning = "radial"
    intrinsics = { fx = 12.0, fy = 13.0, cx = 6.5, cy = 4.5 }

    [datasets.exr-y]
    adapter = "folder"
    root = "d"
    rgb = "*.png"
    depth = "*.exr"
    exr_channel = "Y"
    depth_scale = 0.5
    intrinsics = { fx = 12.0, fy = 13.0, cx = 6.5, cy = 4.5 }

    [datasets.npy]
    adapter = "folder"
    root = "n"
    rgb = "*.png"
    depth = "*.npy"
    depth_scale = 1.0
    intrinsics = { fx = 12.0, fy = 13.0, cx = 6.5, cy = 4.5 }

    [datasets.pfm]
    adapter = "folder"
    root = "p"
    rgb = "*.png"
    depth = "*.pfm"
    depth_scale = 1.0
    intrinsics = { fx = 12.0, fy = 13.0, cx = 6.5, cy = 4.5 }
    """
    ramp = np.arange(h * w, dtype=np.float32).reshape(h, w) / 10
    write_rgb(tmp_path / "n" / "a.png", rand_rgb(rng, h, w))
    np.save(tmp_path / "n" / "a.npy", ramp)
    write_rgb(tmp_path / "p" / "a.png", rand_rgb(rng, h, w))
    write_pfm(tmp_path / "p" / "a.pfm", ramp)
    file = toml(tmp_path, body)
    np.testing.assert_allclose(datasets.open("exr", file)[0].depth, planar, rtol=1e-6)
    np.testing.assert_allclose(datasets.open("exr-y", file)[0].depth, 3.5)
    np.testing.assert_allclose(datasets.open("npy", file)[0].depth, ramp)
    np.testing.assert_allclose(datasets.open("pfm", file)[0].depth, ramp)  # top row first
    np.testing.assert_array_equal(read_pfm(tmp_path / "p" / "a.pfm")[0], ramp[0])


def test_nonfinite_depth_is_an_error_unless_the_entry_says_invalid(tmp_path, rng):
    h, w = 6, 8
    d = np.full((h, w), 1.5, np.float32)
    d[0, 0], d[0, 1], d[0, 2] = np.nan, np.inf, -1.0
    write_rgb(tmp_path / "d" / "a.png", rand_rgb(rng, h, w))
    np.save(tmp_path / "d" / "a.npy", d)
    base = """
    [datasets.x]
    adapter = "folder"
    root = "d"
    rgb = "*.png"
    depth = "*.npy"
    depth_scale = 1.0
    intrinsics = { fx = 5.0, fy = 5.0, cx = 3.5, cy = 2.5 }
    """
    with pytest.raises(DatasetError, match=r"a\.npy.*1 NaN, 1 infinite and 1 negative.*bad_depth"):
        datasets.open("x", toml(tmp_path, base))[0]
    f = datasets.open("x", toml(tmp_path, base + 'bad_depth = "invalid"\n', "b.toml"))[0]
    assert (f.depth[0, :3] == 0).all() and np.allclose(f.depth[1:], 1.5)


def test_folder_albedo_and_semantics_to_materials(tmp_path, rng):
    h, w = 6, 8
    write_rgb(tmp_path / "d" / "rgb" / "a.png", rand_rgb(rng, h, w))
    write_png16(tmp_path / "d" / "depth" / "a.png", np.full((h, w), 1000))
    labels = np.zeros((h, w), np.uint16)
    labels[1], labels[2], labels[3], labels[4] = 19, 9, 5, 5
    write_png16(tmp_path / "d" / "sem" / "a.png", labels)
    alb = np.full((h, w), 200, np.uint8)
    alb[4] = 5  # 5/255 < 0.05: dark
    write_rgb(tmp_path / "d" / "alb" / "a.png", np.repeat(alb[:, :, None], 3, 2))
    body = """
    [datasets.s]
    adapter = "folder"
    root = "d"
    rgb = "rgb/*.png"
    depth = "depth/*.png"
    albedo = "alb/*.png"
    semantics = "sem/*.png"
    materials = { 19 = "mirror", 9 = "transparent" }
    depth_scale = 0.001
    intrinsics = { fx = 5.0, fy = 5.0, cx = 3.5, cy = 2.5 }
    """
    f = datasets.open("s", toml(tmp_path, body))[0]
    m = MATERIALS
    assert (f.material[0] == m["unknown"]).all() and (f.material[1] == m["mirror"]).all()
    assert (f.material[2] == m["transparent"]).all() and (f.material[3] == m["diffuse"]).all()
    assert (f.material[4] == m["dark"]).all()
    np.testing.assert_allclose(f.albedo[0], 200 / 255, rtol=1e-6)


# ---- bad input -------------------------------------------------------------------------------

@pytest.mark.parametrize(
    ("extra", "match"),
    [
        ('colour = "x"', r"datasets\.toml: entry 'f': unknown key 'colour'"),
        ('depth_meaning = "along"', r"entry 'f': key 'depth_meaning' = 'along'"),
        ('materials = { 1 = "chrome" }', r"materials\.1 = 'chrome' is not a material"),
        ("depth_scale = -1", r"depth_scale' must be a positive"),
    ],
)
def test_bad_entries_name_file_entry_and_key(tmp_path, rng, extra, match):
    redwood_like(tmp_path, rng, n=1)
    body = FOLDER.format(extra=extra)
    if extra.startswith("depth_scale"):
        body = body.replace("depth_scale = 0.001\n", "")
    with pytest.raises(DatasetError, match=match):
        datasets.open("f", toml(tmp_path, body))


def test_missing_required_key_unknown_adapter_and_unknown_name(tmp_path):
    p = toml(tmp_path, '[datasets.a]\nadapter = "folder"\nroot = "."\nrgb = "*.png"\ndepth = "*.png"\n')
    with pytest.raises(DatasetError, match="missing required key 'depth_scale'"):
        datasets.open("a", p)
    p = toml(tmp_path, '[datasets.a]\nadapter = "kinect"\nroot = "."\n', "b.toml")
    with pytest.raises(DatasetError, match="adapter 'kinect' is not one of .*folder"):
        datasets.open("a", p)
    p = toml(tmp_path, '[datasets.alpha]\nadapter = "nyuv2"\nroot = "."\n[datasets.beta]\nadapter = "nyuv2"\nroot = "."\n', "c.toml")
    with pytest.raises(DatasetError, match="unknown dataset 'gamma'.*known datasets: alpha, beta"):
        datasets.open("gamma", p)


def test_missing_root_empty_glob_counts_and_sizes(tmp_path, rng):
    file = toml(tmp_path, FOLDER.format(extra=""))
    with pytest.raises(DatasetError, match=r"dataset 'f'.*root folder .*d does not exist"):
        datasets.open("f", file)
    (tmp_path / "d" / "color").mkdir(parents=True)
    with pytest.raises(DatasetError, match=r"dataset 'f'.*rgb pattern 'color/\*\.png' matches no file"):
        datasets.open("f", file)
    redwood_like(tmp_path, rng, n=2)
    (tmp_path / "d" / "depth" / "00001.png").unlink()
    with pytest.raises(DatasetError, match=r"file counts differ: rgb 2.*depth 1.*color/00001\.png"):
        datasets.open("f", file)
    write_png16(tmp_path / "d" / "depth" / "00001.png", np.ones((5, 5)))
    with pytest.raises(DatasetError, match=r"dataset 'f'.*item 1.*sizes differ: rgb 12x16.*depth 5x5 .*00001\.png"):
        datasets.open("f", file)[1]


def test_datasets_file_lookup_order_and_relative_root(tmp_path, rng, monkeypatch):
    redwood_like(tmp_path, rng, n=1)
    body = FOLDER.format(extra="").replace('root = "d"', 'root = "../d"')
    sub = tmp_path / "conf"
    sub.mkdir()
    p = toml(sub, body)
    monkeypatch.setenv(datasets.ENV_VAR, str(p))
    assert datasets.find_datasets_file() == p
    assert datasets.entry("f").root == (tmp_path / "d")  # relative to the TOML's folder
    monkeypatch.delenv(datasets.ENV_VAR)
    monkeypatch.chdir(sub)
    assert datasets.find_datasets_file().resolve() == p.resolve()
    monkeypatch.chdir(tmp_path)
    assert datasets.find_datasets_file() == REPO / "datasets.toml"
    monkeypatch.setenv(datasets.ENV_VAR, str(tmp_path / "nope.toml"))
    with pytest.raises(DatasetError, match="DTOFSIM_DATASETS points to .*nope.toml"):
        datasets.find_datasets_file()
    monkeypatch.setenv("MYDATA", str(tmp_path))
    q = toml(tmp_path, FOLDER.format(extra="").replace('root = "d"', 'root = "$MYDATA/d"'), "e.toml")
    assert len(datasets.open("f", q)) == 1


def test_frames_have_no_measurement_except_zju(tmp_path, rng):
    redwood_like(tmp_path, rng, n=1)
    ds = datasets.open("f", toml(tmp_path, FOLDER.format(extra="")))
    assert not ds.has_measurements
    with pytest.raises(DatasetError, match="no recorded sensor measurements"):
        ds.measurement(0)


# ---- hypersim --------------------------------------------------------------------------------

def test_camera_from_uv_gives_depthor_focal_length_for_a_plain_camera():
    t = np.tan(np.radians(30))
    k, r = camera_from_uv(np.array([[t, 0, 0], [0, t * 0.75, 0], [0, 0, -1.0]]), 1024, 768)
    np.testing.assert_allclose(k, [[886.81, 0, 511.5], [0, 886.81, 383.5], [0, 0, 1]], atol=5e-3)
    np.testing.assert_allclose(r, np.diag([1, -1, -1]), atol=1e-12)


TILT_SHIFT = np.array([[0.5796, 0.0, -0.0696], [0.0, 0.4347, 0.0927], [0.0, 0.0041, -1.0039]])


def write_hypersim(tmp_path, rng, m=TILT_SHIFT, h=24, w=32, rgb=True):
    scene, cam = "ai_001_001", "cam_00"
    root = tmp_path / "hs"
    p = hypersim_frame_paths(root, scene, cam, 0)
    rays = hypersim_uv_rays(m, w, h)
    dist = rng.uniform(2, 9, (h, w))
    dist[0, 0] = np.nan
    write_h5(p["depth"], dist.astype(np.float16))
    sem = np.full((h, w), 1, np.int16)
    sem[1], sem[2], sem[3] = 19, 9, -1
    write_h5(p["semantic"], sem)
    refl = np.full((h, w, 3), 0.5, np.float16)
    refl[4] = 0.01
    write_h5(p["albedo"], refl)
    n_h = np.zeros((h, w, 3), np.float16)
    n_h[..., 2] = 1.0  # facing the camera (Hypersim's z points backwards)
    write_h5(p["normal"], n_h)
    if rgb:
        write_rgb(p["tonemap"], rand_rgb(rng, h, w))
    (root / scene).mkdir(parents=True, exist_ok=True)
    write_hypersim_camera_csv(root / scene / f"metadata_camera_parameters_{scene}.csv", scene, m, h, w)
    return root, dist.astype(np.float16).astype(np.float64), rays


def test_hypersim_fixture_distance_to_planar_materials_albedo_normals(tmp_path, rng):
    root, dist, rays = write_hypersim(tmp_path, rng)
    f = datasets.open("h", toml(tmp_path, '[datasets.h]\nadapter = "hypersim"\nroot = "hs"\n'))[0]
    assert f.shape == (24, 32) and f.depth[0, 0] == 0  # NaN distance → unknown
    # Back-project with the Frame's K: the 3-D point lies on Hypersim's ray at the stored distance.
    h, w = f.shape
    uu, vv = np.meshgrid(np.arange(w), np.arange(h))
    pts = (np.stack([uu, vv, np.ones_like(uu)], -1) @ np.linalg.inv(f.intrinsics).T) * f.depth[..., None]
    ok = f.depth > 0
    np.testing.assert_allclose(np.linalg.norm(pts, axis=-1)[ok], dist[ok], rtol=1e-5)
    _, r = camera_from_uv(TILT_SHIFT, w, h)
    dirs_h, rays = pts[ok] @ r, rays[ok]  # back to Hypersim axes
    cos = np.sum(dirs_h * rays, -1) / (np.linalg.norm(dirs_h, axis=-1) * np.linalg.norm(rays, axis=-1))
    np.testing.assert_allclose(cos, 1.0, atol=1e-9)
    m = MATERIALS
    assert (f.material[1] == m["mirror"]).all() and (f.material[2] == m["transparent"]).all()
    assert (f.material[3] == m["unknown"]).all() and (f.material[4] == m["dark"]).all()
    assert (f.material[5] == m["diffuse"]).all()
    np.testing.assert_allclose(f.albedo[0], 0.5, atol=1e-3)
    np.testing.assert_allclose(f.normals[..., 2], -1.0, atol=0.01)  # towards the camera in K's frame
    assert f.scene["scene"] == "ai_001_001"


def test_hypersim_shift_only_plane_is_exactly_planar(tmp_path, rng):
    m = np.array([[0.577, 0.0, 0.1], [0.0, 0.433, -0.05], [0.0, 0.0, -1.0]])
    root, _, rays = write_hypersim(tmp_path, rng, m=m)
    dist = 3.0 * np.linalg.norm(rays, axis=-1) / np.abs(rays[..., 2])  # plane 3 m in front
    write_h5(hypersim_frame_paths(root, "ai_001_001", "cam_00", 0)["depth"], dist.astype(np.float32))
    f = datasets.open("h", toml(tmp_path, '[datasets.h]\nadapter = "hypersim"\nroot = "hs"\n'))[0]
    np.testing.assert_allclose(f.depth, 3.0, rtol=1e-5)
    w = 32
    assert f.intrinsics[0, 2] == pytest.approx(w / 2 - 0.5 - 0.1 * w / (2 * 0.577))


def test_hypersim_missing_rgb_split_file_and_errors(tmp_path, rng):
    write_hypersim(tmp_path, rng, rgb=False)
    file = toml(tmp_path, '[datasets.h]\nadapter = "hypersim"\nroot = "hs"\n')
    with pytest.raises(DatasetError, match=r"dataset 'h'.*no colour image.*missing_rgb"):
        datasets.open("h", file)[0]
    g = datasets.open("h", toml(tmp_path, '[datasets.h]\nadapter = "hypersim"\nroot = "hs"\nmissing_rgb = "grey"\n', "g.toml"))[0]
    assert (g.rgb == 128).all() and "mid-grey placeholder" in g.source
    split = tmp_path / "hs" / "split.csv"
    split.write_text(
        "scene_name,camera_name,frame_id,included_in_public_release,exclude_reason,split_partition_name\n"
        "ai_001_001,cam_00,0,True,,train\nai_001_001,cam_00,1,True,,test\nai_001_001,cam_00,2,False,x,train\n"
    )
    body = '[datasets.h]\nadapter = "hypersim"\nroot = "hs"\nmissing_rgb = "grey"\nsplit_file = "split.csv"\nsplit = "{}"\n'
    assert len(datasets.open("h", toml(tmp_path, body.format("train"), "s.toml"))) == 1
    test = datasets.open("h", toml(tmp_path, body.format("test"), "t.toml"))
    with pytest.raises(DatasetError, match=r"frame\.0001\.depth_meters\.hdf5"):
        test[0]
    bad = '[datasets.h]\nadapter = "hypersim"\nroot = "hs"\ndepth_meaning = "planar"\n'
    with pytest.raises(DatasetError, match="radial"):
        datasets.open("h", toml(tmp_path, bad, "p.toml"))


# ---- nyuv2 -----------------------------------------------------------------------------------

def test_nyuv2_v73_mat_axes_labels_and_split(tmp_path, rng):
    from scipy.io import savemat

    n, h, w = 3, 6, 10  # non-square so a wrong transpose cannot pass
    images = rng.integers(0, 256, (n, h, w, 3), dtype=np.uint8)
    depths = rng.uniform(0.5, 9.0, (n, h, w)).astype(np.float32)
    labels = np.zeros((n, h, w), np.uint16)
    labels[:, 0], labels[:, 1], labels[:, 2] = 2, 3, 1  # 1-based into names
    root = tmp_path / "nyu"
    root.mkdir()
    write_nyu_mat(root / "nyu_depth_v2_labeled.mat", images, depths, labels, ["wall", "mirror", "window"])
    savemat(root / "splits.mat", {"trainNdxs": np.array([[1], [3]]), "testNdxs": np.array([[2]])})
    with h5py.File(root / "nyu_depth_v2_labeled.mat", "r") as f5:
        assert f5["images"].shape == (n, 3, w, h)  # as MATLAB v7.3 stores it
    ds = datasets.open("n", toml(tmp_path, '[datasets.n]\nadapter = "nyuv2"\nroot = "nyu"\n'))
    assert len(ds) == 3
    f = ds[1]
    np.testing.assert_array_equal(f.rgb, images[1])
    np.testing.assert_allclose(f.depth, depths[1])
    assert (f.material[0] == MATERIALS["mirror"]).all() and (f.material[1] == MATERIALS["transparent"]).all()
    assert (f.material[2] == MATERIALS["diffuse"]).all() and (f.material[3] == MATERIALS["unknown"]).all()
    assert f.intrinsics[0, 0] == pytest.approx(518.8579, abs=1e-3)
    body = '[datasets.n]\nadapter = "nyuv2"\nroot = "nyu"\nsplit = "train"\nsplit_file = "splits.mat"\n'
    tr = datasets.open("n", toml(tmp_path, body, "t.toml"))
    assert len(tr) == 2
    np.testing.assert_array_equal(tr[1].rgb, images[2])
    bad = '[datasets.n]\nadapter = "nyuv2"\nroot = "nyu"\nmaterials = { sofa = "glossy" }\n'
    with pytest.raises(DatasetError, match="'sofa' is not a class name"):
        datasets.open("n", toml(tmp_path, bad, "b.toml"))
    (root / "nyu_depth_v2_labeled.mat").write_bytes(b"MATLAB 5.0 MAT-file")
    with pytest.raises(DatasetError, match=r"dataset 'n'.*nyu_depth_v2_labeled\.mat"):
        datasets.open("n", toml(tmp_path, '[datasets.n]\nadapter = "nyuv2"\nroot = "nyu"\n', "c.toml"))


# ---- hammer, mirror3d ------------------------------------------------------------------------

def test_hammer_layout_mm_depth_per_scene_intrinsics_and_pairing(tmp_path, rng):
    h, w = 8, 12
    root = tmp_path / "hammer"
    for s, fx in (("scene1_traj1_1", 100.0), ("scene2_traj1_1", 200.0)):
        cam = root / s / "polarization"
        for i in range(2):
            write_rgb(cam / "rgb" / f"{i:06d}.png", rand_rgb(rng, h, w))
            write_png16(cam / "_gt" / f"{i:06d}.png", np.full((h, w), 1500 + i))
        (cam / "intrinsics.txt").write_text(f"{fx} 0 6\n0 {fx} 4\n0 0 1\n")
    body = '[datasets.hm]\nadapter = "hammer"\nroot = "hammer"\nintrinsics_file = "intrinsics.txt"\n'
    ds = datasets.open("hm", toml(tmp_path, body))
    assert len(ds) == 4
    np.testing.assert_allclose(ds[1].depth, 1.501)
    assert ds[0].intrinsics[0, 0] == 100.0 and ds[-1].intrinsics[0, 0] == 200.0
    (root / "scene2_traj1_1" / "polarization" / "_gt" / "000001.png").rename(
        root / "scene2_traj1_1" / "polarization" / "_gt" / "000009.png"
    )
    with pytest.raises(DatasetError, match=r"do not pair by name; no partner for .*rgb/000001\.png"):
        datasets.open("hm", toml(tmp_path, body))


def test_mirror3d_masks_become_mirror_material(tmp_path, rng):
    h, w = 8, 12
    root = tmp_path / "m3d"
    write_rgb(root / "mirror_color_images" / "a.jpg", rand_rgb(rng, h, w))
    write_png16(root / "refined_sensorD_precise" / "a.png", np.full((h, w), 2000))
    mask = np.zeros((h, w, 3), np.uint8)
    mask[2:5, 3:7] = (0, 0, 255)  # colour-coded instance
    write_rgb(root / "mirror_instance_mask_precise" / "a.png", mask)
    body = '[datasets.m]\nadapter = "mirror3d"\nroot = "m3d"\ndepth_scale = 0.001\nintrinsics = { fx = 9.0, fy = 9.0, cx = 5.5, cy = 3.5 }\n'
    f = datasets.open("m", toml(tmp_path, body))[0]
    expect = np.zeros((h, w), bool)
    expect[2:5, 3:7] = True
    np.testing.assert_array_equal(f.material == MATERIALS["mirror"], expect)
    assert (f.material[~expect] == MATERIALS["unknown"]).all()
    np.testing.assert_allclose(f.depth, 2.0)
    with pytest.raises(DatasetError, match="missing required key 'depth_scale'"):
        datasets.open("m", toml(tmp_path, body.replace("depth_scale = 0.001\n", ""), "b.toml"))


# ---- zju-l5 ----------------------------------------------------------------------------------

def test_zju_l5_frames_and_real_measurements(tmp_path, rng):
    root = tmp_path / "zju"
    fr = zju_zones()
    hist = np.stack([np.linspace(0.5, 3.6, 64), np.full(64, 0.02)], 1)
    mask = np.ones(64, bool)
    mask[[0, 9]] = False
    depth = rng.uniform(0.3, 4, (480, 640))
    write_zju_h5(root / "scene1" / "0001.h5", rand_rgb(rng, 480, 640), depth, hist, fr, mask)
    write_zju_h5(root / "scene1" / "0002.h5", rand_rgb(rng, 480, 640), depth, hist, fr, mask)
    write_json(root / "data.json", {"train": [{"filename": "scene1/0002.h5"}], "test": [{"filename": "scene1/0001.h5"}]})
    ds = datasets.open("z", toml(tmp_path, '[datasets.z]\nadapter = "zju-l5"\nroot = "zju"\n'))
    assert len(ds) == 1 and ds.has_measurements
    frame, meas = ds.pair(0)
    assert isinstance(meas, Measurement) and meas.shape == (8, 8)
    np.testing.assert_allclose(frame.depth, depth, rtol=1e-6)
    assert frame.intrinsics[0, 0] == pytest.approx(611.2)
    assert not meas.valid[0, 0] and not meas.valid[1, 1] and int(meas.valid.sum()) == 62
    np.testing.assert_allclose(meas.depth[0, 1], hist[1, 0], rtol=1e-6)
    assert np.isnan(meas.depth[0, 0]) and (meas.label[meas.valid] == 0).all() and (meas.label[~meas.valid] == LOW_SIGNAL).all()
    # half-open pixel slices: centre pixel of rows [y0, y1) is (y0 + y1)/2 - 0.5
    np.testing.assert_allclose(meas.uv[2, 3], [(fr[19, 1] + fr[19, 3]) / 2 - 0.5, (fr[19, 0] + fr[19, 2]) / 2 - 0.5])
    assert meas.uv[0, 7, 0] > 620  # a rectangle passing the right edge keeps its true centre
    sp = meas.sparse_map()
    assert sp.shape == (480, 640) and np.count_nonzero(sp) == 62
    np.testing.assert_allclose(ds.measurement(-1).sigma[0, 1], 0.02)
    body = '[datasets.z]\nadapter = "zju-l5"\nroot = "zju"\nsplit = "val"\n'
    with pytest.raises(DatasetError, match=r"split 'val' not in .*data\.json; splits: \['test', 'train'\]"):
        datasets.open("z", toml(tmp_path, body, "v.toml"))
    with h5py.File(root / "scene1" / "0001.h5", "r+") as f5:
        del f5["fr"]
        f5["fr"] = np.zeros((10, 4))
    with pytest.raises(DatasetError, match=r"dataset 'z'.*0001\.h5.*'fr' has shape \(10, 4\)"):
        ds.measurement(0)


# ---- real samples ----------------------------------------------------------------------------

@pytest.mark.shared_data
@needs_shared
def test_real_redwood_sample_via_folder_adapter():
    import cv2

    ds = datasets.open("redwood-sample", REPO / "datasets.toml")
    assert len(ds) == 5
    f = ds[2]
    assert f.shape == (480, 640)
    np.testing.assert_array_equal(f.intrinsics, [[525, 0, 319.5], [0, 525, 239.5], [0, 0, 1]])
    raw = cv2.imread(str(SHARED / "rgbd/open3d-testdata/RGBD/depth/00002.png"), cv2.IMREAD_UNCHANGED)
    np.testing.assert_allclose(f.depth, raw * 0.001, rtol=1e-6)
    d = f.depth[f.depth > 0]
    assert d.min() > 0.3 and d.max() < 6.0 and 0.5 < f.valid_depth.mean() < 1.0
    assert f.rgb.std() > 10  # a real colour image, not a placeholder


@pytest.mark.shared_data
@needs_shared
def test_real_hypersim_sample_distance_to_planar():
    ds = datasets.open("hypersim-sample", REPO / "datasets.toml")
    assert len(ds) == 1
    f = ds[0]
    assert f.shape == (768, 1024) and "mid-grey placeholder" in f.source
    path = SHARED / "hypersim/ai_037_002/images/scene_cam_00_geometry_hdf5/frame.0000.depth_meters.hdf5"
    with h5py.File(path, "r") as h5:
        dist = h5["dataset"][()].astype(np.float64)
    ok = np.isfinite(dist)
    assert (f.depth[ok] <= dist[ok] + 1e-5).all()  # planar ≤ distance everywhere
    uu, vv = np.meshgrid(np.arange(1024), np.arange(768))
    pts = (np.stack([uu, vv, np.ones_like(uu)], -1) @ np.linalg.inv(f.intrinsics).T) * f.depth[..., None]
    np.testing.assert_allclose(np.linalg.norm(pts, axis=-1)[ok], dist[ok], rtol=1e-5)
    # this scene uses a shifted lens: principal point off-centre, focal close to DEPTHOR's 886.81 px
    assert f.intrinsics[0, 0] == pytest.approx(886.81, rel=0.01)
    assert f.intrinsics[0, 2] > 560 and f.intrinsics[1, 2] > 440


# ---- CLI -------------------------------------------------------------------------------------

def test_cli_list_show_and_help(tmp_path, rng):
    from dtofsim.cli.datasets_cmd import datasets as group

    redwood_like(tmp_path, rng)
    file = str(toml(tmp_path, FOLDER.format(extra="")))
    run = CliRunner().invoke
    r = run(group, ["list", "--datasets-file", file])
    assert r.exit_code == 0 and "f " in r.output and "folder" in r.output and " ok " in r.output
    r = run(group, ["show", "f", "--datasets-file", file, "-i", "-1"])
    assert r.exit_code == 0, r.output
    assert "items: 3" in r.output and "00002.png" in r.output and "fx 20.00" in r.output
    r = run(group, ["show", "zz", "--datasets-file", file])
    assert r.exit_code != 0 and "known datasets: f" in r.output
    for cmd in ("list", "show"):
        r = run(group, [cmd, "--help"])
        for param in group.commands[cmd].params:
            if isinstance(param, __import__("click").Option):
                assert param.help, f"{cmd} {param.name} has no help"
                assert param.opts[-1] in r.output


@pytest.mark.shared_data
@needs_shared
def test_cli_lists_repository_entries():
    from dtofsim.cli.datasets_cmd import datasets as group

    env = {k: v for k, v in os.environ.items() if k != datasets.ENV_VAR}
    r = CliRunner(env=env).invoke(group, ["list", "--datasets-file", str(REPO / "datasets.toml")])
    assert r.exit_code == 0 and "redwood-sample" in r.output and "hypersim-sample" in r.output


def test_hypersim_rgb_from_linear_color_hdf5(tmp_path, rng):
    root, _, _ = write_hypersim(tmp_path, rng, rgb=False)
    hdr = np.zeros((24, 32, 3), np.float16)
    hdr[:, 16:] = 4.0  # bright right half, dark left half
    write_h5(hypersim_frame_paths(root, "ai_001_001", "cam_00", 0)["color"], hdr)
    f = datasets.open("h", toml(tmp_path, '[datasets.h]\nadapter = "hypersim"\nroot = "hs"\n'))[0]
    assert (f.rgb[:, :16] == 0).all() and (f.rgb[:, 16:] > 150).all()


@given(st.integers(-8, 7))
@settings(max_examples=30, deadline=None)
def test_indexing_matches_sorted_files(tmp_path_factory, index):
    tmp = tmp_path_factory.getbasetemp() / "idx"
    if not tmp.exists():
        redwood_like(tmp, np.random.default_rng(1), n=5, h=4, w=5)
        toml(tmp, FOLDER.format(extra=""))
    ds = datasets.open("f", tmp / "datasets.toml")
    files = sorted((tmp / "d" / "depth").glob("*.png"))
    if -5 <= index < 5:
        assert ds[index].source == f"f:{files[index]}" == ds.source(index)
    else:
        with pytest.raises(IndexError):
            ds[index]
