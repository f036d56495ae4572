"""MDE priors (synthetic, Depth Anything V2 on a tiny random model), shard attachment, `dtofsim detect`."""

from __future__ import annotations

import subprocess
import sys

import h5py
import numpy as np
import pytest
from click.testing import CliRunner

from dtofsim import Frame, intrinsics_matrix, mde
from dtofsim.measurement import Measurement

H, W, R, C = 48, 64, 6, 8


def scene_depth(h=H, w=W):
    yy, xx = np.mgrid[0:h, 0:w]
    d = 1.5 + 2.0 * xx / w + 0.3 * yy / h
    d[h // 3 : 2 * h // 3, w // 4 : w // 2] = 1.0  # a box in front
    return d.astype(np.float32)


def make_frame(seed=0, mirror=False):
    rng = np.random.default_rng(seed)
    d = scene_depth()
    mat = np.ones((H, W), np.uint8)
    if mirror:
        mat[5:15, 40:60] = 3
    return Frame(rgb=rng.integers(0, 255, (H, W, 3), dtype=np.uint8), depth=d,
                 intrinsics=intrinsics_matrix(60, 60, W / 2, H / 2), material=mat, source=f"test/{seed}")


def make_measurement(frame, seed, wrong_frac=0.2):
    rng = np.random.default_rng(seed)
    ys = (np.arange(R) + 0.5) * H / R
    xs = (np.arange(C) + 0.5) * W / C
    uv = np.stack(np.meshgrid(xs, ys), -1).astype(np.float32)
    d = frame.depth[uv[..., 1].astype(int), uv[..., 0].astype(int)].copy()
    label = np.zeros((R, C), np.uint8)
    bad = rng.random((R, C)) < wrong_frac
    d[bad] = rng.uniform(0.3, 4.0, bad.sum())
    label[bad] = 18
    valid = np.ones((R, C), bool)
    valid[0, 0] = False
    label[0, 0] = 5
    d[0, 0] = np.nan
    nan = np.full((R, C), np.nan, np.float32)
    return Measurement(depth=d.astype(np.float32), range=d.astype(np.float32), valid=valid, label=label,
                       uv=uv, sigma=nan, signal=nan, ambient=nan, targets=nan[..., None],
                       image_shape=(H, W), config="test")


def write_shards(directory, n_shards=2, per_shard=3):
    """Shards in the exact format, through the project's own writer and manifest."""
    from dtofsim.shards.manifest import Manifest, shard_name
    from dtofsim.shards.schema import REQUIRED_ATTRS
    from dtofsim.shards.writer import ShardWriter, frame_record

    man = Manifest(job={"test": True}, frames_total=n_shards * per_shard, shard_size=per_shard)
    for s in range(n_shards):
        attrs = {a: "x" for a in REQUIRED_ATTRS if a not in ("format", "schema_version", "compression")}
        attrs.update(shard_index=s, first_frame=s * per_shard, num_frames=per_shard, root_seed=0, max_range_m=4.0)
        with ShardWriter(directory / shard_name(s), per_shard, attrs, "blosc-lz4") as w:
            for i in range(per_shard):
                k = s * per_shard + i
                fr = make_frame(k)
                w.add(frame_record(fr, make_measurement(fr, k), frame_index=k))
            rec = w.close()
        man.shards[rec.name] = rec
    man.save(directory)
    return man


# ----------------------------------------------------------------------------- synthetic prior


def test_registry_and_lazy_transformers():
    assert {"synthetic", "depth-anything-v2"} <= set(mde.available())
    with pytest.raises(ValueError, match="unknown MDE prior"):
        mde.load("nope")
    code = "import sys, dtofsim.mde as m; m.load('depth-anything-v2'); print('transformers' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


def test_synthetic_strength_zero_is_exact_up_to_affine_scale():
    fr = make_frame()
    inv, feat = mde.load("synthetic", strength=0.0).predict(fr, np.random.default_rng(1))
    assert feat is None and inv.dtype == np.float32 and inv.shape == (H, W)
    ratio = inv * fr.depth
    np.testing.assert_allclose(ratio, ratio.mean(), rtol=1e-5)


def test_synthetic_errors_grow_with_strength_and_are_seeded():
    fr = make_frame()
    prior = mde.load("synthetic", strength=1.0)
    a, _ = prior.predict(fr, np.random.default_rng(np.random.SeedSequence([3, 0])))
    b, _ = prior.predict(fr, np.random.default_rng(np.random.SeedSequence([3, 0])))
    c, _ = prior.predict(fr, np.random.default_rng(np.random.SeedSequence([3, 1])))
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c)
    assert (a > 0).all()

    def err(s):  # scale/shift-aligned error in inverse depth
        x, _ = mde.load("synthetic", strength=s).predict(fr, np.random.default_rng(0))
        gt = 1.0 / fr.depth
        A = np.stack([x.ravel(), np.ones(x.size)], 1)
        coef, *_ = np.linalg.lstsq(A, gt.ravel(), rcond=None)
        return np.abs(A @ coef - gt.ravel()).mean()

    assert err(0.0) < 1e-6 < err(0.5) < err(1.0) < err(2.0)


def test_synthetic_sees_mirror_surface_and_fills_unknown():
    fr = make_frame(mirror=True)
    depth = fr.depth.copy()
    depth[0:4, 0:4] = 0  # unknown GT
    inv, _ = mde.load("synthetic", strength=0.0).predict(fr.with_(depth=depth), np.random.default_rng(0))
    # at strength 0 the mirror pixels carry the mirror surface (GT) depth: the exact inverse depth
    k = inv[20, 20] * depth[20, 20]
    np.testing.assert_allclose(inv[5:15, 40:60] * depth[5:15, 40:60], k, rtol=1e-5)
    assert np.isfinite(inv).all() and (inv[0:4, 0:4] > 0).all()
    with pytest.raises(ValueError, match="no known depth"):
        mde.load("synthetic").predict(np.zeros((4, 4)))


ONLY = dict(warp=0.0, blur_frac=0.0, noise=0.0, drift=0.0, edge_shift_frac=0.0, texture=0.0,
            mirror_read=0.0, glass_read=0.0, shift_frac=0.0)


def _exactness(inv, depth):
    """inv · depth / its median: 1 where the prior is the true inverse depth up to the scale."""
    r = inv * depth
    return r / np.median(r)


def test_synthetic_reads_mirror_as_reflection_and_glass_as_what_is_behind():
    fr = make_frame(mirror=True)
    mat = fr.material.copy()
    mat[30:40, 50:60] = 4  # glass in front of the ramp: behind it, the surroundings
    depth = fr.depth.copy()
    depth[30:40, 50:60] = 0.8  # the pane itself is nearer than what it shows
    fr = fr.with_(material=mat, depth=depth)
    never = mde.load("synthetic", **ONLY).predict(fr, np.random.default_rng(0))[0]
    np.testing.assert_allclose(_exactness(never, depth), 1.0, rtol=1e-5)  # reads off: the surfaces
    inv = mde.load("synthetic", **{**ONLY, "mirror_read": 1.0, "glass_read": 1.0}).predict(
        fr, np.random.default_rng(0))[0]
    e = _exactness(inv, depth)
    outside = (mat != 3) & (mat != 4)
    np.testing.assert_allclose(e[outside], 1.0, rtol=1e-5)
    assert (e[5:15, 40:60] < 0.75).all()  # the mirror reads much deeper than its surface (a virtual room)
    seen = 1.0 / (inv[30:40, 50:60] / np.median(inv[outside] * depth[outside]))  # depth the prior reads
    np.testing.assert_allclose(seen[:, 0], depth[30:40, 49], rtol=1e-4)  # the surface just outside it
    assert (seen > 0.8).all()
    # a bare depth array has no material mask: the term is skipped, nothing fails
    bare = mde.load("synthetic", **{**ONLY, "mirror_read": 1.0}).predict(depth, np.random.default_rng(0))[0]
    np.testing.assert_allclose(_exactness(bare, depth), 1.0, rtol=1e-5)


def test_synthetic_copies_texture_and_displaces_edges():
    h, w = 64, 96
    depth = np.full((h, w), 2.0, np.float32)
    rgb = np.full((h, w, 3), 120, np.uint8)
    rgb[:, 40:44] = 250  # a painted stripe on a flat wall: no depth edge
    fr = Frame(rgb=rgb, depth=depth, intrinsics=intrinsics_matrix(60, 60, w / 2, h / 2))
    tex = mde.load("synthetic", **{**ONLY, "texture": 0.1}).predict(fr, np.random.default_rng(0))[0]
    assert tex[:, 41].mean() > 1.01 * tex[:, 10].mean()  # the bright stripe comes out as a bump
    assert np.ptp(mde.load("synthetic", **ONLY).predict(fr, np.random.default_rng(0))[0]) < 1e-6
    step = depth.copy()
    step[:, 48:] = 4.0  # a depth edge at x = 48
    out = mde.load("synthetic", **{**ONLY, "edge_shift_frac": 0.05}).predict(step, np.random.default_rng(1))[0]
    amp = 0.05 * w
    moved = (out < 0.5 * (out.max() + out.min()))  # the far side after the shift
    first = moved.argmax(1)  # per row, where the far side starts
    assert np.abs(first - 48).max() <= np.ceil(3.5 * amp) and np.abs(first - 48).max() >= 1


def test_synthetic_rejects_bad_parameters_and_shapes():
    with pytest.raises(ValueError, match="mirror_read"):
        mde.load("synthetic", mirror_read=1.5)
    with pytest.raises(ValueError, match="texture"):
        mde.load("synthetic", texture=-1)
    from dtofsim.mde.synthetic import GroundTruthView

    fr = make_frame()
    with pytest.raises(ValueError, match="material shape"):
        mde.load("synthetic").predict(GroundTruthView(fr.depth, fr.rgb, np.ones((3, 3), np.uint8)))
    with pytest.raises(ValueError, match="rgb shape"):
        mde.load("synthetic").predict(GroundTruthView(fr.depth, fr.rgb[:4]))
    # a float (H, W, 3) image in [0, 1] (training items) reads like the uint8 one
    a = mde.load("synthetic").predict(GroundTruthView(fr.depth, fr.rgb, fr.material), np.random.default_rng(2))[0]
    b = mde.load("synthetic").predict(GroundTruthView(fr.depth, fr.rgb / 255.0, fr.material),
                                      np.random.default_rng(2))[0]
    np.testing.assert_allclose(a, b, rtol=1e-5)


def test_aligned_errors_protocol_and_calibration_on_numpy_rooms():
    from dtofsim.mde.calibration import aligned_errors
    from dtofsim.sources.synthetic import synthetic_frame

    fr = make_frame()
    exact = 3.0 / fr.depth + 0.2  # an affine of the true inverse depth
    e = aligned_errors(exact, fr.depth)
    assert e["absrel"] < 1e-6 and e["d1"] == 1.0
    with pytest.raises(ValueError, match="differs"):
        aligned_errors(exact[:, :3], fr.depth)
    # the defaults err like Depth Anything zero-shot (docs/MDE.md §3): a wide but failing band
    prior = mde.load("synthetic")
    rows = [aligned_errors(prior.predict(f, np.random.default_rng(np.random.SeedSequence([5, i])))[0], f.depth)
            for i, f in enumerate(synthetic_frame(100 + i, 160, 120) for i in range(6))]
    absrel = np.mean([r["absrel"] for r in rows])
    d1 = np.mean([r["d1"] for r in rows])
    assert 0.02 < absrel < 0.10 and 0.90 < d1 < 0.999


def test_sample_at_uv_and_relative():
    img = np.arange(12.0).reshape(3, 4)
    uv = np.array([[0, 0], [3, 2], [1.5, 0.5], [np.nan, 1]])
    out = mde.sample_at_uv(img, uv)
    np.testing.assert_allclose(out[:3], [0.0, 11.0, (1 + 2 + 5 + 6) / 4])
    assert np.isnan(out[3])
    r = mde.relative_from_inverse(np.array([2.0, 1.0, 0.0, -1.0]))
    assert (r > 0).all() and r[0] < r[1] < r[2] == r[3]


# ----------------------------------------------------------------------------- Depth Anything V2


@pytest.fixture(scope="module")
def tiny_da(tmp_path_factory):
    transformers = pytest.importorskip("transformers")
    torch = pytest.importorskip("torch")
    torch.manual_seed(0)
    bb = transformers.Dinov2Config(image_size=56, patch_size=14, hidden_size=32, num_hidden_layers=4,
                                   num_attention_heads=2, intermediate_size=64, out_indices=[1, 2, 3, 4],
                                   reshape_hidden_states=False)
    cfg = transformers.DepthAnythingConfig(backbone_config=bb, reassemble_hidden_size=32,
                                           neck_hidden_sizes=[8, 16, 16, 32], fusion_hidden_size=16,
                                           head_hidden_size=8)
    net = transformers.DepthAnythingForDepthEstimation(cfg).eval()
    path = tmp_path_factory.mktemp("da_tiny")
    net.save_pretrained(path)
    return path, net


def test_depth_anything_loads_local_dir_and_shapes(tiny_da):
    import torch

    path, net = tiny_da
    prior = mde.load("depth-anything-v2", model=str(path), device="cpu", input_size=56, local_files_only=True)
    fr = make_frame()
    inv, feat = prior.predict(fr)
    assert inv.shape == (H, W) and inv.dtype == np.float32 and (inv >= 0).all() and np.isfinite(inv).all()
    nh, nw = prior.network_size(H, W)
    assert (nh, nw) == (56, 75 + (14 - 75 % 14)) and nh % 14 == 0 and nw % 14 == 0
    assert feat.shape == (16, nh // 14 * 8, nw // 14 * 8)
    # the manual backbone → neck → head pass equals the model's own forward
    x = prior.preprocess(fr.rgb)
    with torch.no_grad():
        ref = net(pixel_values=x).predicted_depth[0]
        ours = prior._net.head(prior._net.neck(list(prior._net.backbone(x).feature_maps), nh // 14, nw // 14),
                               nh // 14, nw // 14)[0]
    torch.testing.assert_close(ours, ref)
    half = mde.load("depth-anything-v2", model=str(path), device="cpu", input_size=56, half_resolution=True)
    assert half.predict(fr.rgb)[0].shape == (H // 2, W // 2)


def test_depth_anything_preprocess_normalises():
    prior = mde.DepthAnythingV2(input_size=28)
    x = prior.preprocess(np.full((10, 20, 3), 255, np.uint8))
    assert tuple(x.shape) == (1, 3, 28, 56)
    np.testing.assert_allclose(x[0, :, 5, 5].numpy(), (1 - np.array([0.485, 0.456, 0.406])) / np.array([0.229, 0.224, 0.225]), rtol=1e-5)
    with pytest.raises(ValueError, match="uint8"):
        prior.preprocess(np.zeros((10, 20)))


def test_depth_anything_missing_weights_message(tmp_path):
    pytest.importorskip("transformers")
    prior = mde.load("depth-anything-v2", model=str(tmp_path / "none"), local_files_only=True)
    with pytest.raises(OSError, match="Pass `model`, a local directory"):
        prior.predict(make_frame())


# ----------------------------------------------------------------------------- shards and CLI


def test_add_prior_to_shards_roundtrip(tmp_path):
    from dtofsim.shards.manifest import Manifest, file_sha256
    from dtofsim.shards.reader import content_checksum, open_shard

    write_shards(tmp_path)
    prior = mde.load("synthetic", strength=0.5)
    paths = mde.add_prior_to_shards(tmp_path, prior, seed=7)
    man = Manifest.load(tmp_path)
    for p in paths:
        with open_shard(p) as f:
            inv = f["mde_inv"][:]
            assert inv.shape == (3, H, W) and inv.dtype == np.float32
            assert f.attrs["content_sha256"] == content_checksum(f)
            assert "seed=7" in f.attrs["mde_prior"]
            i = int(f["frame_index"][1])
            fr = Frame(rgb=f["rgb"][1], depth=f["depth"][1], intrinsics=f["intrinsics"][1])
        expect, _ = prior.predict(fr, np.random.default_rng(np.random.SeedSequence([7, i])))
        np.testing.assert_array_equal(inv[1], expect)
        assert man.shards[p.name].sha256 == file_sha256(p)
    assert not list(tmp_path.glob(".*.tmp"))


def test_detect_cli_writes_masks_and_scores(tmp_path):
    from dtofsim.cli.detect_cmd import detect

    write_shards(tmp_path)
    res = CliRunner().invoke(detect, [str(tmp_path), "--prior", "synthetic", "--strength", "0.3"])
    assert res.exit_code == 0, res.output
    assert "total" in res.output and "precision" in res.output
    tp = fp = fn = 0
    for p in sorted(tmp_path.glob("*.h5")):
        with h5py.File(p, "r") as f:
            m = f["zone_anomaly"][:]
            assert m.shape == (3, R, C) and m.dtype == bool
            truth = f["zone_valid"][:] & (f["zone_label"][:] != 0)
            assert not m[~f["zone_valid"][:]].any()
            tp += int((m & truth).sum())
            fp += int((m & ~truth).sum())
            fn += int((~m & truth).sum())
    last = [ln for ln in res.output.splitlines() if ln.startswith("total")][0].split()
    assert [int(v) for v in last[1:4]] == [tp, fp, fn]
    assert tp > 0  # the injected random depths are found


def test_detect_cli_stored_prior_missing(tmp_path):
    from dtofsim.cli.detect_cmd import detect

    write_shards(tmp_path, n_shards=1)
    res = CliRunner().invoke(detect, [str(tmp_path)])
    assert res.exit_code != 0 and "mde_inv" in res.output
    mde.add_prior_to_shards(tmp_path, mde.load("synthetic"), seed=0)
    res = CliRunner().invoke(detect, [str(tmp_path), "--no-write"])
    assert res.exit_code == 0, res.output
    with h5py.File(next(tmp_path.glob("*.h5")), "r") as f:
        assert "zone_anomaly" not in f


def test_detect_cli_help_documents_options():
    from dtofsim.cli.detect_cmd import detect

    for param in detect.params:
        if isinstance(param, __import__("click").Option):
            assert param.help, param.name
