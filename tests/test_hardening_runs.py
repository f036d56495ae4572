"""Issue 19 §3: consistency under concurrency and kills. `detect` holds the directory lock for its
whole run and is refused on a folder a live `generate` writes; pool workers die with their
parent; `--resume` leaves no manifest temp file; the per-frame strings are checksummed
(schema 1.2), with older shards still read."""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import h5py
import numpy as np
import pytest
from click.testing import CliRunner

from dtofsim.cli.main import main
from dtofsim.data import ShardDataset
from dtofsim.shards.integrity import verify
from dtofsim.shards.lock import LOCK_NAME, lock_holder
from dtofsim.shards.manifest import Manifest
from dtofsim.shards.reader import open_shard, read_frame
from dtofsim.shards.schema import STRING_DATASETS, CorruptShardError, SchemaError

DATA = Path(__file__).parent / "data"
GEN = ["generate", "--sensor", "vl53l5cx", "--source", "synthetic", "--seed", "0", "--components", "none"]


def cli(*args: str):
    return CliRunner().invoke(main, list(args))


@pytest.fixture(scope="module")
def job(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("runs") / "job"
    r = cli(*GEN, "--frames", "4", "--shard-size", "2", "--resolution", "64x48", "--out", str(out), "-q")
    assert r.exit_code == 0, r.output
    return out


def _holder(directory: Path) -> subprocess.Popen:
    """A process holding `directory`'s lock until killed."""
    p = subprocess.Popen([sys.executable, "-c", "import sys, time\nfrom dtofsim.shards.lock import directory_lock\n"
                          f"with directory_lock({str(directory)!r}, 'holder'):\n    print('locked', flush=True)\n"
                          "    time.sleep(120)"], stdout=subprocess.PIPE, text=True)
    assert p.stdout is not None and p.stdout.readline().strip() == "locked"
    return p


# --- detect and the directory lock ------------------------------------------------------------


def test_detect_holds_the_lock_for_its_whole_run(job, tmp_path, monkeypatch):
    import dtofsim.detect.shards as ds

    d = tmp_path / "d"
    shutil.copytree(job, d)
    seen = []
    real = ds.detect_frame

    def spy(*args, **kwargs):
        info = json.loads((d / LOCK_NAME).read_text())
        seen.append(info["pid"] == os.getpid() and "detect" in info["command"])
        return real(*args, **kwargs)

    monkeypatch.setattr(ds, "detect_frame", spy)
    counts = ds.detect_directory(d, __import__("dtofsim.mde", fromlist=["load"]).load("synthetic"), command="detect")
    assert len(seen) == 4 and all(seen) and len(counts.per_shard) == 2  # every frame of both shards, under the lock
    assert not (d / LOCK_NAME).exists() and verify(d).ok


@pytest.mark.parametrize("write", [True, False])
def test_detect_is_refused_while_another_process_holds_the_folder(job, tmp_path, write):
    d = tmp_path / "d"
    shutil.copytree(job, d)
    before = {p.name: p.read_bytes() for p in d.glob("*.h5")}
    holder = _holder(d)
    try:
        assert lock_holder(d) is not None and f"pid {holder.pid}" in lock_holder(d)
        r = cli("detect", str(d), "--prior", "synthetic", *([] if write else ["--no-write"]))
        assert r.exit_code == 1 and "another process is writing this directory" in r.output, r.output
        assert f"pid {holder.pid}" in r.output and r.output.count("\n") == 1, r.output
    finally:
        holder.kill()
        holder.wait()
    assert {p.name: p.read_bytes() for p in d.glob("*.h5")} == before
    assert lock_holder(d) is None  # the owner is dead: its lock file no longer counts
    assert cli("detect", str(d), "--prior", "synthetic").exit_code == 0


@pytest.mark.slow
def test_detect_on_a_folder_generate_is_filling_is_refused(tmp_path):
    out = tmp_path / "busy"
    cmd = [sys.executable, "-m", "dtofsim.cli.main", *GEN, "--frames", "200", "--shard-size", "2", "--resolution",
           "320x240", "--out", str(out), "-q"]
    gen = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 120
        while not (out / LOCK_NAME).exists() or not (out / "manifest.json").exists():
            assert time.monotonic() < deadline and gen.poll() is None, "generate did not start"
            time.sleep(0.2)
        for extra in ([], ["--no-write"]):
            r = cli("detect", str(out), "--prior", "synthetic", *extra)
            assert r.exit_code == 1 and "another process is writing this directory" in r.output, r.output
            assert "0 shard(s)" not in r.output
    finally:
        gen.kill()
        gen.wait()


def test_detect_on_a_folder_with_no_finished_shard_is_refused(tmp_path):
    out = tmp_path / "empty"
    out.mkdir()
    (out / "manifest.json").write_text(Manifest(job={"x": 1}, frames_total=4, shard_size=2).to_json())
    r = cli("detect", str(out), "--prior", "synthetic")
    assert r.exit_code == 1 and "lists no finished shard" in r.output, r.output


# --- workers die with their parent; resume leaves no temp ------------------------------------


def _children(pid: int) -> list[int]:
    try:
        text = Path(f"/proc/{pid}/task/{pid}/children").read_text()
    except OSError:
        return []
    return [int(c) for c in text.split()]


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().split(")")[-1].split()[0]
    except OSError:
        return False
    return state != "Z"


@pytest.mark.slow
@pytest.mark.skipif(not Path("/proc/self/task").is_dir(), reason="reads the process tree from /proc (Linux)")
def test_pool_workers_exit_when_generate_is_killed(tmp_path):
    out = tmp_path / "o"
    cmd = [sys.executable, "-m", "dtofsim.cli.main", *GEN, "--frames", "60", "--shard-size", "2", "--resolution",
           "320x240", "--workers", "2", "--out", str(out), "-q"]
    main_proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 120
        workers: list[int] = []
        while len(workers) < 2:
            assert time.monotonic() < deadline and main_proc.poll() is None, "no pool workers started"
            time.sleep(0.3)
            workers = [c for c in _children(main_proc.pid)
                       if b"spawn_main" in Path(f"/proc/{c}/cmdline").read_bytes()]
        while not list(out.glob("shard-*.h5")):  # the workers are busy writing
            assert time.monotonic() < deadline and main_proc.poll() is None
            time.sleep(0.3)
        main_proc.send_signal(signal.SIGKILL)
        main_proc.wait()
        deadline = time.monotonic() + 15
        while any(_alive(w) for w in workers) and time.monotonic() < deadline:
            time.sleep(0.2)
        assert not any(_alive(w) for w in workers), "pool workers outlived their parent"
    finally:
        if main_proc.poll() is None:
            main_proc.kill()
    r = cli(*GEN, "--frames", "60", "--shard-size", "2", "--resolution", "320x240", "--out", str(out), "--resume",
            "-q")
    assert r.exit_code == 0 and verify(out).ok, r.output


def test_the_portable_parent_watch_ends_an_orphan(tmp_path):
    """`watch_parent(use_prctl=False)`: a daemon thread polls getppid() and exits the orphan."""
    script = ("import os, subprocess, sys, time\n"
              "code = 'import os, time\\nfrom dtofsim.executor import watch_parent\\n"
              "print(watch_parent(os.getppid(), use_prctl=False), flush=True)\\ntime.sleep(60)'\n"
              "child = subprocess.Popen([sys.executable, '-c', code], stdout=subprocess.PIPE, text=True)\n"
              "print(child.pid, child.stdout.readline().strip(), flush=True)\n"
              "os._exit(0)\n")
    parent = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=60)
    pid, how = parent.stdout.split()
    assert how == "poll", parent.stdout
    deadline = time.monotonic() + 10
    while _alive(int(pid)) and time.monotonic() < deadline:
        time.sleep(0.2)
    assert not _alive(int(pid)), "the orphan kept running"


def test_resume_removes_manifest_temp_files_a_kill_left(tmp_path):
    out = tmp_path / "o"
    args = [*GEN, "--frames", "4", "--shard-size", "2", "--resolution", "32x24", "--out", str(out), "-q"]
    assert cli(*args).exit_code == 0
    (out / "shard-00001.h5").unlink()
    man = Manifest.load(out)
    man.shards.pop("shard-00001.h5")
    man.save(out)
    leftover = out / ".manifest.json.k1ll3d.tmp"  # what a kill during the manifest's rewrite leaves
    leftover.write_text("{")
    assert any("manifest.json.k1ll3d.tmp" in w for w in verify(out).warnings)
    r = cli(*args, "--resume")
    assert r.exit_code == 0, r.output
    assert not leftover.exists() and not list(out.glob(".*.tmp")) and verify(out).ok


# --- the strings are checksummed (schema 1.2) -------------------------------------------------


def _string_offsets(path: Path, frame: int) -> dict[str, int]:
    """Byte offset of each of a frame's strings inside the file (their last occurrence: the heap
    copy, not the attribute of the same text)."""
    data = path.read_bytes()
    with open_shard(path) as f:
        rec = read_frame(f, frame)
    return {name: data.rfind(rec[name].encode()) for name in STRING_DATASETS}


@pytest.mark.parametrize("name", STRING_DATASETS)
def test_a_flipped_byte_in_a_string_is_caught_on_read_preview_and_verify(job, tmp_path, name):
    d = tmp_path / "d"
    shutil.copytree(job, d)
    path = d / "shard-00000.h5"
    offset = _string_offsets(path, 0)[name]
    assert offset > 0
    data = bytearray(path.read_bytes())
    data[offset + 2] ^= 0x04
    path.write_bytes(bytes(data))
    with open_shard(path) as f, pytest.raises(CorruptShardError, match=r"shard-00000\.h5: frame 0, strings"):
        read_frame(f, 0, (name,))
    r = cli("preview", str(d), "--index", "0", "--out", str(tmp_path / "p.png"))
    assert r.exit_code == 1 and "shard-00000.h5" in r.output and "strings_sha256" in r.output, r.output
    assert not (tmp_path / "p.png").exists()
    assert ShardDataset(d)[0]["rgb"].shape == (3, 48, 64)  # training items read no strings: unaffected
    assert not verify(d).ok


def test_seeded_flips_over_the_strings_never_return_wrong_text(job, tmp_path):
    path = job / "shard-00001.h5"
    with open_shard(path) as f:
        truth = [read_frame(f, i) for i in range(2)]
    spans = []
    data = path.read_bytes()
    for i in range(2):
        for name in STRING_DATASETS:
            raw = truth[i][name].encode()
            start = data.rfind(raw)
            spans += range(start, start + len(raw))
    rng = np.random.default_rng(19)
    wrong = caught = 0
    for offset in rng.choice(np.array(spans), size=40, replace=False):
        flipped = bytearray(data)
        flipped[int(offset)] ^= 1 << int(rng.integers(8))
        (tmp_path / "f.h5").write_bytes(bytes(flipped))
        try:
            with open_shard(tmp_path / "f.h5") as f:
                got = [read_frame(f, i) for i in range(2)]
        except (CorruptShardError, SchemaError):
            caught += 1
            continue
        wrong += any(got[i][n] != truth[i][n] for i in range(2) for n in STRING_DATASETS)
    assert wrong == 0 and caught > 0, (wrong, caught)


@pytest.mark.parametrize("version", ["1_0", "1_1"])
def test_shards_of_older_schemas_still_read_preview_and_verify(version, tmp_path):
    d = DATA / f"shards_v{version}"
    with h5py.File(d / "shard-00000.h5", "r") as f:
        assert f.attrs["schema_version"] == version.replace("_", ".") and "strings_sha256" not in f
    assert verify(d).ok
    rec = read_frame(open_shard(d / "shard-00000.h5"), 1)
    assert rec["source"] == "synthetic[1]" and "sim_config" in rec
    r = cli("preview", str(d), "--index", "2", "--out", str(tmp_path / "p.png"))
    assert r.exit_code == 0 and (tmp_path / "p.png").is_file(), r.output


def test_a_current_shard_without_its_string_checksum_is_refused(job, tmp_path):
    d = tmp_path / "d"
    shutil.copytree(job, d)
    with h5py.File(d / "shard-00000.h5", "r+") as f:
        del f["strings_sha256"]
    with pytest.raises(SchemaError, match="strings_sha256' missing"):
        open_shard(d / "shard-00000.h5")
