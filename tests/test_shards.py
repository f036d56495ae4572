"""Shard format: round trip through plain h5py, reproducible bytes, version refusal, checksums,
and `verify` naming every missing, truncated, corrupt and foreign file."""

from __future__ import annotations

import json
import shutil

import h5py
import hdf5plugin  # noqa: F401  (Blosc filter for plain h5py)
import numpy as np
import pytest
from click.testing import CliRunner

from dtofsim.cli.main import main
from dtofsim.generate.job import GenerateSpec, run_generate
from dtofsim.measurement import Measurement
from dtofsim.shards.integrity import info, verify
from dtofsim.shards.manifest import Manifest, file_sha256
from dtofsim.shards.reader import (
    attrs_dict,
    content_checksum,
    open_shard,
    read_frame,
    to_frame,
    to_measurement,
)
from dtofsim.shards.schema import DATASETS, REQUIRED_ATTRS, SchemaError
from dtofsim.shards.writer import ShardWriter, attrs_digest, frame_record
from dtofsim.sources.synthetic import synthetic_frame

W, H, R, C, B = 40, 30, 4, 5, 16


def fake_measurement(frame, rng: np.random.Generator) -> Measurement:
    """A hand-built measurement with every field filled (independent of the simulator)."""
    valid = rng.random((R, C)) < 0.7
    depth = np.where(valid, rng.uniform(0.3, 4.0, (R, C)), np.nan).astype(np.float32)
    return Measurement(
        depth=depth,
        range=depth * 1.01,
        valid=valid,
        label=np.where(valid, 0, 3).astype(np.uint8),
        uv=rng.uniform(0, [W, H], (R, C, 2)).astype(np.float32),
        sigma=np.where(valid, 0.01, np.nan).astype(np.float32),
        signal=rng.uniform(0, 500, (R, C)).astype(np.float32),
        ambient=rng.uniform(0, 20, (R, C)).astype(np.float32),
        targets=np.full((R, C, 2), np.nan, np.float32),
        image_shape=frame.shape,
        histogram=rng.poisson(5, (R, C, B)).astype(np.float32),
        config="fake config",
    )


def attrs(index: int = 0, n: int = 3, command: str = "test") -> dict:
    return {
        "dtofsim_version": "test", "job_id": "job-a", "sensor": "fake", "profile_toml": "name = 'fake'\n",
        "profile_sha256": "0" * 64, "preset": "fake", "components": "", "source_spec": "synthetic",
        "root_seed": 7, "shard_index": index, "first_frame": index * n, "num_frames": n, "max_range_m": 4.0,
        "command": command,
    }


def write(path, n: int = 3, command: str = "test", compression: str = "blosc-lz4", seed: int = 0):
    rng = np.random.default_rng(seed)
    records = []
    with ShardWriter(path, n, attrs(n=n, command=command), compression) as w:
        for i in range(n):
            frame = synthetic_frame(seed * 100 + i, W, H, index=i)
            rec = frame_record(frame, fake_measurement(frame, rng), frame_index=i, frame_seed=seed * 100 + i)
            w.add(rec)
            records.append(rec)
        return w.close(), records


@pytest.mark.parametrize("compression", ["blosc-lz4", "gzip", "lzf", "none"])
def test_round_trip_with_plain_h5py(tmp_path, compression):
    rec, records = write(tmp_path / "shard-00000.h5", compression=compression)
    assert not list(tmp_path.glob("*.tmp"))
    with h5py.File(tmp_path / "shard-00000.h5", "r") as f:
        for name in REQUIRED_ATTRS:
            assert name in f.attrs, name
        assert f.attrs["compression"] == compression
        assert f["rgb"].shape == (3, H, W, 3) and f["rgb"].dtype == np.uint8
        assert f["rgb"].chunks == (1, H, W, 3)
        assert f["zone_valid"].dtype == bool
        assert f["normals"].dtype == np.float16
        for i, want in enumerate(records):
            np.testing.assert_array_equal(f["rgb"][i], want["rgb"])
            np.testing.assert_array_equal(f["depth"][i], want["depth"])
            np.testing.assert_array_equal(f["zone_depth"][i], want["zone_depth"])  # NaN where none
            np.testing.assert_array_equal(f["zone_hist"][i], want["zone_hist"])
            assert f["source"].asstr()[i] == want["source"]
            assert json.loads(f["scene_json"].asstr()[i]) == json.loads(want["scene_json"])
            assert int(f["frame_seed"][i]) == want["frame_seed"]
    with open_shard(tmp_path / "shard-00000.h5") as f:
        assert content_checksum(f) == rec.content_sha256 == f.attrs["content_sha256"]
        back = read_frame(f, 1)
        frame, m = to_frame(back), to_measurement(back)
    assert frame.source == records[1]["source"] and frame.material is not None
    np.testing.assert_array_equal(m.valid, records[1]["zone_valid"])
    assert m.histogram is not None and m.image_shape == (H, W)
    assert rec.bytes == (tmp_path / "shard-00000.h5").stat().st_size
    assert rec.sha256 == file_sha256(tmp_path / "shard-00000.h5")


def test_files_are_byte_reproducible_and_command_is_not_content(tmp_path):
    a, _ = write(tmp_path / "a.h5")
    b, _ = write(tmp_path / "b.h5")
    c, _ = write(tmp_path / "c.h5", command="another command line")
    d, _ = write(tmp_path / "d.h5", seed=1)
    assert a.sha256 == b.sha256
    assert a.content_sha256 == c.content_sha256 and a.sha256 != c.sha256
    assert a.content_sha256 != d.content_sha256


def test_newer_major_version_is_refused_and_minor_accepted(tmp_path):
    path = tmp_path / "s.h5"
    write(path)
    with h5py.File(path, "r+") as f:
        f.attrs["schema_version"] = "1.7"
        f.attrs["attrs_sha256"] = attrs_digest(attrs_dict(f))  # as a 1.7 writer would record it
    open_shard(path).close()
    with h5py.File(path, "r+") as f:
        f.attrs["schema_version"] = "2.0"
    with pytest.raises(SchemaError, match=r"s\.h5.*2\.0 is newer"):
        open_shard(path)


def test_schema_check_names_missing_dataset(tmp_path):
    path = tmp_path / "s.h5"
    write(path)
    with h5py.File(path, "r+") as f:
        del f["zone_label"]
    with pytest.raises(SchemaError, match="zone_label"):
        open_shard(path)
    (tmp_path / "junk.h5").write_bytes(b"not hdf5 at all")
    with pytest.raises(SchemaError, match="junk.h5"):
        open_shard(tmp_path / "junk.h5")


def test_failed_write_leaves_nothing(tmp_path):
    frame = synthetic_frame(0, W, H)
    m = fake_measurement(frame, np.random.default_rng(0))
    with pytest.raises(RuntimeError), ShardWriter(tmp_path / "shard-00000.h5", 2, attrs(n=2)) as w:
        w.add(frame_record(frame, m, frame_index=0))
        raise RuntimeError("renderer crashed")
    assert list(tmp_path.iterdir()) == []
    with pytest.raises(ValueError, match="got 1 frames, expected 2"):
        w = ShardWriter(tmp_path / "shard-00000.h5", 2, attrs(n=2))
        w.add(frame_record(frame, m, frame_index=0))
        w.close()
    assert list(tmp_path.iterdir()) == []


def test_inconsistent_frames_are_rejected(tmp_path):
    frame = synthetic_frame(0, W, H)
    other = synthetic_frame(1, W + 2, H)
    rng = np.random.default_rng(0)
    with ShardWriter(tmp_path / "s.h5", 2, attrs(n=2)) as w:
        w.add(frame_record(frame, fake_measurement(frame, rng), frame_index=0))
        with pytest.raises(ValueError, match="rgb has shape"):
            w.add(frame_record(other, fake_measurement(other, rng), frame_index=1))
        w.abort()


def test_every_schema_dataset_is_documented():
    doc = (__import__("pathlib").Path(__file__).parents[1] / "docs" / "SHARDS.md").read_text()
    for name in DATASETS:
        assert f"`{name}`" in doc, name


@pytest.fixture(scope="module")
def job_dirs(tmp_path_factory):
    base = tmp_path_factory.mktemp("jobs")
    spec = GenerateSpec(sensor="vl53l5cx", source="synthetic", frames=7, seed=3, shard_size=3, resolution=(48, 36))
    run_generate(spec, base / "a", progress=False, command="a")
    other = GenerateSpec(sensor="vl53l5cx", source="synthetic", frames=4, seed=4, shard_size=3, resolution=(48, 36))
    run_generate(other, base / "b", progress=False, command="b")
    return base


def test_verify_clean_directory_and_info(job_dirs):
    report = verify(job_dirs / "a")
    assert report.ok and report.checked == 3, report.problems
    summary = info(job_dirs / "a")
    assert summary["frames_done"] == 7 and summary["sensor"] == "vl53l5cx" and summary["complete"]
    assert summary["datasets"]["zone_depth"]["shape_per_frame"] == [8, 8]
    result = CliRunner().invoke(main, ["shards", "info", str(job_dirs / "a"), "--json"])
    assert result.exit_code == 0, result.output
    assert json.loads(result.output)["shards_done"] == 3


def test_verify_names_each_bad_file(job_dirs, tmp_path):
    d = tmp_path / "d"
    shutil.copytree(job_dirs / "a", d)
    (d / "shard-00000.h5").unlink()  # missing
    raw = (d / "shard-00001.h5").read_bytes()
    (d / "shard-00001.h5").write_bytes(raw[: len(raw) // 2])  # truncated
    raw = bytearray((d / "shard-00002.h5").read_bytes())
    raw[len(raw) // 2] ^= 0xFF
    (d / "shard-00002.h5").write_bytes(bytes(raw))  # corrupt, same size
    shutil.copy(job_dirs / "b" / "shard-00000.h5", d / "stray.h5")  # another job's file
    (d / ".shard-00003.h5.tmp").write_bytes(b"partial")
    report = verify(d)
    kinds = {p.file: p.kind for p in report.problems}
    assert kinds == {"shard-00000.h5": "missing", "shard-00001.h5": "truncated", "shard-00002.h5": "corrupt",
                     "stray.h5": "foreign"}, report.problems
    assert any(".shard-00003.h5.tmp" in w for w in report.warnings)
    result = CliRunner().invoke(main, ["shards", "verify", str(d)])
    assert result.exit_code == 1
    for name in kinds:
        assert name in result.output


def test_verify_foreign_replacement_and_unfinished(job_dirs, tmp_path):
    d = tmp_path / "d"
    shutil.copytree(job_dirs / "a", d)
    shutil.copy(job_dirs / "b" / "shard-00000.h5", d / "shard-00000.h5")  # swapped in from job b
    man = Manifest.load(d)
    del man.shards["shard-00002.h5"]
    man.save(d)
    report = verify(d)
    kinds = {p.file: p.kind for p in report.problems}
    assert kinds == {"shard-00000.h5": "foreign", "shard-00002.h5": "unfinished"}, report.problems


def test_verify_detects_consistent_tampering_of_file_and_manifest(job_dirs, tmp_path):
    """A file rewritten with different arrays and a manifest updated to its new bytes: the array
    checksum still catches it."""
    d = tmp_path / "d"
    shutil.copytree(job_dirs / "a", d)
    path = d / "shard-00001.h5"
    with h5py.File(path, "r+") as f:
        f["depth"][0] = f["depth"][0] + 1.0
    man = Manifest.load(d)
    rec = man.shards["shard-00001.h5"]
    man.shards["shard-00001.h5"] = type(rec)(**{**rec.__dict__, "bytes": path.stat().st_size, "sha256": file_sha256(path)})
    man.save(d)
    assert verify(d, deep=False).ok
    report = verify(d)
    assert [(p.file, p.kind) for p in report.problems] == [("shard-00001.h5", "corrupt")]
    assert "array checksum" in report.problems[0].detail


def test_verify_without_manifest(tmp_path):
    report = verify(tmp_path)
    assert not report.ok and report.problems[0].file == "manifest.json"
    (tmp_path / "manifest.json").write_text("{not json")
    assert "not valid JSON" in verify(tmp_path).problems[0].detail


def test_content_checksum_covers_datasets_added_later(tmp_path):
    path = tmp_path / "s.h5"
    rec, _ = write(path)
    with h5py.File(path, "r+") as f:
        f.create_dataset("zone_extra_mask", data=np.zeros((3, R, C), bool))
    with open_shard(path) as f:
        assert content_checksum(f) != rec.content_sha256
