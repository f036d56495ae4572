"""Shard directories on an object store (issue 24 §2): `generate` into `s3://` (moto in server mode
on loopback), byte-identical to a local run, `--resume` after SIGKILL, the lock and the
manifest's conditional write when two runs race, `shards verify/info`, `ShardDataset` streamed
and cached, the key rules, and a store without conditional writes (`memory://`)."""

from __future__ import annotations

import hashlib
import json
import os
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest
from click.testing import CliRunner
from runkit import kill_when_listed

from dtofsim.cli.main import main
from dtofsim.generate.job import GenerateSpec, run_generate
from dtofsim.shards.integrity import info, verify
from dtofsim.shards.lock import DirectoryLocked
from dtofsim.shards.manifest import Manifest
from dtofsim.shards.store import (
    LocalStore,
    StoreConflict,
    StoreError,
    check_key,
    open_store,
    remote_lock,
)
from s3kit import client, environ_with, moto_s3, need_s3, objects, use_env

need_s3()

SPEC = dict(sensor="vl53l5cx", source="synthetic", seed=11, resolution=(48, 36))
BUCKET = "dtofsim-test"


@pytest.fixture(scope="module")
def server():
    with moto_s3() as env:
        client(env).create_bucket(Bucket=BUCKET)
        yield env


@pytest.fixture
def s3(server, monkeypatch, request):
    """A fresh prefix on the server, this process's clients pointed at it."""
    use_env(monkeypatch, server)
    return f"s3://{BUCKET}/{request.node.name.replace('[', '-').replace(']', '')}"


def files(directory: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted(directory.iterdir()) if p.name.startswith("shard-")}


def remote_files(env: dict[str, str], url: str) -> dict[str, bytes]:
    prefix = url.split("/", 3)[3] + "/"
    return {k[len(prefix):]: v for k, v in objects(env, BUCKET, prefix).items() if "/shard-" in "/" + k[len(prefix):]}


# ---------------------------------------------------------------------------------------------
# locations and names
# ---------------------------------------------------------------------------------------------

@pytest.mark.parametrize("url", ["s3://", "s3:///x", f"s3://{BUCKET}/a/../b", f"s3://{BUCKET}/./b",
                                 f"s3://{BUCKET}/a//b", f"s3://{BUCKET}/a*", f"s3://{BUCKET}/a?x=1",
                                 f"s3://{BUCKET}/a\nb", f"s3://{BUCKET}/a#frag"])
def test_malformed_urls_are_refused(url):
    with pytest.raises(StoreError, match="not allowed|no bucket|empty segment"):
        open_store(url)


def test_only_plain_names_join_a_store(s3):
    store = open_store(s3)
    for bad in ("../shard-00000.h5", "x/shard-00000.h5", "shard-1.h5", ".dtofsim.lock/../x", "", None):
        with pytest.raises(ValueError, match="not a shard file name"):
            store.key(bad)  # type: ignore[attr-defined]
    assert check_key("manifest.json") == "manifest.json"
    assert store.key("shard-00001.h5").endswith("/shard-00001.h5")  # type: ignore[attr-defined]


def test_file_urls_and_paths_are_local(tmp_path):
    assert isinstance(open_store(f"file://{tmp_path}"), LocalStore)
    assert open_store(f"file://{tmp_path}").root == tmp_path  # type: ignore[attr-defined]
    assert isinstance(open_store(tmp_path), LocalStore)


def test_the_library_imports_and_says_what_to_install_without_fsspec(tmp_path):
    code = textwrap.dedent("""
        import sys
        sys.modules["fsspec"] = None  # as if the extra were not installed
        import dtofsim.generate.job, dtofsim.data, dtofsim.shards.integrity
        from dtofsim.shards.store import StoreError, open_store
        try:
            open_store("s3://bucket/prefix")
        except StoreError as err:
            print(err)
    """)
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr[-2000:]
    assert "pip install 'dtofsim[s3]'" in out.stdout


# ---------------------------------------------------------------------------------------------
# generate, verify, info, resume
# ---------------------------------------------------------------------------------------------

def test_generate_to_s3_is_byte_identical_to_a_local_run(s3, server, tmp_path):
    spec = GenerateSpec(frames=5, shard_size=2, **SPEC)
    local = run_generate(spec, tmp_path / "local", progress=False, command="same")
    remote = run_generate(spec, s3, progress=False, command="same")
    assert remote.shards == local.shards  # names, sizes, file and content checksums
    assert remote_files(server, s3) == files(tmp_path / "local")
    keys = set(objects(server, BUCKET, s3.split("/", 3)[3] + "/"))
    assert {k.rsplit("/", 1)[1] for k in keys} == {"manifest.json", *local.shards}  # no lock, no temp left
    report = verify(s3)
    assert report.ok and report.checked == 3, report.problems
    summary = info(s3)
    assert summary["directory"] == s3 and summary["frames_done"] == 5 and summary["complete"]
    assert summary["datasets"]["rgb"]["shape_per_frame"] == [36, 48, 3]
    head = client(server).head_object(Bucket=BUCKET, Key=f"{s3.split('/', 3)[3]}/shard-00000.h5", ChecksumMode="ENABLED")
    assert head["ChecksumSHA256"]  # the store keeps the SHA-256 it was given: --resume checks by HEAD


def test_cli_job_file_to_s3_and_to_a_folder_write_the_same_bytes(s3, server, tmp_path):
    job = tmp_path / "job.toml"
    job.write_text('sensor = "vl53l5cx"\nsource = "synthetic"\nframes = 3\nseed = 4\nresolution = "32x24"\n'
                   f'shard_size = 2\nout = "{s3}"\n')
    runner = CliRunner()
    r = runner.invoke(main, ["generate", "--config", str(job), "-q"])
    assert r.exit_code == 0, r.output
    assert f"writing to {s3}" in r.output  # the URL from the job file, not a path below its folder
    r = runner.invoke(main, ["generate", "--config", str(job), "--out", str(tmp_path / "here"), "-q"])
    assert r.exit_code == 0, r.output
    assert remote_files(server, s3) == files(tmp_path / "here")
    r = runner.invoke(main, ["shards", "verify", s3])
    assert r.exit_code == 0 and "2 shard(s) checked, ok" in r.output, r.output
    r = runner.invoke(main, ["shards", "info", s3, "--json"])
    assert r.exit_code == 0 and json.loads(r.output)["frames_done"] == 3, r.output
    r = runner.invoke(main, ["shards", "verify", f"s3://{BUCKET}/a/../b"])
    assert r.exit_code != 0 and "not allowed" in r.output


def test_resume_on_s3_rewrites_only_what_is_missing_or_unlisted(s3, server):
    spec = GenerateSpec(frames=8, shard_size=2, **SPEC)
    run_generate(spec, s3, progress=False, command="same")
    before = remote_files(server, s3)
    store = open_store(s3)
    man = store.load_manifest()
    del man.shards["shard-00003.h5"]  # uploaded but never listed (killed before the manifest write)
    store.save_manifest(man)
    store.delete("shard-00002.h5")  # listed, object gone
    prefix = s3.split("/", 3)[3]
    c = client(server)
    stamp = c.head_object(Bucket=BUCKET, Key=f"{prefix}/shard-00000.h5")["LastModified"]
    report = verify(s3)
    assert {(p.file, p.kind) for p in report.problems} == {("shard-00002.h5", "missing"), ("shard-00003.h5", "unfinished")}
    time.sleep(1.1)  # LastModified has one-second resolution
    run_generate(spec, s3, resume=True, progress=False, command="same")
    assert remote_files(server, s3) == before
    assert c.head_object(Bucket=BUCKET, Key=f"{prefix}/shard-00000.h5")["LastModified"] == stamp  # kept, not re-uploaded
    assert verify(s3).ok


def test_verify_names_damaged_and_foreign_objects_on_s3(s3, server):
    spec = GenerateSpec(frames=6, shard_size=2, **SPEC)
    run_generate(spec, s3, progress=False, command="x")
    prefix = s3.split("/", 3)[3]
    c = client(server)
    raw = bytearray(c.get_object(Bucket=BUCKET, Key=f"{prefix}/shard-00001.h5")["Body"].read())
    raw[len(raw) // 3] ^= 0x01
    c.put_object(Bucket=BUCKET, Key=f"{prefix}/shard-00001.h5", Body=bytes(raw))
    c.put_object(Bucket=BUCKET, Key=f"{prefix}/shard-00002.h5", Body=bytes(raw[:1000]))
    other = run_generate(GenerateSpec(frames=2, shard_size=2, **{**SPEC, "seed": 99}), f"{s3}-other", progress=False)
    assert other.complete
    c.copy_object(Bucket=BUCKET, Key=f"{prefix}/shard-00007.h5",
                  CopySource={"Bucket": BUCKET, "Key": f"{prefix}-other/shard-00000.h5"})
    kinds = {p.file: p.kind for p in verify(s3).problems}
    assert kinds == {"shard-00001.h5": "corrupt", "shard-00002.h5": "truncated", "shard-00007.h5": "foreign"}
    # and a manifest that names a key outside the prefix is refused, not followed
    man = json.loads(c.get_object(Bucket=BUCKET, Key=f"{prefix}/manifest.json")["Body"].read())
    man["shards"]["../escape/shard-00000.h5"] = man["shards"].pop("shard-00000.h5")
    c.put_object(Bucket=BUCKET, Key=f"{prefix}/manifest.json", Body=json.dumps(man).encode())
    problems = [str(p) for p in verify(s3).problems]
    assert any("'../escape/shard-00000.h5' is not a shard file name" in p for p in problems), problems


def test_sigkill_then_resume_on_s3_equals_uninterrupted_run(s3, server, tmp_path):
    """A run killed mid-job leaves its lock object behind; --resume on the same host sees that its
    process is gone, takes the lock over and finishes with the same bytes as a run never killed."""
    frames = 40
    cli = [sys.executable, "-m", "dtofsim.cli.main", "generate", "--sensor", "vl53l5cx", "--source", "synthetic",
           "--frames", str(frames), "--seed", "5", "--out", s3, "--resolution", "32x24", "--shard-size", "2", "-q"]
    env = {**environ_with(server), "PYTHONWARNINGS": "ignore"}
    proc = subprocess.Popen(cli, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    c = client(server)
    prefix = s3.split("/", 3)[3]
    def listed() -> int:
        try:
            return len(json.loads(c.get_object(Bucket=BUCKET, Key=f"{prefix}/manifest.json")["Body"].read())["shards"])
        except Exception:  # not yet written, or a half-uploaded object: nothing listed
            return 0

    kill_when_listed(proc, listed, at_least=2, timeout_s=180, poll_s=0.05)
    keys = {k.rsplit("/", 1)[1] for k in objects(server, BUCKET, prefix + "/")}
    assert ".dtofsim.lock" in keys
    assert not verify(s3).ok

    # the next run on this host sees that the lock's process is gone and takes the lock over; without
    # --resume it is then refused (and releases the lock), with it the job finishes
    refused = subprocess.run(cli, env=env, capture_output=True, text=True)
    assert refused.returncode != 0 and "already holds a dtofsim job" in refused.stderr
    assert "taking over the stale lock" in refused.stderr and "no longer runs" in refused.stderr
    done = subprocess.run([*cli, "--resume"], env=env, capture_output=True, text=True)
    assert done.returncode == 0, done.stderr[-2000:]
    assert verify(s3).ok
    spec = GenerateSpec(sensor="vl53l5cx", source="synthetic", frames=frames, seed=5, resolution=(32, 24), shard_size=2)
    ref = run_generate(spec, tmp_path / "ref", progress=False, command="ref")
    got = open_store(s3).load_manifest()
    assert {n: r.content_sha256 for n, r in got.shards.items()} == {n: r.content_sha256 for n, r in ref.shards.items()}
    assert ".dtofsim.lock" not in {k.rsplit("/", 1)[1] for k in objects(server, BUCKET, prefix + "/")}


# ---------------------------------------------------------------------------------------------
# two runs on one prefix
# ---------------------------------------------------------------------------------------------

def _foreign_lock(server: dict[str, str], url: str, *, pid: int, host: str, ttl_s: float = 600) -> None:
    body = json.dumps({"pid": pid, "host": host, "command": "dtofsim generate (elsewhere)", "since": "then",
                       "token": "t", "ttl_s": ttl_s}).encode()
    client(server).put_object(Bucket=BUCKET, Key=f"{url.split('/', 3)[3]}/.dtofsim.lock", Body=body)


def test_a_live_lock_on_another_host_refuses_a_second_run(s3, server):
    _foreign_lock(server, s3, pid=1, host="node-7")
    spec = GenerateSpec(frames=2, shard_size=2, **SPEC)
    with pytest.raises(DirectoryLocked, match=r"another run is writing this directory: pid 1 on node-7.*heartbeat"):
        run_generate(spec, s3, progress=False)
    assert not open_store(s3).is_file("manifest.json")  # nothing written


def test_a_stale_lock_is_taken_over_by_exactly_one_of_two_runs(s3, server, capsys):
    _foreign_lock(server, s3, pid=1, host="node-7", ttl_s=1)  # its owner's TTL decides
    time.sleep(2.1)  # LastModified has one-second resolution
    a, b = open_store(s3), open_store(s3)
    old = a.read_tagged(".dtofsim.lock")  # type: ignore[attr-defined]
    assert old is not None
    with remote_lock(a, "a"):
        assert "taking over the stale lock" in capsys.readouterr().err
        # b read the stale lock's version before a replaced it: its conditional write loses
        assert b.replace_if(".dtofsim.lock", b"{}", old[1]) is None  # type: ignore[attr-defined]
    assert not a.is_file(".dtofsim.lock")  # released


def test_creating_a_lock_is_atomic(s3):
    a = open_store(s3)
    assert a.create_if_absent(".dtofsim.lock", b"{}") is not None  # type: ignore[attr-defined]
    assert a.create_if_absent(".dtofsim.lock", b"{}") is None  # type: ignore[attr-defined]


def test_a_manifest_changed_by_another_run_stops_this_one(s3):
    spec = GenerateSpec(frames=4, shard_size=2, **SPEC)
    run_generate(spec, s3, progress=False, command="first")
    mine, theirs = open_store(s3), open_store(s3)
    man = mine.load_manifest()
    other = theirs.load_manifest()
    other.commands.append("another run")
    theirs.save_manifest(other)
    man.commands.append("this run")
    with pytest.raises(StoreConflict, match="changed by another run"):
        mine.save_manifest(man)
    assert open_store(s3).load_manifest().commands[-1] == "another run"  # their write kept


def test_a_first_manifest_is_created_only_once(s3):
    a, b = open_store(s3), open_store(s3)
    man = Manifest(job={"x": 1}, frames_total=2, shard_size=2)
    a.save_manifest(man)
    with pytest.raises(StoreConflict):
        b.save_manifest(man)  # b never read one: If-None-Match fails


# ---------------------------------------------------------------------------------------------
# ShardDataset
# ---------------------------------------------------------------------------------------------

def test_shard_dataset_reads_s3_streamed_and_cached_like_local(s3, server, tmp_path):
    torch = pytest.importorskip("torch")
    from dtofsim.data import ShardDataset

    spec = GenerateSpec(frames=5, shard_size=2, **SPEC)
    run_generate(spec, tmp_path / "local", progress=False, command="same")
    run_generate(spec, s3, progress=False, command="same")
    local = ShardDataset(tmp_path / "local")
    streamed = ShardDataset(s3)
    cached = ShardDataset(s3, cache_dir=tmp_path / "cache")
    assert len(local) == len(streamed) == len(cached) == 5
    for i in (0, 3, 4, 2):
        want = local[i]
        for ds in (streamed, cached):
            got = ds[i]
            assert set(got) == set(want)
            for key in want:
                assert torch.equal(torch.nan_to_num(got[key]), torch.nan_to_num(want[key])), key
    man = Manifest.load(tmp_path / "local")
    assert sorted(p.name for p in (tmp_path / "cache").iterdir()) == sorted(f"{r.sha256}.h5" for r in man.shards.values())
    streamed.close()
    cached.close()


def test_a_cached_download_must_match_the_manifest(s3, server, tmp_path):
    from dtofsim.data import ShardDataset

    run_generate(GenerateSpec(frames=4, shard_size=2, **SPEC), s3, progress=False)
    prefix = s3.split("/", 3)[3]
    c = client(server)
    c.copy_object(Bucket=BUCKET, Key=f"{prefix}/shard-00001.h5", CopySource={"Bucket": BUCKET, "Key": f"{prefix}/shard-00000.h5"})
    ds = ShardDataset(s3, cache_dir=tmp_path / "cache")
    ds[0]
    with pytest.raises(ValueError, match="downloaded sha256 .* is not the manifest's"):
        ds[2]
    assert not [p for p in (tmp_path / "cache").iterdir() if p.name.startswith(".")]  # no temp left


# ---------------------------------------------------------------------------------------------
# a store fsspec offers no conditional writes for
# ---------------------------------------------------------------------------------------------

def test_memory_store_generates_verifies_and_reads(tmp_path, capsys):
    from dtofsim.data import ShardDataset

    url = f"memory://dtofsim-test/{os.getpid()}-{time.monotonic_ns()}"
    spec = GenerateSpec(frames=3, shard_size=2, **SPEC)
    local = run_generate(spec, tmp_path / "local", progress=False, command="same")
    remote = run_generate(spec, url, progress=False, command="same")
    assert remote.shards == local.shards
    err = capsys.readouterr().err
    assert "no atomic create" in err and "no conditional writes" in err
    assert verify(url).ok
    store = open_store(url)
    assert {n: hashlib.sha256(store.read_bytes(n)).hexdigest() for n in local.shards} == \
        {n: r.sha256 for n, r in local.shards.items()}
    assert len(ShardDataset(url)) == 3


def test_commands_that_read_folders_only_say_so_for_a_url():
    for where in ("s3://bucket/prefix", Path("s3://bucket/prefix")):  # Path() turns :// into :/
        with pytest.raises(ValueError, match="an object store's URL; this reads shard folders only"):
            Manifest.load(where)
