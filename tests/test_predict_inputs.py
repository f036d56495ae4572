"""`dtofsim predict` for real users (issue 15 item 5): zones as `simulate --out` writes them, a
shard (+ --index), real logs (ETH Matrix-ToF `state_ToF.csv`, a ZJU-L5 frame), and a model
trained without a prior, so no MDE weights are needed."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner
from sharedkit import needs_shared as needs_shared_data

from dtofsim import load_profile
from dtofsim.cli.main import main
from dtofsim.generate.job import GenerateSpec, run_generate
from dtofsim.model.zones import load_zones, zones_from_ranges

pytestmark = pytest.mark.usefixtures("one_torch_thread")
SHARED_ETH = Path(__file__).resolve().parents[2] / "shared" / "data" / "dtof" / "vl53l5cx-eth-matrix-tof"


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    """Shards of the VL53L5CX and a 2-step tiny model trained with `--prior none`."""
    root = tmp_path_factory.mktemp("predict")
    spec = GenerateSpec(sensor="vl53l5cx", source="synthetic", frames=4, seed=3, shard_size=2, resolution=(80, 60))
    run_generate(spec, root / "shards", progress=False, command="")
    r = CliRunner().invoke(main, ["train", "--shards", str(root / "shards"), "--val", str(root / "shards"), "--steps", "2",
                                  "--batch-size", "2", "--config", "tiny", "--prior", "none", "--out", str(root / "run")])
    assert r.exit_code == 0, r.output
    return root


def _predict(run: Path, *args: str) -> tuple[int, str]:
    r = CliRunner().invoke(main, ["predict", "--checkpoint", str(run / "run" / "best.pt"), *args])
    return r.exit_code, r.output


def test_simulate_output_goes_straight_into_predict(run, tmp_path) -> None:
    r = CliRunner().invoke(main, ["simulate", "--sensor", "vl53l5cx", "--source", "synthetic", "--resolution", "80x60",
                                  "--out", str(tmp_path / "m.npz")])
    assert r.exit_code == 0, r.output
    code, out = _predict(run, "--zones", str(tmp_path / "m.npz"), "--sensor", "vl53l5cx", "--out", str(tmp_path / "d.png"))
    assert code == 0, out
    assert "simulate output" in out
    import cv2

    png = cv2.imread(str(tmp_path / "d.png"), cv2.IMREAD_UNCHANGED)
    assert png.shape == (60, 80) and png.dtype == np.uint16 and png.max() > 0


def test_a_shard_frame_predicts_like_the_same_zones_given_by_hand(run, tmp_path) -> None:
    from dtofsim.data import ShardDataset

    code, out = _predict(run, "--zones", str(run / "shards"), "--index", "3", "--out", str(tmp_path / "a.npy"))
    assert code == 0, out  # no --sensor (the shard's own profile), no --rgb (the shard's image)
    rec = ShardDataset(run / "shards").record(3)
    import cv2

    cv2.imwrite(str(tmp_path / "rgb.png"), cv2.cvtColor(rec["rgb"], cv2.COLOR_RGB2BGR))
    np.savez(tmp_path / "z.npz", depth_m=rec["zone_depth"], uv_px=rec["zone_uv"], valid=rec["zone_valid"])
    code, out = _predict(run, "--zones", str(tmp_path / "z.npz"), "--rgb", str(tmp_path / "rgb.png"), "--sensor", "vl53l5cx",
                         "--out", str(tmp_path / "b.npy"))
    assert code == 0, out
    np.testing.assert_array_equal(np.load(tmp_path / "a.npy"), np.load(tmp_path / "b.npy"))
    # one shard file works too; an index past the end names the folder
    code, out = _predict(run, "--zones", str(run / "shards" / "shard-00001.h5"), "--index", "1",
                         "--out", str(tmp_path / "c.npy"))
    assert code == 0, out
    np.testing.assert_array_equal(np.load(tmp_path / "a.npy"), np.load(tmp_path / "c.npy"))
    code, out = _predict(run, "--zones", str(run / "shards"), "--index", "9", "--out", str(tmp_path / "x.npy"))
    assert code != 0 and "out of range" in out


def _eth_log(path: Path, frames_mm: list[np.ndarray], status: int = 5) -> Path:
    lines = []
    for t, mm in enumerate(frames_mm):
        lines.append(f"{1000 + 66 * t},0,0")
        lines += [f"{int(d)},1,{status}" for d in mm.reshape(-1)]
    path.write_text("\n".join(lines) + "\n")
    return path


def test_eth_log_is_placed_through_the_profile_geometry(tmp_path) -> None:
    """A wall 2 m in front of a VL53L5CX (it reports perpendicular distance): every zone lands at
    2 m planar depth in an RGB camera at the sensor, and at the projection of its centre ray."""
    profile = load_profile("vl53l5cx")
    log = _eth_log(tmp_path / "state_ToF.csv", [np.full(64, 1000.0), np.full(64, 2000.0)])
    z = load_zones(log, profile, index=1, rgb_shape=(60, 80))
    assert z.valid.all() and z.rgb is None and "frame 1" in z.source
    if profile.extrinsics.translation_m == (0.0, 0.0, 0.0) and profile.extrinsics.rotation_deg == (0.0, 0.0, 0.0):
        np.testing.assert_allclose(z.depth, 2.0, rtol=1e-6)
    from dtofsim.sim.geometry import project, rotation_matrix, zone_rays

    centre = zone_rays(profile, samples=1).centre.reshape(-1, 3)
    pts = centre * (2.0 / centre[:, 2])[:, None] @ rotation_matrix(profile.extrinsics.rotation_deg).T \
        + np.asarray(profile.extrinsics.translation_m)
    uv, depth = project(pts, z.intrinsics)
    np.testing.assert_allclose(z.uv.reshape(-1, 2), uv, atol=1e-3)
    np.testing.assert_allclose(z.depth.reshape(-1), depth, rtol=1e-6)
    # zones are row-major, zone 0 top left: x grows along a row, y down the rows
    assert (np.diff(z.uv[..., 0], axis=1) > 0).all() and (np.diff(z.uv[..., 1], axis=0) > 0).all()
    # status other than 5/9 is no return; a radial device's reading is along the ray
    bad = load_zones(_eth_log(tmp_path / "b.csv", [np.full(64, 2000.0)], status=255), profile, rgb_shape=(60, 80))
    assert not bad.valid.any()
    with pytest.raises(ValueError, match="holds 2 frames"):
        load_zones(log, profile, index=2, rgb_shape=(60, 80))
    with pytest.raises(ValueError, match="pass `rgb_shape`"):
        load_zones(log, profile)
    d_r, _, _ = zones_from_ranges(load_profile("tmf8829-16x16"), np.full((16, 16), 2.0), np.ones((16, 16), bool),
                                  z.intrinsics)
    assert d_r.max() == pytest.approx(2.0, abs=0.02) and d_r.min() < 1.9  # radial: corners nearer in z


def test_predict_from_an_eth_log_and_an_rgb_image(run, tmp_path) -> None:
    import cv2

    rng = np.random.default_rng(0)
    cv2.imwrite(str(tmp_path / "rgb.png"), rng.integers(0, 255, (60, 80, 3), dtype=np.uint8))
    log = _eth_log(tmp_path / "state_ToF.csv", [np.full(64, 1500.0)])
    code, out = _predict(run, "--zones", str(tmp_path), "--rgb", str(tmp_path / "rgb.png"), "--sensor", "vl53l5cx",
                         "--intrinsics", "70,70,39.5,29.5", "--out", str(tmp_path / "d.npy"))
    assert code == 0, out
    assert "ETH Matrix-ToF log" in out and "given intrinsics" in out and "64/64 zones valid" in out
    assert np.load(tmp_path / "d.npy").shape == (60, 80)
    assert log.is_file()
    code, out = _predict(run, "--zones", str(log), "--sensor", "vl53l5cx", "--out", str(tmp_path / "e.npy"))
    assert code != 0 and "pass --rgb" in out
    code, out = _predict(run, "--zones", str(log), "--rgb", str(tmp_path / "rgb.png"), "--sensor", "vl53l5cx",
                         "--intrinsics", "70,70", "--out", str(tmp_path / "e.npy"))
    assert code != 0 and "FX,FY,CX,CY" in out


def test_zju_l5_frame(tmp_path) -> None:
    import h5py

    profile = load_profile("vl53l5cx")
    ys, xs = np.meshgrid(np.arange(8) * 60.0, np.arange(8) * 80.0, indexing="ij")
    fr = np.stack([ys, xs, ys + 60, xs + 80], -1).reshape(64, 4)  # [y0, x0, y1, x1]
    hist = np.stack([np.linspace(0.5, 3.0, 64), np.full(64, 0.01)], -1)
    mask = np.ones(64, bool)
    mask[5] = False
    with h5py.File(tmp_path / "f.h5", "w") as f:
        f["rgb"] = np.zeros((480, 640, 3), np.uint8)
        f["depth"] = np.ones((480, 640), np.float32)
        f["hist_data"], f["fr"], f["mask"] = hist, fr, mask
    z = load_zones(tmp_path / "f.h5", profile)
    assert z.rgb.shape == (480, 640, 3) and z.valid.sum() == 63 and not z.valid.reshape(-1)[5]
    np.testing.assert_allclose(z.uv[0, 0], (39.5, 29.5))  # half-open slices, as the zju-l5 adapter reads fr
    np.testing.assert_allclose(z.uv[7, 7], (599.5, 449.5))
    np.testing.assert_allclose(z.depth.reshape(-1)[6:], hist[6:, 0], rtol=1e-6)


def test_a_prior_model_without_a_prior_points_to_the_no_prior_model() -> None:
    from dtofsim.model import build
    from dtofsim.model.predict import complete

    model = build("tiny")
    assert model.cfg.use_prior
    with pytest.raises(ValueError, match="prior='none'"):
        complete(model, np.zeros((32, 32, 3), np.uint8), np.zeros((32, 32), np.float32))


@pytest.mark.shared_data
@needs_shared_data("dtof", "vl53l5cx-eth-matrix-tof")
def test_real_eth_flight_log() -> None:
    folder = next(p.parent for p in sorted(SHARED_ETH.rglob("state_ToF.csv")))
    z = load_zones(folder, load_profile("vl53l5cx"), index=10, rgb_shape=(480, 640))
    assert z.valid.any() and np.nanmax(z.depth) < 4.0 and np.isfinite(z.uv).all()


@pytest.mark.slow
def test_readme_predict_block_runs(run, tmp_path) -> None:
    """The README's "Depth for your own frames" commands, scaled down (2 steps, 80×60)."""
    import re
    import shlex
    import subprocess
    import sys

    import cv2

    readme = (Path(__file__).resolve().parents[1] / "README.md").read_text()
    block = next(b for b in re.findall(r"```bash\n(.*?)```", readme, flags=re.S) if "--prior none" in b)
    (tmp_path / "train").symlink_to(run / "shards")
    (tmp_path / "val").symlink_to(run / "shards")
    cv2.imwrite(str(tmp_path / "photo.png"), np.full((60, 80, 3), 128, np.uint8))
    _eth_log(tmp_path / "state_ToF.csv", [np.full(64, 1200.0 + 10 * i) for i in range(11)])
    subs = {r"--steps \d+": "--steps 2", r"--resolution \d+x\d+": "--resolution 80x60"}
    for line in block.strip().splitlines():
        line = line.split("#")[0].strip()
        for a, b in subs.items():
            line = re.sub(a, b, line)
        args = shlex.split(line)
        assert args[0] == "dtofsim"
        r = subprocess.run([sys.executable, "-m", "dtofsim.cli.main", *args[1:]], cwd=tmp_path, capture_output=True,
                           text=True, timeout=600)
        assert r.returncode == 0, f"{line}\n{r.stdout[-1500:]}\n{r.stderr[-1500:]}"
    for name in ("depth.png", "depth3.png", "depth-eth.png"):
        png = cv2.imread(str(tmp_path / name), cv2.IMREAD_UNCHANGED)
        assert png.dtype == np.uint16 and png.shape == (60, 80) and png.max() > 0


def test_predict_writes_a_colourised_depth_and_a_preview_panel(run, tmp_path) -> None:
    """Issue 24 §3: beside the uint16-mm PNG (black in a viewer) a turbo image with its colour bar,
    and `--preview` RGB | zones | prediction; the counts say why zones are not input points."""
    import cv2

    from dtofsim.viz import depth_colour_image

    out = tmp_path / "d.png"
    code, text = _predict(run, "--zones", str(run / "shards"), "--index", "3", "--out", str(out),
                          "--preview", str(tmp_path / "panel.png"))
    assert code == 0, text
    colour = cv2.imread(str(tmp_path / "d-colour.png"), cv2.IMREAD_UNCHANGED)
    mm = cv2.imread(str(out), cv2.IMREAD_UNCHANGED)
    assert colour.dtype == np.uint8 and colour.shape[0] == mm.shape[0] and colour.shape[1] > mm.shape[1]
    img = colour[:, : mm.shape[1]].astype(int)
    assert (img.sum(-1) > 0).mean() > 0.99  # not black: every pixel has a depth and a colour
    code, text2 = _predict(run, "--zones", str(run / "shards"), "--index", "3", "--out", str(tmp_path / "d.npy"))
    assert code == 0, text2
    again = depth_colour_image(np.load(tmp_path / "d.npy"))  # the colour image is the depth, colourised
    assert (again[:, : mm.shape[1]] == cv2.imread(str(tmp_path / "d-colour.png"))[:, : mm.shape[1]]).all()
    panel = cv2.imread(str(tmp_path / "panel.png"))
    assert panel is not None and panel.shape[1] > 2.5 * panel.shape[0]  # three panels side by side
    assert "zones valid" in text and "input points" in text
    assert "d-colour.png" in text and "panel.png" in text
    code, text = _predict(run, "--zones", str(run / "shards"), "--index", "3", "--out", str(tmp_path / "e.npy"),
                          "--no-colour")
    assert code == 0, text
    assert not (tmp_path / "e-colour.png").exists()


def test_depth_colours_follow_depth_and_the_bar_is_labelled() -> None:
    from dtofsim.viz import depth_colour_image, depth_limits

    ramp = np.tile(np.linspace(1.0, 3.0, 120), (90, 1))
    ramp[:10, :10] = 0.0  # no depth
    img = depth_colour_image(ramp, 1.0, 3.0)
    assert img.shape[0] == 90 and img.shape[1] > 120
    assert (img[:10, :10] == 0).all()  # black where there is no depth
    near, far = img[50, 15].astype(int), img[50, 119].astype(int)
    assert np.abs(near - far).sum() > 150  # the two ends of turbo differ strongly
    side = img[:, 120:]
    assert (side < 128).any(axis=-1).sum() > 50  # tick values and the label are drawn in the bar strip
    assert depth_limits(np.zeros((4, 4))) == (0.0, 1.0)
    lo, hi = depth_limits(ramp)
    assert 1.0 <= lo < 1.1 and 2.9 < hi <= 3.0
    lo, hi = depth_limits(np.full((4, 4), 3.0) + np.arange(16).reshape(4, 4) * 1e-5)  # near-constant: not stretched
    assert hi - lo == pytest.approx(0.05) and lo < 3.0 < hi


def test_zone_counts_name_why_a_valid_zone_is_no_input_point() -> None:
    from dtofsim.measurement import sparse_map
    from dtofsim.viz import zone_counts

    uv = np.array([[[1.0, 1.0], [1.2, 1.1], [50.0, 1.0], [3.0, 3.0]]])  # two on one pixel, one outside
    depth = np.array([[1.0, 2.0, 1.5, 9.0]])
    reported = np.ones((1, 4), bool)
    used = reported & (depth <= 4.0)
    sparse = sparse_map(depth, used, uv, (10, 10))
    text = zone_counts(reported, used, uv, sparse, 4.0)
    assert text.startswith("4/4 zones valid, 1 input points")
    assert "1 outside the 10x10 image" in text and "1 on a pixel a nearer zone took" in text
    assert "1 beyond the 4 m range" in text
