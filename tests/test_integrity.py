"""Nothing corrupt passes (issue 14): content checks on read (Fletcher-32, attrs_sha256), rewrites
that verify first, a `verify` that reports every problem without crashing, 1.0 shards still
read, and a fuzz test of random byte flips."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import h5py
import hdf5plugin  # noqa: F401  (Blosc filter for plain h5py)
import numpy as np
import pytest
from click.testing import CliRunner

from dtofsim.cli.main import main
from dtofsim.data import ShardDataset
from dtofsim.generate.job import GenerateSpec, run_generate
from dtofsim.mde.store import add_prior_to_shards
from dtofsim.shards.integrity import verify
from dtofsim.shards.manifest import Manifest
from dtofsim.shards.reader import open_shard, read_frame
from dtofsim.shards.schema import SCHEMA_VERSION, CorruptShardError, SchemaError
from dtofsim.shards.update import update_shard

V1_0 = Path(__file__).parent / "data" / "shards_v1_0"


@pytest.fixture(scope="module")
def job(tmp_path_factory) -> Path:
    """4 frames in 2 shards, every optional dataset the synthetic source writes (histograms too)."""
    out = tmp_path_factory.mktemp("job") / "a"
    spec = GenerateSpec(sensor="vl53l5cx", source="synthetic", frames=4, seed=2, shard_size=2, resolution=(32, 24))
    run_generate(spec, out, progress=False, command="test")
    return out


def copy_job(job: Path, tmp_path: Path) -> Path:
    d = tmp_path / "copy"
    shutil.copytree(job, d)
    return d


def stored_ranges(path: Path) -> dict[str, list[tuple[int, int, int]]]:
    """Per dataset: (file offset, size, first frame) of every stored chunk (or contiguous block)."""
    out: dict[str, list[tuple[int, int, int]]] = {}
    with h5py.File(path, "r") as f:
        for name, ds in f.items():
            if ds.chunks is None:
                off = ds.id.get_offset()
                if off is not None:
                    out[name] = [(int(off), int(ds.id.get_storage_size()), 0)]
                continue
            spans = []
            for k in range(ds.id.get_num_chunks()):
                info = ds.id.get_chunk_info(k)
                spans.append((int(info.byte_offset), int(info.size), int(info.chunk_offset[0])))
            out[name] = spans
    return out


def flip(path: Path, offset: int, mask: int = 0x5A) -> None:
    raw = bytearray(path.read_bytes())
    raw[offset] ^= mask
    path.write_bytes(bytes(raw))


def items(d: Path) -> list[dict]:
    ds = ShardDataset(d)
    try:
        return [{k: v.numpy().copy() for k, v in ds[i].items()} for i in range(len(ds))]
    finally:
        ds.close()


def same_items(a: list[dict], b: list[dict]) -> bool:
    return len(a) == len(b) and all(
        x.keys() == y.keys() and all(x[k].tobytes() == y[k].tobytes() for k in x) for x, y in zip(a, b, strict=True))


def test_every_dataset_carries_fletcher32(job):
    with h5py.File(job / "shard-00000.h5", "r") as f:
        assert f.attrs["schema_version"] == SCHEMA_VERSION and "attrs_sha256" in f.attrs and "strings_sha256" in f
        for name, ds in f.items():
            if ds.dtype.kind == "O":  # variable-length strings: HDF5 allows no filter on them
                continue
            assert ds.fletcher32 and ds.chunks is not None, name


@pytest.mark.parametrize("dataset", ["rgb", "depth", "zone_depth", "zone_uv", "intrinsics", "frame_index"])
def test_damaged_frame_raises_naming_shard_frame_and_dataset(job, tmp_path, dataset):
    d = copy_job(job, tmp_path)
    path = d / "shard-00001.h5"
    spans = stored_ranges(path)[dataset]
    offset, size, first = spans[-1]
    flip(path, offset + size // 2)
    ds = ShardDataset(d)
    frame = 2 + first  # global index of the damaged chunk's first frame (shard 1 holds frames 2, 3)
    with pytest.raises(CorruptShardError) as err:
        ds[frame]
    text = str(err.value)
    assert "shard-00001.h5" in text and f"frame {first}" in text and repr(dataset) in text
    ds[0], ds[1]  # the other shard still reads
    # preview reads through the same path: it refuses instead of drawing a damaged frame
    from dtofsim.preview import preview_index

    with pytest.raises(CorruptShardError):
        preview_index(d, frame, tmp_path / "p.png")
    assert not (tmp_path / "p.png").exists()


def test_damaged_attribute_is_caught_on_open(job, tmp_path):
    d = copy_job(job, tmp_path)
    path = d / "shard-00000.h5"
    with h5py.File(path, "r+") as f:  # as a flipped byte in an attribute value would leave it
        f.attrs["max_range_m"] = float(f.attrs["max_range_m"]) * 2
    with pytest.raises(CorruptShardError, match=r"shard-00000\.h5.*attrs_sha256"):
        ShardDataset(d)


def test_shards_written_before_the_change_still_read(tmp_path):
    """A schema 1.0 directory (no Fletcher-32, contiguous small datasets) written by the previous
    writer reads, previews and verifies."""
    with h5py.File(V1_0 / "shard-00000.h5", "r") as f:
        assert f.attrs["schema_version"] == "1.0" and not f["rgb"].fletcher32 and f["intrinsics"].chunks is None
    assert verify(V1_0).ok
    ds = ShardDataset(V1_0)
    assert len(ds) == 3 and ds[2]["rgb"].shape == (3, 18, 24)
    rec = read_frame(open_shard(V1_0 / "shard-00001.h5"), 0)
    assert rec["frame_index"] == 2
    from dtofsim.preview import preview_index

    assert preview_index(V1_0, 1, tmp_path / "p.png").is_file()


def test_rewrites_refuse_a_damaged_shard(job, tmp_path):
    """Item 1: detect / add prior / update_shard verify what they keep before recording new checksums."""
    from dtofsim.detect.shards import detect_directory
    from dtofsim.mde.synthetic import SyntheticMDE

    d = copy_job(job, tmp_path)
    path = d / "shard-00000.h5"
    offset, size, _ = stored_ranges(path)["depth"][0]
    flip(path, offset + size // 3)
    before = path.read_bytes()
    with pytest.raises(CorruptShardError, match=r"shard-00000\.h5.*refusing to rewrite"):
        update_shard(path, {"zone_anomaly": np.zeros((2, 8, 8), bool)})
    with pytest.raises(CorruptShardError, match=r"shard-00000\.h5"):
        add_prior_to_shards(d, SyntheticMDE())
    with pytest.raises(CorruptShardError, match=r"shard-00000\.h5"):
        detect_directory(d, prior=SyntheticMDE())
    assert path.read_bytes() == before  # untouched, and still reported
    report = verify(d)
    assert [p.file for p in report.problems] == ["shard-00000.h5"] and report.problems[0].kind == "corrupt"
    # an intact directory is still rewritten, and verifies afterwards
    d2 = tmp_path / "intact"
    shutil.copytree(job, d2)
    add_prior_to_shards(d2, SyntheticMDE())
    assert verify(d2).ok
    with h5py.File(d2 / "shard-00001.h5", "r") as f:
        assert f["mde_inv"].fletcher32
    assert "mde_inv" in ShardDataset(d2)[3]


def test_rewrite_without_manifest_checks_the_content_checksum(job, tmp_path):
    d = tmp_path / "loose"
    d.mkdir()
    shutil.copy(job / "shard-00000.h5", d / "shard-00000.h5")
    path = d / "shard-00000.h5"
    offset, size, _ = stored_ranges(path)["zone_signal"][0]
    flip(path, offset + 1)
    with pytest.raises(CorruptShardError, match=r"shard-00000\.h5"):
        update_shard(path, {"zone_anomaly": np.zeros((2, 8, 8), bool)})


def test_verify_reports_every_problem_in_one_run(job, tmp_path):
    """Item 5: wrong types in the manifest, a missing shard and damaged HDF5 metadata, together."""
    spec = GenerateSpec(sensor="vl53l5cx", source="synthetic", frames=8, seed=2, shard_size=2, resolution=(32, 24))
    d = tmp_path / "many"
    run_generate(spec, d, progress=False, command="test")
    man = json.loads((d / "manifest.json").read_text())
    man["shards"]["shard-00000.h5"]["bytes"] = "lots"
    (d / "manifest.json").write_text(json.dumps(man))
    (d / "shard-00001.h5").unlink()
    path = d / "shard-00002.h5"
    raw = bytearray(path.read_bytes())
    raw[0:8] = b"\x00" * 8  # the HDF5 signature: not openable as HDF5 at all
    path.write_bytes(bytes(raw))
    offset = min(o for spans in stored_ranges(d / "shard-00003.h5").values() for o, _, _ in spans)
    raw = bytearray((d / "shard-00003.h5").read_bytes())
    for k in range(200, min(offset, 1200), 7):  # object headers and B-trees between superblock and data
        raw[k] ^= 0xFF
    (d / "shard-00003.h5").write_bytes(bytes(raw))
    report = verify(d)
    by_file = {p.file: p for p in report.problems}
    assert set(by_file) == {"manifest.json", "shard-00000.h5", "shard-00001.h5", "shard-00002.h5", "shard-00003.h5"}
    assert "'lots'" in by_file["manifest.json"].detail and "bytes" in by_file["manifest.json"].detail
    assert by_file["shard-00001.h5"].kind == "missing"
    assert by_file["shard-00002.h5"].kind == "corrupt" and by_file["shard-00003.h5"].kind == "corrupt"
    result = CliRunner().invoke(main, ["shards", "verify", str(d)])
    assert result.exit_code == 1 and result.exception is None or isinstance(result.exception, SystemExit)
    assert "Traceback" not in result.output and "shard-00003.h5" in result.output
    # "shards": [1] — a list instead of the records: reported, every file still named
    man["shards"] = [1]
    (d / "manifest.json").write_text(json.dumps(man))
    report = verify(d)
    files = {p.file for p in report.problems}
    assert "manifest.json" in files and {"shard-00000.h5", "shard-00003.h5"} <= files
    for bad in ("not json", json.dumps([1, 2]), json.dumps({"format": "dtofsim-shards-manifest", "job": 3})):
        (d / "manifest.json").write_text(bad)
        assert not verify(d).ok


def test_manifest_load_names_the_field(job, tmp_path):
    d = copy_job(job, tmp_path)
    man = json.loads((d / "manifest.json").read_text())
    man["shards"]["shard-00001.h5"]["sha256"] = 7
    (d / "manifest.json").write_text(json.dumps(man))
    with pytest.raises(ValueError, match=r"manifest\.json.*shard-00001\.h5.*sha256"):
        Manifest.load(d)
    with pytest.raises(ValueError, match=r"manifest\.json"):
        ShardDataset(d)


def test_fuzz_random_byte_flips(job, tmp_path):
    """Flip one random byte per trial anywhere in a shard: `verify` always reports that shard, and
    `ShardDataset` either raises or returns exactly the undamaged data (the flip hit bytes no
    item depends on: free space, the command line, provenance strings). Flips inside the stored
    bytes of a dataset the items are made of must raise."""
    rng = np.random.default_rng(14)
    d = copy_job(job, tmp_path)
    clean = items(job)
    names = ["shard-00000.h5", "shard-00001.h5"]
    read_sets = ("rgb", "depth", "intrinsics", "frame_index", "zone_depth", "zone_valid", "zone_label", "zone_uv")
    raised = identical = 0
    trials = 72
    for trial in range(trials):
        name = names[trial % 2]
        path = d / name
        original = (job / name).read_bytes()
        if trial % 3 == 0:  # aimed at a dataset the items come from
            spans = stored_ranges(job / name)[read_sets[trial % len(read_sets)]]
            off, size, _ = spans[int(rng.integers(len(spans)))]
            offset = off + int(rng.integers(size))
        else:
            offset = int(rng.integers(len(original)))
        raw = bytearray(original)
        raw[offset] ^= int(rng.integers(1, 256))
        path.write_bytes(bytes(raw))
        try:
            report = verify(d, deep=False)
            assert [p.file for p in report.problems] == [name], (trial, offset, report.problems)
            try:
                got = items(d)
            except SchemaError:  # CorruptShardError or a refused schema: raised, no data
                raised += 1
            else:
                assert trial % 3 != 0, f"trial {trial}: flip at {offset} inside read data returned items"
                assert same_items(got, clean), f"trial {trial}: flip at {offset} of {name} returned wrong data"
                identical += 1
        finally:
            path.write_bytes(original)
    assert raised >= trials // 3 and raised + identical == trials, (raised, identical)
