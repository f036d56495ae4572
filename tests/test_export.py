"""`dtofsim export --format zju-l5` (round trip through the `zju-l5` adapter, DELTAR's layout) and
`dtofsim shards convert` (same arrays under another filter, a valid directory)."""

from __future__ import annotations

import json
from pathlib import Path

import h5py
import numpy as np
import pytest
from click.testing import CliRunner

from dtofsim import datasets
from dtofsim.cli.main import main
from dtofsim.export.zju_l5 import datasets_toml, export_zju_l5, parse_split
from dtofsim.frame import nearest_pixel
from dtofsim.generate.job import GenerateSpec, run_generate
from dtofsim.shards.convert import convert_shards
from dtofsim.shards.integrity import iter_frames, verify
from dtofsim.shards.manifest import Manifest
from dtofsim.shards.reader import open_shard


def _shards(tmp_path: Path, name: str, resolution: tuple[int, int], frames: int = 3, **kw) -> Path:
    out = tmp_path / name
    spec = GenerateSpec(sensor=kw.pop("sensor", "vl53l5cx"), source="synthetic", frames=frames, seed=0,
                        shard_size=2, resolution=resolution, **kw)
    run_generate(spec, out, progress=False)
    return out


def _read_back(out: Path, report, split: str = "test"):
    toml = out.parent / f"{out.name}.toml"
    toml.write_text(datasets_toml(report, "exp").replace('split = "test"', f'split = "{split}"'))
    return datasets.open("exp", toml)


def test_zju_l5_export_round_trips_through_the_adapter(tmp_path):
    src = _shards(tmp_path, "s", (640, 480))
    out = tmp_path / "zju"
    report = export_zju_l5(src, out, split="train=0.34")
    assert report.frames == 3 and report.splits == {"train": 1, "test": 2} and not report.resized_from
    lists = json.loads((out / "data.json").read_text())
    assert sorted(lists) == ["test", "train"]
    assert [r["filename"] for r in lists["train"] + lists["test"]] == [
        "shard-00000/000000.h5", "shard-00000/000001.h5", "shard-00001/000002.h5"]
    # the datasets DELTAR's loader reads, with the shapes and dtypes it expects; built-in filters only
    with h5py.File(out / "shard-00000/000001.h5", "r") as f:
        assert sorted(f) == ["depth", "fr", "hist_data", "mask", "rgb"]
        assert (f["rgb"].shape, f["rgb"].dtype) == ((480, 640, 3), np.uint8)
        assert (f["depth"].shape, f["depth"].dtype) == ((480, 640), np.float32)
        assert (f["hist_data"].shape, f["fr"].shape, f["mask"].shape) == ((64, 2), (64, 4), (64,))
        assert f["mask"].dtype == bool
        assert all(f[k].compression in (None, "gzip") for k in f)
        assert f.attrs["intrinsics_fx_fy_cx_cy"].shape == (4,)
    frames = {i: rec for i, rec in iter_frames(src)}
    train = _read_back(out, report, "train")
    test = _read_back(out, report, "test")
    got = [train.pair(0), test.pair(0), test.pair(1)]
    reported = 0
    for i, (frame, meas) in enumerate(got):
        rec = frames[i]
        np.testing.assert_array_equal(frame.rgb, rec["rgb"])
        np.testing.assert_array_equal(frame.depth, rec["depth"])
        np.testing.assert_array_equal(meas.valid, rec["zone_valid"])
        np.testing.assert_array_equal(meas.depth, rec["zone_depth"])  # NaN where no target, in both
        v = rec["zone_valid"]
        np.testing.assert_allclose(meas.sigma[v], np.maximum(rec["zone_sigma"][v], 1e-6), rtol=1e-6)
        np.testing.assert_allclose(meas.uv, rec["zone_uv"], atol=1e-3)  # box centre = the zone's pixel
        reported += int(v.sum())
    assert reported > 20  # the comparison covers real returns, not only empty zones


def test_zju_l5_boxes_are_half_open_slices_that_tile_the_zone_grid(tmp_path):
    src = _shards(tmp_path, "s", (640, 480), frames=1, preset="ideal")
    out = tmp_path / "zju"
    export_zju_l5(src, out)
    with h5py.File(out / "shard-00000/000000.h5", "r") as f:
        fr = f["fr"][()].astype(np.float64).reshape(8, 8, 4)
    rec = next(iter_frames(src))[1]
    # zone order: row-major from the top-left zone; rows go down the image, columns right
    assert (np.diff(fr[:, 0, 0]) > 0).all() and (np.diff(fr[0, :, 1]) > 0).all()
    # neighbouring zones of a fill-factor-1 grid touch (sizes symmetrised about each zone's pixel)
    assert np.abs(fr[:, :-1, 3] - fr[:, 1:, 1]).max() < 1.5
    assert np.abs(fr[:-1, :, 2] - fr[1:, :, 0]).max() < 1.5
    # a VL53L5CX zone spans 45°/8 = 5.625°: fx·tan(5.625°) px beside the axis, fx·(tan 22.5° - tan 16.875°) at the edge
    fx = rec["intrinsics"][0, 0]
    width = fr[..., 3] - fr[..., 1]
    t = np.tan(np.deg2rad([5.625, 16.875, 22.5]))
    assert width.min() == pytest.approx(fx * t[0], rel=0.02) and width.max() == pytest.approx(fx * (t[2] - t[1]), rel=0.02)
    # slice convention: centre of rows [y0, y1) is (y0 + y1)/2 - 0.5 in pixel-centre coordinates
    centre = np.stack([(fr[..., 1] + fr[..., 3]) / 2 - 0.5, (fr[..., 0] + fr[..., 2]) / 2 - 0.5], -1)
    np.testing.assert_allclose(centre, rec["zone_uv"], atol=1e-3)
    # DEPTHOR's loader puts each zone's point at ((fr[:2] + fr[2:]) / 2).long() = (y, x): dtofsim's pixel
    yx = np.floor((fr[..., :2] + fr[..., 2:]) / 2).astype(int).reshape(-1, 2)
    x, y, inside = nearest_pixel(rec["zone_uv"].reshape(-1, 2), rec["depth"].shape)
    np.testing.assert_array_equal(yx[inside], np.stack([y, x], -1)[inside])


def test_zju_l5_export_resizes_other_frame_sizes(tmp_path):
    src = _shards(tmp_path, "s", (320, 240), frames=2)
    out = tmp_path / "zju"
    report = export_zju_l5(src, out, split="train=0,test=1")
    assert report.splits == {"train": 0, "test": 2} and len(report.resized_from) == 2
    ds = _read_back(out, report)
    frame, meas = ds.pair(1)
    rec = dict(iter_frames(src))[1]
    assert frame.rgb.shape == (480, 640, 3)
    np.testing.assert_allclose(meas.uv, (rec["zone_uv"] + 0.5) * 2 - 0.5, atol=2e-3)  # K scales the same way
    np.testing.assert_array_equal(meas.depth, rec["zone_depth"])


def test_zju_l5_export_refusals(tmp_path):
    src = _shards(tmp_path, "s16", (64, 48), frames=1, sensor="tmf8829-16x16")
    with pytest.raises(ValueError, match=r"tmf8829.*16×16 zones; the ZJU-L5 layout holds 8×8"):
        export_zju_l5(src, tmp_path / "x")
    src = _shards(tmp_path, "s", (64, 48), frames=1)
    export_zju_l5(src, tmp_path / "zju")
    with pytest.raises(ValueError, match="already holds an export"):
        export_zju_l5(src, tmp_path / "zju")
    assert parse_split("train=0.8,val=0.1") == pytest.approx({"train": 0.8, "val": 0.1, "test": 0.1})
    for bad, why in (("train=1.2", "0 ≤ fraction ≤ 1"), ("train", "name=fraction"),
                     ("train=0.7,test=0.7", "sum to 1.4"), ("train=0.5,test=0.2", "must sum to 1")):
        with pytest.raises(ValueError, match=why):
            parse_split(bad)


def test_cli_export_and_convert(tmp_path):
    src = _shards(tmp_path, "s", (64, 48), frames=3)
    r = CliRunner().invoke(main, ["export", str(src), "--format", "zju-l5", "--out", str(tmp_path / "z"),
                                  "--split", "train=0.5", "-q"])
    assert r.exit_code == 0, r.output
    assert "wrote 3 frames (train 2, test 1)" in r.output and 'adapter = "zju-l5"' in r.output
    r = CliRunner().invoke(main, ["export", str(src), "--format", "zju-l5", "--out", str(tmp_path / "y"),
                                  "--split", "train=2"])
    assert r.exit_code != 0 and "--split 'train=2'" in r.output
    r = CliRunner().invoke(main, ["shards", "convert", str(src), "--compression", "gzip", "--out", str(tmp_path / "g")])
    assert r.exit_code == 0, r.output
    r = CliRunner().invoke(main, ["shards", "verify", str(tmp_path / "g")])
    assert r.exit_code == 0 and "ok" in r.output, r.output
    # a CLI-generated directory's stored job follows the conversion
    r = CliRunner().invoke(main, ["generate", "--sensor", "vl53l5cx", "--source", "synthetic", "--frames", "1", "--seed", "0",
                                  "--resolution", "32x24", "--out", str(tmp_path / "c"), "-q"])
    assert r.exit_code == 0, r.output
    convert_shards(tmp_path / "c", tmp_path / "cg", "lzf")
    assert Manifest.load(tmp_path / "cg").resolved_job == {**Manifest.load(tmp_path / "c").resolved_job, "compression": "lzf"}


def test_shards_convert_keeps_arrays_and_verifies(tmp_path):
    src = _shards(tmp_path, "s", (64, 48), frames=3)
    out = tmp_path / "gz"
    man = convert_shards(src, out, "gzip", command="dtofsim shards convert s --compression gzip --out gz")
    old = Manifest.load(src)
    assert man.job == {**old.job, "compression": "gzip"} and man.job_id != old.job_id
    assert man.commands[-1].startswith("dtofsim shards convert") and len(man.shards) == len(old.shards)
    assert man.resolved_job is None  # run_generate without the CLI stores none; the CLI run below does
    assert verify(out).ok
    for name in old.shards:
        with open_shard(src / name) as a, open_shard(out / name) as b:
            assert list(a) == list(b)
            assert b.attrs["compression"] == "gzip" and b.attrs["job_id"] == man.job_id
            for key in a:
                np.testing.assert_array_equal(a[key][()], b[key][()], err_msg=key)
                # only filters built into every HDF5 (no Blosc plugin id 32001)
                assert set(b[key]._filters) <= {"gzip", "shuffle", "fletcher32"}, key
            assert b["rgb"].compression == "gzip"
    with pytest.raises(ValueError, match="already holds shards"):
        convert_shards(src, out, "gzip")
    (src / sorted(old.shards)[0]).write_bytes(b"not a shard")
    with pytest.raises(ValueError, match=r"not converted.*1 problem"):
        convert_shards(src, tmp_path / "other", "gzip")


def test_export_records_k_per_frame_and_warns_when_frames_differ(tmp_path):
    """Issue 24 §4: generated frames differ in fx (synthetic and procedural sources draw it) while
    ZJU-L5 has one camera: export.json records every file's K (and the shared one, null when they
    differ), the command warns, and its progress is labelled `export`."""
    src = _shards(tmp_path, "s", (64, 48), frames=3)
    r = CliRunner().invoke(main, ["export", str(src), "--format", "zju-l5", "--out", str(tmp_path / "mixed")])
    assert r.exit_code == 0, r.output
    meta = json.loads((tmp_path / "mixed" / "export.json").read_text())
    ks = meta["frame_intrinsics"]
    assert meta["intrinsics"] is None and sorted(ks) == ["shard-00000/000000.h5", "shard-00000/000001.h5",
                                                         "shard-00001/000002.h5"]
    for i, rec in iter_frames(src):
        rel = next(k for k in ks if k.endswith(f"{i:06d}.h5"))
        scale = 640 / 64  # resized to ZJU-L5's 640×480
        assert ks[rel]["fx"] == pytest.approx(rec["intrinsics"][0, 0] * scale, rel=1e-6)
        with h5py.File(tmp_path / "mixed" / rel, "r") as f:
            assert f.attrs["intrinsics_fx_fy_cx_cy"][0] == pytest.approx(ks[rel]["fx"])
    n = len({v["fx"] for v in ks.values()})
    assert n > 1 and f"warning: the 3 frames have {n} different intrinsics (fx " in r.stderr
    assert meta["intrinsics_note"].startswith(f"the 3 frames have {n} different intrinsics")
    assert "export:" in r.stderr and "generate:" not in r.stderr  # the progress line names the command

    one = _shards(tmp_path, "one", (64, 48), frames=1)
    r = CliRunner().invoke(main, ["export", str(one), "--format", "zju-l5", "--out", str(tmp_path / "same"), "-q"])
    assert r.exit_code == 0, r.output
    meta = json.loads((tmp_path / "same" / "export.json").read_text())
    assert meta["intrinsics"] == meta["frame_intrinsics"]["shard-00000/000000.h5"] and "warning" not in r.stderr
